"""Compiled loops of the multi-label smoothing (numba), with NumPy fallbacks.

Each kernel has a NumPy twin that gives the same numbers to rounding; the
NumPy versions run where numba does not import. Inputs are float64 / int64
arrays; nothing is modified in place except the outputs the kernels allocate.
"""

from __future__ import annotations

import numpy as np
from meshsmooth.metrics.curvature import compute_curvature
from meshsmooth.metrics.quality import compute_face_geometry, DEGENERATE_RTOL
from meshsmooth.core.compiled import choose_build, numba_disabled_by_env
from meshsmooth.core.kernels import unsigned_csr

__all__ = ["component_volumes", "normals_and_centroids", "slot_gradients", "umbrella_rows", "flip_round", "pair_dots", "relax_steps", "fair_steps", "taubin_steps", "component_points", "volume_slots", "slots_of_rows", "adjacency_after_flips", "faces_near", "label_component_roots", "vertex_classes", "cuberille_edges", "corner_vertices", "HAVE_NUMBA"]

try:
    import numba

    from meshsmooth.core.numba_cache import install as _guard_cache_saves

    _guard_cache_saves()
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - numba is a declared dependency
    HAVE_NUMBA = False


def _compiled() -> bool:
    """Whether the compiled loops run: numba imports and ``MESHSMOOTH_NO_NUMBA`` is not
    set (the switch every other kernel of the package follows)."""
    return HAVE_NUMBA and not numba_disabled_by_env()


def _component_volumes_numpy(v, faces, face_component, n_components, origins):
    vol = np.zeros(n_components)
    for side, sign in ((0, 1.0), (1, -1.0)):
        c = face_component[:, side]
        ok = c >= 0
        o = origins[c[ok]]
        p0, p1, p2 = (v[faces[ok, k]] - o for k in range(3))
        det = (p0[:, 0] * (p1[:, 1] * p2[:, 2] - p1[:, 2] * p2[:, 1])
               + p0[:, 1] * (p1[:, 2] * p2[:, 0] - p1[:, 0] * p2[:, 2])
               + p0[:, 2] * (p1[:, 0] * p2[:, 1] - p1[:, 1] * p2[:, 0])) / 6.0
        vol += sign * np.bincount(c[ok], weights=det, minlength=n_components)
    return vol


def _vertex_sums(faces, w, n):
    """(n, k): per vertex, the sum of the (m, k) values ``w`` of its faces (face order)."""
    at = faces.ravel()
    return np.stack([np.bincount(at, weights=np.repeat(w[:, k], 3), minlength=n)
                     for k in range(w.shape[1])], axis=1)


def _normals_and_centroids_numpy(v, faces):
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    fn = np.cross(b - a, c - a)
    area = 0.5 * np.sqrt(fn[:, 0] * fn[:, 0] + fn[:, 1] * fn[:, 1] + fn[:, 2] * fn[:, 2])
    n = len(v)
    return (_vertex_sums(faces, fn, n), _vertex_sums(faces, area[:, None] * ((a + b + c) / 3.0), n),
            _vertex_sums(faces, area[:, None], n)[:, 0])


def _slot_gradients_numpy(v, faces, slot_fsc, n_slots):
    p0, p1, p2 = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    g = np.stack([np.cross(p1, p2), np.cross(p2, p0), np.cross(p0, p1)], axis=1) / 6.0
    out = np.zeros((n_slots, 3))
    for side, sign in ((0, 1.0), (1, -1.0)):
        s = slot_fsc[:, side, :]
        ok = s >= 0
        for k in range(3):
            out[:, k] += sign * np.bincount(s[ok], weights=g[..., k][ok], minlength=n_slots)
    return out


def _umbrella_rows_numpy(indptr, indices, kind, junction_keys, w_cross, vertex_pair, internal_pair,
                         corner_keys):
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


def _fair_steps_numpy(x, faces, indptr, indices, interface, movable, passes, beta, cap):
    # Degenerate faces as in the compiled kernel: compute_face_geometry uses DEGENERATE_RTOL too.
    from scipy.sparse import csr_matrix

    n = len(x)
    ring = csr_matrix((np.ones(len(indices)), indices, indptr), shape=(n, n))
    y = x.copy()
    f0, f1, f2 = faces[:, 0], faces[:, 1], faces[:, 2]
    for _ in range(int(passes)):
        geom = compute_face_geometry(y, faces, backend="numpy")
        cur = compute_curvature(y, faces, geometry=geom, boundary=~interface, backend="numpy")
        cot = geom.cotangents
        gsum = (np.bincount(f0, cot[:, 1] + cot[:, 2], n) + np.bincount(f1, cot[:, 2] + cot[:, 0], n)
                + np.bincount(f2, cot[:, 0] + cot[:, 1], n))
        h, area, nrm = cur.mean, cur.mixed_area, cur.normals
        valid = interface & np.isfinite(h) & (area > 0)
        ah = np.where(valid, area * h, 0.0)
        aw = np.where(valid, area, 0.0)
        hbar = (ah + ring @ ah) / np.where(valid, aw + ring @ aw, 1.0)
        g = gsum / (4.0 * np.where(valid, area, 1.0))
        go = valid & movable & (g > 0)
        step = np.where(go, beta * (hbar - np.where(valid, h, 0.0)) / np.where(go, g, 1.0), 0.0)
        y = y + np.clip(step, -cap, cap)[:, None] * nrm
    return y


