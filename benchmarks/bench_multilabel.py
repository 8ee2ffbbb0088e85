"""Multi-label conforming surfaces against per-label marching cubes + Taubin and VTK SurfaceNets.

For each real BraTS 2015 case (``../shared/data/brats2015``), per label and composite
region, measured in the same run:

(a) ours: one conforming cuberille surface, junction-aware Taubin (15 iterations,
    lam 0.5, mu -0.53, w_cross 0.3), 3 passes of curvature fairing, tangential relaxation and three rounds of
    Delaunay flips inside interfaces (defaults of ``smooth_multilabel``), and
    per-component volume constraints, with the schema's composite regions kept
    smooth where their labels meet, tumour core first (``regions``, as the pipeline
    and the app run it); "ours -reg" is the same without regions;
(b) skimage marching cubes per label/region (``meshsmooth.surface.extract.extract_surface``)
    + plain Taubin, 15 iterations (``meshsmooth.smoothing.methods.smooth_taubin``); "VB+Taubin"
    is plain Taubin (15 iterations) on each label's or region's own voxel-boundary
    mesh, separate meshes from the surface (a) starts from, so that the two differ
    only in the smoothing;
(c) ``pyvista.ImageData.contour_labels`` (VTK SurfaceNets3D) with its own
    constrained smoothing (defaults: 16 iterations, relaxation 0.5).

Columns: volume error against voxel truth (%), Dice of the re-voxelised surface
with the voxel mask, mean triangle aspect ratio R/(2r) before -> after smoothing,
area-weighted standard deviation of the mean curvature (1/mm) before -> after,
whether the label's surface is watertight, and the largest distance of a
vertex from the voxel-boundary (staircase) surface for (a); then, per case, the
labels and regions where (a)'s mean aspect ratio or curvature sigma after smoothing
is above that of MC+Taubin or of VB+Taubin; then the number of
self-intersecting face pairs per label for (a) and (b). Times are medians of
three runs, given as ratios to (a); ``smooth_multilabel`` alone is also timed, on a
new surface object and again on the same one (its topology data cached, as in the
app's slider path).

``--curvature-breakdown`` prints, for the compact regions, where our curvature
spread comes from: (b), plain Taubin (15 iterations) on the region's own
voxel-boundary mesh (no junction rules, no volume correction), (a) without regions,
without and with its volume correction, and (a) as the pipeline runs it (regions),
then (a) and (b) on the map with components under each of ``DROP_BELOW`` (5, 50) voxels dropped,
which shows how much of the gap the specks kept at their voxel volume make (Dice
against the original mask); each as the sigma of the mean curvature and of the
mean curvature averaged over 1 and 3 rings of neighbours (area-weighted), so a
spread at the scale of single vertices shows apart from the shape's.

``--balls`` measures, against the analytic sphere, what each smoothing leaves of
the voxel terraces on digitised balls of radius 10, 20 and 40 mm in 1 mm voxels and
of 20 mm in 0.5 x 0.5 x 3 mm voxels (thick slices; no data needed): ours and
marching cubes + Taubin at 15 and 40 iterations (ours also with ``hold_voxels=0``), and
marching cubes + the windowed sinc as 3D Slicer sets it up (20 iterations, pass band 0.01).

``--placement surface_nets`` starts (a) from the surface-nets vertex placement
(``smooth_multilabel(placement="surface_nets")``) instead of the voxel corners;
``--compare-placement`` runs (a) with both placements in the same run and prints
them side by side with (b); ``--repeats N`` sets the timing runs (default 3).

Run: ``python3 benchmarks/bench_multilabel.py [--placement surface_nets] [--compare-placement]
[--curvature-breakdown]``
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from meshsmooth.core.labels import detect_schema  # noqa: E402
from meshsmooth.core.mesh import topology_report  # noqa: E402
from meshsmooth.core.volume import LabelVolume, crop_to_labels  # noqa: E402
from meshsmooth.io.nifti import load_labels  # noqa: E402
from meshsmooth.metrics.curvature import compute_curvature  # noqa: E402
from meshsmooth.metrics.quality import compute_aspect_ratio, compute_signed_volume, count_self_intersections  # noqa: E402
from meshsmooth.metrics.revoxelize import compute_dice, voxelize_mesh  # noqa: E402
from meshsmooth.multilabel.measure import compute_staircase_distance  # noqa: E402
from meshsmooth.multilabel.pipeline import smoothing_regions  # noqa: E402
from meshsmooth.multilabel.smooth import smooth_multilabel  # noqa: E402
from meshsmooth.multilabel.surface import drop_small_components, extract_multilabel_surface  # noqa: E402
from meshsmooth.smoothing.methods import smooth_taubin  # noqa: E402
from meshsmooth.surface.extract import extract_surface  # noqa: E402

CASES = ("brats_2013_pat0001_1", "brats_2013_pat0002_1")
DATA = ROOT.parent / "shared" / "data" / "brats2015"


def mean_aspect_ratio(v, f):
    """Mean triangle aspect ratio R/(2r) over the finite ones."""
    ar = compute_aspect_ratio(v, f)
    return float(np.mean(ar[np.isfinite(ar)]))


def mean_curvature_stats(v, f):
    """Area-weighted mean and sigma of the mean curvature (1/mm)."""
    cur = compute_curvature(v, f)
    h, w = cur.mean, cur.mixed_area
    ok = np.isfinite(h) & (w > 0)
    mean = float(np.average(h[ok], weights=w[ok]))
    return mean, float(np.sqrt(np.average((h[ok] - mean) ** 2, weights=w[ok])))


def quality(v, f):
    """Mean aspect ratio and area-weighted sigma of the mean curvature (1/mm)."""
    return mean_aspect_ratio(v, f), mean_curvature_stats(v, f)[1]


def curvature_scales(v, f, rings=(0, 1, 3)):
    """Area-weighted sigma of the mean curvature (1/mm) after averaging it over
    ``r`` rings of neighbours (area-weighted, vertex included), for each ``r``."""
    from scipy.sparse import coo_matrix, identity

    cur = compute_curvature(v, f)
    ok = np.isfinite(cur.mean) & (cur.mixed_area > 0)
    w = np.where(ok, cur.mixed_area, 0.0)
    h = np.where(ok, cur.mean, 0.0)
    n = len(v)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    adj = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    adj = ((adj + adj.T + identity(n)) > 0).astype(np.float64)
    out, done = [], 0
    for r in sorted(rings):
        for _ in range(r - done):
            h = (adj @ (w * h)) / np.maximum(adj @ w, 1e-300)
        done = r
        mean = np.average(h[ok], weights=w[ok])
        out.append(float(np.sqrt(np.average((h[ok] - mean) ** 2, weights=w[ok]))))
    return out


REPEATS = 3


def median_time(fn, repeats=None):
    """Median wall-clock and CPU seconds of ``repeats`` runs, and the last result."""
    ts, cs, out = [], [], None
    for _ in range(repeats or REPEATS):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        ts.append(time.perf_counter() - t)
        cs.append(time.process_time() - c)
    return (float(np.median(ts)), float(np.median(cs))), out


def run_ours(vol, placement="corners", regions=True):
    """Extract and smooth as the pipeline does (the schema's regions, tumour core first)."""
    s = extract_multilabel_surface(vol)
    reg = smoothing_regions(detect_schema(vol).schema, s.labels) if regions else None
    return s, smooth_multilabel(s, placement=placement, regions=reg)


def run_mc_taubin(vol, regions):
    out = {}
    for name, vals in regions.items():
        m = extract_surface(vol, list(vals))
        out[name] = (m.vertices, m.faces, smooth_taubin(m.vertices, m.faces, iterations=15))
    return out


def _vtk_faces(poly):
    return np.asarray(poly.faces).reshape(-1, 4)[:, 1:].astype(np.int64)


def run_surface_nets(crop):
    import pyvista as pv

    img = pv.ImageData(dimensions=crop.shape)
    img.point_data["labels"] = crop.labels.ravel(order="F")
    res = {}
    for smooth in (False, True):
        poly = img.contour_labels("all", smoothing=smooth, output_mesh_type="triangles")
        v = np.asarray(poly.points, np.float64) @ crop.affine[:3, :3].T + crop.affine[:3, 3]
        f = _vtk_faces(poly)
        if np.linalg.det(crop.affine[:3, :3]) < 0:
            f = f[:, ::-1]
        res[smooth] = (v, f, np.asarray(poly.cell_data["boundary_labels"], np.int64))
    return res


def region_faces(f, bl, vals):
    """Faces of a region from a two-label face array, oriented out of the region."""
    inside = np.isin(bl, vals)
    keep = inside[:, 0] ^ inside[:, 1]
    ff = f[keep].copy()
    flip = ~inside[keep, 0]
    ff[flip] = ff[flip][:, ::-1]
    return ff


def measure_row(v0, f0, v1, f1, truth_mask, vv, crop):
    truth = float(truth_mask.sum()) * vv
    vol = compute_signed_volume(v1, f1)
    dice = compute_dice(voxelize_mesh(v1, f1, crop.shape, crop.affine), truth_mask)
    a0, h0 = quality(v0, f0)
    a1, h1 = quality(v1, f1)
    wt = topology_report(f1)["watertight"]
    return {"err": 100 * (vol - truth) / truth, "dice": dice, "ar": (a0, a1), "h": (h0, h1), "wt": wt}


def _load_case(case):
    """``(volume, schema, {name: labels} of every label and region present, 1-voxel crop,
    voxel mm^3)``,
    or None (said) where the case's data is absent."""
    path = DATA / case / "OTMultiClass.nii.gz"
    if not path.exists():
        print(f"{case}: data not found at {path}, skipped")
        return None
    vol = load_labels(path)
    schema = detect_schema(vol).schema
    present = vol.present_labels
    regions = {schema.label_name(v): [v] for v in present}
    for name, vals in schema.regions.items():
        have = [v for v in vals if v in present]
        if have:
            regions[name] = have
    return vol, schema, regions, crop_to_labels(vol, margin=1), vol.voxel_volume


def bench_case(case, placement="corners"):
    loaded = _load_case(case)
    if loaded is None:
        return
    vol, schema, regions, crop, vv = loaded

    t_a, (orig, ours) = median_time(lambda: run_ours(vol, placement))
    reg = smoothing_regions(schema, orig.labels)
    plain = smooth_multilabel(orig, placement=placement)
    # smooth_multilabel alone: on a new surface object (topology computed), and again on
    # the same one (topology cached: what a slider change in the app costs).
    from dataclasses import replace

    t_first, _ = median_time(lambda: smooth_multilabel(replace(orig), placement=placement, regions=reg))
    t_again, _ = median_time(lambda: smooth_multilabel(orig, placement=placement, regions=reg))
    t_b, mc = median_time(lambda: run_mc_taubin(vol, regions))
    t_c, sn = median_time(lambda: run_surface_nets(crop))
    print(
        f"\n## {case}  placement {placement}  (schema {schema.key}; {orig.n_faces} faces in our conforming surface; "
        f"split edges {orig.meta['split_edges']}, split corners {orig.meta['split_corners']})"
    )
    print(
        f"wall time, median of {REPEATS} (ours: one surface for all labels; MC+Taubin: one per "
        f"label/region; SurfaceNets: unsmoothed + smoothed): ours {t_a[0]:.2f} s, "
        f"MC+Taubin {t_b[0]:.2f} s (x{t_b[0] / t_a[0]:.2f}), SurfaceNets {t_c[0]:.2f} s "
        f"(x{t_c[0] / t_a[0]:.2f}); CPU: {t_a[1]:.2f} / {t_b[1]:.2f} / {t_c[1]:.2f} s"
    )
    print(
        f"smooth_multilabel alone, median of {REPEATS}: new surface {t_first[0]:.2f} s "
        f"(CPU {t_first[1]:.2f} s), same surface again {t_again[0]:.2f} s (CPU {t_again[1]:.2f} s)"
    )
    vc = ours.meta["smoothing"]["volume_correction"]
    print(
        f"ours: {vc['components']} label components volume-constrained, Newton steps {vc['steps']}, "
        f"max relative residual {vc['max_rel_residual']:.1e}; {vc.get('reverted_vertices', 0)} vertices "
        f"blended back toward the voxel boundary where the correction made crossings, "
        f"{vc['new_crossings']} new crossing pairs left"
    )
    hdr = (
        f"{'region':16s} {'method':10s} {'vol err %':>10s} {'Dice':>7s} {'AR before->after':>18s}"
        f" {'H sigma before->after':>22s} {'watertight':>10s} {'max dist mm':>11s}"
    )
    print(hdr)
    print("-" * len(hdr))
    above = {(ref, key): [] for ref in ("MC+Taubin", "VB+Taubin") for key in ("ar", "h")}
    for name, vals in regions.items():
        truth_mask = np.isin(crop.labels, vals)
        m0 = orig.region_mesh(vals)
        m1 = ours.region_mesh(vals)
        rows = {"ours": measure_row(m0.vertices, m0.faces, m1.vertices, m1.faces, truth_mask, vv, crop)}
        mp = plain.region_mesh(vals)
        rows["ours -reg"] = measure_row(m0.vertices, m0.faces, mp.vertices, mp.faces, truth_mask, vv, crop)
        v0, f0, v1 = mc[name]
        rows["MC+Taubin"] = measure_row(v0, f0, v1, f0, truth_mask, vv, crop)
        # Plain Taubin on this label's or region's own voxel-boundary mesh: a separate
        # mesh from the very surface ours starts from, so the two differ only in the
        # smoothing (junction rules, volume constraints, relaxation and flips).
        rows["VB+Taubin"] = measure_row(
            m0.vertices, m0.faces, smooth_taubin(m0.vertices, m0.faces, iterations=15), m0.faces, truth_mask, vv, crop
        )
        (sv0, sf0, sb0), (sv1, sf1, sb1) = sn[False], sn[True]
        rows["SurfNets"] = measure_row(
            sv0, region_faces(sf0, sb0, vals), sv1, region_faces(sf1, sb1, vals), truth_mask, vv, crop
        )
        dist = {
            "ours": float(compute_staircase_distance(ours, vals).max()),
            "ours -reg": float(compute_staircase_distance(plain, vals).max()),
        }
        for method, r in rows.items():
            d = f"{dist[method]:11.2f}" if method in dist else f"{'':11s}"
            print(
                f"{name:16s} {method:10s} {r['err']:10.3f} {r['dice']:7.4f} "
                f"{r['ar'][0]:8.3f}->{r['ar'][1]:6.3f}   {r['h'][0]:10.3f}->{r['h'][1]:7.3f}  "
                f"{str(r['wt']):>10s} {d}"
            )
        for ref in ("MC+Taubin", "VB+Taubin"):
            for key in ("ar", "h"):
                if rows["ours"][key][1] > rows[ref][key][1]:
                    above[(ref, key)].append(f"{name} {rows['ours'][key][1]:.3f} vs {rows[ref][key][1]:.3f}")
    for ref in ("MC+Taubin", "VB+Taubin"):
        for key, what in (("ar", "mean aspect ratio"), ("h", "curvature sigma")):
            worse = above[(ref, key)]
            print(
                f"ours' {what} after smoothing vs {ref}: "
                + (
                    f"above on {len(worse)} of {len(regions)}: {'; '.join(worse)}"
                    if worse
                    else f"at or below on all {len(regions)} labels and regions"
                )
            )
    present = vol.present_labels
    pairs = {"ours": [], "MC+Taubin": []}
    for v in present:
        m = ours.region_mesh([v])
        pairs["ours"].append(count_self_intersections(m.vertices, m.faces)["pairs"])
        v0, f0, v1 = mc[schema.label_name(v)]
        pairs["MC+Taubin"].append(count_self_intersections(v1, f0)["pairs"])
    whole = count_self_intersections(ours.vertices, ours.faces)["pairs"]
    stair = count_self_intersections(orig.vertices, orig.faces)["pairs"]
    print(
        f"self-intersecting face pairs per label {present}: ours {pairs['ours']}, "
        f"MC+Taubin {pairs['MC+Taubin']}; our whole conforming surface {stair} before, "
        f"{whole} after smoothing"
    )
    d_all = compute_staircase_distance(ours)
    p50, p99 = np.percentile(d_all, [50, 99])
    print(
        f"ours: vertex distance from the voxel-boundary surface: median {p50:.2f} mm, "
        f"99th percentile {p99:.2f} mm, max {d_all.max():.2f} mm (voxel {vol.spacing.min():.2f} mm)"
    )


def compare_placement(case):
    """Corners vs surface-nets placement for (a), and (b), on one case, same run."""
    loaded = _load_case(case)
    if loaded is None:
        return
    vol, schema, regions, crop, vv = loaded
    runs = {}
    for pl in ("corners", "surface_nets"):
        t, (orig, sm) = median_time(lambda: run_ours(vol, pl))
        runs[pl] = (t, orig, sm)
    t_b, mc = median_time(lambda: run_mc_taubin(vol, regions))
    print(f"\n## {case}: placement corners vs surface_nets (median of {REPEATS} runs)")
    print("wall s: " + ", ".join(f"{pl} {runs[pl][0][0]:.2f}" for pl in runs) + f", MC+Taubin {t_b[0]:.2f}")
    for pl, (_, _, sm) in runs.items():
        vc = sm.meta["smoothing"]["volume_correction"]
        whole = count_self_intersections(sm.vertices, sm.faces)["pairs"]
        d_all = compute_staircase_distance(sm)
        print(
            f"{pl}: max rel volume residual {vc['max_rel_residual']:.1e}; crossing pairs on "
            f"the whole surface {whole}; staircase distance max {d_all.max():.2f} mm, "
            f"99th pct {np.percentile(d_all, 99):.2f} mm"
        )
    hdr = (
        f"{'region':16s} {'method':12s} {'vol err %':>10s} {'Dice':>7s} {'AR after':>8s}"
        f" {'H sigma':>8s} {'/MC':>6s} {'wt':>5s} {'max dist':>8s} {'cross':>5s}"
    )
    print(hdr)
    print("-" * len(hdr))
    for name, vals in regions.items():
        truth_mask = np.isin(crop.labels, vals)
        v0, f0, v1 = mc[name]
        ref = measure_row(v0, f0, v1, f0, truth_mask, vv, crop)
        ref_x = count_self_intersections(v1, f0)["pairs"]
        rows = []
        for pl, (_, orig, sm) in runs.items():
            m0, m1 = orig.region_mesh(vals), sm.region_mesh(vals)
            r = measure_row(m0.vertices, m0.faces, m1.vertices, m1.faces, truth_mask, vv, crop)
            r["dist"] = float(compute_staircase_distance(sm, vals).max())
            r["x"] = count_self_intersections(m1.vertices, m1.faces)["pairs"]
            rows.append((pl, r))
        rows.append(("MC+Taubin", {**ref, "dist": float("nan"), "x": ref_x}))
        for method, r in rows:
            print(
                f"{name:16s} {method:12s} {r['err']:10.3f} {r['dice']:7.4f} {r['ar'][1]:8.3f} "
                f"{r['h'][1]:8.3f} {r['h'][1] / ref['h'][1]:6.2f} {str(r['wt']):>5s} "
                f"{r['dist']:8.2f} {r['x']:5d}"
            )


COMPACT = ("tumor_core", "enhancing", "whole_tumor", "edema")
#: --curvature-breakdown also compares both methods with components under these many voxels dropped.
DROP_BELOW = (5, 50)


def curvature_breakdown(case):
    """Curvature spread of the compact regions at 0, 1 and 3 rings, four surfaces."""
    loaded = _load_case(case)
    if loaded is None:
        return
    vol, schema, regions, crop, vv = loaded
    s = extract_multilabel_surface(vol)
    reg = smoothing_regions(schema, s.labels)
    plain = smooth_multilabel(s)
    novol = smooth_multilabel(s, preserve_volume=False)
    ours = smooth_multilabel(s, regions=reg)
    # The specks every label keeps at its voxel volume, dropped (relabelled to their
    # surroundings) on both sides: ours and MC + Taubin on the same map.
    dropped = {}
    for below in DROP_BELOW:
        dropped_lab = drop_small_components(np.asarray(vol.labels), below)[0]
        sd = extract_multilabel_surface(vol, min_component_voxels=below)
        dropped[below] = (
            LabelVolume(dropped_lab, vol.affine),
            sd,
            smooth_multilabel(sd, regions=smoothing_regions(schema, sd.labels)),
        )
    print(f"\n## {case}: curvature sigma (1/mm) of the mean curvature averaged over 0 / 1 / 3 rings")
    hdr = f"{'region':12s} {'surface':36s} {'0 rings':>8s} {'1 ring':>8s} {'3 rings':>8s} {'Dice':>7s}"
    print(hdr)
    print("-" * len(hdr))
    for name in COMPACT:
        if name not in regions:
            continue
        vals = regions[name]
        mask = np.isin(crop.labels, vals)
        m = extract_surface(vol, list(vals))
        st = s.region_mesh(vals, staircase=True)
        rows = {
            "MC + Taubin 15": (smooth_taubin(m.vertices, m.faces, iterations=15), m.faces),
            "voxel boundary + Taubin 15": (smooth_taubin(st.vertices, st.faces, iterations=15), st.faces),
        }
        for tag, r in (("ours -reg, no volume correction", novol), ("ours -reg", plain), ("ours", ours)):
            rm = r.region_mesh(vals)
            rows[tag] = (rm.vertices, rm.faces)
        for below, (dropped_vol, sd, ours_dropped) in dropped.items():
            kept = [v for v in vals if v in sd.labels]
            if kept:
                md = extract_surface(dropped_vol, kept)
                rows[f"MC + Taubin 15, under {below} vox dropped"] = (
                    smooth_taubin(md.vertices, md.faces, iterations=15),
                    md.faces,
                )
                rm = ours_dropped.region_mesh(kept)
                rows[f"ours, under {below} vox dropped"] = (rm.vertices, rm.faces)
        for tag, (v, f) in rows.items():
            sig = curvature_scales(v, f)
            dice = compute_dice(voxelize_mesh(v, f, crop.shape, crop.affine), mask)
            print(f"{name:12s} {tag:36s} {sig[0]:8.3f} {sig[1]:8.3f} {sig[2]:8.3f} {dice:7.4f}")


#: --balls: (radius mm, voxel spacing mm) of the digitised balls, and the Taubin iterations compared.
BALLS = ((10, (1, 1, 1)), (20, (1, 1, 1)), (40, (1, 1, 1)), (20, (0.5, 0.5, 3)))
BALL_ITERATIONS = (15, 40)


def ball_terraces():
    """Voxel terraces left on digitised balls: the curvature spread relative to the ball's."""
    from meshsmooth.smoothing.methods import smooth_windowed_sinc

    print("\n## Digitised balls: what smoothing leaves of the voxel terraces")
    print(
        "sigma*R: area-weighted sigma of the mean curvature times the radius R of the voxels' volume "
        "(0 on a true sphere); H*R: its area-weighted mean times R (1 on a sphere); radial rms: "
        "vertex distance from the centre minus R, mm; volume error against the voxel count; mean "
        "aspect ratio R/(2r); Dice of the re-voxelised surface"
    )
    hdr = (
        f"{'R mm':>4s} {'voxel mm':>12s} {'surface':38s} {'sigma*R':>8s} {'H*R':>6s} {'radial rms':>10s}"
        f" {'vol err %':>9s} {'AR':>6s} {'Dice':>7s}"
    )
    print(hdr)
    print("-" * len(hdr))
    for r, spacing in BALLS:
        sp = np.asarray(spacing, float)
        n = np.ceil((2 * r + 6) / sp).astype(int)
        centre = (n - 1) / 2 * sp + 0.3  # off the lattice
        g = np.stack(np.meshgrid(*[np.arange(k) * h for k, h in zip(n, sp)], indexing="ij"))
        lab = (((g - centre[:, None, None, None]) ** 2).sum(0) < r * r).astype(np.int16)
        aff = np.diag([*sp, 1.0])
        vol = LabelVolume(lab, aff)
        truth = lab.sum() * sp.prod()
        radius = (truth * 3 / (4 * np.pi)) ** (1 / 3)
        s = extract_multilabel_surface(vol)
        mc = extract_surface(vol, [1])
        rows = {}
        for hold, suffix in ((0.5, ""), (0.0, ", hold_voxels=0")):
            for it in BALL_ITERATIONS:
                m = smooth_multilabel(s, iterations=it, hold_voxels=hold).region_mesh([1])
                rows[f"ours, Taubin {it}{suffix}"] = (m.vertices, m.faces)
        for it in BALL_ITERATIONS:
            rows[f"MC + Taubin {it}"] = (smooth_taubin(mc.vertices, mc.faces, iterations=it), mc.faces)
        rows["MC + windowed sinc 20, pass band 0.01"] = (
            smooth_windowed_sinc(mc.vertices, mc.faces, iterations=20, pass_band=0.01),
            mc.faces,
        )
        for tag, (v, f) in rows.items():
            mean, sigma = mean_curvature_stats(v, f)
            rad = np.linalg.norm(v - centre, axis=1) - radius
            err = 100 * (compute_signed_volume(v, f) - truth) / truth
            dice = compute_dice(voxelize_mesh(v, f, lab.shape, aff), lab.astype(bool))
            print(
                f"{r:4d} {'x'.join(f'{h:g}' for h in sp):>12s} {tag:38s} {sigma * radius:8.3f} "
                f"{mean * radius:6.3f} {np.sqrt(np.mean(rad**2)):10.3f} {err:9.3f} "
                f"{mean_aspect_ratio(v, f):6.3f} {dice:7.4f}"
            )


def main(argv=None):
    import argparse

    global REPEATS
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--placement", choices=("corners", "surface_nets"), default="corners")
    ap.add_argument("--compare-placement", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--curvature-breakdown", action="store_true")
    ap.add_argument(
        "--balls", action="store_true", help="only the digitised balls (voxel terraces against the analytic sphere)"
    )
    args = ap.parse_args(argv)
    REPEATS = max(1, args.repeats)
    if args.balls:
        ball_terraces()
        return
    for case in CASES:
        if args.curvature_breakdown:
            curvature_breakdown(case)
        elif args.compare_placement:
            compare_placement(case)
        else:
            bench_case(case, args.placement)


if __name__ == "__main__":
    main()
