"""Batch processing: discovery, restartability, local pool vs Dask, results.csv, report.html.

The cohort is generated here in ``tmp_path``: three small synthetic BraTS-like label
maps (nested ellipsoids, nibabel-written, different naming conventions, spacings and
one negative-determinant affine), the two real BraTS cases (symlinked from the shared
data folder when present, never copied), image modalities and a brain mask that must
be skipped, and one corrupt file that must be reported without stopping the batch.
"""

from __future__ import annotations

import csv
import gzip
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import nibabel as nib
import numpy as np
import pytest
from conftest import BRATS_CASES, BRATS_DIR, BRATS_VOXELS

from meshsmooth.batch.discovery import find_label_maps
from meshsmooth.batch.results import ID_COLUMNS, flatten_record, read_results, write_atomic, write_results
from meshsmooth.batch.runner import (
    ERROR_FILE,
    METRICS_FILE,
    BatchSettings,
    run_batch,
)
from meshsmooth.cli.batch import run_batch_command
from meshsmooth.core.errors import InputFileError, ParameterError
from meshsmooth.core.naming import output_filename

# Small settings keep the cohort fast: labels only (no composite regions), 10 iterations.
FAST = BatchSettings(selection=("labels",), iterations=10, fmt="stl")


# --------------------------------------------------------------------------- cohort


def synthetic_labels(seed: int, shape=(34, 32, 28)) -> np.ndarray:
    """Nested ellipsoids, BraTS 2015 labels: 2 edema outside, 4 enhancing shell, 1 necrotic core."""
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(*[np.arange(s, dtype=float) for s in shape], indexing="ij"), -1)
    c = np.array(shape) / 2 + rng.uniform(-1.5, 1.5, 3)
    radii = rng.uniform(9.0, 11.0, 3)
    r = np.sqrt((((g - c) / radii) ** 2).sum(-1))
    lab = np.zeros(shape, np.uint8)
    lab[r <= 1.0] = 2
    lab[r <= 0.62] = 4
    lab[r <= 0.35] = 1
    return lab


def write_nifti(path: Path, data: np.ndarray, affine: np.ndarray, dtype=np.float32) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    img = nib.Nifti1Image(data.astype(dtype), affine)
    img.set_sform(affine, code=1)
    img.set_qform(affine, code=1)
    nib.save(img, str(path))
    return path


