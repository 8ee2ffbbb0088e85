"""The switch between the compiled (numba) kernels and their NumPy twins, and their threads.

Every kernel of the package follows one switch: the environment variable
``MESHSMOOTH_NO_NUMBA=1`` (or a numba that does not import) selects the NumPy
twins, which give the same results. Each parallel kernel exists in a serial and a
parallel build; :func:`thread_count` picks one per call from the cores free at
that instant (``MESHSMOOTH_THREADS`` overrides). numba itself is imported only by
the ``_kernels`` modules, on the first call that takes the compiled path.
"""

from __future__ import annotations

import functools
import os
import time
import types

from meshsmooth.core.errors import ParameterError
from meshsmooth.core.numba_cache import install as install_cache_guard

__all__ = [
    "JIT_OPTIONS",
    "numba_disabled_by_env",
    "numba_available",
    "numba_selected",
    "thread_count",
    "threadsafe_layer",
    "map_in_threads",
    "choose_build",
    "jit_serial_and_parallel",
    "install_cache_guard",
]

#: Options of every kernel: compiled once and cached on disk, running without the GIL.
JIT_OPTIONS = dict(cache=True, nogil=True)


def numba_disabled_by_env() -> bool:
    return os.environ.get("MESHSMOOTH_NO_NUMBA", "").strip().lower() not in ("", "0", "false", "no")


def _runnable_elsewhere() -> int | None:
    """One reading: runnable threads outside this process now, or None where unknown."""
    try:
        with open("/proc/loadavg") as fh:
            running = int(fh.read().split()[3].split("/")[0])
        own = 0
        for tid in os.listdir("/proc/self/task"):
            try:
                with open(f"/proc/self/task/{tid}/stat") as fh:
                    if fh.read().rsplit(")", 1)[1].split()[0] == "R":
                        own += 1
            except (OSError, IndexError):
                continue
    except (OSError, ValueError, IndexError):
        return None
    return max(0, running - max(own, 1))


_BUSY_CACHE = [float("-inf"), None]  # [monotonic time of the reading, value]


_BUSY_TTL_S = 1.0


_BUSY_SAMPLES = 4


def _busy_elsewhere() -> int | None:
    """Threads of other processes that are runnable right now, or None where that is unknown.

    From Linux's ``/proc/loadavg`` (its fourth field counts the runnable threads
    of the whole system at this instant) minus this process's own runnable
    threads (``/proc/self/task/*/stat``), so numba workers still spinning after
    the previous call are not mistaken for a competing job. The least of a few
    readings 0.5 ms apart, so a kernel thread waking for a moment does not
    count; kept for one second, so calls in a loop read it once.
    """
    now = time.monotonic()
    if now - _BUSY_CACHE[0] < _BUSY_TTL_S:
        return _BUSY_CACHE[1]
    best = None
    for k in range(_BUSY_SAMPLES):
        if k:
            time.sleep(0.0005)
        r = _runnable_elsewhere()
        if r is None:
            best = None
            break
        best = r if best is None else min(best, r)
        if best == 0:
            break
    _BUSY_CACHE[0], _BUSY_CACHE[1] = time.monotonic(), best
    return best


@functools.lru_cache(maxsize=1)
def threadsafe_layer() -> bool:
    """Whether numba's parallel kernels may run from several Python threads at once.

    The app's sessions are threads of one server, so two parallel kernels can
    launch together. numba's ``workqueue`` threading layer (its last resort when
    neither TBB nor OpenMP loads) aborts the process on such a launch; ``omp`` and
    ``tbb`` do not. Unless ``NUMBA_THREADING_LAYER`` says otherwise, numba is told
    to pick only one of those two (``"threadsafe"``), and the parallel kernels are
    used only where one of them loads. Decided once, before the first parallel
    launch (numba fixes its layer then).
    """
    import importlib

    try:
        import numba
    except ImportError:
        return False
    chosen = os.environ.get("NUMBA_THREADING_LAYER", "").strip().lower()
    if chosen == "workqueue":
        return False
    if chosen in ("", "default"):
        numba.config.THREADING_LAYER = "threadsafe"
    for pool in ("omppool", "tbbpool"):
        try:
            importlib.import_module("numba.np.ufunc." + pool)
        except Exception:  # ImportError, or a TBB library of the wrong version
            continue
        return True
    return False


