"""Compiled (numba) kernels for the smoothing hot paths, with a scipy/numpy fallback.

Two things dominate the cost of smoothing a surface: building the vertex
adjacency (CSR) from the face list, and the CSR products inside the
iterations. Both are written here twice: as numba kernels (parallel over
vertex rows, float64, no fast-math) and as plain numpy/scipy code that gives the
same numbers. The callers in :mod:`meshsmooth.smoothing.operators` and
:mod:`meshsmooth.smoothing.methods` never import numba themselves.

Numba is imported lazily, on the first call that needs a kernel, so
``import meshsmooth`` stays light. Kernels are compiled once and cached on
disk by numba (``cache=True``: in the package's ``__pycache__``, or numba's
user cache folder where that is not writable; set ``NUMBA_CACHE_DIR`` to move
it). The cache holds only compiled code of these functions, never data; it
turns a 9-13 s first call per process (CLI runs, batch workers) into ~0.1 s.
Setting the environment variable ``MESHSMOOTH_NO_NUMBA=1`` forces the
fallback; so does a numba that is missing or fails to import or compile.
Each kernel exists in a serial and a parallel (``prange`` over rows) build;
:func:`meshsmooth.core.compiled.choose_build` picks one per call by
:func:`meshsmooth.core.compiled.thread_count` (``MESHSMOOTH_THREADS`` overrides).
The environment switch, the thread count and the JIT options live in
:mod:`meshsmooth.core.compiled`; this module holds the smoothing kernels, their
NumPy twins and :func:`numba_enabled` (the switch, and whether these kernels
compiled).

All arrays are row-major: ``vertices (n, 3) float64``, ``indptr (n + 1,) int64``,
``indices (nnz,) int32`` (neighbour ids of each row, sorted, unique).
"""

from __future__ import annotations

import warnings

import numpy as np

from meshsmooth.core.compiled import choose_build, install_cache_guard, jit_serial_and_parallel, numba_disabled_by_env

__all__ = [
    "numba_enabled",
    "call_or_fallback",
    "build_adjacency",
    "run_laplacian_steps",
    "average_neighbours",
]

_KERNELS = None  # None: not tried yet; False: unavailable; else a namespace of jitted functions


