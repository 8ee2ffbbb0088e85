"""Compiled (numba) kernels behind :mod:`meshsmooth.quality` and :mod:`meshsmooth.deviation`.

Imported lazily, only where numba is installed; each kernel has a NumPy twin in
the public module that gives the same result (tests compare them).
"""

from __future__ import annotations

import numba
import numpy as np

_JIT = dict(cache=True, nogil=True)


@numba.njit(inline="always", **_JIT)
def _orient(ax, ay, az, bx, by, bz, cx, cy, cz, dx, dy, dz):
    ux, uy, uz = bx - ax, by - ay, bz - az
    vx, vy, vz = cx - ax, cy - ay, cz - az
    wx, wy, wz = dx - ax, dy - ay, dz - az
    return (uy * vz - uz * vy) * wx + (uz * vx - ux * vz) * wy + (ux * vy - uy * vx) * wz


@numba.njit(**_JIT)
def _segment_crosses(v, p, q, a, b, c):
    s1 = _orient(v[a, 0], v[a, 1], v[a, 2], v[b, 0], v[b, 1], v[b, 2],
                 v[c, 0], v[c, 1], v[c, 2], v[p, 0], v[p, 1], v[p, 2])
    s2 = _orient(v[a, 0], v[a, 1], v[a, 2], v[b, 0], v[b, 1], v[b, 2],
                 v[c, 0], v[c, 1], v[c, 2], v[q, 0], v[q, 1], v[q, 2])
    if not s1 * s2 < 0:
        return False
    o1 = _orient(v[p, 0], v[p, 1], v[p, 2], v[q, 0], v[q, 1], v[q, 2],
                 v[a, 0], v[a, 1], v[a, 2], v[b, 0], v[b, 1], v[b, 2])
    o2 = _orient(v[p, 0], v[p, 1], v[p, 2], v[q, 0], v[q, 1], v[q, 2],
                 v[b, 0], v[b, 1], v[b, 2], v[c, 0], v[c, 1], v[c, 2])
    o3 = _orient(v[p, 0], v[p, 1], v[p, 2], v[q, 0], v[q, 1], v[q, 2],
                 v[c, 0], v[c, 1], v[c, 2], v[a, 0], v[a, 1], v[a, 2])
    return (o1 > 0 and o2 > 0 and o3 > 0) or (o1 < 0 and o2 < 0 and o3 < 0)


@numba.njit(**_JIT)
def _pair_crosses(v, f, fa, fb, bmin, bmax, lo, cell_x, cell_y, cell_z):
    for d in range(3):
        if bmin[fa, d] > bmax[fb, d] or bmin[fb, d] > bmax[fa, d]:
            return False
    if max(lo[fa, 0], lo[fb, 0]) != cell_x or max(lo[fa, 1], lo[fb, 1]) != cell_y \
            or max(lo[fa, 2], lo[fb, 2]) != cell_z:
        return False
    for i in range(3):
        for j in range(3):
            if f[fa, i] == f[fb, j]:
                return False
    for i in range(3):
        if _segment_crosses(v, f[fa, i], f[fa, (i + 1) % 3], f[fb, 0], f[fb, 1], f[fb, 2]):
            return True
    for i in range(3):
        if _segment_crosses(v, f[fb, i], f[fb, (i + 1) % 3], f[fa, 0], f[fa, 1], f[fa, 2]):
            return True
    return False


@numba.njit(parallel=True, **_JIT)
def self_intersection_count(v, f, bmin, bmax, lo, face_of, ecell, starts, ends):
    """Crossing pairs found in each bucket."""
    nb = starts.shape[0]
    counts = np.zeros(nb, np.int64)
    for b in numba.prange(nb):
        s, e = starts[b], ends[b]
        cx, cy, cz = ecell[s, 0], ecell[s, 1], ecell[s, 2]
        c = 0
        for i in range(s, e):
            for j in range(i + 1, e):
                if _pair_crosses(v, f, face_of[i], face_of[j], bmin, bmax, lo, cx, cy, cz):
                    c += 1
        counts[b] = c
    return counts


