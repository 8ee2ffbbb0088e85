"""Batch report: pass/fail per case, mean +- std per metric, plots, one offline HTML file.

Works on the rows of a batch's ``results.csv`` (:func:`meshsmooth.batch.results.read_results`),
one dict per case and label. Nothing here does geometry; the app's batch page
(``pages/batch_report.py``) shows the same tables and figures.

Criteria (per label; a case passes when every label passes every criterion)
    volume
        ``|smoothed volume - voxel truth| / voxel truth < 1 %`` (voxel truth:
        voxel count x voxel volume, mm^3; ``after.volume_error_pct``).
    aspect ratio
        The mean triangle aspect ratio (``R / 2r``, 1 = equilateral) improves:
        ``after.aspect_ratio_improvement_pct > 0``.
    curvature
        The standard deviation of mean curvature drops:
        ``after.curvature_sigma_reduction_pct > 0``.
    watertight
        The smoothed mesh is closed and consistently oriented (``after.watertight``).

    Column names are those of :func:`meshsmooth.metrics.measurement.measure` flattened by
    :func:`meshsmooth.batch.results.flatten_record` (``before.*``, ``after.*``); the batch's
    own ``mesh.*`` columns are the fallback.

A criterion whose metric is absent from the results is reported as ``n/a`` and
the case does not pass (nothing is assumed).

The HTML embeds plotly.js once (in the first figure, ``include_plotlyjs=True``;
the others use ``False``), so the file opens offline.
"""

from __future__ import annotations

import html
import json
import math
from dataclasses import dataclass
from pathlib import Path

from meshsmooth.batch.results import ID_COLUMNS, is_timing_column, write_atomic
from meshsmooth.core.labels import SCHEMAS

__all__ = [
    "Criterion",
    "CRITERIA",
    "KEY_METRICS",
    "resolve_column",
    "evaluate_rows",
    "evaluate_cases",
    "summarize_metrics",
    "summarize_key_metrics",
    "build_figures",
    "render_report",
    "write_report",
]


def _num(v):
    """A finite float from a cell, or None."""
    if v is None or isinstance(v, bool) or isinstance(v, str):
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def resolve_column(columns, candidates) -> str | None:
    """The first of ``candidates`` present in ``columns`` (None if none is)."""
    cols = set(columns)
    for c in candidates:
        if c in cols:
            return c
    return None


@dataclass(frozen=True)
class Criterion:
    """One pass/fail test of a results row.

    Parameters
    ----------
    key : str
        Short name (column ``pass.<key>`` of :func:`evaluate_rows`).
    description : str
        The stated criterion, shown in the report.
    value_columns : tuple of str
        Columns that hold the tested value directly, in order of preference.
    diff_columns : tuple of (str, str)
        Alternatively (before, after) column pairs; the value is ``before - after``.
    test : str
        ``"abs_lt"`` (``|value| < threshold``), ``"gt"`` (``value > threshold``) or
        ``"true"`` (value is True).
    threshold : float
    unit : str
    """

    key: str
    description: str
    value_columns: tuple = ()
    diff_columns: tuple = ()
    test: str = "gt"
    threshold: float = 0.0
    unit: str = ""

    def value(self, row: dict):
        cols = row.keys()
        c = resolve_column(cols, self.value_columns)
        if c is not None:
            return row[c] if self.test == "true" else _num(row[c])
        for before, after in self.diff_columns:
            if before in row and after in row:
                b, a = _num(row[before]), _num(row[after])
                return None if b is None or a is None else b - a
        return None

    def check(self, value):
        """True / False, or None when the value is missing."""
        if value is None:
            return None
        if self.test == "true":
            return bool(value) if isinstance(value, bool) else str(value) == "True"
        if self.test == "abs_lt":
            return abs(value) < self.threshold
        return value > self.threshold


def _pair(metric: str, stats=("mean",)) -> tuple:
    """(before, after) column-name pairs under the naming conventions the pipeline may use."""
    out = []
    for st in stats:
        for b, a in (("before", "after"), ("original", "smoothed")):
            out.append((f"{b}.{metric}.{st}", f"{a}.{metric}.{st}"))
            out.append((f"{b}.{metric}_{st}", f"{a}.{metric}_{st}"))
            out.append((f"{b}_{metric}_{st}", f"{a}_{metric}_{st}"))
    return tuple(out)


