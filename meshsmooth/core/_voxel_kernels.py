"""Compiled (numba) kernels behind the voxel statistics of :mod:`meshsmooth.core.volume`
and :mod:`meshsmooth.core.labels`: label counts, per-label bounding boxes and connected
components, each in one pass over the label map.

Imported lazily, only where numba is in use; the public modules keep a NumPy /
scipy twin of each that gives the same result (tests compare them).
"""

from __future__ import annotations

import numba
import numpy as np

from meshsmooth.core.numba_cache import install as _guard_cache_saves

_guard_cache_saves()

_JIT = dict(cache=True, nogil=True)


@numba.njit(**_JIT)
def label_stats(flat, words, per_word, n_values, d0, d1):
    """Voxel count and bounding box of every label value of a label map, one pass.

    ``flat`` is the map's (uint8 or uint16) voxels in memory order, ``words`` the
    uint64 view of its first ``len(words) * per_word`` entries (background words
    are skipped eight or four voxels at a time); ``d0``, ``d1`` are the lengths
    of the fastest and second-fastest memory axes. Returns ``counts (n_values,)``
    (entry 0 unset: the caller derives it) and ``lo``, ``hi`` ``(n_values, 3)``,
    first and last + 1 index along the memory axes (fastest first); ``hi`` is 0
    for values that do not occur.
    """
    counts = np.zeros(n_values, np.int64)
    lo = np.full((n_values, 3), np.iinfo(np.int64).max, np.int64)
    hi = np.zeros((n_values, 3), np.int64)
    plane = d0 * d1
    n = flat.shape[0]
    nw = words.shape[0]
    w = 0
    while w <= nw:
        while w < nw and words[w] == 0:
            w += 1
        if w < nw:
            start, stop = w * per_word, (w + 1) * per_word
        else:  # the tail that does not fill a word
            start, stop = nw * per_word, n
        # Memory-axis position of the word's first voxel; the next ones step along axis 0.
        c = start // plane
        r = start - c * plane
        b = r // d0
        a = r - b * d0
        for idx in range(start, stop):
            v = flat[idx]
            if v != 0:
                counts[v] += 1
                if a < lo[v, 0]:
                    lo[v, 0] = a
                if a >= hi[v, 0]:
                    hi[v, 0] = a + 1
                if b < lo[v, 1]:
                    lo[v, 1] = b
                if b >= hi[v, 1]:
                    hi[v, 1] = b + 1
                if c < lo[v, 2]:
                    lo[v, 2] = c
                if c >= hi[v, 2]:
                    hi[v, 2] = c + 1
            a += 1
            if a == d0:
                a = 0
                b += 1
                if b == d1:
                    b = 0
                    c += 1
        w += 1
    return counts, lo, hi


@numba.njit(inline="always", **_JIT)
def _find(parent, i):
    root = i
    while parent[root] != root:
        root = parent[root]
    while parent[i] != root:  # path compression
        nxt = parent[i]
        parent[i] = root
        i = nxt
    return root


@numba.njit(inline="always", **_JIT)
def _back_neighbour(offset, i, j, k, ny, nz):
    """C-order index of voxel ``(i, j, k) + offset`` (an earlier one), or -1 outside the map."""
    a, b, c = i + offset[0], j + offset[1], k + offset[2]
    if a < 0 or b < 0 or c < 0 or b >= ny or c >= nz:
        return -1
    return (a * ny + b) * nz + c


@numba.njit(**_JIT)
def label_components(lab, offsets, parent):
    """Connected components of every label of a C-ordered 3D label map.

    ``offsets`` (m, 3): the neighbours looked back at, the earlier half (in C
    order) of the connectivity's neighbourhood. Two voxels of one label that are
    neighbours join one component; neighbours of two different non-zero labels
    give a contact between their components. ``parent``: work space, one
    (int32, or int64 for 2**31 voxels or more) entry per voxel.

    Returns ``component_label (c,)`` (the label of each component) and
    ``contacts (p, 2)``: pairs of components of different labels that touch
    (smaller id first; a pair may repeat).
    """
    nx, ny, nz = lab.shape
    flat = lab.ravel()
    parent[:] = -1
    m = 0
    touch = np.empty(128, np.int64)  # voxel pairs of two different labels, flat
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                v = lab[i, j, k]
                if v == 0:
                    continue
                idx = (i * ny + j) * nz + k
                parent[idx] = idx
                for o in range(offsets.shape[0]):
                    nidx = _back_neighbour(offsets[o], i, j, k, ny, nz)
                    if nidx < 0:
                        continue
                    u = flat[nidx]
                    if u == v:
                        ra = _find(parent, idx)
                        rb = _find(parent, nidx)
                        if ra != rb:  # the smaller index becomes the root
                            if ra < rb:
                                parent[rb] = ra
                            else:
                                parent[ra] = rb
                    elif u != 0:
                        if 2 * m == touch.shape[0]:
                            # Doubled by concatenation: a 2-D copy here costs numba ~3 s to compile.
                            touch = np.concatenate((touch, touch))
                        touch[2 * m] = idx
                        touch[2 * m + 1] = nidx
                        m += 1
    # Number the components in voxel order, in place: every entry points to a smaller
    # index (a root is the least of its set), which is numbered already; component
    # n is stored as -2 - n (-1 stays background).
    comp_label = np.empty(lab.size, flat.dtype)
    n_comp = 0
    for idx in range(lab.size):
        p = parent[idx]
        if p == -1:
            continue
        if p == idx:
            parent[idx] = -2 - n_comp
            comp_label[n_comp] = flat[idx]
            n_comp += 1
        else:
            parent[idx] = parent[p]
    pairs = np.empty((m, 2), np.int64)
    for q in range(m):
        ca, cb = -2 - parent[touch[2 * q]], -2 - parent[touch[2 * q + 1]]
        pairs[q, 0] = min(ca, cb)
        pairs[q, 1] = max(ca, cb)
    return comp_label[:n_comp].copy(), pairs


@numba.njit(**_JIT)
def count_joined(component_label, contacts, member):
    """Components of the union of the labels with ``member[label]`` true: the
    label components in it, joined where they touch (``contacts``)."""
    n = component_label.shape[0]
    parent = np.arange(n)
    count = 0
    for c in range(n):
        if member[component_label[c]]:
            count += 1
    for p in range(contacts.shape[0]):
        a, b = contacts[p, 0], contacts[p, 1]
        if not (member[component_label[a]] and member[component_label[b]]):
            continue
        ra = _find(parent, a)
        rb = _find(parent, b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
            count -= 1
    return count
