"""Compiled (numba) kernels of mesh geometry, quality, curvature and face topology.

Behind :mod:`meshsmooth.metrics.quality` (face geometry, triangle quality, area
and volume terms, self-intersections), :mod:`meshsmooth.metrics.curvature`
(curvature sums) and :mod:`meshsmooth.surface.extract` (fan splits, cancelling
faces); the distance kernels are in :mod:`meshsmooth.metrics.distance_kernels`.
Imported lazily, only where numba is installed; each kernel has a NumPy twin in
the public module that gives the same result (tests compare them).
"""

from __future__ import annotations

import numba
import numpy as np

from meshsmooth.core.compiled import JIT_OPTIONS, install_cache_guard, jit_serial_and_parallel
from meshsmooth.core.mesh_kernels import corners_by_vertex
from meshsmooth.metrics.predicates import ORIENT_ERRBOUND

install_cache_guard()

_JIT = JIT_OPTIONS


@numba.njit(inline="always", **_JIT)
def _before(ax, ay, az, bx, by, bz):
    """Whether point a comes before point b in (x, y, z) order."""
    return ax < bx or (ax == bx and (ay < by or (ay == by and az < bz)))


@numba.njit(**_JIT)
def _orient(ax, ay, az, bx, by, bz, cx, cy, cz, dx, dy, dz):
    """Sign of six times the signed volume of tetrahedron abcd: +1, -1, or 0 where
    rounding could have decided it (|det| within the error bound), as for exactly
    coplanar points (:data:`ORIENT_ERRBOUND`). The determinant is evaluated with
    the four points in (x, y, z) order (and the sign of that permutation), so the
    answer, borderline cases included, does not depend on the order they are given
    in: a pair of faces gets one verdict whatever their winding.

    Called, not inlined: five inlined copies made :func:`_segment_crosses` take
    2.6 s to compile instead of 1.0 s. The crossing test stays within run-to-run
    noise (pat0001's whole tumour, serial, four runs alternating with the inlined
    build, medians of 21 each: 27.7-28.7 ms and one 31.2 ms, against 28.1-28.5 ms)."""
    sign = 1
    p = [(ax, ay, az), (bx, by, bz), (cx, cy, cz), (dx, dy, dz)]
    for i in range(1, 4):  # insertion sort, counting transpositions
        j = i
        while j > 0 and _before(p[j][0], p[j][1], p[j][2], p[j - 1][0], p[j - 1][1], p[j - 1][2]):
            p[j], p[j - 1] = p[j - 1], p[j]
            sign = -sign
            j -= 1
    (ax, ay, az), (bx, by, bz), (cx, cy, cz), (dx, dy, dz) = p[0], p[1], p[2], p[3]
    ux, uy, uz = bx - ax, by - ay, bz - az
    vx, vy, vz = cx - ax, cy - ay, cz - az
    wx, wy, wz = dx - ax, dy - ay, dz - az
    det = (uy * vz - uz * vy) * wx + (uz * vx - ux * vz) * wy + (ux * vy - uy * vx) * wz
    perm = (
        (abs(uy * vz) + abs(uz * vy)) * abs(wx)
        + (abs(uz * vx) + abs(ux * vz)) * abs(wy)
        + (abs(ux * vy) + abs(uy * vx)) * abs(wz)
    )
    if det > ORIENT_ERRBOUND * perm:
        return sign
    if -det > ORIENT_ERRBOUND * perm:
        return -sign
    return 0


