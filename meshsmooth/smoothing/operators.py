"""Sparse mesh operators, built once per mesh and reused across smoothing parameters.

A :class:`MeshOperator` holds the vertex adjacency of a triangle mesh as CSR
(``indptr``, ``indices``), the neighbour weights (uniform or cotangent), the
per-vertex boundary classification and a digest of the faces. Every smoother of
:mod:`meshsmooth.smoothing.methods` accepts one through ``operator=``, so an app or a
parameter sweep pays for the construction once.

Conventions
-----------
- Degree counts *unique* edges: an edge shared by two faces (or listed twice) is
  one neighbour. Duplicate faces and non-manifold edges never double-count.
- Rows are row-normalised when applied (``W = D^-1 A``). A vertex with no
  neighbours (isolated) has an empty row and never moves; there is no 0/0.
- Open boundaries (edges used by one face): with ``boundary="curve"`` (default)
  a boundary vertex with exactly two boundary edges smooths along the boundary
  curve only (its two boundary neighbours, uniform weights), like VTK's
  ``BoundarySmoothingOn``; one with any other number of boundary edges (a
  corner of a fan, a pinch point) is fixed. ``boundary="fixed"`` fixes every
  boundary vertex; ``boundary="free"`` treats boundary vertices like interior
  ones (the surface then shrinks from its rim).
- Non-manifold vertices (on an edge used by three or more faces, as marching
  cubes emits where voxels touch along an edge) smooth with all their unique
  neighbours; trimesh's face-based Laplacian corrupts them, this one does not.
- Cotangent weights ``w_ij = (cot a_ij + cot b_ij) / 2`` use each angle's
  cotangent clamped to ``[0, COT_MAX]``: an obtuse angle (negative cotangent)
  contributes nothing instead of a negative weight, which would make the
  operator non-positive and let iterations blow up; a near-zero angle of a
  sliver triangle is capped at ``COT_MAX`` (cot of 1 degree). The weights are
  computed once from the vertex positions given to :func:`build_operator`.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from meshsmooth.core import kernels as _kernels
from meshsmooth.core.errors import MeshError, ParameterError
from meshsmooth.core.mesh import as_vertices

__all__ = [
    "MeshOperator",
    "build_operator",
    "digest_faces",
    "unique_edges",
    "find_boundary_vertices",
    "compute_cotangent_weights",
    "adjacency_matrix",
    "laplacian_matrix",
    "BOUNDARY_POLICIES",
    "WEIGHT_SCHEMES",
    "COT_MAX",
]

BOUNDARY_POLICIES = ("curve", "fixed", "free")
WEIGHT_SCHEMES = ("uniform", "cotangent")
COT_MAX = float(1.0 / np.tan(np.radians(1.0)))


def digest_faces(faces: np.ndarray, n_vertices: int) -> str:
    """Hex digest (blake2b, 16 bytes) of the face array and vertex count; a cache key."""
    f = np.ascontiguousarray(faces, dtype=np.int64)
    h = hashlib.blake2b(digest_size=16)
    h.update(np.int64(n_vertices).tobytes())
    h.update(np.int64(f.shape[0]).tobytes())
    h.update(memoryview(f).cast("B"))  # no copy of a large face array
    return h.hexdigest()


@dataclass(frozen=True, eq=False)
class MeshOperator:
    """Adjacency, weights and boundary classification of one triangle mesh.

    Attributes
    ----------
    n_vertices : int
    indptr : (n + 1,) int64
        CSR row pointers.
    indices : (nnz,) int32
        Neighbours of each vertex (sorted, unique), after the boundary policy:
        a boundary vertex smoothing along its curve keeps only its two boundary
        neighbours; a fixed vertex has an empty row.
    weights : (nnz,) float64 or None
        Row-normalised neighbour weights; None for uniform weights (1 / degree),
        which the kernels apply without storing them.
    boundary : (n,) bool
        Vertices on an open boundary (incident to an edge used by one face).
    nonmanifold : (n,) bool
        Vertices on an edge used by three or more faces.
    fixed : (n,) bool
        Vertices the boundary policy keeps in place (empty rows that had neighbours).
    faces : (m, 3) int64
        The faces it was built from (the caller's array where that was already
        contiguous int64: not a copy, so it must not be modified afterwards).
    digest : str
        :func:`digest_faces` of ``faces``, computed on first
        use (hashing a 2M-face array costs as much as building the adjacency).
    scheme : str
        ``"uniform"`` or ``"cotangent"``.
    boundary_policy : str
        ``"curve"``, ``"fixed"`` or ``"free"``.
    full_indptr, full_indices : CSR of the unrestricted adjacency (every unique
        neighbour), used by methods that need the whole 1-ring (bilateral, curvature).
    """

    n_vertices: int
    indptr: np.ndarray
    indices: np.ndarray
    weights: np.ndarray | None
    boundary: np.ndarray
    nonmanifold: np.ndarray
    fixed: np.ndarray
    faces: np.ndarray = field(repr=False)
    scheme: str = "uniform"
    boundary_policy: str = "curve"
    full_indptr: np.ndarray = field(default=None, repr=False)
    full_indices: np.ndarray = field(default=None, repr=False)

    @cached_property
    def digest(self) -> str:
        return digest_faces(self.faces, self.n_vertices)

    @property
    def nnz(self) -> int:
        return int(self.indices.shape[0])

    @property
    def degree(self) -> np.ndarray:
        """(n,) int64: number of smoothing neighbours per vertex (0: the vertex never moves)."""
        return np.diff(self.indptr)

    @property
    def rows(self) -> np.ndarray:
        """(nnz,) int64: the row (vertex) of every CSR entry."""
        return np.repeat(np.arange(self.n_vertices, dtype=np.int64), self.degree)

    def matches(self, vertices: np.ndarray, faces: np.ndarray | None = None) -> bool:
        """True if the operator fits ``vertices`` (count) and, if given, ``faces`` (digest)."""
        if len(vertices) != self.n_vertices:
            return False
        return faces is None or digest_faces(faces, len(vertices)) == self.digest

    def with_row_weights(self, entry_weights: np.ndarray) -> np.ndarray:
        """Row-normalise raw per-entry weights ``(nnz,)``; rows summing to 0 stay 0."""
        w = np.asarray(entry_weights, dtype=np.float64)
        if self.weights is not None:
            w = w * self.weights
        sums = np.bincount(self.rows, weights=w, minlength=self.n_vertices)
        inv = np.where(sums > 0, 1.0 / np.where(sums > 0, sums, 1.0), 0.0)
        return w * np.repeat(inv, self.degree)


def _validate_faces(faces, n_vertices: int) -> np.ndarray:
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3:
        raise MeshError(f"faces must have shape (m, 3) (triangles), got {f.shape}")
    if not np.issubdtype(f.dtype, np.integer):
        raise MeshError(f"faces must be integers, got dtype {f.dtype}")
    f = np.ascontiguousarray(f, dtype=np.int64)
    if f.size:
        lo, hi = _kernels.index_range(f)
        if lo < 0 or hi >= n_vertices:
            raise MeshError(f"face indices must lie in [0, {n_vertices - 1}], got range [{lo}, {hi}]")
    return f


def _validate_vertices(vertices) -> np.ndarray:
    return as_vertices(vertices)


def unique_edges(faces: np.ndarray, n_vertices: int | None = None) -> np.ndarray:
    """Unique undirected edges ``(e, 2) int64`` with ``i < j``, sorted.

    Built from one int64 key per edge (``i * n + j``) and :func:`numpy.unique`,
    so duplicate faces and opposite windings collapse to one edge.
    """
    f = np.asarray(faces, dtype=np.int64)
    n = int(n_vertices) if n_vertices is not None else (int(f.max()) + 1 if f.size else 0)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e = np.sort(e, axis=1)
    e = e[e[:, 0] != e[:, 1]]
    key = np.unique(e[:, 0] * np.int64(n) + e[:, 1])
    return np.stack([key // n, key % n], axis=1)


def find_boundary_vertices(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """(n,) bool: vertices incident to an edge used by exactly one face (an open boundary)."""
    f = _validate_faces(faces, int(n_vertices))
    indptr, indices, counts = _kernels.build_adjacency(f, int(n_vertices))
    rows = np.repeat(np.arange(int(n_vertices)), np.diff(indptr))
    out = np.zeros(int(n_vertices), bool)
    out[rows[counts == 1]] = True
    return out


def _face_cotangents(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m, 3) cotangent of the angle at each corner of each face (unclamped)."""
    p = vertices[faces]  # (m, 3 corners, 3 xyz)
    cots = np.empty((len(faces), 3))
    for c in range(3):
        a = p[:, (c + 1) % 3] - p[:, c]
        b = p[:, (c + 2) % 3] - p[:, c]
        dot = np.einsum("ij,ij->i", a, b)
        cross = np.linalg.norm(np.cross(a, b), axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            cots[:, c] = dot / cross
    # Degenerate (zero-area) faces: no information, no weight.
    cots[~np.isfinite(cots)] = 0.0
    return cots


def compute_cotangent_weights(
    vertices: np.ndarray, faces: np.ndarray, indptr: np.ndarray, indices: np.ndarray
) -> np.ndarray:
    """Clamped cotangent weights aligned with a CSR structure.

    Parameters
    ----------
    vertices : (n, 3) float
        Positions in mm (any frame; the weights are dimensionless).
    faces : (m, 3) int
    indptr, indices : CSR of the unique adjacency (rows sorted), see
        :func:`meshsmooth.core.kernels.build_adjacency`.

    Returns
    -------
    (nnz,) float64
        ``(cot a + cot b) / 2`` per directed entry (i, j), each cotangent
        clamped to ``[0, COT_MAX]``; an edge of one face gets half its one
        cotangent. Not row-normalised.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n = len(v)
    cot = np.clip(_face_cotangents(v, f), 0.0, COT_MAX)
    # The angle at corner c is opposite edge (c+1, c+2); it weights both directions.
    i = np.concatenate([f[:, 1], f[:, 2], f[:, 0], f[:, 2], f[:, 0], f[:, 1]])
    j = np.concatenate([f[:, 2], f[:, 0], f[:, 1], f[:, 1], f[:, 2], f[:, 0]])
    w = 0.5 * np.concatenate([cot[:, 0], cot[:, 1], cot[:, 2], cot[:, 0], cot[:, 1], cot[:, 2]])
    keep = i != j
    rows = np.repeat(np.arange(n, dtype=np.int64), np.diff(indptr))
    csr_key = rows * n + indices.astype(np.int64)  # globally sorted: rows ascending, cols sorted
    pos = np.searchsorted(csr_key, i[keep] * n + j[keep])
    return np.bincount(pos, weights=w[keep], minlength=len(indices)).astype(np.float64)


def _boundary_curve_vertices(v, indices, r, boundary_mask, is_b_entry, corner_angle) -> np.ndarray:
    """(n,) bool: boundary vertices with exactly two boundary edges whose boundary
    curve turns by at most ``corner_angle`` degrees there (the others are corners).

    ``r`` is the row of every CSR entry of ``indices``; ``is_b_entry`` flags the
    entries that are boundary edges (one face)."""
    n = len(boundary_mask)
    n_bedges = np.bincount(r[is_b_entry], minlength=n)
    curve = boundary_mask & (n_bedges == 2)
    cv = np.flatnonzero(curve)
    if len(cv):
        # The two boundary neighbours of each curve vertex, in CSR order.
        nb = indices[curve[r] & is_b_entry].reshape(-1, 2).astype(np.int64)
        d1 = v[cv] - v[nb[:, 0]]
        d2 = v[nb[:, 1]] - v[cv]
        n1 = np.linalg.norm(d1, axis=1)
        n2 = np.linalg.norm(d2, axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            cosang = np.einsum("ij,ij->i", d1, d2) / (n1 * n2)
        # Either order of the pair gives the same turning angle (0: straight through).
        turn = np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0)))
        turn = np.where(np.isfinite(cosang), turn, 0.0)
        curve[cv[turn > float(corner_angle)]] = False
    return curve


def _row_normalized(raw_w, s_indptr, n: int) -> np.ndarray:
    """CSR weights ``raw_w`` scaled so that every non-empty row sums to 1; a row whose
    weights sum to 0 or less takes uniform weights."""
    sdeg = np.diff(s_indptr)
    nonempty = sdeg > 0
    sums = np.bincount(np.repeat(np.arange(n), sdeg), weights=raw_w, minlength=n)
    inv = np.where(sums > 0, 1.0 / np.where(sums > 0, sums, 1.0), 0.0)
    norm_w = raw_w * np.repeat(inv, sdeg)
    # A row whose cotangents all clamp to 0 (every opposite angle obtuse) would
    # freeze its vertex; fall back to uniform weights on that row.
    dead = nonempty & (sums <= 0)
    if dead.any():
        rr = np.repeat(np.arange(n), sdeg)
        norm_w = np.where(dead[rr], np.repeat(1.0 / np.maximum(sdeg, 1), sdeg), norm_w)
    return norm_w


def build_operator(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    weights: str = "uniform",
    boundary: str = "curve",
    corner_angle: float = 15.0,
) -> MeshOperator:
    """Build the smoothing operator of a triangle mesh.

    Parameters
    ----------
    vertices : (n, 3) float
        Vertex positions in world mm (used only for cotangent weights).
    faces : (m, 3) int
        Triangles indexing ``vertices``.
    weights : {"uniform", "cotangent"}, default: "uniform"
        Neighbour weights; see the module notes for the cotangent clamping.
    boundary : {"curve", "fixed", "free"}, default: "curve"
        How open-boundary vertices smooth (module notes).
    corner_angle : float, default: 15
        Degrees, in [0, 180]. With ``boundary="curve"``, a boundary vertex
        where the boundary curve turns by more than this stays fixed (as VTK's
        ``EdgeAngle``), so the corners of an open sheet are kept.

    Returns
    -------
    MeshOperator

    Raises
    ------
    ParameterError
        For an unknown ``weights`` or ``boundary``.
    MeshError
        For malformed arrays.
    """
    if weights not in WEIGHT_SCHEMES:
        raise ParameterError(f"weights must be one of {WEIGHT_SCHEMES}, got {weights!r}")
    if boundary not in BOUNDARY_POLICIES:
        raise ParameterError(f"boundary must be one of {BOUNDARY_POLICIES}, got {boundary!r}")
    if not (0.0 <= float(corner_angle) <= 180.0):
        raise ParameterError(f"corner_angle must be in [0, 180] degrees, got {corner_angle!r}")
    v = _validate_vertices(vertices)
    n = len(v)
    f = _validate_faces(faces, n)
    # counts is None where the build proved every edge has two faces (closed, oriented).
    indptr, indices, counts = _kernels.build_adjacency(f, n, closed_counts=False)
    deg = np.diff(indptr)
    rows = None

    def entry_rows():
        nonlocal rows
        if rows is None:
            rows = np.repeat(np.arange(n, dtype=np.int64), deg)
        return rows

    def rows_of(entry_mask):
        # Row of each flagged entry without materialising the (nnz,) row array.
        pos = np.flatnonzero(entry_mask)
        return np.searchsorted(indptr, pos, side="right") - 1

    boundary_mask = np.zeros(n, bool)
    nonmanifold = np.zeros(n, bool)
    if counts is not None:
        is_b_entry = counts == 1
        boundary_mask[rows_of(is_b_entry)] = True
        nonmanifold[rows_of(counts > 2)] = True

    raw_w = None
    if weights == "cotangent":
        raw_w = compute_cotangent_weights(v, f, indptr, indices)

    fixed = np.zeros(n, bool)
    s_indptr, s_indices = indptr, indices
    if boundary_mask.any() and boundary != "free":
        r = entry_rows()
        if boundary == "fixed":
            keep = ~boundary_mask[r]
            fixed = boundary_mask.copy()
        else:
            curve = _boundary_curve_vertices(v, indices, r, boundary_mask, is_b_entry, corner_angle)
            fixed = boundary_mask & ~curve
            keep = np.where(boundary_mask[r], curve[r] & is_b_entry, True)
        s_indices = indices[keep]
        s_indptr = np.zeros(n + 1, np.int64)
        np.cumsum(np.bincount(r[keep], minlength=n), out=s_indptr[1:])
        if raw_w is not None:
            # Along a boundary curve the cotangent of a one-sided edge means little:
            # those two neighbours are weighted equally.
            raw_w = np.where(boundary_mask[r], 1.0, raw_w)[keep]

    norm_w = None if raw_w is None else _row_normalized(raw_w, s_indptr, n)

    return MeshOperator(
        n_vertices=n,
        indptr=s_indptr,
        indices=s_indices,
        weights=norm_w,
        boundary=boundary_mask,
        nonmanifold=nonmanifold,
        fixed=fixed,
        faces=f,
        scheme=weights,
        boundary_policy=boundary,
        full_indptr=indptr,
        full_indices=indices,
    )


def adjacency_matrix(operator: MeshOperator):
    """The operator's (unnormalised, 0/1) smoothing adjacency as a scipy CSR matrix (n x n)."""
    import scipy.sparse as sp

    n = operator.n_vertices
    return sp.csr_matrix((np.ones(operator.nnz), operator.indices, operator.indptr), shape=(n, n))


def laplacian_matrix(operator: MeshOperator):
    """Row-normalised averaging matrix ``W`` (scipy CSR, n x n) of the operator.

    ``W @ x`` is the weighted neighbour average; the umbrella Laplacian is
    ``W - I`` on rows with neighbours (empty rows: zero, never NaN).
    """
    import scipy.sparse as sp

    n = operator.n_vertices
    if operator.weights is None:
        deg = operator.degree
        data = np.repeat(1.0 / np.maximum(deg, 1), deg)
    else:
        data = operator.weights
    return sp.csr_matrix((data, operator.indices, operator.indptr), shape=(n, n))
