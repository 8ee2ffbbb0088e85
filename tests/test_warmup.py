"""The kernel warm-up (meshsmooth.warmup): after it, a real run compiles nothing.

The main test compiles every serial kernel build into an empty numba cache in a
child process, then runs the multi-label and single-label pipelines on the
built-in sample (and on the real BraTS cases where present) in a fresh process
with that cache, recording numba's compile events: a meshsmooth kernel compiled
there is one the warm-up does not reach (a new kernel, or a new argument type),
and the app's first run would pay for it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from conftest import BRATS_CASES, BRATS_DIR, ROOT

from meshsmooth import warmup
from meshsmooth.core.kernels import numba_enabled

needs_numba = pytest.mark.skipif(not numba_enabled(), reason="numba is not installed or is switched off")

_COMPILED_BY_RUN = r"""
import json, sys
from numba.core import event
import meshsmooth as ms

names = []

class Listener(event.Listener):
    def on_start(self, ev):
        f = ev.data["dispatcher"].py_func
        names.append(f"{f.__module__}.{f.__qualname__}")

    def on_end(self, ev):
        pass

event.register("numba:compile", Listener())
for path in sys.argv[2:]:
    vol = ms.load_sample() if path == "sample" else ms.load_labels(path)
    if sys.argv[1] == "label-table":
        ms.label_table(vol)
        continue
    ms.run_pipeline(vol, multilabel=True)
    ms.run_pipeline(vol)
print(json.dumps(sorted(set(n for n in names if n.startswith("meshsmooth")))))
"""


def _env(cache_dir, **extra):
    env = {k: v for k, v in os.environ.items() if k not in ("MESHSMOOTH_NO_NUMBA", "MESHSMOOTH_NO_WARMUP")}
    env.update(NUMBA_CACHE_DIR=str(cache_dir), **extra)
    return env


@needs_numba
@pytest.mark.slow
def test_after_the_warm_up_a_real_run_compiles_nothing(tmp_path):
    cache = tmp_path / "numba-cache"
    env = _env(cache, MESHSMOOTH_THREADS="1")
    # Both builds (as `python3 -m meshsmooth.warmup` does), so the background child below finds
    # everything it runs cached.
    subprocess.run(
        [sys.executable, "-c", "from meshsmooth.warmup import warm_up; assert warm_up()"],
        cwd=ROOT,
        env=env,
        check=True,
        timeout=600,
    )
    assert any(cache.rglob("*.nbi")), "the warm-up wrote nothing to numba's cache"
    # On this warm cache the app's reporting child compiles nothing, so says nothing, and ends.
    out = subprocess.run(
        [sys.executable, "-c", _REPORTING_CHILD],
        cwd=ROOT,
        env=env,
        check=True,
        timeout=600,
        capture_output=True,
        text=True,
    )
    assert out.stdout.split("\n")[-2] == "child said '' and exited 0", out.stdout
    # The real cases where present (they reach paths the sample does not); the sample always.
    cases = ["sample"] + [str(p) for p in (BRATS_DIR / c / "OTMultiClass.nii.gz" for c in BRATS_CASES) if p.exists()]
    out = subprocess.run(
        [sys.executable, "-c", _COMPILED_BY_RUN, "pipelines", *cases],
        cwd=ROOT,
        env=env,
        check=True,
        timeout=600,
        capture_output=True,
        text=True,
    )
    compiled = json.loads(out.stdout.strip().splitlines()[-1])
    assert compiled == [], f"compiled on first use although the warm-up ran: {compiled}"


@needs_numba
def test_the_warm_up_noisy_maps_go_through_the_crossing_repair(monkeypatch):
    """The noisy maps are the warm-up's only way into the crossing repair and its local
    re-test (``_crossings_near``: the face-box grid around the changed faces), which real
    BraTS runs reach. A change to the smoothing can leave a seed without crossings (the slow
    test above then names the kernels it compiled); this test says so directly."""
    import numpy as np

    from meshsmooth.io.nifti import load_labels
    from meshsmooth.multilabel import crossings
    from meshsmooth.pipeline import run_pipeline

    calls = []
    real = crossings._crossings_near

    def counted(*args):
        calls.append(1)
        return real(*args)

    monkeypatch.setattr(crossings, "_crossings_near", counted)
    for seed in warmup._NOISY_SEEDS:
        before = len(calls)
        vol = load_labels(warmup._nifti_bytes(warmup._noisy_map(seed), np.uint8), name="noisy")
        run_pipeline(vol, multilabel=True)
        assert len(calls) > before, f"seed {seed}: no crossing repaired and tested again locally"


_REPORTING_CHILD = r"""
from meshsmooth.warmup import start_warm_up
p = start_warm_up(report=True)
said = p.stdout.read()
p.wait()
print(f"child said {said!r} and exited {p.returncode}")
"""


@needs_numba
def test_the_reporting_child_says_when_it_compiles(tmp_path):
    """The app shows its first-run note only once its warm-up child says it compiles: on an
    empty cache it says so within seconds (the warm case is in the slow test above)."""
    script = (
        "import time; from meshsmooth.warmup import start_warm_up; p = start_warm_up(report=True); "
        "t = time.time(); line = p.stdout.readline(); print(repr(line), round(time.time() - t, 1)); "
        "p.kill(); p.wait()"
    )
    out = subprocess.run(
        [sys.executable, "-c", script],
        cwd=ROOT,
        env=_env(tmp_path / "numba-cache"),
        check=True,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.stdout.startswith("'compiling\\n'"), out.stdout


@needs_numba
@pytest.mark.slow
def test_an_empty_cache_does_compile(tmp_path):
    """The check above can fail: with an empty cache, loading the sample and counting its
    labels compiles kernels, and the listener sees them."""
    env = _env(tmp_path / "numba-cache", MESHSMOOTH_THREADS="1")
    out = subprocess.run(
        [sys.executable, "-c", _COMPILED_BY_RUN, "label-table", "sample"],
        cwd=ROOT,
        env=env,
        check=True,
        timeout=600,
        capture_output=True,
        text=True,
    )
    compiled = json.loads(out.stdout.strip().splitlines()[-1])
    assert "meshsmooth.core._voxel_kernels.label_stats" in compiled


@needs_numba
def test_warm_up_restores_the_thread_setting(monkeypatch):
    monkeypatch.setenv("MESHSMOOTH_THREADS", "2")
    seen = []

    def check():
        seen.append(os.environ["MESHSMOOTH_THREADS"])
        raise RuntimeError("stop here")

    with pytest.raises(RuntimeError, match="stop here"):
        warmup.warm_up(threads=(1,), check=check)
    assert seen == ["1"]
    assert os.environ["MESHSMOOTH_THREADS"] == "2"
    monkeypatch.delenv("MESHSMOOTH_THREADS")
    with pytest.raises(RuntimeError):
        warmup.warm_up(threads=(1,), check=check)
    assert "MESHSMOOTH_THREADS" not in os.environ


def test_nothing_starts_where_switched_off(monkeypatch):
    monkeypatch.setenv("MESHSMOOTH_NO_WARMUP", "1")
    assert warmup.start_warm_up() is None
    monkeypatch.delenv("MESHSMOOTH_NO_WARMUP")
    monkeypatch.setenv("MESHSMOOTH_NO_NUMBA", "1")
    assert warmup.start_warm_up() is None
    assert warmup.warm_up() is False


def test_warm_up_threads_are_builds_this_machine_can_choose():
    threads = warmup.warm_up_threads()
    assert threads[0] == 1
    assert set(threads) <= {1, 2}
    if (os.cpu_count() or 1) < 2:
        assert threads == (1,)


@needs_numba
def test_the_background_child_stops_once_its_parent_has_gone(tmp_path):
    """The child started by a process that then exits stops after its current step
    instead of compiling on for a minute with nobody waiting."""
    script = "import sys; from meshsmooth.warmup import start_warm_up; p = start_warm_up(); print(p.pid, flush=True)"
    env = _env(tmp_path / "numba-cache")
    out = subprocess.run(
        [sys.executable, "-c", script], cwd=ROOT, env=env, check=True, capture_output=True, text=True, timeout=60
    )
    pid = int(out.stdout.split()[0])
    import time

    deadline = time.time() + 120
    while time.time() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            break
        # A zombie (exited, not yet reaped by init) counts as gone.
        try:
            with open(f"/proc/{pid}/stat") as fh:
                if fh.read().rsplit(")", 1)[1].split()[0] == "Z":
                    break
        except OSError:
            break
        time.sleep(0.2)
    else:
        pytest.fail("the warm-up child was still running 2 minutes after its parent exited")


_FIRST_COMPILE_PROBE = r"""
import sys
import numpy as np
from meshsmooth import warmup
from meshsmooth.cli import commands as cli
from meshsmooth.core.kernels import index_range