def thread_count() -> int:
    """Threads the numba kernels use for the next call (1 means the serial kernels).

    ``MESHSMOOTH_THREADS`` (an integer >= 1) decides if set. Otherwise the cores
    that no other process is using at this instant (:func:`_busy_elsewhere`;
    where that is unknown, the 1-minute load average stands in for it), and
    the serial kernels when that leaves one core or none. A parallel step
    waits at its barrier for a descheduled thread: measured on this project's
    2-core machine, 30 steps on 1M vertices took 0.20 s on 2 threads and
    0.46 s serial when idle, but 0.65 s vs 0.47 s beside one busy process.
    Always 1 where numba has no thread-safe threading layer (:func:`threadsafe_layer`).
    """
    if not threadsafe_layer():
        return 1
    env = os.environ.get("MESHSMOOTH_THREADS", "").strip()
    cores = os.cpu_count() or 1
    if env:
        try:
            return max(1, min(int(env), cores))
        except ValueError:
            pass
    if cores <= 1:
        return 1
    busy = _busy_elsewhere()
    if busy is None:
        try:
            busy = int(os.getloadavg()[0])
        except (AttributeError, OSError):
            busy = 0
    free = cores - busy
    return free if free >= 2 else 1


def map_in_threads(fn, items, *, name: str):
    """``fn`` of each item, yielded in order: two (or more) at a time in threads where
    :func:`thread_count` sees the free cores, else one after another, each computed
    only when the caller asks for it. For work that releases the GIL (the compiled
    kernels do); ``name`` prefixes the worker threads' names."""
    from concurrent.futures import ThreadPoolExecutor

    items = list(items)
    workers = min(len(items), thread_count())
    if workers <= 1:
        yield from map(fn, items)
        return
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix=name) as pool:
        yield from pool.map(fn, items)


def choose_build(serial, parallel):
    """``serial`` or ``parallel`` (two builds of one kernel, or two namespaces of them) for
    the next call, as :func:`thread_count` decides; numba's thread count is set to match."""
    t = thread_count()
    if t <= 1:
        return serial
    import numba

    numba.set_num_threads(min(t, numba.config.NUMBA_NUM_THREADS))
    return parallel


@functools.lru_cache(maxsize=1)
def numba_available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def numba_selected(backend: str) -> bool:
    """Resolve a ``backend`` option ("auto", "numba", "numpy") to a yes/no.

    ``"auto"`` follows ``MESHSMOOTH_NO_NUMBA`` as the smoothing kernels do (set:
    NumPy); an explicit ``"numba"`` is honoured where numba imports.
    """
    if backend not in ("auto", "numba", "numpy"):
        raise ParameterError(f"backend must be 'auto', 'numba' or 'numpy', got {backend!r}")
    if backend == "numba" and not numba_available():
        raise ParameterError("backend='numba' was asked for but numba is not installed; use 'auto' or 'numpy'")
    if backend == "auto":
        return not numba_disabled_by_env() and numba_available()
    return backend == "numba"


def jit_serial_and_parallel(fn):
    """Serial and parallel builds of ``fn`` under distinct qualified names: numba's
    on-disk cache keys on the name and source line, not on ``parallel``, and would
    otherwise hand one build's code to the other."""
    import numba

    out = []
    for suffix, parallel in (("_serial", False), ("_parallel", True)):
        g = types.FunctionType(fn.__code__, fn.__globals__, fn.__name__ + suffix, fn.__defaults__, fn.__closure__)
        g.__qualname__ = fn.__qualname__ + suffix
        g.__doc__ = fn.__doc__
        out.append(numba.njit(parallel=parallel, **JIT_OPTIONS)(g))
    return out
