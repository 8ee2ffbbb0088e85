"""The triangle-mesh container and its topology checks.

A :class:`Mesh` is plain arrays: ``vertices (n, 3) float64`` in world millimetres
(RAS, as the NIfTI affine defines it) and ``faces (m, 3) int64`` indexing them,
wound counter-clockwise seen from outside (normals point outward, the signed
volume is positive).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from meshsmooth.core.compiled import numba_selected
from meshsmooth.core.errors import MeshError

__all__ = ["Mesh", "as_vertices", "validate_mesh_arrays", "edge_face_counts", "topology_report", "unique_rows"]


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh in world millimetres (RAS).

    Parameters
    ----------
    vertices : (n, 3) float
        Vertex positions in world millimetres, RAS frame.
    faces : (m, 3) int
        Vertex indices of each triangle, counter-clockwise seen from outside.
    name : str
        What the mesh is, e.g. ``"edema"`` or ``"whole_tumor"``.
    meta : dict
        Free-form provenance (label values, voxel count, voxel volume in mm^3...).
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str = "mesh"
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        v = np.asarray(self.vertices, dtype=np.float64)
        f = np.asarray(self.faces, dtype=np.int64)
        validate_mesh_arrays(v, f)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    def with_vertices(self, vertices: np.ndarray, **meta) -> Mesh:
        """Return a new mesh with the same faces and new vertex positions."""
        return replace(self, vertices=np.asarray(vertices, dtype=np.float64), meta={**self.meta, **meta})

    def to_trimesh(self):
        """Return a ``trimesh.Trimesh`` (no processing, no merging)."""
        import trimesh

        return trimesh.Trimesh(self.vertices, self.faces, process=False)


def as_vertices(vertices) -> np.ndarray:
    """``vertices`` as a float64 ``(n, 3)`` array of finite mm, or :class:`MeshError`."""
    try:
        v = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError):
        raise MeshError(
            f"vertices must be an (n, 3) array of coordinates in mm, got {type(vertices).__name__} that is not numeric"
        ) from None
    if v.ndim != 2 or v.shape[1] != 3:
        raise MeshError(f"vertices must have shape (n, 3), got {v.shape}")
    if not np.all(np.isfinite(v)):
        bad = int(np.count_nonzero(~np.isfinite(v).all(axis=1)))
        raise MeshError(f"{bad} vertices have NaN or infinite coordinates; expected finite mm")
    return v


def validate_mesh_arrays(vertices: np.ndarray, faces: np.ndarray) -> None:
    """Raise :class:`MeshError` unless the arrays form a usable triangle mesh.

    Checks shapes, finiteness of vertices and that face indices are in range.
    """
    as_vertices(vertices)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise MeshError(f"faces must have shape (m, 3) (triangles), got {faces.shape}")
    if faces.size:
        lo, hi = int(faces.min()), int(faces.max())
        if lo < 0 or hi >= len(vertices):
            raise MeshError(f"face indices must lie in [0, {len(vertices) - 1}], got range [{lo}, {hi}]")


def _sorted_edges(faces: np.ndarray) -> np.ndarray:
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return np.sort(e, axis=1)


def unique_rows(rows: np.ndarray, *, return_inverse: bool = False, return_counts: bool = False):
    """``np.unique(rows, axis=0)`` for small non-negative int arrays, via packed int64 keys.

    Much faster than ``axis=0`` (which sorts rows lexicographically); falls back
    to it when the packed key would overflow.
    """
    rows = np.asarray(rows, dtype=np.int64)
    k = rows.shape[1]
    base = int(rows.max()) + 1 if rows.size else 1
    if rows.size and base**k < 2**62:
        key = np.zeros(len(rows), dtype=np.int64)
        for j in range(k):
            key = key * base + rows[:, j]
        _, idx, inv, counts = np.unique(key, return_index=True, return_inverse=True, return_counts=True)
        out = [rows[idx]]
    else:
        out_u = np.unique(rows, axis=0, return_inverse=True, return_counts=True)
        out, inv, counts = [out_u[0]], out_u[1].ravel(), out_u[2]
    if return_inverse:
        out.append(inv.ravel())
    if return_counts:
        out.append(counts)
    return out[0] if len(out) == 1 else tuple(out)


def edge_face_counts(faces: np.ndarray):
    """Unique undirected edges and how many faces use each.

    Returns
    -------
    edges : (e, 2) int
        Sorted vertex pairs.
    counts : (e,) int
        Number of faces incident to each edge (2 for a closed manifold).
    """
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
    edges, counts = unique_rows(_sorted_edges(faces), return_counts=True)
    return edges, counts


def topology_report(faces: np.ndarray, n_vertices: int | None = None, *, backend: str = "auto") -> dict:
    """Watertightness and manifoldness of a triangle mesh.

    A mesh is *edge-manifold* when every edge has at most two faces, *closed*
    when every edge has exactly two, *consistently oriented* when each interior
    edge is traversed once in each direction, and *watertight* when it is closed
    and consistently oriented.

    ``backend`` ({"auto", "numba", "numpy"}): ``"auto"`` counts the edges around
    each vertex in a compiled pass where numba is in use and no face repeats a
    vertex, else sorts packed edge keys. Both give the same report.

    Returns
    -------
    dict
        ``watertight``, ``closed``, ``edge_manifold``, ``oriented`` (bool),
        ``boundary_edges``, ``nonmanifold_edges`` and ``euler_characteristic`` (int).
    """
    faces = np.asarray(faces, dtype=np.int64)
    nv = int(n_vertices) if n_vertices is not None else (int(faces.max()) + 1 if faces.size else 0)
    if len(faces) == 0:
        return {
            "watertight": False,
            "closed": False,
            "edge_manifold": True,
            "oriented": True,
            "boundary_edges": 0,
            "nonmanifold_edges": 0,
            "unused_vertices": nv,
            "euler_characteristic": 0,
        }
    nv = max(nv, int(faces.max()) + 1)
    if faces.min() >= 0 and _numba_topology_ok(faces, backend):
        from meshsmooth.core.mesh_kernels import topology_counts

        boundary, nonmanifold, oriented, used, n_edges = topology_counts(np.ascontiguousarray(faces), nv)
        return _topology_dict_counts(boundary, nonmanifold, oriented, used, nv, n_edges, len(faces))
    if nv * nv >= 2**62:
        return _topology_report_rows(faces, nv)
    # Sorted packed int64 edge keys: several times faster than np.unique on rows.
    a = faces.ravel()
    b = faces[:, [1, 2, 0]].ravel()
    directed = np.sort(a * nv + b)
    oriented = bool(np.all(directed[1:] != directed[:-1]))
    undirected = np.sort(np.minimum(a, b) * nv + np.maximum(a, b))
    starts = np.flatnonzero(np.r_[True, undirected[1:] != undirected[:-1]])
    counts = np.diff(np.r_[starts, len(undirected)])
    return _topology_dict(
        counts, oriented, int(np.count_nonzero(np.bincount(a, minlength=nv))), nv, len(starts), len(faces)
    )


def _numba_topology_ok(faces, backend) -> bool:
    """Whether the compiled count applies: numba in use and no face repeats a vertex
    (such faces count their edges differently, as the sorted keys do)."""
    return numba_selected(backend) and not np.any(
        (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    )


def _topology_dict(counts, oriented, used, nv, n_edges, n_faces) -> dict:
    return _topology_dict_counts(
        int(np.count_nonzero(counts == 1)), int(np.count_nonzero(counts > 2)), oriented, used, nv, n_edges, n_faces
    )


def _topology_dict_counts(boundary, nonmanifold, oriented, used, nv, n_edges, n_faces) -> dict:
    boundary, nonmanifold, used, n_edges = int(boundary), int(nonmanifold), int(used), int(n_edges)
    closed = boundary == 0 and nonmanifold == 0 and n_faces > 0
    return {
        "watertight": bool(closed and oriented),
        "closed": bool(closed),
        "edge_manifold": nonmanifold == 0,
        "oriented": bool(oriented),
        "boundary_edges": boundary,
        "nonmanifold_edges": nonmanifold,
        "unused_vertices": int(nv - used),
        "euler_characteristic": int(used - n_edges + n_faces),
    }


def _topology_report_rows(faces: np.ndarray, nv: int) -> dict:
    """The same report via row-wise unique (for vertex counts too large for packed keys)."""
    edges, counts = edge_face_counts(faces)
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    oriented = len(unique_rows(directed)) == len(directed)
    return _topology_dict(counts, oriented, len(np.unique(faces)), nv, len(edges), len(faces))
