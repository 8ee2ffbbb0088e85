"""Composite regions on a multi-label surface: which sheet each junction curve leaves
behind, which corners move on a region's surface, and the volume correction's weights.

A curve vertex has three labels around it, so three sheets (label pairs). The first
region (in priority order) that holds one or two of the three labels splits them: two
sheets bound the region, the third lies inside or outside it. The curve is smoothed as
a vertex of the region's surface, so the region has no crease along the curves where
the labels inside it meet. A corner is a regular point of the first region's surface
with a face at it wherever those faces make one closed fan around it, and moves on
that surface. The volume correction weighs each vertex ``_CORRECTION_BASE ** rank``
of the first region whose surface passes through it, so the labels inside a region
trade volume across the sheets they share before the region's surface moves.
"""

from __future__ import annotations

import numpy as np

from meshsmooth.multilabel.classes import CORNER, CURVE, INTERFACE, _pair_ids, _spread

__all__ = ["region_sheets"]

# Volume-correction weight per rank of the region a vertex bounds (region_sheets): with the
# three BraTS regions 0.6 ** 3 on the tumour core's surface, 1 inside every region. A lower
# base smooths the tumour core more but moves the enhancing label, which pays for it,
# further from its voxel boundary (with 0.5 more than a voxel on BraTS pat0002).
_CORRECTION_BASE = 0.6


def region_sheets(faces: np.ndarray, face_labels: np.ndarray, kind: np.ndarray, regions) -> dict:
    """Which sheet each junction curve leaves behind, and how freely each vertex may
    move in the volume correction, from composite regions in priority order.

    Three labels meet at a curve vertex, so three sheets (label pairs) do. The
    first region of ``regions`` that holds one or two of the three labels splits
    them: two sheets are that region's boundary, the third (between the two labels
    on the same side) lies inside or outside it. The curve is then smoothed as a
    vertex of the region's boundary (see :func:`meshsmooth.multilabel.operator.build_multilabel_operator`), so the
    region's surface has no crease along the curves of the labels inside it; the
    third sheet follows. A curve no region splits keeps the ``w_cross`` rule. A corner
    moves on the surface of the first region with a face at it, where those faces make
    one closed fan around it (:func:`_corner_regions`); else it stays.

    The volume correction weighs each vertex by ``_CORRECTION_BASE ** c`` (0.6) in its
    minimum-norm step, ``c`` the rank of the first region whose boundary passes through
    the vertex (``len(regions)`` for the first, ..., 1 for the last; 0 for none): the
    labels inside a region trade volume across their shared sheets before its own
    surface moves.

    Parameters
    ----------
    faces : (m, 3) int
    face_labels : (m, 2) int
    kind : (n,) int8
        Vertex classes (:func:`meshsmooth.multilabel.classes.classify_vertices`).
    regions : sequence of label tuples
        Priority order, first kept smoothest.

    Returns
    -------
    dict
        ``vertex_pair`` (n,) int64: label-pair id of each interface vertex (-1 elsewhere);
        ``internal_pair`` (n,) int64: per curve vertex the pair id of the sheet it does not
        follow (-1: no region splits its labels); ``weights`` (n,) float, in (0, 1],
        the volume correction's vertex weights; ``split_curves`` (int), curve vertices
        a region splits; ``corner_region`` (n,) int64, the region each corner moves on
        (-1: held); ``region_boundary`` (regions, m) bool, the faces bounding each
        region; ``free_corners`` (int); ``split_region`` (n,) int64, the rank of the
        region that splits each curve vertex (-1: none); ``face_pair`` (m,) int64, each
        face's label-pair id (the ids of ``internal_pair``).
    """
    faces = np.asarray(faces, np.int64)
    fl = np.asarray(face_labels, np.int64)
    n = len(kind)
    pid, base = _pair_ids(fl)
    lo, hi = _spread(faces.ravel(), np.repeat(pid, 3), n)
    vertex_pair = np.where((hi >= 0) & (lo == hi) & (kind == INTERFACE), lo, -1)
    internal = np.full(n, -1, np.int64)
    weights = np.ones(n)
    if not regions:
        return {
            "vertex_pair": vertex_pair,
            "internal_pair": internal,
            "weights": weights,
            "split_curves": 0,
            "split_region": np.full(n, -1, np.int64),
            "face_pair": pid,
            "corner_region": np.full(n, -1, np.int64),
            "region_boundary": np.zeros((0, len(fl)), bool),
            "free_corners": 0,
        }
    # The three labels of every curve vertex, sorted.
    curve = np.flatnonzero(kind == CURVE)
    is_curve = np.zeros(n, bool)
    is_curve[curve] = True
    fv = faces.ravel()
    sel = is_curve[fv]
    fi = np.repeat(np.arange(len(faces)), 3)[sel]
    keys = np.unique(np.concatenate([fv[sel] * base + fl[fi, 0], fv[sel] * base + fl[fi, 1]]))
    owner, lab = keys // base, keys % base
    count = np.bincount(owner, minlength=n)
    three = curve[count[curve] == 3]
    start = np.searchsorted(owner, three)
    labs = np.stack([lab[start], lab[start + 1], lab[start + 2]], axis=1)
    todo = np.ones(len(three), bool)
    split_region = np.full(n, -1, np.int64)
    for rank, region in enumerate(regions):
        inside = np.isin(labs, region)
        k = inside.sum(axis=1)
        hit = todo & ((k == 1) | (k == 2))
        # The two labels on the same side of the region: inside if two are, else outside.
        same = inside == (k == 2)[:, None]
        pick = np.sort(np.where(same, labs, np.iinfo(np.int64).max), axis=1)[:, :2]
        internal[three[hit]] = pick[hit, 0] * base + pick[hit, 1]
        split_region[three[hit]] = rank
        todo &= ~hit
    cost = np.zeros(len(fl))
    boundary = np.zeros((len(regions), len(fl)), bool)
    for rank, region in enumerate(regions):
        inside = np.isin(fl, region)
        boundary[rank] = inside[:, 0] ^ inside[:, 1]
        cost = np.maximum(cost, np.where(boundary[rank], len(regions) - rank, 0))
    vcost = np.zeros(n)
    np.maximum.at(vcost, faces.ravel(), np.repeat(cost, 3))
    weights = _CORRECTION_BASE**vcost
    corner_region = _corner_regions(faces, fl, kind, regions, boundary)
    return {
        "vertex_pair": vertex_pair,
        "internal_pair": internal,
        "weights": weights,
        "split_curves": int(np.count_nonzero(internal >= 0)),
        "split_region": split_region,
        "face_pair": pid,
        "corner_region": corner_region,
        "region_boundary": boundary,
        "free_corners": int(np.count_nonzero(corner_region >= 0)),
    }


