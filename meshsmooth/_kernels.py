"""Compiled (numba) kernels for the smoothing hot paths, with a scipy/numpy fallback.

Two things dominate the cost of smoothing a surface: building the vertex
adjacency (CSR) from the face list, and the CSR products inside the
iterations. Both are written here twice: as numba kernels (parallel over
vertex rows, float64, no fast-math) and as plain numpy/scipy code that gives the
same numbers. The callers in :mod:`meshsmooth.operators` and
:mod:`meshsmooth.smoothing` never import numba themselves.

Numba is imported lazily, on the first call that needs a kernel, so
``import meshsmooth`` stays light. Kernels are compiled once and cached on
disk by numba (``cache=True``: in the package's ``__pycache__``, or numba's
user cache folder where that is not writable; set ``NUMBA_CACHE_DIR`` to move
it). The cache holds only compiled code of these functions, never data; it
turns a 9-13 s first call per process (CLI runs, batch workers) into ~0.1 s. Setting the environment variable ``MESHSMOOTH_NO_NUMBA=1`` forces the
fallback; so does a numba that is missing or fails to import or compile.
Each kernel exists in a serial and a parallel (``prange`` over rows) build;
:func:`thread_count` picks one per call (``MESHSMOOTH_THREADS`` overrides).

All arrays are row-major: ``vertices (n, 3) float64``, ``indptr (n + 1,) int64``,
``indices (nnz,) int32`` (neighbour ids of each row, sorted, unique).
"""

from __future__ import annotations

import os
import warnings

import numpy as np

__all__ = [
    "numba_enabled",
    "thread_count",
    "build_adjacency",
    "run_laplacian_steps",
    "average_neighbours",
]

_KERNELS = None  # None: not tried yet; False: unavailable; else a namespace of jitted functions


def _env_disables_numba() -> bool:
    return os.environ.get("MESHSMOOTH_NO_NUMBA", "").strip().lower() not in ("", "0", "false", "no")


def _compile():
    """Define the jitted kernels (compilation itself happens on first call)."""
    import numba
    from numba import njit, prange

    jit_serial = njit(parallel=False, cache=True, fastmath=False, nogil=True)

    @jit_serial
    def count_and_fill(faces, n):
        # Directed half-edges, both ways, bucketed by their first vertex (counting sort).
        m = faces.shape[0]
        counts = np.zeros(n + 1, np.int64)
        for f in range(m):
            for k in range(3):
                a = faces[f, k]
                b = faces[f, (k + 1) % 3]
                if a != b:
                    counts[a + 1] += 1
                    counts[b + 1] += 1
        for i in range(n):
            counts[i + 1] += counts[i]
        fill = counts[:-1].copy()
        raw = np.empty(counts[n], np.int32)
        for f in range(m):
            for k in range(3):
                a = faces[f, k]
                b = faces[f, (k + 1) % 3]
                if a != b:
                    raw[fill[a]] = b
                    fill[a] += 1
                    raw[fill[b]] = a
                    fill[b] += 1
        return counts, raw

    def make(parallel):
        jit = njit(parallel=parallel, cache=True, fastmath=False, nogil=True)
        @jit
        def dedupe_rows(counts, raw, n):
            # Sort each row (rows are short: insertion sort), collapse duplicates in place,
            # and keep how many faces used each edge (saturating at 255).
            uniq = np.zeros(n + 1, np.int64)
            mult = np.zeros(raw.shape[0], np.uint8)
            for i in prange(n):
                s = counts[i]
                e = counts[i + 1]
                for p in range(s + 1, e):
                    v = raw[p]
                    q = p - 1
                    while q >= s and raw[q] > v:
                        raw[q + 1] = raw[q]
                        q -= 1
                    raw[q + 1] = v
                w = s
                p = s
                while p < e:
                    v = raw[p]
                    c = 0
                    while p < e and raw[p] == v:
                        c += 1
                        p += 1
                    raw[w] = v
                    mult[w] = c if c < 255 else 255
                    w += 1
                uniq[i + 1] = w - s
            return uniq, mult

        @jit
        def compact(counts, raw, mult, indptr, n):
            nnz = indptr[n]
            indices = np.empty(nnz, np.int32)
            outmult = np.empty(nnz, np.uint8)
            for i in prange(n):
                s = counts[i]
                d = indptr[i]
                for p in range(indptr[i + 1] - indptr[i]):
                    indices[d + p] = raw[s + p]
                    outmult[d + p] = mult[s + p]
            return indices, outmult

        @jit
        def laplacian_step(x, out, indptr, indices, weights, scale, factor, weighted):
            # out_i = x_i + factor * scale_i * (sum_j w_ij x_j - x_i), weights row-normalised.
            n = x.shape[0]
            for i in prange(n):
                s = indptr[i]
                e = indptr[i + 1]
                a = scale[i] * factor
                if e == s or a == 0.0:
                    out[i, 0] = x[i, 0]
                    out[i, 1] = x[i, 1]
                    out[i, 2] = x[i, 2]
                    continue
                ax = 0.0
                ay = 0.0
                az = 0.0
                if weighted:
                    for p in range(s, e):
                        j = indices[p]
                        w = weights[p]
                        ax += w * x[j, 0]
                        ay += w * x[j, 1]
                        az += w * x[j, 2]
                else:
                    for p in range(s, e):
                        j = indices[p]
                        ax += x[j, 0]
                        ay += x[j, 1]
                        az += x[j, 2]
                    inv = 1.0 / (e - s)
                    ax *= inv
                    ay *= inv
                    az *= inv
                out[i, 0] = x[i, 0] + a * (ax - x[i, 0])
                out[i, 1] = x[i, 1] + a * (ay - x[i, 1])
                out[i, 2] = x[i, 2] + a * (az - x[i, 2])

        @jit_serial
        def run_steps(x0, indptr, indices, weights, scale, factors, weighted):
            a = x0.copy()
            b = np.empty_like(x0)
            for k in range(factors.shape[0]):
                laplacian_step(a, b, indptr, indices, weights, scale, factors[k], weighted)
                a, b = b, a
            return a

        @jit
        def average(x, out, indptr, indices, weights, weighted):
            # out_i = sum_j w_ij x_j (row-normalised); rows without neighbours keep x_i.
            n = x.shape[0]
            c = x.shape[1]
            for i in prange(n):
                s = indptr[i]
                e = indptr[i + 1]
                if e == s:
                    for k in range(c):
                        out[i, k] = x[i, k]
                    continue
                for k in range(c):
                    acc = 0.0
                    if weighted:
                        for p in range(s, e):
                            acc += weights[p] * x[indices[p], k]
                    else:
                        for p in range(s, e):
                            acc += x[indices[p], k]
                        acc /= e - s
                    out[i, k] = acc


        return dedupe_rows, compact, run_steps, average

    class K:
        pass

    k = K()
    k.count_and_fill = count_and_fill
    k.serial = K()
    k.parallel = K()
    for flag, ns in ((False, k.serial), (True, k.parallel)):
        ns.dedupe_rows, ns.compact, ns.run_steps, ns.average = make(flag)
    k.version = numba.__version__
    k.numba = numba
    return k


