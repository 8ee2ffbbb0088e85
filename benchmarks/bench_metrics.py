"""Speed of the metrics (curvature, quality, deviation) against VTK's filters.

Run from the project root::

    python3 benchmarks/bench_metrics.py            # BraTS surface + synthetic ~1M vertices
    python3 benchmarks/bench_metrics.py --quick    # BraTS surface (or a ball) only, 3 runs

Each figure is the median of ``--runs`` (>= 3) timed runs after one warm-up run
(which also compiles the numba kernels); ours and VTK's runs alternate, so a
load change on a shared machine hits both. Ratios are ours / VTK's, measured in
the same run on the same mesh: below 1 means faster than VTK.

References (VTK through pyvista, single-threaded in the PyPI wheel):

- curvature: ``PolyData.curvature('mean')`` + ``curvature('gaussian')``
  (vtkCurvatures, twice: it computes one kind per call) against
  :func:`meshsmooth.metrics.curvature.compute_curvature` (H and K together).
- quality: ``cell_quality(['radius_ratio', 'min_angle'])`` (vtkCellQuality)
  against :func:`meshsmooth.metrics.quality.compute_triangle_quality` (both in one pass).
- self-intersections (of the smoothed mesh): our time only; VTK has no
  single-mesh equivalent at this size.
- deviation: ``compute_implicit_distance`` (vtkImplicitPolyDataDistance, exact
  unsigned distance = |signed|, one direction, vertices of the smoothed mesh to
  the original surface) against
  :func:`meshsmooth.metrics.deviation.compute_point_to_surface_distances` (same
  direction). The symmetric :func:`compute_deviation` (both directions) is
  listed against two VTK calls.

The figures also check agreement: max |ours - VTK| of the distances, and the
aspect ratio against VTK's radius ratio.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's meshsmooth, as the other scripts, installed or not
BRATS = ROOT.parent / "shared" / "data" / "brats2015" / "brats_2013_pat0001_1" / "OTMultiClass.nii.gz"


def _median_times(ours, ref, runs):
    """Medians of ``runs`` timings of each, run alternately (so load drifts on a
    shared machine hit both alike), after one warm-up of each."""
    ours()  # warm-up (and numba compilation)
    ref()
    t_ours, t_ref = [], []
    for _ in range(runs):
        for fn, acc in ((ours, t_ours), (ref, t_ref)):
            t = time.perf_counter()
            fn()
            acc.append(time.perf_counter() - t)
    return statistics.median(t_ours), statistics.median(t_ref)


def _marching_cubes(mask, spacing=(1.0, 1.0, 1.0)):
    from skimage.measure import marching_cubes

    padded = np.pad(mask.astype(np.float32), 1)
    v, f, _, _ = marching_cubes(padded, 0.5, spacing=spacing, gradient_direction="ascent")
    v -= np.asarray(spacing)  # undo the padding
    return v.astype(np.float64), f.astype(np.int64)


def _brats_mask():
    import nibabel as nib

    if not BRATS.exists():
        return None
    labels = np.rint(np.asarray(nib.load(str(BRATS)).dataobj)).astype(np.int16)
    return labels != 0


def _ball_mask(r=40):
    n = 2 * r + 8
    g = np.mgrid[:n, :n, :n] - (n - 1) / 2
    return (g**2).sum(0) <= r * r


def _brats_surface():
    mask = _brats_mask()
    if mask is None:
        print(f"note: {BRATS} not found; using a voxel ball of radius 40 instead")
        return "ball r=40 (no BraTS data)", *_marching_cubes(_ball_mask())
    try:
        from meshsmooth.io.nifti import load_labels
        from meshsmooth.surface.extract import extract_surface

        m = extract_surface(load_labels(BRATS), None)
        return "BraTS pat0001 labels!=0", m.vertices, m.faces
    except Exception as exc:  # the project's surface module is optional here
        print(f"note: meshsmooth.surface.extract unavailable ({exc}); using skimage directly")
        return "BraTS pat0001 labels!=0", *_marching_cubes(mask)


def _synthetic_surface(target=1_000_000):
    """A label volume (pat0001 foreground, or a ball) upsampled with linear
    interpolation until its marching-cubes surface has about ``target`` vertices."""
    from scipy.ndimage import zoom

    mask = _brats_mask()
    if mask is None:
        mask = _ball_mask()
    idx = np.argwhere(mask)
    lo, hi = idx.min(0) - 2, idx.max(0) + 3
    crop = mask[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]].astype(np.float32)
    v0, _ = _marching_cubes(crop)
    factor = float(np.sqrt(target / len(v0)))
    up = zoom(crop, factor, order=1) >= 0.5
    v, f = _marching_cubes(up, spacing=(1.0 / factor,) * 3)
    return f"synthetic x{factor:.2f} upsampled", v, f


def _laplacian_smooth(v, f, iterations=5, lam=0.5):
    """A few uniform Laplacian steps (the 'smoothed' mesh of the deviation benchmark)."""
    import scipy.sparse as sp

    n = len(v)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    a = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    a = ((a + a.T) > 0).astype(np.float64)
    deg = np.asarray(a.sum(1)).ravel()
    out = v.copy()
    for _ in range(iterations):
        out = out + lam * (a @ out / deg[:, None] - out)
    return out


def _bench_mesh(name, v, f, runs):
    import pyvista as pv

    from meshsmooth.metrics.curvature import compute_curvature
    from meshsmooth.metrics.deviation import compute_deviation, compute_point_to_surface_distances
    from meshsmooth.metrics.quality import compute_aspect_ratio, compute_triangle_quality

    poly = pv.PolyData(v, np.hstack([np.full((len(f), 1), 3), f]).ravel())
    vs = _laplacian_smooth(v, f)
    poly_s = pv.PolyData(vs, poly.faces)
    rows = []

    def ours_curv():
        return compute_curvature(v, f)

    def vtk_curv():
        return poly.curvature("mean"), poly.curvature("gaussian")

    def vtk_curv_mean():
        return poly.curvature("mean")

    def ours_quality():
        return compute_triangle_quality(v, f)

    def vtk_quality():
        return poly.cell_quality(["radius_ratio", "min_angle"])

    def ours_dist():
        return compute_point_to_surface_distances(vs, v, f)

    def vtk_dist():
        return poly_s.compute_implicit_distance(poly)

    def ours_sym():
        return compute_deviation(vs, f, v, f)

    def vtk_sym():
        return poly_s.compute_implicit_distance(poly), poly.compute_implicit_distance(poly_s)

    pairs = [
        ("curvature H+K", ours_curv, vtk_curv, "vtkCurvatures mean+gaussian"),
        ("curvature H+K vs mean only", ours_curv, vtk_curv_mean, "vtkCurvatures mean"),
        ("quality AR+min angle", ours_quality, vtk_quality, "cell_quality radius_ratio+min_angle"),
        ("distance one way", ours_dist, vtk_dist, "vtkImplicitPolyDataDistance"),
        ("deviation both ways", ours_sym, vtk_sym, "2 x vtkImplicitPolyDataDistance"),
    ]
    for label, ours, ref, ref_name in pairs:
        print(f"  ... {name}: {label}", file=sys.stderr, flush=True)
        t_ours, t_ref = _median_times(ours, ref, runs)
        rows.append((name, len(v), label, t_ours, ref_name, t_ref, t_ours / t_ref))
    # Self-intersections: no VTK filter does this at this size (vtkIntersectionPolyDataFilter
    # intersects two meshes), so only our time, median of the same number of runs.
    from meshsmooth.metrics.quality import count_self_intersections

    count_self_intersections(vs, f)
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        si = count_self_intersections(vs, f)
        times.append(time.perf_counter() - t)
    rows.append(
        (
            name,
            len(v),
            f"self-intersections ({si['pairs']})",
            statistics.median(times),
            "(no VTK equivalent)",
            float("nan"),
            float("nan"),
        )
    )
    # Agreement (not timed).
    d_ours = compute_point_to_surface_distances(vs, v, f)
    d_vtk = np.abs(vtk_dist().point_data["implicit_distance"])
    ar_vtk = vtk_quality().cell_data["radius_ratio"]
    ar = compute_aspect_ratio(v, f)
    agree = (float(np.max(np.abs(d_ours - d_vtk))), float(np.max(np.abs(ar - ar_vtk) / ar_vtk)))
    return rows, agree


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="BraTS surface only")
    ap.add_argument("--runs", type=int, default=3, help="timed runs per figure (>= 3)")
    args = ap.parse_args(argv)
    if args.runs < 3:
        ap.error(f"--runs must be >= 3, got {args.runs}")
    try:
        import numba

        kernels = f"numba {numba.__version__}"
    except ImportError:
        kernels = "NumPy only (numba not installed)"
    import vtk

    print(
        f"meshsmooth metrics benchmark: VTK {vtk.vtkVersion.GetVTKVersion()}, {kernels}, "
        f"median of {args.runs} runs after a warm-up"
    )
    meshes = [_brats_surface()]
    if not args.quick:
        t = time.perf_counter()
        meshes.append(_synthetic_surface())
        print(
            f"  ... synthetic mesh built in {time.perf_counter() - t:.1f} s ({len(meshes[-1][1])} vertices)",
            file=sys.stderr,
            flush=True,
        )
    head = f"{'mesh':<28}{'verts':>9}  {'metric':<28}{'ours s':>8}  {'reference':<36}{'ref s':>8}{'ratio':>7}"
    print(head)
    print("-" * len(head))
    for name, v, f in meshes:
        rows, agree = _bench_mesh(name, v, f, args.runs)
        for r in rows:
            print(f"{r[0]:<28}{r[1]:>9}  {r[2]:<28}{r[3]:>8.3f}  {r[4]:<36}{r[5]:>8.3f}{r[6]:>7.2f}")
        print(
            f"{'':<39}agreement: max |distance - VTK| = {agree[0]:.2e} mm, "
            f"max rel |AR - VTK radius ratio| = {agree[1]:.2e}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
