"""Compiled (numba) kernels behind :func:`meshsmooth.core.mesh.topology_report`.

Imported only where numba is in use; :mod:`meshsmooth.core.mesh` holds the NumPy
twin that gives the same counts (tests compare them).
"""

from __future__ import annotations

import numba
import numpy as np

from meshsmooth.core.compiled import JIT_OPTIONS, install_cache_guard

install_cache_guard()

_JIT = JIT_OPTIONS


@numba.njit(**_JIT)
def corners_by_vertex(f, n):
    """Corners of every vertex as CSR: ``indptr`` (n + 1,), and per slot the corner
    id ``3 t + k`` (ascending within a vertex), its next and its previous vertex."""
    m = f.shape[0]
    indptr = np.zeros(n + 1, np.int64)
    for t in range(m):
        for k in range(3):
            indptr[f[t, k] + 1] += 1
    for i in range(n):
        indptr[i + 1] += indptr[i]
    fill = indptr[:-1].copy()
    cid = np.empty(3 * m, np.int64)
    nxt = np.empty(3 * m, np.int64)
    prv = np.empty(3 * m, np.int64)
    for t in range(m):
        for k in range(3):
            a = f[t, k]
            p = fill[a]
            cid[p] = 3 * t + k
            nxt[p] = f[t, (k + 1) % 3]
            prv[p] = f[t, (k + 2) % 3]
            fill[a] = p + 1
    return indptr, cid, nxt, prv


@numba.njit(**_JIT)
def topology_counts(f, n):
    """Edge statistics of faces without a repeated vertex, from each vertex's corners:
    edges with one face, edges with more than two, whether every directed edge is
    used once at most, vertices used, and the number of undirected edges.

    At vertex ``i`` each first corner with next vertex ``j`` stands for edge ``i-j``:
    ``forward`` corners hold ``i -> j``, ``backward`` corners (previous vertex ``j``)
    hold ``j -> i``. The edge is counted there if ``i < j`` or no face holds
    ``j -> i`` (else it is counted at ``j``), with ``forward + backward`` faces."""
    indptr, cid, nxt, prv = corners_by_vertex(f, n)
    boundary = 0
    nonmanifold = 0
    oriented = True
    used = 0
    n_edges = 0
    for i in range(n):
        s, e = indptr[i], indptr[i + 1]
        if e > s:
            used += 1
        for a in range(s, e):
            j = nxt[a]
            forward = 0
            backward = 0
            first = True
            for b in range(s, e):
                if nxt[b] == j:
                    forward += 1
                    if b < a:
                        first = False
                if prv[b] == j:
                    backward += 1
            if not first:
                continue
            if forward > 1 or backward > 1:
                oriented = False
            if i < j or backward == 0:
                n_edges += 1
                count = forward + backward
                if count == 1:
                    boundary += 1
                elif count > 2:
                    nonmanifold += 1
    return boundary, nonmanifold, oriented, used, n_edges
