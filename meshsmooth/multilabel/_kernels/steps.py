"""Compiled smoothing steps of the multi-label surface (Taubin, tangential relaxation, curvature
fairing) and per-vertex normals and centroids, with NumPy twins.

Each public kernel has a NumPy twin that gives the same numbers to rounding, or returns None
without numba (the caller then runs its own NumPy version). Inputs are float64 / int64 arrays;
nothing is modified in place except the outputs the kernels allocate.
"""

from __future__ import annotations

import numpy as np

from meshsmooth.core.compiled import JIT_OPTIONS
from meshsmooth.core.kernels import unsigned_csr
from meshsmooth.metrics.curvature import compute_curvature
from meshsmooth.metrics.quality import DEGENERATE_RTOL, compute_face_geometry
from meshsmooth.multilabel._kernels._shared import HAVE_NUMBA
from meshsmooth.multilabel._kernels._shared import compiled as _compiled

__all__ = ["normals_and_centroids", "fair_steps", "relax_steps", "taubin_steps"]


def _vertex_sums(faces, w, n):
    """(n, k): per vertex, the sum of the (m, k) values ``w`` of its faces (face order)."""
    at = faces.ravel()
    return np.stack([np.bincount(at, weights=np.repeat(w[:, k], 3), minlength=n) for k in range(w.shape[1])], axis=1)


def _normals_and_centroids_numpy(v, faces):
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    fn = np.cross(b - a, c - a)
    area = 0.5 * np.sqrt(fn[:, 0] * fn[:, 0] + fn[:, 1] * fn[:, 1] + fn[:, 2] * fn[:, 2])
    n = len(v)
    return (
        _vertex_sums(faces, fn, n),
        _vertex_sums(faces, area[:, None] * ((a + b + c) / 3.0), n),
        _vertex_sums(faces, area[:, None], n)[:, 0],
    )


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
        gsum = (
            np.bincount(f0, cot[:, 1] + cot[:, 2], n)
            + np.bincount(f1, cot[:, 2] + cot[:, 0], n)
            + np.bincount(f2, cot[:, 0] + cot[:, 1], n)
        )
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
    import numba

    from meshsmooth.metrics.kernels import curvature_sums as _curvature_sums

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

    @numba.njit(**JIT_OPTIONS)
    def _fair_steps_numba(x, faces, indptr, indices, interface, movable, passes, beta, cap, rtol):  # pragma: no cover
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

    @numba.njit(**JIT_OPTIONS)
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

    @numba.njit(**JIT_OPTIONS)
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

    @numba.njit(**JIT_OPTIONS)
    def _taubin_steps_numba(
        x, indptr, indices, data, lam, mu, iterations, anchor, to_voxels, to_world, half
    ):  # pragma: no cover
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
                            yf[b + U(a)] = anchor[ii, a] + (
                                to_world[a, 0] * v0 + to_world[a, 1] * v1 + to_world[a, 2] * v2
                            )
            x, y = y, x
            xf, yf = yf, xf
        return x


def normals_and_centroids(v, faces, *, backend="auto"):
    """Per vertex, over its faces: the sum of the cross products (n, 3), of the face
    areas times the face centroids (n, 3), and of the face areas (n,)."""
    if backend == "numba" or (backend == "auto" and _compiled()):
        return _normals_and_centroids_numba(np.ascontiguousarray(v, np.float64), np.ascontiguousarray(faces, np.int64))
    return _normals_and_centroids_numpy(v, faces)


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
        return _fair_steps_numba(
            x, faces, indptr, indices, interface, movable, int(passes), float(beta), float(cap), DEGENERATE_RTOL
        )
    return _fair_steps_numpy(x, faces, indptr, indices, interface, movable, int(passes), float(beta), float(cap))


def relax_steps(x, indptr, indices, data, faces, kinds, ends, iterations, step):
    """Tangential relaxation steps (compiled), or None without numba.

    The same steps as ``meshsmooth.multilabel.steps._relax_tangentially``'s NumPy loop: per
    step, at interface vertices (``kinds`` 0) the displacement toward the
    area-weighted mean of the centroids of the vertex's ``faces``, projected on the
    tangent plane of their area-weighted normal; at curve vertices (1 with two
    ends) the umbrella displacement ``L x`` (CSR ``indptr, indices, data``) projected
    on the chord of the curve neighbours ``ends``; every vertex moves ``step`` of
    it from the positions of the step before.
    """
    if not _compiled():
        return None

    return _relax_steps_numba(
        np.ascontiguousarray(x, np.float64),
        *unsigned_csr(indptr, indices),
        np.ascontiguousarray(data, np.float64),
        np.ascontiguousarray(faces, np.int64),
        np.ascontiguousarray(kinds, np.int8),
        np.ascontiguousarray(ends, np.int64),
        int(iterations),
        float(step),
    )


def taubin_steps(x, indptr, indices, data, lam, mu, iterations, *, anchor=None, to_voxels=None, half=0.0):
    """``iterations`` Taubin iterations ``x += lam * (L x); x += mu * (L x)`` (compiled),
    or None without numba.

    ``L`` is the CSR operator ``indptr, indices, data``; the same numbers as the
    scipy products (row sums in column order). With ``half`` > 0, after every step
    each vertex whose displacement from ``anchor`` (n, 3), in voxel units (times
    ``to_voxels``, (3, 3)), leaves the box of half-width ``half`` is put on the box
    (:func:`meshsmooth.multilabel.steps._taubin_steps`).
    """
    if not _compiled():
        return None

    held = half > 0
    m = np.ascontiguousarray(to_voxels if held else np.eye(3), np.float64)
    return _taubin_steps_numba(
        np.ascontiguousarray(x, np.float64),
        *unsigned_csr(indptr, indices),
        np.ascontiguousarray(data, np.float64),
        float(lam),
        float(mu),
        int(iterations),
        np.ascontiguousarray(anchor if held else np.zeros((1, 3)), np.float64),
        m,
        np.ascontiguousarray(np.linalg.inv(m)),
        float(half) if held else 0.0,
    )
