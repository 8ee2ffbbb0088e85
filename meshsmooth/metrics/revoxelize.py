"""Inside tests of a closed surface at voxel centres (re-voxelisation).

The winding number of a closed, outward triangle surface at every voxel centre
of a grid is counted along rays parallel to the k axis: each triangle crossing
the ray of column (i, j) above a centre adds +1 where it faces +k (the ray
leaves the solid) and -1 where it faces -k. Inside points get 1 (more for
overlapping shells), outside points 0. Everything is vectorised: triangles are
binned by the integer columns of their (i, j) bounding box, and the counts are
accumulated with a difference array along k.

Rays are shifted by a tiny irrational offset within the column so that they
never pass exactly through vertices or edges of a staircase (half-integer)
surface.
"""

from __future__ import annotations

import numpy as np

from meshsmooth.core.errors import ParameterError
from meshsmooth.core.volume import validate_affine

__all__ = ["compute_winding_grid", "voxelize_mesh", "compute_dice"]

_RAY_SHIFT = (1.2345e-7 * np.sqrt(2.0), 2.3456e-7 * np.sqrt(3.0))


def compute_winding_grid(vertices: np.ndarray, faces: np.ndarray, shape, affine) -> np.ndarray:
    """Winding number of the surface at every voxel centre of a grid.

    Parameters
    ----------
    vertices : (n, 3) float
        World mm (RAS).
    faces : (m, 3) int
        Closed surface, counter-clockwise seen from outside.
    shape : (3,) int
        Grid shape (i, j, k).
    affine : (4, 4) float
        Voxel (ijk) to world mm of the grid.

    Returns
    -------
    (i, j, k) int32
        1 inside, 0 outside (for a closed, outward, non-self-intersecting surface).
    """
    shape = tuple(int(s) for s in shape)
    if len(shape) != 3 or min(shape) < 1:
        raise ParameterError(f"shape must be three positive ints, got {shape}")
    aff = validate_affine(affine)
    inv = np.linalg.inv(aff)
    v = np.asarray(vertices, np.float64) @ inv[:3, :3].T + inv[:3, 3]
    f = np.asarray(faces, np.int64)
    v = v.copy()
    v[:, 0] -= _RAY_SHIFT[0]
    v[:, 1] -= _RAY_SHIFT[1]
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    # Twice the signed area of the projection on (i, j); its sign is the k-facing.
    area2 = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    keep = area2 != 0
    a, b, c, area2 = a[keep], b[keep], c[keep], area2[keep]
    p = np.stack([a, b, c], axis=1)
    lo = np.ceil(p[:, :, :2].min(axis=1)).astype(np.int64)
    hi = np.floor(p[:, :, :2].max(axis=1)).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi[:, 0] = np.minimum(hi[:, 0], shape[0] - 1)
    hi[:, 1] = np.minimum(hi[:, 1], shape[1] - 1)
    ni = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0)
    nj = np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)
    cnt = ni * nj
    tri = np.repeat(np.arange(len(a)), cnt)
    local = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    ci = lo[tri, 0] + local // nj[tri]
    cj = lo[tri, 1] + local % nj[tri]
    # Barycentric coordinates of the column (ci, cj) in the projected triangle.
    pa, pb, pc = a[tri], b[tri], c[tri]
    ar = area2[tri]
    w0 = ((pb[:, 0] - ci) * (pc[:, 1] - cj) - (pb[:, 1] - cj) * (pc[:, 0] - ci)) / ar
    w1 = ((pc[:, 0] - ci) * (pa[:, 1] - cj) - (pc[:, 1] - cj) * (pa[:, 0] - ci)) / ar
    w2 = 1.0 - w0 - w1
    hit = (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
    z = w0 * pa[:, 2] + w1 * pb[:, 2] + w2 * pc[:, 2]
    ci, cj, z = ci[hit], cj[hit], z[hit]
    sign = np.where(ar[hit] > 0, 1, -1).astype(np.int32)
    if np.linalg.det(aff[:3, :3]) < 0:
        sign = -sign  # the world-to-voxel map mirrors, so the winding flips
    # Crossing at height z counts for every centre k < z.
    top = np.clip(np.ceil(z).astype(np.int64), 0, shape[2])
    diff = np.zeros((shape[0], shape[1], shape[2] + 1), np.int32)
    np.add.at(diff, (ci, cj, np.zeros_like(ci)), sign)
    np.add.at(diff, (ci, cj, top), -sign)
    return np.cumsum(diff, axis=2, dtype=np.int32)[:, :, : shape[2]]


def voxelize_mesh(vertices: np.ndarray, faces: np.ndarray, shape, affine) -> np.ndarray:
    """Boolean mask of the voxel centres inside a closed surface.

    See :func:`compute_winding_grid`; a centre is inside where the winding
    number is positive.

    Returns
    -------
    (i, j, k) bool
    """
    return compute_winding_grid(vertices, faces, shape, affine) > 0


def compute_dice(a: np.ndarray, b: np.ndarray) -> float:
    """Dice overlap ``2 |A & B| / (|A| + |B|)`` of two boolean masks (1 for two empty masks)."""
    a, b = np.asarray(a), np.asarray(b)
    for name, m in (("a", a), ("b", b)):
        if m.dtype.kind not in "biuf":
            raise ParameterError(f"mask {name} must be a boolean or numeric array, got dtype {m.dtype}")
    a = a.astype(bool, copy=False)
    b = b.astype(bool, copy=False)
    if a.shape != b.shape:
        raise ParameterError(f"masks must have the same shape, got {a.shape} and {b.shape}")
    s = int(a.sum()) + int(b.sum())
    return 1.0 if s == 0 else 2.0 * int(np.logical_and(a, b).sum()) / s
