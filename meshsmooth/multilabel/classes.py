"""Vertex classes of a conforming multi-label surface.

Vertices are classified by the label pairs (interfaces) of their faces:

* **interface** vertices (every face on one label pair) move within their
  interface;
* **curve** vertices (faces of two or more label pairs, three labels, exactly two
  junction-edge neighbours) move along their junction curve;
* **corner** vertices (curve ends, branch points, four or more labels, unused
  vertices) stay, except where a region's surface passes through them
  (:mod:`meshsmooth.multilabel.regions`).

Flips inside interfaces keep every vertex's class and every junction edge, so one
classification serves every pass of the smoothing.
"""

from __future__ import annotations

import numpy as np

__all__ = ["INTERFACE", "CURVE", "CORNER", "classify_vertices"]

INTERFACE, CURVE, CORNER = 0, 1, 2


def _pair_ids(face_labels):
    lo = face_labels.min(axis=1)
    hi = face_labels.max(axis=1)
    base = int(face_labels.max()) + 1
    return lo * base + hi, base


def _unique_edges(faces, n_vertices):
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = np.minimum(e[:, 0], e[:, 1]) * n_vertices + np.maximum(e[:, 0], e[:, 1])
    ukey, inv = np.unique(key, return_inverse=True)
    edges = np.stack([ukey // n_vertices, ukey % n_vertices], axis=1)
    return edges, inv.ravel()


def _spread(index, values, size):
    """Smallest and largest of ``values`` per ``index`` (empty slots: +-1)."""
    lo = np.full(size, np.iinfo(np.int64).max)
    hi = np.full(size, -1, np.int64)
    np.minimum.at(lo, index, values)
    np.maximum.at(hi, index, values)
    return lo, hi


def classify_vertices(faces: np.ndarray, face_labels: np.ndarray, n_vertices: int) -> dict:
    """Classify vertices of a multi-label surface as interface, curve or corner.

    Parameters
    ----------
    faces : (m, 3) int
    face_labels : (m, 2) int
    n_vertices : int

    Returns
    -------
    dict
        ``kind`` (n,) int8 (``INTERFACE`` 0, ``CURVE`` 1, ``CORNER`` 2),
        ``edges`` (e, 2) int (unique, sorted), ``junction_edge`` (e,) bool (faces of
        two or more label pairs meet there), ``n_labels`` (n,) int (distinct labels
        around each vertex; counted exactly where it is above 2, else 2 or 0).
    """
    faces = np.asarray(faces, np.int64)
    fl = np.asarray(face_labels, np.int64)
    n = int(n_vertices)
    pid, _ = _pair_ids(fl)
    lo, hi = _spread(faces.ravel(), np.repeat(pid, 3), n)
    used = hi >= 0
    multi = used & (lo != hi)
    edges, inv = _unique_edges(faces, n)
    elo, ehi = _spread(inv, np.tile(pid, 3), len(edges))
    junction = elo != ehi
    valence = np.bincount(edges[junction].ravel(), minlength=n)
    n_labels = np.where(used, 2, 0)
    # Exact label counts only where several label pairs meet (a few percent of vertices).
    fm = np.flatnonzero(multi[faces].any(axis=1))
    corner_v = faces[fm].ravel()
    keep = multi[corner_v]
    base = int(fl.max()) + 1
    vl = np.unique(
        np.concatenate(
            [
                corner_v[keep] * base + np.repeat(fl[fm, 0], 3)[keep],
                corner_v[keep] * base + np.repeat(fl[fm, 1], 3)[keep],
            ]
        )
    )
    n_labels[multi] = np.bincount(vl // base, minlength=n)[multi]
    kind = np.full(n, INTERFACE, np.int8)
    kind[multi] = CURVE
    kind[multi & ((n_labels >= 4) | (valence != 2))] = CORNER
    kind[~used] = CORNER  # unused vertices never move
    return {"kind": kind, "edges": edges, "junction_edge": junction, "n_labels": n_labels}


def _classify_for_smoothing(faces, face_labels, n):
    """What smoothing needs of :func:`classify_vertices`: ``kind``, ``n_labels``,
    ``junction_edges`` (e, 2) (``a < b``, sorted) and their ``junction_keys``
    (``a * n + b``); compiled where numba is available, same values."""
    from meshsmooth.multilabel._kernels.operator import vertex_classes

    pid, _ = _pair_ids(np.asarray(face_labels, np.int64))
    done = vertex_classes(faces, face_labels, pid, n) if len(faces) else None
    if done is not None:
        kind, n_labels, a, b = done
        je = np.stack([a, b], axis=1)
    else:
        cls = classify_vertices(faces, face_labels, n)
        kind, n_labels, je = cls["kind"], cls["n_labels"], cls["edges"][cls["junction_edge"]]
    return {
        "kind": kind,
        "n_labels": n_labels,
        "junction_edges": je,
        "junction_keys": je[:, 0].astype(np.int64) * n + je[:, 1],
    }


def _curve_ends(kinds, junction_edges, n):
    """The two junction-edge neighbours of each curve vertex, (n, 2) int (-1: none)."""
    ends = np.full((n, 2), -1, np.int64)
    je = junction_edges
    half = np.concatenate([je, je[:, ::-1]])
    half = half[kinds[half[:, 0]] == CURVE]
    order = np.argsort(half[:, 0], kind="stable")
    half = half[order]
    first = np.r_[True, half[1:, 0] != half[:-1, 0]][: len(half)]
    ends[half[first, 0], 0] = half[first, 1]
    ends[half[~first, 0], 1] = half[~first, 1]
    return ends
