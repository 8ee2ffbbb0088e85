"""The cuberille of a label grid: every voxel face between different labels as a quad, with
wedge-resolved edges and fan-resolved corners, so every label's surface is watertight.

:func:`_cuberille` is the construction :func:`meshsmooth.multilabel.surface.extract_multilabel_surface`
starts from; the edge grouping and the corner vertices run in compiled loops
(:mod:`meshsmooth.multilabel._kernels.surface`) with the NumPy twins here
(:func:`_cuberille_edges`, :func:`_corner_vertices`).

Frames: lattice and voxel coordinates are ijk of the grid given (voxel centres at integer
indices, corners at half-integers).
"""

from __future__ import annotations

import numpy as np

from meshsmooth.core.errors import EmptyLabelError

# Cuberille with wedge-resolved edges and fan-resolved corners
# ----------------------------------------------------------------------------

# Corner offsets (u, w) of a quad normal to axis d, with (d, u, w) cyclic, wound so
# that the normal is +e_d (e_u x e_w = e_d).
_QUAD_UW = np.array([[0, 0], [1, 0], [1, 1], [0, 1]])
# Group of each face f01, f12, f23, f30 around a split edge.
_GROUP_AROUND_ODD = np.array([0, 0, 1, 1])  # wedges around v1 and v3
_GROUP_AROUND_EVEN = np.array([0, 1, 1, 0])  # wedges around v0 and v2


def _quads(lab: np.ndarray):
    """Every voxel face between different labels: axis, lower voxel, labels."""
    axes, lows, la, lb = [], [], [], []
    for d in range(3):
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[d] = slice(0, -1)
        hi[d] = slice(1, None)
        a, b = lab[tuple(lo)], lab[tuple(hi)]
        idx = np.argwhere(a != b)
        axes.append(np.full(len(idx), d, np.int64))
        lows.append(idx.astype(np.int64))
        t = tuple(idx.T)
        la.append(a[t].astype(np.int64))
        lb.append(b[t].astype(np.int64))
    return (np.concatenate(axes), np.concatenate(lows), np.concatenate(la), np.concatenate(lb))


def _cuberille_edges(axis, low, padded, shape_c):
    """Corners of every quad and the edge-group key and split flag of each of its sides.

    The NumPy twin of :func:`meshsmooth.multilabel._kernels.surface.cuberille_edges` (the
    same arrays). A quad normal to axis ``d`` at lower voxel ``low`` has corners
    ``low + e_d + (u, w)`` offsets (:data:`_QUAD_UW`); side ``s`` is the edge from
    corner ``s`` to corner ``s + 1``. Where the four voxels around that edge hold
    two diagonal copies of one label (the others different), the edge is split:
    its quads are grouped into two wedges and ``key = 2 edge_id + group`` tells
    them apart; otherwise ``group = 0``.

    Returns
    -------
    corners : (q, 4, 3) int, cid : (q, 4) int, key : (q, 4) int, split : (q, 4) bool
    """
    nq = len(axis)
    u = (axis + 1) % 3
    w = (axis + 2) % 3
    rows = np.arange(nq)
    base = low.copy()
    base[rows, axis] += 1
    corners = np.repeat(base[:, None, :], 4, axis=1)  # (nq, 4, 3) lattice coords
    corners[rows[:, None], np.arange(4)[None, :], u[:, None]] += _QUAD_UW[None, :, 0]
    corners[rows[:, None], np.arange(4)[None, :], w[:, None]] += _QUAD_UW[None, :, 1]
    cid = np.ravel_multi_index(tuple(corners.reshape(-1, 3).T), shape_c).reshape(nq, 4)

    # Edges s = corner s -> corner s+1 of each quad.
    c0 = corners
    c1 = np.roll(corners, -1, axis=1)
    eax = np.argmax(np.abs(c1 - c0), axis=2)  # (nq, 4)
    elo = np.minimum(c0, c1)  # lower lattice corner of each edge
    eu = (eax + 1) % 3
    ew = (eax + 2) % 3

    def gather(offu, offw):
        p = elo + 1  # into padded
        p = p.copy()
        r = np.arange(nq)[:, None]
        s = np.arange(4)[None, :]
        p[r, s, eu] -= offu
        p[r, s, ew] -= offw
        return padded[p[..., 0], p[..., 1], p[..., 2]]

    L0 = gather(1, 1)
    L1 = gather(0, 1)
    L2 = gather(0, 0)
    L3 = gather(1, 0)
    case_a = (L0 == L2) & (L1 != L0) & (L3 != L0)
    case_b = (L1 == L3) & (L0 != L1) & (L2 != L1)
    split = case_a | case_b
    around_odd = case_a & (~case_b | (L0 > L1))
    # Position of this quad among the four faces f01, f12, f23, f30 of the edge.
    d = axis[:, None]
    pw = low[np.arange(nq)[:, None], ew]
    pu = low[np.arange(nq)[:, None], eu]
    cw = elo[np.arange(nq)[:, None], np.arange(4)[None, :], ew]
    cu = elo[np.arange(nq)[:, None], np.arange(4)[None, :], eu]
    fidx = np.where(d == eu, np.where(pw == cw - 1, 0, 2), np.where(pu == cu - 1, 3, 1))
    group = np.where(split, np.where(around_odd, _GROUP_AROUND_ODD[fidx], _GROUP_AROUND_EVEN[fidx]), 0)
    nc = int(np.prod(shape_c))
    eid = eax * nc + np.ravel_multi_index(tuple(elo.reshape(-1, 3).T), shape_c).reshape(nq, 4)
    return corners, cid, eid * 2 + group, split


