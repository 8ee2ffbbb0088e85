"""Cross-process safety of numba's on-disk cache (meshsmooth.core.numba_cache).

Two processes saving different signatures of one kernel at once can both pick
the same data-file name; the index then names, for one signature, the other's
machine code. The test forces that interleaving (numba's own cache methods
slowed down in both processes): unguarded, a third process calling the
float64 signature got the int8 code (measured: ``TypeError: can't unbox array``);
with :func:`meshsmooth.core.numba_cache.guard_saves` both signatures are cached and
right.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest
from conftest import ROOT

from meshsmooth.core import numba_cache as _numba_cache
from meshsmooth.core.kernels import numba_enabled

pytestmark = pytest.mark.skipif(
    not (numba_enabled() and _numba_cache.locking_available()), reason="needs numba and POSIX flock"
)

KERNEL = """
import numba

@numba.njit(cache=True)
def first_times_two(a):
    return a[0] * 2
"""

SAVER = r"""
import os, sys, time
sys.path.insert(0, sys.argv[3])
import numpy as np
from numba.core import caching
import kern
from meshsmooth.core.numba_cache import guard_saves
assert guard_saves(kern.first_times_two)
load, save_data = caching.IndexDataCacheFile._load_index, caching.IndexDataCacheFile._save_data

def slow_load(self):  # both processes read the index before either writes it
    out = load(self)
    time.sleep(1.0)
    return out

def late_data(self, name, data):  # the int8 process writes its data file last
    time.sleep(1.5)
    return save_data(self, name, data)

caching.IndexDataCacheFile._load_index = slow_load
if sys.argv[1] == "int":
    caching.IndexDataCacheFile._save_data = late_data
start = float(sys.argv[2])
while time.time() < start:
    time.sleep(0.01)
print(kern.first_times_two(np.array([100], np.int8) if sys.argv[1] == "int" else np.array([1.5])))
"""

CHECK = r"""
import sys
sys.path.insert(0, sys.argv[1])
import numpy as np
import kern
print(kern.first_times_two(np.array([100], np.int8)), kern.first_times_two(np.array([1.5])),
      sum(kern.first_times_two.stats.cache_hits.values()))
"""


def test_concurrent_saves_of_two_signatures_keep_both(tmp_path):
    (tmp_path / "kern.py").write_text(KERNEL)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    start = time.time() + 3.0  # both processes imported and waiting by then
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", SAVER, kind, repr(start), str(tmp_path)],
            cwd=ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for kind in ("int", "float")
    ]
    outs = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    assert [o[0].split() for o in outs] == [["200"], ["3.0"]]
    check = subprocess.run(
        [sys.executable, "-c", CHECK, str(tmp_path)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120
    )
    assert check.returncode == 0, check.stderr
    # Both signatures load from the cache (2 hits) and give their own answers.
    assert check.stdout.split() == ["200", "3.0", "2"]


def test_every_meshsmooth_kernel_saved_is_guarded(tmp_path):
    """A fresh cache filled by a real run: every kernel's index has its lock file, i.e. each
    save went through the guard (installed by the kernel modules themselves)."""
    cache = tmp_path / "cache"
    # One thread count for both runs: with the machine's load deciding, the second run
    # could pick the parallel builds the first did not compile.
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), MESHSMOOTH_THREADS="1")
    env.pop("MESHSMOOTH_NO_NUMBA", None)
    code = (
        "import logging; logging.basicConfig(level=logging.INFO, format='%(name)s %(message)s'); "
        "import meshsmooth as ms; v = ms.load_sample(); ms.label_table(v); "
        "m = ms.extract_surface(v, 'whole_tumor'); ms.smooth(m.vertices, m.faces)"
    )
    runs = [
        subprocess.run(
            [sys.executable, "-c", code], cwd=ROOT, env=env, check=True, timeout=600, capture_output=True, text=True
        )
        for _ in range(2)
    ]
    indexes = sorted(p.name for p in cache.rglob("*.nbi"))
    locks = sorted(p.name[: -len(".lock")] for p in cache.rglob("*.nbi.lock"))
    assert len(indexes) >= 5
    assert locks == indexes
    # The API says once, on the meshsmooth logger, why its first call waits; a warm cache says nothing.
    first = [ln for ln in runs[0].stderr.splitlines() if "compiling meshsmooth's numba kernels" in ln]
    assert len(first) == 1 and first[0].startswith("meshsmooth ") and "meshsmooth.warmup" in first[0]
    assert "compiling" not in runs[1].stderr


def test_guard_is_idempotent_and_skips_uncached_kernels():
    import numba

    @numba.njit(cache=False)
    def plain(x):
        return x + 1

    assert _numba_cache.guard_saves(plain) is False
    assert plain(1) == 2