@numba.njit(**_JIT)
def _segment_crosses(v, p, q, a, b, c):
    s1 = _orient(
        v[a, 0], v[a, 1], v[a, 2], v[b, 0], v[b, 1], v[b, 2], v[c, 0], v[c, 1], v[c, 2], v[p, 0], v[p, 1], v[p, 2]
    )
    s2 = _orient(
        v[a, 0], v[a, 1], v[a, 2], v[b, 0], v[b, 1], v[b, 2], v[c, 0], v[c, 1], v[c, 2], v[q, 0], v[q, 1], v[q, 2]
    )
    if not s1 * s2 < 0:
        return False
    o1 = _orient(
        v[p, 0], v[p, 1], v[p, 2], v[q, 0], v[q, 1], v[q, 2], v[a, 0], v[a, 1], v[a, 2], v[b, 0], v[b, 1], v[b, 2]
    )
    o2 = _orient(
        v[p, 0], v[p, 1], v[p, 2], v[q, 0], v[q, 1], v[q, 2], v[b, 0], v[b, 1], v[b, 2], v[c, 0], v[c, 1], v[c, 2]
    )
    o3 = _orient(
        v[p, 0], v[p, 1], v[p, 2], v[q, 0], v[q, 1], v[q, 2], v[c, 0], v[c, 1], v[c, 2], v[a, 0], v[a, 1], v[a, 2]
    )
    return (o1 > 0 and o2 > 0 and o3 > 0) or (o1 < 0 and o2 < 0 and o3 < 0)


@numba.njit(inline="always", **_JIT)
def _cell_pair_crosses(v, box, mask, fv, i, j):
    """Whether entries ``i`` and ``j`` of one cell (``i`` first in x) cross and are
    counted in this cell: x-ranges already known to overlap."""
    if (mask[i] | mask[j]) != 7:  # the lower corner of the boxes' overlap lies in another cell
        return False
    if box[i, 1] > box[j, 4] or box[j, 1] > box[i, 4] or box[i, 2] > box[j, 5] or box[j, 2] > box[i, 5]:
        return False
    for a in range(3):
        for b in range(3):
            if fv[i, a] == fv[j, b]:
                return False
    for a in range(3):
        if _segment_crosses(v, fv[i, a], fv[i, (a + 1) % 3], fv[j, 0], fv[j, 1], fv[j, 2]):
            return True
    for a in range(3):
        if _segment_crosses(v, fv[j, a], fv[j, (a + 1) % 3], fv[i, 0], fv[i, 1], fv[i, 2]):
            return True
    return False


@numba.njit(**_JIT)
def face_boxes(v, f):
    """Bounding box corners ``bmin``, ``bmax`` (m, 3) of every face, mm (the values
    of ``quality._face_boxes``)."""
    m = f.shape[0]
    bmin = np.empty((m, 3))
    bmax = np.empty((m, 3))
    for t in range(m):
        for d in range(3):
            a, b, c = v[f[t, 0], d], v[f[t, 1], d], v[f[t, 2], d]
            bmin[t, d] = min(min(a, b), c)
            bmax[t, d] = max(max(a, b), c)
    return bmin, bmax


@numba.njit(**_JIT)
def box_grid(bmin, bmax, origin, h, dims):
    """Dense uniform grid of cell size ``h`` over boxes ``bmin``, ``bmax`` (m, 3): every
    box is listed in each cell it overlaps. Returns ``indptr`` (cells + 1,), ``items``
    and each box's lowest cell ``lo`` (m, 3)."""
    m = bmin.shape[0]
    nx, ny, nz = dims[0], dims[1], dims[2]
    ncell = nx * ny * nz
    lo = np.empty((m, 3), np.int64)
    hi = np.empty((m, 3), np.int64)
    counts = np.zeros(ncell + 1, np.int64)
    # Cells by one multiplication, as _grid_nearest finds them (the same function
    # of the coordinate on both sides is what keeps the search exact).
    inv = 1.0 / h
    # Cell ids are unsigned below: numba then tests no index for wrap-around.
    U = numba.uint64
    uy, uz = U(ny), U(nz)
    for t in range(m):
        for d in range(3):
            la = int(np.floor((bmin[t, d] - origin[d]) * inv))
            lb = int(np.floor((bmax[t, d] - origin[d]) * inv))
            lo[t, d] = min(max(la, 0), dims[d] - 1)
            hi[t, d] = min(max(lb, 0), dims[d] - 1)
        for x in range(lo[t, 0], hi[t, 0] + 1):
            for y in range(lo[t, 1], hi[t, 1] + 1):
                row = (U(x) * uy + U(y)) * uz + U(1)
                for z in range(lo[t, 2], hi[t, 2] + 1):
                    counts[row + U(z)] += 1
    for c in range(ncell):
        counts[c + 1] += counts[c]
    fill = counts[:-1].copy()
    items = np.empty(counts[ncell], np.int64)
    for t in range(m):
        for x in range(lo[t, 0], hi[t, 0] + 1):
            for y in range(lo[t, 1], hi[t, 1] + 1):
                row = (U(x) * uy + U(y)) * uz
                for z in range(lo[t, 2], hi[t, 2] + 1):
                    c = row + U(z)
                    items[U(fill[c])] = t
                    fill[c] += 1
    return counts, items, lo


