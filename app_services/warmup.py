"""The background compile of meshsmooth's numba kernels, once per server process.

numba compiles each kernel on its first call; after an install a child process
(:func:`meshsmooth.warmup.start_warm_up`) compiles them all at low priority while
the first pages are read. It reads no user data and writes only numba's cache of
compiled code.
"""

from __future__ import annotations

import threading

__all__ = ["kernel_warm_up", "kernels_warming"]

# Module globals, not an st.cache_resource: every cache of the app expires, and the
# child must not start again.
_WARM_UP: list = []  # the child, once started
_WARM_UP_LOCK = threading.Lock()
_WARM_UP_COMPILING = threading.Event()  # set once the child says it compiles (a cold cache)


def _follow_warm_up(proc) -> None:
    """Read the child's reports until it ends, then reap it."""
    from meshsmooth.warmup import COMPILING

    try:
        for line in proc.stdout:
            if line.strip() == COMPILING:
                _WARM_UP_COMPILING.set()
    finally:
        proc.wait()


def kernel_warm_up():
    """The warm-up child, started on the first call of this server process; None where numba
    is off or ``MESHSMOOTH_NO_WARMUP`` is set."""
    with _WARM_UP_LOCK:
        if not _WARM_UP:
            from meshsmooth.warmup import start_warm_up

            proc = start_warm_up(report=True)
            if proc is not None:  # followed and reaped, whether or not a page asks
                threading.Thread(
                    target=_follow_warm_up, args=(proc,), name="meshsmooth-warmup-wait", daemon=True
                ).start()
            _WARM_UP.append(proc)
        return _WARM_UP[0]


def kernels_warming() -> bool:
    """Whether the warm-up child is still compiling (a first run may then take up to half a
    minute). False on a warm cache: the child then compiles nothing and says nothing."""
    proc = kernel_warm_up()
    return proc is not None and proc.poll() is None and _WARM_UP_COMPILING.is_set()
