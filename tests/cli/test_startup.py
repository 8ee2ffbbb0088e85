"""What a ``meshsmooth run`` process loads: the numba kernels it needs and no heavy module it does not use.

Each case runs the command in a real process on the built-in sample and counts, with numba's own
API (every :class:`numba.core.dispatcher.Dispatcher` alive at the end and its ``overloads``), the
compiled signatures the process loaded from numba's cache or compiled. Loading a kernel costs
5-10 ms once numba's first load has initialised its target (see docs/performance.md, "Start-up of a
command"); the bounds are the counts measured on the sample with a margin, so that a command which
starts loading kernels it does not run (both builds of one kernel, a whole family for one call)
fails here. The serial builds are fixed (``MESHSMOOTH_THREADS=1``) so that the count does not depend
on the load of the machine; no warm-up child is started on a fresh cache.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

_PROBE = r"""
import gc, json, sys
from meshsmooth.cli import main
rc = main(sys.argv[1:])
try:
    from numba.core.dispatcher import Dispatcher
except ImportError:
    Dispatcher = None
kernels = {}
if Dispatcher is not None:
    for obj in gc.get_objects():
        if isinstance(obj, Dispatcher) and obj.overloads:
            name = obj.py_func.__module__ + "." + obj.py_func.__qualname__
            kernels[name] = kernels.get(name, 0) + len(obj.overloads)
print(json.dumps({"rc": rc, "kernels": kernels, "modules": sorted(sys.modules)}))
"""

#: Compiled signatures per command on the built-in sample (measured: 19, 35, 14), with a margin.
_BOUNDS = {
    "single-label": ([], 22),
    "multilabel": (["--multilabel"], 40),
    "no-metrics": (["--no-metrics"], 16),
}

_NOT_IMPORTED = ("trimesh", "streamlit", "plotly", "pandas", "dask", "vtk", "open3d")


def _probe(args, tmp_path):
    env = {
        **os.environ,
        "PYTHONPATH": str(ROOT),
        "MESHSMOOTH_THREADS": "1",
        "MESHSMOOTH_NO_WARMUP": "1",
    }
    env.pop("MESHSMOOTH_NO_NUMBA", None)
    proc = subprocess.run(
        [sys.executable, "-c", _PROBE, "run", *args, "--out", str(tmp_path / "out"), "--quiet"],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["rc"] == 0, proc.stderr
    return report


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(_BOUNDS))
def test_run_loads_a_bounded_set_of_kernels_and_no_unused_heavy_module(case, tmp_path):
    pytest.importorskip("numba")
    args, bound = _BOUNDS[case]
    report = _probe(args, tmp_path)
    kernels = report["kernels"]
    loaded = sum(kernels.values())
    assert loaded > 0, "the command ran without any compiled kernel: numba is off in the child"
    listing = "\n".join(f"{n}: {c}" for n, c in sorted(kernels.items()))
    command = " ".join(["meshsmooth run", *args])
    assert loaded <= bound, f"`{command}` loaded {loaded} kernel signatures (at most {bound} expected):\n{listing}"
    # With MESHSMOOTH_THREADS=1 every kernel with two builds runs its serial one.
    parallel = sorted(n for n in kernels if n.endswith("_parallel"))
    assert not parallel, f"parallel builds loaded with one thread: {parallel}"
    heavy = sorted(m for m in _NOT_IMPORTED if m in report["modules"])
    assert not heavy, f"`{command}` imported modules it does not use: {heavy}"