def _compile():
    """Define the jitted kernels (compilation itself happens on first call)."""
    import numba
    from numba import prange

    install_cache_guard()

    U = numba.uint64

    def index_range(a):
        # Least and greatest entry of a flat int64 array (non-empty), in one pass.
        lo = a[0]
        hi = a[0]
        for i in prange(a.shape[0]):
            x = a[i]
            lo = min(lo, x)
            hi = max(hi, x)
        return lo, hi

    def exact_uint8(src, dst):
        # dst[i] = src[i] where src[i] is an integer in [0, 255]; returns how many
        # entries are not (NaN fails both comparisons; nothing out of range is cast).
        bad = 0
        for i in prange(src.shape[0]):
            v = src[i]
            if v >= 0 and v <= 255:
                u = np.uint8(v)
                dst[i] = u
                if u != v:
                    bad += 1
            else:
                bad += 1
        return bad

    def directed_edges(faces, n, chunks, both, proto):
        # The directed edges a -> b (a != b) of the faces bucketed by a (and, with
        # ``both``, also b -> a bucketed by b): a counting sort in which each of
        # ``chunks`` slices of the face list counts, then fills, its own sub-range of
        # every row, so slices run in parallel without atomics. ``faces`` is the flat
        # uint64 view of the (m, 3) int64 faces; every index is unsigned (no
        # wrap-around tests; see laplacian_step). Each chunk's cursor is kept
        # relative to its row's start, in ``proto``'s integer type (a row holds at
        # most two entries per face: int32 below 2**30 faces, the caller decides).
        m = faces.shape[0] // 3
        step = (m + chunks - 1) // chunks
        nu = U(n)
        cnt = np.zeros(chunks * n, proto.dtype)  # row t * n + i: chunk t's count, then cursor, of row i
        for t in prange(chunks):
            base = U(t) * nu
            f = U(t * step)
            fe = U(min(m, (t + 1) * step))
            while f < fe:
                r = U(3) * f
                for k in range(3):
                    a = faces[r + U(k)]
                    b = faces[r + U((k + 1) % 3)]
                    if a != b:
                        cnt[base + a] += 1
                        if both:
                            cnt[base + b] += 1
                f += U(1)
        counts = np.empty(n + 1, np.int64)
        counts[0] = 0
        start = 0
        for i in range(n):
            off = 0
            for t in range(chunks):
                q = t * n + i
                c = cnt[q]
                cnt[q] = off
                off += c
            start += off
            counts[i + 1] = start
        raw = np.empty(start, np.int32)
        for t in prange(chunks):
            base = U(t) * nu
            f = U(t * step)
            fe = U(min(m, (t + 1) * step))
            while f < fe:
                r = U(3) * f
                for k in range(3):
                    a = faces[r + U(k)]
                    b = faces[r + U((k + 1) % 3)]
                    if a != b:
                        q = base + a
                        raw[U(counts[a]) + U(cnt[q])] = b
                        cnt[q] += 1
                        if both:
                            q = base + b
                            raw[U(counts[b]) + U(cnt[q])] = a
                            cnt[q] += 1
                f += U(1)
        return counts, raw

    def sort_rows_count_repeats(counts, raw, n):
        # Insertion-sort every row in place; return how many rows repeat an entry.
        repeats = 0
        for i in prange(n):
            s = U(counts[i])
            e = U(counts[i + 1])
            p = s + U(1)
            while p < e:
                v = raw[p]
                q = p
                while q > s and raw[q - U(1)] > v:
                    raw[q] = raw[q - U(1)]
                    q -= U(1)
                raw[q] = v
                p += U(1)
            p = s + U(1)
            while p < e:
                if raw[p] == raw[p - U(1)]:
                    repeats += 1
                    break
                p += U(1)
        return repeats

    def count_missing_twins(counts, raw, n):
        # Entries b > a of row a (rows sorted) whose row b lacks a (rows are short:
        # a scan). Checking the upward entries suffices: every face is a directed
        # cycle, so each vertex has as many half-edges in as out, and so do the
        # matched pairs; if no row repeats an entry and every upward entry has its
        # twin, the unmatched rest is all downward yet balanced at every vertex,
        # which a finite set of strictly decreasing edges cannot be: it is empty.
        missing = 0
        for a in prange(n):
            for p in range(counts[a], counts[a + 1]):
                b = np.int64(raw[p])
                if b < a:
                    continue
                q = counts[b]
                end = counts[b + 1]
                while q < end and raw[q] < a:
                    q += 1
                if q == end or raw[q] != a:
                    missing += 1
        return missing

    def dedupe_rows(counts, raw, n):
        # Collapse the duplicates of each sorted row in place and keep how many faces
        # used each edge (saturating at 255). Unsigned positions.
        uniq = np.zeros(n + 1, np.int64)
        mult = np.zeros(raw.shape[0], np.uint8)
        for i in prange(n):
            s = U(counts[i])
            e = U(counts[i + 1])
            w = s
            p = s
            while p < e:
                v = raw[p]
                c = 0
                while p < e and raw[p] == v:
                    c += 1
                    p += U(1)
                raw[w] = v
                mult[w] = c if c < 255 else 255
                w += U(1)
            uniq[i + 1] = w - s
        return uniq, mult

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

    def laplacian_step(x, out, indptr, indices, weights, scale, factor, weighted):
        # out_i = x_i + factor * scale_i * (sum_j w_ij x_j - x_i), weights row-normalised.
        # x and out are the flat (3n,) views of (n, 3) C arrays, indptr and indices the
        # uint64 / uint32 views of the CSR arrays: with unsigned indices numba drops its
        # negative-index wrap-around test from every load and the row offset 3 j is a
        # constant multiple (1M vertices: 30 passes 25 % faster serial, same sums in the
        # same order, bit-identical).
        n = scale.shape[0]
        for ii in prange(n):
            i = U(ii)
            s = indptr[i]
            e = indptr[i + U(1)]
            b = U(3) * i
            a = scale[i] * factor
            if e == s or a == 0.0:
                out[b] = x[b]
                out[b + U(1)] = x[b + U(1)]
                out[b + U(2)] = x[b + U(2)]
                continue
            ax = 0.0
            ay = 0.0
            az = 0.0
            p = s
            if weighted:
                while p < e:
                    j = U(3) * U(indices[p])
                    w = weights[p]
                    ax += w * x[j]
                    ay += w * x[j + U(1)]
                    az += w * x[j + U(2)]
                    p += U(1)
            else:
                while p < e:
                    j = U(3) * U(indices[p])
                    ax += x[j]
                    ay += x[j + U(1)]
                    az += x[j + U(2)]
                    p += U(1)
                inv = 1.0 / (e - s)
                ax *= inv
                ay *= inv
                az *= inv
            out[b] = x[b] + a * (ax - x[b])
            out[b + U(1)] = x[b + U(1)] + a * (ay - x[b + U(1)])
            out[b + U(2)] = x[b + U(2)] + a * (az - x[b + U(2)])

    def average(x, out, indptr, indices, weights, weighted, c):
        # out_i = sum_j w_ij x_j (row-normalised); rows without neighbours keep x_i.
        # Flat (n c,) views and unsigned CSR views, as in laplacian_step.
        n = indptr.shape[0] - 1
        cu = U(c)
        for ii in prange(n):
            i = U(ii)
            s = indptr[i]
            e = indptr[i + U(1)]
            b = cu * i
            if e == s:
                for k in range(c):
                    out[b + U(k)] = x[b + U(k)]
                continue
            for k in range(c):
                acc = 0.0
                p = s
                if weighted:
                    while p < e:
                        acc += weights[p] * x[cu * U(indices[p]) + U(k)]
                        p += U(1)
                else:
                    while p < e:
                        acc += x[cu * U(indices[p]) + U(k)]
                        p += U(1)
                    acc /= e - s
                out[b + U(k)] = acc

    # Serial and parallel builds under distinct names (numba's cache key ignores ``parallel``).
    class K:
        pass

    k = K()
    k.serial = K()
    k.parallel = K()
    for fn in (
        index_range,
        exact_uint8,
        directed_edges,
        sort_rows_count_repeats,
        count_missing_twins,
        dedupe_rows,
        compact,
        laplacian_step,
        average,
    ):
        serial, parallel = jit_serial_and_parallel(fn)
        setattr(k.serial, fn.__name__, serial)
        setattr(k.parallel, fn.__name__, parallel)
    k.version = numba.__version__
    k.numba = numba
    return k


