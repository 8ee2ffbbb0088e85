"""Fidelity measures of a smoothed multi-label surface against its voxels.

* distance of the smoothed vertices from the voxel-boundary (staircase) surface;
* per label / region: enclosed volume against voxel truth, and the Dice overlap of
  the re-voxelised surface with the voxel mask.
"""

from __future__ import annotations

import numpy as np

from meshsmooth.core.mesh import topology_report
from meshsmooth.metrics.quality import compute_signed_volume
from meshsmooth.metrics.revoxelize import compute_dice, voxelize_mesh
from meshsmooth.multilabel.surface import MultiLabelSurface

__all__ = ["compute_staircase_distance", "measure_multilabel_fidelity"]


def compute_staircase_distance(surface: MultiLabelSurface, labels=None, *, k: int = 16) -> np.ndarray:
    """Distance of each vertex of a label's (or region's) surface from its staircase, mm.

    The staircase (voxel-boundary) surface is the union of axis-aligned voxel
    faces; each staircase triangle's bounding box lies in its voxel face and the
    triangles cover the faces, so the distance to the union of those boxes is the
    distance to the staircase. It is computed in voxel coordinates (exact there)
    over the ``k`` boxes with the nearest centres, and the offset is mapped to
    world mm: for anisotropic voxels the result is an upper bound.

    Parameters
    ----------
    surface : MultiLabelSurface
    labels : int or sequence of int, optional
        Label(s) whose closed surface is measured; default the whole surface.
    k : int, default: 16
        Candidate boxes per vertex.

    Returns
    -------
    (p,) float
        mm, one value per vertex used by that surface.
    """
    from scipy.spatial import cKDTree

    if labels is None:
        f = surface.staircase_faces
    else:
        f, _ = surface.region_faces(labels, staircase=True)
    aff = surface.meta["affine"]
    inv = np.linalg.inv(aff)
    sv = surface.staircase_vertices @ inv[:3, :3].T + inv[:3, 3]
    xv = surface.vertices @ inv[:3, :3].T + inv[:3, 3]
    tri = sv[f]
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    used = np.unique(f)
    p = xv[used]
    tree = cKDTree(0.5 * (lo + hi))
    kk = int(min(k, len(lo)))
    _, idx = tree.query(p, k=kk)
    idx = idx.reshape(len(p), kk)
    off = np.maximum(np.maximum(lo[idx] - p[:, None, :], 0.0), p[:, None, :] - hi[idx])
    off_mm = off @ aff[:3, :3].T
    d = np.linalg.norm(off_mm, axis=2)
    return d.min(axis=1)


def measure_multilabel_fidelity(
    surface: MultiLabelSurface, regions: dict, *, shape, affine, labels_grid: np.ndarray
) -> list:
    """Volume error, Dice and staircase distance per label or region.

    Parameters
    ----------
    surface : MultiLabelSurface
        Smoothed (or not) surface of ``labels_grid``.
    regions : dict
        ``{name: [label values]}``.
    shape, affine
        Grid of ``labels_grid`` (voxel ijk to world mm).
    labels_grid : (i, j, k) int
        The voxel labels (truth).

    Returns
    -------
    list of dict
        ``name``, ``labels``, ``voxels``, ``volume_mm3``, ``truth_mm3``,
        ``volume_error_pct``, ``dice``, ``max_distance_mm``, ``watertight``.
    """
    rows = []
    for name, vals in regions.items():
        mesh = surface.region_mesh(vals, name=name)
        truth_mask = np.isin(labels_grid, list(vals))
        truth = float(truth_mask.sum()) * surface.voxel_volume
        vol = compute_signed_volume(mesh.vertices, mesh.faces)
        mask = voxelize_mesh(mesh.vertices, mesh.faces, shape, affine)
        dist = compute_staircase_distance(surface, vals)
        rows.append(
            {
                "name": name,
                "labels": list(vals),
                "voxels": int(truth_mask.sum()),
                "volume_mm3": vol,
                "truth_mm3": truth,
                "volume_error_pct": 100.0 * (vol - truth) / truth if truth else float("nan"),
                "dice": compute_dice(mask, truth_mask),
                "max_distance_mm": float(dist.max()),
                "watertight": topology_report(mesh.faces)["watertight"],
            }
        )
    return rows
