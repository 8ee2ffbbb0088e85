"""The benchmark helpers: timing bookkeeping, peak memory, tables, and run_all's collection."""

import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[2] / "benchmarks"
sys.path.insert(0, str(BENCH))

import _common  # noqa: E402
import run_all  # noqa: E402


def test_time_call_counts_runs_and_keeps_the_first_call_apart():
    calls = []
    t = _common.time_call(lambda: calls.append(1), runs=4, warmup=2)
    assert len(calls) == 6 and len(t.times_s) == 4 and len(t.cpu_s) == 4
    assert t.min_s <= t.median_s and t.first_s >= 0
    with pytest.raises(ValueError, match="runs and warmup must be >= 1"):
        _common.time_call(lambda: None, runs=0)


def test_time_interleaved_alternates():
    order = []
    out = _common.time_interleaved({"a": lambda: order.append("a"), "b": lambda: order.append("b")}, runs=3, warmup=1)
    assert order == ["a", "b"] * 4
    assert set(out) == {"a", "b"} and all(len(t.times_s) == 3 for t in out.values())


def test_peak_rss_sees_a_large_allocation():
    size = 64 << 20

    def allocate():
        a = np.ones(size // 8)  # touched, so resident
        return float(a[::4096].sum())

    peak, how = _common.measure_peak_rss(allocate)
    assert how in ("VmHWM", "psutil-sampled")
    assert peak >= 0.8 * size / _common.MIB


def test_peak_traced_counts_numpy_allocations():
    peak = _common.measure_peak_traced(lambda: np.ones((10 << 20) // 8).sum())
    assert 9.5 <= peak <= 12


def test_format_table_aligns_numbers_right_and_text_left():
    text = _common.format_table(
        [{"a": "x", "b": 1.23456, "c": "0.5x", "d": 12345}, {"a": "longer", "b": None, "c": "1.0x", "d": 1}],
        ["a", ("b", "B (s)", ".2f"), "c", "d"],
        title="T",
    )
    lines = text.splitlines()
    assert lines[0] == "**T**"
    assert lines[2] == "| a      | B (s) |    c |      d |"
    assert lines[3] == "| ------ | ----: | ---: | -----: |"
    assert lines[4] == "| x      |  1.23 | 0.5x | 12,345 |"
    assert lines[5] == "| longer |     - | 1.0x |      1 |"


def test_find_scripts_puts_the_preferred_order_first(tmp_path):
    for name in ("bench_zeta.py", "bench_pipeline.py", "bench_alpha.py", "bench_smoothing.py", "helper.py"):
        (tmp_path / name).write_text("")
    names = [p.name for p in run_all.find_scripts(tmp_path)]
    assert names == ["bench_smoothing.py", "bench_pipeline.py", "bench_alpha.py", "bench_zeta.py"]


def test_run_script_falls_back_when_quick_is_rejected(tmp_path, monkeypatch, capsys):
    script = tmp_path / "bench_strict.py"
    script.write_text(
        "import argparse\nap = argparse.ArgumentParser()\nap.add_argument('--n')\nprint('args', ap.parse_args())\n"
    )
    monkeypatch.setattr(run_all, "ROOT", tmp_path)
    res = run_all.run_script(script, quick=True)
    assert res["rc"] == 0 and "args Namespace(n=None)" in res["output"]
    assert res["command"].endswith("bench_strict.py")
    md = run_all.format_results([res], quick=True, started="now", machine="m")
    assert "| `bench_strict.py` | ok |" in md and "## bench_strict.py" in md
