"""Benchmark: 15 Taubin iterations, meshsmooth vs VTK windowed sinc vs a paper-style scipy Taubin.

Usage::

    python3 benchmarks/bench_smoothing.py [--quick] [--runs 5] [--sizes 40k,100k,1m,10m]

Meshes (marching cubes done here with scikit-image, faces made outward):

- ``brats-wt``: whole tumour (labels != 0) of BraTS 2013 pat0001 (~40K vertices)
- ``brain``: the rounded brain mask of pat0001 (~100K vertices)
- ``1m``: the pat0001 whole tumour zoomed x5.72 (linear interpolation, level 0.5), ~1M vertices
- ``10m``: ten disjoint translated copies of the 1M mesh (same local structure,
  10x the size) -- skipped with ``--quick``

For each mesh and each contender, the median of ``--runs`` timed runs after one
warm-up run (numba compiles during the warm-up, once per process); VTK and ours
(build and iterations) are timed in turns, one run of each in every round, so
background load hits them alike (the paper style before them and the scipy
fallback after, each in its own turns; see ``bench_mesh``):

- ``vtk``: ``pyvista.PolyData.smooth_taubin(n_iter=15)`` (vtkWindowedSincPolyDataFilter,
  single-threaded in the PyPI wheel), PolyData built beforehand, not timed.
- ``paper``: the reference paper's Algorithm 1 in scipy: build the adjacency A
  (COO of the face edges -> CSR, duplicates set to 1) and the degree d, then 15 x (lam, mu) steps of
  ``C = A V / d; V += f (C - V)``.
- ``ours``: :func:`meshsmooth.smoothing.operators.build_operator` (numba CSR build) then
  :func:`meshsmooth.smoothing.methods.smooth_taubin` with that operator (numba kernel).
- ``ours-scipy``: the same with ``MESHSMOOTH_NO_NUMBA=1`` (up to 1M vertices).

Memory: peak resident-set (RSS) increase during one ``ours`` build+smooth call
over the RSS just before it, sampled every 2 ms by a thread (psutil); numba's
allocations are invisible to tracemalloc, hence RSS.

Every ratio is against VTK measured in the same run on the same mesh.

Linearity (with the 10M mesh): besides 10M total / (10 x 1M total) from the table's
rows, ours in total on the 1M and the 10M mesh timed in turns with each other
(``print_linearity``), both under the same background load.
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import measure_peak_rss, time_interleaved  # noqa: E402  (peak RSS in MiB)

BRATS = ROOT.parent / "shared" / "data" / "brats2015" / "brats_2013_pat0001_1"
LAM, MU, ITERS = 0.5, -0.53, 15


# ----------------------------------------------------------------------------- meshes


def _load(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import nibabel as nib

    img = nib.load(str(path))
    return np.rint(np.asanyarray(img.dataobj)).astype(np.int16), img.affine


def _surface(mask: np.ndarray, affine: np.ndarray, step_mm=None):
    from skimage.measure import marching_cubes

    m = np.pad(mask.astype(np.float32), 1)
    v, f, _, _ = marching_cubes(m, 0.5, gradient_direction="ascent")
    v = (v - 1.0) @ affine[:3, :3].T + affine[:3, 3]
    f = np.ascontiguousarray(f, dtype=np.int64)
    if np.linalg.det(affine[:3, :3]) < 0:
        f = f[:, ::-1].copy()
    return np.ascontiguousarray(v, dtype=np.float64), f


def _crop(mask):
    idx = np.argwhere(mask)
    lo, hi = idx.min(0), idx.max(0) + 1
    return mask[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]


def build_meshes(sizes):
    out = {}
    lab, aff = _load(BRATS / "OTMultiClass.nii.gz")
    wt = lab != 0
    if "40k" in sizes:
        out["brats-wt"] = _surface(wt, aff)
    if "100k" in sizes:
        brain, baff = _load(BRATS / "brainmask.nii.gz")
        out["brain"] = _surface(brain != 0, baff)
    if "1m" in sizes or "10m" in sizes:
        from scipy import ndimage

        # Zoom 5.72 (0.175 mm voxels): ~1.0M vertices; surface vertices grow as zoom^2.
        z = ndimage.zoom(_crop(wt).astype(np.float32), 5.72, order=1) >= 0.5
        v, f = _surface(z, np.diag([1 / 5.72, 1 / 5.72, 1 / 5.72, 1.0]))
        if "1m" in sizes:
            out["1m"] = (v, f)
        if "10m" in sizes:
            width = v[:, 0].max() - v[:, 0].min() + 5.0
            vs = [v + [k * width, 0, 0] for k in range(10)]
            fs = [f + k * len(v) for k in range(10)]
            out["10m"] = (np.concatenate(vs), np.concatenate(fs))
            del vs, fs
    return out


# ----------------------------------------------------------------------------- contenders


def paper_build(v, f):
    import scipy.sparse as sp

    n = len(v)
    i = np.concatenate([f[:, 0], f[:, 1], f[:, 2], f[:, 1], f[:, 2], f[:, 0]])
    j = np.concatenate([f[:, 1], f[:, 2], f[:, 0], f[:, 0], f[:, 1], f[:, 2]])
    A = sp.coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n)).tocsr()  # sums duplicates
    A.data[:] = 1.0  # an edge shared by two faces is one neighbour
    d = np.asarray(A.sum(axis=1)).ravel()
    d[d == 0] = 1.0
    return A, d[:, None]


def paper_iterate(v, A, d):
    V = v.copy()
    for _ in range(ITERS):
        for fac in (LAM, MU):
            C = A @ V / d
            V += fac * (C - V)
    return V


def vtk_polydata(v, f):
    import pyvista as pv

    cells = np.hstack([np.full((len(f), 1), 3, np.int64), f]).ravel()
    return pv.PolyData(v, cells)


def vtk_smooth(pd):
    return pd.smooth_taubin(n_iter=ITERS)


def bench_mesh(name, v, f, runs, with_scipy_fallback):
    """One table row, medians of ``runs`` after one warm-up each.

    VTK and our build and iterations are timed in turns (VTK, ours build, ours
    iter, VTK, ...), so a change of background load between blocks of runs cannot
    bias the ratios; timing in blocks, ours first, would favour ours (our iterations
    on the 10M mesh took 2.2-3.0 s after VTK had run on it against 2.5-2.6 s before:
    noise, not a slowdown that blocks would avoid). The paper-style scipy build and
    iterations are timed before, in turns of their own."""
    from meshsmooth.core import kernels as _kernels
    from meshsmooth.smoothing.methods import smooth_taubin
    from meshsmooth.smoothing.operators import build_operator

    row = {"mesh": name, "n": len(v), "m": len(f)}
    os.environ["MESHSMOOTH_NO_NUMBA"] = "0"
    assert _kernels.numba_enabled(), "numba kernels unavailable: timing would be the fallback"
    A, d = paper_build(v, f)
    timings = time_interleaved(
        {
            "paper_build": lambda: paper_build(v, f),
            "paper_iter": lambda: paper_iterate(v, A, d),
        },
        runs=runs,
    )
    gc.collect()
    op = build_operator(v, f)
    ours = {
        "ours_build": lambda: build_operator(v, f),
        "ours_iter": lambda: smooth_taubin(v, f, iterations=ITERS, operator=op),
    }
    pd = vtk_polydata(v, f)
    timings.update(time_interleaved({"vtk": lambda: vtk_smooth(pd), **ours}, runs=runs))
    row.update({k: t.median_s for k, t in timings.items()})
    # Agreement with the paper-style reference (same maths, float64).
    ref = paper_iterate(v, A, d)
    got = smooth_taubin(v, f, iterations=ITERS, operator=op)
    diag = float(np.linalg.norm(v.max(0) - v.min(0)))
    row["max_diff_rel"] = float(np.abs(got - ref).max() / diag)
    del op, ref, got  # the lambdas above still hold pd, A and d
    gc.collect()
    row["ours_peak_mb"], _ = measure_peak_rss(
        lambda: smooth_taubin(v, f, iterations=ITERS, operator=build_operator(v, f))
    )
    if with_scipy_fallback:
        os.environ["MESHSMOOTH_NO_NUMBA"] = "1"
        op = build_operator(v, f)
        timings = time_interleaved(
            {
                "ours-scipy_build": lambda: build_operator(v, f),
                "ours-scipy_iter": lambda: smooth_taubin(v, f, iterations=ITERS, operator=op),
            },
            runs=runs,
        )
        row.update({k: t.median_s for k, t in timings.items()})
        del op
        gc.collect()
    os.environ.pop("MESHSMOOTH_NO_NUMBA", None)
    return row


HEADER = (
    f"{'mesh':9} {'verts':>10} {'vtk s':>8} {'paper b+i s':>12} {'ours build':>10} "
    f"{'ours iter':>9} {'ours tot':>8} {'tot/vtk':>7} {'iter/vtk':>8} {'tot/paper':>9} "
    f"{'peak MB':>8} {'scipy tot/vtk':>13} {'|d|/diag':>9}"
)


def format_row(r) -> str:
    tot = r["ours_build"] + r["ours_iter"]
    paper = r["paper_build"] + r["paper_iter"]
    sc = ""
    if "ours-scipy_build" in r:
        sc = f"{(r['ours-scipy_build'] + r['ours-scipy_iter']) / r['vtk']:.3f}"
    return (
        f"{r['mesh']:9} {r['n']:>10,} {r['vtk']:8.3f} {paper:12.3f} {r['ours_build']:10.3f} "
        f"{r['ours_iter']:9.3f} {tot:8.3f} {tot / r['vtk']:7.3f} "
        f"{r['ours_iter'] / r['vtk']:8.3f} {tot / paper:9.3f} {r['ours_peak_mb']:8.0f} "
        f"{sc:>13} {r['max_diff_rel']:9.1e}"
    )


def print_summary(rows):
    big = {r["mesh"]: r for r in rows}
    if "1m" in big and "10m" in big:
        t1 = big["1m"]["ours_build"] + big["1m"]["ours_iter"]
        t10 = big["10m"]["ours_build"] + big["10m"]["ours_iter"]
        print(f"\n10M total / (10 x 1M total) = {t10 / (10 * t1):.3f}")
    for r in rows:
        print(
            f"{r['mesh']}: paper build / paper (build + iter) = "
            f"{r['paper_build'] / (r['paper_build'] + r['paper_iter']):.2f}; "
            f"ours build / paper build = {r['ours_build'] / r['paper_build']:.3f}; "
            f"load average after = {r['load']:.1f}"
        )
    print(
        "\nTimes: medians of runs after one warm-up; VTK and ours timed in turns;"
        "\n'paper b+i' = scipy build + iterations;"
        "\npeak MB: peak RSS increase of one ours build+smooth call; |d|/diag: max difference"
        "\nours vs paper-style Taubin, relative to the bounding-box diagonal."
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="skip the 10M-vertex mesh")
    ap.add_argument("--runs", type=int, default=5, help="timed runs per measurement (>= 5)")
    ap.add_argument("--sizes", default="40k,100k,1m,10m", help="comma-separated subset of 40k,100k,1m,10m")
    a = ap.parse_args(argv)
    sizes = set(a.sizes.split(","))
    if a.quick:
        sizes.discard("10m")
    if not BRATS.exists():
        sys.exit(f"BraTS data not found at {BRATS}")
    import numba
    import vtk

    from meshsmooth.core import kernels as _kernels

    print(
        f"numba {numba.__version__} threads={numba.get_num_threads()}, vtk "
        f"{vtk.vtkVersion.GetVTKVersion()}, cores={os.cpu_count()}, runs={a.runs}, "
        f"load average {os.getloadavg()[0]:.1f}, meshsmooth kernel threads now "
        f"{_kernels.thread_count()} (MESHSMOOTH_THREADS={os.environ.get('MESHSMOOTH_THREADS')})"
    )
    t = time.perf_counter()
    meshes = build_meshes(sizes)
    print(
        f"meshes built in {time.perf_counter() - t:.1f} s: "
        + ", ".join(f"{k} {len(v[0]):,} verts" for k, v in meshes.items())
    )
    rows = []
    print()
    print(HEADER)
    print("-" * len(HEADER), flush=True)
    # The 1M mesh (72 MB) is kept for the linearity check in turns with the 10M one.
    small = meshes.get("1m") if "10m" in meshes else None
    for name in ("brats-wt", "brain", "1m", "10m"):
        if name not in meshes:
            continue
        v, f = meshes.pop(name)
        row = bench_mesh(name, v, f, a.runs, with_scipy_fallback=len(v) <= 1_200_000)
        row["load"] = os.getloadavg()[0]
        rows.append(row)
        print(format_row(row), flush=True)
        if name == "10m" and small is not None:
            print_linearity(small, (v, f), a.runs)
        del v, f
        gc.collect()
    print_summary(rows)


def print_linearity(small, big, runs):
    """Ours in total (build + 15 iterations) on the 1M and the 10M mesh, timed in turns
    (1M, 10M, 1M, ...) with nothing else between them, so that both see the same
    background load; the table's rows time each mesh in its own block, minutes apart."""
    from meshsmooth.smoothing.methods import smooth_taubin
    from meshsmooth.smoothing.operators import build_operator

    def total(v, f):
        return lambda: smooth_taubin(v, f, iterations=ITERS, operator=build_operator(v, f))

    gc.collect()
    t = time_interleaved({"1m": total(*small), "10m": total(*big)}, runs=runs)
    r = t["10m"].median_s / (10 * t["1m"].median_s)
    per = [b / (10 * s) for s, b in zip(t["1m"].times_s, t["10m"].times_s)]
    print(
        f"linearity, ours total in turns (median of {runs}): 1M {t['1m'].median_s:.3f} s, "
        f"10M {t['10m'].median_s:.3f} s, 10M / (10 x 1M) = {r:.3f} "
        f"(per round {min(per):.2f}-{max(per):.2f})",
        flush=True,
    )


if __name__ == "__main__":
    main()
