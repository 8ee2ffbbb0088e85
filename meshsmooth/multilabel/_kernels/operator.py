"""Compiled loops of the class-restricted umbrella operator and of the surface topology it needs
(vertex classes, components, adjacency after flips, faces near a point set), with NumPy twins.

Each public kernel has a NumPy twin that gives the same numbers to rounding, or returns None
without numba (the caller then runs its own NumPy version). Inputs are float64 / int64 arrays;
nothing is modified in place except the outputs the kernels allocate.
"""

from __future__ import annotations

import numpy as np

from meshsmooth.core.compiled import JIT_OPTIONS
from meshsmooth.multilabel._kernels._shared import HAVE_NUMBA
from meshsmooth.multilabel._kernels._shared import compiled as _compiled

__all__ = ["umbrella_rows", "adjacency_after_flips", "faces_near", "label_component_roots", "vertex_classes"]


def _umbrella_rows_numpy(indptr, indices, kind, junction_keys, w_cross, vertex_pair, internal_pair, corner_keys):
    n = len(indptr) - 1
    rows = np.repeat(np.arange(n), np.diff(indptr))
    cols = indices.astype(np.int64)
    key = np.minimum(rows, cols) * n + np.maximum(rows, cols)
    if len(junction_keys):
        pos = np.minimum(np.searchsorted(junction_keys, key), len(junction_keys) - 1)
        junc = junction_keys[pos] == key
    else:
        junc = np.zeros(len(key), bool)
    ka = kind[rows]
    # Off-curve neighbours of a curve vertex whose internal sheet is known: 0 on that
    # sheet, 1 on the two others (the curve moves with the surface they make).
    ip, vp = internal_pair[rows], vertex_pair[cols]
    off = np.where((ip >= 0) & (vp >= 0), np.where(vp == ip, 0.0, 1.0), w_cross)
    on_region = np.isin(rows * n + cols, corner_keys) if len(corner_keys) else np.zeros(len(rows), bool)
    wgt = np.where(ka == 0, 1.0, np.where(ka == 1, np.where(junc, 1.0, off), np.where(on_region, 1.0, 0.0)))
    deg = np.bincount(rows, weights=wgt, minlength=n)
    movable = deg > 0
    inv = np.zeros(n)
    inv[movable] = 1.0 / deg[movable]
    diag = np.flatnonzero(movable)
    all_rows = np.concatenate([rows, diag])
    all_cols = np.concatenate([cols, diag])
    all_vals = np.concatenate([wgt * inv[rows], -np.ones(len(diag))])
    keep = all_vals != 0.0
    all_rows, all_cols, all_vals = all_rows[keep], all_cols[keep], all_vals[keep]
    order = np.lexsort((all_cols, all_rows))
    ptr = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(all_rows, minlength=n), out=ptr[1:])
    return ptr, all_cols[order], all_vals[order]


