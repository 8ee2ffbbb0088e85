"""Compiled marching cubes of a boolean mask at level 0.5, equal to scikit-image's.

On a 0/1 volume every cube's triangles depend only on its eight corners:
Lewiner's face and interior tests read nothing else, and every vertex is the
midpoint of its cube edge, or the cube's centre where the interior test adds one.
So the triangulation of each of the 256 corner patterns is read once from
scikit-image itself (``marching_cubes`` on that single 2 x 2 x 2 cube, with the
settings :func:`meshsmooth.surface.extract.mask_surface_ijk` uses), and a compiled pass
applies it to every cube of the mask. The triangles are scikit-image's, the same
multiset with the same windings (tested on random masks and the BraTS labels);
only the order of vertices and faces differs. The kernel releases the GIL.

Imported only where numba is in use (see :func:`meshsmooth.core.compiled.numba_selected`).
"""

from __future__ import annotations

import functools

import numba
import numpy as np

from meshsmooth.core.numba_cache import install as _guard_cache_saves

_guard_cache_saves()

#: Cube corner k sits at offset ((k >> 0) & 1, (k >> 1) & 1, (k >> 2) & 1) (axes 0, 1, 2).
_CORNERS = np.array([[(k >> 0) & 1, (k >> 1) & 1, (k >> 2) & 1] for k in range(8)], np.int64)


def _edge_table():
    rows = []
    for a in range(3):
        u, w = (d for d in range(3) if d != a)
        for o in range(4):
            base = [0, 0, 0]
            base[u], base[w] = o & 1, (o >> 1) & 1
            rows.append([a, *base])
    return np.array(rows, np.int64)


#: Cube edge e (0-11): along axis ``_EDGES[e, 0]`` from corner offset ``_EDGES[e, 1:]``;
#: code 12 is the cube's centre.
_EDGES = _edge_table()
_CENTRE = 12
_MAX_TRIANGLES = 12
#: Largest mask (voxels) meshed here: the kernel keeps a vertex number per cube edge
#: (12 bytes a voxel, 240 MiB at this size); larger masks go to scikit-image, which
#: keeps two slices.
MAX_VOXELS = 20_000_000


@functools.lru_cache(maxsize=1)
def case_table():
    """``(triangles, counts, centred)``: for each corner pattern (bit k = corner k
    inside), its triangles as cube-edge codes ``(256, 12, 3) int8``, their number
    ``(256,)`` and whether any uses the cube's centre ``(256,) bool``, read from
    scikit-image's ``marching_cubes`` on that one cube."""
    from skimage.measure import marching_cubes

    tris = np.full((256, _MAX_TRIANGLES, 3), -1, np.int8)
    counts = np.zeros(256, np.int64)
    for case in range(1, 255):
        cube = np.zeros((2, 2, 2), np.float32)
        for k in range(8):
            if (case >> k) & 1:
                cube[tuple(_CORNERS[k])] = 1.0
        verts, faces, _, _ = marching_cubes(cube, level=0.5, gradient_direction="ascent", allow_degenerate=True)
        codes = np.empty(len(verts), np.int8)
        for v, p in enumerate(verts):
            half = np.flatnonzero(np.abs(p - 0.5) < 1e-6)
            if len(half) == 3:
                codes[v] = _CENTRE
                continue
            if len(half) != 1 or not np.all(np.isin(np.round(p), (0.0, 1.0))):
                raise RuntimeError(
                    f"marching cubes put a vertex of case {case} at {p}, neither an edge midpoint nor the cube centre"
                )
            a = int(half[0])
            base = np.round(p).astype(np.int64)
            base[a] = 0
            codes[v] = int(np.flatnonzero((_EDGES[:, 0] == a) & np.all(_EDGES[:, 1:] == base, axis=1))[0])
        if len(faces) > _MAX_TRIANGLES:
            raise RuntimeError(f"case {case} has {len(faces)} triangles, more than {_MAX_TRIANGLES}")
        tris[case, : len(faces)] = codes[faces]
        counts[case] = len(faces)
    return tris, counts, np.any(tris == _CENTRE, axis=(1, 2))


@numba.njit(cache=True, nogil=True)
def _marching_cubes(mask, tris, counts, centred, edges):
    nx, ny, nz = mask.shape
    # One vertex per cube edge whose two ends differ, numbered in scan order.
    ids = np.full((3, nx, ny, nz), -1, np.int32)
    nv = 0
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                v = mask[i, j, k]
                if i + 1 < nx and mask[i + 1, j, k] != v:
                    ids[0, i, j, k] = nv
                    nv += 1
                if j + 1 < ny and mask[i, j + 1, k] != v:
                    ids[1, i, j, k] = nv
                    nv += 1
                if k + 1 < nz and mask[i, j, k + 1] != v:
                    ids[2, i, j, k] = nv
                    nv += 1
    cases = np.zeros((max(nx - 1, 0), max(ny - 1, 0), max(nz - 1, 0)), np.uint8)
    nt = 0
    nc = 0
    for i in range(nx - 1):
        for j in range(ny - 1):
            for k in range(nz - 1):
                c = 0
                for q in range(8):
                    if mask[i + (q & 1), j + ((q >> 1) & 1), k + ((q >> 2) & 1)]:
                        c |= 1 << q
                cases[i, j, k] = c
                nt += counts[c]
                nc += centred[c]
    verts = np.empty((nv + nc, 3))
    for a in range(3):
        for i in range(nx):
            for j in range(ny):
                for k in range(nz):
                    e = ids[a, i, j, k]
                    if e >= 0:
                        verts[e, 0] = i + (0.5 if a == 0 else 0.0)
                        verts[e, 1] = j + (0.5 if a == 1 else 0.0)
                        verts[e, 2] = k + (0.5 if a == 2 else 0.0)
    faces = np.empty((nt, 3), np.int64)
    f = 0
    centre = nv
    for i in range(nx - 1):
        for j in range(ny - 1):
            for k in range(nz - 1):
                c = cases[i, j, k]
                n = counts[c]
                if n == 0:
                    continue
                used_centre = False
                for t in range(n):
                    for s in range(3):
                        code = tris[c, t, s]
                        if code == _CENTRE:
                            if not used_centre:
                                verts[centre, 0] = i + 0.5
                                verts[centre, 1] = j + 0.5
                                verts[centre, 2] = k + 0.5
                                used_centre = True
                                centre += 1
                            faces[f, s] = centre - 1
                        else:
                            faces[f, s] = ids[
                                edges[code, 0], i + edges[code, 1], j + edges[code, 2], k + edges[code, 3]
                            ]
                    f += 1
    return verts, faces


def marching_cubes_mask(mask: np.ndarray):
    """Marching cubes of a boolean mask at level 0.5, in voxel indices.

    The triangles of ``skimage.measure.marching_cubes(mask.astype(float32), 0.5,
    gradient_direction="ascent", allow_degenerate=True)``, in another order.

    Returns
    -------
    vertices : (n, 3) float64
        Voxel-index coordinates (edge midpoints and cube centres).
    faces : (m, 3) int64
    """
    tris, counts, centred = case_table()
    m = np.ascontiguousarray(mask, dtype=np.bool_).view(np.uint8)
    return _marching_cubes(m, tris, counts, centred, _EDGES)
