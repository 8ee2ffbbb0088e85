"""Compiled (numba) kernels of the point-to-surface distance behind :mod:`meshsmooth.metrics.deviation`.

Exact point-triangle distances, the dense uniform grid of a surface's
triangles and the expanding nearest-triangle search over it. Imported lazily,
only where numba is installed; the NumPy twin in :mod:`meshsmooth.metrics.deviation`
gives the same result (tests compare them).
"""

from __future__ import annotations

import numba
import numpy as np

from meshsmooth.core.compiled import JIT_OPTIONS, install_cache_guard, jit_serial_and_parallel
from meshsmooth.metrics.kernels import box_grid

install_cache_guard()

_JIT = JIT_OPTIONS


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
def _edges_dist2(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):
    """Squared distance to the nearest of a triangle's three edges. Only degenerate
    faces take it, so it is called, not inlined: four inlined copies make
    :func:`point_triangle_dist2` take 2.6 s to compile instead of 1.0 s."""
    d = _seg_dist2(px, py, pz, ax, ay, az, bx, by, bz)
    d = min(d, _seg_dist2(px, py, pz, bx, by, bz, cx, cy, cz))
    return min(d, _seg_dist2(px, py, pz, cx, cy, cz, ax, ay, az))


@numba.njit(**_JIT)
def point_triangle_dist2(px, py, pz, tri):
    """Squared distance from a point to a triangle (3, 3), by the Voronoi regions
    of its corners and edges (Ericson, Real-Time Collision Detection, 5.1.5):
    two dot products decide most points, and a point on a corner gets exactly 0.
    Inside the face it is the plane distance ``h^2 / |n|^2``; a degenerate
    (zero-area) triangle reaching that branch is treated as its three edges, as is
    one whose edge region has an edge of zero length (there the regions do not
    hold, and the edge's parameter would be 0 / 0)."""
    ax, ay, az = tri[0, 0], tri[0, 1], tri[0, 2]
    bx, by, bz = tri[1, 0], tri[1, 1], tri[1, 2]
    cx, cy, cz = tri[2, 0], tri[2, 1], tri[2, 2]
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:  # corner a
        return apx * apx + apy * apy + apz * apz
    bpx, bpy, bpz = px - bx, py - by, pz - bz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:  # corner b
        return bpx * bpx + bpy * bpy + bpz * bpz
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:  # edge ab
        if d1 == d3:  # both 0: b coincides with a, a degenerate face
            return _edges_dist2(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz)
        t = d1 / (d1 - d3)
        qx, qy, qz = apx - t * abx, apy - t * aby, apz - t * abz
        return qx * qx + qy * qy + qz * qz
    cpx, cpy, cpz = px - cx, py - cy, pz - cz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:  # corner c
        return cpx * cpx + cpy * cpy + cpz * cpz
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:  # edge ac
        if d2 == d6:  # both 0: c coincides with a, a degenerate face
            return _edges_dist2(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz)
        t = d2 / (d2 - d6)
        qx, qy, qz = apx - t * acx, apy - t * acy, apz - t * acz
        return qx * qx + qy * qy + qz * qz
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:  # edge bc
        if (d4 - d3) + (d5 - d6) == 0.0:  # both 0: c coincides with b, a degenerate face
            return _edges_dist2(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz)
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        qx, qy, qz = bpx - t * (cx - bx), bpy - t * (cy - by), bpz - t * (cz - bz)
        return qx * qx + qy * qy + qz * qz
    nx = aby * acz - abz * acy
    ny = abz * acx - abx * acz
    nz = abx * acy - aby * acx
    nn = nx * nx + ny * ny + nz * nz
    if nn > 0.0:  # face interior
        h = apx * nx + apy * ny + apz * nz
        return h * h / nn
    return _edges_dist2(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz)


@numba.njit(**_JIT)
def triangle_soup(v, f):
    """Corner coordinates (m, 3, 3), bounding boxes ``[min xyz, max xyz]`` (m, 6)
    and the largest box side (m,) of every face, and the bounds (3,), (3,) of
    all the boxes."""
    m = f.shape[0]
    tris = np.empty((m, 3, 3))
    boxes = np.empty((m, 6))
    ext = np.empty(m)
    lo_all = np.full(3, np.inf)
    hi_all = np.full(3, -np.inf)
    for t in range(m):
        e = 0.0
        for d in range(3):
            a, b, c = v[f[t, 0], d], v[f[t, 1], d], v[f[t, 2], d]
            tris[t, 0, d] = a
            tris[t, 1, d] = b
            tris[t, 2, d] = c
            lo = min(a, b, c)
            hi = max(a, b, c)
            boxes[t, d] = lo
            boxes[t, 3 + d] = hi
            e = max(e, hi - lo)
            lo_all[d] = min(lo_all[d], lo)
            hi_all[d] = max(hi_all[d], hi)
        ext[t] = e
    return tris, boxes, ext, lo_all, hi_all


