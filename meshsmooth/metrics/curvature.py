"""Discrete mean and Gaussian curvature of a triangle mesh (Meyer et al. 2003).

Inputs are ``vertices (n, 3) float`` in world millimetres and ``faces (m, 3) int``;
curvatures come out per vertex, mean curvature ``H`` in 1/mm and Gaussian
curvature ``K`` in 1/mm^2. Everything is vectorised (``np.bincount``), with no
Python loop over vertices or faces.

Definitions
-----------
mixed area ``A_i`` (mm^2)
    Meyer's mixed Voronoi area: for each face not obtuse, the Voronoi share
    ``(|x_i x_j|^2 cot(k) + |x_i x_k|^2 cot(j)) / 8`` of its corner ``i``; for an
    obtuse face, half its area to the obtuse corner and a quarter to each other
    corner. The areas of all vertices sum to the surface area.
mean curvature ``H`` (1/mm)
    ``H_i = (L_i . n_i) / 2`` with the cotangent Laplace-Beltrami vector
    ``L_i = 1/(2 A_i) sum_j (cot a_ij + cot b_ij) (x_i - x_j)`` and ``n_i`` the
    unit area-weighted vertex normal. ``H = (k1 + k2) / 2`` and ``H = +1/R`` on a
    sphere of radius ``R`` whose faces point outward (negative where the surface
    is concave seen from outside).
Gaussian curvature ``K`` (1/mm^2)
    ``K_i = (2 pi - sum of the corner angles at i) / A_i`` (angle defect over the
    mixed area); ``K = 1/R^2`` on a sphere.
boundary vertices
    Vertices whose fan of faces does not close up: on a boundary edge (one face),
    on a non-manifold edge (three or more faces), or on an edge where the two
    faces disagree in orientation. Neither H nor K is meaningful there (the
    operators assume a closed one-ring); they are returned as NaN and flagged in
    :attr:`Curvature.boundary`. Vertices used by no face, or whose faces all have
    zero area, are NaN too.

References
----------
M. Meyer, M. Desbrun, P. Schroeder, A. H. Barr, "Discrete Differential-Geometry
Operators for Triangulated 2-Manifolds", Visualization and Mathematics III, 2003,
pp. 35-57. doi:10.1007/978-3-662-05105-4_2
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from meshsmooth.core.compiled import numba_selected
from meshsmooth.metrics.quality import (
    DEGENERATE_RTOL,
    FaceGeometry,
    _as_arrays,
    compute_face_geometry,
    compute_triangle_quality,
)

__all__ = [
    "Curvature",
    "compute_curvature",
    "compute_curvature_and_quality",
    "compute_mean_curvature",
    "compute_gaussian_curvature",
    "compute_mixed_areas",
    "compute_angle_defects",
    "compute_vertex_normals",
    "find_boundary_vertices",
    "compute_total_gaussian_curvature",
]


@dataclass(frozen=True)
class Curvature:
    """Per-vertex curvature of a mesh.

    Attributes
    ----------
    mean : (n,) float
        Mean curvature H, 1/mm (NaN at boundary / unused vertices).
    gaussian : (n,) float
        Gaussian curvature K, 1/mm^2 (NaN at boundary / unused vertices).
    mixed_area : (n,) float
        Mixed Voronoi area of each vertex, mm^2.
    angle_defect : (n,) float
        ``2 pi - sum of corner angles``, radians (defined at every vertex).
    normals : (n, 3) float
        Unit area-weighted vertex normals (zero where undefined).
    boundary : (n,) bool
        Vertices whose one-ring is not a closed, consistently oriented fan.
    """

    mean: np.ndarray
    gaussian: np.ndarray
    mixed_area: np.ndarray
    angle_defect: np.ndarray
    normals: np.ndarray
    boundary: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        """(n,) bool: vertices with meaningful (finite) H and K."""
        return np.isfinite(self.mean) & np.isfinite(self.gaussian)


def _geometry(vertices, faces, geometry, backend="auto"):
    v, f = _as_arrays(vertices, faces)
    g = geometry if geometry is not None else compute_face_geometry(v, f, backend=backend)
    if len(g.double_areas) != len(f):
        raise ValueError(f"geometry was computed for {len(g.double_areas)} faces, but faces has {len(f)}")
    return v, f, g


def _scatter(f, values, n):
    """Sum per-corner ``values (m, 3)`` onto the vertices ``f (m, 3)``."""
    return np.bincount(f.ravel(), weights=np.asarray(values, np.float64).ravel(), minlength=n)


def compute_mixed_areas(vertices: np.ndarray, faces: np.ndarray, *, geometry: FaceGeometry | None = None) -> np.ndarray:
    """Meyer's mixed Voronoi area of every vertex.

    Returns
    -------
    (n,) float
        mm^2; sums to the total surface area; 0 for unused vertices.
    """
    v, f, g = _geometry(vertices, faces, geometry)
    sq = g.edge_lengths**2
    cot = g.cotangents
    area = g.areas
    # Voronoi share of corner k: edges k-(k+1) (opposite k+2) and k-(k+2) (opposite k+1).
    vor = (sq[:, [2, 0, 1]] * cot[:, [2, 0, 1]] + sq[:, [1, 2, 0]] * cot[:, [1, 2, 0]]) / 8.0
    obtuse_corner = g.corner_dots < 0
    obtuse_face = obtuse_corner.any(axis=1)
    share = np.where(obtuse_corner, 0.5 * area[:, None], 0.25 * area[:, None])
    corner_area = np.where(obtuse_face[:, None], share, vor)
    return _scatter(f, corner_area, len(v))


def compute_angle_defects(
    vertices: np.ndarray, faces: np.ndarray, *, geometry: FaceGeometry | None = None
) -> np.ndarray:
    """Angle defect ``2 pi - sum of corner angles`` at every vertex, radians.

    On a closed mesh the defects sum to ``2 pi chi`` (discrete Gauss-Bonnet) to
    rounding error. Unused vertices get ``2 pi``.
    """
    v, f, g = _geometry(vertices, faces, geometry)
    return 2.0 * np.pi - _scatter(f, g.angles, len(v))


def compute_vertex_normals(
    vertices: np.ndarray, faces: np.ndarray, *, geometry: FaceGeometry | None = None
) -> np.ndarray:
    """Unit area-weighted vertex normals.

    Returns
    -------
    (n, 3) float
        Normalised sum of the incident faces' area-weighted normals; outward on
        an outward mesh; zero rows where the sum vanishes.
    """
    v, f, g = _geometry(vertices, faces, geometry)
    weighted = g.normals * g.double_areas[:, None]
    acc = np.stack(
        [np.bincount(f.ravel(), weights=np.repeat(weighted[:, d], 3), minlength=len(v)) for d in range(3)], axis=1
    )
    norm = np.sqrt(np.einsum("ij,ij->i", acc, acc))
    out = np.zeros_like(acc)
    ok = norm > 0
    out[ok] = acc[ok] / norm[ok, None]
    return out


def find_boundary_vertices(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """Vertices whose one-ring fan is not closed and consistently oriented.

    A directed half-edge ``a -> b`` is *matched* when exactly one face holds it
    and exactly one face holds ``b -> a``. Both endpoints of every unmatched
    half-edge are flagged: boundary edges, non-manifold edges and edges across
    which the orientation flips.

    Returns
    -------
    (n_vertices,) bool
    """
    f = np.asarray(faces, dtype=np.int64)
    flags = np.zeros(int(n_vertices), dtype=bool)
    if len(f) == 0:
        return flags
    a = f.ravel()
    b = f[:, [1, 2, 0]].ravel()
    n = np.int64(n_vertices)
    fwd = a * n + b
    order = np.argsort(fwd, kind="stable")
    sk = fwd[order]
    # Multiplicity of each directed half-edge, and of its reverse.
    uniq, first, counts = np.unique(sk, return_index=True, return_counts=True)
    mult = np.empty(len(sk), np.int64)
    mult[order] = np.repeat(counts, counts)
    rev = b * n + a
    pos = np.searchsorted(uniq, rev)
    pos_c = np.minimum(pos, len(uniq) - 1)
    rev_count = np.where(uniq[pos_c] == rev, counts[pos_c], 0)
    bad = (mult != 1) | (rev_count != 1)
    flags[a[bad]] = True
    flags[b[bad]] = True
    return flags


def compute_curvature(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    geometry: FaceGeometry | None = None,
    boundary: np.ndarray | None = None,
    backend: str = "auto",
) -> Curvature:
    """Mean and Gaussian curvature at every vertex (Meyer et al. 2003).

    Parameters
    ----------
    vertices : (n, 3) float
        World mm.
    faces : (m, 3) int
        Wound counter-clockwise seen from outside (the sign of H follows the
        winding: H > 0 on convex parts of an outward mesh).
    geometry : FaceGeometry, optional
        From :func:`meshsmooth.metrics.quality.compute_face_geometry` on the same arrays,
        to share the per-face work with the quality measures.
    boundary : (n,) bool, optional
        :func:`find_boundary_vertices` of the same faces (it depends on the faces
        only), to share it between meshes with the same connectivity.
    backend : {"auto", "numba", "numpy"}, default: "auto"
        ``"auto"``: where numba imports and no ``geometry`` is given, one compiled
        pass over the faces (recomputing the per-face terms on the fly is faster
        than reading them back at 1M vertices); else ``np.bincount`` sums over
        ``geometry``. Both give the same values to rounding.

    Returns
    -------
    Curvature
        H (1/mm), K (1/mm^2), mixed areas (mm^2), angle defects, vertex normals
        and the boundary flags. See the module docstring for the definitions.
    """
    use_numba = numba_selected(backend)
    boundary = _checked_boundary(boundary, len(vertices))
    if use_numba and geometry is None:
        return _curvature_numba(vertices, faces, boundary, False)[0]
    else:
        v, f, g = _geometry(vertices, faces, geometry, backend)
        n = len(v)
        area = compute_mixed_areas(v, f, geometry=g)
        defect = compute_angle_defects(v, f, geometry=g)
        normals = compute_vertex_normals(v, f, geometry=g)
        # Cotangent Laplacian: the edge opposite corner k, between corners k+1 and
        # k+2, carries cot(k) (the other half comes from the face across the edge).
        lap = np.zeros((n, 3))
        flat_a = f[:, [1, 2, 0]]
        flat_b = f[:, [2, 0, 1]]
        for d in range(3):
            diff = (v[flat_a, d] - v[flat_b, d]) * g.cotangents
            lap[:, d] = np.bincount(flat_a.ravel(), weights=diff.ravel(), minlength=n) - np.bincount(
                flat_b.ravel(), weights=diff.ravel(), minlength=n
            )
        if boundary is None:
            boundary = find_boundary_vertices(f, n)
    ok = (area > 0) & ~boundary
    mean = np.full(n, np.nan)
    gauss = np.full(n, np.nan)
    mean[ok] = np.einsum("ij,ij->i", lap[ok], normals[ok]) / (4.0 * area[ok])
    gauss[ok] = defect[ok] / area[ok]
    return Curvature(
        mean=mean, gaussian=gauss, mixed_area=area, angle_defect=defect, normals=normals, boundary=boundary
    )


def _checked_boundary(boundary, n):
    if boundary is None:
        return None
    boundary = np.asarray(boundary, dtype=bool)
    if boundary.shape != (n,):
        raise ValueError(f"boundary must have shape ({n},) (one flag per vertex), got {boundary.shape}")
    return boundary


def _curvature_numba(vertices, faces, boundary, with_quality):
    """The compiled :func:`compute_curvature`; with ``with_quality`` also the
    aspect ratio and minimum angle of every face from the same pass (the values of
    :func:`meshsmooth.metrics.quality.compute_triangle_quality`), else None for them."""
    from meshsmooth.metrics.kernels import curvature_finish, curvature_sums, open_fan_vertices

    v, f = _as_arrays(vertices, faces)
    vc, fc = np.ascontiguousarray(v), np.ascontiguousarray(f)
    area, angle_sum, nsum, lap, ar, amin, _ = curvature_sums(vc, fc, DEGENERATE_RTOL, with_quality, True)
    if boundary is None:
        boundary = open_fan_vertices(fc, len(v))
    mean, gauss, defect, normals = curvature_finish(area, angle_sum, nsum, lap, boundary)
    curv = Curvature(
        mean=mean, gaussian=gauss, mixed_area=area, angle_defect=defect, normals=normals, boundary=boundary
    )
    return (curv, ar, amin) if with_quality else (curv, None, None)


def compute_curvature_and_quality(
    vertices: np.ndarray, faces: np.ndarray, *, boundary: np.ndarray | None = None, backend: str = "auto"
):
    """:func:`compute_curvature` and :func:`meshsmooth.metrics.quality.compute_triangle_quality` together.

    The compiled path computes both in one pass over the faces (the per-face
    terms they share are computed once); the NumPy path calls the two functions.
    Same values either way.

    Returns
    -------
    curvature : Curvature
    aspect_ratio : (m,) float
    min_angle : (m,) float
        Degrees.
    """
    if numba_selected(backend):
        return _curvature_numba(vertices, faces, _checked_boundary(boundary, len(vertices)), True)
    ar, amin = compute_triangle_quality(vertices, faces, backend=backend)
    return compute_curvature(vertices, faces, boundary=boundary, backend=backend), ar, amin


def compute_mean_curvature(
    vertices: np.ndarray, faces: np.ndarray, *, geometry: FaceGeometry | None = None, backend: str = "auto"
) -> np.ndarray:
    """Mean curvature H at every vertex, 1/mm (NaN at boundary vertices).

    See :func:`compute_curvature`.
    """
    return compute_curvature(vertices, faces, geometry=geometry, backend=backend).mean


def compute_gaussian_curvature(
    vertices: np.ndarray, faces: np.ndarray, *, geometry: FaceGeometry | None = None, backend: str = "auto"
) -> np.ndarray:
    """Gaussian curvature K at every vertex, 1/mm^2 (NaN at boundary vertices).

    ``K_i = angle defect / mixed area``; see :func:`compute_curvature`.
    """
    return compute_curvature(vertices, faces, geometry=geometry, backend=backend).gaussian


def compute_total_gaussian_curvature(
    vertices: np.ndarray, faces: np.ndarray, *, geometry: FaceGeometry | None = None
) -> float:
    """Total Gaussian curvature by the discrete Gauss-Bonnet sum, radians.

    The sum of the angle defects over the vertices used by faces. On a closed
    mesh this equals ``2 pi chi`` (``4 pi`` for a sphere, 0 for a torus) to
    rounding error, whatever the geometry. On an open mesh it counts boundary
    vertices' defects as ``2 pi - angles`` too, and so is not a Gauss-Bonnet sum.
    """
    v, f, g = _geometry(vertices, faces, geometry)
    if len(f) == 0:
        return 0.0
    used = np.zeros(len(v), bool)
    used[f.ravel()] = True
    return float(compute_angle_defects(v, f, geometry=g)[used].sum())