if HAVE_NUMBA:
    from meshsmooth.metrics._kernels import corners_by_vertex
    from meshsmooth.metrics._kernels import curvature_sums as _curvature_sums
    from meshsmooth.core.compiled import jit_serial_and_parallel as _jit_pair

    @numba.njit(cache=True)
    def _corner_incidence(faces, n):  # pragma: no cover
        """Corners of every vertex as CSR: ``indptr``, and per slot the face and the
        corner (0-2) within it, faces in increasing order within a vertex."""
        indptr, cid, _, _ = corners_by_vertex(faces, n)
        inc_f = cid // 3
        return indptr, inc_f, cid - 3 * inc_f

    @numba.njit(cache=True)
    def _slot_gradients_numba(v, faces, slot_fsc, n_slots):  # pragma: no cover
        out = np.zeros((n_slots, 3))
        for f in range(faces.shape[0]):
            for c in range(3):
                a = faces[f, (c + 1) % 3]
                b = faces[f, (c + 2) % 3]
                gx = (v[a, 1] * v[b, 2] - v[a, 2] * v[b, 1]) / 6.0
                gy = (v[a, 2] * v[b, 0] - v[a, 0] * v[b, 2]) / 6.0
                gz = (v[a, 0] * v[b, 1] - v[a, 1] * v[b, 0]) / 6.0
                s0 = slot_fsc[f, 0, c]
                if s0 >= 0:
                    out[s0, 0] += gx
                    out[s0, 1] += gy
                    out[s0, 2] += gz
                s1 = slot_fsc[f, 1, c]
                if s1 >= 0:
                    out[s1, 0] -= gx
                    out[s1, 1] -= gy
                    out[s1, 2] -= gz
        return out

    @numba.njit(inline="always")
    def _lower_bound(keys, lo, hi, key):  # pragma: no cover
        # The first position in the sorted keys[lo:hi] whose key is not below ``key``.
        while lo < hi:
            mid = (lo + hi) // 2
            if keys[mid] < key:
                lo = mid + 1
            else:
                hi = mid
        return lo

    @numba.njit(inline="always")
    def _has_key(keys, key):  # pragma: no cover
        # Whether the sorted array ``keys`` holds ``key`` (binary search).
        lo = _lower_bound(keys, 0, keys.shape[0], key)
        return lo < keys.shape[0] and keys[lo] == key

    @numba.njit(inline="always")
    def _sort_unique(a, s, e):  # pragma: no cover
        # Sort a[s:e] in place (insertion sort: short segments), drop repeats to its front;
        # returns the end of the distinct values.
        for p in range(s + 1, e):
            v = a[p]
            q = p - 1
            while q >= s and a[q] > v:
                a[q + 1] = a[q]
                q -= 1
            a[q + 1] = v
        w = s
        for p in range(s, e):
            if p == s or a[p] != a[w - 1]:
                a[w] = a[p]
                w += 1
        return w

    @numba.njit(cache=True)
    def _umbrella_rows_numba(indptr, indices, kind, junction_keys, w_cross, vertex_pair,
                             internal_pair, corner_keys):  # pragma: no cover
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
                    if not _has_key(junction_keys, min(i, j) * n + max(i, j)):
                        wt = w_cross
                        if internal_pair[i] >= 0 and vertex_pair[j] >= 0:
                            wt = 0.0 if vertex_pair[j] == internal_pair[i] else 1.0
                elif k == 2:  # a corner moves on a region's surface: its neighbours there
                    wt = 1.0 if _has_key(corner_keys, i * n + j) else 0.0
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

    @numba.njit(inline="always")
    def _angle_at(p, q, r):  # pragma: no cover
        ux, uy, uz = q[0] - p[0], q[1] - p[1], q[2] - p[2]
        vx, vy, vz = r[0] - p[0], r[1] - p[1], r[2] - p[2]
        cx = uy * vz - uz * vy
        cy = uz * vx - ux * vz
        cz = ux * vy - uy * vx
        return np.arctan2(np.sqrt(cx * cx + cy * cy + cz * cz), ux * vx + uy * vy + uz * vz)

    @numba.njit(inline="always")
    def _faces_way(p, q, r, nx, ny, nz, len_old, min_cos):  # pragma: no cover
        ux, uy, uz = q[0] - p[0], q[1] - p[1], q[2] - p[2]
        vx, vy, vz = r[0] - p[0], r[1] - p[1], r[2] - p[2]
        cx = uy * vz - uz * vy
        cy = uz * vx - ux * vz
        cz = ux * vy - uy * vx
        return cx * nx + cy * ny + cz * nz > min_cos * np.sqrt(cx * cx + cy * cy + cz * cz) * len_old

    def _flip_round(x, faces, face_labels, n, min_cos):  # pragma: no cover
        # Candidates and their tests in parallel (chunks of vertices, then of
        # candidates), each written to its own slots and gathered in order: the
        # same candidates, in the same order, as one serial loop.
        m = faces.shape[0]
        cnt, inc_f, inc_k = _corner_incidence(faces, n)
        # Edges in increasing (min, max) vertex order, as a sort of the packed keys
        # gives them; an edge with exactly two half-edges is a candidate, its first
        # half-edge the one of lower index 3 f + k. A vertex has at most as many
        # candidates as corners, so chunk t writes from cnt[its first vertex] on.
        n_chunks = 64
        step = (n + n_chunks - 1) // n_chunks
        cand_h1 = np.empty(3 * m, np.int64)
        cand_h2 = np.empty(3 * m, np.int64)
        found = np.zeros(n_chunks, np.int64)
        for ch in numba.prange(n_chunks):
            v0 = min(n, ch * step)
            v1 = min(n, (ch + 1) * step)
            wpos = cnt[v0]
            loc_b = np.empty(64, np.int64)
            loc_h = np.empty(64, np.int64)
            for a in range(v0, v1):
                s0, s1 = cnt[a], cnt[a + 1]
                if 2 * (s1 - s0) > loc_b.shape[0]:
                    loc_b = np.empty(4 * (s1 - s0), np.int64)
                    loc_h = np.empty(4 * (s1 - s0), np.int64)
                L = 0
                for t in range(s0, s1):
                    f, j = inc_f[t], inc_k[t]
                    bo = faces[f, (j + 1) % 3]
                    if bo > a:
                        loc_b[L] = bo
                        loc_h[L] = 3 * f + j
                        L += 1
                    bi = faces[f, (j + 2) % 3]
                    if bi > a:
                        loc_b[L] = bi
                        loc_h[L] = 3 * f + (j + 2) % 3
                        L += 1
                for u in range(1, L):  # insertion sort by (b, half-edge)
                    vb, vh = loc_b[u], loc_h[u]
                    w = u - 1
                    while w >= 0 and (loc_b[w] > vb or (loc_b[w] == vb and loc_h[w] > vh)):
                        loc_b[w + 1] = loc_b[w]
                        loc_h[w + 1] = loc_h[w]
                        w -= 1
                    loc_b[w + 1] = vb
                    loc_h[w + 1] = vh
                u = 0
                while u < L:
                    w = u
                    while w < L and loc_b[w] == loc_b[u]:
                        w += 1
                    if w - u == 2:
                        cand_h1[wpos] = loc_h[u]
                        cand_h2[wpos] = loc_h[u + 1]
                        wpos += 1
                    u = w
            found[ch] = wpos - cnt[v0]
        nc = 0
        for ch in range(n_chunks):
            start = cnt[min(n, ch * step)]
            for i in range(found[ch]):
                cand_h1[nc] = cand_h1[start + i]
                cand_h2[nc] = cand_h2[start + i]
                nc += 1
        keep = np.zeros(nc, np.bool_)
        cpc_all = np.empty(nc, np.int64)
        cpd_all = np.empty(nc, np.int64)
        cang_all = np.empty(nc)
        for i in numba.prange(nc):
            h1, h2 = cand_h1[i], cand_h2[i]
            f1, k1 = h1 // 3, h1 % 3
            f2, k2 = h2 // 3, h2 % 3
            if face_labels[f1, 0] != face_labels[f2, 0] or face_labels[f1, 1] != face_labels[f2, 1]:
                continue
            a1, b1 = faces[f1, k1], faces[f1, (k1 + 1) % 3]
            a2, b2 = faces[f2, k2], faces[f2, (k2 + 1) % 3]
            if a1 != b2 or b1 != a2:
                continue
            pc = faces[f1, (k1 + 2) % 3]
            pd = faces[f2, (k2 + 2) % 3]
            if pc == pd:
                continue
            # Both angles opposite the edge at most 90 degrees: their sum cannot pass
            # pi + 1e-9 (atan2 is within an ulp of each, each at most pi / 2), so the
            # edge is no candidate; two dot products instead of two atan2.
            xa, xb, xc, xd = x[a1], x[b1], x[pc], x[pd]
            dot_c = (xa[0] - xc[0]) * (xb[0] - xc[0]) + (xa[1] - xc[1]) * (xb[1] - xc[1]) \
                + (xa[2] - xc[2]) * (xb[2] - xc[2])
            dot_d = (xa[0] - xd[0]) * (xb[0] - xd[0]) + (xa[1] - xd[1]) * (xb[1] - xd[1]) \
                + (xa[2] - xd[2]) * (xb[2] - xd[2])
            if dot_c >= 0.0 and dot_d >= 0.0:
                continue
            exists = False
            for t in range(cnt[pc], cnt[pc + 1]):
                g = inc_f[t]
                if faces[g, 0] == pd or faces[g, 1] == pd or faces[g, 2] == pd:
                    exists = True
                    break
            if exists:
                continue
            ang = _angle_at(xc, xa, xb) + _angle_at(xd, xa, xb)
            if not ang > np.pi + 1e-9:
                continue
            # The old pair's (area-weighted) normal; each new triangle must face its way.
            ux, uy, uz = xb[0] - xa[0], xb[1] - xa[1], xb[2] - xa[2]
            vx, vy, vz = xc[0] - xa[0], xc[1] - xa[1], xc[2] - xa[2]
            sx, sy, sz = xa[0] - xb[0], xa[1] - xb[1], xa[2] - xb[2]
            wx, wy, wz = xd[0] - xb[0], xd[1] - xb[1], xd[2] - xb[2]
            nx = (uy * vz - uz * vy) + (sy * wz - sz * wy)
            ny = (uz * vx - ux * vz) + (sz * wx - sx * wz)
            nz = (ux * vy - uy * vx) + (sx * wy - sy * wx)
            len_old = np.sqrt(nx * nx + ny * ny + nz * nz)
            if not _faces_way(xa, xd, xc, nx, ny, nz, len_old, min_cos):
                continue
            if not _faces_way(xd, xb, xc, nx, ny, nz, len_old, min_cos):
                continue
            keep[i] = True
            cpc_all[i] = pc
            cpd_all[i] = pd
            cang_all[i] = ang
        q = 0
        for r in range(nc):
            if keep[r]:
                q += 1
        cf1 = np.empty(q, np.int64)
        cf2 = np.empty(q, np.int64)
        cpa = np.empty(q, np.int64)
        cpb = np.empty(q, np.int64)
        cpc = np.empty(q, np.int64)
        cpd = np.empty(q, np.int64)
        cnew = np.empty(q, np.int64)
        cang = np.empty(q)
        q = 0
        for r in range(nc):
            if not keep[r]:
                continue
            g1, g2 = cand_h1[r], cand_h2[r]
            e1, j1 = g1 // 3, g1 % 3
            qc, qd = cpc_all[r], cpd_all[r]
            cf1[q], cf2[q] = e1, g2 // 3
            cpa[q], cpb[q] = faces[e1, j1], faces[e1, (j1 + 1) % 3]
            cpc[q], cpd[q] = qc, qd
            cnew[q] = min(qc, qd) * n + max(qc, qd)
            cang[q] = cang_all[r]
            q += 1
        if q == 0:
            return (np.empty(0, np.int64), cf1[:0], cf2[:0], cpa[:0], cpb[:0], cpc[:0], cpd[:0],
                    cnew[:0])
        # Independent set: a flip is done where it is the strongest candidate on both
        # its faces (ties broken by position, so the result is deterministic). The
        # winner of each face is kept by index: two candidates whose perturbed scores
        # round to the same number must not both win a face they share (that rewrote
        # the face twice and opened the surface: fuzz seed 7132).
        score = np.empty(q)
        for i in range(q):
            score[i] = cang[i] + 1e-12 * i / q
        best = np.full(m, -1, np.int64)
        for i in range(q):
            for f in (cf1[i], cf2[i]):
                j = best[f]
                if j < 0 or score[i] >= score[j]:
                    best[f] = i
        sel = np.empty(q, np.int64)
        ns = 0
        for i in range(q):
            if best[cf1[i]] == i and best[cf2[i]] == i:
                sel[ns] = i
                ns += 1
        # The selected flips (each face in one at most); flip_round applies them.
        return sel[:ns].copy(), cf1[:q], cf2[:q], cpa[:q], cpb[:q], cpc[:q], cpd[:q], cnew[:q]

    _flip_round_serial, _flip_round_parallel = _jit_pair(_flip_round)

    @numba.njit(cache=True)
    def _pair_dots_numba(grads, pair_a, pair_b, pair_out, n_out):  # pragma: no cover
        out = np.zeros(n_out)
        for t in range(pair_a.shape[0]):
            a, b = pair_a[t], pair_b[t]
            out[pair_out[t]] += grads[a, 0] * grads[b, 0] + grads[a, 1] * grads[b, 1] + grads[a, 2] * grads[b, 2]
        return out

    @numba.njit(inline="always")
    def _row_sum3(xf, indptr, indices, data, i):  # pragma: no cover
        # Row i of the CSR operator times the flat (3n,) coordinates, in column order
        # from 0.0. indptr and indices are uint64 / uint32 views, every index unsigned,
        # so numba tests no index for wrap-around (as meshsmooth.core.kernels.laplacian_step).
        U = numba.uint64
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        t = indptr[i]
        e = indptr[i + U(1)]
        while t < e:
            j = U(3) * indices[t]
            w = data[t]
            a0 += w * xf[j]
            a1 += w * xf[j + U(1)]
            a2 += w * xf[j + U(2)]
            t += U(1)
        return a0, a1, a2

    @numba.njit(cache=True)
    def _fair_steps_numba(x, faces, indptr, indices, interface, movable, passes, beta, cap,
                          rtol):  # pragma: no cover
        # Serial, like the relaxation: a few passes of a few ms on BraTS.
        n = x.shape[0]
        y = x.copy()
        h = np.zeros(n)
        nrm = np.zeros((n, 3))
        valid = np.zeros(n, np.bool_)
        step = np.zeros(n)
        for _ in range(passes):
            # gsum: sum_j (cot a_ij + cot b_ij), each face adding the cotangents of its two
            # other corners to a corner's vertex; from the same pass, without the corner
            # angles (three arctangents a face) that the fairing does not use.
            area, _, nsum, lap, _, _, gsum = _curvature_sums(y, faces, rtol, False, False)
            for i in range(n):
                nn = np.sqrt(nsum[i, 0] ** 2 + nsum[i, 1] ** 2 + nsum[i, 2] ** 2)
                valid[i] = interface[i] and area[i] > 0 and nn > 0
                if valid[i]:
                    for a in range(3):
                        nrm[i, a] = nsum[i, a] / nn
                    h[i] = (lap[i, 0] * nrm[i, 0] + lap[i, 1] * nrm[i, 1] + lap[i, 2] * nrm[i, 2]) / (4.0 * area[i])
            for i in range(n):
                step[i] = 0.0
                if not (valid[i] and movable[i]):
                    continue
                g = gsum[i] / (4.0 * area[i])
                if not g > 0:
                    continue
                num = area[i] * h[i]
                den = area[i]
                for q in range(indptr[i], indptr[i + 1]):
                    j = indices[q]
                    if valid[j]:
                        num += area[j] * h[j]
                        den += area[j]
                dd = beta * (num / den - h[i]) / g
                step[i] = min(max(dd, -cap), cap)
            for i in range(n):
                if step[i] != 0.0:
                    for a in range(3):
                        y[i, a] += step[i] * nrm[i, a]
        return y

    @numba.njit(inline="always")
    def _face_cross(v, i, j, k):  # pragma: no cover
        # (v_j - v_i) x (v_k - v_i): twice the face's area times its unit normal.
        ax, ay, az = v[j, 0] - v[i, 0], v[j, 1] - v[i, 1], v[j, 2] - v[i, 2]
        bx, by, bz = v[k, 0] - v[i, 0], v[k, 1] - v[i, 1], v[k, 2] - v[i, 2]
        return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx

    @numba.njit(cache=True)
    def _normals_and_centroids_numba(v, faces):  # pragma: no cover
        # Per vertex, over its faces in face order (as the NumPy twin's bincounts): the sum
        # of the cross products (twice the area-weighted normal), the sum of the face
        # areas times the face centroids, and the sum of the face areas.
        n = v.shape[0]
        nrm = np.zeros((n, 3))
        cen = np.zeros((n, 3))
        area = np.zeros(n)
        for f in range(faces.shape[0]):
            i, j, k = faces[f, 0], faces[f, 1], faces[f, 2]
            nx, ny, nz = _face_cross(v, i, j, k)
            a = 0.5 * np.sqrt(nx * nx + ny * ny + nz * nz)
            cx = a * ((v[i, 0] + v[j, 0] + v[k, 0]) / 3.0)
            cy = a * ((v[i, 1] + v[j, 1] + v[k, 1]) / 3.0)
            cz = a * ((v[i, 2] + v[j, 2] + v[k, 2]) / 3.0)
            for q in (i, j, k):
                nrm[q, 0] += nx
                nrm[q, 1] += ny
                nrm[q, 2] += nz
                cen[q, 0] += cx
                cen[q, 1] += cy
                cen[q, 2] += cz
                area[q] += a
        return nrm, cen, area

    @numba.njit(cache=True)
    def _relax_steps_numba(x, indptr, indices, data, faces, kinds, ends, iterations, step):  # pragma: no cover
        # Serial: two threads gained 6 % wall for 1.7x the CPU on BraTS pat0001 (55K vertices,
        # a pass is ~0.5 ms, so the barriers and OpenMP's spinning workers cost as much).
        # Each step reads the positions of the step before (x) and writes the next (y):
        # one pass over the rows per step, the same numbers as moving after all rows.
        U = numba.uint64
        n = x.shape[0]
        x = x.copy()
        y = np.empty_like(x)
        for _ in range(iterations):
            # Serial: a scatter over faces (its sums in face order, as the NumPy twin).
            vn, cen, area = _normals_and_centroids_numba(x, faces)
            xf = x.reshape(-1)
            for i in range(n):
                k = kinds[i]
                if k == 0:
                    # Interface vertex: toward the area-weighted centroid of its faces.
                    if area[i] > 0.0:
                        d0 = cen[i, 0] / area[i] - x[i, 0]
                        d1 = cen[i, 1] / area[i] - x[i, 1]
                        d2 = cen[i, 2] / area[i] - x[i, 2]
                    else:
                        d0 = 0.0
                        d1 = 0.0
                        d2 = 0.0
                    nx, ny, nz = vn[i, 0], vn[i, 1], vn[i, 2]
                    ln = max(np.sqrt(nx * nx + ny * ny + nz * nz), 1e-300)
                    nx /= ln
                    ny /= ln
                    nz /= ln
                    dot = d0 * nx + d1 * ny + d2 * nz
                    d0 = d0 - dot * nx
                    d1 = d1 - dot * ny
                    d2 = d2 - dot * nz
                elif k == 1 and ends[i, 1] >= 0:
                    d0, d1, d2 = _row_sum3(xf, indptr, indices, data, U(i))
                    p, q = ends[i, 0], ends[i, 1]
                    tx, ty, tz = x[q, 0] - x[p, 0], x[q, 1] - x[p, 1], x[q, 2] - x[p, 2]
                    ln = max(np.sqrt(tx * tx + ty * ty + tz * tz), 1e-300)
                    tx /= ln
                    ty /= ln
                    tz /= ln
                    dot = d0 * tx + d1 * ty + d2 * tz
                    d0 = dot * tx
                    d1 = dot * ty
                    d2 = dot * tz
                else:
                    d0 = 0.0
                    d1 = 0.0
                    d2 = 0.0
                y[i, 0] = x[i, 0] + step * d0
                y[i, 1] = x[i, 1] + step * d1
                y[i, 2] = x[i, 2] + step * d2
            x, y = y, x
        return x

    @numba.njit(cache=True)
    def _taubin_steps_numba(x, indptr, indices, data, lam, mu, iterations, anchor, to_voxels, to_world,
                            half):  # pragma: no cover
        # Serial: two threads gained 0.007 s wall for 0.014 s more CPU on BraTS pat0001's
        # 15 iterations (0.03 s; ~0.5 ms a pass, memory-bound).
        # Row sums in column order from 0.0, then x + f * d: what scipy's CSR
        # product and ``x += f * (L @ x)`` compute, row by row; each half-step
        # reads x and writes y, one pass over the rows. With half > 0, a new position
        # whose displacement from ``anchor`` leaves the box of that half-width in voxel
        # units (``to_voxels``) is put on the box: the clipped voxel-unit displacement
        # mapped back (``to_world``).
        U = numba.uint64
        n = x.shape[0]
        x = x.copy()
        y = np.empty_like(x)
        xf = x.reshape(-1)
        yf = y.reshape(-1)
        for it in range(2 * iterations):
            f = lam if it % 2 == 0 else mu
            for ii in range(n):
                i = U(ii)
                a0, a1, a2 = _row_sum3(xf, indptr, indices, data, i)
                b = U(3) * i
                yf[b] = xf[b] + f * a0
                yf[b + U(1)] = xf[b + U(1)] + f * a1
                yf[b + U(2)] = xf[b + U(2)] + f * a2
                if half > 0.0:
                    d0 = yf[b] - anchor[ii, 0]
                    d1 = yf[b + U(1)] - anchor[ii, 1]
                    d2 = yf[b + U(2)] - anchor[ii, 2]
                    v0 = to_voxels[0, 0] * d0 + to_voxels[0, 1] * d1 + to_voxels[0, 2] * d2
                    v1 = to_voxels[1, 0] * d0 + to_voxels[1, 1] * d1 + to_voxels[1, 2] * d2
                    v2 = to_voxels[2, 0] * d0 + to_voxels[2, 1] * d1 + to_voxels[2, 2] * d2
                    if abs(v0) > half or abs(v1) > half or abs(v2) > half:
                        v0 = min(max(v0, -half), half)
                        v1 = min(max(v1, -half), half)
                        v2 = min(max(v2, -half), half)
                        for a in range(3):
                            yf[b + U(a)] = anchor[ii, a] + (to_world[a, 0] * v0 + to_world[a, 1] * v1
                                                            + to_world[a, 2] * v2)
            x, y = y, x
            xf, yf = yf, xf
        return x

    @numba.njit(cache=True)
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
            size[i] = _sort_unique(raw, s, cnt[i + 1]) - s  # sorted, unique rows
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

    @numba.njit(cache=True)
    def _component_points_numba(faces, face_component, n_components):  # pragma: no cover
        # As the NumPy assignment: side 1, then side 0, the last face written wins.
        idx = np.zeros(n_components, np.int64)
        for side in (1, 0):
            for f in range(faces.shape[0]):
                c = face_component[f, side]
                if c >= 0:
                    idx[c] = faces[f, 0]
        return idx

    @numba.njit(cache=True)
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
            out[f] = _has_key(want, key)
        return out

    @numba.njit(inline="always")
    def _find(parent, a):  # pragma: no cover
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    @numba.njit(inline="always")
    def _union(parent, a, b):  # pragma: no cover
        """Join the sets of ``a`` and ``b`` under the smaller root."""
        ra = _find(parent, a)
        rb = _find(parent, b)
        if ra < rb:
            parent[rb] = ra
        elif rb < ra:
            parent[ra] = rb

    @numba.njit(cache=True)
    def _label_component_roots_numba(faces, face_labels, n):  # pragma: no cover
        m = faces.shape[0]
        cnt, inc, _ = _corner_incidence(faces, n)  # vertex -> face incidence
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
                        _union(parent, fs, fs_seen[hit])
        roots = np.empty((m, 2), np.int64)
        for f in range(m):
            for side in range(2):
                roots[f, side] = _find(parent, 2 * f + side) if face_labels[f, side] != 0 else -1
        return roots

    @numba.njit(cache=True)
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

    @numba.njit(cache=True)
    def _vertex_classes_numba(faces, face_labels, pid, n):  # pragma: no cover
        m = faces.shape[0]
        cnt, inc_f, inc_k = _corner_incidence(faces, n)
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

    @numba.njit(inline="always")
    def _voxel_beside(padded, e0, e1, e2, eu, ew, offu, offw):  # pragma: no cover
        """Label of the voxel ``(e + 1) - offu e_u - offw e_w`` of the padded grid."""
        p0 = e0 + 1 - offu * (eu == 0) - offw * (ew == 0)
        p1 = e1 + 1 - offu * (eu == 1) - offw * (ew == 1)
        p2 = e2 + 1 - offu * (eu == 2) - offw * (ew == 2)
        return padded[p0, p1, p2]

    @numba.njit(cache=True)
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

    @numba.njit(cache=True)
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
            _union(parent, i_lo, j_lo)
            _union(parent, i_hi, j_hi)
        # Vertices numbered by the first node that uses them (as sorting components by
        # their smallest node does).
        num = np.full(n_nodes, -1, np.int64)
        out = np.empty(n_nodes, np.int64)
        nxt = 0
        for i in range(n_nodes):
            r = _find(parent, i)
            if num[r] < 0:
                num[r] = nxt
                nxt += 1
            out[i] = num[r]
        return out, nxt

    @numba.njit(cache=True)
    def _slots_of_rows_numba(faces, face_component, movable, rows, slot_c, slot_v, n):  # pragma: no cover
        # slot_fsc of faces ``rows`` looked up in each vertex's own slots (ascending
        # components) instead of a search of every key; ok False where a pair is missing.
        ptr = np.zeros(n + 1, np.int64)
        for q in range(slot_v.shape[0]):
            ptr[slot_v[q] + 1] += 1
        for v in range(n):
            ptr[v + 1] += ptr[v]
        by_v = np.empty(slot_v.shape[0], np.int64)
        fill = ptr[:n].copy()
        for q in range(slot_v.shape[0]):
            by_v[fill[slot_v[q]]] = q
            fill[slot_v[q]] += 1
        out = np.full((rows.shape[0], 2, 3), -1, np.int64)
        ok = True
        for r in range(rows.shape[0]):
            f = rows[r]
            for s in range(2):
                c = face_component[f, s]
                if c < 0:
                    continue
                for k in range(3):
                    v = faces[f, k]
                    if not movable[v]:
                        continue
                    for i in range(ptr[v], ptr[v + 1]):
                        if slot_c[by_v[i]] == c:
                            out[r, s, k] = by_v[i]
                            break
                    if out[r, s, k] < 0:
                        ok = False
        return out, ok

    @numba.njit(cache=True)
    def _volume_slots_numba(faces, face_component, movable, n, nc):  # pragma: no cover
        # The arrays of multilabel_volume._VolumeSystem in linear time (counting sorts and
        # per-vertex lists instead of np.unique over every entry), in the same order.
        m = faces.shape[0]
        # Components touching each movable vertex (an entry per face side and corner).
        ptr = np.zeros(n + 1, np.int64)
        for f in range(m):
            for s in range(2):
                if face_component[f, s] >= 0:
                    for k in range(3):
                        if movable[faces[f, k]]:
                            ptr[faces[f, k] + 1] += 1
        for v in range(n):
            ptr[v + 1] += ptr[v]
        comps = np.empty(ptr[n], np.int64)
        fill = ptr[:n].copy()
        for f in range(m):
            for s in range(2):
                c = face_component[f, s]
                if c >= 0:
                    for k in range(3):
                        v = faces[f, k]
                        if movable[v]:
                            comps[fill[v]] = c
                            fill[v] += 1
        # Each vertex's distinct components, ascending, at the front of its list.
        kv = np.zeros(n, np.int64)
        for v in range(n):
            kv[v] = _sort_unique(comps, ptr[v], ptr[v + 1]) - ptr[v]
        # Slots (component, vertex) sorted by component, then vertex: a counting sort.
        cptr = np.zeros(nc + 1, np.int64)
        for v in range(n):
            for i in range(ptr[v], ptr[v] + kv[v]):
                cptr[comps[i] + 1] += 1
        for c in range(nc):
            cptr[c + 1] += cptr[c]
        ns = cptr[nc]
        slot_c = np.empty(ns, np.int64)
        slot_v = np.empty(ns, np.int64)
        slot_of = np.empty(ptr[n], np.int64)  # slot of each distinct (vertex, component)
        cfill = cptr[:nc].copy()
        for v in range(n):
            for i in range(ptr[v], ptr[v] + kv[v]):
                c = comps[i]
                q = cfill[c]
                cfill[c] += 1
                slot_c[q] = c
                slot_v[q] = v
                slot_of[i] = q
        slot_fsc = _slots_of_rows_numba(faces, face_component, movable, np.arange(m), slot_c, slot_v, n)[0]
        # Ordered pairs of slots sharing a vertex: vertices ascending, each vertex's slots
        # ascending (their components ascending), every slot with every one.
        npairs = 0
        for v in range(n):
            npairs += kv[v] * kv[v]
        pair_a = np.empty(npairs, np.int64)
        pair_b = np.empty(npairs, np.int64)
        rptr = np.zeros(nc + 1, np.int64)
        p = 0
        for v in range(n):
            a, k = ptr[v], kv[v]
            for i in range(k):
                rptr[comps[a + i] + 1] += k
                for j in range(k):
                    pair_a[p] = slot_of[a + i]
                    pair_b[p] = slot_of[a + j]
                    p += 1
        # The pattern of J J^T: each row's distinct columns, ascending.
        for c in range(nc):
            rptr[c + 1] += rptr[c]
        cols = np.empty(rptr[nc], np.int64)
        rfill = rptr[:nc].copy()
        for v in range(n):
            a, k = ptr[v], kv[v]
            for i in range(k):
                r = comps[a + i]
                for j in range(k):
                    cols[rfill[r]] = comps[a + j]
                    rfill[r] += 1
        pat_ptr = np.zeros(nc + 1, np.int64)
        w = 0
        for r in range(nc):
            seg = np.sort(cols[rptr[r]:rptr[r + 1]])
            start = w
            for i in range(seg.shape[0]):
                if w == start or seg[i] != cols[w - 1]:
                    cols[w] = seg[i]
                    w += 1
            pat_ptr[r + 1] = w
        pat_r = np.empty(w, np.int64)
        pat_c = cols[:w].copy()
        for r in range(nc):
            for i in range(pat_ptr[r], pat_ptr[r + 1]):
                pat_r[i] = r
        pair_out = np.empty(npairs, np.int64)
        for p in range(npairs):
            r = slot_c[pair_a[p]]
            pair_out[p] = _lower_bound(pat_c, pat_ptr[r], pat_ptr[r + 1], slot_c[pair_b[p]])
        return slot_c, slot_v, slot_fsc, pair_a, pair_b, pair_out, pat_r, pat_c

    @numba.njit(cache=True)
    def _component_volumes_numba(v, faces, face_component, n_components, origins):  # pragma: no cover
        vol = np.zeros(n_components)
        for f in range(faces.shape[0]):
            i, j, k = faces[f, 0], faces[f, 1], faces[f, 2]
            for side in range(2):
                c = face_component[f, side]
                if c < 0:
                    continue
                ox, oy, oz = origins[c, 0], origins[c, 1], origins[c, 2]
                ax, ay, az = v[i, 0] - ox, v[i, 1] - oy, v[i, 2] - oz
                bx, by, bz = v[j, 0] - ox, v[j, 1] - oy, v[j, 2] - oz
                cx, cy, cz = v[k, 0] - ox, v[k, 1] - oy, v[k, 2] - oz
                det = (ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)) / 6.0
                if side == 0:
                    vol[c] += det
                else:
                    vol[c] -= det
        return vol