@numba.njit(**_JIT)
def build_triangle_grid(tris, origin, h, dims):
    """Dense uniform grid of cell size ``h``: every triangle is listed in each
    cell its bounding box overlaps. Returns ``indptr`` (cells + 1,), ``items``
    and each triangle's lowest cell ``lo`` (m, 3); :func:`box_grid` of the
    triangles' boxes."""
    m = tris.shape[0]
    bmin = np.empty((m, 3))
    bmax = np.empty((m, 3))
    for t in range(m):
        for d in range(3):
            bmin[t, d] = min(tris[t, 0, d], tris[t, 1, d], tris[t, 2, d])
            bmax[t, d] = max(tris[t, 0, d], tris[t, 1, d], tris[t, 2, d])
    return box_grid(bmin, bmax, origin, h, dims)


@numba.njit(**_JIT)
def _visit_cell(px, py, pz, tris, boxes, indptr, items, c, best, arg):
    # Unsigned positions and triangle ids: numba tests no index for wrap-around.
    U = numba.uint64
    q = U(indptr[c])
    e = U(indptr[c + 1])
    while q < e:
        t = U(items[q])
        q += U(1)
        # Lower bound first: squared distance to the triangle's bounding box.
        dx = max(boxes[t, 0] - px, 0.0, px - boxes[t, 3])
        dy = max(boxes[t, 1] - py, 0.0, py - boxes[t, 4])
        dz = max(boxes[t, 2] - pz, 0.0, pz - boxes[t, 5])
        if dx * dx + dy * dy + dz * dz >= best:
            continue
        d = point_triangle_dist2(px, py, pz, tris[t])
        if d < best:
            best = d
            arg = np.int64(t)
    return best, arg


def _grid_nearest(points, tris, boxes, indptr, items, origin, h, dims):
    """Exact nearest triangle of each point by an expanding search of the grid.

    Rings of cells around the point's cell are searched until a triangle is
    found; then every cell that the ball of the best distance overlaps is
    searched. A triangle nearer than ``best`` has its nearest point inside that
    ball, and so is listed in one of those cells. (Seeding the search of a
    smoothed surface's vertices with their own faces of the original is no
    faster on BraTS surfaces: the ball is the same.)

    Jitted twice (:data:`grid_nearest_serial`, :data:`grid_nearest_parallel`,
    ``prange`` over the points); every point is independent."""
    n = points.shape[0]
    nx, ny, nz = dims[0], dims[1], dims[2]
    out_d = np.empty(n)
    out_t = np.empty(n, np.int64)
    inv = 1.0 / h  # as in build_triangle_grid
    for i in numba.prange(n):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        cx = int(np.floor((px - origin[0]) * inv))
        cy = int(np.floor((py - origin[1]) * inv))
        cz = int(np.floor((pz - origin[2]) * inv))
        # Rings wholly outside the grid hold nothing: start at the first that reaches it.
        r0 = max(0, -cx, cx - (nx - 1), -cy, cy - (ny - 1), -cz, cz - (nz - 1))
        best = np.inf
        arg = -1
        r = r0
        while best == np.inf:
            x0, x1 = max(cx - r, 0), min(cx + r, nx - 1)
            y0, y1 = max(cy - r, 0), min(cy + r, ny - 1)
            z0, z1 = max(cz - r, 0), min(cz + r, nz - 1)
            for x in range(x0, x1 + 1):
                for y in range(y0, y1 + 1):
                    if abs(x - cx) == r or abs(y - cy) == r:
                        for z in range(z0, z1 + 1):
                            best, arg = _visit_cell(
                                px, py, pz, tris, boxes, indptr, items, (x * ny + y) * nz + z, best, arg
                            )
                    else:
                        if cz - r >= 0:
                            best, arg = _visit_cell(
                                px, py, pz, tris, boxes, indptr, items, (x * ny + y) * nz + cz - r, best, arg
                            )
                        if r > 0 and cz + r <= nz - 1:
                            best, arg = _visit_cell(
                                px, py, pz, tris, boxes, indptr, items, (x * ny + y) * nz + cz + r, best, arg
                            )
            if best == np.inf:
                r += 1
                if r > r0 + nx + ny + nz:
                    break
        # Cells the ball of radius sqrt(best) overlaps, outside the cube already searched.
        rad = np.sqrt(best)
        bx0 = max(int(np.floor((px - rad - origin[0]) * inv)), 0)
        bx1 = min(int(np.floor((px + rad - origin[0]) * inv)), nx - 1)
        by0 = max(int(np.floor((py - rad - origin[1]) * inv)), 0)
        by1 = min(int(np.floor((py + rad - origin[1]) * inv)), ny - 1)
        bz0 = max(int(np.floor((pz - rad - origin[2]) * inv)), 0)
        bz1 = min(int(np.floor((pz + rad - origin[2]) * inv)), nz - 1)
        for x in range(bx0, bx1 + 1):
            for y in range(by0, by1 + 1):
                for z in range(bz0, bz1 + 1):
                    if abs(x - cx) <= r and abs(y - cy) <= r and abs(z - cz) <= r:
                        continue
                    best, arg = _visit_cell(px, py, pz, tris, boxes, indptr, items, (x * ny + y) * nz + z, best, arg)
        out_d[i] = best
        out_t[i] = arg
    return out_d, out_t


grid_nearest_serial, grid_nearest_parallel = jit_serial_and_parallel(_grid_nearest)