def _kernels():
    global _KERNELS
    if _KERNELS is None:
        try:
            _KERNELS = _compile()
        except Exception as exc:  # numba missing, broken or incompatible: use the fallback
            warnings.warn(
                f"numba unavailable ({exc!r}); meshsmooth uses its scipy fallback", RuntimeWarning, stacklevel=3
            )
            _KERNELS = False
    return _KERNELS or None


def numba_enabled() -> bool:
    """True when the numba kernels are used (numba imports and ``MESHSMOOTH_NO_NUMBA`` is unset)."""
    if numba_disabled_by_env():
        return False
    return _kernels() is not None


def _variant(k):
    """The serial or parallel kernel namespace for this call."""
    return choose_build(k.serial, k.parallel)


def call_or_fallback(name, numba_fn, numpy_fn, *args):
    """Run the numba kernel; if it fails to compile, disable numba and run the fallback."""
    global _KERNELS
    if numba_enabled():
        try:
            return numba_fn(_kernels(), *args)
        except Exception as exc:  # typing/compilation errors: never leave the user without a result
            warnings.warn(
                f"numba kernel {name} failed ({exc!r}); using the scipy fallback", RuntimeWarning, stacklevel=3
            )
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


def _adjacency_numba(k, faces: np.ndarray, n: int, closed_counts: bool = True):
    # Fast path: a closed, consistently oriented edge-manifold mesh (every surface
    # this pipeline extracts) has each directed edge a -> b once and its twin b -> a
    # once. Then the directed edges out of each vertex are already its unique sorted
    # neighbours, every edge has two faces, and the CSR is the sorted half-edge
    # lists: about a third of the full build's memory (10M vertices: 0.4 against
    # 1.1 GB of fresh pages) and half its entries. Both conditions are checked exactly
    # (no row repeats an entry, every entry has its twin), and they imply the full
    # build's result: an entry b of row a there means a -> b or b -> a, and its count
    # is their sum. Any other mesh (open, flipped, non-manifold, repeated faces)
    # takes the full build below, after the half-edge pass it wasted.
    kv = _variant(k)
    chunks = k.numba.get_num_threads() if kv is k.parallel else 1
    flat = faces.reshape(-1).view(np.uint64)
    proto = np.zeros(0, np.int32 if len(faces) < 2**30 else np.int64)  # row cursors' type
    counts, raw = kv.directed_edges(flat, n, chunks, False, proto)
    if kv.sort_rows_count_repeats(counts, raw, n) == 0 and kv.count_missing_twins(counts, raw, n) == 0:
        return counts, raw, np.full(len(raw), 2, np.uint8) if closed_counts else None
    del counts, raw
    counts, raw = kv.directed_edges(flat, n, chunks, True, proto)
    kv.sort_rows_count_repeats(counts, raw, n)
    uniq, mult = kv.dedupe_rows(counts, raw, n)
    indptr = np.cumsum(uniq)
    indices, outmult = kv.compact(counts, raw, mult, indptr, n)
    return indptr, indices, outmult