def component_volumes(v, faces, face_component, n_components, *, origins=None, backend="auto"):
    """Signed volume per component (faces count + for side 0, - for side 1), mm^3.

    Each component's faces are taken relative to its own point ``origins[c]``
    ((c, 3), default the origin): exact in any frame for a closed component,
    and a point on the component keeps the round-off at its own size.
    """
    nc = int(n_components)
    o = np.zeros((nc, 3)) if origins is None else np.ascontiguousarray(origins, np.float64)
    if backend == "numba" or (backend == "auto" and _compiled()):
        return _component_volumes_numba(np.ascontiguousarray(v, np.float64),
                                        np.ascontiguousarray(faces, np.int64),
                                        np.ascontiguousarray(face_component, np.int64), nc, o)
    return _component_volumes_numpy(np.asarray(v, np.float64), np.asarray(faces, np.int64),
                                    np.asarray(face_component, np.int64), nc, o)


def normals_and_centroids(v, faces, *, backend="auto"):
    """Per vertex, over its faces: the sum of the cross products (n, 3), of the face
    areas times the face centroids (n, 3), and of the face areas (n,)."""
    if backend == "numba" or (backend == "auto" and _compiled()):
        return _normals_and_centroids_numba(np.ascontiguousarray(v, np.float64),
                                            np.ascontiguousarray(faces, np.int64))
    return _normals_and_centroids_numpy(v, faces)