CRITERIA = (
    Criterion(
        "volume",
        "volume error of the smoothed mesh vs voxel truth under 1 % (|after.volume_error_pct| < 1)",
        value_columns=("after.volume_error_pct", "mesh.smoothed_volume_error_pct"),
        test="abs_lt",
        threshold=1.0,
        unit="%",
    ),
    Criterion(
        "aspect_ratio",
        "mean aspect-ratio improvement > 0 (after.aspect_ratio_improvement_pct: share of the excess over 1 removed)",
        value_columns=("after.aspect_ratio_improvement_pct",),
        diff_columns=_pair("aspect_ratio", ("mean",)),
        test="gt",
        threshold=0.0,
        unit="%",
    ),
    Criterion(
        "curvature",
        "mean-curvature sigma reduction > 0 (after.curvature_sigma_reduction_pct)",
        value_columns=("after.curvature_sigma_reduction_pct",),
        diff_columns=_pair("mean_curvature", ("std",)),
        test="gt",
        threshold=0.0,
        unit="%",
    ),
    Criterion(
        "watertight",
        "smoothed mesh watertight (closed, consistently oriented; after.watertight)",
        value_columns=("after.watertight",),
        test="true",
    ),
)

#: Metrics plotted and listed first: (title, unit, candidate columns or a Criterion key).
KEY_METRICS = (
    ("volume error, smoothed vs voxels", "%", ("after.volume_error_pct", "mesh.smoothed_volume_error_pct")),
    (
        "volume error, unsmoothed surface (marching cubes or multi-label) vs voxels",
        "%",
        ("before.volume_error_pct", "mesh.original_volume_error_pct"),
    ),
    ("aspect-ratio improvement", "%", "aspect_ratio"),
    ("curvature sigma reduction", "%", "curvature"),
    ("Hausdorff distance, smoothed vs original", "mm", ("after.hausdorff_mm",)),
    ("HD95, smoothed vs original", "mm", ("after.hd95_mm",)),
    ("mean deviation, smoothed vs original", "mm", ("after.mean_deviation_mm",)),
)


def _ok_rows(rows):
    return [r for r in rows if r.get("status") == "ok"]


def evaluate_rows(rows, *, criteria=CRITERIA) -> list[dict]:
    """Per-row criterion values and verdicts.

    Returns
    -------
    list of dict
        For each ``ok`` row: ``case``, ``label``, and per criterion ``value.<key>``
        and ``pass.<key>`` (True / False / None when not measured), and ``pass``
        (all criteria measured and passed).
    """
    out = []
    for r in _ok_rows(rows):
        e = {"case": r.get("case"), "label": r.get("label")}
        verdicts = []
        for c in criteria:
            v = c.value(r)
            ok = c.check(v)
            e[f"value.{c.key}"] = v
            e[f"pass.{c.key}"] = ok
            verdicts.append(ok)
        e["pass"] = all(v is True for v in verdicts)
        out.append(e)
    return out


def evaluate_cases(rows, *, criteria=CRITERIA) -> list[dict]:
    """One verdict per case: every label must pass every criterion.

    Returns
    -------
    list of dict
        Sorted by case: ``case``, ``status`` (``"ok"``/``"error"``), ``labels``
        (count), per criterion ``pass.<key>`` (True only if every label passed,
        None if any label lacked the metric), ``failed_labels`` (list of
        ``"label: criterion"``), ``pass`` and, for failed cases, ``error`` (their
        criteria are None: nothing was measured).
    """
    per_row = evaluate_rows(rows, criteria=criteria)
    cases: dict = {}
    for r in rows:
        name = r.get("case")
        c = cases.setdefault(name, {"case": name, "status": "ok", "labels": 0, "error": ""})
        if r.get("status") != "ok":
            c["status"] = "error"
            c["error"] = f"{r.get('error_type', '')}: {r.get('error_message', '')}"
    for name, c in cases.items():
        mine = [e for e in per_row if e["case"] == name]
        c["labels"] = len(mine)
        failed = []
        for crit in criteria:
            vals = [e[f"pass.{crit.key}"] for e in mine]
            if c["status"] != "ok" or not vals:
                c[f"pass.{crit.key}"] = None  # not measured: the case failed before any mesh
            elif any(v is None for v in vals):
                c[f"pass.{crit.key}"] = None
            else:
                c[f"pass.{crit.key}"] = all(vals)
            failed += [f"{e['label']}: {crit.key}" for e in mine if e[f"pass.{crit.key}"] is not True]
        c["failed_labels"] = failed
        c["pass"] = c["status"] == "ok" and bool(mine) and not failed
    return [cases[k] for k in sorted(cases, key=str)]