def _self_intersection_count(v, f, bmin, bmax, lo, indptr, items, dims):
    """Crossing pairs found in each cell of a dense grid (:func:`box_grid`);
    a pair is counted only in the cell of the lower corner of its boxes' overlap.

    Sorts each cell's ``items`` in place by the faces' lowest x (``bmin[:, 0]``)
    and returns, besides ``counts`` (cells,), per entry (same index as ``items``)
    the face's box ``box`` (entries, 6) (``bmin`` then ``bmax``), ``mask``
    (entries,) int8 (bit ``d`` set where the face's lowest cell on axis ``d`` is
    this cell's: a pair's overlap starts in this cell where the two masks cover
    all three bits) and its vertices ``fv`` (entries, 3): each face is then tested,
    from contiguous memory, only against the faces after it whose x-range reaches
    its own (a sweep). :func:`self_intersection_fill` reads what this leaves."""
    ncell = indptr.shape[0] - 1
    ny, nz = dims[1], dims[2]
    ne = items.shape[0]
    box = np.empty((ne, 6))
    mask = np.zeros(ne, np.int8)
    fv = np.empty((ne, 3), f.dtype)
    counts = np.zeros(ncell, np.int64)
    for c in numba.prange(ncell):
        s, e = indptr[c], indptr[c + 1]
        if e - s < 2:
            continue
        for p in range(s + 1, e):  # insertion sort: cells hold tens of faces
            t = items[p]
            key = bmin[t, 0]
            q = p - 1
            while q >= s and bmin[items[q], 0] > key:
                items[q + 1] = items[q]
                q -= 1
            items[q + 1] = t
        cx, cy, cz = c // (ny * nz), (c // nz) % ny, c % nz
        for p in range(s, e):
            t = items[p]
            for d in range(3):
                box[p, d] = bmin[t, d]
                box[p, 3 + d] = bmax[t, d]
                fv[p, d] = f[t, d]
            mask[p] = (1 if lo[t, 0] == cx else 0) | (2 if lo[t, 1] == cy else 0) | (4 if lo[t, 2] == cz else 0)
        # The tests of _cell_pair_crosses written out: measured 2-3x faster here
        # than the call, which numba does not inline into this loop as well.
        k = 0
        for i in range(s, e):
            top = box[i, 3]
            for j in range(i + 1, e):
                if box[j, 0] > top:
                    break
                if (mask[i] | mask[j]) != 7:
                    continue
                if box[i, 1] > box[j, 4] or box[j, 1] > box[i, 4] or box[i, 2] > box[j, 5] or box[j, 2] > box[i, 5]:
                    continue
                shared = False
                for a in range(3):
                    for b in range(3):
                        if fv[i, a] == fv[j, b]:
                            shared = True
                if shared:
                    continue
                hit = False
                for a in range(3):
                    if not hit and _segment_crosses(v, fv[i, a], fv[i, (a + 1) % 3], fv[j, 0], fv[j, 1], fv[j, 2]):
                        hit = True
                for a in range(3):
                    if not hit and _segment_crosses(v, fv[j, a], fv[j, (a + 1) % 3], fv[i, 0], fv[i, 1], fv[i, 2]):
                        hit = True
                if hit:
                    k += 1
        counts[c] = k
    return counts, box, mask, fv


