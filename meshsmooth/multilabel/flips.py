"""Delaunay edge flips inside the interfaces of a conforming multi-label surface.

The cuberille surface is a grid of split squares: every triangle is a right
isosceles one (aspect ratio ``R / (2 r)`` = 1.207) and no vertex motion within a
square grid makes it better. Once smoothing has rounded the staircase, flipping
each edge whose two opposite angles sum to more than pi (the Delaunay test) and
relaxing tangentially gives near-equilateral triangles.

Only edges inside one interface are flipped: edges with exactly two faces that
separate the same two labels, with consistent orientation. Junction edges (where
three or more labels meet), non-manifold contact edges and the edges of the
split wedges keep their faces, so every label's surface stays closed, the
interfaces stay shared and each face keeps its two labels and its components.
A flip is refused where the new edge exists already, or where either new
triangle's normal turns by more than about 78 degrees from the pair's normal.

Frames: any (positions are only used for angles and normals).
"""

from __future__ import annotations

import numpy as np

from meshsmooth.multilabel.volume import cross_rows

__all__ = ["orient_by_label", "flip_interface_edges"]


def orient_by_label(faces: np.ndarray, face_labels: np.ndarray) -> tuple:
    """Wind every face out of its smaller label.

    Parameters
    ----------
    faces : (m, 3) int
    face_labels : (m, 2) int
        Inside label first (the normal points from the first into the second).

    Returns
    -------
    faces : (m, 3) int
        New array; rows whose labels were in decreasing order are reversed.
    face_labels : (m, 2) int
        New array, each row increasing.
    """
    f = np.array(faces, dtype=np.int64, copy=True)
    fl = np.array(face_labels, dtype=np.int64, copy=True)
    swap = fl[:, 0] > fl[:, 1]
    f[swap] = f[swap][:, ::-1]
    fl[swap] = fl[swap][:, ::-1]
    return f, fl


def _angles_at(p, q, r):
    """Angle at ``p`` of triangles ``(p, q, r)``, radians."""
    u = q - p
    v = r - p
    return np.arctan2(np.linalg.norm(cross_rows(u, v), axis=1), np.einsum("ij,ij->i", u, v))


def _flip_once(x, faces, face_labels, n_vertices, min_cos):
    m = len(faces)
    n = int(n_vertices)
    a = faces.ravel()
    b = faces[:, [1, 2, 0]].ravel()
    c = faces[:, [2, 0, 1]].ravel()
    face = np.repeat(np.arange(m), 3)
    key = np.minimum(a, b) * n + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    brk = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    count = np.diff(np.r_[brk, len(ks)])
    edge_keys = ks[brk]
    two = brk[count == 2]
    h1, h2 = order[two], order[two + 1]
    f1, f2 = face[h1], face[h2]
    ok = (face_labels[f1] == face_labels[f2]).all(axis=1) & (a[h1] == b[h2]) & (b[h1] == a[h2])
    h1, f1, f2 = h1[ok], f1[ok], f2[ok]
    h2 = h2[ok]
    pa, pb, pc, pd = a[h1], b[h1], c[h1], c[h2]
    new_key = np.minimum(pc, pd) * n + np.maximum(pc, pd)
    pos = np.minimum(np.searchsorted(edge_keys, new_key), len(edge_keys) - 1)
    keep = np.flatnonzero((pc != pd) & (edge_keys[pos] != new_key))
    xa, xb, xc, xd = x[pa[keep]], x[pb[keep]], x[pc[keep]], x[pd[keep]]
    angle_sum = _angles_at(xc, xa, xb) + _angles_at(xd, xa, xb)
    sel = angle_sum > np.pi + 1e-9
    keep, angle_sum = keep[sel], angle_sum[sel]
    xa, xb, xc, xd = xa[sel], xb[sel], xc[sel], xd[sel]
    # The old pair's (area-weighted) normal; each new triangle must face its way.
    n_old = cross_rows(xb - xa, xc - xa) + cross_rows(xa - xb, xd - xb)
    len_old = np.linalg.norm(n_old, axis=1)
    sel = np.ones(len(keep), bool)
    for p, q, r in ((xa, xd, xc), (xd, xb, xc)):
        nt = cross_rows(q - p, r - p)
        sel &= np.einsum("ij,ij->i", nt, n_old) > min_cos * np.linalg.norm(nt, axis=1) * len_old
    ok = np.zeros(len(pa), bool)
    ok[keep[sel]] = True
    angle_sum_all = np.zeros(len(pa))
    angle_sum_all[keep] = angle_sum
    angle_sum = angle_sum_all
    idx = np.flatnonzero(ok)
    if len(idx) == 0:
        return faces, 0
    # Independent set: a flip is done where it is the strongest candidate on both
    # its faces (ties broken by position, so the result is deterministic). Each face's
    # winner is kept as a rank: two candidates whose perturbed scores round to the same
    # number must not both win a face they share (that rewrote the face twice and
    # opened the surface: fuzz seed 7132).
    score = angle_sum[idx] + 1e-12 * np.arange(len(idx)) / len(idx)
    rank = np.empty(len(idx), np.int64)
    rank[np.lexsort((np.arange(len(idx)), score))] = np.arange(len(idx))
    best = np.full(m, -1, np.int64)
    np.maximum.at(best, f1[idx], rank)
    np.maximum.at(best, f2[idx], rank)
    idx = idx[(best[f1[idx]] == rank) & (best[f2[idx]] == rank)]
    # Two flips of one round must not create the same edge.
    _, first = np.unique(new_key[idx], return_index=True)
    idx = idx[np.sort(first)]
    out = faces.copy()
    out[f1[idx]] = np.stack([pa[idx], pd[idx], pc[idx]], axis=1)
    out[f2[idx]] = np.stack([pd[idx], pb[idx], pc[idx]], axis=1)
    return out, int(len(idx))


def flip_interface_edges(
    vertices: np.ndarray, faces: np.ndarray, face_labels: np.ndarray, *, rounds: int = 20, min_cos: float = 0.2
) -> tuple:
    """Delaunay-flip the edges inside each interface of a multi-label surface.

    Parameters
    ----------
    vertices : (n, 3) float
        Positions (world mm); not modified.
    faces : (m, 3) int
        Triangles, wound out of their smaller label (see :func:`orient_by_label`).
    face_labels : (m, 2) int
        Increasing rows.
    rounds : int, default: 20
        Rounds of simultaneous, independent flips; stops early when none is left.
    min_cos : float, default: 0.2
        Smallest cosine, in [-1, 1), between a new triangle's normal and the
        normal of the pair it replaces.

    Returns
    -------
    faces : (m, 3) int
        New array; row ``i`` still separates ``face_labels[i]`` with the same
        orientation, so each face keeps its labels and components.
    n_flips : int
    """
    x = np.asarray(vertices, np.float64)
    f = np.array(faces, dtype=np.int64, copy=True)
    fl = np.asarray(face_labels, np.int64)
    from meshsmooth.multilabel._kernels.flips import flip_round

    total = 0
    for _ in range(int(rounds)):
        done = flip_round(x, f, fl, float(min_cos))
        f, k = done if done is not None else _flip_once(x, f, fl, len(x), float(min_cos))
        total += k
        if k == 0:
            break
    return f, total