if HAVE_NUMBA:
    import numba

    from meshsmooth.multilabel._kernels._shared import (
        corner_incidence,
        find_root,
        has_key,
        sort_unique,
        union_roots,
    )

    @numba.njit(**JIT_OPTIONS)
    def _umbrella_rows_numba(
        indptr, indices, kind, junction_keys, w_cross, vertex_pair, internal_pair, corner_keys
    ):  # pragma: no cover
        n = indptr.shape[0] - 1
        nc = corner_keys.shape[0]
        ptr = np.zeros(n + 1, np.int64)
        nnz_max = indices.shape[0] + n
        cols = np.empty(nnz_max, np.int64)
        vals = np.empty(nnz_max)
        w = np.empty(64)
        q = 0
        for i in range(n):
            k = kind[i]
            s0, s1 = indptr[i], indptr[i + 1]
            if (k == 2 and nc == 0) or s1 == s0:
                ptr[i + 1] = q
                continue
            if s1 - s0 > w.shape[0]:
                w = np.empty(2 * (s1 - s0))
            deg = 0.0
            for t in range(s0, s1):
                j = indices[t]
                wt = 1.0
                if k == 1:
                    if not has_key(junction_keys, min(i, j) * n + max(i, j)):
                        wt = w_cross
                        if internal_pair[i] >= 0 and vertex_pair[j] >= 0:
                            wt = 0.0 if vertex_pair[j] == internal_pair[i] else 1.0
                elif k == 2:  # a corner moves on a region's surface: its neighbours there
                    wt = 1.0 if has_key(corner_keys, i * n + j) else 0.0
                w[t - s0] = wt
                deg += wt
            if deg <= 0.0:
                ptr[i + 1] = q
                continue
            inv = 1.0 / deg
            placed = False
            for t in range(s0, s1):
                j = indices[t]
                if not placed and j > i:
                    cols[q] = i
                    vals[q] = -1.0
                    q += 1
                    placed = True
                v = w[t - s0] * inv
                if v != 0.0:
                    cols[q] = j
                    vals[q] = v
                    q += 1
            if not placed:
                cols[q] = i
                vals[q] = -1.0
                q += 1
            ptr[i + 1] = q
        return ptr, cols[:q].copy(), vals[:q].copy()

    @numba.njit(**JIT_OPTIONS)
    def _adjacency_after_flips_numba(indptr, indices, old_faces, faces, rows):  # pragma: no cover
        n = indptr.shape[0] - 1
        m = faces.shape[0]
        touched = np.zeros(n, np.bool_)
        for r in rows:
            for k in range(3):
                touched[old_faces[r, k]] = True
                touched[faces[r, k]] = True
        # Touched rows from scratch: both directed half-edges of every face at them.
        cnt = np.zeros(n + 1, np.int64)
        for f in range(m):
            for k in range(3):
                a, b = faces[f, k], faces[f, (k + 1) % 3]
                if a != b:
                    if touched[a]:
                        cnt[a + 1] += 1
                    if touched[b]:
                        cnt[b + 1] += 1
        for i in range(n):
            cnt[i + 1] += cnt[i]
        raw = np.empty(cnt[n], np.int32)
        fill = cnt[:-1].copy()
        for f in range(m):
            for k in range(3):
                a, b = faces[f, k], faces[f, (k + 1) % 3]
                if a != b:
                    if touched[a]:
                        raw[fill[a]] = b
                        fill[a] += 1
                    if touched[b]:
                        raw[fill[b]] = a
                        fill[b] += 1
        size = np.empty(n, np.int64)
        for i in range(n):
            if not touched[i]:
                size[i] = indptr[i + 1] - indptr[i]
                continue
            s = cnt[i]
            size[i] = sort_unique(raw, s, cnt[i + 1]) - s  # sorted, unique rows
        out_ptr = np.zeros(n + 1, np.int64)
        for i in range(n):
            out_ptr[i + 1] = out_ptr[i] + size[i]
        out = np.empty(out_ptr[n], np.int32)
        for i in range(n):
            d = out_ptr[i]
            if touched[i]:
                s = cnt[i]
                for p in range(size[i]):
                    out[d + p] = raw[s + p]
            else:
                s = indptr[i]
                for p in range(size[i]):
                    out[d + p] = indices[s + p]
        return out_ptr, out

    @numba.njit(**JIT_OPTIONS)
    def _faces_near_numba(y, faces, sel):  # pragma: no cover
        m = faces.shape[0]
        cen = np.empty((m, 3))
        cell = 0.0
        for f in range(m):
            for d in range(3):
                a, b, c = y[faces[f, 0], d], y[faces[f, 1], d], y[faces[f, 2], d]
                lo = min(a, min(b, c))
                hi = max(a, max(b, c))
                cen[f, d] = 0.5 * (lo + hi)
                cell = max(cell, hi - lo)
        out = np.zeros(m, np.bool_)
        if not cell > 0.0:
            out[:] = True
            return out
        k = np.empty((m, 3), np.int64)
        kmin = np.full(3, np.iinfo(np.int64).max)
        kmax = np.full(3, np.iinfo(np.int64).min)
        for f in range(m):
            for d in range(3):
                v = np.int64(np.floor(cen[f, d] / cell))
                k[f, d] = v
                kmin[d] = min(kmin[d], v)
                kmax[d] = max(kmax[d], v)
        dims = kmax - kmin + 3
        ns = 0
        for f in range(m):
            if sel[f]:
                ns += 1
        want = np.empty(27 * ns, np.int64)
        q = 0
        for f in range(m):
            if not sel[f]:
                continue
            for da in range(-1, 2):
                for db in range(-1, 2):
                    for dc in range(-1, 2):
                        a = k[f, 0] - kmin[0] + 1 + da
                        b = k[f, 1] - kmin[1] + 1 + db
                        c = k[f, 2] - kmin[2] + 1 + dc
                        want[q] = (a * dims[1] + b) * dims[2] + c
                        q += 1
        want = np.unique(want)
        for f in range(m):
            key = ((k[f, 0] - kmin[0] + 1) * dims[1] + (k[f, 1] - kmin[1] + 1)) * dims[2] + (k[f, 2] - kmin[2] + 1)
            out[f] = has_key(want, key)
        return out

    @numba.njit(**JIT_OPTIONS)
    def _label_component_roots_numba(faces, face_labels, n):  # pragma: no cover
        m = faces.shape[0]
        cnt, inc, _ = corner_incidence(faces, n)  # vertex -> face incidence
        # Union-find over face sides (2 f + side): the sides of one label that share
        # a vertex belong to one component of that label's surface.
        parent = np.arange(2 * m)
        lab_seen = np.empty(64, np.int64)
        fs_seen = np.empty(64, np.int64)
        for v in range(n):
            L = 0
            for t in range(cnt[v], cnt[v + 1]):
                f = inc[t]
                for side in range(2):
                    lab = face_labels[f, side]
                    if lab == 0:
                        continue
                    fs = 2 * f + side
                    hit = -1
                    for q in range(L):
                        if lab_seen[q] == lab:
                            hit = q
                            break
                    if hit < 0:
                        if L == lab_seen.shape[0]:
                            lab_seen = np.concatenate((lab_seen, np.empty(L, np.int64)))
                            fs_seen = np.concatenate((fs_seen, np.empty(L, np.int64)))
                        lab_seen[L] = lab
                        fs_seen[L] = fs
                        L += 1
                    else:
                        union_roots(parent, fs, fs_seen[hit])
        roots = np.empty((m, 2), np.int64)
        for f in range(m):
            for side in range(2):
                roots[f, side] = find_root(parent, 2 * f + side) if face_labels[f, side] != 0 else -1
        return roots

    @numba.njit(**JIT_OPTIONS)
    def _renumber_components_numba(roots, li, labs):  # pragma: no cover
        m = roots.shape[0]
        nl = labs.shape[0]
        cnt = np.zeros(nl + 1, np.int64)
        for f in range(m):
            for side in range(2):
                if li[f, side] >= 0:
                    cnt[li[f, side] + 1] += 1
        for i in range(nl):
            cnt[i + 1] += cnt[i]
        order = np.empty(cnt[nl], np.int64)
        for f in range(m):  # face sides by label, then by face (a stable counting sort)
            for side in range(2):
                q = li[f, side]
                if q >= 0:
                    order[cnt[q]] = 2 * f + side
                    cnt[q] += 1
        remap = np.full(2 * m, -1, np.int64)
        comp_label = np.empty(order.shape[0], np.int64)
        out = np.full((m, 2), -1, np.int64)
        nc = 0
        for t in range(order.shape[0]):
            fs = order[t]
            f, side = fs // 2, fs % 2
            r = roots[f, side]
            if remap[r] < 0:
                remap[r] = nc
                comp_label[nc] = labs[li[f, side]]
                nc += 1
            out[f, side] = remap[r]
        return out, comp_label[:nc].copy()

    @numba.njit(**JIT_OPTIONS)
    def _vertex_classes_numba(faces, face_labels, pid, n):  # pragma: no cover
        m = faces.shape[0]
        cnt, inc_f, inc_k = corner_incidence(faces, n)
        kind = np.full(n, 2, np.int8)
        n_labels = np.zeros(n, np.int64)
        je_a = np.empty(3 * m, np.int64)
        je_b = np.empty(3 * m, np.int64)
        nj = 0
        nb = np.empty(64, np.int64)
        nb_pid = np.empty(64, np.int64)
        nb_j = np.empty(64, np.bool_)
        labs = np.empty(64, np.int64)
        for v in range(n):
            s0, s1 = cnt[v], cnt[v + 1]
            if s1 == s0:
                continue  # unused: a corner, never moves
            if 2 * (s1 - s0) > nb.shape[0]:
                nb = np.empty(4 * (s1 - s0), np.int64)
                nb_pid = np.empty(4 * (s1 - s0), np.int64)
                nb_j = np.empty(4 * (s1 - s0), np.bool_)
                labs = np.empty(4 * (s1 - s0), np.int64)
            multi = False
            p0 = pid[inc_f[s0]]
            L = 0
            for t in range(s0, s1):
                f, j = inc_f[t], inc_k[t]
                if pid[f] != p0:
                    multi = True
                for w in (faces[f, (j + 1) % 3], faces[f, (j + 2) % 3]):
                    hit = -1
                    for q in range(L):
                        if nb[q] == w:
                            hit = q
                            break
                    if hit < 0:
                        nb[L] = w
                        nb_pid[L] = pid[f]
                        nb_j[L] = False
                        L += 1
                    elif nb_pid[hit] != pid[f]:
                        nb_j[hit] = True
            valence = 0
            for q in range(L):
                if nb_j[q]:
                    valence += 1
                    if nb[q] > v:
                        je_a[nj] = v
                        je_b[nj] = nb[q]
                        nj += 1
            if not multi:
                kind[v] = 0
                n_labels[v] = 2
                continue
            nl = 0
            for t in range(s0, s1):
                f = inc_f[t]
                for side in range(2):
                    lab = face_labels[f, side]
                    seen = False
                    for q in range(nl):
                        if labs[q] == lab:
                            seen = True
                            break
                    if not seen:
                        labs[nl] = lab
                        nl += 1
            n_labels[v] = nl
            kind[v] = 2 if (nl >= 4 or valence != 2) else 1
        # Junction edges, a increasing; the caller sorts b within each a (NumPy's
        # sort: numba's argsort took a second to compile on first use).
        return kind, n_labels, je_a[:nj].copy(), je_b[:nj].copy()


