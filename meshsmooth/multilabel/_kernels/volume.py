"""Compiled loops of the per-component volume system (volumes, gradients, slots), with NumPy twins.

Each public kernel has a NumPy twin that gives the same numbers to rounding, or returns None
without numba (the caller then runs its own NumPy version). Inputs are float64 / int64 arrays;
nothing is modified in place except the outputs the kernels allocate.
"""

from __future__ import annotations

import numpy as np

from meshsmooth.core.compiled import JIT_OPTIONS
from meshsmooth.multilabel._kernels._shared import HAVE_NUMBA
from meshsmooth.multilabel._kernels._shared import compiled as _compiled

__all__ = ["component_volumes", "slot_gradients", "pair_dots", "volume_slots", "slots_of_rows", "component_points"]


def _component_volumes_numpy(v, faces, face_component, n_components, origins):
    vol = np.zeros(n_components)
    for side, sign in ((0, 1.0), (1, -1.0)):
        c = face_component[:, side]
        ok = c >= 0
        o = origins[c[ok]]
        p0, p1, p2 = (v[faces[ok, k]] - o for k in range(3))
        det = (
            p0[:, 0] * (p1[:, 1] * p2[:, 2] - p1[:, 2] * p2[:, 1])
            + p0[:, 1] * (p1[:, 2] * p2[:, 0] - p1[:, 0] * p2[:, 2])
            + p0[:, 2] * (p1[:, 0] * p2[:, 1] - p1[:, 1] * p2[:, 0])
        ) / 6.0
        vol += sign * np.bincount(c[ok], weights=det, minlength=n_components)
    return vol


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


if HAVE_NUMBA:
    import numba

    from meshsmooth.multilabel._kernels._shared import (
        lower_bound,
        sort_unique,
    )

    @numba.njit(**JIT_OPTIONS)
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

    @numba.njit(**JIT_OPTIONS)
    def _pair_dots_numba(grads, pair_a, pair_b, pair_out, n_out):  # pragma: no cover
        out = np.zeros(n_out)
        for t in range(pair_a.shape[0]):
            a, b = pair_a[t], pair_b[t]
            out[pair_out[t]] += grads[a, 0] * grads[b, 0] + grads[a, 1] * grads[b, 1] + grads[a, 2] * grads[b, 2]
        return out

    @numba.njit(**JIT_OPTIONS)
    def _component_points_numba(faces, face_component, n_components):  # pragma: no cover
        # As the NumPy assignment: side 1, then side 0, the last face written wins.
        idx = np.zeros(n_components, np.int64)
        for side in (1, 0):
            for f in range(faces.shape[0]):
                c = face_component[f, side]
                if c >= 0:
                    idx[c] = faces[f, 0]
        return idx

    @numba.njit(**JIT_OPTIONS)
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

    @numba.njit(**JIT_OPTIONS)
    def _volume_slots_numba(faces, face_component, movable, n, nc):  # pragma: no cover
        # The arrays of multilabel.volume._VolumeSystem in linear time (counting sorts and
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
            kv[v] = sort_unique(comps, ptr[v], ptr[v + 1]) - ptr[v]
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
            seg = np.sort(cols[rptr[r] : rptr[r + 1]])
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
            pair_out[p] = lower_bound(pat_c, pat_ptr[r], pat_ptr[r + 1], slot_c[pair_b[p]])
        return slot_c, slot_v, slot_fsc, pair_a, pair_b, pair_out, pat_r, pat_c

    @numba.njit(**JIT_OPTIONS)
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
        return _component_volumes_numba(
            np.ascontiguousarray(v, np.float64),
            np.ascontiguousarray(faces, np.int64),
            np.ascontiguousarray(face_component, np.int64),
            nc,
            o,
        )
    return _component_volumes_numpy(
        np.asarray(v, np.float64), np.asarray(faces, np.int64), np.asarray(face_component, np.int64), nc, o
    )


def slot_gradients(v, faces, slot_fsc, n_slots, *, backend="auto"):
    """Volume gradient per (component, vertex) slot, (slots, 3) mm^2.

    ``slot_fsc[f, side, corner]`` is the slot of corner ``corner`` of face ``f`` for
    the component on ``side`` (-1 for none); side 0 counts +, side 1 counts -.
    """
    if backend == "numba" or (backend == "auto" and _compiled()):
        return _slot_gradients_numba(
            np.ascontiguousarray(v, np.float64),
            np.ascontiguousarray(faces, np.int64),
            np.ascontiguousarray(slot_fsc, np.int64),
            int(n_slots),
        )
    return _slot_gradients_numpy(v, faces, slot_fsc, int(n_slots))


def pair_dots(grads, pair_a, pair_b, pair_out, n_out, *, backend="auto"):
    """``out[pair_out[t]] += grads[pair_a[t]] . grads[pair_b[t]]`` summed, (n_out,)."""
    if backend == "numba" or (backend == "auto" and _compiled()):
        return _pair_dots_numba(
            np.ascontiguousarray(grads, np.float64),
            np.ascontiguousarray(pair_a, np.int64),
            np.ascontiguousarray(pair_b, np.int64),
            np.ascontiguousarray(pair_out, np.int64),
            int(n_out),
        )
    vals = np.einsum("ij,ij->i", grads[pair_a], grads[pair_b])
    return np.bincount(pair_out, weights=vals, minlength=int(n_out))


def volume_slots(faces, face_component, n_vertices, n_components, movable):
    """Compiled slots of ``meshsmooth.multilabel.volume._VolumeSystem`` (the same arrays, in the same
    order): ``(slot_c, slot_v, slot_fsc, pair_a, pair_b, pair_out, pat_r, pat_c)``, or None
    without numba. ``movable`` (n,) bool: only corners whose vertex moves get a slot."""
    if not _compiled():
        return None
    return _volume_slots_numba(
        np.ascontiguousarray(faces, np.int64),
        np.ascontiguousarray(face_component, np.int64),
        np.ascontiguousarray(movable, np.bool_),
        int(n_vertices),
        int(n_components),
    )


def slots_of_rows(faces, face_component, movable, rows, slot_c, slot_v, n_vertices):
    """Compiled slot lookup of ``_VolumeSystem.with_faces``: ``(slot_fsc of faces rows,
    every pair found)``, or None without numba."""
    if not _compiled():
        return None
    return _slots_of_rows_numba(
        np.ascontiguousarray(faces, np.int64),
        np.ascontiguousarray(face_component, np.int64),
        np.ascontiguousarray(movable, np.bool_),
        np.ascontiguousarray(rows, np.int64),
        np.ascontiguousarray(slot_c, np.int64),
        np.ascontiguousarray(slot_v, np.int64),
        int(n_vertices),
    )


def component_points(faces, face_component, n_components):
    """Compiled ``meshsmooth.multilabel.volume._component_points`` (the same vertices), or None without numba."""
    if not _compiled():
        return None
    return _component_points_numba(
        np.ascontiguousarray(faces, np.int64), np.ascontiguousarray(face_component, np.int64), int(n_components)
    )
