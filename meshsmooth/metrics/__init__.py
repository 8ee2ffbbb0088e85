"""Mesh quality and fidelity: triangle quality, curvature, deviation, re-voxelisation.

:func:`measure` gathers every metric of a mesh as a JSON-ready dict.
"""

from meshsmooth.metrics.curvature import compute_curvature, compute_gaussian_curvature, compute_mean_curvature
from meshsmooth.metrics.deviation import compute_deviation
from meshsmooth.metrics.measurement import compare_metrics, measure, measure_pair, measure_reference
from meshsmooth.metrics.quality import (
    compute_aspect_ratio,
    compute_signed_volume,
    count_self_intersections,
    find_self_intersections,
)
from meshsmooth.metrics.revoxelize import compute_dice, voxelize_mesh

__all__ = [
    "measure",
    "measure_pair",
    "measure_reference",
    "compare_metrics",
    "compute_aspect_ratio",
    "compute_signed_volume",
    "find_self_intersections",
    "count_self_intersections",
    "compute_curvature",
    "compute_mean_curvature",
    "compute_gaussian_curvature",
    "compute_deviation",
    "voxelize_mesh",
    "compute_dice",
]
