"""One compiled round of independent Delaunay edge flips inside the interfaces.

Each public kernel has a NumPy twin that gives the same numbers to rounding, or returns None
without numba (the caller then runs its own NumPy version). Inputs are float64 / int64 arrays;
nothing is modified in place except the outputs the kernels allocate.
"""

from __future__ import annotations

import numpy as np

from meshsmooth.core.compiled import choose_build
from meshsmooth.multilabel._kernels._shared import HAVE_NUMBA
from meshsmooth.multilabel._kernels._shared import compiled as _compiled

__all__ = ["flip_round"]


if HAVE_NUMBA:
    import numba

    from meshsmooth.core.compiled import jit_serial_and_parallel as _jit_pair
    from meshsmooth.multilabel._kernels._shared import (
        corner_incidence,
    )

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
        cnt, inc_f, inc_k = corner_incidence(faces, n)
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
            dot_c = (
                (xa[0] - xc[0]) * (xb[0] - xc[0])
                + (xa[1] - xc[1]) * (xb[1] - xc[1])
                + (xa[2] - xc[2]) * (xb[2] - xc[2])
            )
            dot_d = (
                (xa[0] - xd[0]) * (xb[0] - xd[0])
                + (xa[1] - xd[1]) * (xb[1] - xd[1])
                + (xa[2] - xd[2]) * (xb[2] - xd[2])
            )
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
            return (np.empty(0, np.int64), cf1[:0], cf2[:0], cpa[:0], cpb[:0], cpc[:0], cpd[:0], cnew[:0])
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


def flip_round(x, faces, face_labels, min_cos, *, build=None):
    """One round of independent Delaunay flips inside interfaces (compiled).

    The same rule and selection as ``meshsmooth.multilabel.flips._flip_once`` (its NumPy
    version); returns ``(new faces, number of flips)``, or None without numba.
    ``build``: ``_flip_round_serial`` or ``_flip_round_parallel`` (default: as the
    load decides, :func:`meshsmooth.core.compiled.choose_build`).
    """
    if not _compiled():
        return None

    fn = build or choose_build(_flip_round_serial, _flip_round_parallel)
    faces = np.ascontiguousarray(faces, np.int64)
    sel, cf1, cf2, cpa, cpb, cpc, cpd, cnew = fn(
        np.ascontiguousarray(x, np.float64),
        faces,
        np.ascontiguousarray(face_labels, np.int64),
        int(len(x)),
        float(min_cos),
    )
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
