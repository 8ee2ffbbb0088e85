"""Compiled corner and edge loops of the conforming cuberille extraction.

Each public kernel has a NumPy twin that gives the same numbers to rounding, or returns None
without numba (the caller then runs its own NumPy version). Inputs are float64 / int64 arrays;
nothing is modified in place except the outputs the kernels allocate.
"""

from __future__ import annotations

import numpy as np

from meshsmooth.core.compiled import JIT_OPTIONS
from meshsmooth.multilabel._kernels._shared import HAVE_NUMBA
from meshsmooth.multilabel._kernels._shared import compiled as _compiled

__all__ = ["cuberille_edges", "corner_vertices"]


if HAVE_NUMBA:
    import numba

    from meshsmooth.multilabel._kernels._shared import (
        find_root,
        union_roots,
    )

    @numba.njit(inline="always")
    def _voxel_beside(padded, e0, e1, e2, eu, ew, offu, offw):  # pragma: no cover
        """Label of the voxel ``(e + 1) - offu e_u - offw e_w`` of the padded grid."""
        p0 = e0 + 1 - offu * (eu == 0) - offw * (ew == 0)
        p1 = e1 + 1 - offu * (eu == 1) - offw * (ew == 1)
        p2 = e2 + 1 - offu * (eu == 2) - offw * (ew == 2)
        return padded[p0, p1, p2]

    @numba.njit(**JIT_OPTIONS)
    def _cuberille_edges_numba(axis, low, padded, shape_c, quad_uw, group_odd, group_even):  # pragma: no cover
        nq = axis.shape[0]
        corners = np.empty((nq, 4, 3), np.int64)
        cid = np.empty((nq, 4), np.int64)
        key = np.empty((nq, 4), np.int64)
        split = np.zeros((nq, 4), np.bool_)
        s1, s2 = shape_c[1], shape_c[2]
        nc = shape_c[0] * s1 * s2
        for q in range(nq):
            d = axis[q]
            u = (d + 1) % 3
            w = (d + 2) % 3
            for s in range(4):
                for k in range(3):
                    corners[q, s, k] = low[q, k]
                corners[q, s, d] += 1
                corners[q, s, u] += quad_uw[s, 0]
                corners[q, s, w] += quad_uw[s, 1]
                cid[q, s] = (corners[q, s, 0] * s1 + corners[q, s, 1]) * s2 + corners[q, s, 2]
            for s in range(4):
                t = (s + 1) % 4
                # The edge corner s -> corner s + 1 runs along the one axis where they differ.
                eax = 0
                best = -1
                for k in range(3):
                    diff = abs(corners[q, t, k] - corners[q, s, k])
                    if diff > best:
                        best = diff
                        eax = k
                eu = (eax + 1) % 3
                ew = (eax + 2) % 3
                e0 = min(corners[q, s, 0], corners[q, t, 0])
                e1 = min(corners[q, s, 1], corners[q, t, 1])
                e2 = min(corners[q, s, 2], corners[q, t, 2])
                # The four voxels around the edge (lattice corner c is between voxels c-1
                # and c; +1 for the pad), at offsets (1, 1), (0, 1), (0, 0), (1, 0) in (u, w).
                l0 = _voxel_beside(padded, e0, e1, e2, eu, ew, 1, 1)
                l1 = _voxel_beside(padded, e0, e1, e2, eu, ew, 0, 1)
                l2 = _voxel_beside(padded, e0, e1, e2, eu, ew, 0, 0)
                l3 = _voxel_beside(padded, e0, e1, e2, eu, ew, 1, 0)
                case_a = (l0 == l2) and (l1 != l0) and (l3 != l0)
                case_b = (l1 == l3) and (l0 != l1) and (l2 != l1)
                group = 0
                if case_a or case_b:
                    split[q, s] = True
                    around_odd = case_a and ((not case_b) or (l0 > l1))
                    lo_w = low[q, ew]
                    lo_u = low[q, eu]
                    cw = e0 if ew == 0 else (e1 if ew == 1 else e2)
                    cu = e0 if eu == 0 else (e1 if eu == 1 else e2)
                    if d == eu:
                        fidx = 0 if lo_w == cw - 1 else 2
                    else:
                        fidx = 3 if lo_u == cu - 1 else 1
                    group = group_odd[fidx] if around_odd else group_even[fidx]
                eid = eax * nc + (e0 * s1 + e1) * s2 + e2
                key[q, s] = eid * 2 + group
        return corners, cid, key, split

    @numba.njit(**JIT_OPTIONS)
    def _corner_vertices_numba(key, cid, order):  # pragma: no cover
        n_nodes = key.shape[0]
        parent = np.arange(n_nodes)
        for r in range(n_nodes - 1):
            i = order[r]
            j = order[r + 1]
            if key[i] != key[j]:
                continue
            # Node 4 q + s is corner s of quad q; the edge s runs to corner s + 1. Quads
            # sharing an edge group share its lower-id corner, and its higher-id corner.
            i1 = i - i % 4 + (i % 4 + 1) % 4  # node of corner s + 1 of the same quad
            j1 = j - j % 4 + (j % 4 + 1) % 4
            i_lo, i_hi = (i, i1) if cid[i] < cid[i1] else (i1, i)
            j_lo, j_hi = (j, j1) if cid[j] < cid[j1] else (j1, j)
            union_roots(parent, i_lo, j_lo)
            union_roots(parent, i_hi, j_hi)
        # Vertices numbered by the first node that uses them (as sorting components by
        # their smallest node does).
        num = np.full(n_nodes, -1, np.int64)
        out = np.empty(n_nodes, np.int64)
        nxt = 0
        for i in range(n_nodes):
            r = find_root(parent, i)
            if num[r] < 0:
                num[r] = nxt
                nxt += 1
            out[i] = num[r]
        return out, nxt


def cuberille_edges(axis, low, padded, shape_c, quad_uw, group_odd, group_even):
    """Compiled corner and edge data of the cuberille's quads, or None without numba.

    Returns ``corners`` (q, 4, 3) lattice coordinates, ``cid`` (q, 4) their flat
    lattice ids, ``key`` (q, 4) the edge-group key of each quad side and ``split``
    (q, 4), exactly as :func:`meshsmooth.multilabel.cuberille._cuberille` computes them.
    """
    if not _compiled():
        return None
    return _cuberille_edges_numba(
        np.ascontiguousarray(axis, np.int64),
        np.ascontiguousarray(low, np.int64),
        np.ascontiguousarray(padded),
        np.asarray(shape_c, np.int64),
        np.ascontiguousarray(quad_uw, np.int64),
        np.ascontiguousarray(group_odd, np.int64),
        np.ascontiguousarray(group_even, np.int64),
    )


def corner_vertices(key, cid):
    """Compiled vertex of every quad corner (node ``4 q + s``), or None without numba.

    Quad sides with the same edge-group ``key`` share their two corners; the
    vertices are the connected components of those links, numbered in order of
    their first node. Returns ``(vertex (4 q,), n_vertices)``.
    """
    if not _compiled():
        return None
    key = np.ascontiguousarray(key, np.int64).ravel()
    # NumPy's sort (vectorised) is several times faster than numba's; any order of
    # equal keys links the same corners.
    return _corner_vertices_numba(key, np.ascontiguousarray(cid, np.int64).ravel(), np.argsort(key))