def umbrella_rows(
    indptr,
    indices,
    kind,
    junction_keys,
    w_cross,
    *,
    vertex_pair=None,
    internal_pair=None,
    corner_keys=None,
    backend="auto",
):
    """CSR rows of the class-restricted umbrella operator ``D^-1 W - I``.

    ``indptr``, ``indices``: the unique, sorted vertex adjacency; ``kind`` (n,) the
    vertex classes (0 interface: weight 1 for every neighbour; 1 curve: 1 along a
    junction edge, ``w_cross`` otherwise; 2 corner: an empty row, except with ``corner_keys``);
    ``junction_keys`` sorted ``min(a, b) * n + max(a, b)`` of the junction edges.
    ``vertex_pair`` (n,), optional: the label-pair id of each interface vertex (-1
    elsewhere); ``internal_pair`` (n,), optional: per curve vertex the pair id of the
    sheet its curve does not follow (-1: none). Where both are known, an off-curve
    neighbour on that sheet gets weight 0 and one on the two other sheets weight 1
    instead of ``w_cross``. ``corner_keys``, optional: sorted ``c * n + j`` of the
    corners ``c`` that move on a region's surface and their neighbours ``j`` on it
    (weight 1; a corner's other neighbours 0). Returns ``(indptr, indices, data)`` with sorted columns
    and the diagonal -1 of every row that has a positive degree; zero weights are
    left out.
    """
    indptr = np.ascontiguousarray(indptr, np.int64)
    indices = np.ascontiguousarray(indices, np.int64)
    kind = np.ascontiguousarray(kind, np.int8)
    junction_keys = np.ascontiguousarray(junction_keys, np.int64)
    n = len(indptr) - 1
    none = np.full(n, -1, np.int64) if vertex_pair is None or internal_pair is None else None
    vertex_pair = none if none is not None else np.ascontiguousarray(vertex_pair, np.int64)
    internal_pair = none if none is not None else np.ascontiguousarray(internal_pair, np.int64)
    corner_keys = np.ascontiguousarray(np.empty(0, np.int64) if corner_keys is None else corner_keys, np.int64)
    if backend == "numba" or (backend == "auto" and _compiled()):
        return _umbrella_rows_numba(
            indptr, indices, kind, junction_keys, float(w_cross), vertex_pair, internal_pair, corner_keys
        )
    return _umbrella_rows_numpy(
        indptr, indices, kind, junction_keys, float(w_cross), vertex_pair, internal_pair, corner_keys
    )


