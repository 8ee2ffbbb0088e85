"""The end-to-end pipeline: ball volumes under Taubin and Laplacian, outputs, real cases, compare."""

import json

import numpy as np
import pytest
import trimesh

from meshsmooth.compare import compare_methods, format_table
from meshsmooth.core.volume import LabelVolume
from meshsmooth.io.nifti import load_labels
from meshsmooth.pipeline import run_pipeline, write_outputs
from meshsmooth.sample import load_sample
from meshsmooth.smoothing.methods import smooth
from meshsmooth.surface.extract import extract_surface


def ball_volume(n=64, r=25.0):
    g = np.mgrid[:n, :n, :n].astype(float) - (n - 1) / 2
    return LabelVolume((np.sqrt((g**2).sum(0)) <= r).astype(np.uint8), np.eye(4)), r


def enclosed(v, f):
    return trimesh.Trimesh(v, f, process=False).volume


def test_ball_taubin_keeps_volume_laplacian_shrinks():
    vol, r = ball_volume()
    mesh = extract_surface(vol)
    v0 = enclosed(mesh.vertices, mesh.faces)
    assert v0 == pytest.approx(4 / 3 * np.pi * r**3, rel=0.01)
    taubin = enclosed(smooth(mesh.vertices, mesh.faces, "taubin", 15), mesh.faces)
    lap = enclosed(smooth(mesh.vertices, mesh.faces, "laplacian", 15), mesh.faces)
    assert abs(taubin / v0 - 1) < 0.001
    assert lap / v0 - 1 < -0.005  # visibly shrunk


def test_pipeline_on_the_sample_and_outputs(tmp_path):
    vol = load_sample()
    res = run_pipeline(vol)
    assert res.schema == "brats2023"
    assert list(res.items) == ["necrotic", "edema", "enhancing", "whole_tumor", "tumor_core", "enhancing_tumor"]
    for name, it in res.items.items():
        after = it.metrics["after"]
        assert after["watertight"]
        assert abs(after["volume_error_pct"]) < 1.0, name
        assert after["aspect_ratio_mean"] < it.metrics["before"]["aspect_ratio_mean"]
        assert not np.shares_memory(it.original.vertices, it.smoothed.vertices)
    files = write_outputs(res, tmp_path, fmt="ply")
    assert files[-1].name == "metrics.json"
    record = json.loads(files[-1].read_text())
    assert record["meshes"]["edema"]["after"]["watertight"] is True
    back = trimesh.load(tmp_path / record["files"]["edema"])
    assert back.is_watertight
    assert back.volume == pytest.approx(res.items["edema"].metrics["after"]["volume_mm3"], rel=1e-6)


def test_pipeline_coarsen_and_selection():
    res = run_pipeline(load_sample(), selection=["whole_tumor"], coarsen_factor=2, iterations=5)
    assert list(res.items) == ["whole_tumor"]
    assert np.allclose(res.volume.spacing, 2.0)
    assert res.items["whole_tumor"].metrics["after"]["watertight"]


def test_label_aware_taubin_differs_from_taubin_on_a_surface_spanning_labels():
    lab = np.zeros((24, 14, 14), np.uint8)
    lab[2:12, 2:12, 2:12] = 1
    lab[12:22, 2:12, 2:12] = 2  # two boxes side by side: the whole-tumour surface spans both
    vol = LabelVolume(lab, np.eye(4))
    t = run_pipeline(vol, selection=["whole_tumor"], method="taubin").items["whole_tumor"].smoothed
    la = (
        run_pipeline(vol, selection=["whole_tumor"], method="label_aware_taubin", params={"w_cross": 0.0})
        .items["whole_tumor"]
        .smoothed
    )
    assert np.abs(t.vertices - la.vertices).max() > 1e-2
    # Same label everywhere (w_cross irrelevant) reduces exactly to Taubin.
    one = run_pipeline(vol, selection=["necrotic"], method="label_aware_taubin").items["necrotic"].smoothed
    ref = run_pipeline(vol, selection=["necrotic"], method="taubin").items["necrotic"].smoothed
    assert np.allclose(one.vertices, ref.vertices, atol=1e-12)


def test_real_case_pipeline_reports_voxel_truth(brats_case):
    case, path = brats_case
    res = run_pipeline(load_labels(path), iterations=15)
    for name, it in res.items.items():
        a = it.metrics["after"]
        assert a["watertight"], (case, name)
        assert a["voxel_truth_mm3"] == it.original.meta["voxel_truth_mm3"]
        print(f"{case} {name}: volume error vs voxels {a['volume_error_pct']:+.2f}%")
    # Bulky labels stay within 1.5% of voxel truth with plain Taubin; fragmented ones do not.
    assert abs(res.items["whole_tumor"].metrics["after"]["volume_error_pct"]) < 1.5


def test_compare_table_has_every_method():
    from meshsmooth.smoothing.methods import SMOOTHING_METHODS

    vol, _ = ball_volume(24, 8.0)  # small: every method runs; volume bounds are looser here
    rows = compare_methods(vol, repeats=1)
    assert {r["method"] for r in rows} == set(SMOOTHING_METHODS)
    by = {r["method"]: r for r in rows}
    assert abs(by["taubin"]["volume_change_pct"]) < 1.0  # r = 8 voxels: staircase fill-in ~ 1/r
    assert by["laplacian"]["volume_change_pct"] < by["taubin"]["volume_change_pct"]
    table = format_table(rows)
    assert "windowed_sinc" in table and table.count("\n") == len(rows) + 1


