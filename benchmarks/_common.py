"""Shared helpers of the benchmark scripts: timing, peak memory, tables, machine notes.

Any ``benchmarks/bench_*.py`` may import it (``from _common import ...`` when run
as a script from the project root, since the script's folder is on ``sys.path``).

Conventions
-----------
- A timing is the **median of ``runs`` timed calls after ``warmup`` untimed calls**;
  the first (warm-up) call is timed too and reported on its own, because it is
  what a user pays once per process (numba JIT compilation or cache loading,
  lazy imports, first-touch page faults).
- Ratios compare two pipelines measured **in the same process, interleaved**
  (A, B, A, B, ...), so that the background load of a shared machine hits both.
- Peak memory has two flavours, and every table says which:

  ``rss``   peak resident set size of the whole process during the call, in MiB
            above the RSS at its start. Linux: the kernel's high-water mark
            (``VmHWM``), reset before the call by writing ``5`` to
            ``/proc/self/clear_refs`` after ``malloc_trim(0)`` (so memory freed
            by earlier calls but kept by the allocator does not hide the peak); elsewhere (or if the reset is refused)
            psutil's RSS sampled every 2 ms in a thread (may miss short spikes).
            Counts everything: numpy, VTK's C++ heap, numba, Python objects.
  ``traced`` peak of :mod:`tracemalloc` during the call, in MiB: memory
            allocated through Python's allocators (numpy arrays included),
            *not* VTK's or numba's own C/C++ allocations. Tracing slows the
            call, so it is measured in a separate, untimed call.
"""

from __future__ import annotations

import gc
import os
import platform
import statistics
import sys
import threading
import time
import tracemalloc
from dataclasses import dataclass, field

__all__ = [
    "Timing",
    "time_call",
    "time_interleaved",
    "measure_peak_rss",
    "measure_peak_traced",
    "format_table",
    "print_table",
    "describe_machine",
    "add_common_arguments",
]

MIB = float(1 << 20)


@dataclass
class Timing:
    """Times of one callable, seconds."""

    label: str
    first_s: float  # the first (warm-up) call: JIT compile / cache load / imports included
    times_s: list = field(default_factory=list)  # wall-clock of the timed calls, in order
    cpu_s: list = field(default_factory=list)  # process CPU time (all threads) of the same calls

    @property
    def cpu_median_s(self) -> float:
        """Median process CPU time: less disturbed than wall time by other processes on a
        shared machine, but it adds up the threads of multi-threaded (numba) code."""
        return statistics.median(self.cpu_s)

    @property
    def median_s(self) -> float:
        return statistics.median(self.times_s)

    @property
    def min_s(self) -> float:
        return min(self.times_s)

    @property
    def spread(self) -> float:
        """(max - min) / median of the timed calls: a noise indicator (0 = steady)."""
        med = self.median_s
        return (max(self.times_s) - min(self.times_s)) / med if med > 0 else 0.0


def _timed(fn):
    t, c = time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - t, time.process_time() - c, out


def time_call(fn, *, runs: int = 5, warmup: int = 1, label: str = "") -> Timing:
    """Median timing of ``fn()`` (no arguments) after ``warmup`` untimed calls.

    Parameters
    ----------
    fn : callable
    runs : int, default: 5
        Timed calls (>= 1).
    warmup : int, default: 1
        Calls before timing (>= 1); the first one's time is kept as ``first_s``.
    """
    if runs < 1 or warmup < 1:
        raise ValueError(f"runs and warmup must be >= 1, got runs={runs}, warmup={warmup}")
    first = _timed(fn)[0]
    for _ in range(warmup - 1):
        fn()
    out = Timing(label, first)
    for _ in range(runs):
        gc.collect()
        wall, cpu, _ = _timed(fn)
        out.times_s.append(wall)
        out.cpu_s.append(cpu)
    return out


def time_interleaved(fns: dict, *, runs: int = 5, warmup: int = 1) -> dict:
    """Time several callables in turns (A, B, C, A, B, C, ...) so background load hits all alike.

    Parameters
    ----------
    fns : dict of str -> callable
    runs, warmup : int
        As in :func:`time_call`; every callable gets ``warmup`` calls first, in turn.

    Returns
    -------
    dict of str -> Timing
    """
    if runs < 1 or warmup < 1:
        raise ValueError(f"runs and warmup must be >= 1, got runs={runs}, warmup={warmup}")
    out = {}
    for name, fn in fns.items():
        out[name] = Timing(name, _timed(fn)[0])
    for _ in range(warmup - 1):
        for fn in fns.values():
            fn()
    for _ in range(runs):
        for name, fn in fns.items():
            gc.collect()
            wall, cpu, _ = _timed(fn)
            out[name].times_s.append(wall)
            out[name].cpu_s.append(cpu)
    return out