def slot_gradients(v, faces, slot_fsc, n_slots, *, backend="auto"):
    """Volume gradient per (component, vertex) slot, (slots, 3) mm^2.

    ``slot_fsc[f, side, corner]`` is the slot of corner ``corner`` of face ``f`` for
    the component on ``side`` (-1 for none); side 0 counts +, side 1 counts -.
    """
    if backend == "numba" or (backend == "auto" and _compiled()):
        return _slot_gradients_numba(np.ascontiguousarray(v, np.float64),
                                     np.ascontiguousarray(faces, np.int64),
                                     np.ascontiguousarray(slot_fsc, np.int64), int(n_slots))
    return _slot_gradients_numpy(v, faces, slot_fsc, int(n_slots))


def umbrella_rows(indptr, indices, kind, junction_keys, w_cross, *, vertex_pair=None, internal_pair=None,
                  corner_keys=None, backend="auto"):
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
        return _umbrella_rows_numba(indptr, indices, kind, junction_keys, float(w_cross), vertex_pair,
                                    internal_pair, corner_keys)
    return _umbrella_rows_numpy(indptr, indices, kind, junction_keys, float(w_cross), vertex_pair,
                                internal_pair, corner_keys)


def flip_round(x, faces, face_labels, min_cos, *, build=None):
    """One round of independent Delaunay flips inside interfaces (compiled).

    The same rule and selection as ``multilabel_flips._flip_once`` (its NumPy
    version); returns ``(new faces, number of flips)``, or None without numba.
    ``build``: ``_flip_round_serial`` or ``_flip_round_parallel`` (default: as the
    load decides, :func:`meshsmooth.core.kernels.choose_build`).
    """
    if not _compiled():
        return None

    fn = build or choose_build(_flip_round_serial, _flip_round_parallel)
    faces = np.ascontiguousarray(faces, np.int64)
    sel, cf1, cf2, cpa, cpb, cpc, cpd, cnew = fn(np.ascontiguousarray(x, np.float64), faces,
                                                 np.ascontiguousarray(face_labels, np.int64),
                                                 int(len(x)), float(min_cos))
    out = faces.copy()
    if len(sel) == 0:
        return out, 0
    # Two flips of one round must not create the same edge: the first one (in the
    # order of `sel`) wins. A stable sort, in NumPy: numba's took a second to compile
    # in each build on first use.
    nks = cnew[sel]
    o = np.argsort(nks, kind="stable")
    first = np.ones(len(o), bool)
    first[1:] = nks[o[1:]] != nks[o[:-1]]
    i = sel[o[first]]
    out[cf1[i]] = np.stack([cpa[i], cpd[i], cpc[i]], axis=1)
    out[cf2[i]] = np.stack([cpd[i], cpb[i], cpc[i]], axis=1)
    return out, int(len(i))


