"""Server load of the Streamlit app: concurrent sessions on real BraTS cases, and memory over uploads.

Usage::

    python3 benchmarks/bench_load.py            # writes benchmarks/results/bench_load.json
    python3 tools/make_bad_inputs_doc.py        # puts the figures into docs/bad_inputs.md

One server (``streamlit run app.py`` on 127.0.0.1), headless Chromium contexts
(one session each). Measured:

0. a warm-up session (imports, numba compilation), reported but not a reference;
1. one session alone: upload a real case and open Metrics (meshes of every
   label, Taubin 15 iterations, every metric): seconds to "Metrics ready"
   (the reference for the concurrent runs, measured in the same run);
2. four concurrent sessions doing the same (two of each case, distinct bytes so
   nothing is shared through the caches): per-session seconds, their ratio to
   the single session, and the server's peak RSS;
3. 30 sequential uploads in one session (Load page only): RSS after each.

Timings are single runs on a shared machine (noisy): read the ratios, not the
seconds.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # test_sessions imports its helpers from conftest

from tests.app.test_sessions import (  # noqa: E402
    CASE_FILES,
    RssSampler,
    app_server,
    case_bytes,
    chromium,
    open_metrics,
    open_session,
    page_text,
    rss_mib,
    start_upload,
    wait_loaded,
    wait_metrics,
)

OUT = ROOT / "benchmarks" / "results" / "bench_load.json"


def full_session(page, name, case, variant):
    t = time.time()
    start_upload(page, name, case_bytes(case, variant))
    wait_loaded(page, name, timeout_s=300)
    open_metrics(page)
    wait_metrics(page, name, timeout_s=600)
    return time.time() - t


def main() -> int:
    for p in CASE_FILES.values():
        if not p.exists():
            print(f"real BraTS data not found at {p}", file=sys.stderr)
            return 1
    fig = {}
    with app_server(max_seconds=1500) as (url, pid), chromium() as browser:
        fig["server RSS at start (MiB)"] = round(rss_mib(pid))
        # Warm-up (imports, numba compilation), not measured.
        ctx, page = open_session(browser, url)
        warm = full_session(page, "warmup_pat0002", "pat0002", 0)
        ctx.close()
        fig["warm-up session, pat0002 (imports and JIT compilation; s)"] = round(warm, 1)
        ctx, page = open_session(browser, url)
        with RssSampler(pid) as rss:
            single = full_session(page, "solo_pat0001", "pat0001", 1)
        ctx.close()
        fig["one session, pat0001 upload to Metrics ready (s)"] = round(single, 1)
        fig["one session: server peak RSS (MiB)"] = round(rss.peak)

        jobs = [(f"c{i}_{case}", case, 10 + i) for i, case in enumerate(["pat0001", "pat0002", "pat0001", "pat0002"])]
        sessions = [open_session(browser, url) for _ in jobs]
        times, errors = {}, []
        # Playwright's sync API is not thread-safe: start all uploads, then poll each page in turn.
        with RssSampler(pid) as rss:
            t0 = time.time()
            for (name, case, variant), (_c, p) in zip(jobs, sessions):
                start_upload(p, name, case_bytes(case, variant))
            for (name, _case, _variant), (_c, p) in zip(jobs, sessions):
                wait_loaded(p, name, timeout_s=300)
                open_metrics(p)
            for (name, _case, _variant), (_c, p) in zip(jobs, sessions):
                wait_metrics(p, name, timeout_s=900)
                times[name] = time.time() - t0
                text = page_text(p)
                if [o for o, _, _ in jobs if o != name and o in text]:
                    errors.append(name)
        for c, _ in sessions:
            c.close()
        fig["four concurrent sessions: all reached Metrics ready"] = "yes" if len(times) == 4 else "no"
        fig["four concurrent sessions: cross-talk (another case's name seen)"] = "none" if not errors else str(errors)
        fig["four concurrent: seconds to the last Metrics ready"] = round(max(times.values()), 1)
        fig["four concurrent: last / single session (ratio)"] = round(max(times.values()) / single, 2)
        fig["four concurrent: server peak RSS (MiB)"] = round(rss.peak)

        ctx, page = open_session(browser, url)
        series = []
        for i in range(30):
            case = "pat0001" if i % 2 == 0 else "pat0002"
            name = f"seq{i:02d}_{case}"
            start_upload(page, name, case_bytes(case, 100 + i))
            wait_loaded(page, name)
            series.append(round(rss_mib(pid)))
        ctx.close()
        fig["30 sequential uploads: RSS after uploads 1, 10, 20, 30 (MiB)"] = (
            f"{series[0]}, {series[9]}, {series[19]}, {series[29]}"
        )
        fig["30 sequential uploads: max RSS over uploads 11-30 minus max over 1-10 (MiB)"] = max(series[10:]) - max(
            series[:10]
        )
        fig["30 sequential uploads: median RSS (MiB)"] = round(statistics.median(series))
    res = {
        "command": "python3 benchmarks/bench_load.py",
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}",
        "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "figures": fig,
        "rss_series_mib": series,
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(res, indent=2) + "\n")
    width = max(len(k) for k in fig)
    for k, v in fig.items():
        print(f"{k:<{width}}  {v}")
    print(f"wrote {OUT.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
