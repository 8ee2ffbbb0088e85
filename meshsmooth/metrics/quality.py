"""Triangle quality, enclosed volume, area, and self-intersections.

Every function takes ``vertices (n, 3) float`` in world millimetres (RAS) and
``faces (m, 3) int``, and returns new arrays (inputs are never modified).
Lengths are in mm, areas in mm^2, volumes in mm^3, angles in degrees unless
stated otherwise.

Definitions
-----------
aspect ratio
    ``R / (2 r)`` with ``R`` the circumradius and ``r`` the inradius of the
    triangle; ``= a b c s / (8 A^2)`` with ``a, b, c`` the edge lengths, ``s`` the
    semi-perimeter and ``A`` the area. 1 for an equilateral triangle, growing
    without bound as a triangle degenerates; ``inf`` for a degenerate triangle
    (twice its area at most ``DEGENERATE_RTOL = 1e-12`` times its longest edge
    squared: zero area to rounding).
    This is VTK's / Verdict's triangle *radius ratio*
    (``vtkMeshQuality.SetTriangleQualityMeasureToRadiusRatio``, pyvista
    ``cell_quality('radius_ratio')``). VTK's *aspect ratio* is another measure,
    ``l_max (a + b + c) / (4 sqrt(3) A)`` (1.4434 on a 3-4-5 triangle, where the
    radius ratio is 1.25).
minimum angle
    The smallest interior angle of the triangle, degrees (60 for equilateral,
    0 for a degenerate triangle).
signed volume
    ``sum_f (v0 . (v1 x v2)) / 6`` (divergence theorem); positive for a closed
    mesh whose faces are wound counter-clockwise seen from outside.
self-intersection
    A pair of faces that share no vertex and whose closed triangles cross
    (an edge of one passes through the interior of the other). Exactly coplanar
    contacts and touching at a single point have measure zero on real meshes and
    are not counted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from meshsmooth.core.compiled import choose_build, numba_selected
from meshsmooth.core.errors import MeshError, ParameterError
from meshsmooth.metrics.predicates import ORIENT_ERRBOUND

#: A face is degenerate (zero area to rounding) when twice its area is at most
#: this times its longest edge squared (a height under 1e-12 of that edge).
DEGENERATE_RTOL = 1e-12

__all__ = [
    "DEGENERATE_RTOL",
    "FaceGeometry",
    "compute_face_geometry",
    "compute_face_areas",
    "compute_face_normals",
    "compute_area",
    "compute_signed_volume",
    "compute_aspect_ratio",
    "compute_min_angle",
    "compute_triangle_quality",
    "summarize_values",
    "histogram_values",
    "find_self_intersections",
    "count_self_intersections",
]


def _as_arrays(vertices, faces):
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise MeshError(f"vertices must have shape (n, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise MeshError(f"faces must have shape (m, 3) (triangles), got {f.shape}")
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise MeshError(f"face indices must lie in [0, {len(v) - 1}], got range [{f.min()}, {f.max()}]")
    return v, f


@dataclass(frozen=True)
class FaceGeometry:
    """Per-face geometry shared by the quality and curvature measures.

    Corner ``k`` of face ``f`` is vertex ``faces[f, k]``; edge ``k`` is the edge
    opposite corner ``k`` (from corner ``k+1`` to corner ``k+2``).

    Attributes
    ----------
    edge_lengths : (m, 3) float
        Length of the edge opposite each corner, mm.
    double_areas : (m,) float
        Twice the triangle area, mm^2 (norm of the edge cross product).
    normals : (m, 3) float
        Unit face normals (right-hand rule on the winding); zero for degenerate faces.
    corner_dots : (m, 3) float
        Dot product of the two edges leaving each corner, mm^2.
    cotangents : (m, 3) float
        Cotangent of each corner angle; 0 on degenerate faces (which so carry no
        cotangent weight).
    angles : (m, 3) float
        Interior corner angles, radians (sum pi per non-degenerate face).
    """

    edge_lengths: np.ndarray
    double_areas: np.ndarray
    normals: np.ndarray
    corner_dots: np.ndarray
    cotangents: np.ndarray
    angles: np.ndarray

    @property
    def areas(self) -> np.ndarray:
        """(m,) float: triangle areas, mm^2."""
        return 0.5 * self.double_areas

    @property
    def degenerate(self) -> np.ndarray:
        """(m,) bool: zero-area faces to rounding (see :data:`DEGENERATE_RTOL`)."""
        return _degenerate(self)


def compute_face_geometry(vertices: np.ndarray, faces: np.ndarray, *, backend: str = "auto") -> FaceGeometry:
    """Edge lengths, areas, unit normals, corner angles and cotangents of every face.

    Parameters
    ----------
    vertices : (n, 3) float
        World mm (any Cartesian frame).
    faces : (m, 3) int
    backend : {"auto", "numba", "numpy"}, default: "auto"
        ``"auto"``: the compiled kernel where numba imports, else NumPy (same
        values to rounding).

    Returns
    -------
    FaceGeometry
        See :class:`FaceGeometry`. Compute it once and pass it to the curvature
        and quality functions (``geometry=``) to avoid recomputing it.
    """
    v, f = _as_arrays(vertices, faces)
    if numba_selected(backend):
        from meshsmooth.metrics.kernels import face_geometry

        return FaceGeometry(*face_geometry(np.ascontiguousarray(v), np.ascontiguousarray(f), DEGENERATE_RTOL))
    p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    e0 = p2 - p1  # opposite corner 0
    e1 = p0 - p2  # opposite corner 1
    e2 = p1 - p0  # opposite corner 2
    cross = np.cross(e2, -e1)  # (p1 - p0) x (p2 - p0)
    dbl = np.sqrt(np.einsum("ij,ij->i", cross, cross))
    sq = np.stack([np.einsum("ij,ij->i", e, e) for e in (e0, e1, e2)], axis=1)
    lengths = np.sqrt(sq)
    # Corner k: edges to the other two corners; law of cosines avoids 3 more dot products.
    dots = 0.5 * (sq[:, [1, 2, 0]] + sq[:, [2, 0, 1]] - sq)
    ok = dbl > DEGENERATE_RTOL * sq.max(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        normals = np.where(ok[:, None], cross / np.where(ok, dbl, 1.0)[:, None], 0.0)
        cot = np.where(ok[:, None], dots / np.where(ok, dbl, 1.0)[:, None], 0.0)
    angles = np.arctan2(np.broadcast_to(dbl[:, None], dots.shape), dots)
    return FaceGeometry(lengths, dbl, normals, dots, cot, angles)


def _degenerate(g: FaceGeometry) -> np.ndarray:
    return ~(g.double_areas > DEGENERATE_RTOL * g.edge_lengths.max(axis=1) ** 2)


def compute_face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Triangle areas.

    Returns
    -------
    (m,) float
        Area of each face, mm^2.
    """
    v, f = _as_arrays(vertices, faces)
    c = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    return 0.5 * np.sqrt(np.einsum("ij,ij->i", c, c))