def pair_dots(grads, pair_a, pair_b, pair_out, n_out, *, backend="auto"):
    """``out[pair_out[t]] += grads[pair_a[t]] . grads[pair_b[t]]`` summed, (n_out,)."""
    if backend == "numba" or (backend == "auto" and _compiled()):
        return _pair_dots_numba(np.ascontiguousarray(grads, np.float64), np.ascontiguousarray(pair_a, np.int64),
                                np.ascontiguousarray(pair_b, np.int64), np.ascontiguousarray(pair_out, np.int64),
                                int(n_out))
    vals = np.einsum("ij,ij->i", grads[pair_a], grads[pair_b])
    return np.bincount(pair_out, weights=vals, minlength=int(n_out))


def fair_steps(x, faces, indptr, indices, interface, movable, *, passes, beta, cap, backend="auto"):
    """Curvature fairing of interface vertices: ``passes`` Jacobi steps toward a mean
    curvature equal to its 1-ring average (Schneider & Kobbelt's fairness criterion).

    Per pass, every ``movable`` vertex moves along its unit (area-weighted) normal by
    ``beta (H_ring - H_i) / g_i``, clamped to ``[-cap, cap]`` (mm): ``H`` the
    cotangent mean curvature of ``faces`` (Meyer's mixed areas, as
    :func:`meshsmooth.metrics.curvature.compute_curvature`), ``H_ring`` its area-weighted
    average over the vertex and its ``interface`` neighbours (CSR ``indptr,
    indices``), ``g_i = sum_j (cot a_ij + cot b_ij) / (4 A_i)`` the rate at which such
    a move changes ``H_i``. Only ``interface`` vertices (one label pair around them)
    have a curvature here; curve and corner vertices neither move nor count in the
    averages. Returns a new (n, 3) array; compiled where numba is available, else
    NumPy (the same numbers to rounding).
    """
    x = np.ascontiguousarray(x, np.float64)
    faces = np.ascontiguousarray(faces, np.int64)
    indptr = np.ascontiguousarray(indptr, np.int64)
    indices = np.ascontiguousarray(indices, np.int64)
    interface = np.ascontiguousarray(interface, np.bool_)
    movable = np.ascontiguousarray(movable, np.bool_)
    if backend == "numba" or (backend == "auto" and _compiled()):
        return _fair_steps_numba(x, faces, indptr, indices, interface, movable, int(passes), float(beta),
                                 float(cap), DEGENERATE_RTOL)
    return _fair_steps_numpy(x, faces, indptr, indices, interface, movable, int(passes), float(beta),
                             float(cap))


