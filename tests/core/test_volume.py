"""Cropping and coarsening keep world positions and labels right."""

import numpy as np
import pytest

from meshsmooth.core.errors import AffineError, EmptyLabelError, ParameterError
from meshsmooth.core.volume import LabelVolume, coarsen, crop_to_labels


def test_crop_keeps_world_positions_and_pads_at_the_border():
    lab = np.zeros((10, 12, 8), np.uint8)
    lab[0:3, 4:6, 2:7] = 2
    aff = np.diag([-1.5, 2.0, 3.0, 1.0])
    aff[:3, 3] = [5, -7, 9]
    vol = LabelVolume(lab, aff)
    c = crop_to_labels(vol, [2], margin=1)
    assert c.shape == (5, 4, 7)
    assert c.meta["crop_offset"] == (-1, 3, 1)
    ijk = np.argwhere(c.labels == 2)
    world_c = c.voxel_to_world(ijk)
    world_o = vol.voxel_to_world(np.argwhere(lab == 2))
    assert np.allclose(np.sort(world_c, 0), np.sort(world_o, 0))
    assert c.labels[0].sum() == 0  # the padded layer outside the array is background


def test_crop_of_absent_label_is_an_error():
    with pytest.raises(EmptyLabelError, match="no voxels"):
        crop_to_labels(LabelVolume(np.ones((3, 3, 3), np.uint8), np.eye(4)), [5])


def test_coarsen_majority_and_affine():
    lab = np.zeros((4, 4, 4), np.uint8)
    lab[:2, :2, :2] = 1
    lab[0, 0, 0] = 2
    lab[2:, 2:, 2:] = 3
    lab[2, 2, 2] = 0
    lab[3, 3, 3] = 0
    lab[2, 3, 3] = 0
    lab[3, 2, 3] = 0  # 4 of 8 are 3, 4 are 0: the tie goes to the label
    vol = LabelVolume(lab, np.diag([2.0, 2.0, 2.0, 1.0]))
    c = coarsen(vol, 2)
    assert c.labels[0, 0, 0] == 1 and c.labels[1, 1, 1] == 3 and c.labels[1, 0, 0] == 0
    # Centre of block 0 = centre of input voxels 0..1 = index 0.5 -> 1 mm.
    assert np.allclose(c.voxel_to_world([[0, 0, 0]]), [[1.0, 1.0, 1.0]])
    assert np.allclose(c.spacing, [4, 4, 4])
    assert np.allclose(c.voxel_to_world([[1, 1, 1]]), vol.voxel_to_world([[2.5, 2.5, 2.5]]))


def test_coarsen_rejects_bad_factors():
    vol = LabelVolume(np.ones((4, 4, 4), np.uint8), np.eye(4))
    for f in (0, -2, 1.5):
        with pytest.raises(ParameterError, match="integer >= 1"):
            coarsen(vol, f)


def test_singular_and_nan_affines_are_refused():
    with pytest.raises(AffineError, match="singular"):
        LabelVolume(np.ones((2, 2, 2), np.uint8), np.diag([1.0, 0.0, 1.0, 1.0]))
    a = np.eye(4)
    a[1, 1] = np.nan
    with pytest.raises(AffineError, match="NaN"):
        LabelVolume(np.ones((2, 2, 2), np.uint8), a)


def test_foreground_bounds_are_the_nonzero_box_and_crops_use_them():
    lab = np.zeros((9, 10, 11), np.uint8)
    lab[2, 3:5, 4] = 1
    lab[6, 7, 8:10] = 3
    vol = LabelVolume(lab, np.eye(4))
    nz = np.argwhere(lab)
    assert vol.foreground_bounds == [(int(a), int(b) + 1) for a, b in zip(nz.min(0), nz.max(0))]
    assert LabelVolume(np.zeros((2, 2, 2), np.uint8), np.eye(4)).foreground_bounds is None
    # A selection covering every label present crops to the same box as no selection.
    for sel in ([1, 3], [3, 1, 7]):
        a, b = crop_to_labels(vol, sel, margin=1), crop_to_labels(vol, None, margin=1)
        assert np.array_equal(a.labels, b.labels) and a.meta["crop_offset"] == b.meta["crop_offset"]
    only = crop_to_labels(vol, [3], margin=0)
    assert only.shape == (1, 1, 2) and only.meta["crop_offset"] == (6, 7, 8)


def _brute_stats(lab):
    """Counts and boxes of every non-zero label, from the voxel list."""
    counts, boxes = {}, {}
    for v in np.unique(lab[lab != 0]):
        at = np.argwhere(lab == v)
        counts[int(v)] = len(at)
        boxes[int(v)] = [(int(a), int(b) + 1) for a, b in zip(at.min(0), at.max(0))]
    return counts, boxes


@pytest.mark.parametrize("no_numba", ["", "1"])
def test_label_counts_and_boxes_match_the_voxels_on_every_layout(monkeypatch, no_numba):
    # The compiled one-pass statistics (contiguous uint8/uint16) and the NumPy path
    # (numba off, other dtypes, strided views) against the voxel list; odd sizes
    # leave a tail that fills no 8-byte word.
    monkeypatch.setenv("MESHSMOOTH_NO_NUMBA", no_numba)
    rng = np.random.default_rng(7)
    for trial in range(60):
        shape = tuple(int(s) for s in rng.integers(1, 14, 3))
        lab = (rng.random(shape) < rng.random() * 0.3) * rng.integers(1, 6, shape)
        lab[tuple(rng.integers(0, s) for s in shape)] = 300 if trial % 5 == 0 else 255
        dtype = [np.uint8, np.uint16, np.int32][trial % 3]
        if dtype == np.uint8:
            lab = np.minimum(lab, 255)
        lab = lab.astype(dtype)
        lab = [lab, np.asfortranarray(lab), lab[:, ::-1], np.asfortranarray(lab)[::2]][trial % 4]
        vol = LabelVolume(lab, np.eye(4))
        counts, boxes = _brute_stats(lab)
        assert vol.label_counts == counts
        assert vol.label_bounds == boxes
        assert vol.foreground_bounds == (
            None
            if not boxes
            else [(min(b[ax][0] for b in boxes.values()), max(b[ax][1] for b in boxes.values())) for ax in range(3)]
        )
        # A crop to some labels is the box of their voxels (absent values ignored).
        if boxes:
            pick = [v for v in boxes if rng.random() < 0.5] or [next(iter(boxes))]
            at = np.argwhere(np.isin(lab, pick))
            got = crop_to_labels(vol, pick + [99], margin=0)
            assert got.meta["crop_offset"] == tuple(int(a) for a in at.min(0))
            assert got.shape == tuple(int(s) for s in at.max(0) - at.min(0) + 1)
