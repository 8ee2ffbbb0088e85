"""bench_multilabel_scaling.py's arguments, its Slicer-like process and its linear fit (no timing asserted)."""

import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[2] / "benchmarks"
sys.path.insert(0, str(BENCH))

import bench_multilabel_scaling as bench  # noqa: E402
import stress_maps  # noqa: E402


def test_runs_below_one_are_refused(capsys):
    with pytest.raises(SystemExit) as exc:
        bench.main(["--runs", "0"])
    assert exc.value.code == 2
    assert "--runs must be >= 1, got 0" in capsys.readouterr().err


def test_slicer_like_process_writes_one_binary_stl_per_label(tmp_path):
    m = stress_maps.stress_map(1, scale=0.2, seed=1)
    path = m.save_nifti(tmp_path / "map.nii.gz")
    out = tmp_path / "out"
    r = subprocess.run(
        [sys.executable, str(BENCH / "bench_multilabel_scaling.py"), "--slicer-like-process", str(path), str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    files = sorted(p.name for p in out.iterdir())
    assert files == [f"label_{v}.stl" for v in m.label_values]
    for name in files:
        data = (out / name).read_bytes()
        (n,) = struct.unpack("<I", data[80:84])
        assert n > 0 and len(data) == 84 + 50 * n  # binary STL: header, count, 50 bytes per triangle


def test_save_nifti_round_trips_labels_and_affine(tmp_path):
    import nibabel as nib

    m = stress_maps.stress_map(2, scale=0.2, seed=2)
    img = nib.load(str(m.save_nifti(tmp_path / "m.nii.gz")))
    assert np.array_equal(np.asanyarray(img.dataobj), m.labels)
    assert np.allclose(img.affine, m.affine)


def test_fit_line_reports_a_linear_curve_as_linear():
    rows = [{"faces": f, "median_s": 0.5 + 2e-5 * f, "cpu_s": 3e-5 * f} for f in (25_000, 100_000, 275_000)]
    text = bench._fit_line(rows)
    assert "t = 0.50 s + 2.00 s per 100K faces (worst point 0% off it)" in text
    assert "1.00 CPU" in text