self_intersection_count_serial, self_intersection_count_parallel = jit_serial_and_parallel(_self_intersection_count)


@numba.njit(**_JIT)
def self_intersection_fill(v, indptr, items, box, mask, fv, cells, offsets, pairs):
    """Write the crossing pairs of the given ``cells`` at ``offsets`` (``items``,
    ``box``, ``mask``, ``fv`` as :func:`_self_intersection_count` left them)."""
    for b in range(cells.shape[0]):
        c = cells[b]
        s, e = indptr[c], indptr[c + 1]
        k = offsets[b]
        for i in range(s, e):
            top = box[i, 3]
            for j in range(i + 1, e):
                if box[j, 0] > top:
                    break
                if _cell_pair_crosses(v, box, mask, fv, i, j):
                    pairs[k, 0] = items[i]
                    pairs[k, 1] = items[j]
                    k += 1


@numba.njit(**_JIT)
def face_geometry(v, f, rtol):
    """Per-face edge lengths, double areas, unit normals, corner dots, cotangents
    and angles (the arrays of :class:`meshsmooth.metrics.quality.FaceGeometry`); faces
    with double area <= rtol x longest edge^2 get zero normals and cotangents."""
    m = f.shape[0]
    lengths = np.empty((m, 3))
    dbl = np.empty(m)
    normals = np.empty((m, 3))
    dots = np.empty((m, 3))
    cot = np.empty((m, 3))
    angles = np.empty((m, 3))
    for t in range(m):
        i0, i1, i2 = f[t, 0], f[t, 1], f[t, 2]
        # e0 = p2 - p1, e1 = p0 - p2, e2 = p1 - p0
        e0x, e0y, e0z = v[i2, 0] - v[i1, 0], v[i2, 1] - v[i1, 1], v[i2, 2] - v[i1, 2]
        e1x, e1y, e1z = v[i0, 0] - v[i2, 0], v[i0, 1] - v[i2, 1], v[i0, 2] - v[i2, 2]
        e2x, e2y, e2z = v[i1, 0] - v[i0, 0], v[i1, 1] - v[i0, 1], v[i1, 2] - v[i0, 2]
        # (p1 - p0) x (p2 - p0) = e2 x (-e1)
        cx = -(e2y * e1z - e2z * e1y)
        cy = -(e2z * e1x - e2x * e1z)
        cz = -(e2x * e1y - e2y * e1x)
        d = np.sqrt(cx * cx + cy * cy + cz * cz)
        dbl[t] = d
        s0 = e0x * e0x + e0y * e0y + e0z * e0z
        s1 = e1x * e1x + e1y * e1y + e1z * e1z
        s2 = e2x * e2x + e2y * e2y + e2z * e2z
        lengths[t, 0] = np.sqrt(s0)
        lengths[t, 1] = np.sqrt(s1)
        lengths[t, 2] = np.sqrt(s2)
        d0 = 0.5 * (s1 + s2 - s0)
        d1 = 0.5 * (s2 + s0 - s1)
        d2 = 0.5 * (s0 + s1 - s2)
        dots[t, 0] = d0
        dots[t, 1] = d1
        dots[t, 2] = d2
        angles[t, 0] = np.arctan2(d, d0)
        angles[t, 1] = np.arctan2(d, d1)
        angles[t, 2] = np.arctan2(d, d2)
        if d > rtol * max(s0, s1, s2):
            normals[t, 0] = cx / d
            normals[t, 1] = cy / d
            normals[t, 2] = cz / d
            cot[t, 0] = d0 / d
            cot[t, 1] = d1 / d
            cot[t, 2] = d2 / d
        else:
            for k in range(3):
                normals[t, k] = 0.0
                cot[t, k] = 0.0
    return lengths, dbl, normals, dots, cot, angles


