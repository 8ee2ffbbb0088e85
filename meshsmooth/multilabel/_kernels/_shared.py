"""Small compiled helpers the multi-label kernels share: sorted-key search, union-find, corner incidence.

Each public kernel has a NumPy twin that gives the same numbers to rounding, or returns None
without numba (the caller then runs its own NumPy version). Inputs are float64 / int64 arrays;
nothing is modified in place except the outputs the kernels allocate.
"""

from __future__ import annotations

from meshsmooth.core.compiled import JIT_OPTIONS, numba_disabled_by_env

try:
    import numba

    from meshsmooth.core.numba_cache import install as _guard_cache_saves

    _guard_cache_saves()
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - numba is a declared dependency
    HAVE_NUMBA = False

__all__ = [
    "HAVE_NUMBA",
    "compiled",
    "corner_incidence",
    "find_root",
    "has_key",
    "lower_bound",
    "sort_unique",
    "union_roots",
]


def compiled() -> bool:
    """Whether the compiled loops run: numba imports and ``MESHSMOOTH_NO_NUMBA`` is not
    set (the switch every other kernel of the package follows)."""
    return HAVE_NUMBA and not numba_disabled_by_env()


if HAVE_NUMBA:
    from meshsmooth.core.mesh_kernels import corners_by_vertex

    @numba.njit(**JIT_OPTIONS)
    def corner_incidence(faces, n):  # pragma: no cover
        """Corners of every vertex as CSR: ``indptr``, and per slot the face and the
        corner (0-2) within it, faces in increasing order within a vertex."""
        indptr, cid, _, _ = corners_by_vertex(faces, n)
        inc_f = cid // 3
        return indptr, inc_f, cid - 3 * inc_f

    @numba.njit(inline="always")
    def lower_bound(keys, lo, hi, key):  # pragma: no cover
        # The first position in the sorted keys[lo:hi] whose key is not below ``key``.
        while lo < hi:
            mid = (lo + hi) // 2
            if keys[mid] < key:
                lo = mid + 1
            else:
                hi = mid
        return lo

    @numba.njit(inline="always")
    def has_key(keys, key):  # pragma: no cover
        # Whether the sorted array ``keys`` holds ``key`` (binary search).
        lo = lower_bound(keys, 0, keys.shape[0], key)
        return lo < keys.shape[0] and keys[lo] == key

    @numba.njit(inline="always")
    def sort_unique(a, s, e):  # pragma: no cover
        # Sort a[s:e] in place (insertion sort: short segments), drop repeats to its front;
        # returns the end of the distinct values.
        for p in range(s + 1, e):
            v = a[p]
            q = p - 1
            while q >= s and a[q] > v:
                a[q + 1] = a[q]
                q -= 1
            a[q + 1] = v
        w = s
        for p in range(s, e):
            if p == s or a[p] != a[w - 1]:
                a[w] = a[p]
                w += 1
        return w

    @numba.njit(inline="always")
    def find_root(parent, a):  # pragma: no cover
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    @numba.njit(inline="always")
    def union_roots(parent, a, b):  # pragma: no cover
        """Join the sets of ``a`` and ``b`` under the smaller root."""
        ra = find_root(parent, a)
        rb = find_root(parent, b)
        if ra < rb:
            parent[rb] = ra
        elif rb < ra:
            parent[ra] = rb