def relax_steps(x, indptr, indices, data, faces, kinds, ends, iterations, step):
    """Tangential relaxation steps (compiled), or None without numba.

    The same steps as ``multilabel_smooth._relax_tangentially``'s NumPy loop: per
    step, at interface vertices (``kinds`` 0) the displacement toward the
    area-weighted mean of the centroids of the vertex's ``faces``, projected on the
    tangent plane of their area-weighted normal; at curve vertices (1 with two
    ends) the umbrella displacement ``L x`` (CSR ``indptr, indices, data``) projected
    on the chord of the curve neighbours ``ends``; every vertex moves ``step`` of
    it from the positions of the step before.
    """
    if not _compiled():
        return None

    return _relax_steps_numba(np.ascontiguousarray(x, np.float64), *unsigned_csr(indptr, indices),
                              np.ascontiguousarray(data, np.float64),
                              np.ascontiguousarray(faces, np.int64), np.ascontiguousarray(kinds, np.int8),
                              np.ascontiguousarray(ends, np.int64), int(iterations), float(step))


def taubin_steps(x, indptr, indices, data, lam, mu, iterations, *, anchor=None, to_voxels=None, half=0.0):
    """``iterations`` Taubin iterations ``x += lam * (L x); x += mu * (L x)`` (compiled),
    or None without numba.

    ``L`` is the CSR operator ``indptr, indices, data``; the same numbers as the
    scipy products (row sums in column order). With ``half`` > 0, after every step
    each vertex whose displacement from ``anchor`` (n, 3), in voxel units (times
    ``to_voxels``, (3, 3)), leaves the box of half-width ``half`` is put on the box
    (:func:`meshsmooth.multilabel.smooth._taubin_steps`).
    """
    if not _compiled():
        return None

    held = half > 0
    m = np.ascontiguousarray(to_voxels if held else np.eye(3), np.float64)
    return _taubin_steps_numba(np.ascontiguousarray(x, np.float64), *unsigned_csr(indptr, indices),
                               np.ascontiguousarray(data, np.float64),
                               float(lam), float(mu), int(iterations),
                               np.ascontiguousarray(anchor if held else np.zeros((1, 3)), np.float64),
                               m, np.ascontiguousarray(np.linalg.inv(m)), float(half) if held else 0.0)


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
    return _adjacency_after_flips_numba(np.ascontiguousarray(indptr, np.int64),
                                        np.ascontiguousarray(indices, np.int32), old_faces, faces, rows)


