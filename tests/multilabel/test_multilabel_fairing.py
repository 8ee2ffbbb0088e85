"""Curvature fairing of the conforming surface (``fair_passes``): interface vertices moved
along their normals toward a mean curvature equal to its 1-ring average.

Checked against its NumPy twin, against the move it promises (along the normal, within
the cap, only interface vertices), on a voxel ball (a lower curvature spread, the
sphere's mean curvature, every volume exact) and on the BraTS cases.
"""

from __future__ import annotations

import numpy as np
import pytest

from meshsmooth.core.errors import ParameterError
from meshsmooth.core.kernels import build_adjacency
from meshsmooth.core.volume import LabelVolume
from meshsmooth.metrics.curvature import compute_curvature
from meshsmooth.multilabel._kernels._shared import compiled as _compiled
from meshsmooth.multilabel._kernels.steps import fair_steps
from meshsmooth.multilabel.classes import INTERFACE
from meshsmooth.multilabel.smooth import smooth_multilabel
from meshsmooth.multilabel.surface import extract_multilabel_surface
from meshsmooth.multilabel.topology import _topology
from tests.multilabel.test_multilabel import (
    AFFINES,
    area_weighted_h_sigma,
    check_label_surfaces,
    random_labels,
)


def _smoothed_without_fairing(lab, aff):
    s = extract_multilabel_surface(LabelVolume(lab, aff))
    sm = smooth_multilabel(s, preserve_volume=False, flip_edges=False, fair_passes=0)
    topo = _topology(s)
    indptr, indices = build_adjacency(topo["faces"], s.n_vertices)[:2]
    return s, sm, topo, indptr, indices


@pytest.mark.parametrize("aff", ["identity", "oblique", "anisotropic"])
def test_compiled_fairing_matches_numpy(aff):
    if not _compiled():
        pytest.skip("numba is not installed or MESHSMOOTH_NO_NUMBA is set")
    s, sm, topo, indptr, indices = _smoothed_without_fairing(random_labels(3, shape=(10, 9, 8)), AFFINES[aff])
    interface = topo["classes"]["kind"] == INTERFACE
    movable = interface.copy()
    movable[::7] = False
    args = (sm.vertices, topo["faces"], indptr, indices, interface, movable)
    a = fair_steps(*args, passes=3, beta=0.3, cap=0.05, backend="numba")
    b = fair_steps(*args, passes=3, beta=0.3, cap=0.05, backend="numpy")
    assert np.abs(a - b).max() < 1e-10
    assert not np.array_equal(a, sm.vertices)


def test_one_pass_moves_interface_vertices_along_their_normals_within_the_cap():
    s, sm, topo, indptr, indices = _smoothed_without_fairing(random_labels(4, shape=(10, 10, 9)), np.eye(4))
    kind = topo["classes"]["kind"]
    interface = kind == INTERFACE
    movable = interface.copy()
    movable[::5] = False
    cap = 0.04
    x0 = sm.vertices
    x1 = fair_steps(x0, topo["faces"], indptr, indices, interface, movable, passes=1, beta=0.3, cap=cap)
    d = x1 - x0
    assert not np.linalg.norm(d, axis=1)[~movable].any()  # curve, corner and held vertices stay
    moved = np.linalg.norm(d, axis=1) > 1e-9  # (a step of 1e-16 has no direction to check)
    assert moved.any()
    assert np.linalg.norm(d, axis=1).max() <= cap * (1 + 1e-12)
    # Along the unit area-weighted normal of the faces at the start of the pass.
    n = compute_curvature(x0, topo["faces"], boundary=~interface).normals
    cos = np.abs(np.einsum("ij,ij->i", d[moved], n[moved])) / np.linalg.norm(d[moved], axis=1)
    assert np.all(cos > 1 - 1e-9)
    # The cap binds somewhere here, and three passes stay within three caps.
    x3 = fair_steps(x0, topo["faces"], indptr, indices, interface, movable, passes=3, beta=0.3, cap=cap)
    assert np.linalg.norm(x3 - x0, axis=1).max() <= 3 * cap * (1 + 1e-12)