def make_cohort(root: Path, *, real: bool = True, corrupt: bool = True) -> dict:
    """Write the cohort; returns {case name: labels array or None (corrupt) or 'brats'}."""
    truth = {}
    # BraTS 2021 naming, with an intensity image beside the seg (must be skipped).
    lab = synthetic_labels(1)
    d = root / "BraTS2021_00001"
    write_nifti(d / "BraTS2021_00001_seg.nii.gz", lab, np.diag([1.0, 1.0, 1.0, 1.0]))
    write_nifti(d / "BraTS2021_00001_t1.nii.gz", np.random.default_rng(0).normal(size=lab.shape) * 100, np.eye(4))
    truth["BraTS2021_00001"] = (lab, 1.0)
    # BraTS 2023 naming ('-seg'), anisotropic voxels, float labels, a flair beside it.
    lab = synthetic_labels(2)
    d = root / "BraTS-GLI-00002-000"
    aff = np.diag([1.2, 1.0, 0.9, 1.0])
    aff[:3, 3] = [-20.0, 15.0, 3.0]
    write_nifti(d / "BraTS-GLI-00002-000-seg.nii.gz", lab, aff)
    write_nifti(d / "BraTS-GLI-00002-000-t2f.nii.gz", np.ones(lab.shape), aff)
    truth["BraTS-GLI-00002-000"] = (lab, 1.2 * 1.0 * 0.9)
    # A plain uncompressed file at the top, negative-determinant affine (faces must flip).
    lab = synthetic_labels(3)
    aff = np.diag([-1.1, 1.1, 1.1, 1.0])
    write_nifti(root / "synth_003.nii", lab, aff, dtype=np.uint8)
    truth["synth_003"] = (lab, 1.1**3)
    if real and BRATS_DIR.is_dir():
        for case in BRATS_CASES:
            src = BRATS_DIR / case
            if (src / "OTMultiClass.nii.gz").exists():
                d = root / "real" / case
                d.mkdir(parents=True, exist_ok=True)
                os.symlink(src / "OTMultiClass.nii.gz", d / "OTMultiClass.nii.gz")
                os.symlink(src / "brainmask.nii.gz", d / "brainmask.nii.gz")  # not a label map: skipped
                truth[case] = "brats"
    if corrupt:
        # A gzip stream cut in the middle of the data: an unreadable label map.
        img = nib.Nifti1Image(synthetic_labels(4).astype(np.float32), np.eye(4))
        raw = img.to_bytes()
        good = gzip.compress(raw)
        d = root / "broken_case"
        d.mkdir()
        (d / "broken_case_seg.nii.gz").write_bytes(good[: len(good) // 2])
        truth["broken_case"] = None
    return truth


def label_counts(lab: np.ndarray) -> dict:
    return {int(v): int(np.count_nonzero(lab == v)) for v in np.unique(lab) if v}


# --------------------------------------------------------------------------- discovery


def test_find_label_maps_picks_segmentations_and_names_cases(tmp_path):
    truth = make_cohort(tmp_path)
    cases = find_label_maps(tmp_path)
    names = [c.name for c in cases]
    assert names == sorted(truth)
    rel = {c.name: c.relpath for c in cases}
    assert rel["BraTS2021_00001"] == "BraTS2021_00001/BraTS2021_00001_seg.nii.gz"
    assert rel["BraTS-GLI-00002-000"] == "BraTS-GLI-00002-000/BraTS-GLI-00002-000-seg.nii.gz"
    assert rel["synth_003"] == "synth_003.nii"
    assert rel["broken_case"] == "broken_case/broken_case_seg.nii.gz"
    for c in BRATS_CASES:
        if c in truth:
            assert rel[c] == f"real/{c}/OTMultiClass.nii.gz"
    assert not any(re.search(r"t1|t2f|brainmask", c.relpath) for c in cases)
    assert all(Path(c.path).is_absolute() and Path(c.path).exists() for c in cases)


def test_find_label_maps_makes_colliding_names_unique(tmp_path):
    lab = synthetic_labels(5, shape=(12, 12, 12))
    for site in ("siteA", "siteB"):
        write_nifti(tmp_path / site / "case7" / "seg.nii.gz", lab, np.eye(4))
    write_nifti(tmp_path / "siteA" / "case7" / "flair.nii.gz", lab, np.eye(4))
    cases = find_label_maps(tmp_path)
    assert [c.name for c in cases] == ["siteA__case7__seg", "siteB__case7__seg"]


def test_find_label_maps_errors(tmp_path):
    with pytest.raises(InputFileError, match="is not a folder"):
        find_label_maps(tmp_path / "missing")
    write_nifti(tmp_path / "c" / "c_t1.nii.gz", np.ones((4, 4, 4)), np.eye(4))
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(InputFileError, match="no label maps found"):
        find_label_maps(tmp_path)


# --------------------------------------------------------------------------- settings, files, rows


def test_settings_hash_and_validation():
    a = BatchSettings(params={"lam": 0.5, "mu": -0.53})
    b = BatchSettings(params={"mu": -0.53, "lam": 0.5})
    assert a.digest() == b.digest() and a == b
    assert a.digest() != BatchSettings(params={"lam": 0.5, "mu": -0.53}, iterations=16).digest()
    assert a.digest() != BatchSettings(params={"lam": 0.5, "mu": -0.53}, fmt="obj").digest()
    assert BatchSettings(selection="whole_tumor").pipeline_selection() == ["whole_tumor"]
    assert BatchSettings(selection=("labels",)).pipeline_selection() == "labels"
    assert BatchSettings(selection=(1, 2)).pipeline_selection() == ["1", "2"]
    with pytest.raises(ParameterError, match=r"iterations must be an integer >= 0, got -1"):
        BatchSettings(iterations=-1)
    with pytest.raises(ParameterError, match=r"mesh format must be one of .* got 'vtk'"):
        BatchSettings(fmt="vtk")
    with pytest.raises(ParameterError, match=r"frame must be 'RAS' or 'LPS', got 'XYZ'"):
        BatchSettings(frame="XYZ")
    with pytest.raises(ParameterError, match=r"workers must be an integer >= 0 .* got -2"):
        run_batch(".", ".", workers=-2)


def test_run_batch_refuses_output_into_input(tmp_path):
    write_nifti(tmp_path / "c_seg.nii.gz", synthetic_labels(6, shape=(12, 12, 12)), np.eye(4))
    with pytest.raises(ParameterError, match="must differ from the input folder"):
        run_batch(tmp_path, tmp_path, workers=0, progress=False)
    (tmp_path / "afile").write_text("x")
    with pytest.raises(ParameterError, match="is a file; expected a folder"):
        run_batch(tmp_path, tmp_path / "afile", workers=0, progress=False)


def test_write_atomic_leaves_no_temp_files(tmp_path):
    p = write_atomic(tmp_path / "sub" / "a.json", '{"x": 1}')
    write_atomic(p, b"second")
    assert p.read_bytes() == b"second"
    assert sorted(os.listdir(p.parent)) == ["a.json"]


def test_flatten_record_nests_and_separates_timings():
    flat = flatten_record(
        {
            "before": {"area_mm2": 3.0, "aspect_ratio": {"mean": 1.2, "p95": 2.0}, "per_vertex": list(range(100))},
            "after": {"watertight": True, "elapsed_s": 0.3, "hausdorff_mm": np.float64(0.25), "bbox": [1, 2, 3]},
            "time": 1.5,
        }
    )
    assert flat == {
        "before.area_mm2": 3.0,
        "before.aspect_ratio.mean": 1.2,
        "before.aspect_ratio.p95": 2.0,
        "after.watertight": True,
        "timing.after.elapsed_s": 0.3,
        "after.hausdorff_mm": 0.25,
        "after.bbox": "[1, 2, 3]",
        "timing.time": 1.5,
    }


def test_write_results_is_sorted_and_stable(tmp_path):
    recs = [
        {
            "case": "b",
            "status": "ok",
            "rows": [
                {"case": "b", "label": "edema", "status": "ok", "zeta": 0.1, "alpha": 1, "timing.x": 9.0},
                {"case": "b", "label": "core", "status": "ok", "alpha": 2, "flag": True},
            ],
        },
        {
            "case": "a",
            "status": "error",
            "error_type": "InputFileError",
            "error_message": "bad, file",
            "input": "a.nii",
            "rows": [],
        },
    ]
    p1 = write_results(recs, tmp_path / "r1.csv")
    p2 = write_results(list(reversed(recs)), tmp_path / "r2.csv")
    assert p1.read_bytes() == p2.read_bytes()
    rows = list(csv.reader(p1.read_text().splitlines()))
    assert rows[0] == list(ID_COLUMNS) + ["alpha", "flag", "zeta", "timing.x"]
    assert [r[:2] for r in rows[1:]] == [["a", ""], ["b", "core"], ["b", "edema"]]
    back = read_results(p1, timing=False)
    assert back[0]["error_message"] == "bad, file" and back[0]["status"] == "error"
    assert back[1]["flag"] is True and back[2]["zeta"] == 0.1 and "timing.x" not in back[2]
    assert read_results(p1)[2]["timing.x"] == 9.0


# --------------------------------------------------------------------------- the batch


@pytest.fixture(scope="module")
def cohort(tmp_path_factory):
    root = tmp_path_factory.mktemp("cohort")
    truth = make_cohort(root)
    return root, truth


@pytest.fixture(scope="module")
def local_run(cohort, tmp_path_factory):
    root, _ = cohort
    out = tmp_path_factory.mktemp("out_local")
    summary = run_batch(root, out, settings=FAST, workers=2, progress=False)
    return out, summary


@pytest.fixture(scope="module")
def dask_run(cohort, tmp_path_factory):
    distributed = pytest.importorskip("dask.distributed")
    root, _ = cohort
    out = tmp_path_factory.mktemp("out_dask")
    # Threads in this process (processes=False): no interpreter start-up or JIT compile per
    # worker; the spawn pool of the local run covers separate processes.
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None
    ) as cluster:
        summary = run_batch(root, out, settings=FAST, scheduler=cluster.scheduler_address, progress=False)
    return out, summary


def test_batch_processes_every_case_and_reports_the_corrupt_one(cohort, local_run):
    root, truth = cohort
    out, summary = local_run
    assert summary.n_cases == len(truth)
    assert summary.processed == len(truth) and summary.skipped == 0 and summary.failed == 1
    by_case = {r["case"]: r for r in summary.records}
    bad = by_case["broken_case"]
    assert bad["status"] == "error" and bad["error_type"] == "InputFileError"
    assert "truncated gzip" in bad["error_message"]
    err = json.loads((out / "broken_case" / ERROR_FILE).read_text())
    assert err["error_type"] == "InputFileError" and "Traceback" in err["traceback"]
    assert not (out / "broken_case" / METRICS_FILE).exists()
    rows = read_results(out / "results.csv")
    bad_rows = [r for r in rows if r["case"] == "broken_case"]
    assert len(bad_rows) == 1 and bad_rows[0]["status"] == "error"
    assert "truncated gzip" in bad_rows[0]["error_message"]
    for name in truth:
        if name != "broken_case":
            assert by_case[name]["status"] == "ok", by_case[name].get("error_message")
            assert (out / name / METRICS_FILE).exists() and not (out / name / ERROR_FILE).exists()


def test_batch_rows_match_voxel_truth_and_mesh_files(cohort, local_run):
    import trimesh

    root, truth = cohort
    out, _ = local_run
    rows = [r for r in read_results(out) if r["status"] == "ok"]
    for name, t in truth.items():
        if t is None:
            continue
        mine = {json.loads(r["mesh.labels"])[0]: r for r in rows if r["case"] == name}
        expected = BRATS_VOXELS[name] if t == "brats" else label_counts(t[0])
        assert {k: r["mesh.voxel_count"] for k, r in mine.items()} == expected
        if t != "brats":
            for v, r in mine.items():
                assert r["mesh.voxel_truth_mm3"] == pytest.approx(expected[v] * t[1], rel=1e-6)  # float32 header
        rec = json.loads((out / name / METRICS_FILE).read_text())
        assert rec["settings"] == FAST.to_dict() and rec["settings_hash"] == FAST.digest()
        assert rec["files"] and all((out / name / f).is_file() for f in rec["files"])
        for r in mine.values():
            fname = output_filename(name, r["label"], "stl")
            assert fname in rec["files"]
            tm = trimesh.load(out / name / fname, process=True)
            # Independent volume (trimesh, after STL's vertex merge) vs the batch's own column.
            assert tm.volume == pytest.approx(r["mesh.smoothed_volume_mm3"], rel=1e-5)
            assert tm.is_watertight == r["after.watertight"]
            assert r["after.volume_mm3"] == pytest.approx(r["mesh.smoothed_volume_mm3"], rel=1e-9)


def test_local_pool_and_dask_give_identical_csv(local_run, dask_run):
    out_l, sum_l = local_run
    out_d, sum_d = dask_run
    assert sum_d.processed == sum_l.processed and sum_d.failed == 1
    rows_l = read_results(out_l, timing=False, parse=False)
    rows_d = read_results(out_d, timing=False, parse=False)
    assert rows_l == rows_d
    # And timing columns are the only ones dropped: the raw CSVs differ only there.
    with open(out_l / "results.csv") as fh:
        header = next(csv.reader(fh))
    timing_cols = [c for c in header if c.startswith("timing.")]
    assert timing_cols and set(header) - set(timing_cols) == set(rows_l[0])
    assert header[-len(timing_cols) :] == timing_cols


def test_rerun_skips_finished_cases_and_keeps_their_files(cohort, local_run):
    root, truth = cohort
    out, _ = local_run
    files = {p: p.stat().st_mtime_ns for p in out.glob("*/*") if p.parent.name != "broken_case"}
    assert files
    csv_before = (out / "results.csv").read_bytes()
    summary = run_batch(root, out, settings=FAST, workers=2, progress=False)
    n_good = sum(1 for t in truth.values() if t is not None)
    assert summary.skipped == n_good
    assert summary.processed == 1 and summary.failed == 1  # the corrupt case is retried, fails again
    assert {p: p.stat().st_mtime_ns for p in files} == files
    # Skipped cases' rows come from their metrics.json, timings included: the CSV is unchanged.
    assert (out / "results.csv").read_bytes() == csv_before
    assert sorted(r["case"] for r in summary.records) == sorted(truth)


def test_rerun_redoes_changed_settings_changed_input_and_incomplete_cases(tmp_path, capsys):
    root = tmp_path / "in"
    make_cohort(root, real=False, corrupt=False)
    out = tmp_path / "out"
    s1 = run_batch(root, out, settings=FAST, workers=0, progress=True)
    assert s1.processed == 3 and s1.failed == 0
    err = capsys.readouterr().err  # not a terminal: one line per case, no bar redraws
    assert "\r" not in err and err.count("meshsmooth batch: ") == 3, err
    assert "meshsmooth batch: 3/3 cases done (0 failed)" in err, err
    # Incomplete case: meshes written, metrics.json (written last) missing.
    (out / "synth_003" / METRICS_FILE).unlink()
    # Changed input: same name, different labels.
    write_nifti(root / "BraTS2021_00001" / "BraTS2021_00001_seg.nii.gz", synthetic_labels(9), np.eye(4))
    s2 = run_batch(root, out, settings=FAST, workers=0, progress=False)
    assert (s2.skipped, s2.processed) == (1, 2)
    counts = {r["mesh.voxel_count"] for r in read_results(out) if r["case"] == "BraTS2021_00001"}
    assert counts == set(label_counts(synthetic_labels(9)).values())
    # Changed settings: every case again.
    s3 = run_batch(root, out, settings=BatchSettings(selection=("labels",), iterations=4), workers=0, progress=False)
    assert (s3.skipped, s3.processed) == (0, 3)
    assert json.loads((out / "synth_003" / METRICS_FILE).read_text())["settings"]["iterations"] == 4


# --------------------------------------------------------------------------- report


def test_report_is_self_contained_and_states_verdicts(cohort, local_run):
    from meshsmooth.batch.report import CRITERIA, evaluate_cases

    root, truth = cohort
    out, _ = local_run
    text = (out / "report.html").read_text()
    # plotly.js inlined exactly once, nothing fetched from the network.
    assert len(re.findall(r"<script>/\*\*\s*\* plotly\.js v\d", text)) == 1
    assert text.count('class="plotly-graph-div"') >= 8  # distributions and per-case bars
    assert not re.search(r"<(script|link|img|iframe)\b[^>]*\b(src|href)=", text)
    for name in truth:
        assert name in text
    assert "truncated gzip" in text
    rows = read_results(out)
    cases = {c["case"]: c for c in evaluate_cases(rows)}
    assert cases["broken_case"]["status"] == "error" and cases["broken_case"]["pass"] is False
    # Reference verdict on the volume criterion, recomputed from the meshes' own numbers.
    for name in truth:
        if truth[name] is None:
            continue
        mine = [r for r in rows if r["case"] == name]
        ref = all(
            abs(r["mesh.smoothed_volume_mm3"] - r["mesh.voxel_truth_mm3"]) < 0.01 * r["mesh.voxel_truth_mm3"]
            for r in mine
        )
        assert cases[name]["pass.volume"] is ref
        assert cases[name]["pass.watertight"] is all(r["after.watertight"] for r in mine)
    assert {c.key for c in CRITERIA} == {"volume", "aspect_ratio", "curvature", "watertight"}


# --------------------------------------------------------------------------- CLI


def test_cli_batch_command(tmp_path, capsys):
    root = tmp_path / "in"
    make_cohort(root, real=False, corrupt=True)
    from meshsmooth.cli.commands import build_parser, main

    argv = [
        "batch",
        str(root),
        "--out",
        str(tmp_path / "out"),
        "--workers",
        "0",
        "--labels",
        "2",
        "4",
        "--iterations",
        "5",
        "--lam",
        "0.5",
        "--mu",
        "-0.53",
        "--format",
        "obj",
        "--quiet",
    ]
    parser = build_parser()  # `meshsmooth batch` as the console script wires it
    args = parser.parse_args(argv)
    assert args.func is run_batch_command
    assert run_batch_command(args) == 1  # one case failed
    cap = capsys.readouterr()
    assert "4 cases: 3 done" in cap.out and "1 failed" in cap.out
    assert "failed broken_case" in cap.err and "InputFileError" in cap.err
    rec = json.loads((tmp_path / "out" / "synth_003" / METRICS_FILE).read_text())
    assert rec["settings"]["params"] == {"lam": 0.5, "mu": -0.53} and rec["settings"]["fmt"] == "obj"
    assert rec["settings"]["selection"] == ["2", "4"] and rec["settings"]["iterations"] == 5
    assert len(rec["files"]) == 2 and all(f.endswith(".obj") for f in rec["files"])
    assert main(["batch", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o2")]) == 2
    assert "is not a folder" in capsys.readouterr().err
    # A rerun through the console entry point: every good case skipped, the broken one retried.
    assert main(argv) == 1
    assert "3 skipped as finished" in capsys.readouterr().out


# --------------------------------------------------------------------------- app page


def test_batch_report_page(local_run, tmp_path):
    from conftest import ROOT
    from streamlit.testing.v1 import AppTest

    out, summary = local_run
    at = AppTest.from_file(str(ROOT / "pages" / "batch_report.py"), default_timeout=60).run()
    assert not at.exception and at.info  # asks for a folder
    at.text_input(key="batch_report_folder").input(str(tmp_path)).run()
    assert not at.exception and "No results.csv" in at.error[0].value
    at.text_input(key="batch_report_folder").input(str(out)).run()
    assert not at.exception
    shown = {m.label: m.value for m in at.metric}
    assert shown["Cases"] == str(summary.n_cases) and shown["Failed with an error"] == "1"
    cases = at.dataframe[0].value
    assert sorted(cases["case"]) == sorted(r["case"] for r in summary.records)
    assert cases.set_index("case").loc["broken_case", "verdict"] == "FAIL"
    assert "InputFileError" in cases.set_index("case").loc["broken_case", "error"]
    assert len(at.get("plotly_chart")) >= 8


@pytest.mark.browser
def test_report_renders_offline_in_chromium(local_run, output_dir):
    """report.html opened from disk with the network off: every figure draws, no request leaves."""
    chromium = Path("/usr/bin/chromium")
    if not chromium.exists():
        pytest.skip(f"Chromium not found at {chromium}")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    out, _ = local_run
    n_divs = (out / "report.html").read_text().count('class="plotly-graph-div"')
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(
            executable_path=str(chromium), args=["--no-sandbox", "--disable-gpu", "--disable-background-networking"]
        )
        try:
            ctx = b.new_context(offline=True, viewport={"width": 1300, "height": 900})
            page = ctx.new_page()
            external, errors = [], []
            page.on("request", lambda r: external.append(r.url) if not r.url.startswith(("file:", "data:")) else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto((out / "report.html").as_uri())
            page.wait_for_function(
                f"document.querySelectorAll('.plotly-graph-div .main-svg').length >= {n_divs}", timeout=30000
            )
            drawn = page.evaluate("document.querySelectorAll('.plotly-graph-div.js-plotly-plot').length")
            page.screenshot(path=str(output_dir / "batch_report.png"), full_page=True)
        finally:
            b.close()
    assert external == [] and errors == []
    assert drawn == n_divs >= 8


def test_report_criteria_and_summaries_on_hand_made_rows():
    from meshsmooth.batch.report import evaluate_cases, evaluate_rows, render_report, summarize_metrics

    rows = [
        {
            "case": "a",
            "label": "edema",
            "status": "ok",
            "after.volume_error_pct": 0.5,
            "after.aspect_ratio_improvement_pct": 10.0,
            "after.curvature_sigma_reduction_pct": 20.0,
            "after.watertight": True,
            "timing.case_total_s": 3.0,
        },
        {
            "case": "a",
            "label": "core",
            "status": "ok",
            "after.volume_error_pct": -1.5,
            "after.aspect_ratio_improvement_pct": 5.0,
            "after.curvature_sigma_reduction_pct": 1.0,
            "after.watertight": True,
        },
        # No improvement column: the (before, after) means give it; no curvature at all: n/a.
        {
            "case": "b",
            "label": "edema",
            "status": "ok",
            "after.volume_error_pct": -0.99,
            "before.aspect_ratio_mean": 1.4,
            "after.aspect_ratio_mean": 1.2,
            "after.watertight": False,
        },
        {"case": "c", "label": "", "status": "error", "error_type": "LabelMapError", "error_message": "4D <image>"},
    ]
    per_row = evaluate_rows(rows)
    assert [e["pass.volume"] for e in per_row] == [True, False, True]
    assert per_row[2]["value.aspect_ratio"] == pytest.approx(0.2) and per_row[2]["pass.aspect_ratio"] is True
    assert per_row[2]["pass.curvature"] is None and per_row[2]["pass"] is False
    cases = {c["case"]: c for c in evaluate_cases(rows)}
    assert cases["a"]["pass"] is False and cases["a"]["failed_labels"] == ["core: volume"]
    assert cases["a"]["pass.aspect_ratio"] is True and cases["a"]["labels"] == 2
    assert cases["b"]["pass.curvature"] is None and cases["b"]["pass.watertight"] is False
    assert cases["c"]["status"] == "error" and cases["c"]["pass"] is False and "LabelMapError" in cases["c"]["error"]
    summ = {s["metric"]: s for s in summarize_metrics(rows)}
    vals = np.array([0.5, -1.5, -0.99])
    assert summ["after.volume_error_pct"]["mean"] == pytest.approx(vals.mean())
    assert summ["after.volume_error_pct"]["std"] == pytest.approx(vals.std())
    assert summ["after.watertight"]["mean"] == pytest.approx(2 / 3)  # fraction True
    assert "timing.case_total_s" not in summ
    page = render_report(rows, title="t <x>")
    assert "t &lt;x&gt;" in page and "4D &lt;image&gt;" in page  # escaped, not injected


def test_worker_init_lets_numba_compile_after_its_threads_started():
    """A pool worker may import numba (reading all cores as its thread count) before
    the initializer sets NUMBA_NUM_THREADS=1; numba re-read that only at its next
    compile and, if a cached parallel kernel had launched the threads by then, raised,
    so every kernel of that worker fell back to scipy (a half-filled cache: ~1e-15
    different results than the other workers). Fails without the re-read in
    ``_init_worker``."""
    script = (
        "import numba\n"
        "from meshsmooth.batch.runner import _init_worker\n"
        "_init_worker()\n"
        "numba.get_num_threads()  # launches the threads, as a cached parallel kernel would\n"
        "f = numba.njit(lambda x: x + 1)\n"
        "print(f(1))\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_NUM_THREADS"}
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["2"]