def _kernels():
    global _KERNELS
    if _KERNELS is None:
        try:
            _KERNELS = _compile()
        except Exception as exc:  # numba missing, broken or incompatible: use the fallback
            warnings.warn(f"numba unavailable ({exc!r}); meshsmooth uses its scipy fallback",
                          RuntimeWarning, stacklevel=3)
            _KERNELS = False
    return _KERNELS or None


def numba_enabled() -> bool:
    """True when the numba kernels are used (numba imports and ``MESHSMOOTH_NO_NUMBA`` is unset)."""
    if _env_disables_numba():
        return False
    return _kernels() is not None


def thread_count() -> int:
    """Threads the numba kernels use for the next call (1 means the serial kernels).

    ``MESHSMOOTH_THREADS`` (an integer >= 1) decides if set. Otherwise every
    core numba sees, except on an oversubscribed machine (1-minute load average
    at or above the core count), where the serial kernels run: a parallel
    step waits at its barrier for a descheduled thread, and on this project's
    shared 2-core machine at load 7 that made 30 steps 1.5x slower than serial
    (1.01 s vs 0.68 s on 764K vertices).
    """
    env = os.environ.get("MESHSMOOTH_THREADS", "").strip()
    cores = os.cpu_count() or 1
    if env:
        try:
            return max(1, min(int(env), cores))
        except ValueError:
            pass
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):
        load = 0.0
    return 1 if (cores <= 1 or load >= cores) else cores


def _variant(k):
    """The serial or parallel kernel namespace for this call, with numba's thread count set."""
    t = thread_count()
    if t <= 1:
        return k.serial
    t = min(t, k.numba.config.NUMBA_NUM_THREADS)
    k.numba.set_num_threads(t)
    return k.parallel


def _call_or_fallback(name, numba_fn, numpy_fn, *args):
    """Run the numba kernel; if it fails to compile, disable numba and run the fallback."""
    global _KERNELS
    if numba_enabled():
        try:
            return numba_fn(_kernels(), *args)
        except Exception as exc:  # typing/compilation errors: never leave the user without a result
            warnings.warn(f"numba kernel {name} failed ({exc!r}); using the scipy fallback",
                          RuntimeWarning, stacklevel=3)
            _KERNELS = False
    return numpy_fn(*args)


# ----------------------------------------------------------------------------- adjacency

def _adjacency_numpy(faces: np.ndarray, n: int):
    f = faces
    a = np.concatenate([f[:, 0], f[:, 1], f[:, 2], f[:, 1], f[:, 2], f[:, 0]])
    b = np.concatenate([f[:, 1], f[:, 2], f[:, 0], f[:, 0], f[:, 1], f[:, 2]])
    keep = a != b
    key = a[keep] * np.int64(n) + b[keep]
    key, mult = np.unique(key, return_counts=True)
    rows = key // n
    indices = (key - rows * n).astype(np.int32)
    indptr = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(rows, minlength=n), out=indptr[1:])
    return indptr, indices, np.minimum(mult, 255).astype(np.uint8)