@numba.njit(**_JIT)
def curvature_sums(v, f, rtol, with_quality, with_angles):
    """One pass over the faces, scattering onto the vertices: Meyer mixed area,
    corner-angle sum, area-weighted normal sum (twice the area), cotangent
    Laplacian sum and the sum of each corner's two other cotangents. Faces with
    double area <= rtol x longest edge^2 carry no cotangent weight and no normal
    (as in :class:`meshsmooth.metrics.quality.FaceGeometry`).

    With ``with_quality`` also each face's aspect ratio and minimum angle, by the
    expressions of :func:`triangle_quality` (the same values; else two empty arrays).
    Without ``with_angles`` (and ``with_quality``) the corner angles are not computed
    (three arctangents a face) and the angle sums stay 0: the curvature fairing needs
    only the areas, normals and cotangents."""
    n = v.shape[0]
    area = np.zeros(n)
    angle_sum = np.zeros(n)
    cot_sum = np.zeros(n)
    nsum = np.zeros((n, 3))
    lap = np.zeros((n, 3))
    mq = f.shape[0] if with_quality else 0
    ar = np.empty(mq)
    amin = np.empty(mq)
    to_deg = 180.0 / np.pi
    idx = np.empty(3, np.int64)
    sq = np.empty(3)
    dots = np.empty(3)
    cot = np.empty(3)
    ang = np.empty(3)
    for t in range(f.shape[0]):
        idx[0], idx[1], idx[2] = f[t, 0], f[t, 1], f[t, 2]
        i0, i1, i2 = idx[0], idx[1], idx[2]
        e0x, e0y, e0z = v[i2, 0] - v[i1, 0], v[i2, 1] - v[i1, 1], v[i2, 2] - v[i1, 2]
        e1x, e1y, e1z = v[i0, 0] - v[i2, 0], v[i0, 1] - v[i2, 1], v[i0, 2] - v[i2, 2]
        e2x, e2y, e2z = v[i1, 0] - v[i0, 0], v[i1, 1] - v[i0, 1], v[i1, 2] - v[i0, 2]
        cx = -(e2y * e1z - e2z * e1y)
        cy = -(e2z * e1x - e2x * e1z)
        cz = -(e2x * e1y - e2y * e1x)
        dsq = cx * cx + cy * cy + cz * cz
        d = np.sqrt(dsq)
        sq[0] = e0x * e0x + e0y * e0y + e0z * e0z
        sq[1] = e1x * e1x + e1y * e1y + e1z * e1z
        sq[2] = e2x * e2x + e2y * e2y + e2z * e2z
        dots[0] = 0.5 * (sq[1] + sq[2] - sq[0])
        dots[1] = 0.5 * (sq[2] + sq[0] - sq[1])
        dots[2] = 0.5 * (sq[0] + sq[1] - sq[2])
        ok = d > rtol * max(sq[0], sq[1], sq[2])
        if with_angles or with_quality:
            for k in range(3):
                ang[k] = np.arctan2(d, dots[k])
        if with_quality:
            if ok:
                l0, l1, l2 = np.sqrt(sq[0]), np.sqrt(sq[1]), np.sqrt(sq[2])
                r = l0 * l1 * l2 * 0.5 * (l0 + l1 + l2) / (2.0 * dsq)
                ar[t] = r if r > 1.0 else 1.0
                # The smallest angle is opposite the shortest edge.
                if sq[0] <= sq[1] and sq[0] <= sq[2]:
                    amin[t] = ang[0] * to_deg
                elif sq[1] <= sq[2]:
                    amin[t] = ang[1] * to_deg
                else:
                    amin[t] = ang[2] * to_deg
            else:
                ar[t] = np.inf
                amin[t] = 0.0
        obtuse = dots[0] < 0 or dots[1] < 0 or dots[2] < 0
        for k in range(3):
            if with_angles:
                angle_sum[idx[k]] += ang[k]
            cot[k] = dots[k] / d if ok else 0.0
        if ok:
            for k in range(3):
                nsum[idx[k], 0] += cx
                nsum[idx[k], 1] += cy
                nsum[idx[k], 2] += cz
        for k in range(3):
            k1 = k + 1 if k < 2 else 0
            k2 = k1 + 1 if k1 < 2 else 0
            i, j1, j2 = idx[k], idx[k1], idx[k2]
            cot_sum[i] += cot[k1] + cot[k2]
            if obtuse:
                area[i] += 0.25 * d if dots[k] < 0 else 0.125 * d
            else:
                area[i] += (sq[k2] * cot[k2] + sq[k1] * cot[k1]) * 0.125
            # The edge opposite corner k (j1-j2) carries cot(k).
            w = cot[k]
            if w != 0.0:
                for a in range(3):
                    dd = w * (v[j1, a] - v[j2, a])
                    lap[j1, a] += dd
                    lap[j2, a] -= dd
    return area, angle_sum, nsum, lap, ar, amin, cot_sum


