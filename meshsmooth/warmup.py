"""Compile the numba kernels ahead of their first use, in a low-priority background process.

numba compiles each kernel on its first call and keeps the machine code in its
on-disk cache, so only the first run after installing pays for it. That run is
long: measured on this project's 2-core machine with an empty ``NUMBA_CACHE_DIR``,
the first multi-label ``run_pipeline`` of the built-in sample takes 28-29 s,
all but half a second of it compiling, on one core (numba compiles one function
at a time). The kernels also come in two builds, serial and parallel
(:func:`meshsmooth.core.compiled.thread_count` picks one per call from the load), so a
later call on a quieter or busier machine could stall again while the other
build compiles.

:func:`start_warm_up` runs :func:`warm_up` in a child process at the lowest CPU
priority. It runs every compiled path once on small synthetic label maps, through
the public API (so the kernels get exactly the argument types the real calls
give them), serial builds first, then the parallel ones. The parent's own first
run, compiling in its pipeline order, finds in numba's cache whatever the child
has written by then, and the child starts with the stages the parent reaches
last (the single-label pipeline, whose measurement kernels the multi-label run
uses last). The app starts it once per server process; measured on the same
machine, the sample's first multi-label run started beside it took 16 s, and the
child had both builds of everything compiled 36 s after it started. In the app
in headless Chromium, the Smooth page's first chart came 18-19 s after the click
instead of 28-31 s. The app's child reports its first compile on a pipe
(``start_warm_up(report=True)``), and the Smooth page's first-run note shows only
then: on a warm cache the child compiles nothing and ends after 2-5 s of loading.

Nothing is written but numba's own cache; the maps are made here, no user data
is read. The child and the app compile the same kernels at the same time, which
numba's cache alone does not survive for two signatures of one kernel (the index
can come to name the wrong machine code); :mod:`meshsmooth.core.numba_cache` locks
each kernel's saves across processes. Set ``MESHSMOOTH_NO_WARMUP=1`` to keep
:func:`start_warm_up` from starting anything. ``python3 -m meshsmooth.warmup``
runs the same in the foreground (a server image, a shared install). The command
line starts the child only when it compiles (:func:`warm_up_on_first_compile`).
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np

from meshsmooth.core.compiled import threadsafe_layer
from meshsmooth.core.kernels import numba_enabled
from meshsmooth.core.numba_cache import locking_available, on_kernel_compile
from meshsmooth.io.nifti import load_labels
from meshsmooth.pipeline import run_pipeline
from meshsmooth.smoothing.methods import SMOOTHING_METHODS
from meshsmooth.viz import decimate_for_display

__all__ = ["ENV_DISABLE", "COMPILING", "warm_up", "start_warm_up", "warm_up_threads", "warm_up_on_first_compile"]

ENV_DISABLE = "MESHSMOOTH_NO_WARMUP"
_THREADS_ENV = "MESHSMOOTH_THREADS"


def warm_up_threads() -> tuple:
    """The ``MESHSMOOTH_THREADS`` values whose kernel builds this machine can choose:
    ``(1,)`` (serial) and, with two or more cores and a thread-safe numba threading
    layer, ``2`` (parallel)."""
    if (os.cpu_count() or 1) >= 2 and threadsafe_layer():
        return (1, 2)
    return (1,)


def _compact_map() -> np.ndarray:
    """A BraTS-like 22^3 map (labels 1, 2, 3, 4 nested, a few one-voxel specks)."""
    g = np.indices((22, 22, 22)).astype(np.float64) - 10.5
    r = np.sqrt((g**2).sum(0))
    lab = np.zeros((22, 22, 22), np.uint8)
    lab[r < 9.5] = 2
    lab[r < 6.5] = 4
    lab[r < 3.5] = 1
    lab[(g[0] > 2) & (g[1] > 0) & (r < 8.0) & (lab == 2)] = 3
    lab[3, 11, 11] = 1  # specks: one inside edema, one in the background
    lab[11, 11, 20] = 4
    return lab


# Seeds of the noisy maps: both send the multi-label smoothing through its crossing repair
# and its local re-test (``tests/test_warmup.py`` checks that they do; with the relaxation
# and hold of the multi-label smoothing, seeds 5 and 0 leave no crossing to repair).
_NOISY_SEEDS = (2, 6)


def _noisy_map(seed: int) -> np.ndarray:
    """A 9^3 map of uniform label noise: labels touch at edges and corners everywhere,
    which is what sends the multi-label smoothing through its crossing repair."""
    rng = np.random.default_rng(seed)
    lab = rng.integers(0, 5, size=(9, 9, 9)).astype(np.uint8)
    lab[rng.random(lab.shape) < 0.3] = 0
    return lab


def _nifti_bytes(lab: np.ndarray, dtype) -> bytes:
    import gzip

    import nibabel as nib

    aff = np.diag([-1.0, -1.0, 1.0, 1.0])
    img = nib.Nifti1Image(lab.astype(dtype), aff)
    img.set_sform(aff, code=1)
    return gzip.compress(img.to_bytes(), mtime=0)


def _workload(check) -> None:
    """Every compiled path once, at the current ``MESHSMOOTH_THREADS``; ``check()``
    is called before each step."""
    # BraTS files store float32 labels (the streamed float path); uint8 as written by us.
    check()
    vol = load_labels(_nifti_bytes(_compact_map(), np.float32), name="warmup")
    load_labels(_nifti_bytes(_compact_map(), np.uint8), name="warmup")
    # The single-label pipeline first: its measurement kernels are the ones a
    # multi-label run in the parent process reaches last.
    check()
    res = run_pipeline(vol)
    check()
    run_pipeline(vol, multilabel=True)
    check()
    for seed in _NOISY_SEEDS:
        check()
        noisy = load_labels(_nifti_bytes(_noisy_map(seed), np.uint8), name="warmup-noisy")
        run_pipeline(noisy, multilabel=True)
    for method in SMOOTHING_METHODS:
        if method != "taubin":
            check()
            run_pipeline(vol, method=method, iterations=3, selection=["whole_tumor"])
    item = next(iter(res.items.values()))
    decimate_for_display(item.smoothed.vertices, item.smoothed.faces, max_faces=200)


def _keep_going() -> None:
    pass


def warm_up(threads=None, *, check=_keep_going) -> bool:
    """Run every compiled path of meshsmooth once, so numba's on-disk cache holds it.

    Parameters
    ----------
    threads : sequence of int, optional
        ``MESHSMOOTH_THREADS`` values to run under, in order (1 compiles the serial
        builds, 2 or more the parallel ones); default :func:`warm_up_threads`.
        The variable is restored afterwards.
    check : callable, optional
        Called before each step; it may raise to stop (the background child stops
        this way once the process that started it has gone).

    Returns
    -------
    bool
        False where numba is off (``MESHSMOOTH_NO_NUMBA``) or not installed: there
        is nothing to compile.
    """
    if not numba_enabled():
        return False
    saved = os.environ.get(_THREADS_ENV)
    try:
        for t in warm_up_threads() if threads is None else threads:
            os.environ[_THREADS_ENV] = str(int(t))
            _workload(check)
    finally:
        if saved is None:
            os.environ.pop(_THREADS_ENV, None)
        else:
            os.environ[_THREADS_ENV] = saved
    return True


def start_warm_up(*, report: bool = False):
    """Start :func:`warm_up` in a child process at the lowest CPU priority.

    Parameters
    ----------
    report : bool, default: False
        Give the child a pipe as its standard output: it writes the line
        ``compiling`` there when it first compiles a kernel, and nothing on a warm
        cache, where it only loads what is cached and ends in a few seconds (the
        app says a first run will be slow only then).

    Returns
    -------
    subprocess.Popen or None
        The child (its output discarded unless ``report``), or None where ``MESHSMOOTH_NO_WARMUP`` is
        set, numba is off, or cache saves cannot be locked across processes (no
        ``fcntl``: see :mod:`meshsmooth.core.numba_cache`). The child is in the
        caller's process group, so stopping the caller from its terminal stops it
        too; stopped otherwise, the caller leaves a child that ends once the step
        it is in is done.
    """
    # Without flock, two processes saving one kernel could corrupt numba's cache
    # (meshsmooth.core.numba_cache): no child there.
    if os.environ.get(ENV_DISABLE, "").strip() not in ("", "0") or not numba_enabled() or not locking_available():
        return None
    # Run from the folder that holds this package, so the child imports this same
    # meshsmooth whether it is installed or only on the caller's path (`streamlit run`
    # adds the app's folder).
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    return subprocess.Popen(
        [sys.executable, "-m", "meshsmooth.warmup", str(os.getpid())],
        cwd=here,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE if report else subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        close_fds=True,
        text=report or None,
    )


#: The line the background child writes to its standard output at its first compile.
COMPILING = "compiling"

_FIRST_COMPILE = {"registered": False, "child": None}


def warm_up_on_first_compile(notify=None, *, start_child: bool = True) -> bool:
    """Start :func:`start_warm_up`'s child when this process first compiles a meshsmooth kernel.

    For a short-lived process such as a command-line run: on a warm cache nothing
    compiles and nothing starts; on a fresh install the child compiles the kernels
    this process reaches later while it compiles the ones it needs now, on the
    other core. Measured on this project's 2-core machine with an empty cache, a
    multi-label ``meshsmooth run`` of BraTS pat0001 took 21-24 s with the child and
    35-37 s without it (14 against 17.5 s single-label).

    Parameters
    ----------
    notify : callable(started: bool), optional
        Called once, at that first compile (in the compiling thread), with whether a
        child was started; the command line prints a line saying why the run waits.
    start_child : bool, default: True
        False: only ``notify`` (a batch worker, whose siblings already use the cores).

    Returns
    -------
    bool
        Whether the listener is registered (False where numba is off or missing).
        Registering twice in one process does nothing more.
    """
    if not numba_enabled():
        return False
    if _FIRST_COMPILE["registered"]:
        return True

    def first_compile(_dispatcher):
        if _FIRST_COMPILE["child"] is not None:
            return
        _FIRST_COMPILE["child"] = False  # once, whatever follows
        try:
            child = start_warm_up() if start_child else None
        except OSError:  # no process could be started: compile on alone
            child = None
        _FIRST_COMPILE["child"] = child or False
        if child is not None:  # reaped when it ends, in a process that lives on
            import threading

            threading.Thread(target=child.wait, name="meshsmooth-warmup-wait", daemon=True).start()
        if notify is not None:
            notify(child is not None)

    on_kernel_compile(first_compile)
    _FIRST_COMPILE["registered"] = True
    return True


def _cache_folder() -> str:
    """Where numba keeps the compiled code of one meshsmooth kernel (its cache locator's
    choice: ``NUMBA_CACHE_DIR``, the module's ``__pycache__``, or numba's user folder)."""
    try:
        from meshsmooth.metrics.distance_kernels import triangle_soup

        return str(triangle_soup._cache.cache_path)
    except Exception:  # numba internals moved
        return os.environ.get("NUMBA_CACHE_DIR") or "numba's cache folder"


def _main(argv=None) -> int:
    """``python3 -m meshsmooth.warmup``: compile everything in the foreground, saying so on
    stderr. With a process id (how :func:`start_warm_up` starts it): the background
    child, at the lowest priority, stopping once that process has gone; its only
    output is the line :data:`COMPILING` on its standard output at its first compile."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv:
        import time

        print(
            "meshsmooth.warmup: compiling every numba kernel, serial and parallel builds "
            "(about a minute on 2 cores; once per install)",
            file=sys.stderr,
            flush=True,
        )
        t0 = time.perf_counter()
        if not warm_up():
            print(
                "meshsmooth.warmup: numba is switched off (MESHSMOOTH_NO_NUMBA) or not installed: nothing to compile",
                file=sys.stderr,
            )
            return 0
        print(
            f"meshsmooth.warmup: done in {time.perf_counter() - t0:.0f} s; numba's cache of the "
            f"compiled code is in {_cache_folder()}",
            file=sys.stderr,
        )
        return 0
    try:
        os.nice(19)
    except (AttributeError, OSError):
        pass
    # The starter's pid comes as the argument: by the time this runs it may have gone.
    parent = int(argv[0])

    def parent_alive():
        # An orphan is re-parented (to init or a subreaper): the app server that
        # started this child has stopped, so nobody waits for what it compiles.
        if os.getppid() != parent:
            raise SystemExit(0)

    def say_compiling(_):
        try:
            print(COMPILING, flush=True)  # to the starter's pipe, or to nothing
        except (OSError, ValueError):  # the reader has gone
            pass

    warm_up_on_first_compile(say_compiling, start_child=False)
    warm_up(check=parent_alive)
    return 0


if __name__ == "__main__":
    sys.exit(_main())