def test_fairing_evens_out_a_voxel_balls_curvature_and_keeps_its_volume(ball_labels):
    mask, radius = ball_labels
    lab = mask.astype(np.int16)
    s = extract_multilabel_surface(LabelVolume(lab, np.eye(4)))
    plain = smooth_multilabel(s, fair_passes=0)
    faired = smooth_multilabel(s)  # 3 passes
    assert faired.meta["smoothing"]["fair_passes"] == 3 and plain.meta["smoothing"]["fair_passes"] == 0
    h0 = area_weighted_h_sigma(*_vf(plain.label_mesh(1)))
    h1 = area_weighted_h_sigma(*_vf(faired.label_mesh(1)))
    assert h1 < 0.95 * h0, (h0, h1)
    # Truth: a ball's mean curvature is 1 / radius.
    h = compute_curvature(*_vf(faired.label_mesh(1))).mean
    assert np.nanmedian(h) == pytest.approx(1.0 / radius, rel=0.15)
    check_label_surfaces(faired, lab, 1.0)


def test_fair_passes_is_checked_and_reaches_the_pipeline():
    from meshsmooth.multilabel.pipeline import multilabel_pipeline

    lab = random_labels(2, shape=(6, 6, 6), n_labels=3)
    s = extract_multilabel_surface(LabelVolume(lab, np.eye(4)))
    for bad in (-1, 1.5, True, "3", None, "three", float("nan")):
        with pytest.raises(ParameterError, match="fair_passes"):
            smooth_multilabel(s, iterations=1, fair_passes=bad)
    from meshsmooth.core.labels import SCHEMAS

    # Generic labels (no regions): the pipeline's result is smooth_multilabel's own.
    pairs, _ = multilabel_pipeline(
        LabelVolume(lab, np.eye(4)), iterations=2, params={"fair_passes": 0}, schema=SCHEMAS["generic"]
    )
    assert all(sm.meta["smoothing"]["fair_passes"] == 0 for _, sm in pairs.values())
    ref = smooth_multilabel(s, iterations=2, fair_passes=0)
    name = next(iter(pairs))
    assert np.array_equal(pairs[name][1].vertices, ref.region_mesh(pairs[name][1].meta["labels"]).vertices)


def test_brats_fairing_lowers_every_labels_curvature_at_a_small_dice_cost(brats_case):
    """Measured (regions on, 0 -> 3 passes, with the centroid relaxation and the hold):
    every label and region lower, 2-11 % (whole tumour 0.393 -> 0.370, 0.428 -> 0.381);
    the largest Dice drop pat0002's 163-voxel necrosis, 0.961 -> 0.946 (about three voxel
    centres), every other label and region within 0.0045."""
    from meshsmooth.core.labels import SCHEMAS
    from meshsmooth.core.volume import crop_to_labels
    from meshsmooth.io.nifti import load_labels
    from meshsmooth.metrics.revoxelize import compute_dice, voxelize_mesh
    from meshsmooth.multilabel.pipeline import smoothing_regions
    from tests.multilabel.test_multilabel import REGIONS_2015

    case, path = brats_case
    vol = load_labels(path)
    s = extract_multilabel_surface(vol)
    reg = smoothing_regions(SCHEMAS["brats2015"], s.labels)
    without = smooth_multilabel(s, regions=reg, fair_passes=0)
    faired = smooth_multilabel(s, regions=reg)
    box = crop_to_labels(vol, margin=2)
    for name, vals in {**{str(v): [v] for v in s.labels}, **REGIONS_2015}.items():
        a, b = without.region_mesh(vals), faired.region_mesh(vals)
        assert area_weighted_h_sigma(*_vf(b)) < 0.99 * area_weighted_h_sigma(*_vf(a)), name
        truth = np.isin(box.labels, vals)
        da = compute_dice(voxelize_mesh(a.vertices, a.faces, box.shape, box.affine), truth)
        db = compute_dice(voxelize_mesh(b.vertices, b.faces, box.shape, box.affine), truth)
        assert db > da - (0.025 if name == "1" else 0.006), (name, da, db)
    assert faired.meta["smoothing"]["volume_correction"]["new_crossings"] == 0


def _vf(m):
    return m.vertices, m.faces