@numba.njit(**_JIT)
def curvature_finish(area, angle_sum, nsum, lap, boundary):
    """Per-vertex H, K, angle defect and unit normals from the sums (NaN H and K
    where the area is not positive or the fan is open)."""
    n = area.shape[0]
    mean = np.empty(n)
    gauss = np.empty(n)
    defect = np.empty(n)
    normals = np.zeros((n, 3))
    for i in range(n):
        defect[i] = 2.0 * np.pi - angle_sum[i]
        nn = np.sqrt(nsum[i, 0] ** 2 + nsum[i, 1] ** 2 + nsum[i, 2] ** 2)
        if nn > 0:
            normals[i, 0] = nsum[i, 0] / nn
            normals[i, 1] = nsum[i, 1] / nn
            normals[i, 2] = nsum[i, 2] / nn
        if area[i] > 0 and not boundary[i]:
            mean[i] = (lap[i, 0] * normals[i, 0] + lap[i, 1] * normals[i, 1] + lap[i, 2] * normals[i, 2]) / (
                4.0 * area[i]
            )
            gauss[i] = defect[i] / area[i]
        else:
            mean[i] = np.nan
            gauss[i] = np.nan
    return mean, gauss, defect, normals


@numba.njit(**_JIT)
def open_fan_vertices(f, n):
    """Vertices whose fan is not closed and consistently oriented: some directed
    edge out of (or into) the vertex is held by a number of faces other than one,
    or its reverse is. Exact: per vertex, the next and previous vertices of its
    corners must be the same set, each once."""
    indptr, _, nxt, prv = corners_by_vertex(f, n)
    flags = np.zeros(n, np.bool_)
    for i in range(n):
        s, e = indptr[i], indptr[i + 1]
        for c in range(s, e):
            jn = nxt[c]
            as_next = 0
            as_prev = 0
            for c2 in range(s, e):
                if nxt[c2] == jn:
                    as_next += 1
                if prv[c2] == jn:
                    as_prev += 1
            if as_next != 1 or as_prev != 1:
                flags[i] = True
                break
    return flags