def test_regions_of_one_label_are_independent_copies_with_equal_metrics(brats_case):
    # BraTS "enhancing_tumor" is label 4 alone, as "enhancing" is: meshed, smoothed and
    # measured once, copied. The copy must equal a separate run of that region alone.
    case, path = brats_case
    vol = load_labels(path)
    res = run_pipeline(vol)
    a, b = res.items["enhancing"], res.items["enhancing_tumor"]
    alone = run_pipeline(vol, selection=["enhancing_tumor"]).items["enhancing_tumor"]
    for x in (a, b):
        assert np.array_equal(x.smoothed.vertices, alone.smoothed.vertices)
        assert np.array_equal(x.original.faces, alone.original.faces)
        assert x.metrics == alone.metrics
    assert b.smoothed.name == "enhancing_tumor" and b.original.name == "enhancing_tumor"
    assert a.smoothed.vertices is not b.smoothed.vertices and a.metrics["after"] is not b.metrics["after"]
    b.smoothed.vertices[0] += 1.0  # no shared arrays between the items
    assert not np.array_equal(a.smoothed.vertices, b.smoothed.vertices)


def test_real_case_metrics_equal_without_numba(monkeypatch):
    # Every compiled path of the pipeline (fan split, duplicate faces, topology, curvature
    # and quality in one pass, area/volume, grid distance search, smoothing) against the
    # NumPy/scipy fallbacks on a real case: the same metrics to 1e-6 relative.
    from meshsmooth.core import kernels as _kernels
    from meshsmooth.core.compiled import numba_available

    if not (numba_available() and _kernels.numba_enabled()):
        pytest.skip("numba is disabled (MESHSMOOTH_NO_NUMBA) or not importable")
    from conftest import brats_path

    vol = load_labels(brats_path("brats_2013_pat0002_1"))
    fast = run_pipeline(vol)
    monkeypatch.setenv("MESHSMOOTH_NO_NUMBA", "1")
    slow = run_pipeline(vol)
    assert fast.items.keys() == slow.items.keys()
    for name in fast.items:
        a, b = fast.items[name], slow.items[name]
        assert np.array_equal(a.original.faces, b.original.faces), name
        assert np.array_equal(a.original.vertices, b.original.vertices), name
        for when in ("before", "after"):
            ma, mb = a.metrics[when], b.metrics[when]
            assert ma.keys() == mb.keys()
            for k, x in ma.items():
                y = mb[k]
                if isinstance(x, float) and isinstance(y, float):
                    assert y == pytest.approx(x, rel=1e-6, abs=1e-9), (name, when, k)
                else:
                    assert x == y, (name, when, k)


def test_surfaces_measured_side_by_side_give_the_numbers_measured_one_after_another(monkeypatch):
    """run_pipeline measures its surfaces in threads where two cores are free: the same
    metrics as one after another, and progress is reported from the calling thread only."""
    import threading

    vol = load_sample()
    caller = threading.get_ident()
    seen = []
    monkeypatch.setattr("meshsmooth.core.compiled.thread_count", lambda: 2)
    side_by_side = run_pipeline(vol, progress=lambda f, m: seen.append(threading.get_ident()))
    assert seen and set(seen) == {caller}
    monkeypatch.setattr("meshsmooth.core.compiled.thread_count", lambda: 1)
    one_by_one = run_pipeline(vol)
    assert len(side_by_side.items) >= 2
    for name, item in side_by_side.items.items():
        assert item.metrics == one_by_one.items[name].metrics, name

    # The threaded path really ran on other threads.
    import meshsmooth.pipeline as pipeline

    threads = set()
    real = pipeline.measure_pair

    def recording(*a, **k):
        threads.add(threading.get_ident())
        return real(*a, **k)

    monkeypatch.setattr(pipeline, "measure_pair", recording)
    monkeypatch.setattr("meshsmooth.core.compiled.thread_count", lambda: 2)
    run_pipeline(vol)
    assert threads and caller not in threads


@pytest.mark.parametrize("multilabel", [False, True])
def test_metrics_off_gives_the_same_meshes_counts_and_volumes(multilabel, tmp_path):
    from meshsmooth.core.errors import ParameterError
    from meshsmooth.pipeline import REDUCED_KEYS

    vol = load_sample()
    kw = {"iterations": 5, "multilabel": multilabel}
    on = run_pipeline(vol, **kw)
    off = run_pipeline(vol, metrics=False, **kw)
    assert list(off.items) == list(on.items)
    assert "metrics" not in on.settings and off.settings == {**on.settings, "metrics": "off"}
    assert "metrics" in on.timings and "volumes" in off.timings and "metrics" not in off.timings
    for name, it in off.items.items():
        ref = on.items[name]
        assert it.labels == ref.labels
        for a, b in ((it.original, ref.original), (it.smoothed, ref.smoothed)):
            assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces), name
        assert set(it.metrics["before"]) == set(REDUCED_KEYS)
        assert set(it.metrics["after"]) == {*REDUCED_KEYS, "volume_change_pct"}
        for when in ("before", "after"):
            for key, value in it.metrics[when].items():
                assert value == ref.metrics[when][key], (name, when, key)
        assert it.metrics["after"]["n_faces"] == it.smoothed.n_faces > 0
        assert it.metrics["after"]["voxel_truth_mm3"] > 0 and it.metrics["after"]["volume_mm3"] > 0

    files = write_outputs(off, tmp_path)
    assert files[-1].name == "metrics.json"
    assert max(p.stat().st_mtime_ns for p in files[:-1]) <= files[-1].stat().st_mtime_ns
    record = json.loads(files[-1].read_text())
    assert record["settings"]["metrics"] == "off"
    assert record["meshes"]["edema"]["after"] == off.items["edema"].metrics["after"]
    assert record["meshes"]["edema"]["labels"] == off.items["edema"].labels

    with pytest.raises(ParameterError, match="metrics must be True or False"):
        run_pipeline(vol, metrics="off")
