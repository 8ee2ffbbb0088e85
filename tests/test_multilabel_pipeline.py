"""The two stages of the multi-label pipeline (extract once, smooth many times).

``extract_multilabel_regions`` + ``smooth_multilabel_regions`` must give exactly
what ``multilabel_pipeline`` gives (the app caches the first stage and reruns
only the second on a parameter change), must not change the extraction they
are given, and must report errors without extracting again.
"""

from __future__ import annotations

import numpy as np
import pytest

from meshsmooth.errors import ParameterError
from meshsmooth.mesh import topology_report
from meshsmooth.multilabel_pipeline import (
    MultiLabelRegions,
    extract_multilabel_regions,
    multilabel_pipeline,
    smooth_multilabel_regions,
)
from meshsmooth.quality import compute_signed_volume
from meshsmooth.volume import LabelVolume
from test_multilabel import three_sectors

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
        direct, direct_notes = multilabel_pipeline(vol, SELECTION, iterations=8, params=params,
                                                   min_component_voxels=min_voxels)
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
    assert "c" not in pairs and notes[:len(regions.notes)] == list(regions.notes)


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

    mp = importlib.import_module("meshsmooth.multilabel_pipeline")

    def boom(*a, **k):
        raise AssertionError("extracted before the parameters were checked")

    monkeypatch.setattr(mp, "extract_multilabel_surface", boom)
    vol = LabelVolume(_sectors_with_island(), AFFINE)
    with pytest.raises(ParameterError, match="unknown multi-label smoothing parameters"):
        mp.multilabel_pipeline(vol, SELECTION, params={"pass_band": 0.1})


def test_notes_say_when_flips_were_dropped_and_when_volumes_do_not_hold():
    """A noisy map where flips folded the surface (fuzz seed 72; seeds 13 and 6 did until
    the fifteenth session's relaxation and hold): the run's notes say it was smoothed
    again without flips, and every volume held; a correction that did not converge is
    never reported as held; where flips were only held back near the contacts (seed 66)
    the notes say that."""
    from meshsmooth.multilabel_pipeline import _smoothing_notes
    from test_multilabel import noisy_labels

    lab, aff = noisy_labels(72)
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