@numba.njit(**_JIT)
def triangle_quality(v, f, rtol):
    """Aspect ratio R / (2 r) and minimum angle (degrees) per face; inf and 0 for
    faces with double area <= rtol x longest edge^2."""
    m = f.shape[0]
    ar = np.empty(m)
    amin = np.empty(m)
    to_deg = 180.0 / np.pi
    for t in range(m):
        i0, i1, i2 = f[t, 0], f[t, 1], f[t, 2]
        e0x, e0y, e0z = v[i2, 0] - v[i1, 0], v[i2, 1] - v[i1, 1], v[i2, 2] - v[i1, 2]
        e1x, e1y, e1z = v[i0, 0] - v[i2, 0], v[i0, 1] - v[i2, 1], v[i0, 2] - v[i2, 2]
        e2x, e2y, e2z = v[i1, 0] - v[i0, 0], v[i1, 1] - v[i0, 1], v[i1, 2] - v[i0, 2]
        cx = -(e2y * e1z - e2z * e1y)
        cy = -(e2z * e1x - e2x * e1z)
        cz = -(e2x * e1y - e2y * e1x)
        dd = cx * cx + cy * cy + cz * cz
        d = np.sqrt(dd)
        s0 = e0x * e0x + e0y * e0y + e0z * e0z
        s1 = e1x * e1x + e1y * e1y + e1z * e1z
        s2 = e2x * e2x + e2y * e2y + e2z * e2z
        l0, l1, l2 = np.sqrt(s0), np.sqrt(s1), np.sqrt(s2)
        if d > rtol * max(s0, s1, s2):
            r = l0 * l1 * l2 * 0.5 * (l0 + l1 + l2) / (2.0 * dd)
            ar[t] = r if r > 1.0 else 1.0
        else:
            ar[t] = np.inf
            amin[t] = 0.0
            continue
        # The smallest angle is opposite the shortest edge.
        if s0 <= s1 and s0 <= s2:
            dot = 0.5 * (s1 + s2 - s0)
        elif s1 <= s2:
            dot = 0.5 * (s2 + s0 - s1)
        else:
            dot = 0.5 * (s0 + s1 - s2)
        amin[t] = np.arctan2(d, dot) * to_deg
    return ar, amin


