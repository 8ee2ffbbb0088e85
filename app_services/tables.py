"""Table text of the pages: label rows, the quick summary, before / after metrics.

Pure formatting of what the caches return (numbers to text with units); no geometry
is computed here except the two volumes of the quick summary.
"""

from __future__ import annotations

import numpy as np

from meshsmooth.metrics import compute_signed_volume

__all__ = [
    "KEY_METRICS",
    "ARROW",
    "format_value",
    "label_table_columns",
    "quick_summary",
    "metrics_table",
    "key_metrics_table",
]


def label_table_columns(rows: list) -> dict:
    """Columns of the Load page's label table from :func:`app_services.label_rows`'s rows
    (labels as text, volume in mL to 3 decimals)."""
    return {
        "name": [r["name"] for r in rows],
        "kind": [r["kind"] for r in rows],
        "labels": [", ".join(str(v) for v in r["labels"]) for r in rows],
        "voxels": [r["voxels"] for r in rows],
        "volume (mL)": [round(r["volume_ml"], 3) for r in rows],
        "components": [r["components"] for r in rows],
    }


def quick_summary(pairs: dict) -> dict:
    """Columns of a small table: size, volume before / after and against the voxel count (mm^3, %)."""
    cols = {
        "mesh": [],
        "vertices": [],
        "triangles": [],
        "voxels (mm³)": [],
        "before (mm³)": [],
        "after (mm³)": [],
        "after vs voxels": [],
    }
    for name, (orig, smoothed) in pairs.items():
        truth = orig.meta.get("voxel_truth_mm3")
        before = compute_signed_volume(orig.vertices, orig.faces)
        after = compute_signed_volume(smoothed.vertices, smoothed.faces)
        cols["mesh"].append(name)
        cols["vertices"].append(orig.n_vertices)
        cols["triangles"].append(orig.n_faces)
        cols["voxels (mm³)"].append(round(float(truth), 1) if truth else None)
        cols["before (mm³)"].append(round(before, 1))
        cols["after (mm³)"].append(round(after, 1))
        cols["after vs voxels"].append(
            format_value(100.0 * (after - truth) / truth, "{:+.2f}") + " %" if truth else None
        )
    return cols


def metrics_table(all_metrics: dict) -> dict:
    """Columns of the before / after table: one row per mesh and stage, scalar metrics only.

    Nested dicts are flattened with ``.`` (``aspect_ratio.mean``); lists and arrays
    (histograms) are left out.
    """
    rows = []
    for name, m in all_metrics.items():
        for stage in ("before", "after"):
            flat = {"mesh": name, "stage": stage}
            flat.update(_flatten(m.get(stage, {})))
            rows.append(flat)
    columns = []
    for r in rows:
        for k in r:
            if k not in columns:
                columns.append(k)
    return {c: [r.get(c) for r in rows] for c in columns}


#: Rows of the Metrics page's key table: (flattened metric key, label with unit, number format).
KEY_METRICS = (
    ("n_vertices", "vertices", "{:,.0f}"),
    ("n_faces", "triangles", "{:,.0f}"),
    ("volume_mm3", "volume (mm³)", "{:,.1f}"),
    ("voxel_truth_mm3", "voxel volume (mm³)", "{:,.1f}"),
    ("volume_error_pct", "volume vs voxels (%)", "{:+.3f}"),
    ("area_mm2", "area (mm²)", "{:,.1f}"),
    ("aspect_ratio_mean", "aspect ratio, mean", "{:.3f}"),
    ("aspect_ratio_p95", "aspect ratio, p95", "{:.3f}"),
    ("min_angle_min", "min angle (°)", "{:.1f}"),
    ("min_angle_p5", "min angle, p5 (°)", "{:.1f}"),
    ("mean_curvature_std_area", "mean curvature σ (1/mm)", "{:.3f}"),
    ("hausdorff_mm", "Hausdorff (mm)", "{:.3f}"),
    ("hd95_mm", "HD95 (mm)", "{:.3f}"),
    ("mean_deviation_mm", "mean deviation (mm)", "{:.3f}"),
    ("watertight", "watertight", None),
)
#: Separates the before and after values in a cell of the key table.
ARROW = " → "


def format_value(value, fmt) -> str:
    """A metric value as table text: ``fmt`` (a ``str.format`` pattern; None: ``str``),
    "–" for a missing value, yes/no for a flag, never a negative zero."""
    if value is None:
        return "–"
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if fmt is None:
        return str(value)
    text = fmt.format(value)
    # -1e-10 rounded must not read as a negative error ("-0.000").
    if text.startswith("-") and float(text.replace(",", "")) == 0.0:
        text = ("+" if "+" in fmt else "") + text[1:]
    return text


def key_metrics_table(all_metrics: dict) -> dict:
    """Columns of the key metrics table: one row per metric of :data:`KEY_METRICS`, one column per mesh.

    Each cell reads ``before → after`` (formatted text, units in the row label),
    so several meshes fit the page without scrolling sideways; metrics measured
    against the unsmoothed surface (Hausdorff, HD95, mean deviation) have only
    the after value.
    """
    cols = {"metric": [label for _, label, _ in KEY_METRICS]}
    for name, m in all_metrics.items():
        before, after = _flatten(m.get("before", {})), _flatten(m.get("after", {}))
        cells = []
        for key, _, fmt in KEY_METRICS:
            b, a = before.get(key), after.get(key)
            cells.append(format_value(a, fmt) if b is None else format_value(b, fmt) + ARROW + format_value(a, fmt))
        cols[name] = cells
    return cols


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        elif isinstance(v, (bool, np.bool_)):
            out[key] = bool(v)
        elif isinstance(v, (int, float, np.integer, np.floating)):
            out[key] = float(v) if isinstance(v, (float, np.floating)) else int(v)
        elif isinstance(v, str):
            out[key] = v
    return out