def adjacency_after_flips(indptr, indices, old_faces, faces):
    """The vertex adjacency of ``faces`` from that of ``old_faces`` (compiled), or None
    without numba.

    ``indptr``, ``indices``: :func:`meshsmooth.core.kernels.build_adjacency` of
    ``old_faces`` (sorted, unique rows); ``faces`` the same number of rows. Rows of
    vertices of changed faces are rebuilt from every face at them, the others
    copied: the same arrays as ``build_adjacency(faces)`` (its first two).
    """
    if not _compiled():
        return None
    old_faces = np.ascontiguousarray(old_faces, np.int64)
    faces = np.ascontiguousarray(faces, np.int64)
    ne = old_faces != faces
    rows = np.flatnonzero(ne[:, 0] | ne[:, 1] | ne[:, 2])
    return _adjacency_after_flips_numba(
        np.ascontiguousarray(indptr, np.int64), np.ascontiguousarray(indices, np.int32), old_faces, faces, rows
    )


def faces_near(y, faces, sel):
    """Compiled ``meshsmooth.multilabel.crossings._faces_near`` (same cells, same result), or None without numba."""
    if not _compiled():
        return None
    return _faces_near_numba(
        np.ascontiguousarray(y, np.float64), np.ascontiguousarray(faces, np.int64), np.ascontiguousarray(sel, np.bool_)
    )