def compute_face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit face normals by the right-hand rule on the winding.

    Returns
    -------
    (m, 3) float
        Unit normal per face (outward on an outward-wound mesh); zero rows for
        degenerate faces.
    """
    v, f = _as_arrays(vertices, faces)
    c = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.sqrt(np.einsum("ij,ij->i", c, c))
    out = np.zeros_like(c)
    ok = n > 0
    out[ok] = c[ok] / n[ok, None]
    return out


def compute_area(vertices: np.ndarray, faces: np.ndarray, *, backend: str = "auto") -> float:
    """Total surface area, mm^2.

    ``backend`` as in :func:`compute_face_geometry` (the same value to rounding).
    """
    if numba_selected(backend):
        return _area_and_volume(*_as_arrays(vertices, faces))[0]
    return float(compute_face_areas(vertices, faces).sum())


def _area_and_volume(v, f):
    """Total area (mm^2) and signed volume (mm^3) in one compiled pass over the faces."""
    if len(f) == 0:
        return 0.0, 0.0
    from meshsmooth.metrics.kernels import area_volume_terms

    dbl, vol6 = area_volume_terms(np.ascontiguousarray(v), np.ascontiguousarray(f), v.mean(axis=0))
    return float(0.5 * dbl.sum()), float(vol6.sum() / 6.0)


def compute_signed_volume(vertices: np.ndarray, faces: np.ndarray, *, backend: str = "auto") -> float:
    """Enclosed volume by the divergence theorem, mm^3.

    ``V = sum_f v0 . (v1 x v2) / 6``. Exact for a closed mesh, independent of the
    origin; positive when faces are wound counter-clockwise seen from outside,
    negative when they face inward. On an open mesh the value depends on the origin
    and is not a volume. Vertices are centred on their mean first, which keeps
    the sum accurate for meshes far from the origin. ``backend`` as in
    :func:`compute_face_geometry` (the compiled pass sums the same per-face terms).
    """
    v, f = _as_arrays(vertices, faces)
    if len(f) == 0:
        return 0.0
    if numba_selected(backend):
        return _area_and_volume(v, f)[1]
    v = v - v.mean(axis=0)
    p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->i", p0, np.cross(p1, p2)).sum() / 6.0)


def compute_triangle_quality(
    vertices: np.ndarray, faces: np.ndarray, *, geometry: FaceGeometry | None = None, backend: str = "auto"
) -> tuple[np.ndarray, np.ndarray]:
    """Aspect ratio and minimum angle of every face, in one pass.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int
    geometry : FaceGeometry, optional
        Precomputed by :func:`compute_face_geometry` for the same arrays (then
        no kernel runs).
    backend : {"auto", "numba", "numpy"}, default: "auto"

    Returns
    -------
    aspect_ratio : (m,) float
        ``R / (2 r)``: 1 for an equilateral triangle, 1.25 for a 3-4-5 triangle,
        ``inf`` for degenerate faces (VTK's triangle radius ratio).
    min_angle : (m,) float
        Smallest interior angle, degrees (0 for a degenerate face).
    """
    if geometry is None and numba_selected(backend):
        from meshsmooth.metrics.kernels import triangle_quality

        v, f = _as_arrays(vertices, faces)
        return triangle_quality(np.ascontiguousarray(v), np.ascontiguousarray(f), DEGENERATE_RTOL)
    g = geometry if geometry is not None else compute_face_geometry(vertices, faces, backend=backend)
    lengths = g.edge_lengths
    s = 0.5 * lengths.sum(axis=1)
    dd = g.double_areas**2
    bad = _degenerate(g)
    with np.errstate(divide="ignore", invalid="ignore"):
        ar = lengths[:, 0] * lengths[:, 1] * lengths[:, 2] * s / (2.0 * dd)
    ar[bad] = np.inf
    ang = np.degrees(g.angles.min(axis=1))
    ang[bad] = 0.0
    # Rounding can put a near-equilateral triangle a hair under 1.
    return np.maximum(ar, 1.0), ang


def compute_aspect_ratio(
    vertices: np.ndarray, faces: np.ndarray, *, geometry: FaceGeometry | None = None, backend: str = "auto"
) -> np.ndarray:
    """Triangle aspect ratio ``R / (2 r)`` (circumradius over twice the inradius).

    ``R / (2 r) = a b c s / (8 A^2)`` with edge lengths ``a, b, c``, semi-perimeter
    ``s`` and area ``A``.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int
    geometry : FaceGeometry, optional
        Precomputed by :func:`compute_face_geometry` for the same arrays.
    backend : {"auto", "numba", "numpy"}, default: "auto"

    Returns
    -------
    (m,) float
        1 for an equilateral triangle, 1.25 for a 3-4-5 triangle, larger for
        worse shapes; ``inf`` for degenerate faces. Equals VTK's triangle radius
        ratio.
    """
    return compute_triangle_quality(vertices, faces, geometry=geometry, backend=backend)[0]


def compute_min_angle(
    vertices: np.ndarray, faces: np.ndarray, *, geometry: FaceGeometry | None = None, backend: str = "auto"
) -> np.ndarray:
    """Smallest interior angle of each face, degrees.

    Returns
    -------
    (m,) float
        In (0, 60] for a non-degenerate triangle; 0 for a degenerate face.
    """
    return compute_triangle_quality(vertices, faces, geometry=geometry, backend=backend)[1]


def summarize_values(values: np.ndarray) -> dict:
    """Summary statistics of the finite entries of ``values``.

    Returns
    -------
    dict
        ``count`` (finite entries), ``n_nonfinite`` (inf/NaN entries, e.g. the
        aspect ratio of degenerate faces), and ``mean``, ``std``, ``min``, ``p5``,
        ``median``, ``p95``, ``max`` as Python floats (``None`` when there is no
        finite entry).
    """
    a = np.asarray(values, dtype=np.float64).ravel()
    fin = a[np.isfinite(a)]
    out = {"count": int(fin.size), "n_nonfinite": int(a.size - fin.size)}
    keys = ("mean", "std", "min", "p5", "median", "p95", "max")
    if fin.size == 0:
        out.update({k: None for k in keys})
        return out
    p5, med, p95 = np.percentile(fin, [5, 50, 95])
    out.update(
        mean=float(fin.mean()),
        std=float(fin.std()),
        min=float(fin.min()),
        p5=float(p5),
        median=float(med),
        p95=float(p95),
        max=float(fin.max()),
    )
    return out


def histogram_values(values: np.ndarray, *, bins: int = 50, value_range: tuple[float, float] | None = None) -> dict:
    """Histogram of the finite entries of ``values``.

    Parameters
    ----------
    values : array_like
    bins : int, default: 50
        Number of equal-width bins, at least 1.
    value_range : (float, float), optional
        Lower and upper edge; default the finite min and max. Values outside are
        counted in ``below`` / ``above``.

    Returns
    -------
    dict
        ``counts`` (bins,) int list, ``edges`` (bins + 1,) float list, ``below``,
        ``above`` and ``n_nonfinite`` (int).
    """
    if int(bins) != bins or bins < 1:
        raise ParameterError(f"bins must be an integer >= 1, got {bins!r}")
    a = np.asarray(values, dtype=np.float64).ravel()
    fin = a[np.isfinite(a)]
    if value_range is None:
        lo, hi = (float(fin.min()), float(fin.max())) if fin.size else (0.0, 1.0)
    else:
        lo, hi = map(float, value_range)
        if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
            raise ParameterError(f"value_range must be finite (lo, hi) with hi > lo, got {value_range!r}")
    if hi <= lo:
        hi = lo + 1.0
    counts, edges = np.histogram(fin, bins=int(bins), range=(lo, hi))
    return {
        "counts": counts.astype(int).tolist(),
        "edges": edges.tolist(),
        "below": int(np.count_nonzero(fin < lo)),
        "above": int(np.count_nonzero(fin > hi)),
        "n_nonfinite": int(a.size - fin.size),
    }


# ---------------------------------------------------------------------------
# Self-intersections: a uniform grid over the face bounding boxes gives the
# candidate pairs; exact segment-triangle crossing tests decide them.
# ---------------------------------------------------------------------------


def _grid_buckets(v, f, cell):
    """Bucket faces into the grid cells their bounding boxes overlap.

    Returns per-face boxes (``bmin``, ``bmax`` in mm, ``lo`` in cells), and the
    bucket entries sorted by cell: the face of each entry, the integer cell of
    each entry (k, 3) and the start/end of each bucket.
    """
    bmin, bmax = _face_boxes(v, f)
    origin = bmin.min(axis=0)
    lo = np.floor((bmin - origin) / cell).astype(np.int64)
    hi = np.floor((bmax - origin) / cell).astype(np.int64)
    span = hi - lo + 1
    dims = hi.max(axis=0) + 1
    ncell = span.prod(axis=1)
    face_of = np.repeat(np.arange(len(f), dtype=np.int64), ncell)
    local = _ranges(np.zeros(len(f), np.int64), ncell)
    sy, sz = span[face_of, 1], span[face_of, 2]
    cz = lo[face_of, 2] + local % sz
    cy = lo[face_of, 1] + (local // sz) % sy
    cx = lo[face_of, 0] + local // (sz * sy)
    key = (cx * dims[1] + cy) * dims[2] + cz
    order = np.argsort(key, kind="stable")
    key = key[order]
    face_of = face_of[order]
    ecell = np.stack([cx[order], cy[order], cz[order]], axis=1)
    bounds = np.flatnonzero(np.diff(key)) + 1
    starts = np.concatenate([[0], bounds]).astype(np.int64)
    ends = np.concatenate([bounds, [len(key)]]).astype(np.int64)
    keep = (ends - starts) > 1
    return bmin, bmax, lo, face_of, ecell, starts[keep], ends[keep]


def _ranges(starts, sizes):
    """Concatenated ``arange(s, s + n)`` for each ``(s, n)``."""
    sizes = np.asarray(sizes, np.int64)
    first = np.cumsum(sizes) - sizes
    return np.repeat(np.asarray(starts, np.int64) - first, sizes) + np.arange(int(sizes.sum()))


def _orient(a, b, c, d):
    """Sign of six times the signed volume of tetrahedron abcd, per row: +1, -1, or 0
    where rounding could have decided it (the compiled kernel's rule, Shewchuk's
    static error bound), so exactly coplanar points count as coplanar after any
    affine, whatever the rounding of their coordinates. As in the kernel, the four
    points are put in (x, y, z) order first (the sign follows the permutation), so
    the verdict does not depend on the order they are given in."""
    pts = np.stack([a, b, c, d], axis=1).copy()  # (k, 4, 3)
    sign = np.ones(len(pts), np.int64)
    for i in range(1, 4):  # insertion sort per row, counting transpositions
        for j in range(i, 0, -1):
            p, q = pts[:, j], pts[:, j - 1]
            swap = (p[:, 0] < q[:, 0]) | (
                (p[:, 0] == q[:, 0]) & ((p[:, 1] < q[:, 1]) | ((p[:, 1] == q[:, 1]) & (p[:, 2] < q[:, 2])))
            )
            if swap.any():
                tmp = pts[swap, j].copy()
                pts[swap, j] = pts[swap, j - 1]
                pts[swap, j - 1] = tmp
                sign[swap] = -sign[swap]
    a, b, c, d = pts[:, 0], pts[:, 1], pts[:, 2], pts[:, 3]
    u, w, d = b - a, c - a, d - a
    det = (
        (u[:, 1] * w[:, 2] - u[:, 2] * w[:, 1]) * d[:, 0]
        + (u[:, 2] * w[:, 0] - u[:, 0] * w[:, 2]) * d[:, 1]
        + (u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0]) * d[:, 2]
    )
    perm = (
        (np.abs(u[:, 1] * w[:, 2]) + np.abs(u[:, 2] * w[:, 1])) * np.abs(d[:, 0])
        + (np.abs(u[:, 2] * w[:, 0]) + np.abs(u[:, 0] * w[:, 2])) * np.abs(d[:, 1])
        + (np.abs(u[:, 0] * w[:, 1]) + np.abs(u[:, 1] * w[:, 0])) * np.abs(d[:, 2])
    )
    bound = ORIENT_ERRBOUND * perm
    return sign * np.where(det > bound, 1, np.where(-det > bound, -1, 0))


def _segments_cross_triangles(p, q, a, b, c):
    """Whether segment pq crosses the interior of triangle abc, per row."""
    straddle = _orient(a, b, c, p) * _orient(a, b, c, q) < 0
    o1 = _orient(p, q, a, b)
    o2 = _orient(p, q, b, c)
    o3 = _orient(p, q, c, a)
    same = ((o1 > 0) & (o2 > 0) & (o3 > 0)) | ((o1 < 0) & (o2 < 0) & (o3 < 0))
    return straddle & same


def _triangles_cross_numpy(t1, t2):
    """Exact crossing test of triangle pairs ``t1, t2`` (k, 3, 3)."""
    hit = np.zeros(len(t1), dtype=bool)
    for ta, tb in ((t1, t2), (t2, t1)):
        for i in range(3):
            todo = np.flatnonzero(~hit)
            if todo.size == 0:
                return hit
            hit[todo] = _segments_cross_triangles(
                ta[todo, i], ta[todo, (i + 1) % 3], tb[todo, 0], tb[todo, 1], tb[todo, 2]
            )
    return hit


def _self_intersections_numpy(v, f, bmin, bmax, lo, face_of, ecell, starts, ends, chunk=2_000_000):
    sizes = ends - starts
    cum = np.cumsum(sizes * (sizes - 1) // 2)
    out = []
    b0, done = 0, 0
    while b0 < len(starts):
        b1 = max(int(np.searchsorted(cum, done + chunk, side="right")), b0 + 1)
        st, sz = starts[b0:b1], sizes[b0:b1]
        pos = _ranges(st, sz)
        later = np.repeat(st + sz, sz) - pos - 1
        i_pos = np.repeat(pos, later)
        j_pos = i_pos + 1 + _ranges(np.zeros(len(later), np.int64), later)
        done, b0 = int(cum[b1 - 1]), b1
        fa, fb = face_of[i_pos], face_of[j_pos]
        ok = np.all((bmin[fa] <= bmax[fb]) & (bmin[fb] <= bmax[fa]), axis=1)
        # Count each pair once: in the bucket holding the lower corner of the box overlap.
        ok &= np.all(ecell[i_pos] == np.maximum(lo[fa], lo[fb]), axis=1)
        fa, fb = fa[ok], fb[ok]
        ga, gb = f[fa], f[fb]
        shared = (ga[:, :, None] == gb[:, None, :]).any(axis=(1, 2))
        fa, fb = fa[~shared], fb[~shared]
        if fa.size:
            hit = _triangles_cross_numpy(v[f[fa]], v[f[fb]])
            out.append(np.stack([fa[hit], fb[hit]], axis=1))
    if not out:
        return np.zeros((0, 2), np.int64)
    return np.concatenate(out)


def _face_boxes(v, f):
    """Bounding box corners (m, 3) of every face (elementwise, faster than an
    axis reduction over (m, 3, 3))."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return np.minimum(np.minimum(a, b), c), np.maximum(np.maximum(a, b), c)


def _self_intersections_numba(v, f, cell, bmin, bmax):
    """Crossing pairs by the compiled grid kernels; ``bmin``, ``bmax`` from :func:`_face_boxes`."""
    from meshsmooth.metrics.kernels import (
        box_grid,
        self_intersection_count_parallel,
        self_intersection_count_serial,
        self_intersection_fill,
    )

    lo_all, hi_all = bmin.min(axis=0), bmax.max(axis=0)
    size = np.maximum(hi_all - lo_all, 1e-9)
    h = max(cell, float(np.prod(size) / _MAX_GRID_CELLS) ** (1.0 / 3.0))
    dims = np.floor(size / h).astype(np.int64) + 1
    while np.prod(dims) > _MAX_GRID_CELLS:  # flat meshes: keep the grid within budget
        h *= 1.26
        dims = np.floor(size / h).astype(np.int64) + 1
    indptr, items, lo = box_grid(bmin, bmax, lo_all, h, dims)
    vc, fc = np.ascontiguousarray(v), np.ascontiguousarray(f)
    count = choose_build(self_intersection_count_serial, self_intersection_count_parallel)
    counts, box, mask, fv = count(vc, fc, bmin, bmax, lo, indptr, items, dims)
    cells = np.flatnonzero(counts)
    if cells.size == 0:
        return np.zeros((0, 2), np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts[cells])]).astype(np.int64)
    pairs = np.empty((int(offsets[-1]), 2), np.int64)
    self_intersection_fill(vc, indptr, items, box, mask, fv, cells, offsets, pairs)
    return pairs


