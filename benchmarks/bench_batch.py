"""Benchmark: ``meshsmooth batch`` throughput, cases per minute at 1 and 2 local workers.

Usage::

    python3 benchmarks/bench_batch.py [--cases 8] [--runs 3] [--shape 96,96,80] [--workers 1,2] [--dask]

Cohort (generated here, in a temporary folder): ``--cases`` BraTS-2015-like label
maps of ``--shape`` voxels at 1 mm, each three nested ellipsoids (2 edema outside,
4 enhancing shell, 1 necrotic core) with radii drawn from a seeded generator
(semi-axes 0.22-0.30 of the volume's size), written with nibabel as
``case_XXX/case_XXX_seg.nii.gz``. Settings: the batch defaults (every label and
every composite region: 6 meshes per case; Taubin, 15 iterations; STL).

For each worker count, ``--runs`` batches into fresh output folders; reported:

- ``wall cases/min``: cases / wall time of the whole ``run_batch`` call (start-up of
  the spawn pool, numba's JIT compile in every worker process, results.csv and
  report.html included): what a user waits for.
- ``warm cases/min``: workers x 60 / the median in-worker time of a case, leaving
  out the first case each worker process ran (the one that pays the JIT compile).
- ``speed-up``: the median wall cases/min against the first engine measured in the same run
  (the local pool at the first worker count).

With ``--dask``, the same at each worker count on a ``dask.distributed.LocalCluster``
(``processes=True``, one thread per worker), started once and warmed by one untimed
batch: a long-lived cluster pays the JIT compile once, not per batch.

Medians over the runs. Timings on a shared machine vary; compare ratios.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def make_case(path: Path, seed: int, shape) -> None:
    import nibabel as nib

    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(*[np.arange(s, dtype=np.float32) for s in shape], indexing="ij"), -1)
    c = np.array(shape) / 2 + rng.uniform(-3, 3, 3)
    radii = np.array(shape) * rng.uniform(0.22, 0.30, 3)
    r = np.sqrt((((g - c) / radii) ** 2).sum(-1))
    lab = np.zeros(shape, np.uint8)
    lab[r <= 1.0] = 2
    lab[r <= 0.62] = 4
    lab[r <= 0.35] = 1
    path.parent.mkdir(parents=True, exist_ok=True)
    aff = np.diag([-1.0, -1.0, 1.0, 1.0])
    nib.save(nib.Nifti1Image(lab.astype(np.float32), aff), str(path))


def make_cohort(root: Path, n: int, shape) -> None:
    for i in range(n):
        make_case(root / f"case_{i:03d}" / f"case_{i:03d}_seg.nii.gz", 100 + i, shape)


def warm_case_seconds(records) -> list:
    """In-worker seconds per case, without each worker's first case (the JIT compile)."""
    by_pid = {}
    for r in records:
        if r.get("status") == "ok":
            by_pid.setdefault(r["worker"]["pid"], []).append(r)
    out = []
    for recs in by_pid.values():
        recs.sort(key=lambda r: r["worker"]["started_unix"])
        out.extend(r["timing"]["total_s"] for r in recs[1:])
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=8)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--shape", default="96,96,80")
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--dask", action="store_true", help="also time a warm dask LocalCluster")
    args = ap.parse_args(argv)
    shape = tuple(int(x) for x in args.shape.split(","))
    workers = [int(w) for w in args.workers.split(",")]

    from meshsmooth.batch.runner import run_batch

    with tempfile.TemporaryDirectory(prefix="bench_batch_") as tmp:
        tmp = Path(tmp)
        make_cohort(tmp / "in", args.cases, shape)
        results = {}
        for w in workers:
            walls, warm = [], []
            for k in range(args.runs):
                out = tmp / f"out_w{w}_r{k}"
                t0 = time.perf_counter()
                s = run_batch(tmp / "in", out, workers=w, progress=False)
                walls.append(time.perf_counter() - t0)
                assert s.failed == 0 and s.processed == args.cases, s
                warm.extend(warm_case_seconds(s.records))
                print(f"  workers={w} run {k + 1}/{args.runs}: {walls[-1]:.1f} s", file=sys.stderr)
            results[("local", w)] = (statistics.median(walls), statistics.median(warm) if warm else float("nan"))
        if args.dask:
            from dask.distributed import LocalCluster

            for w in workers:
                with LocalCluster(n_workers=w, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
                    run_batch(tmp / "in", tmp / f"dask_warm_w{w}", scheduler=cluster.scheduler_address, progress=False)
                    walls, warm = [], []
                    for k in range(args.runs):
                        out = tmp / f"dask_w{w}_r{k}"
                        t0 = time.perf_counter()
                        s = run_batch(tmp / "in", out, scheduler=cluster.scheduler_address, progress=False)
                        walls.append(time.perf_counter() - t0)
                        assert s.failed == 0 and s.processed == args.cases, s
                        warm.extend(r["timing"]["total_s"] for r in s.records)
                        print(f"  dask workers={w} run {k + 1}/{args.runs}: {walls[-1]:.1f} s", file=sys.stderr)
                results[("dask", w)] = (statistics.median(walls), statistics.median(warm))
    base = args.cases * 60.0 / results[("local", workers[0])][0]
    print(
        f"\ncohort: {args.cases} generated cases of {shape[0]}x{shape[1]}x{shape[2]} voxels "
        f"(3 nested labels, 6 meshes each), defaults (taubin x15, stl); {os.cpu_count()} cores; "
        f"median of {args.runs} runs"
    )
    print(
        f"{'engine':>8}{'workers':>8}{'wall s':>9}{'wall cases/min':>16}{'warm s/case':>13}{'warm cases/min':>16}"
        f"{'speed-up':>10}"
    )
    for (engine, w), (wall, warm) in results.items():
        cpm = args.cases * 60.0 / wall
        print(f"{engine:>8}{w:>8}{wall:>9.1f}{cpm:>16.2f}{warm:>13.2f}{w * 60.0 / warm:>16.2f}{cpm / base:>10.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
