"""The ``meshsmooth`` command line as a user runs it: a real subprocess, exit status, stderr, files.

The in-process checks of every bad input are in ``tests/test_reliability.py``;
here a few go through ``python3 -m meshsmooth`` for real (no traceback, one
stderr line, nothing in ``--out``), and good runs are checked end to end.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import BRATS_VOXELS, brats_path
from tests.helpers_nifti import nifti_bytes
from tools import make_bad_inputs_doc as doc

ROOT = Path(__file__).resolve().parents[2]


def run_cli(*args, cwd=None, timeout=300):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-m", "meshsmooth", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
        env=env,
    )


def two_label_file(tmp_path, name="case01.nii.gz"):
    lab = np.zeros((14, 14, 14), np.uint8)
    lab[2:9, 2:9, 2:9] = 1
    lab[6:12, 6:12, 6:12] = 2
    p = tmp_path / name
    p.write_bytes(nifti_bytes(lab, np.diag([-1.0, -1.0, 1.0, 1.0])))
    return p, lab


def assert_clean_failure(proc, out: Path, words: str):
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("meshsmooth: error: ") and words in lines[0]
    assert "Traceback" not in proc.stderr + proc.stdout
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.parametrize("key", ["empty", "truncated_gz", "enormous", "probability"])
def test_bad_file_fails_cleanly_in_a_real_process(key, tmp_path):
    case = {c.key: c for c in doc.NIFTI_CASES}[key]
    src = tmp_path / case.filename
    src.write_bytes(case.make())
    out = tmp_path / "out"
    proc = run_cli("run", src, "--out", out, "--quiet")
    assert_clean_failure(proc, out, case.words)


def test_missing_input_file(tmp_path):
    out = tmp_path / "out"
    proc = run_cli("run", tmp_path / "absent.nii.gz", "--out", out)
    assert_clean_failure(proc, out, "no such file")


@pytest.mark.parametrize(
    "args,words",
    [
        (["--iterations", "-1"], "[0, 10000]"),
        (["--lam", "0"], "(0, 1]"),
        (["--lam", "0.5", "--mu", "-0.4"], "mu < -lam"),
        (["--method", "label_aware_taubin", "--param", "w_cross=1.5"], "[0, 1]"),
        (["--labels", "9"], "not in the volume"),
    ],
)
def test_out_of_range_options_fail_cleanly_and_write_nothing(args, words, tmp_path):
    src, _ = two_label_file(tmp_path)
    out = tmp_path / "out"
    proc = run_cli("run", src, "--out", out, "--quiet", *args)
    assert_clean_failure(proc, out, words)


def test_unknown_method_is_an_argparse_error(tmp_path):
    src, _ = two_label_file(tmp_path)
    proc = run_cli("run", src, "--method", "gaussian", "--out", tmp_path / "out")
    assert proc.returncode == 2 and "invalid choice" in proc.stderr and "Traceback" not in proc.stderr


def test_good_run_writes_meshes_and_metrics_last(tmp_path):
    from meshsmooth.io.mesh_readers import load_mesh

    src, lab = two_label_file(tmp_path, "Case 01 (test).nii.gz")
    out = tmp_path / "out"
    proc = run_cli("run", src, "--out", out, "--iterations", "5", "--format", "obj")
    assert proc.returncode == 0, proc.stderr
    rec = json.loads((out / "metrics.json").read_text())
    assert rec["case"] == "Case_01_test_"
    assert set(os.listdir(out)) == {"metrics.json", *rec["files"].values()}
    for name, fname in rec["files"].items():
        m = load_mesh(out / fname)
        assert m.meta["repair"]["topology"]["watertight"] and not m.meta["repair"]["actions"], name
        assert rec["meshes"][name]["after"]["watertight"] is True
    counts = {name: rec["meshes"][name]["before"]["voxel_truth_mm3"] for name in rec["files"]}
    assert sorted(int(round(c)) for c in counts.values())[:2] == sorted([int((lab == 1).sum()), int((lab == 2).sum())])
    assert "case Case_01_test_" in proc.stdout


def test_no_metrics_writes_the_same_meshes_and_a_table_of_what_it_has(tmp_path):
    src, lab = two_label_file(tmp_path)
    on, off = tmp_path / "on", tmp_path / "off"
    p_on = run_cli("run", src, "--out", on, "--iterations", "5")
    p_off = run_cli("run", src, "--out", off, "--iterations", "5", "--no-metrics")
    assert p_on.returncode == 0 and p_off.returncode == 0, p_on.stderr + p_off.stderr
    rec_on = json.loads((on / "metrics.json").read_text())
    rec = json.loads((off / "metrics.json").read_text())
    assert rec["settings"] == {**rec_on["settings"], "metrics": "off"}
    assert rec["files"] == rec_on["files"] and set(os.listdir(off)) == {"metrics.json", *rec["files"].values()}
    for name, fname in rec["files"].items():
        assert (off / fname).read_bytes() == (on / fname).read_bytes(), name
        assert (off / fname).stat().st_mtime_ns <= (off / "metrics.json").stat().st_mtime_ns
        for when in ("before", "after"):
            got = rec["meshes"][name][when]
            assert "aspect_ratio_mean" not in got and "watertight" not in got
            assert got == {k: rec_on["meshes"][name][when][k] for k in got}, (name, when)
    truths = sorted(int(round(m["before"]["voxel_truth_mm3"])) for m in rec["meshes"].values())
    assert truths[:2] == sorted([int((lab == 1).sum()), int((lab == 2).sum())])
    # The table: every row has its counts and volumes, "-" for aspect ratio and watertightness.
    lines = p_off.stdout.splitlines()
    assert lines[0].endswith("taubin x5, metrics off") and "metrics off" not in p_on.stdout

    def table_rows(stdout):
        return {c[0]: c for c in (ln.split() for ln in stdout.splitlines()[3:]) if c and c[0] in rec["files"]}

    rows, rows_on = table_rows(p_off.stdout), table_rows(p_on.stdout)
    assert set(rows) == set(rec["files"])
    for name, cells in rows.items():
        assert cells[-2:] == ["-", "-"] and cells[:-2] == rows_on[name][:-2], name
    # The option belongs to run only.
    proc = run_cli("compare", src, "--no-metrics", "--out", tmp_path / "cmp")
    assert proc.returncode == 2 and "unrecognized arguments: --no-metrics" in proc.stderr


def test_progress_bar_is_drawn_on_a_terminal_only(tmp_path):
    """A pipe or a log file gets no bar (every redraw would pile up in it); a terminal does."""
    import fcntl
    import pty
    import struct
    import termios

    src, _ = two_label_file(tmp_path)
    piped = run_cli("run", src, "--out", tmp_path / "piped", "--iterations", "2")
    assert piped.returncode == 0, piped.stderr
    assert "\r" not in piped.stderr and "measuring" not in piped.stderr, piped.stderr
    # The same run with stderr on a pseudo-terminal (read while it runs: a closed
    # terminal's unread output is gone): the bar and its stage names are there.
    leader, follower = pty.openpty()
    # A new pseudo-terminal is 0 columns wide, where tqdm draws nothing: give it 100.
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", 30, 100, 0, 0))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "meshsmooth", "run", str(src), "--out", str(tmp_path / "tty"), "--iterations", "2"],
        stdout=subprocess.DEVNULL,
        stderr=follower,
        env=env,
    )
    os.close(follower)
    seen = b""
    try:
        while True:
            try:
                chunk = os.read(leader, 65536)
            except OSError:  # the child has exited and closed the terminal
                break
            if not chunk:
                break
            seen += chunk
    finally:
        os.close(leader)
    assert proc.wait(timeout=300) == 0
    assert b"measuring" in seen and b"\r" in seen, seen[-500:]


def test_threshold_option_reads_a_probability_map(tmp_path):
    prob = np.zeros((12, 12, 12), np.float32)
    prob[3:9, 3:9, 3:9] = 0.8
    prob[0, 0, 0] = 0.2
    src = tmp_path / "prob.nii.gz"
    src.write_bytes(nifti_bytes(prob))
    out = tmp_path / "out"
    bad = run_cli("run", src, "--out", out, "--quiet")
    assert_clean_failure(bad, out, "--threshold 0.5")
    good = run_cli("run", src, "--out", out, "--quiet", "--threshold", "0.5", "--iterations", "3")
    assert good.returncode == 0, good.stderr
    rec = json.loads((out / "metrics.json").read_text())
    assert rec["label_table"][0]["voxels"] == 216


def test_real_brats_case_small_label(tmp_path):
    src = brats_path("brats_2013_pat0001_1")
    out = tmp_path / "out"
    proc = run_cli("run", src, "--out", out, "--quiet", "--labels", "3", "--iterations", "10", "--format", "stl")
    assert proc.returncode == 0, proc.stderr
    rec = json.loads((out / "metrics.json").read_text())
    assert rec["case"] == "brats_2013_pat0001_1"
    (name,) = rec["files"]
    m = rec["meshes"][name]
    assert m["before"]["voxel_truth_mm3"] == pytest.approx(BRATS_VOXELS["brats_2013_pat0001_1"][3])
    assert m["after"]["watertight"] is True and m["after"]["volume_mm3"] > 0


def test_help_answers_without_the_scientific_stack():
    code = (
        "import sys, meshsmooth.cli.commands as c\n"
        "try:\n    c.main(['--help'])\nexcept SystemExit:\n    pass\n"
        "print(sorted(m for m in ('numpy', 'scipy', 'skimage', 'trimesh', 'streamlit') if m in sys.modules))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert proc.returncode == 0
    assert "streamlit" not in proc.stdout.splitlines()[-1]
    assert "usage: meshsmooth" in proc.stdout


def test_coarsen_with_two_factors_fails_cleanly(tmp_path):
    src, _ = two_label_file(tmp_path)
    out = tmp_path / "out"
    proc = run_cli("run", src, "--out", out, "--quiet", "--coarsen", "2", "2")
    assert_clean_failure(proc, out, "coarsen")


def test_out_that_is_a_file_fails_cleanly_before_any_work(tmp_path):
    src, _ = two_label_file(tmp_path)
    out = tmp_path / "out.txt"
    out.write_text("not a folder")
    proc = run_cli("run", src, "--out", out, "--quiet", "--iterations", "1")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-500:]
    assert "--out" in proc.stderr or "not a folder" in proc.stderr or "exists" in proc.stderr
    assert out.read_text() == "not a folder"


def test_compare_command_writes_its_tables(tmp_path):
    src, _ = two_label_file(tmp_path)
    out = tmp_path / "cmp"
    proc = run_cli(
        "compare",
        src,
        "--labels",
        "1",
        "--methods",
        "taubin",
        "laplacian",
        "--iterations",
        "5",
        "--repeats",
        "1",
        "--out",
        out,
    )
    assert proc.returncode == 0, proc.stderr
    rows = json.loads((out / "compare.json").read_text())
    assert sorted(r["method"] for r in rows) == ["laplacian", "taubin"]
    assert (out / "compare.csv").exists() and "taubin" in (out / "compare.md").read_text()


def test_compare_reads_a_probability_map_with_threshold(tmp_path):
    prob = np.zeros((14, 14, 14), np.float32)
    prob[3:10, 3:10, 3:10] = 0.8
    src = tmp_path / "prob.nii.gz"
    src.write_bytes(nifti_bytes(prob, np.diag([-1.0, -1.0, 1.0, 1.0])))
    refused = run_cli("compare", src, "--methods", "taubin", "--repeats", "1")
    assert refused.returncode == 2 and "--threshold" in refused.stderr
    proc = run_cli("compare", src, "--methods", "taubin", "--repeats", "1", "--threshold", "0.5", "--affine", "itk")
    assert proc.returncode == 0, proc.stderr
    assert "1 runs" in proc.stdout


@pytest.mark.parametrize(
    "argv, options",
    [
        (["app"], []),
        (["app", "--server.port", "8502"], ["--server.port", "8502"]),
        (
            ["app", "--", "--server.port", "8502", "--server.headless", "true"],
            ["--server.port", "8502", "--server.headless", "true"],
        ),
    ],
)
def test_app_passes_streamlit_options_before_the_script(argv, options, monkeypatch):
    """`meshsmooth app --server.port 8502` gives Streamlit its options ahead of the app's path
    (after the path they would reach the script instead)."""
    import subprocess

    from meshsmooth.cli import main

    calls = []
    monkeypatch.setattr(subprocess, "call", lambda cmd: calls.append(cmd) or 0)
    assert main(argv) == 0
    (cmd,) = calls
    assert cmd[1:4] == ["-m", "streamlit", "run"]
    assert cmd[4:-1] == options
    assert cmd[-1].endswith("app.py")