@numba.njit(**_JIT)
def split_fans(f, n):
    """Fan split of :func:`meshsmooth.surface.extract.split_nonmanifold` for faces without a
    repeated vertex: one output vertex per fan of corners, numbered by the fan's
    smallest corner id (as scipy's ``connected_components`` numbers them).

    Around vertex ``i`` the corner whose next vertex is ``j`` joins the corner whose
    previous vertex is ``j`` when edge ``i-j`` has exactly one half-edge each way
    (the same join, seen from one end, as the edge-pair graph of the scipy path).
    Returns the new faces (m, 3) and the source vertex of each output vertex."""
    m = f.shape[0]
    indptr, cid, nxt, prv = corners_by_vertex(f, n)
    rep = np.empty(3 * m, np.int64)
    width = 0
    for i in range(n):
        width = max(width, indptr[i + 1] - indptr[i])
    parent = np.empty(max(width, 1), np.int64)
    for i in range(n):
        s, e = indptr[i], indptr[i + 1]
        k = e - s
        for a in range(k):
            parent[a] = a
        for a in range(k):
            j = nxt[s + a]
            as_next = 0
            as_prev = 0
            match = -1
            for b in range(k):
                if nxt[s + b] == j:
                    as_next += 1
                if prv[s + b] == j:
                    as_prev += 1
                    match = b
            if as_next == 1 and as_prev == 1:
                ra = a
                while parent[ra] != ra:
                    ra = parent[ra]
                rb = match
                while parent[rb] != rb:
                    rb = parent[rb]
                if ra < rb:
                    parent[rb] = ra
                elif rb < ra:
                    parent[ra] = rb
        # Roots are the smallest slot of their fan, and slots ascend with corner ids.
        for a in range(k):
            r = a
            while parent[r] != r:
                r = parent[r]
            rep[cid[s + a]] = cid[s + r]
    label = np.empty(3 * m, np.int64)
    count = 0
    for c in range(3 * m):
        if rep[c] == c:
            label[c] = count
            count += 1
        else:
            label[c] = label[rep[c]]
    source = np.empty(count, np.int64)
    for c in range(3 * m):
        source[label[c]] = f[c // 3, c % 3]
    return label.reshape(m, 3), source


@numba.njit(**_JIT)
def area_volume_terms(v, f, center):
    """Per face: the norm of ``(p1 - p0) x (p2 - p0)`` (twice the area) and
    ``q0 . (q1 x q2)`` with ``q = p - center`` (six times the signed volume term),
    in the operation order of the NumPy expressions in :mod:`meshsmooth.metrics.quality`."""
    m = f.shape[0]
    dbl = np.empty(m)
    vol6 = np.empty(m)
    cx0, cy0, cz0 = center[0], center[1], center[2]
    for t in range(m):
        i0, i1, i2 = f[t, 0], f[t, 1], f[t, 2]
        ax, ay, az = v[i0, 0], v[i0, 1], v[i0, 2]
        bx, by, bz = v[i1, 0], v[i1, 1], v[i1, 2]
        qx, qy, qz = v[i2, 0], v[i2, 1], v[i2, 2]
        ux, uy, uz = bx - ax, by - ay, bz - az
        wx, wy, wz = qx - ax, qy - ay, qz - az
        nx = uy * wz - uz * wy
        ny = uz * wx - ux * wz
        nz = ux * wy - uy * wx
        dbl[t] = np.sqrt(nx * nx + ny * ny + nz * nz)
        ax, ay, az = ax - cx0, ay - cy0, az - cz0
        bx, by, bz = bx - cx0, by - cy0, bz - cz0
        qx, qy, qz = qx - cx0, qy - cy0, qz - cz0
        kx = by * qz - bz * qy
        ky = bz * qx - bx * qz
        kz = bx * qy - by * qx
        vol6[t] = ax * kx + ay * ky + az * kz
    return dbl, vol6


@numba.njit(**_JIT)
def cancelling_keep(f, n):
    """Which faces :func:`meshsmooth.surface.extract.remove_cancelling_faces` keeps, for faces
    without a repeated vertex: faces on the same three vertices are grouped (found
    among the faces whose smallest vertex is the same); a face alone is kept; of a
    group, the first face of the majority winding, none when the windings balance."""
    m = f.shape[0]
    lo = np.empty(m, np.int64)
    mid = np.empty(m, np.int64)
    top = np.empty(m, np.int64)
    even = np.empty(m, np.bool_)
    for t in range(m):
        a, b, c = f[t, 0], f[t, 1], f[t, 2]
        # Winding relative to the sorted order: a rotation of (x < y < z) is "even".
        even[t] = (int(a < b) + int(b < c) + int(c < a)) == 2
        x, y, z = min(a, b, c), max(a, b, c), a + b + c
        lo[t], top[t], mid[t] = x, y, z - x - y
    indptr = np.zeros(n + 1, np.int64)
    for t in range(m):
        indptr[lo[t] + 1] += 1
    for i in range(n):
        indptr[i + 1] += indptr[i]
    fill = indptr[:-1].copy()
    bucket = np.empty(m, np.int64)
    for t in range(m):
        bucket[fill[lo[t]]] = t
        fill[lo[t]] += 1
    keep = np.zeros(m, np.bool_)
    done = np.zeros(m, np.bool_)
    for i in range(n):
        s, e = indptr[i], indptr[i + 1]
        for p in range(s, e):
            t = bucket[p]
            if done[t]:
                continue
            net = 1 if even[t] else -1
            size = 1
            for q in range(p + 1, e):
                u = bucket[q]
                if mid[u] == mid[t] and top[u] == top[t]:
                    net += 1 if even[u] else -1
                    size += 1
            if size == 1:
                keep[t] = True
                continue
            picked = False
            for q in range(p, e):
                u = bucket[q]
                if mid[u] == mid[t] and top[u] == top[t]:
                    done[u] = True
                    if not picked and net != 0 and even[u] == (net > 0):
                        keep[u] = True
                        picked = True
    return keep