@numba.njit(**_JIT)
def self_intersection_fill(v, f, bmin, bmax, lo, face_of, ecell, starts, ends, offsets, pairs):
    """Write the crossing pairs of the given buckets at ``offsets``."""
    for b in range(starts.shape[0]):
        s, e = starts[b], ends[b]
        cx, cy, cz = ecell[s, 0], ecell[s, 1], ecell[s, 2]
        k = offsets[b]
        for i in range(s, e):
            for j in range(i + 1, e):
                if _pair_crosses(v, f, face_of[i], face_of[j], bmin, bmax, lo, cx, cy, cz):
                    pairs[k, 0] = face_of[i]
                    pairs[k, 1] = face_of[j]
                    k += 1


@numba.njit(inline="always", **_JIT)
def _seg_dist2(px, py, pz, ax, ay, az, bx, by, bz):
    ux, uy, uz = bx - ax, by - ay, bz - az
    wx, wy, wz = px - ax, py - ay, pz - az
    uu = ux * ux + uy * uy + uz * uz
    t = 0.0
    if uu > 0:
        t = (wx * ux + wy * uy + wz * uz) / uu
        if t < 0.0:
            t = 0.0
        elif t > 1.0:
            t = 1.0
    dx, dy, dz = wx - t * ux, wy - t * uy, wz - t * uz
    return dx * dx + dy * dy + dz * dz


@numba.njit(**_JIT)
def point_triangle_dist2(px, py, pz, tri):
    """Squared distance from a point to a triangle (3, 3)."""
    ax, ay, az = tri[0, 0], tri[0, 1], tri[0, 2]
    bx, by, bz = tri[1, 0], tri[1, 1], tri[1, 2]
    cx, cy, cz = tri[2, 0], tri[2, 1], tri[2, 2]
    e1x, e1y, e1z = bx - ax, by - ay, bz - az
    e2x, e2y, e2z = cx - ax, cy - ay, cz - az
    nx = e1y * e2z - e1z * e2y
    ny = e1z * e2x - e1x * e2z
    nz = e1x * e2y - e1y * e2x
    nn = nx * nx + ny * ny + nz * nz
    if nn > 0:
        wx, wy, wz = px - ax, py - ay, pz - az
        # Barycentric coordinates of the projection, by sub-triangle areas.
        c1x = e1y * wz - e1z * wy
        c1y = e1z * wx - e1x * wz
        c1z = e1x * wy - e1y * wx
        gamma = (c1x * nx + c1y * ny + c1z * nz) / nn
        c2x = wy * e2z - wz * e2y
        c2y = wz * e2x - wx * e2z
        c2z = wx * e2y - wy * e2x
        beta = (c2x * nx + c2y * ny + c2z * nz) / nn
        if beta >= 0.0 and gamma >= 0.0 and beta + gamma <= 1.0:
            h = wx * nx + wy * ny + wz * nz
            return h * h / nn
    d = _seg_dist2(px, py, pz, ax, ay, az, bx, by, bz)
    d = min(d, _seg_dist2(px, py, pz, bx, by, bz, cx, cy, cz))
    d = min(d, _seg_dist2(px, py, pz, cx, cy, cz, ax, ay, az))
    return d


@numba.njit(parallel=True, **_JIT)
def nearest_among_candidates(points, tris, cand):
    """For each point, the squared distance to and index of the nearest candidate
    triangle; ``cand`` (n, k) indexes ``tris`` (t, 3, 3), -1 = no candidate."""
    n, k = cand.shape
    best = np.full(n, np.inf)
    arg = np.full(n, -1, np.int64)
    for i in numba.prange(n):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        bd = np.inf
        ba = -1
        for j in range(k):
            t = cand[i, j]
            if t < 0:
                continue
            d = point_triangle_dist2(px, py, pz, tris[t])
            if d < bd:
                bd = d
                ba = t
        best[i] = bd
        arg[i] = ba
    return best, arg