def case_notes(rows) -> list[dict]:
    """``[{"case", "notes"}]`` of the cases whose run left notes (``case.notes``, a JSON list
    in each row: where 3D Slicer would place the voxels elsewhere, dropped components...),
    in case order; each note once."""
    out = {}
    for r in rows:
        raw = r.get("case.notes")
        if not raw:
            continue
        try:
            notes = json.loads(raw) if isinstance(raw, str) else list(raw)
        except (TypeError, ValueError):
            notes = [str(raw)]
        seen = out.setdefault(str(r.get("case", "")), [])
        for n in notes:  # every row of a case carries the same notes: keep each once
            if n not in seen:
                seen.append(n)
    return [{"case": c, "notes": n} for c, n in sorted(out.items()) if n]


def _is_metric_column(k: str) -> bool:
    return k not in ID_COLUMNS and not is_timing_column(k)


def summarize_metrics(rows, *, by_label: bool = False, timing: bool = False) -> list[dict]:
    """Mean +- std (and min, max, n) of every numeric column over the ``ok`` rows.

    Parameters
    ----------
    rows : list of dict
    by_label : bool, default: False
        One line per (metric, label) instead of per metric.
    timing : bool, default: False
        Include the ``timing.*`` columns.

    Returns
    -------
    list of dict
        ``metric``, (``label``), ``n``, ``mean``, ``std`` (population), ``min``, ``max``;
        sorted by metric (then label). Boolean columns give the fraction True as the mean.
    """
    ok = _ok_rows(rows)
    cols = sorted({k for r in ok for k in r if _is_metric_column(k) or (timing and is_timing_column(k))})
    groups = sorted({str(r.get("label")) for r in ok}) if by_label else [None]
    out = []
    for col in cols:
        for g in groups:
            vals = []
            for r in ok:
                if g is not None and str(r.get("label")) != g:
                    continue
                v = r.get(col)
                if isinstance(v, bool):
                    vals.append(1.0 if v else 0.0)
                else:
                    f = _num(v)
                    if f is not None:
                        vals.append(f)
            if not vals:
                continue
            n = len(vals)
            mean = sum(vals) / n
            std = math.sqrt(sum((x - mean) ** 2 for x in vals) / n)
            line = {"metric": col, "n": n, "mean": mean, "std": std, "min": min(vals), "max": max(vals)}
            if g is not None:
                line["label"] = g
            out.append(line)
    return out


def _key_metric_values(rows):
    """[(title, unit, [(case, label, value)...])] for the key metrics present."""
    crit = {c.key: c for c in CRITERIA}
    ok = _ok_rows(rows)
    cols = {k for r in ok for k in r}
    out = []
    for title, unit, spec in KEY_METRICS:
        if isinstance(spec, str):
            getter = crit[spec].value
        else:
            col = resolve_column(cols, spec)
            if col is None:
                continue
            getter = (lambda c: lambda r: _num(r.get(c)))(col)
        vals = [(str(r["case"]), str(r["label"]), getter(r)) for r in ok]
        vals = [v for v in vals if v[2] is not None]
        if vals:
            out.append((title, unit, vals))
    return out


def summarize_key_metrics(rows) -> list[dict]:
    """Mean +- std of the :data:`KEY_METRICS` present, over all labels and per label.

    Returns
    -------
    list of dict
        ``metric`` (title), ``unit``, ``label`` (``"all"`` or a label name), ``n``,
        ``mean``, ``std`` (population), ``min``, ``max``.
    """
    out = []
    for title, unit, vals in _key_metric_values(rows):
        for lab in ["all"] + sorted({v[1] for v in vals}):
            xs = [v[2] for v in vals if lab == "all" or v[1] == lab]
            m = sum(xs) / len(xs)
            sd = math.sqrt(sum((x - m) ** 2 for x in xs) / len(xs))
            out.append(
                {
                    "metric": title,
                    "unit": unit,
                    "label": lab,
                    "n": len(xs),
                    "mean": m,
                    "std": sd,
                    "min": min(xs),
                    "max": max(xs),
                }
            )
    return out


def _label_colors() -> dict:
    """Label / region name -> colour of the label schemas (the app's colours)."""
    return {k: v for s in SCHEMAS.values() for k, v in (s.colors or {}).items()}