def volume_slots(faces, face_component, n_vertices, n_components, movable):
    """Compiled slots of ``multilabel_volume._VolumeSystem`` (the same arrays, in the same
    order): ``(slot_c, slot_v, slot_fsc, pair_a, pair_b, pair_out, pat_r, pat_c)``, or None
    without numba. ``movable`` (n,) bool: only corners whose vertex moves get a slot."""
    if not _compiled():
        return None
    return _volume_slots_numba(np.ascontiguousarray(faces, np.int64),
                               np.ascontiguousarray(face_component, np.int64),
                               np.ascontiguousarray(movable, np.bool_), int(n_vertices), int(n_components))


def slots_of_rows(faces, face_component, movable, rows, slot_c, slot_v, n_vertices):
    """Compiled slot lookup of ``_VolumeSystem.with_faces``: ``(slot_fsc of faces rows,
    every pair found)``, or None without numba."""
    if not _compiled():
        return None
    return _slots_of_rows_numba(np.ascontiguousarray(faces, np.int64),
                                np.ascontiguousarray(face_component, np.int64),
                                np.ascontiguousarray(movable, np.bool_), np.ascontiguousarray(rows, np.int64),
                                np.ascontiguousarray(slot_c, np.int64), np.ascontiguousarray(slot_v, np.int64),
                                int(n_vertices))