#: Upper bound on the cells of a dense search grid (8 bytes each).
_MAX_GRID_CELLS = 8_000_000


def find_self_intersections(vertices: np.ndarray, faces: np.ndarray, *, backend: str = "auto") -> np.ndarray:
    """Pairs of faces that share no vertex and cross each other.

    Faces are bucketed in a uniform grid (cell = twice the median face bounding-box
    size) so only faces with overlapping bounding boxes in a common cell are
    tested; each pair is tested exactly once, by orientation predicates (an edge
    of one triangle crossing the interior of the other). Proper crossings only: an
    orientation within Shewchuk's floating-point error bound counts as zero, so
    faces that touch (at a vertex or an edge, coplanar or not, as on a voxel
    staircase or at the split contacts of a multi-label surface) do not count,
    whatever the rounding of rotated coordinates; nor do surfaces that cross
    exactly edge on edge (a mirror-symmetric pair), a degenerate case.

    Parameters
    ----------
    vertices : (n, 3) float
        World mm.
    faces : (m, 3) int
    backend : {"auto", "numba", "numpy"}, default: "auto"
        ``"auto"`` uses the compiled kernel when numba imports, else NumPy. Both
        give the same pairs.

    Returns
    -------
    (k, 2) int
        Face index pairs ``(a, b)``, ``a != b``, sorted by row; empty on a clean mesh.
    """
    use_numba = numba_selected(backend)
    v, f = _as_arrays(vertices, faces)
    if len(f) < 2:
        return np.zeros((0, 2), np.int64)
    if use_numba:
        from meshsmooth.metrics.kernels import face_boxes

        bmin, bmax = face_boxes(np.ascontiguousarray(v), np.ascontiguousarray(f))
    else:
        bmin, bmax = _face_boxes(v, f)
    ext = bmax - bmin
    ext = np.maximum(np.maximum(ext[:, 0], ext[:, 1]), ext[:, 2])
    cell = 2.0 * float(np.median(ext))
    if not cell > 0:
        cell = float(ext.max()) or 1.0
    if use_numba:
        pairs = _self_intersections_numba(v, f, cell, bmin, bmax)
    else:
        pairs = _self_intersections_numpy(v, f, *_grid_buckets(v, f, cell))
    pairs = np.sort(pairs, axis=1)
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]


def count_self_intersections(vertices: np.ndarray, faces: np.ndarray, *, backend: str = "auto") -> dict:
    """Number of self-intersecting face pairs and of faces involved.

    Returns
    -------
    dict
        ``pairs`` (int): crossing pairs of vertex-disjoint faces;
        ``faces`` (int): distinct faces in at least one such pair.
    """
    pairs = find_self_intersections(vertices, faces, backend=backend)
    return {"pairs": int(len(pairs)), "faces": int(np.unique(pairs).size)}