def build_figures(rows) -> list:
    """Plotly figures of a batch: distributions per key metric, per-case bars.

    Returns
    -------
    list of (str, plotly.graph_objects.Figure)
        ``("distribution: <metric>", box plot per label with every point)`` for each
        key metric present, then ``("per case: <metric>", grouped bars case x label)``.
    """
    import numpy as np
    import plotly.graph_objects as go

    figs = []
    colors = _label_colors()
    metrics = _key_metric_values(rows)
    for title, unit, vals in metrics:
        labels = sorted({v[1] for v in vals})
        fig = go.Figure()
        for lab in labels:
            ys = np.array([v[2] for v in vals if v[1] == lab], dtype=np.float64)
            cs = [v[0] for v in vals if v[1] == lab]
            fig.add_trace(
                go.Box(
                    y=ys,
                    name=lab,
                    boxpoints="all",
                    jitter=0.4,
                    pointpos=0,
                    text=cs,
                    marker_color=colors.get(lab),
                    line_color=colors.get(lab),
                    hovertemplate="%{text}: %{y:.4g}<extra>" + html.escape(lab) + "</extra>",
                )
            )
        fig.update_layout(
            title=f"{title} per label",
            yaxis_title=f"{title}" + (f" ({unit})" if unit else ""),
            showlegend=False,
            height=380,
            margin=dict(l=60, r=20, t=50, b=40),
        )
        figs.append((f"distribution: {title}", fig))
    for title, unit, vals in metrics:
        labels = sorted({v[1] for v in vals})
        cases = sorted({v[0] for v in vals})
        fig = go.Figure()
        for lab in labels:
            d = {v[0]: v[2] for v in vals if v[1] == lab}
            fig.add_trace(
                go.Bar(
                    x=cases,
                    y=np.array([d.get(c, np.nan) for c in cases], dtype=np.float64),
                    name=lab,
                    marker_color=colors.get(lab),
                )
            )
        fig.update_layout(
            title=f"{title} per case",
            barmode="group",
            yaxis_title=f"{title}" + (f" ({unit})" if unit else ""),
            height=380,
            margin=dict(l=60, r=20, t=50, b=80),
            legend_title_text="label",
        )
        figs.append((f"per case: {title}", fig))
    return figs