def _adjacency_numba(k, faces: np.ndarray, n: int):
    counts, raw = k.count_and_fill(faces, n)
    kv = _variant(k)
    uniq, mult = kv.dedupe_rows(counts, raw, n)
    indptr = np.cumsum(uniq)
    indices, outmult = kv.compact(counts, raw, mult, indptr, n)
    return indptr, indices, outmult


def build_adjacency(faces: np.ndarray, n_vertices: int):
    """Unique undirected vertex adjacency of a triangle mesh, as CSR.

    Parameters
    ----------
    faces : (m, 3) int64
        Triangle vertex indices in ``[0, n_vertices)``.
    n_vertices : int

    Returns
    -------
    indptr : (n + 1,) int64
    indices : (nnz,) int32
        Neighbours of each vertex, sorted and unique (self-loops of degenerate
        faces dropped).
    face_counts : (nnz,) uint8
        How many faces use each edge (1 on an open boundary, 2 on a manifold,
        more on a non-manifold edge; saturates at 255).
    """
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    n = int(n_vertices)
    if n >= 2**31 - 1:
        raise ValueError(f"at most 2**31 - 2 vertices are supported, got {n}")
    if len(faces) == 0:
        return np.zeros(n + 1, np.int64), np.zeros(0, np.int32), np.zeros(0, np.uint8)
    return _call_or_fallback("build_adjacency", _adjacency_numba, _adjacency_numpy, faces, n)


# ----------------------------------------------------------------------------- iterations

def _scipy_matrix(indptr, indices, weights, n):
    import scipy.sparse as sp

    if weights is None:
        deg = np.diff(indptr)
        with np.errstate(divide="ignore"):
            inv = np.where(deg > 0, 1.0 / np.maximum(deg, 1), 0.0)
        data = np.repeat(inv, deg)
    else:
        data = weights
    return sp.csr_matrix((data, indices, indptr), shape=(n, n))


def _steps_numpy(x0, indptr, indices, weights, scale, factors):
    n = x0.shape[0]
    W = _scipy_matrix(indptr, indices, weights, n)
    empty = np.diff(indptr) == 0
    s = np.where(empty, 0.0, scale)[:, None]
    x = x0.copy()
    for f in factors:
        x = x + (f * s) * (W @ x - x)
    return x


def _steps_numba(k, x0, indptr, indices, weights, scale, factors):
    weighted = weights is not None
    w = weights if weighted else np.zeros(1, np.float64)
    return _variant(k).run_steps(x0, indptr, indices, w, scale, factors, weighted)


def run_laplacian_steps(vertices, indptr, indices, weights, scale, factors):
    """Apply ``len(factors)`` Laplacian steps ``x <- x + f_k s (W x - x)``.

    Parameters
    ----------
    vertices : (n, 3) float64
        Start positions (not modified).
    indptr, indices : CSR structure, see :func:`build_adjacency`.
    weights : (nnz,) float64 or None
        Row-normalised neighbour weights; None means uniform (1 / degree).
    scale : (n,) float64
        Per-vertex step multiplier (0 for vertices that must not move).
    factors : (k,) float64
        Step factor of each pass (Taubin: ``lam, mu, lam, mu, ...``).

    Returns
    -------
    (n, 3) float64
        New positions. Vertices without neighbours never move.
    """
    x0 = np.ascontiguousarray(vertices, dtype=np.float64)
    scale = np.ascontiguousarray(scale, dtype=np.float64)
    factors = np.ascontiguousarray(factors, dtype=np.float64)
    if weights is not None:
        weights = np.ascontiguousarray(weights, dtype=np.float64)
    if len(factors) == 0:
        return x0.copy()
    return _call_or_fallback("run_laplacian_steps", _steps_numba, _steps_numpy,
                             x0, indptr, indices, weights, scale, factors)


def _average_numpy(x, indptr, indices, weights):
    W = _scipy_matrix(indptr, indices, weights, x.shape[0])
    out = W @ x
    empty = np.diff(indptr) == 0
    out[empty] = x[empty]
    return out


def _average_numba(k, x, indptr, indices, weights):
    weighted = weights is not None
    w = weights if weighted else np.zeros(1, np.float64)
    out = np.empty_like(x)
    _variant(k).average(x, out, indptr, indices, w, weighted)
    return out


def average_neighbours(values, indptr, indices, weights=None):
    """Row-normalised neighbour average ``W @ values``; rows without neighbours keep their value.

    Parameters
    ----------
    values : (n, c) float64
    indptr, indices : CSR structure.
    weights : (nnz,) float64 or None
        Row-normalised weights; None means uniform.

    Returns
    -------
    (n, c) float64
    """
    x = np.ascontiguousarray(values, dtype=np.float64)
    if weights is not None:
        weights = np.ascontiguousarray(weights, dtype=np.float64)
    return _call_or_fallback("average_neighbours", _average_numba, _average_numpy,
                             x, indptr, indices, weights)
