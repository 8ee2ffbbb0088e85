"""The class-restricted umbrella operator of a multi-label surface, and the
surface-nets vertex placement that uses it.

Interface vertices average all their neighbours; curve vertices weigh their two
curve neighbours 1 and their off-curve neighbours ``w_cross`` (or, on a curve a
region splits, 1 on the region's two sheets and 0 on the third); corners have empty
rows, except those that move on a region's surface. One sparse CSR operator serves
every Taubin step; after flips inside interfaces only the rows of the flipped faces'
vertices are rebuilt.
"""

from __future__ import annotations

import numpy as np

from meshsmooth.core.errors import ParameterError
from meshsmooth.core.kernels import build_adjacency
from meshsmooth.multilabel.classes import classify_vertices
from meshsmooth.multilabel.regions import _corner_keys
from meshsmooth.multilabel.surface import MultiLabelSurface

__all__ = ["PLACEMENTS", "build_multilabel_operator", "place_vertices"]

PLACEMENTS = ("corners", "surface_nets")

# Constrained-smoothing placement as VTK SurfaceNets3D does it (its defaults: 16
# iterations, relaxation factor 0.5), each vertex held in the voxel-sized cube
# centred on its starting lattice position.
_PLACEMENT_ITERATIONS = 16
_PLACEMENT_STEP = 0.5
_PLACEMENT_HALF_WIDTH = 0.5  # voxels


def build_multilabel_operator(
    faces: np.ndarray,
    face_labels: np.ndarray,
    n_vertices: int,
    *,
    w_cross: float = 0.3,
    classes: dict | None = None,
    adjacency=None,
    sheets: dict | None = None,
):
    """Sparse umbrella operator ``L = D^-1 W - I`` restricted by vertex class.

    Rows of corner vertices are zero (they stay fixed), except those of corners that
    move on a region's surface (``sheets``). The neighbours come from
    ``faces``; the vertex classes and junction edges from ``classes``.

    Parameters
    ----------
    faces : (m, 3) int
    face_labels : (m, 2) int
    n_vertices : int
    w_cross : float, default: 0.3
        Weight of a curve vertex's off-curve neighbours.
    classes : dict, optional
        From :func:`classify_vertices`, for ``faces`` or for faces that differ
        from them only by flips inside interfaces (those keep every vertex's
        class and every junction edge, so one classification serves all passes).
    adjacency : (indptr, indices), optional
        :func:`meshsmooth.core.kernels.build_adjacency` of these very ``faces``, where
        the caller has it (else built here).
    sheets : dict, optional
        From :func:`meshsmooth.multilabel.regions.region_sheets`: the sheet each junction curve does not follow
        (its off-curve neighbours there get weight 0, those on the two other
        sheets weight 1, in place of ``w_cross``), and the corners that move on a
        region's surface (weight 1 for their neighbours on it).

    Returns
    -------
    L : scipy.sparse.csr_matrix, shape (n, n)
    classes : dict
        From :func:`classify_vertices`, with ``junction_keys`` (sorted
        ``a * n + b``, ``a < b``, of the junction edges) added; pass it back in
        for the next faces.
    """
    cls = classes if classes is not None else classify_vertices(faces, face_labels, n_vertices)
    n = int(n_vertices)
    if "junction_keys" not in cls:
        je = cls["edges"][cls["junction_edge"]]
        cls = {**cls, "junction_keys": np.sort(je[:, 0].astype(np.int64) * n + je[:, 1])}
    indptr, indices = adjacency if adjacency is not None else build_adjacency(faces, n)[:2]
    return _umbrella_matrix(indptr, indices, cls, w_cross, sheets, faces), cls


def _umbrella_matrix(indptr, indices, classes, w_cross, sheets, faces):
    """The operator's CSR matrix from an adjacency (:func:`build_multilabel_operator`)."""
    from scipy.sparse import csr_matrix

    from meshsmooth.multilabel._kernels.operator import umbrella_rows

    n = len(indptr) - 1
    ptr, cols, vals = umbrella_rows(
        indptr, indices, classes["kind"], classes["junction_keys"], w_cross, **_sheet_arrays(sheets, faces)
    )
    return csr_matrix((vals, cols.astype(np.int32), ptr), shape=(n, n))


