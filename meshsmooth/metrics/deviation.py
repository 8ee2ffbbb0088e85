"""Surface deviation between two meshes: exact point-to-surface distances.

Distances are in millimetres (world frame of the inputs). A distance from a
point to a mesh is the distance to the *nearest point on its triangles* (face
interior, edge or vertex), not to its nearest vertex.

Search (both exact to floating-point rounding, not sampled):

- compiled (numba): the triangles are listed in a uniform grid (cell = 1.5 x
  the median triangle bounding-box size) in every cell their bounding box
  overlaps. For each point, rings of cells around its cell are searched until
  a triangle is found at squared distance ``u``; then every cell overlapped by
  the ball of radius ``sqrt(u)`` is searched too (a nearer triangle has its
  nearest point in that ball, so it is listed in one of those cells).
  Triangles whose bounding box is farther than the best distance so far are
  skipped before the exact test.
- NumPy fallback: a k-d tree (``scipy.spatial.cKDTree``) over the triangle
  centroids gives ``k`` candidates per point and an upper bound ``u``; any
  other triangle is at least ``d_k - r_max`` away (``d_k``: the k-th centroid
  distance, ``r_max``: the largest centroid-to-corner distance), so points
  with ``d_k - r_max < u`` are searched again with a larger ``k`` and, for the
  last few, over every triangle whose centroid lies within ``u + r_max``.

The point-triangle distance projects the point on the triangle's plane; inside
the triangle it is the plane distance, outside the smallest distance to its
three edges (clamped segments). Degenerate triangles are their edges.

Conventions (symmetric measures)
--------------------------------
``d_ab`` are the distances from every vertex of A to the surface B, ``d_ba``
those from every vertex of B to the surface A.

- Hausdorff distance: ``max(max d_ab, max d_ba)`` (vertex-sampled symmetric
  Hausdorff; exact for the vertices, which on meshes of similar resolution is
  how 3D Slicer and VTK report it).
- HD95: the 95th percentile (linear interpolation, ``numpy.percentile``) of the
  pooled distances ``concat(d_ab, d_ba)``. The other common convention, the
  larger of the two directed 95th percentiles, is given as
  ``hd95_directed_max_mm``.
- Mean: the mean of the pooled distances (the average symmetric surface
  distance, ASSD, over vertices).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from meshsmooth.core.compiled import choose_build, numba_selected
from meshsmooth.core.errors import MeshError, ParameterError
from meshsmooth.metrics.quality import _as_arrays

__all__ = [
    "SurfaceDeviation",
    "compute_point_triangle_distances",
    "compute_point_to_surface_distances",
    "compute_deviation",
]


def _seg_dist2(p, a, b):
    u = b - a
    w = p - a
    uu = np.einsum("ij,ij->i", u, u)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(uu > 0, np.einsum("ij,ij->i", w, u) / np.where(uu > 0, uu, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    d = w - t[:, None] * u
    return np.einsum("ij,ij->i", d, d)


def compute_point_triangle_distances(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Exact distance from each point to its own triangle, row by row.

    Parameters
    ----------
    points : (k, 3) float
        mm.
    triangles : (k, 3, 3) float
        Corner coordinates of the triangle paired with each point, mm.

    Returns
    -------
    (k,) float
        Distance to the nearest point of the closed triangle, mm. Degenerate
        (zero-area) triangles are treated as their edges.
    """
    p = np.asarray(points, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or t.shape != (len(p), 3, 3):
        raise MeshError(f"points must be (k, 3) and triangles (k, 3, 3); got {p.shape} and {t.shape}")
    return np.sqrt(_point_triangle_dist2(p, t))


def _point_triangle_dist2(p, t):
    a, b, c = t[:, 0], t[:, 1], t[:, 2]
    e1, e2 = b - a, c - a
    n = np.cross(e1, e2)
    nn = np.einsum("ij,ij->i", n, n)
    w = p - a
    safe = np.where(nn > 0, nn, 1.0)
    gamma = np.einsum("ij,ij->i", np.cross(e1, w), n) / safe
    beta = np.einsum("ij,ij->i", np.cross(w, e2), n) / safe
    inside = (nn > 0) & (beta >= 0) & (gamma >= 0) & (beta + gamma <= 1)
    # The plane distance from each corner is the same number up to rounding; the
    # smallest is exact where the point is a corner (0, as the grid search finds
    # through the face whose first corner it is; the k-d tree may not list that face).
    h = np.minimum(
        np.minimum(np.abs(np.einsum("ij,ij->i", w, n)), np.abs(np.einsum("ij,ij->i", p - b, n))),
        np.abs(np.einsum("ij,ij->i", p - c, n)),
    )
    plane = h * h / safe
    edge = np.minimum(np.minimum(_seg_dist2(p, a, b), _seg_dist2(p, b, c)), _seg_dist2(p, c, a))
    return np.where(inside, plane, edge)


def _nearest_numpy(points, tris, cand, chunk=1_000_000):
    n, k = cand.shape
    best = np.full(n, np.inf)
    arg = np.full(n, -1, np.int64)
    rows_per = max(1, chunk // max(k, 1))
    for s in range(0, n, rows_per):
        c = cand[s : s + rows_per]
        valid = c >= 0
        r, j = np.nonzero(valid)
        ti = c[r, j]
        d = np.full(c.shape, np.inf)
        d[r, j] = _point_triangle_dist2(points[s + r], tris[ti])
        jj = np.argmin(d, axis=1)
        rows = np.arange(len(c))
        best[s : s + len(c)] = d[rows, jj]
        arg[s : s + len(c)] = np.where(np.isfinite(d[rows, jj]), c[rows, jj], -1)
    return best, arg


def compute_point_to_surface_distances(
    points: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    k: int = 8,
    backend: str = "auto",
    return_faces: bool = False,
):
    """Exact unsigned distance from each point to a triangle surface.

    Parameters
    ----------
    points : (p, 3) float
        Query points, mm (same frame as ``vertices``).
    vertices : (n, 3) float
        Surface vertices, mm.
    faces : (m, 3) int
        Surface triangles (at least one).
    k : int, default: 8
        NumPy fallback only: candidate triangles per point in the first k-d tree
        pass (1 to 64); only speed depends on it.
    backend : {"auto", "numba", "numpy"}, default: "auto"
        ``"auto"``: the compiled grid search where numba imports, else the NumPy
        k-d tree search (same results to rounding).
    return_faces : bool, default: False
        Also return the index of the nearest face of each point.

    Returns
    -------
    distances : (p,) float
        mm.
    nearest_faces : (p,) int
        Only when ``return_faces``.
    """
    use_numba = numba_selected(backend)
    if int(k) != k or not 1 <= k <= 64:
        raise ParameterError(f"k must be an integer in [1, 64], got {k!r}")
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise MeshError(f"points must have shape (p, 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise MeshError("points contain NaN or infinite coordinates; expected finite mm")
    v, f = _as_arrays(vertices, faces)
    if len(f) == 0:
        raise MeshError("the surface has no faces; a distance to it is undefined")
    if use_numba:
        best, arg = _nearest_grid(np.ascontiguousarray(p), v, f)
    else:
        best, arg = _nearest_kdtree(p, np.ascontiguousarray(v[f]), int(k))
    dist = np.sqrt(best)
    return (dist, arg) if return_faces else dist


#: Upper bound on the cells of the dense search grid (8 bytes each).
_MAX_GRID_CELLS = 8_000_000
#: Upper bound on the cells of that grid along one axis.
_MAX_AXIS_CELLS = 4096


def _grid_kernel():
    """The serial or the parallel build of the grid search, as the smoothing kernels choose
    (:func:`meshsmooth.core.compiled.thread_count`: serial when another process holds a core)."""
    from meshsmooth.metrics.distance_kernels import grid_nearest_parallel, grid_nearest_serial

    return choose_build(grid_nearest_serial, grid_nearest_parallel)


def _grid_cell_size(ext, lo, hi):
    """Cell size (mm) of the search grid of triangles with largest extents ``ext`` (mm)
    in the box ``[lo, hi]``."""
    # 1.5 x the median triangle size: measured fastest among 0.75-2 x on BraTS surfaces.
    h = 1.5 * float(np.median(ext))
    size = np.maximum(hi - lo, 1e-9)
    # At most _MAX_AXIS_CELLS along any axis: a surface that smoothing collapsed to a
    # few specks far apart (tiny triangles, a long box) would otherwise get millions of
    # cells along that axis, and the ring search from a point off it visits millions
    # of empty cells per ring (a fuzz map took minutes for 12 points).
    h = max(h, float(np.prod(size) / _MAX_GRID_CELLS) ** (1.0 / 3.0), float(size.max()) / _MAX_AXIS_CELLS, 1e-9)
    dims = np.minimum(np.floor(size / h).astype(np.int64) + 1, _MAX_GRID_CELLS)
    while np.prod(dims) > _MAX_GRID_CELLS:  # flat meshes: keep the grid within budget
        h *= 1.26
        dims = np.floor(size / h).astype(np.int64) + 1
    return h


def _nearest_grid(p, v, f, *, kernel=None):
    """Compiled exact search in a uniform grid of the triangles of ``(v, f)``.

    ``kernel``: a build of ``_grid_nearest`` (default :func:`_grid_kernel`'s choice).
    Returns the squared distance and the nearest face of every point.
    """
    from meshsmooth.metrics.distance_kernels import build_triangle_grid, triangle_soup

    tris, boxes, ext, lo, hi = triangle_soup(np.ascontiguousarray(v), np.ascontiguousarray(f))
    h = _grid_cell_size(ext, lo, hi)
    # Offset the grid from the mesh's own lattice (marching-cubes vertices sit on
    # voxel planes), so fewer triangles straddle cell walls.
    origin = lo - 0.37 * h
    dims = np.floor((hi - origin) / h).astype(np.int64) + 1
    indptr, items, _ = build_triangle_grid(tris, origin, h, dims)
    kernel = kernel or _grid_kernel()
    return kernel(p, tris, boxes, indptr, items, origin, h, dims)


def _nearest_kdtree(p, tris, k):
    """NumPy/scipy exact search: k-d tree over centroids, refined until exact."""
    from scipy.spatial import cKDTree

    nearest = _nearest_numpy
    m = len(tris)
    cent = tris.mean(axis=1)
    r_max = float(np.sqrt(((tris - cent[:, None, :]) ** 2).sum(axis=2)).max())
    tree = cKDTree(cent)
    best = np.full(len(p), np.inf)
    arg = np.full(len(p), -1, np.int64)
    todo = np.arange(len(p))
    kk = int(min(k, m))
    while todo.size:
        dk, idx = tree.query(p[todo], k=kk, workers=-1)
        if kk == 1:
            dk, idx = dk[:, None], idx[:, None]
        d2, a = nearest(p[todo], tris, np.ascontiguousarray(idx, dtype=np.int64))
        better = d2 < best[todo]
        best[todo[better]] = d2[better]
        arg[todo[better]] = a[better]
        if kk >= m:
            break
        # Exact once no triangle outside the k candidates can be nearer.
        unresolved = dk[:, -1] - r_max < np.sqrt(best[todo])
        todo = todo[unresolved]
        if kk >= 64 and todo.size:
            _resolve_by_ball(p, todo, tree, tris, r_max, best, arg, nearest)
            break
        kk = int(min(kk * 4, m))
    return best, arg


def _resolve_by_ball(p, todo, tree, tris, r_max, best, arg, nearest):
    """Exact search for the last points: every triangle with centroid within u + r_max."""
    radius = np.sqrt(best[todo]) + r_max
    lists = tree.query_ball_point(p[todo], radius, workers=-1)
    width = max(len(x) for x in lists)
    cand = np.full((len(todo), width), -1, np.int64)
    for row, x in enumerate(lists):
        cand[row, : len(x)] = x
    d2, a = nearest(p[todo], tris, cand)
    better = d2 < best[todo]
    best[todo[better]] = d2[better]
    arg[todo[better]] = a[better]


@dataclass(frozen=True)
class SurfaceDeviation:
    """Point-to-surface distances both ways between meshes A and B.

    Attributes
    ----------
    a_to_b : (n_a,) float
        Distance from each vertex of A to the surface of B, mm.
    b_to_a : (n_b,) float
        Distance from each vertex of B to the surface of A, mm.
    """

    a_to_b: np.ndarray
    b_to_a: np.ndarray

    def summary(self) -> dict:
        """Symmetric and directed deviation figures, mm, as Python floats.

        Keys: ``hausdorff_mm``, ``hd95_mm`` (pooled convention),
        ``hd95_directed_max_mm``, ``mean_mm`` (pooled, ASSD), ``rms_mm``,
        ``max_a_to_b_mm``, ``max_b_to_a_mm``, ``mean_a_to_b_mm``,
        ``mean_b_to_a_mm``. See the module docstring for the conventions.
        """
        pooled = np.concatenate([self.a_to_b, self.b_to_a])
        return {
            "hausdorff_mm": float(pooled.max()),
            "hd95_mm": float(np.percentile(pooled, 95)),
            "hd95_directed_max_mm": float(max(np.percentile(self.a_to_b, 95), np.percentile(self.b_to_a, 95))),
            "mean_mm": float(pooled.mean()),
            "rms_mm": float(np.sqrt(np.mean(pooled**2))),
            "max_a_to_b_mm": float(self.a_to_b.max()),
            "max_b_to_a_mm": float(self.b_to_a.max()),
            "mean_a_to_b_mm": float(self.a_to_b.mean()),
            "mean_b_to_a_mm": float(self.b_to_a.mean()),
        }


def compute_deviation(
    vertices_a: np.ndarray, faces_a: np.ndarray, vertices_b: np.ndarray, faces_b: np.ndarray, *, backend: str = "auto"
) -> SurfaceDeviation:
    """Exact vertex-to-surface distances from A to B and from B to A.

    Parameters
    ----------
    vertices_a, vertices_b : (n_a, 3), (n_b, 3) float
        mm, in the same frame.
    faces_a, faces_b : (m_a, 3), (m_b, 3) int
        Both non-empty.
    backend : {"auto", "numba", "numpy"}, default: "auto"

    Returns
    -------
    SurfaceDeviation
        Use ``.summary()`` for Hausdorff, HD95 and mean deviation in mm.
    """
    va, fa = _as_arrays(vertices_a, faces_a)
    vb, fb = _as_arrays(vertices_b, faces_b)
    for name, v, f in (("A", va, fa), ("B", vb, fb)):
        if len(f) == 0 or len(v) == 0:
            raise MeshError(f"mesh {name} has {len(v)} vertices and {len(f)} faces; both meshes need at least one face")
    ab = compute_point_to_surface_distances(va, vb, fb, backend=backend)
    ba = compute_point_to_surface_distances(vb, va, fa, backend=backend)
    return SurfaceDeviation(a_to_b=ab, b_to_a=ba)
