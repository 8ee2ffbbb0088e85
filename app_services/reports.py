"""The Batch report page's data: a ``meshsmooth batch`` output folder's ``results.csv``, judged.

The verdicts, summaries and figures are those of :mod:`meshsmooth.batch` (the same as the
folder's ``report.html``); here they are read (cached, :func:`app_services.cache.batch_rows`)
and put into the page's table cells. No geometry is done.
"""

from __future__ import annotations

from pathlib import Path

from app_services import cache
from meshsmooth.batch import (
    CRITERIA,
    REPORT_FILE,
    RESULTS_FILE,
    build_figures,
    case_notes,
    evaluate_cases,
    summarize_key_metrics,
    summarize_metrics,
)

__all__ = [
    "CRITERIA",
    "REPORT_FILE",
    "RESULTS_FILE",
    "build_figures",
    "case_notes",
    "evaluate_cases",
    "summarize_key_metrics",
    "summarize_metrics",
    "batch_results",
    "criterion_cells",
]


def batch_results(out_dir) -> list:
    """The rows of ``results.csv`` in batch output folder ``out_dir``, cached until the file changes.

    Raises
    ------
    FileNotFoundError
        ``out_dir`` holds no ``results.csv`` (not the ``--out`` folder of a finished batch).
    meshsmooth.MeshsmoothError
        The file is not a readable batch results table.
    """
    csv_path = Path(out_dir) / RESULTS_FILE
    if not csv_path.is_file():
        raise FileNotFoundError(f"no {RESULTS_FILE} in {out_dir}")
    return cache.batch_rows(str(csv_path), csv_path.stat().st_mtime_ns)


def criterion_cells(case: dict) -> dict:
    """``{criterion key: "pass" | "FAIL" | "n/a"}`` of one case of :func:`evaluate_cases`."""
    return {
        c.key: ("pass" if case[f"pass.{c.key}"] else ("n/a" if case[f"pass.{c.key}"] is None else "FAIL"))
        for c in CRITERIA
    }
