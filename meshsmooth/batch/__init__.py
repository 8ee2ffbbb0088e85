"""Dataset-scale runs: every label map of a folder, on a local pool or Dask, and their report.

:func:`run_batch` writes one folder per case, ``results.csv`` (:mod:`.results`) and
``report.html`` (:mod:`.report`).
"""

from meshsmooth.batch.discovery import BatchCase, find_label_maps, hash_file
from meshsmooth.batch.report import (
    CRITERIA,
    build_figures,
    case_notes,
    evaluate_cases,
    summarize_key_metrics,
    summarize_metrics,
    write_report,
)
from meshsmooth.batch.results import (
    ID_COLUMNS,
    RESULTS_FILE,
    TIMING_PREFIX,
    dump_json,
    flatten_record,
    is_timing_column,
    read_results,
    write_results,
)
from meshsmooth.batch.runner import (
    ERROR_FILE,
    METRICS_FILE,
    REPORT_FILE,
    BatchSettings,
    BatchSummary,
    process_case,
    run_batch,
)

__all__ = [
    "BatchCase",
    "BatchSettings",
    "BatchSummary",
    "find_label_maps",
    "hash_file",
    "process_case",
    "run_batch",
    "METRICS_FILE",
    "ERROR_FILE",
    "REPORT_FILE",
    "ID_COLUMNS",
    "TIMING_PREFIX",
    "RESULTS_FILE",
    "flatten_record",
    "write_results",
    "read_results",
    "is_timing_column",
    "write_report",
    "dump_json",
    "CRITERIA",
    "evaluate_cases",
    "case_notes",
    "summarize_metrics",
    "summarize_key_metrics",
    "build_figures",
]
