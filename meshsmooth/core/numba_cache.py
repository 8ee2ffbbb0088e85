"""Make numba's on-disk cache safe for several processes saving one kernel at once.

numba saves a compiled kernel by reading the kernel's cache index, picking a
data-file name not in it, then writing the index and the data file
(``numba.core.caching.IndexDataCacheFile.save``). Each write is atomic, but the
read-pick-write sequence is not: two processes saving *different* signatures of
one kernel at the same moment can both pick the same data-file name, and the
index can end up naming, for one signature, the machine code of the other. A
later process then runs that code on arrays of the other type, silently wrong
(numba issue #4807 reports the crashes this gives). Several processes compile
the same kernels at once here: the app and its warm-up child
(:mod:`meshsmooth.warmup`), the batch runner's worker processes, two command-line
runs on a fresh install.

:func:`install` registers a listener for numba's compile events; before the
first compile of each meshsmooth kernel it wraps that kernel's
``save_overload`` so the whole save runs under an exclusive ``flock`` on a lock
file beside the kernel's index. Loading needs no lock: both files are replaced
atomically, and a data file never named yet fails to open and is compiled
again. Where ``fcntl`` is missing (Windows) nothing is wrapped and
:func:`locking_available` says so (the app then starts no warm-up child).

The same listener tells the ``meshsmooth`` logger (INFO, once per process) when
the first kernel compiles, so that a Python caller whose first call waits 15-30 s
on a fresh install can see why (``logging.basicConfig(level=logging.INFO)``);
every kernel compiled is logged at DEBUG.
"""

from __future__ import annotations

import logging
import os
import threading

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None

_INSTALLED = False
_INSTALL_LOCK = threading.Lock()
_LOG = logging.getLogger("meshsmooth")
_FIRST_COMPILE_LOGGED = False
_WRAPPED_ATTR = "_meshsmooth_locked_save"


def locking_available() -> bool:
    """Whether cache saves can be serialised across processes here (POSIX ``flock``)."""
    return fcntl is not None


def _lock_path(cache, py_func) -> str:
    index = getattr(getattr(cache, "_cache_file", None), "_index_path", None)
    if index:
        return index + ".lock"
    return os.path.join(cache.cache_path, f"{py_func.__module__}.{py_func.__qualname__}.lock")


def guard_saves(dispatcher) -> bool:
    """Serialise ``dispatcher``'s cache saves across processes; True if it is (now) guarded.

    Idempotent. Does nothing for a dispatcher without an on-disk cache, or where
    ``flock`` is missing.
    """
    cache = getattr(dispatcher, "_cache", None)
    if (
        fcntl is None
        or cache is None
        or getattr(cache, "cache_path", None) is None
        or not callable(getattr(cache, "save_overload", None))
    ):
        return False
    if getattr(cache, _WRAPPED_ATTR, False):
        return True
    save = cache.save_overload
    path = _lock_path(cache, dispatcher.py_func)

    def locked_save(sig, data):
        try:
            os.makedirs(os.path.dirname(path), exist_ok=True)
            fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o644)
        except OSError:  # an unwritable cache folder: numba will not save either
            return save(sig, data)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            return save(sig, data)
        finally:
            os.close(fd)  # closing releases the lock

    cache.save_overload = locked_save
    setattr(cache, _WRAPPED_ATTR, True)
    return True


def on_kernel_compile(callback) -> None:
    """Call ``callback(dispatcher)`` as each compile of a meshsmooth kernel starts, in the
    compiling thread (a listener for numba's ``numba:compile`` events; other packages'
    compiles are left alone)."""
    from numba.core import event

    class _OnKernelCompile(event.Listener):
        def on_start(self, ev):
            disp = ev.data.get("dispatcher")
            func = getattr(disp, "py_func", None)
            if func is not None and func.__module__.startswith("meshsmooth"):
                callback(disp)

        def on_end(self, ev):
            pass

    event.register("numba:compile", _OnKernelCompile())


def _guard(dispatcher) -> None:
    try:
        guard_saves(dispatcher)
    except Exception:  # numba internals moved: compile on, unguarded
        pass


def _log_compile(dispatcher) -> None:
    global _FIRST_COMPILE_LOGGED
    name = getattr(getattr(dispatcher, "py_func", None), "__qualname__", "?")
    if not _FIRST_COMPILE_LOGGED:
        _FIRST_COMPILE_LOGGED = True
        _LOG.info(
            "compiling meshsmooth's numba kernels (first: %s): once after installing, 15-30 s in all; "
            "later processes load them from numba's cache (python3 -m meshsmooth.warmup compiles "
            "them ahead)",
            name,
        )
    _LOG.debug("compiling numba kernel %s", name)


def _on_compile(dispatcher) -> None:
    _log_compile(dispatcher)
    if fcntl is not None:
        _guard(dispatcher)


def install() -> None:
    """From the first compile of a meshsmooth kernel on, guard every kernel's cache saves
    and log the compiles (idempotent)."""
    global _INSTALLED
    if _INSTALLED:
        return
    with _INSTALL_LOCK:
        if _INSTALLED:
            return
        on_kernel_compile(_on_compile)
        _INSTALLED = True
