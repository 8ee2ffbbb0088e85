"""The whole meshsmooth pipeline on the real BraTS cases against a 3D-Slicer-like VTK pipeline.

Run from the project root::

    python3 benchmarks/bench_pipeline.py            # both BraTS cases, 5 timed runs each
    python3 benchmarks/bench_pipeline.py --quick    # first case, 3 timed runs

Every pipeline starts from the ``.nii.gz`` file on disk and is timed in the same
process, interleaved (A, B, C, A, B, C, ...), median of ``--runs`` (>= 5 by
default) after one warm-up call. The warm-up call's time is reported on its own
("first call"): for ours it includes numba JIT compilation (or cache loading)
of the smoothing and metric kernels, once per process.

Pipelines
---------
ours, run_pipeline
    :func:`meshsmooth.io.nifti.load_labels` (checked, rounded labels) ->
    :func:`meshsmooth.pipeline.run_pipeline` with its defaults: label table,
    marching-cubes surfaces of the 4 labels and the 3 BraTS regions (7 meshes;
    watertight, outward, world mm), 15 Taubin iterations each, and every metric
    before and after (quality, curvature, topology, volume, deviation both ways,
    exact point-to-triangle). A region made of one label (BraTS
    "enhancing_tumor" = "enhancing") is meshed, smoothed and measured once and
    copied: 6 distinct meshes are computed for the 7 items.
ours, multilabel
    The same with ``multilabel=True``: one conforming multi-label surface
    (shared interfaces), junction-aware smoothing with per-label volume
    fidelity, then the same metrics.
ours, core 4 labels
    ``load_labels`` -> :func:`meshsmooth.surface.extract.extract_surfaces` of the 4 labels
    -> 15 Taubin iterations each (:func:`meshsmooth.smoothing.methods.smooth`). No metrics,
    no regions: the same work as the Slicer-like pipeline.
ours, core 7
    The same on all 7 labels and regions, still without metrics (the
    one-label region's surface is copied, but smoothed again).
Slicer-like VTK
    nibabel load (``dataobj``, rounded to integers) -> crop to the foreground
    with a 1-voxel pad (Slicer works on the segments' effective extent and pads)
    -> per label ``vtkDiscreteFlyingEdges3D`` -> ``vtkWindowedSincPolyDataFilter``
    as 3D Slicer's closed-surface conversion sets it up
    (``vtkBinaryLabelmapToClosedSurfaceConversionRule``): its default smoothing
    factor 0.5 gives pass band 10^(-4*0.5) = 0.01, with a fixed 20 iterations,
    NormalizeCoordinates on, boundary and feature edge smoothing off,
    non-manifold smoothing on -> ijk-to-RAS transform
    (``vtkTransformFilter``) -> ``vtkPolyDataNormals`` (consistency on,
    splitting off). 4 labels, no metrics.
VTK SurfaceNets
    nibabel load -> crop as above -> pyvista ``contour_labels``
    (``vtkSurfaceNets3D``: every label at once, internal and external
    boundaries, triangles, its default constrained smoothing of 16 iterations)
    -> ijk-to-RAS. No metrics.

Peak memory is the process's peak RSS during one call above its RSS before it
(kernel high-water mark; see ``_common.py``), measured in a separate call.
Volume fidelity: each mesh's enclosed volume against the label's voxel count
times the voxel volume (percent error), for the 4 labels.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# This checkout's meshsmooth, as the other scripts do (not whatever an editable install points at).
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import add_common_arguments, describe_machine, measure_peak_rss, print_table, time_interleaved  # noqa: E402

BRATS_DIR = ROOT.parent / "shared" / "data" / "brats2015"
CASES = ("brats_2013_pat0001_1", "brats_2013_pat0002_1")
SLICER_FACTOR = 0.5  # 3D Slicer's default "smoothing factor" for closed surfaces
SLICER_ITERATIONS = 20  # fixed in Slicer's conversion rule, whatever the smoothing factor


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Enclosed volume (mm^3) of a closed, consistently wound triangle mesh (divergence theorem)."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


# --------------------------------------------------------------------------- ours


def ours_run_pipeline(path, *, multilabel=False):
    from meshsmooth.io.nifti import load_labels
    from meshsmooth.pipeline import run_pipeline

    vol = load_labels(path)
    res = run_pipeline(vol, multilabel=multilabel)
    return {name: abs(signed_volume(it.smoothed.vertices, it.smoothed.faces)) for name, it in res.items.items()}


def ours_core(path, *, selection):
    from meshsmooth.core.labels import label_table
    from meshsmooth.io.nifti import load_labels
    from meshsmooth.smoothing.methods import smooth
    from meshsmooth.surface.extract import extract_surfaces

    vol = load_labels(path)
    label_table(vol)
    out = {}
    for name, mesh in extract_surfaces(vol, selection).items():
        v = smooth(mesh.vertices, mesh.faces, method="taubin", iterations=15)
        out[name] = abs(signed_volume(v, mesh.faces))
    return out


# --------------------------------------------------------------------------- VTK references


def _load_cropped_nibabel(path):
    """nibabel load, integer labels, foreground crop with a 1-voxel pad; ijk-to-RAS affine of the crop."""
    import nibabel as nib

    img = nib.load(str(path))
    lab = np.rint(np.asanyarray(img.dataobj))
    lab = lab.astype(np.uint8 if lab.min() >= 0 and lab.max() <= 255 else np.int32)  # label ids up to 530 exist
    nz = [np.flatnonzero(lab.any(axis=tuple(a for a in range(3) if a != ax))) for ax in range(3)]
    lo = np.array([n[0] for n in nz]) - 1
    hi = np.array([n[-1] for n in nz]) + 2
    crop = np.zeros(tuple(hi - lo), lab.dtype)
    src_lo, src_hi = np.maximum(lo, 0), np.minimum(hi, lab.shape)
    crop[tuple(slice(a - low, b - low) for a, b, low in zip(src_lo, src_hi, lo))] = lab[
        tuple(slice(a, b) for a, b in zip(src_lo, src_hi))
    ]
    aff = img.affine.copy()
    aff[:3, 3] = img.affine[:3, :3] @ lo + img.affine[:3, 3]
    return crop, aff


def _vtk_image(lab):
    import pyvista as pv

    grid = pv.ImageData(dimensions=lab.shape)
    grid.point_data["labels"] = lab.ravel(order="F")
    grid.point_data.active_scalars_name = "labels"
    return grid


def _vtk_transform(aff):
    import vtk

    t = vtk.vtkTransform()
    t.SetMatrix(aff.ravel().tolist())
    return t


def _polydata_arrays(poly):
    import pyvista as pv

    p = pv.wrap(poly)
    if p.n_cells == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    return np.asarray(p.points, dtype=np.float64), p.regular_faces.astype(np.int64)


def slicer_label_filter(image, transform, value):
    """One label's Slicer-like VTK pipeline, updated: discrete flying edges -> windowed sinc
    (Slicer factor 0.5) -> to RAS -> normals. Returns the ``vtkPolyDataNormals`` filter."""
    import vtk

    fe = vtk.vtkDiscreteFlyingEdges3D()
    fe.SetInputData(image)
    fe.SetValue(0, int(value))
    fe.ComputeNormalsOff()
    fe.ComputeGradientsOff()
    fe.ComputeScalarsOff()
    ws = vtk.vtkWindowedSincPolyDataFilter()
    ws.SetInputConnection(fe.GetOutputPort())
    ws.SetNumberOfIterations(SLICER_ITERATIONS)
    ws.SetPassBand(10.0 ** (-4.0 * SLICER_FACTOR))
    ws.BoundarySmoothingOff()
    ws.FeatureEdgeSmoothingOff()
    ws.SetFeatureAngle(120.0)
    ws.NonManifoldSmoothingOn()
    ws.NormalizeCoordinatesOn()
    tf = vtk.vtkTransformFilter()
    tf.SetInputConnection(ws.GetOutputPort())
    tf.SetTransform(transform)
    nm = vtk.vtkPolyDataNormals()
    nm.SetInputConnection(tf.GetOutputPort())
    nm.ConsistencyOn()
    nm.SplittingOff()
    nm.Update()
    return nm


def slicer_like(path):
    """Per label: discrete flying edges -> windowed sinc (Slicer factor 0.5) -> to RAS -> normals."""
    lab, aff = _load_cropped_nibabel(path)
    image = _vtk_image(lab)
    transform = _vtk_transform(aff)
    out = {}
    for v in np.unique(lab)[1:]:
        nm = slicer_label_filter(image, transform, v)
        pts, faces = _polydata_arrays(nm.GetOutput())
        out[int(v)] = abs(signed_volume(pts, faces))
    return out


def surface_nets(path):
    """All labels at once: vtkSurfaceNets3D (through pyvista) with its default smoothing -> to RAS."""
    lab, aff = _load_cropped_nibabel(path)
    image = _vtk_image(lab)
    mesh = image.contour_labels(boundary_style="all", output_mesh_type="triangles")
    pts = np.asarray(mesh.points, dtype=np.float64) @ aff[:3, :3].T + aff[:3, 3]
    faces = mesh.regular_faces.astype(np.int64)
    pairs = np.asarray(mesh.cell_data["boundary_labels"])
    out = {}
    for v in np.unique(lab)[1:]:
        first, second = pairs[:, 0] == v, pairs[:, 1] == v
        f = np.concatenate([faces[first], faces[second][:, ::-1]])
        out[int(v)] = abs(signed_volume(pts, f))
    return out


# --------------------------------------------------------------------------- profile


_PROFILED = [
    ("meshsmooth/io/nifti.py", "load_labels", "load_labels (gzip, header, labels)"),
    ("meshsmooth/core/labels.py", "label_table", "label_table (counts, components)"),
    ("meshsmooth/surface/extract.py", "extract_surfaces", "extract_surfaces (7 items, 6 distinct label sets)"),
    ("meshsmooth/surface/_marching.py", "marching_cubes_mask", "  marching cubes (compiled, skimage's triangles)"),
    ("skimage/measure/_marching_cubes_lewiner.py", "marching_cubes", "  skimage marching cubes (without numba)"),
    ("meshsmooth/surface/extract.py", "remove_cancelling_faces", "  remove_cancelling_faces"),
    ("meshsmooth/surface/extract.py", "split_nonmanifold", "  split_nonmanifold"),
    ("meshsmooth/core/mesh.py", "topology_report", "  topology_report (here and in the metrics)"),
    ("meshsmooth/smoothing/methods.py", "smooth", "smooth (Taubin 15, per distinct mesh)"),
    ("meshsmooth/smoothing/operators.py", "build_operator", "  build_operator (adjacency/weights)"),
    ("meshsmooth/core/kernels.py", "run_laplacian_steps", "  iterations (numba kernel)"),
    ("meshsmooth/metrics/measurement.py", "measure_pair", "measure_pair (before + after, per distinct mesh)"),
    ("meshsmooth/metrics/measurement.py", "_surface_measures", "  per-mesh quality+curvature+topology+volume"),
    ("meshsmooth/metrics/curvature.py", "compute_curvature_and_quality", "    curvature + triangle quality (one pass)"),
    ("meshsmooth/metrics/quality.py", "summarize_values", "    summaries (percentiles)"),
    ("meshsmooth/metrics/deviation.py", "compute_deviation", "  compute_deviation (both ways)"),
    ("meshsmooth/metrics/distance_kernels.py", "build_triangle_grid", "    triangle grids"),
    ("meshsmooth/metrics/distance_kernels.py", "_grid_nearest", "    nearest-triangle search (numba)"),
]


def profile_run_pipeline(path) -> list:
    """cProfile of one warm ``load_labels`` + ``run_pipeline``; cumulative seconds of the main stages.

    Run with ``MESHSMOOTH_THREADS=1``: cProfile sees only the calling thread, and
    ``run_pipeline`` otherwise measures its surfaces in worker threads (the
    measurement rows would be missing and the total would count the wait for
    them). Serial, the shares are those of the CPU work; the wall time of the
    timed runs above is lower.
    """
    from meshsmooth.io.nifti import load_labels
    from meshsmooth.pipeline import run_pipeline

    before = os.environ.get("MESHSMOOTH_THREADS")
    os.environ["MESHSMOOTH_THREADS"] = "1"
    try:
        run_pipeline(load_labels(path))  # warm the serial kernels
        prof = cProfile.Profile()
        prof.enable()
        run_pipeline(load_labels(path))
        prof.disable()
    finally:
        if before is None:
            os.environ.pop("MESHSMOOTH_THREADS", None)
        else:
            os.environ["MESHSMOOTH_THREADS"] = before
    stats = pstats.Stats(prof).stats
    total = sum(tt for (_, _, _), (_, _, tt, _, _) in stats.items())
    top = max((ct for (f, _, name), (_, _, _, ct, _) in stats.items() if name == "run_pipeline"), default=0.0)
    rows = []
    for file_end, func, label in _PROFILED:
        calls, cum = 0, 0.0
        for (fname, _, name), (_cc, nc, _tt, ct, _) in stats.items():
            if name == func and fname.replace("\\", "/").endswith(file_end):
                calls += nc
                cum += ct
        if calls:
            rows.append(
                {"stage": label, "calls": calls, "cum_s": cum, "share": f"{100 * cum / max(total, 1e-12):.0f}%"}
            )
    rows.append({"stage": "total (profiled)", "calls": 1, "cum_s": total, "share": "100%"})
    del top
    return rows


# --------------------------------------------------------------------------- JIT


_JIT_PROBE = r"""
import sys, time
import numba
_njit = numba.njit
numba.njit = lambda *a, **k: _njit(*a, **{**k, "cache": sys.argv[1] == "cache"})
import numpy as np
t = time.perf_counter()
from meshsmooth.smoothing.methods import smooth
from meshsmooth.surface.extract import mask_surface_ijk
g = np.mgrid[:40, :40, :40] - 19.5
v, f = mask_surface_ijk((g ** 2).sum(0) <= 15 ** 2)
t_import = time.perf_counter() - t
times = []
for _ in range(2):
    t = time.perf_counter()
    smooth(v, f, method="taubin", iterations=15)
    times.append(time.perf_counter() - t)
