"""Comparing every smoothing method on the same surfaces: the reference paper's Table 3.

For each chosen label/region the unsmoothed marching-cubes surface is built
once, its sparse operator once, and every method of
:data:`meshsmooth.smoothing.methods.SMOOTHING_METHODS` runs on it with its defaults
(15 iterations; bilateral its own 3). Each row reports, against the unsmoothed
surface: volume change, aspect-ratio improvement, Pearson correlation of mean
curvature, curvature sigma reduction, Hausdorff distance, time, and the volume
error against the voxel truth (voxel count x voxel volume).
"""

from __future__ import annotations

import time

from meshsmooth.core.labels import detect_schema, resolve_selection
from meshsmooth.metrics.measurement import measure
from meshsmooth.smoothing.methods import SMOOTHING_METHODS, smooth
from meshsmooth.smoothing.operators import build_operator
from meshsmooth.smoothing.vertex_labels import vertex_labels_from_volume
from meshsmooth.surface.extract import extract_surfaces

__all__ = ["compare_methods", "format_table", "COLUMNS"]

COLUMNS = (
    ("label", "label/region", "{}"),
    ("method", "method", "{}"),
    ("n_vertices", "verts", "{:d}"),
    ("volume_change_pct", "vol chg %", "{:+.3f}"),
    ("volume_error_pct", "vs voxels %", "{:+.2f}"),
    ("aspect_ratio_improvement_pct", "AR impr %", "{:+.1f}"),
    ("mean_curvature_correlation", "H corr", "{:.3f}"),
    ("curvature_sigma_reduction_pct", "H sigma red %", "{:+.1f}"),
    ("hausdorff_mm", "Hausdorff mm", "{:.3f}"),
    ("time_s", "time s", "{:.4f}"),
)


def compare_methods(
    volume, *, selection="labels", methods=None, iterations: int = 15, schema=None, repeats: int = 3
) -> list:
    """Run every smoothing method on every selected surface; one row per (label, method).

    Parameters
    ----------
    volume : LabelVolume
    selection : see :func:`meshsmooth.core.labels.resolve_selection`; default every label.
    methods : sequence of str, optional
        Default every method. ``label_aware_taubin`` takes its vertex labels from the
        label map under the surface (it differs from Taubin only on surfaces that span
        labels, such as ``whole_tumor``).
    iterations : int, default: 15
        For every method but ``bilateral`` (which runs its default 3: each of its
        steps moves vertices a full normal height).
    repeats : int, default: 3
        Smoothing is timed ``repeats`` times (operator reused); the median is reported.

    Returns
    -------
    list of dict
        Columns of :data:`COLUMNS` plus the unsmoothed ``aspect_ratio_mean`` and
        ``mean_curvature_std`` before/after.
    """
    import numpy as np

    sch = detect_schema(volume, override=schema).schema
    sel = resolve_selection(volume, selection, schema=sch)
    methods = list(methods or SMOOTHING_METHODS)
    rows = []
    for name, mesh in extract_surfaces(volume, sel, schema=sch).items():
        t = time.perf_counter()
        op = build_operator(mesh.vertices, mesh.faces)
        op_time = time.perf_counter() - t
        before = measure(mesh)
        for method in methods:
            params = {}
            if method == "label_aware_taubin":
                params["vertex_labels"] = vertex_labels_from_volume(mesh.vertices, volume, labels=sel[name])
            its = None if method == "bilateral" else iterations
            times = []
            for _ in range(max(1, repeats)):
                t = time.perf_counter()
                v = smooth(mesh.vertices, mesh.faces, method=method, iterations=its, operator=op, **params)
                times.append(time.perf_counter() - t)
            after = measure(mesh.with_vertices(v), reference=mesh)
            rows.append(
                {
                    "label": name,
                    "method": method,
                    "iterations": its if its is not None else SMOOTHING_METHODS[method].defaults.get("iterations"),
                    "n_vertices": mesh.n_vertices,
                    "time_s": float(np.median(times)),
                    "operator_time_s": op_time,
                    "aspect_ratio_before": before["aspect_ratio_mean"],
                    "aspect_ratio_after": after["aspect_ratio_mean"],
                    "curvature_std_before": before["mean_curvature_std"],
                    "curvature_std_after": after["mean_curvature_std"],
                    **{k: after.get(k) for k, _, _ in COLUMNS if k not in ("label", "method", "n_vertices", "time_s")},
                }
            )
    return rows


def format_table(rows) -> str:
    """Plain-text (and Markdown-compatible) table of :func:`compare_methods` rows."""
    head = [h for _, h, _ in COLUMNS]
    body = []
    for r in rows:
        cells = []
        for key, _, fmt in COLUMNS:
            v = r.get(key)
            cells.append("n/a" if v is None else fmt.format(v))
        body.append(cells)
    widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h) for i, h in enumerate(head)]

    def line(cells):
        return "| " + " | ".join(c.rjust(w) for c, w in zip(cells, widths)) + " |"

    sep = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([line(head), sep, *(line(b) for b in body)])