def _fmt(v) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, bool):
        return "pass" if v else "FAIL"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _table(headers, body, *, cls="") -> str:
    h = "".join(f"<th>{html.escape(str(x))}</th>" for x in headers)
    rows = []
    for line in body:
        cells = []
        for x in line:
            css = ""
            if isinstance(x, bool):
                css = ' class="pass"' if x else ' class="fail"'
            elif x is None:
                css = ' class="na"'
            elif isinstance(x, str) and len(x) > 40:
                css = ' class="text"'
            cells.append(f"<td{css}>{html.escape(_fmt(x))}</td>")
        rows.append("<tr>" + "".join(cells) + "</tr>")
    return f'<table class="{cls}"><thead><tr>{h}</tr></thead><tbody>{"".join(rows)}</tbody></table>'


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:24px;color:#222;max-width:1200px}
table{border-collapse:collapse;margin:8px 0 20px;font-size:13px}
th,td{border:1px solid #ccc;padding:3px 8px;text-align:right}
th{background:#f3f3f3;text-align:left}td:first-child,th:first-child{text-align:left}
td.pass{background:#e6f4ea;color:#1e6b34}td.fail{background:#fce8e6;color:#a50e0e;font-weight:600}
td.na{color:#888}td.text{text-align:left;max-width:480px}.small{color:#555;font-size:13px}details{margin:10px 0}
"""


def _case_sections(rows, cases, criteria) -> list:
    """HTML of the per-case verdicts, the failed cases' errors, the runs' notes and the
    per-label verdicts (folded)."""
    parts = []
    parts.append("<h2>Cases</h2>")
    parts.append(
        _table(
            ["case", "status", "labels"] + [c.key for c in criteria] + ["verdict", "failed (label: criterion)"],
            [
                [c["case"], c["status"], c["labels"]]
                + [c[f"pass.{k.key}"] for k in criteria]
                + [c["pass"], ", ".join(c["failed_labels"])]
                for c in cases
            ],
        )
    )
    errors = [c for c in cases if c["status"] != "ok"]
    if errors:
        parts.append("<h2>Errors</h2>")
        parts.append(_table(["case", "error"], [[c["case"], c["error"]] for c in errors]))
    noted = case_notes(rows)
    if noted:
        parts.append(
            "<h2>Notes</h2><p class='small'>What the runs of these cases say (where 3D Slicer would "
            "place the voxels elsewhere, dropped components...).</p>"
        )
        parts.append(_table(["case", "notes"], [[c["case"], " / ".join(c["notes"])] for c in noted]))
    per_row = evaluate_rows(rows, criteria=criteria)
    if per_row:
        parts.append("<details><summary>Per label verdicts</summary>")
        parts.append(
            _table(
                ["case", "label"] + [f"{c.key} value" for c in criteria] + ["verdict"],
                [[e["case"], e["label"]] + [e[f"value.{c.key}"] for c in criteria] + [e["pass"]] for e in per_row],
            )
        )
        parts.append("</details>")
    return parts


def _metric_sections(rows) -> list:
    """HTML of the key metrics per label and of every metric over all labels (folded),
    mean +- std."""
    parts = []
    key = summarize_key_metrics(rows)
    if key:
        parts.append("<h2>Key metrics (mean &plusmn; std)</h2>")
        parts.append(
            _table(
                ["metric", "label", "n", "mean ± std", "min", "max"],
                [
                    [
                        k["metric"] + (f" ({k['unit']})" if k["unit"] else ""),
                        k["label"],
                        k["n"],
                        f"{k['mean']:.4g} ± {k['std']:.3g}",
                        k["min"],
                        k["max"],
                    ]
                    for k in key
                ],
            )
        )
    summary = summarize_metrics(rows)
    if summary:
        parts.append("<details><summary>Every metric, all labels (mean &plusmn; std)</summary>")
        parts.append(
            _table(
                ["metric", "n", "mean ± std", "min", "max"],
                [[s["metric"], s["n"], f"{s['mean']:.4g} ± {s['std']:.3g}", s["min"], s["max"]] for s in summary],
            )
        )
        parts.append("</details>")
    return parts


def _figure_sections(rows) -> list:
    """HTML of the figures of :func:`build_figures`, plotly.js embedded in the first."""
    parts = []
    figs = build_figures(rows)
    if figs:
        parts.append("<h2>Figures</h2>")
        for i, (_name, fig) in enumerate(figs):
            parts.append(
                fig.to_html(
                    full_html=False, include_plotlyjs=(i == 0), config={"displaylogo": False}, default_height="380px"
                )
            )
    return parts


def render_report(
    rows, *, title: str = "meshsmooth batch report", settings: dict | None = None, criteria=CRITERIA
) -> str:
    """The batch report as one self-contained HTML document (opens offline).

    Parameters
    ----------
    rows : list of dict
        Rows of ``results.csv`` (:func:`meshsmooth.batch.results.read_results`).
    title : str
    settings : dict, optional
        Pipeline settings, listed under the title.

    Returns
    -------
    str
        HTML with the criteria, the per-case verdicts, the failed cases with their
        errors, mean +- std per metric (all labels, and per label for the key
        metrics), and the figures of :func:`build_figures` (plotly.js embedded once).
    """
    cases = evaluate_cases(rows, criteria=criteria)
    n_ok = sum(1 for c in cases if c["status"] == "ok")
    n_pass = sum(1 for c in cases if c["pass"])
    parts = [
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
        f"<style>{_CSS}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
    ]
    parts.append(
        f"<p><b>{len(cases)}</b> cases: <b>{n_ok}</b> processed, <b>{len(cases) - n_ok}</b> failed "
        f"with an error; <b>{n_pass}</b> pass every criterion.</p>"
    )
    if settings:
        s = ", ".join(f"{html.escape(str(k))} = {html.escape(str(v))}" for k, v in sorted(settings.items()))
        parts.append(f"<p class='small'>Settings: {s}</p>")
    parts.append(
        "<h2>Criteria</h2><ul>"
        + "".join(f"<li><b>{html.escape(c.key)}</b>: {html.escape(c.description)}</li>" for c in criteria)
        + "<li>a case passes when every one of its labels passes every criterion; "
        "n/a = the metric is not in the results</li></ul>"
    )
    parts.extend(_case_sections(rows, cases, criteria))
    parts.extend(_metric_sections(rows))
    parts.extend(_figure_sections(rows))
    parts.append("</body></html>")
    return "\n".join(parts)


def write_report(rows, path, **kwargs) -> Path:
    """Write :func:`render_report` to ``path`` atomically; returns the path."""
    return write_atomic(Path(path), render_report(rows, **kwargs))