def component_points(faces, face_component, n_components):
    """Compiled ``multilabel_volume._component_points`` (the same vertices), or None without numba."""
    if not _compiled():
        return None
    return _component_points_numba(np.ascontiguousarray(faces, np.int64),
                                   np.ascontiguousarray(face_component, np.int64), int(n_components))


def faces_near(y, faces, sel):
    """Compiled ``multilabel_smooth._faces_near`` (same cells, same result), or None without numba."""
    if not _compiled():
        return None
    return _faces_near_numba(np.ascontiguousarray(y, np.float64), np.ascontiguousarray(faces, np.int64),
                             np.ascontiguousarray(sel, np.bool_))


def cuberille_edges(axis, low, padded, shape_c, quad_uw, group_odd, group_even):
    """Compiled corner and edge data of the cuberille's quads, or None without numba.

    Returns ``corners`` (q, 4, 3) lattice coordinates, ``cid`` (q, 4) their flat
    lattice ids, ``key`` (q, 4) the edge-group key of each quad side and ``split``
    (q, 4), exactly as :func:`meshsmooth.multilabel.surface._cuberille` computes them.
    """
    if not _compiled():
        return None
    return _cuberille_edges_numba(np.ascontiguousarray(axis, np.int64), np.ascontiguousarray(low, np.int64),
                                  np.ascontiguousarray(padded), np.asarray(shape_c, np.int64),
                                  np.ascontiguousarray(quad_uw, np.int64), np.ascontiguousarray(group_odd, np.int64),
                                  np.ascontiguousarray(group_even, np.int64))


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
    kind, n_labels, a, b = _vertex_classes_numba(np.ascontiguousarray(faces, np.int64),
                                                 np.ascontiguousarray(face_labels, np.int64),
                                                 np.ascontiguousarray(pid, np.int64), n)
    o = np.argsort(a * n + b)  # every (a, b) once: no ties, any sort gives this order
    return kind, n_labels, a[o], b[o]
