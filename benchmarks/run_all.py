"""Run every benchmark script in sequence, print all their tables, and write ``benchmarks/RESULTS.md``.

Run from the project root::

    python3 benchmarks/run_all.py            # full runs (tens of minutes on 2 cores)
    python3 benchmarks/run_all.py --quick    # smoke run of every script (a few minutes)

Each ``benchmarks/bench_*.py`` runs in its own Python process (so one script's
JIT compilation, caches and memory do not colour the next one's figures), with
``--quick`` passed on when given (a script that does not accept it is rerun
with the smaller settings of ``QUICK_FALLBACK``, or its defaults). Output streams to the terminal as
it comes and is collected,
with each script's exit status and duration, into ``RESULTS.md`` (written
atomically at the end; ``--output`` to write elsewhere). A failing script is
reported and the others still run; the exit status is 1 if any failed.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
# Scripts that must run in this order come first; any other bench_*.py follows alphabetically.
PREFERRED_ORDER = ("bench_smoothing.py", "bench_metrics.py", "bench_multilabel.py", "bench_pipeline.py")
# With --quick, scripts that reject ``--quick`` get these smaller settings instead (their own
# options; a script missing here, or rejecting these too, runs with its defaults).
QUICK_FALLBACK = {
    "bench_batch.py": ["--cases", "2", "--runs", "1"],
    "bench_browser.py": ["--repeats", "2", "--cases", "sample"],
}


def find_scripts(folder: Path = HERE) -> list:
    """The benchmark scripts of ``folder``: ``bench_*.py``, preferred ones first."""
    found = sorted(p.name for p in folder.glob("bench_*.py"))
    ordered = [n for n in PREFERRED_ORDER if n in found] + [n for n in found if n not in PREFERRED_ORDER]
    return [folder / n for n in ordered]


def _stream(cmd: list, timeout_s: float | None) -> tuple:
    """Run ``cmd``, echoing its combined output live; return (exit status, output, seconds)."""
    t0 = time.perf_counter()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, bufsize=1
    )
    lines = []
    try:
        for line in proc.stdout:
            sys.stdout.write(line)
            sys.stdout.flush()
            lines.append(line)
            if timeout_s is not None and time.perf_counter() - t0 > timeout_s:
                proc.kill()
                lines.append(f"\n[run_all: stopped after {timeout_s:.0f} s (--timeout)]\n")
                break
        rc = proc.wait()
    except KeyboardInterrupt:
        proc.kill()
        proc.wait()
        raise
    return rc, "".join(lines), time.perf_counter() - t0


def run_script(script: Path, *, quick: bool, timeout_s: float | None = None) -> dict:
    """Run one script; returns ``{name, command, rc, seconds, output}``."""
    cmd = [sys.executable, str(script.relative_to(ROOT))] + (["--quick"] if quick else [])
    print(f"\n===== {' '.join(['python3'] + cmd[1:])} =====\n", flush=True)
    rc, out, secs = _stream(cmd, timeout_s)
    if quick and rc == 2 and "unrecognized arguments: --quick" in out:
        fallback = QUICK_FALLBACK.get(script.name, [])
        cmd = cmd[:-1] + fallback
        print(
            f"[run_all: {script.name} takes no --quick; running it with "
            f"{' '.join(fallback) if fallback else 'its defaults'}]\n",
            flush=True,
        )
        rc, out, secs = _stream(cmd, timeout_s)
        if rc == 2 and fallback and "unrecognized arguments" in out:
            cmd = cmd[: len(cmd) - len(fallback)]
            print(f"[run_all: {script.name} rejects those too; running it with its defaults]\n", flush=True)
            rc, out, secs = _stream(cmd, timeout_s)
    return {"name": script.name, "command": " ".join(["python3"] + cmd[1:]), "rc": rc, "seconds": secs, "output": out}


def format_results(results: list, *, quick: bool, started: str, machine: str) -> str:
    """The Markdown of ``RESULTS.md``: a summary table, then every script's output."""
    mode = "--quick (smoke run: fewer inputs and runs)" if quick else "full"
    lines = [
        "# Benchmark results",
        "",
        f"Produced by `python3 benchmarks/run_all.py{' --quick' if quick else ''}` on {started} ({mode}).",
        f"Machine: {machine}.",
        "Each script's own header says what it measures and how; times are medians of "
        "repeated runs, ratios are against a reference measured in the same run.",
        "",
        "| script | status | duration (s) |",
        "| --- | --- | ---: |",
    ]
    for r in results:
        status = "ok" if r["rc"] == 0 else f"FAILED (exit {r['rc']})"
        lines.append(f"| `{r['name']}` | {status} | {r['seconds']:.0f} |")
    for r in results:
        lines += ["", f"## {r['name']}", "", f"`{r['command']}` (exit {r['rc']}, {r['seconds']:.0f} s)", ""]
        lines.append(_strip_title(r["output"]).rstrip())
    return "\n".join(lines) + "\n"


def _strip_title(text: str) -> str:
    """Demote a script's own top-level Markdown headings so RESULTS.md keeps one title."""
    return "\n".join(("##" + ln[1:]) if ln.startswith("# ") else ln for ln in text.splitlines())


def _machine() -> str:
    sys.path.insert(0, str(HERE))
    try:
        from _common import describe_machine

        return describe_machine()
    except Exception as exc:  # the summary must still be written
        return f"unknown ({exc})"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="pass --quick to every script (smoke run)")
    ap.add_argument(
        "--only", nargs="+", metavar="NAME", help="run only these scripts (e.g. bench_pipeline or bench_pipeline.py)"
    )
    ap.add_argument(
        "--timeout",
        type=float,
        default=None,
        metavar="S",
        help="stop a script that runs longer than S seconds (reported as failed)",
    )
    ap.add_argument(
        "--output",
        type=Path,
        default=HERE / "RESULTS.md",
        help="where to write the combined results (default benchmarks/RESULTS.md)",
    )
    args = ap.parse_args(argv)
    scripts = find_scripts()
    if args.only:
        want = {n if n.endswith(".py") else n + ".py" for n in args.only}
        unknown = want - {s.name for s in scripts}
        if unknown:
            ap.error(f"no such benchmark script(s) {sorted(unknown)}; found {[s.name for s in scripts]}")
        scripts = [s for s in scripts if s.name in want]
    if not scripts:
        print(f"no bench_*.py scripts in {HERE}")
        return 1
    started = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    machine = _machine()
    print(f"Running {len(scripts)} benchmark script(s): {', '.join(s.name for s in scripts)}", flush=True)
    results = [run_script(s, quick=args.quick, timeout_s=args.timeout) for s in scripts]
    text = format_results(results, quick=args.quick, started=started, machine=machine)
    tmp = args.output.with_name(args.output.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, args.output)
    print("\n===== summary =====")
    for r in results:
        status = "ok" if r["rc"] == 0 else f"FAILED (exit {r['rc']})"
        print(f"{r['name']:24s} {status:18s} {r['seconds']:7.0f} s")
    print(f"written: {args.output}")
    return 0 if all(r["rc"] == 0 for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