print(t_import, times[0], times[1])
"""


def jit_cost_rows() -> list:
    """First ``smooth`` call of a fresh process, without and with numba's on-disk cache.

    Each probe patches ``numba.njit`` to force ``cache=False`` or ``cache=True``
    (``meshsmooth/core/kernels.py`` ships ``cache=True``) and points
    ``NUMBA_CACHE_DIR`` at a fresh temporary folder: the first cached process
    compiles and writes the cache, the next one loads it.
    """
    rows = []
    with tempfile.TemporaryDirectory(prefix="meshsmooth-numba-") as cache_dir:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache_dir}
        for label, mode in (
            ("cache=False (compile every process)", "nocache"),
            ("cache=True, first process (compile, write cache)", "cache"),
            ("cache=True, later process (load cache)", "cache"),
        ):
            out = subprocess.run(
                [sys.executable, "-c", _JIT_PROBE, mode], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600
            )
            if out.returncode != 0:
                rows.append({"variant": f"{label} (FAILED: {out.stderr.strip().splitlines()[-1:]})"})
                continue
            t_import, first, second = (float(x) for x in out.stdout.split()[-3:])
            rows.append({"variant": label, "first_s": first, "second_s": second, "compile_s": first - second})
    return rows


# --------------------------------------------------------------------------- main


def _fidelity_rows(case_path, results):
    from meshsmooth.core.labels import SCHEMAS
    from meshsmooth.io.nifti import load_labels

    vol = load_labels(case_path)
    names = SCHEMAS["brats2015"].labels
    rows = []
    for v, n in sorted(vol.label_counts.items()):
        truth = n * vol.voxel_volume
        row = {"label": f"{v} {names.get(v, '')}", "voxels": n}
        for key, res in results.items():
            if res is None:
                continue
            got = res.get(names.get(v)) if key.startswith("ours") else res.get(v)
            row[key] = None if got is None else f"{100 * (got - truth) / truth:+.1f}%"
        rows.append(row)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_common_arguments(ap)
    ap.add_argument("--no-multilabel", action="store_true", help="skip the multi-label pipeline")
    args = ap.parse_args(argv)
    runs = args.runs or (3 if args.quick else 5)
    cases = [c for c in CASES if (BRATS_DIR / c / "OTMultiClass.nii.gz").exists()]
    if args.quick:
        cases = cases[:1]
    print("# Whole pipeline: meshsmooth vs a 3D-Slicer-like VTK pipeline\n")
    print(f"Machine: {describe_machine()}")
    print(
        f"Median of {runs} timed runs after one warm-up, interleaved; ratios = pipeline / Slicer-like "
        "(below 1 is faster); peak RSS above the start of the call (kernel VmHWM).\n",
        flush=True,
    )
    if not cases:
        print(f"SKIPPED: no BraTS cases found under {BRATS_DIR} (the shared data folder is absent)")
        return 0

    for case in cases:
        path = BRATS_DIR / case / "OTMultiClass.nii.gz"
        fns = {
            "ours, run_pipeline": lambda p=path: ours_run_pipeline(p),
            "ours, multilabel": lambda p=path: ours_run_pipeline(p, multilabel=True),
            "ours, core 4 labels": lambda p=path: ours_core(p, selection="labels"),
            "ours, core 7": lambda p=path: ours_core(p, selection=None),
            "Slicer-like VTK": lambda p=path: slicer_like(p),
            "VTK SurfaceNets": lambda p=path: surface_nets(p),
        }
        if args.no_multilabel:
            del fns["ours, multilabel"]
        # One call each first, so a broken pipeline is reported and left out instead of stopping
        # all; in the first case this is also the process's first call (numba JIT compile for ours).
        results, failed, once = {}, {}, {}
        for name, fn in list(fns.items()):
            t0 = time.perf_counter()
            try:
                results[name] = fn()
            except Exception as exc:  # report, keep benchmarking the others
                failed[name] = f"{type(exc).__name__}: {exc}"
                del fns[name]
            once[name] = time.perf_counter() - t0
        timings = time_interleaved(fns, runs=runs, warmup=1)
        ref = timings["Slicer-like VTK"]
        rows = []
        for name, t in timings.items():
            peak, how = measure_peak_rss(fns[name])
            rows.append(
                {
                    "pipeline": name,
                    "median_s": t.median_s,
                    "min_s": t.min_s,
                    "first_s": once[name] if case == cases[0] else None,
                    "ratio": f"{t.median_s / ref.median_s:.2f}x",
                    "cpu_s": t.cpu_median_s,
                    "cpu_ratio": f"{t.cpu_median_s / ref.cpu_median_s:.2f}x",
                    "spread": f"{100 * t.spread:.0f}%",
                    "peak_mib": peak,
                }
            )
        for name, why in failed.items():
            rows.append({"pipeline": f"{name} (FAILED: {why[:80]})"})
        print_table(
            rows,
            [
                ("pipeline", "pipeline"),
                ("median_s", "median (s)", ".3f"),
                ("min_s", "min (s)", ".3f"),
                ("ratio", "vs Slicer-like"),
                ("cpu_s", "CPU median (s)", ".3f"),
                ("cpu_ratio", "CPU vs Slicer-like"),
                ("first_s", "first call (s)", ".2f"),
                ("spread", "spread"),
                ("peak_mib", "peak RSS (MiB)", ".0f"),
            ],
            title=f"{case}: time from the .nii.gz to smoothed surfaces",
        )
        print(
            "median/min: wall clock of the timed runs; CPU: process CPU time, all threads (numba's "
            "kernels use several, VTK's wheel one); first call: the process's first call (numba JIT "
            "compile included), first case only; spread: (max - min) / median, the machine's noise.\n",
            flush=True,
        )
        core = timings.get("ours, core 4 labels")
        if core is not None:
            r, rc = core.median_s / ref.median_s, core.cpu_median_s / ref.cpu_median_s
            print(
                f"Target ours <= 0.5x Slicer-like on the same work (4 labels, no metrics): wall "
                f"{r:.2f}x, CPU {rc:.2f}x -> {'met' if r <= 0.5 else 'NOT met'} (wall).\n",
                flush=True,
            )
        print_table(
            _fidelity_rows(
                path,
                {
                    k: results.get(k)
                    for k in ("ours, run_pipeline", "ours, multilabel", "Slicer-like VTK", "VTK SurfaceNets")
                },
            ),
            ["label", "voxels", "ours, run_pipeline", "ours, multilabel", "Slicer-like VTK", "VTK SurfaceNets"],
            title=f"{case}: volume error of the smoothed surfaces against the voxel count",
        )

    print_table(
        jit_cost_rows(),
        [
            "variant",
            ("first_s", "first smooth() (s)", ".2f"),
            ("second_s", "second (s)", ".3f"),
            ("compile_s", "first - second (s)", ".2f"),
        ],
        title="numba JIT: the first smooth() of a fresh process (a 40^3 ball, Taubin 15)",
    )
    prof_rows = profile_run_pipeline(BRATS_DIR / cases[0] / "OTMultiClass.nii.gz")
    print_table(
        prof_rows,
        ["stage", "calls", ("cum_s", "cumulative (s)", ".3f"), "share"],
        title=f"Where the time of load_labels + run_pipeline goes ({cases[0]}, warm, cProfile, "
        "serial kernels and measurement (MESHSMOOTH_THREADS=1); indented rows are part of "
        "the row above; profiling adds overhead)",
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
