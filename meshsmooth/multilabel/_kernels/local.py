"""Compiled loops of the local repairs' indexes (faces at each vertex, a dense grid over face
boxes), with NumPy twins.

Each public kernel has a NumPy twin that gives the same arrays, or returns None without numba
(the caller then runs its own NumPy version). Inputs are float64 / int64 arrays; nothing is
modified in place except the outputs the kernels allocate.
"""

from __future__ import annotations

import numpy as np

from meshsmooth.core.compiled import JIT_OPTIONS
from meshsmooth.multilabel._kernels._shared import HAVE_NUMBA
from meshsmooth.multilabel._kernels._shared import compiled as _compiled

__all__ = ["face_incidence", "box_cells", "grid_of_faces", "cells_of_boxes"]


def _face_incidence_numpy(faces, n):
    flat = faces.ravel()
    ptr = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(flat, minlength=n), out=ptr[1:])
    return ptr, np.argsort(flat, kind="stable") // 3


def box_cells(lo, hi, origin, h, dims):
    """The lowest and highest cell (k, 3) int64 of each box ``lo, hi`` (k, 3) in a dense grid
    of cell size ``h`` from ``origin`` with ``dims`` cells per axis, clamped to the grid (a
    box beyond it takes the edge cells: two boxes that overlap still share a cell)."""
    inv = 1.0 / h
    top = np.asarray(dims, np.int64) - 1
    a = np.clip(np.floor((lo - origin) * inv), 0, top).astype(np.int64)
    b = np.clip(np.floor((hi - origin) * inv), 0, top).astype(np.int64)
    return a, b


def _expand_numpy(a, b, dims):
    """``(box, cell)`` for every cell of every box's cell range ``a..b``, boxes in order."""
    span = b - a + 1
    cnt = span.prod(axis=1)
    rep = np.repeat(np.arange(len(a)), cnt)
    local = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    sz = span[rep, 2]
    sy = span[rep, 1]
    k = a[rep, 2] + local % sz
    j = a[rep, 1] + (local // sz) % sy
    i = a[rep, 0] + local // (sz * sy)
    return rep, (i * dims[1] + j) * dims[2] + k


def _grid_numpy(y, faces, origin, h, dims, max_cells):
    p, q, r = y[faces[:, 0]], y[faces[:, 1]], y[faces[:, 2]]
    a, b = box_cells(np.minimum(np.minimum(p, q), r), np.maximum(np.maximum(p, q), r), origin, h, dims)
    big = (b - a + 1).prod(axis=1) > max_cells
    listed = np.flatnonzero(~big)
    ncell = int(np.prod(dims))
    box, cell = _expand_numpy(a[listed], b[listed], dims)
    order = np.argsort(cell, kind="stable")
    indptr = np.zeros(ncell + 1, np.int64)
    np.cumsum(np.bincount(cell, minlength=ncell), out=indptr[1:])
    return indptr, listed[box[order]], np.flatnonzero(big)


if HAVE_NUMBA:
    import numba

    @numba.njit(**JIT_OPTIONS)
    def _face_incidence_numba(faces, n):  # pragma: no cover
        m = faces.shape[0]
        ptr = np.zeros(n + 1, np.int64)
        for f in range(m):
            for c in range(3):
                ptr[faces[f, c] + 1] += 1
        for v in range(n):
            ptr[v + 1] += ptr[v]
        fill = ptr[:-1].copy()
        out = np.empty(3 * m, np.int64)
        for f in range(m):
            for c in range(3):
                v = faces[f, c]
                out[fill[v]] = f
                fill[v] += 1
        return ptr, out

    @numba.njit(**JIT_OPTIONS)
    def _grid_numba(y, faces, origin, h, dims, max_cells):  # pragma: no cover
        m = faces.shape[0]
        ny, nz = dims[1], dims[2]
        ncell = dims[0] * ny * nz
        inv = 1.0 / h
        a = np.empty((m, 3), np.int64)
        b = np.empty((m, 3), np.int64)
        big = np.zeros(m, np.bool_)
        indptr = np.zeros(ncell + 1, np.int64)
        n_big = 0
        for t in range(m):
            cnt = 1
            for d in range(3):
                u, v, w = y[faces[t, 0], d], y[faces[t, 1], d], y[faces[t, 2], d]
                lo = min(min(u, v), w)
                hi = max(max(u, v), w)
                # As box_cells: floor, then clamped to the grid.
                la = min(max(np.floor((lo - origin[d]) * inv), 0.0), dims[d] - 1.0)
                lb = min(max(np.floor((hi - origin[d]) * inv), 0.0), dims[d] - 1.0)
                a[t, d] = np.int64(la)
                b[t, d] = np.int64(lb)
                cnt *= b[t, d] - a[t, d] + 1
            if cnt > max_cells:
                big[t] = True
                n_big += 1
                continue
            for i in range(a[t, 0], b[t, 0] + 1):
                for j in range(a[t, 1], b[t, 1] + 1):
                    row = (i * ny + j) * nz + 1
                    for k in range(a[t, 2], b[t, 2] + 1):
                        indptr[row + k] += 1
        for c in range(ncell):
            indptr[c + 1] += indptr[c]
        fill = indptr[:-1].copy()
        items = np.empty(indptr[ncell], np.int64)
        bigs = np.empty(n_big, np.int64)
        q = 0
        for t in range(m):
            if big[t]:
                bigs[q] = t
                q += 1
                continue
            for i in range(a[t, 0], b[t, 0] + 1):
                for j in range(a[t, 1], b[t, 1] + 1):
                    row = (i * ny + j) * nz
                    for k in range(a[t, 2], b[t, 2] + 1):
                        items[fill[row + k]] = t
                        fill[row + k] += 1
        return indptr, items, bigs


def face_incidence(faces, n, *, backend="auto"):
    """The faces at each vertex as CSR: ``(ptr (n + 1,), face (3 m,))``, each vertex's faces
    in increasing order (a face listed once per corner at the vertex)."""
    faces = np.ascontiguousarray(faces, np.int64)
    if backend == "numba" or (backend == "auto" and _compiled()):
        return _face_incidence_numba(faces, int(n))
    return _face_incidence_numpy(faces, int(n))


def grid_of_faces(y, faces, origin, h, dims, max_cells, *, backend="auto"):
    """Every face's bounding box at positions ``y`` listed in each cell it overlaps (its range
    from :func:`box_cells`) of a dense grid of ``dims`` cells of size ``h`` from ``origin``:
    ``(indptr (cells + 1,), items, big)``, faces in increasing order within a cell, cells
    numbered ``(i * dims[1] + j) * dims[2] + k``; faces spanning more than ``max_cells``
    cells are not listed but returned in ``big``."""
    y = np.ascontiguousarray(y, np.float64)
    faces = np.ascontiguousarray(faces, np.int64)
    origin = np.ascontiguousarray(origin, np.float64)
    dims = np.ascontiguousarray(dims, np.int64)
    if backend == "numba" or (backend == "auto" and _compiled()):
        return _grid_numba(y, faces, origin, float(h), dims, int(max_cells))
    return _grid_numpy(y, faces, origin, float(h), dims, int(max_cells))


def cells_of_boxes(a, b, dims):
    """``(box, cell)`` for every cell of every box's cell range ``a..b`` (k, 3), boxes in order
    (NumPy: the boxes a query looks up are few)."""
    return _expand_numpy(np.asarray(a, np.int64), np.asarray(b, np.int64), np.asarray(dims, np.int64))