if sys.argv[1] == "batch-worker":
    from meshsmooth.batch.runner import _init_worker

    _init_worker(True)
else:
    cli._compile_in_background(quiet=sys.argv[1] == "quiet")
index_range(np.arange(5, dtype=np.int64))  # compiles one small kernel on an empty cache
child = warmup._FIRST_COMPILE["child"]
print("child", child.pid if child else None, flush=True)
if child:
    child.kill()
    child.wait()
"""


@needs_numba
def test_a_command_line_run_that_compiles_says_so_and_compiles_the_rest_alongside(tmp_path):
    """The command line's first run on a fresh install prints why it waits and starts the
    warm-up child at its first compile; on a warm cache it prints nothing and starts nothing."""
    env = _env(tmp_path / "numba-cache")

    def probe(mode):
        out = subprocess.run(
            [sys.executable, "-c", _FIRST_COMPILE_PROBE, mode],
            cwd=ROOT,
            env=env,
            check=True,
            capture_output=True,
            text=True,
            timeout=120,
        )
        return out.stdout.split()[-1], out.stderr

    child, err = probe("loud")
    assert child != "None", "no warm-up child started at the first compile"
    assert "compiling the numba kernels on their first use" in err
    assert "a background process compiles the rest" in err
    child, err = probe("loud")  # the kernel is in the cache now
    assert child == "None"
    assert "compiling" not in err

    env["NUMBA_CACHE_DIR"] = str(tmp_path / "other-cache")
    child, err = probe("quiet")
    assert child != "None"
    assert err == ""


@needs_numba
def test_a_batch_worker_that_compiles_says_so_and_starts_no_child(tmp_path):
    env = _env(tmp_path / "numba-cache")
    out = subprocess.run(
        [sys.executable, "-c", _FIRST_COMPILE_PROBE, "batch-worker"],
        cwd=ROOT,
        env=env,
        check=True,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.stdout.split()[-1] == "None"
    assert "meshsmooth batch: worker" in out.stderr and "compiling the numba kernels" in out.stderr


def test_the_foreground_command_says_what_it_does(monkeypatch, capsys):
    """``python3 -m meshsmooth.warmup`` (no process id) reports on stderr; with numba off
    there is nothing to compile, and it says so."""
    monkeypatch.setenv("MESHSMOOTH_NO_NUMBA", "1")
    assert warmup._main([]) == 0
    err = capsys.readouterr().err
    assert "compiling every numba kernel" in err and "nothing to compile" in err