def _read_status_kib(field_name: str):
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith(field_name + ":"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def _reset_hwm() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def _trim_heap() -> None:
    """Give freed heap memory back to the OS (glibc), so that a call's peak is not hidden by
    pages an earlier call freed but the allocator kept resident."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def measure_peak_rss(fn) -> tuple:
    """Peak RSS of the process during ``fn()``, MiB above the RSS at the start, and the method.

    Returns
    -------
    (float, str)
        The peak increase in MiB, and ``"VmHWM"`` (kernel high-water mark, exact)
        or ``"psutil-sampled"`` (2 ms sampling; may miss short spikes).
    """
    gc.collect()
    _trim_heap()
    if _reset_hwm():
        start = _read_status_kib("VmRSS")
        fn()
        peak = _read_status_kib("VmHWM")
        if start is not None and peak is not None:
            return max(peak - start, 0) / 1024.0, "VmHWM"
    import psutil

    proc = psutil.Process()
    start = proc.memory_info().rss
    peak = [start]
    done = threading.Event()

    def sample():
        while not done.is_set():
            peak[0] = max(peak[0], proc.memory_info().rss)
            time.sleep(0.002)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    try:
        fn()
    finally:
        done.set()
        th.join()
    peak[0] = max(peak[0], proc.memory_info().rss)
    return (peak[0] - start) / MIB, "psutil-sampled"


def measure_peak_traced(fn) -> float:
    """Peak of :mod:`tracemalloc` during ``fn()``, MiB (Python/numpy allocations only)."""
    gc.collect()
    was = tracemalloc.is_tracing()
    if not was:
        tracemalloc.start()
    tracemalloc.reset_peak()
    base = tracemalloc.get_traced_memory()[0]
    try:
        fn()
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        if not was:
            tracemalloc.stop()
    return max(peak - base, 0) / MIB


def _cell(x, fmt):
    if x is None:
        return "-"
    if isinstance(x, str):
        return x
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return f"{x:,}"
    return format(x, fmt)


def format_table(rows: list, columns: list, *, title: str | None = None, floatfmt: str = ".3g") -> str:
    """A GitHub-flavoured Markdown table.

    Parameters
    ----------
    rows : list of dict
    columns : list of str or (key, header) or (key, header, format)
        Which keys to show, in order; a format applies to floats (default ``floatfmt``).
    title : str, optional
        Printed as a bold line above the table.
    """
    cols = []
    for c in columns:
        if isinstance(c, str):
            cols.append((c, c, floatfmt))
        elif len(c) == 2:
            cols.append((c[0], c[1], floatfmt))
        else:
            cols.append(tuple(c))
    cells = [[_cell(r.get(k), f) for k, _, f in cols] for r in rows]
    heads = [h for _, h, _ in cols]
    widths = [max([len(h), 3] + [len(row[i]) for row in cells]) for i, h in enumerate(heads)]
    numeric = [all(_looks_numeric(row[i]) for row in cells) and cells for i in range(len(cols))]

    def line(vals):
        return "| " + " | ".join(v.rjust(w) if num else v.ljust(w) for v, w, num in zip(vals, widths, numeric)) + " |"

    out = []
    if title:
        out += [f"**{title}**", ""]
    out.append(line(heads))
    out.append("| " + " | ".join(("-" * (w - 1) + ":") if num else "-" * w for w, num in zip(widths, numeric)) + " |")
    out += [line(r) for r in cells]
    return "\n".join(out)


def _looks_numeric(s: str) -> bool:
    if s.strip() in ("-", ""):
        return True
    t = s.replace(",", "").strip().removesuffix("x").removesuffix("%").strip()
    try:
        float(t)
        return True
    except ValueError:
        return False


def print_table(rows: list, columns: list, *, title: str | None = None, floatfmt: str = ".3g") -> None:
    """Print :func:`format_table` followed by a blank line (flushed, for ``run_all.py``)."""
    print(format_table(rows, columns, title=title, floatfmt=floatfmt))
    print(flush=True)


def describe_machine() -> str:
    """One line: CPUs, load average, Python, numpy/numba/VTK versions."""
    parts = [f"{os.cpu_count()} CPUs"]
    try:
        load = os.getloadavg()
        parts.append(f"load average {load[0]:.1f}/{load[1]:.1f}/{load[2]:.1f}")
    except OSError:
        pass
    parts.append(f"Python {platform.python_version()}")
    for mod in ("numpy", "scipy", "numba", "vtk", "skimage"):
        m = sys.modules.get(mod)
        if m is None:
            try:
                m = __import__(mod)
            except Exception:
                continue
        ver = getattr(m, "__version__", None)
        if mod == "vtk" and ver is None:
            try:
                ver = m.vtkVersion.GetVTKVersion()
            except Exception:
                ver = None
        if ver:
            parts.append(f"{mod} {ver}")
    return ", ".join(parts)


def add_common_arguments(parser) -> None:
    """``--quick`` and ``--runs`` (the options every script takes)."""
    parser.add_argument(
        "--quick", action="store_true", help="smaller inputs and 3 timed runs (a smoke run, minutes at most)"
    )
    parser.add_argument(
        "--runs", type=int, default=None, help="timed runs per measurement (median reported); default 5, 3 with --quick"
    )