def build_adjacency(faces: np.ndarray, n_vertices: int, *, closed_counts: bool = True):
    """Unique undirected vertex adjacency of a triangle mesh, as CSR.

    Parameters
    ----------
    faces : (m, 3) int64
        Triangle vertex indices in ``[0, n_vertices)``; not checked here (the kernels
        index without bounds checks): the callers validate them.
    n_vertices : int
    closed_counts : bool, default: True
        False: where the compiled build proves the mesh closed, consistently
        oriented and edge-manifold (every edge in two faces, once each way),
        ``face_counts`` is None instead of an array of 2s.

    Returns
    -------
    indptr : (n + 1,) int64
    indices : (nnz,) int32
        Neighbours of each vertex, sorted and unique (self-loops of degenerate
        faces dropped).
    face_counts : (nnz,) uint8 or None
        How many faces use each edge (1 on an open boundary, 2 on a manifold,
        more on a non-manifold edge; saturates at 255); None only as
        ``closed_counts`` says.
    """
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    n = int(n_vertices)
    if n >= 2**31 - 1:
        raise ValueError(f"at most 2**31 - 2 vertices are supported, got {n}")
    if len(faces) == 0:
        return np.zeros(n + 1, np.int64), np.zeros(0, np.int32), np.zeros(0, np.uint8)
    return call_or_fallback(
        "build_adjacency", lambda k, f, nv: _adjacency_numba(k, f, nv, closed_counts), _adjacency_numpy, faces, n
    )


def index_range(values: np.ndarray) -> tuple[int, int]:
    """``(min, max)`` of a non-empty int64 array in one pass (numba; NumPy's two passes without)."""
    a = np.ascontiguousarray(values, dtype=np.int64).reshape(-1)
    return call_or_fallback(
        "index_range",
        lambda k, x: tuple(int(t) for t in _variant(k).index_range(x)),
        lambda x: (int(x.min()), int(x.max())),
        a,
    )


def exact_uint8(values: np.ndarray):
    """``values`` (a C- or F-contiguous float array) as a uint8 array of the same
    layout when every entry is an integer in [0, 255], else None; one compiled pass,
    for callers that have checked :func:`numba_enabled` (None, too, if the kernel fails)."""
    order = "C" if values.flags.c_contiguous else "F"
    out = np.empty(values.shape, np.uint8, order=order)
    bad = call_or_fallback(
        "exact_uint8",
        lambda k, a, b: _variant(k).exact_uint8(a, b),
        lambda a, b: -1,
        values.ravel(order="K"),
        out.ravel(order="K"),
    )
    return out if bad == 0 else None


def exact_uint8_into(src: np.ndarray, dst: np.ndarray) -> bool:
    """Write the flat float or 8-bit integer ``src`` into the uint8 ``dst`` (same length)
    if every entry is an integer in [0, 255]; False if one is not (``dst`` is then
    partly written) or the kernel fails. Serial: for pieces of a volume that are in
    cache, as :func:`meshsmooth.io.nifti.load_labels` inflates them."""
    return call_or_fallback(
        "exact_uint8", lambda k, a, b: k.serial.exact_uint8(a, b) == 0, lambda a, b: False, src, dst
    )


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


def unsigned_csr(indptr, indices):
    """uint64 / uint32 views of a CSR structure (int64 / int32, never negative) for the kernels."""
    return (
        np.ascontiguousarray(indptr, dtype=np.int64).view(np.uint64),
        np.ascontiguousarray(indices, dtype=np.int32).view(np.uint32),
    )


def _steps_numba(k, x0, indptr, indices, weights, scale, factors):
    # One kernel call per step from Python: a parallel kernel called from another
    # jitted function would run serially (numba parallelises only the outermost
    # parallel function), and 30 calls cost ~0.3 ms of dispatch in all.
    weighted = weights is not None
    w = weights if weighted else np.zeros(1, np.float64)
    step = _variant(k).laplacian_step
    ip, ix = unsigned_csr(indptr, indices)
    # The first step reads the input itself (no copy), then two buffers take turns;
    # the kernels write every entry, so each buffer's pages are first touched by
    # the (parallel) steps.
    out = [np.empty_like(x0), None]
    src = x0.reshape(-1)
    for i, f in enumerate(factors):
        if out[i % 2] is None:
            out[i % 2] = np.empty_like(x0)
        dst = out[i % 2].reshape(-1)
        step(src, dst, ip, ix, w, scale, float(f), weighted)
        src = dst
    return out[(len(factors) - 1) % 2]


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
    return call_or_fallback(
        "run_laplacian_steps", _steps_numba, _steps_numpy, x0, indptr, indices, weights, scale, factors
    )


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
    ip, ix = unsigned_csr(indptr, indices)
    _variant(k).average(x.reshape(-1), out.reshape(-1), ip, ix, w, weighted, x.shape[1])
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
    return call_or_fallback("average_neighbours", _average_numba, _average_numpy, x, indptr, indices, weights)
