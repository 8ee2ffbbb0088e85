"""The batch results table: flat columns of every case's metrics, written and read back.

``results.csv`` has one row per case and label: the identity columns
(:data:`ID_COLUMNS`), every metric column sorted by name, then the wall-clock
columns (prefix ``timing.``) last. Floats are written with ``repr`` so they read back
exactly; every file is written atomically.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from pathlib import Path

import numpy as np

from meshsmooth.core.errors import InputFileError
from meshsmooth.io.mesh_writers import write_atomic as _write_bytes_atomic

__all__ = [
    "ID_COLUMNS",
    "TIMING_PREFIX",
    "RESULTS_FILE",
    "write_atomic",
    "is_timing_column",
    "flatten_record",
    "write_results",
    "read_results",
    "dump_json",
    "read_json",
]


#: Leading columns of ``results.csv``, in this order; metrics follow, sorted.
ID_COLUMNS = ("case", "label", "status", "error_type", "error_message", "input")


#: Columns that hold wall-clock times; they differ between runs and engines.
TIMING_PREFIX = "timing."


RESULTS_FILE = "results.csv"


def write_atomic(path, data) -> Path:
    """Write ``data`` (bytes or str, UTF-8) to ``path`` atomically (a temporary file in the same
    folder, then ``os.replace``)."""
    return _write_bytes_atomic(Path(path), data.encode("utf-8") if isinstance(data, str) else bytes(data))


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    return str(o)


def dump_json(obj) -> str:
    return json.dumps(obj, indent=1, sort_keys=True, default=_json_default, allow_nan=True) + "\n"


def read_json(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def is_timing_column(name: str) -> bool:
    """True for a column that holds a wall-clock time (prefix ``timing.``)."""
    return name.startswith(TIMING_PREFIX)


_TIME_KEY_RE = re.compile(r"(^|[._])(time|times|timing|elapsed|seconds|duration)([._]|$)|_time_s$|(^|[._])t_s$")


def _is_time_key(key: str) -> bool:
    return bool(_TIME_KEY_RE.search(key.lower()))


def _flatten(prefix: str, obj, out: dict) -> None:
    if isinstance(obj, dict):
        for k, v in obj.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), v, out)
        return
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, (list, tuple, np.ndarray)):
        arr = list(np.asarray(obj).ravel().tolist()) if isinstance(obj, np.ndarray) else list(obj)
        if all(isinstance(x, (int, float, bool, str)) or x is None for x in arr) and len(arr) <= 8:
            out[prefix] = json.dumps(arr)
        return  # long arrays (per-vertex values) are not results columns
    if obj is None or isinstance(obj, (bool, int, float, str)):
        out[prefix] = obj


def flatten_record(metrics: dict) -> dict:
    """Flatten nested metric dicts into ``"a.b.c"`` columns; time-like keys get the ``timing.`` prefix.

    Scalars are kept, short lists (<= 8 items) become JSON strings, longer arrays
    (per-vertex data) are dropped.
    """
    flat: dict = {}
    _flatten("", metrics, flat)
    out = {}
    for k, v in flat.items():
        if not is_timing_column(k) and _is_time_key(k):
            k = TIMING_PREFIX + k
        out[k] = v
    return out


def _rows_of(record: dict) -> list[dict]:
    if record.get("status") == "ok" and record.get("rows"):
        return [dict(r) for r in record["rows"]]
    return [
        {
            "case": record["case"],
            "label": "",
            "status": "error",
            "error_type": record.get("error_type", ""),
            "error_message": record.get("error_message", ""),
            "input": record.get("input", ""),
        }
    ]


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "True" if v else "False"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    return str(v)


def write_results(records, path, *, timing: bool = True) -> Path:
    """Write ``results.csv``: one row per case and label, deterministic order.

    Rows are sorted by (case, label); columns are :data:`ID_COLUMNS`, the metric
    columns sorted by name, then the ``timing.*`` columns sorted (left out when
    ``timing=False``). Missing values are empty cells, floats ``repr``.
    """
    rows = [r for rec in records for r in _rows_of(rec)]
    rows.sort(key=lambda r: (str(r.get("case", "")), str(r.get("label", ""))))
    keys = set().union(*(r.keys() for r in rows)) if rows else set()
    metric_cols = sorted(k for k in keys if k not in ID_COLUMNS and not is_timing_column(k))
    timing_cols = sorted(k for k in keys if is_timing_column(k)) if timing else []
    cols = list(ID_COLUMNS) + metric_cols + timing_cols
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow([_cell(r.get(c)) for c in cols])
    return write_atomic(path, buf.getvalue())


def _parse_cell(s: str):
    if s == "":
        return None
    if s in ("True", "False"):
        return s == "True"
    try:
        return int(s)
    except ValueError:
        pass
    try:
        return float(s)
    except ValueError:
        return s


def read_results(path, *, timing: bool = True, parse: bool = True) -> list[dict]:
    """Read a ``results.csv`` back as a list of dicts (one per row).

    Parameters
    ----------
    path : str or os.PathLike
        The CSV, or the batch output folder holding ``results.csv``.
    timing : bool, default: True
        Keep the ``timing.*`` columns; ``False`` drops them (for comparing runs).
    parse : bool, default: True
        Turn cells into int / float / bool / None; ``False`` keeps the raw strings.
    """
    p = Path(path)
    if p.is_dir():
        p = p / RESULTS_FILE
    if not p.is_file():
        raise InputFileError(f"no batch results at {p}; run `meshsmooth batch INPUT --out {p.parent}` first")
    with open(p, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    out = []
    for r in rows:
        d = {
            k: (_parse_cell(v) if parse and k not in ID_COLUMNS[:2] else v)
            for k, v in r.items()
            if timing or not is_timing_column(k)
        }
        out.append(d)
    return out
