"""The two stages of the multi-label pipeline (extract once, smooth many times).

``extract_multilabel_regions`` + ``smooth_multilabel_regions`` must give exactly
what ``multilabel_pipeline`` gives (the app caches the first stage and reruns
only the second on a parameter change), must not change the extraction they
are given, and must report errors without extracting again.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_multilabel import three_sectors

from meshsmooth.core.errors import ParameterError
from meshsmooth.core.mesh import topology_report
from meshsmooth.core.volume import LabelVolume
from meshsmooth.metrics.quality import compute_signed_volume
from meshsmooth.multilabel.pipeline import (
    MultiLabelRegions,
    extract_multilabel_regions,
    multilabel_pipeline,
    smooth_multilabel_regions,
)

AFFINE = np.diag([-1.0, -1.0, 1.0, 1.0])


def _sectors_with_island():
    """A ball in three labels meeting along its axis, and a 2-voxel island of label 3 inside label 2."""
    lab = three_sectors()
    lab[4, 8, 8:10] = 3
    return lab


def _same_pairs(a, b):
    assert list(a) == list(b)
    for name in a:
        for x, y in zip(a[name], b[name]):
            assert x.name == y.name == name
            assert np.array_equal(x.vertices, y.vertices)
            assert np.array_equal(x.faces, y.faces)
            assert set(x.meta) == set(y.meta)


SELECTION = {"a": [1], "b": [2], "c": [3], "ab": [1, 2]}


@pytest.mark.parametrize("min_voxels", [0, 3])
def test_two_stages_equal_the_pipeline_for_several_parameter_sets(min_voxels):
    vol = LabelVolume(_sectors_with_island(), AFFINE)
    regions = extract_multilabel_regions(vol, SELECTION, min_component_voxels=min_voxels)
    assert isinstance(regions, MultiLabelRegions)
    assert regions.min_component_voxels == min_voxels
    before = regions.surface.vertices.copy()
    for params in ({}, {"lam": 0.45, "w_cross": 0.5}, {"flip_edges": False, "relax_iterations": 0}):
        staged, staged_notes = smooth_multilabel_regions(regions, iterations=8, params=params)
        direct, direct_notes = multilabel_pipeline(
            vol, SELECTION, iterations=8, params=params, min_component_voxels=min_voxels
        )
        _same_pairs(staged, direct)
        assert staged_notes == direct_notes
        # The unsmoothed meshes are the extraction's own (shared, never recomputed).
        for name, (orig, _) in staged.items():
            assert orig is regions.originals[name]
    # Smoothing never changes the extraction it was given.
    assert np.array_equal(regions.surface.vertices, before)
    dropped = [n for n in regions.notes if "dropped" in n]
    assert bool(dropped) == (min_voxels > 0)


def test_stage_one_meshes_are_closed_and_hold_the_voxel_volume():
    lab = _sectors_with_island()
    vol = LabelVolume(lab, AFFINE)
    regions = extract_multilabel_regions(vol, SELECTION)
    assert list(regions.originals) == list(SELECTION)
    pairs, _ = smooth_multilabel_regions(regions, iterations=10)
    for name, vals in SELECTION.items():
        orig, smoothed = pairs[name]
        truth = float(np.isin(lab, vals).sum())  # 1 mm voxels
        assert orig.meta["voxel_truth_mm3"] == pytest.approx(truth)
        assert orig.meta["multilabel"] and smoothed.meta["multilabel"]
        assert topology_report(orig.faces)["watertight"] and topology_report(smoothed.faces)["watertight"]
        # The voxel-boundary surface encloses the voxels exactly; smoothing keeps that volume.
        assert compute_signed_volume(orig.vertices, orig.faces) == pytest.approx(truth, rel=1e-9)
        assert compute_signed_volume(smoothed.vertices, smoothed.faces) == pytest.approx(truth, rel=1e-8)
        assert smoothed.meta["smoothing"]["iterations"] == 10


def test_names_without_voxels_are_reported_by_stage_one():
    lab = _sectors_with_island()
    lab[lab == 3] = 0
    lab[4, 8, 8] = 3  # a single voxel of label 3, dropped below 2 voxels
    vol = LabelVolume(lab, AFFINE)
    regions = extract_multilabel_regions(vol, SELECTION, min_component_voxels=2)
    assert "c" not in regions.originals and "a" in regions.originals
    assert any("['c'] have no voxels left" in n for n in regions.notes)
    pairs, notes = smooth_multilabel_regions(regions, iterations=2)
    assert "c" not in pairs and notes[: len(regions.notes)] == list(regions.notes)


def test_stage_two_rejects_bad_methods_and_parameters():
    vol = LabelVolume(_sectors_with_island(), AFFINE)
    regions = extract_multilabel_regions(vol, SELECTION)
    with pytest.raises(ParameterError, match="multi-label smoothing supports methods"):
        smooth_multilabel_regions(regions, method="bilateral")
    with pytest.raises(ParameterError, match=r"unknown multi-label smoothing parameters \['pass_band'\]"):
        smooth_multilabel_regions(regions, params={"pass_band": 0.1})
    with pytest.raises(ParameterError, match="mu"):
        smooth_multilabel_regions(regions, params={"mu": 0.2})


def test_pipeline_checks_parameters_before_extracting(monkeypatch):
    import importlib

    mp = importlib.import_module("meshsmooth.multilabel.pipeline")

    def boom(*a, **k):
        raise AssertionError("extracted before the parameters were checked")

    monkeypatch.setattr(mp, "extract_multilabel_surface", boom)
    vol = LabelVolume(_sectors_with_island(), AFFINE)
    with pytest.raises(ParameterError, match="unknown multi-label smoothing parameters"):
        mp.multilabel_pipeline(vol, SELECTION, params={"pass_band": 0.1})


def test_notes_say_when_flips_were_dropped_and_when_volumes_do_not_hold():
    """A noisy map where flips fold the surface (fuzz seed 13; which maps end there
    changes with any change to the smoothing): the run's notes say it was smoothed again without flips, and
    every volume held; a correction that did not converge is never reported as held;
    where flips were only held back near the contacts (seed 66) the notes say that."""
    from helpers_labels import noisy_labels

    from meshsmooth.multilabel.pipeline import _smoothing_notes

    lab, aff = noisy_labels(13)
    pairs, notes = multilabel_pipeline(LabelVolume(lab, aff), None)
    assert any("smoothed again without flips" in n for n in notes), notes
    assert any("held at their voxel volume" in n for n in notes), notes
    assert not any("crossing face pairs are left" in n for n in notes), notes
    lab, aff = noisy_labels(66)
    pairs, notes = multilabel_pipeline(LabelVolume(lab, aff), None)
    assert any("no flips or relaxation near them" in n for n in notes), notes
    bad = _smoothing_notes({"volume_correction": {"components": 3, "max_rel_residual": 0.2, "new_crossings": 2}})
    assert "did not converge" in bad[0] and "2.0e-01" in bad[0]
    assert "2 crossing face pairs are left" in bad[1]


def test_many_labels_with_large_ids_through_the_pipeline():
    """An atlas-like map (FreeSurfer-style label ids up to 2035, ~27 Voronoi cells in a ball,
    anisotropic voxels): every label's mesh from ``run_pipeline(multilabel=True)`` is
    watertight at its voxel volume, adjacent labels share their interface vertices, and the
    conforming surface has no crossing face pair."""
    from scipy.spatial import cKDTree

    from meshsmooth.metrics.quality import count_self_intersections
    from meshsmooth.multilabel.smooth import smooth_multilabel
    from meshsmooth.multilabel.surface import extract_multilabel_surface
    from meshsmooth.pipeline import run_pipeline

    n, k = 24, 30
    rng = np.random.default_rng(5)
    idx = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1)
    cell = cKDTree(rng.uniform(0, n, (k, 3))).query(idx.reshape(-1, 3))[1].reshape(n, n, n)
    ids = rng.choice(np.arange(1, 2036), k, replace=False)
    lab = ids[cell].astype(np.int32)
    lab[np.linalg.norm(idx - (n - 1) / 2, axis=-1) > n * 0.45] = 0
    affine = np.diag([0.9, 0.9, 1.5, 1.0])
    vol = LabelVolume(lab, affine)
    present = [int(v) for v in np.unique(lab) if v]
    assert len(present) >= 20 and max(present) > 1000
    res = run_pipeline(vol, multilabel=True)
    voxel = 0.9 * 0.9 * 1.5
    seen = set()
    for name, item in res.items.items():
        m = item.smoothed
        assert topology_report(m.faces)["watertight"], name
        truth = np.isin(lab, item.labels).sum() * voxel
        assert abs(compute_signed_volume(m.vertices, m.faces) - truth) <= 1e-8 * truth, name
        seen.update(item.labels)
    assert set(present) <= seen
    surface = smooth_multilabel(extract_multilabel_surface(vol))
    assert count_self_intersections(surface.vertices, surface.faces)["pairs"] == 0
    # Shared interfaces: two adjacent labels' meshes meet in the very same vertex positions.
    a, b = surface.face_labels[np.flatnonzero((surface.face_labels > 0).all(axis=1))[0]]
    va, vb = (np.round(surface.label_mesh(int(x)).vertices, 9) for x in (a, b))
    common = set(map(tuple, va)) & set(map(tuple, vb))
    shared = surface.faces[((surface.face_labels == [a, b]) | (surface.face_labels == [b, a])).all(axis=1)]
    assert {tuple(p) for p in np.round(surface.vertices[np.unique(shared)], 9)} <= common
