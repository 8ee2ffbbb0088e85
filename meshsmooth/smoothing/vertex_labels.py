"""Labels on surface vertices: read from the label volume, and the weights of label-aware smoothing.

:func:`vertex_labels_from_volume` gives each vertex of a surface the label of
the voxels under it; :func:`label_aware_weights` and
:func:`label_aware_step_scale` turn those labels into the neighbour weights and
step factors of :func:`meshsmooth.smoothing.methods.smooth_label_aware_taubin`.
"""

from __future__ import annotations

import numpy as np

from meshsmooth.core.errors import EmptyLabelError
from meshsmooth.core.mesh import as_vertices
from meshsmooth.smoothing.operators import MeshOperator

__all__ = ["vertex_labels_from_volume", "label_aware_weights", "label_aware_step_scale"]


def vertex_labels_from_volume(vertices_world_mm, volume, labels=None) -> np.ndarray:
    """Label of the nearest foreground voxel under each surface vertex.

    Vertices are mapped to voxel coordinates (ijk) with the inverse affine.
    Among the 8 voxels around each vertex, the nearest one (in world mm) whose
    label is foreground gives the label; a vertex with no foreground voxel
    around it (it moved away, or lies outside the grid) takes the label of
    the nearest foreground voxel anywhere (Euclidean distance transform with
    the voxel spacing).

    Parameters
    ----------
    vertices_world_mm : (n, 3) float
        Positions in world mm (RAS).
    volume : LabelVolume
    labels : sequence of int, optional
        Label values that count as foreground; default every non-zero label.

    Returns
    -------
    (n,) int64
        The label value of each vertex.

    Raises
    ------
    EmptyLabelError
        If no voxel is foreground.
    """
    x = as_vertices(vertices_world_mm)
    lab = np.asarray(volume.labels)
    fg = lab != 0 if labels is None else np.isin(lab, np.asarray(list(labels)))
    if not fg.any():
        raise EmptyLabelError(
            f"no foreground voxels for labels "
            f"{list(labels) if labels is not None else 'non-zero'}; labels "
            f"present: {volume.present_labels}"
        )
    A = np.asarray(volume.affine, dtype=np.float64)
    M = A[:3, :3]
    ijk = np.linalg.solve(M, (x - A[:3, 3]).T).T
    shape = np.array(lab.shape)
    base = np.floor(ijk).astype(np.int64)
    best = np.full(len(x), np.inf)
    out = np.zeros(len(x), np.int64)
    for corner in np.ndindex(2, 2, 2):
        c = base + np.array(corner)
        inside = np.all((c >= 0) & (c < shape), axis=1)
        cc = np.clip(c, 0, shape - 1)
        is_fg = inside & fg[cc[:, 0], cc[:, 1], cc[:, 2]]
        d = np.linalg.norm((c - ijk) @ M.T, axis=1)
        take = is_fg & (d < best)
        best[take] = d[take]
        out[take] = lab[cc[take, 0], cc[take, 1], cc[take, 2]]
    miss = ~np.isfinite(best)
    if miss.any():
        from scipy import ndimage

        _, idx = ndimage.distance_transform_edt(~fg, sampling=volume.spacing, return_indices=True)
        r = np.clip(np.rint(ijk[miss]).astype(np.int64), 0, shape - 1)
        near = idx[:, r[:, 0], r[:, 1], r[:, 2]]
        out[miss] = lab[near[0], near[1], near[2]]
    return out


def label_aware_weights(op: MeshOperator, vertex_labels, w_cross: float) -> np.ndarray:
    """Row-normalised weights: 1 between vertices of one label, ``w_cross`` across labels.

    Parameters
    ----------
    op : MeshOperator
    vertex_labels : (n,) int
    w_cross : float
        In [0, 1].

    Returns
    -------
    (nnz,) float64
        Aligned with ``op.indices`` (multiplied into the operator's own
        weights, then each row normalised); a row whose weights are all 0
        (every neighbour of another label with ``w_cross = 0``) is all 0 and
        its vertex stays.
    """
    lab = np.asarray(vertex_labels)
    same = lab[op.rows] == lab[op.indices]
    raw = np.where(same, 1.0, float(w_cross))
    return op.with_row_weights(raw)


def label_aware_step_scale(op: MeshOperator, vertex_labels, w_cross: float) -> np.ndarray:
    """(n,) per-vertex step factor of the ``"damped"`` label-aware mode, in [w_cross, 1].

    The operator-weighted mean, over a vertex's neighbours, of 1 (same label)
    or ``w_cross`` (other label): 1 inside a region, less on a label border.
    """
    lab = np.asarray(vertex_labels)
    same = lab[op.rows] == lab[op.indices]
    raw = np.where(same, 1.0, float(w_cross))
    w = op.weights if op.weights is not None else np.repeat(1.0 / np.maximum(op.degree, 1), op.degree)
    s = np.bincount(op.rows, weights=raw * w, minlength=op.n_vertices)
    return np.where(op.degree > 0, s, 1.0)