def label_component_roots(faces, face_labels, n_vertices, labs):
    """Components of every label's surface (compiled), or None without numba.

    Union-find over face sides: the sides of one label that share a vertex are in
    one component. Returns ``(face_component (m, 2), component_label (c,))``,
    components numbered by label (``labs``, sorted, non-zero), then by first face.
    """
    if not _compiled():
        return None
    fl = np.ascontiguousarray(face_labels, np.int64)
    roots = _label_component_roots_numba(np.ascontiguousarray(faces, np.int64), fl, int(n_vertices))
    li = np.where(fl != 0, np.searchsorted(labs, fl), -1)
    return _renumber_components_numba(roots, li, np.ascontiguousarray(labs, np.int64))


def vertex_classes(faces, face_labels, pid, n_vertices):
    """Compiled vertex classification, or None without numba.

    ``pid`` (m,) the label-pair id of each face. Returns ``kind`` (n,) int8 (0
    interface, 1 curve, 2 corner or unused), ``n_labels`` (n,) int (distinct labels
    around each vertex where several label pairs meet, else 2; 0 if unused) and the
    junction edges ``(a, b)`` (``a < b``, sorted), as ``classify_vertices`` defines them.
    """
    if not _compiled():
        return None
    n = int(n_vertices)
    kind, n_labels, a, b = _vertex_classes_numba(
        np.ascontiguousarray(faces, np.int64),
        np.ascontiguousarray(face_labels, np.int64),
        np.ascontiguousarray(pid, np.int64),
        n,
    )
    o = np.argsort(a * n + b)  # every (a, b) once: no ties, any sort gives this order
    return kind, n_labels, a[o], b[o]