def _corner_vertices(key, cid):
    """Vertex of every quad corner (node ``4 q + s``), numbered by first node, and their count.

    The NumPy (scipy) twin of :func:`meshsmooth.multilabel._kernels.surface.corner_vertices`:
    quad sides with the same edge-group key share their lower-id corner and their
    higher-id corner; vertices are the connected components of those links.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    nq = cid.shape[0]
    rows = np.arange(nq)
    # Link corner incidences (node = 4 q + s) of quads sharing an edge group.
    node0 = (4 * rows[:, None] + np.arange(4)[None, :]).ravel()
    node1 = (4 * rows[:, None] + (np.arange(4)[None, :] + 1) % 4).ravel()
    cid0 = cid.ravel()
    cid1 = np.roll(cid, -1, axis=1).ravel()
    first = np.where(cid0 < cid1, node0, node1)
    second = np.where(cid0 < cid1, node1, node0)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    same = ks[1:] == ks[:-1]
    a = np.concatenate([first[order][:-1][same], second[order][:-1][same]])
    b = np.concatenate([first[order][1:][same], second[order][1:][same]])
    n_nodes = 4 * nq
    g = coo_matrix((np.ones(len(a), np.int8), (a, b)), shape=(n_nodes, n_nodes))
    n_comp, comp = connected_components(g, directed=False)
    # Number the corner vertices in order of first appearance, for determinism.
    first_seen = np.full(n_comp, n_nodes, np.int64)
    np.minimum.at(first_seen, comp, np.arange(n_nodes))
    renum = np.empty(n_comp, np.int64)
    renum[np.argsort(first_seen, kind="stable")] = np.arange(n_comp)
    return renum[comp], int(n_comp)


def _cuberille(lab: np.ndarray):
    """Conforming cuberille of a label grid whose border voxels are all background.

    Returns
    -------
    verts_ijk : (n, 3) float
        Vertex positions in voxel coordinates (ijk) of ``lab``.
    tris : (m, 3) int
        Triangles, normal out of ``tri_labels[:, 0]`` in ijk space.
    tri_labels : (m, 2) int
    info : dict
        ``split_edges``, ``split_corners`` counts.
    """
    from meshsmooth.multilabel._kernels.surface import corner_vertices, cuberille_edges

    shape_c = np.array(lab.shape) + 1
    axis, low, la, lb = _quads(lab)
    nq = len(axis)
    if nq == 0:
        raise EmptyLabelError("the label map has no boundary between different labels")
    padded = np.pad(lab, 1)  # lattice corner c is surrounded by voxels c-1 and c; +1 for the pad
    compiled = cuberille_edges(axis, low, padded, shape_c, _QUAD_UW, _GROUP_AROUND_ODD, _GROUP_AROUND_EVEN)
    corners, cid, skey, split = compiled if compiled is not None else _cuberille_edges(axis, low, padded, shape_c)
    key = skey.ravel()
    compiled = corner_vertices(key, cid)
    vflat, n_comp = compiled if compiled is not None else _corner_vertices(key, cid)
    vnode = vflat.reshape(nq, 4)
    corner_pos = np.empty((n_comp, 3))
    corner_pos[vnode.ravel()] = corners.reshape(-1, 3)
    n_split_corners = int(n_comp - np.count_nonzero(np.bincount(cid.ravel())))

    verts = [corner_pos - 0.5]
    nv = n_comp
    quad_split = split.any(axis=1)
    plain = ~quad_split
    vp = vnode[plain]
    tris_plain = np.concatenate([vp[:, [0, 1, 2]], vp[:, [0, 2, 3]]])
    lab_plain = np.concatenate([np.stack([la[plain], lb[plain]], 1)] * 2)
    tris_split = np.zeros((0, 3), np.int64)
    lab_split = np.zeros((0, 2), np.int64)
    n_split_edges = 0
    if quad_split.any():
        mkeys, minv = np.unique(skey[split], return_inverse=True)
        n_split_edges = len(np.unique(mkeys // 2))
        mid_ids = np.full((nq, 4), -1, np.int64)
        mid_ids[split] = nv + minv
        mid_pos = np.empty((len(mkeys), 3))
        qi, si = np.nonzero(split)
        mid_pos[minv] = 0.5 * (corners[qi, si] + corners[qi, (si + 1) % 4])
        verts.append(mid_pos - 0.5)
        nv += len(mkeys)
        qs = np.flatnonzero(quad_split)
        centre = nv + np.arange(len(qs))
        verts.append(corners[qs].mean(axis=1) - 0.5)
        nv += len(qs)
        out_t, out_l = [], []
        for s in range(4):
            va = vnode[qs, s]
            vb = vnode[qs, (s + 1) % 4]
            m = mid_ids[qs, s]
            has = m >= 0
            ql = np.stack([la[qs], lb[qs]], 1)
            out_t.append(np.stack([centre[~has], va[~has], vb[~has]], 1))
            out_l.append(ql[~has])
            out_t.append(np.stack([centre[has], va[has], m[has]], 1))
            out_l.append(ql[has])
            out_t.append(np.stack([centre[has], m[has], vb[has]], 1))
            out_l.append(ql[has])
        tris_split = np.concatenate(out_t)
        lab_split = np.concatenate(out_l)
    tris = np.concatenate([tris_plain, tris_split]).astype(np.int64)
    tri_labels = np.concatenate([lab_plain, lab_split]).astype(np.int64)
    info = {"split_edges": n_split_edges, "split_corners": n_split_corners, "quads": int(nq)}
    return np.concatenate(verts), tris, tri_labels, info