def _sheet_arrays(sheets, faces):
    if sheets is None:
        return {}
    return {
        "vertex_pair": sheets["vertex_pair"],
        "internal_pair": sheets["internal_pair"],
        "corner_keys": _corner_keys(faces, sheets),
    }


def _operator_after_flips(adjacency, old_faces, faces, n, *, w_cross, classes, sheets=None):
    """:func:`build_multilabel_operator` for ``faces``, which differ from ``old_faces``
    by flips inside interfaces; ``adjacency`` ``(indptr, indices)`` of ``old_faces``
    (None: build it). Returns ``(L, adjacency of faces)``: the rows of the flipped
    faces' vertices are rebuilt (compiled), else the whole adjacency."""
    from meshsmooth.multilabel._kernels.operator import adjacency_after_flips

    adj = None if adjacency is None else adjacency_after_flips(*adjacency, old_faces, faces)
    if adj is None:
        adj = build_adjacency(faces, n)[:2]
    return _umbrella_matrix(*adj, classes, w_cross, sheets, faces), adj


def place_vertices(
    surface: MultiLabelSurface,
    *,
    iterations: int = _PLACEMENT_ITERATIONS,
    step: float = _PLACEMENT_STEP,
    half_width: float = _PLACEMENT_HALF_WIDTH,
    classes: dict | None = None,
) -> np.ndarray:
    """Surface-nets vertex placement: constrained smoothing of the voxel staircase.

    Each of ``iterations`` steps moves every vertex ``step`` of the way to the
    average of its neighbours (interface vertices over all neighbours, junction-curve
    vertices over their two curve neighbours only, corners not at all), then clamps
    it, in voxel coordinates, to the axis-aligned cube of half-width ``half_width``
    voxels centred on its position in ``surface.staircase_vertices``.

    Parameters
    ----------
    surface : MultiLabelSurface
        Not modified; needs ``meta['affine']`` (the cropped grid's voxel-to-world).
    iterations : int, default: 16
        >= 0.
    step : float, default: 0.5
        Relaxation factor, in (0, 1].
    half_width : float, default: 0.5
        Clamp half-width in voxels, >= 0 (0.5: the cube centred on the starting
        corner, which touches the centres of the voxels around it).
    classes : dict, optional
        From :func:`classify_vertices` for ``surface.faces``.

    Returns
    -------
    (n, 3) float
        New vertex positions, world mm (RAS).

    Raises
    ------
    ParameterError
        A parameter out of range, or a surface without an affine.
    """
    if int(iterations) != iterations or iterations < 0:
        raise ParameterError(f"placement iterations must be an integer >= 0, got {iterations!r}")
    if not 0.0 < step <= 1.0:
        raise ParameterError(f"placement step must be in (0, 1], got {step!r}")
    if not half_width >= 0.0:
        raise ParameterError(f"placement half_width must be >= 0 voxels, got {half_width!r}")
    aff = surface.meta.get("affine")
    if aff is None:
        raise ParameterError(
            "surface-nets placement needs the grid affine in surface.meta['affine']; got a surface without one"
        )
    aff = np.asarray(aff, np.float64)
    lap, _ = build_multilabel_operator(
        surface.faces, surface.face_labels, surface.n_vertices, w_cross=0.0, classes=classes
    )
    a_inv = np.linalg.inv(aff)
    start = surface.staircase_vertices @ a_inv[:3, :3].T + a_inv[:3, 3]
    lo, hi = start - half_width, start + half_width
    # Smoothing in voxel coordinates: the umbrella average commutes with the affine.
    y0 = surface.vertices @ a_inv[:3, :3].T + a_inv[:3, 3]
    y = y0.copy()
    for _ in range(int(iterations)):
        y += step * (lap @ y)
        np.clip(y, lo, hi, out=y)
    # Back as a displacement, so vertices that did not move keep their exact position.
    return surface.vertices + (y - y0) @ aff[:3, :3].T