def _corner_regions(faces, face_labels, kind, regions, boundary):
    """Per vertex, the index of the region whose surface each corner moves on (-1: none).

    A corner's region is the first one with a face of its surface at the corner; the
    corner moves (as a vertex of that surface, :func:`_corner_keys`) only where those
    faces make one closed fan around it, a disk of the region's surface, so the corner
    is a regular point of it. Faces are oriented out of the region
    (``boundary[r]``: which face rows bound region ``r``).
    """
    n = len(kind)
    out = np.full(n, -1, np.int64)
    fi, slot = np.nonzero(kind[faces] == CORNER)
    if not len(fi):
        return out
    corner = faces[fi, slot]
    undecided = np.ones(n, bool)
    for r, region in enumerate(regions):
        on = boundary[r][fi] & undecided[corner]
        c, f, s = corner[on], fi[on], slot[on]
        undecided[c] = False  # the first region with a face at the corner decides
        if not len(c):
            continue
        # The fan's edges, opposite the corner, in the order of faces oriented out of the
        # region: a closed disk is one cycle, each neighbour once a tail and once a head.
        tail, head = faces[f, (s + 1) % 3], faces[f, (s + 2) % 3]
        flip = ~np.isin(face_labels[f, 0], region)
        tail, head = np.where(flip, head, tail), np.where(flip, tail, head)
        tkey, hkey = c * n + tail, c * n + head
        cand = np.unique(c)
        bad = np.zeros(n, bool)
        tk, tcount = np.unique(tkey, return_counts=True)
        hk, hcount = np.unique(hkey, return_counts=True)
        bad[tk[tcount > 1] // n] = True
        bad[hk[hcount > 1] // n] = True
        if len(tk) != len(hk) or np.any(tk != hk):
            mism = np.setxor1d(tk, hk)
            bad[mism // n] = True
        fan = np.bincount(c, minlength=n)
        bad[cand[fan[cand] < 3]] = True
        ok = ~bad[c]
        if np.any(ok):
            from scipy.sparse import coo_matrix
            from scipy.sparse.csgraph import connected_components

            keys = np.unique(tkey[ok])
            a, b = np.searchsorted(keys, tkey[ok]), np.searchsorted(keys, hkey[ok])
            graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(len(keys), len(keys)))
            _, comp = connected_components(graph, directed=False)
            cycles = np.bincount(np.unique(keys // n * len(keys) + comp) // len(keys), minlength=n)
            bad[cand[cycles[cand] != 1]] = True
        good = cand[~bad[cand]]
        out[good] = r
    return out


def _corner_keys(faces, sheets):
    """Sorted ``c * n + j`` of each corner ``c`` that moves on a region's surface and
    each of its neighbours ``j`` on that surface, for these ``faces`` (rows as in
    :func:`region_sheets`; flips inside interfaces change the neighbours, not the fans)."""
    corner_region = sheets["corner_region"]
    n = len(corner_region)
    r = corner_region[faces]
    fi, slot = np.nonzero(r >= 0)
    if not len(fi):
        return np.empty(0, np.int64)
    on = sheets["region_boundary"][r[fi, slot], fi]
    fi, slot = fi[on], slot[on]
    c = faces[fi, slot]
    keys = np.concatenate([c * n + faces[fi, (slot + 1) % 3], c * n + faces[fi, (slot + 2) % 3]])
    return np.unique(keys)
