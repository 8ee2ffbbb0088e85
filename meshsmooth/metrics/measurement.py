"""One call for every quality metric of a mesh, as a JSON-ready dict.

:func:`measure` gathers the measures of :mod:`meshsmooth.metrics.quality`,
:mod:`meshsmooth.metrics.curvature` and :mod:`meshsmooth.metrics.deviation` (and the topology
of :func:`meshsmooth.core.mesh.topology_report`) into plain ``int`` / ``float`` /
``bool`` / ``str`` values. A value that does not apply is ``None``, never NaN.

Keys of :func:`measure` (units in the names or stated)
------------------------------------------------------
``n_vertices``, ``n_faces``
``volume_mm3``, ``volume_ml``
    Signed enclosed volume (divergence theorem), positive for an outward mesh;
    a volume only when the mesh is closed (see ``closed``).
``area_mm2``
``aspect_ratio_mean|median|p95|max``
    ``R / (2 r)`` over non-degenerate faces (1 = equilateral);
    ``n_degenerate_faces`` counts the zero-area faces (to rounding) left out.
``min_angle_mean|min|p5``
    Per-face minimum angle, degrees.
``mean_curvature_mean|std`` (1/mm), ``gaussian_curvature_mean|std`` (1/mm^2)
    Unweighted over the vertices where curvature is defined
    (``n_curvature_vertices``; boundary vertices are excluded,
    ``n_boundary_vertices``).
``total_gaussian_curvature``
    Sum of angle defects, radians (``2 pi chi`` on a closed mesh).
``watertight``, ``closed``, ``edge_manifold``, ``oriented`` (bool),
``boundary_edges``, ``nonmanifold_edges``, ``euler_characteristic`` (int)
``voxel_truth_mm3``, ``volume_error_pct``
    With voxel truth (``voxel_count x voxel_volume_mm3`` from the arguments or
    from ``mesh.meta``): ``100 (volume - truth) / truth``; else ``None``.
``self_intersecting_pairs``, ``self_intersecting_faces``
    With ``self_intersections=True``; else ``None``.

With ``reference`` (normally the unsmoothed mesh) also:

``volume_change_pct``
    ``100 (V - V_ref) / |V_ref|``.
``aspect_ratio_improvement_pct``
    ``100 (AR_ref - AR) / AR_ref`` on the mean aspect ratios, the reference
    paper's convention (its 1.583 -> 1.376 is +13.1 %). Positive = closer to 1.
``aspect_ratio_excess_reduction_pct``
    ``100 (AR_ref - AR) / (AR_ref - 1)``: the share of the reference's excess over
    the ideal 1 that was removed (100 = all equilateral); ``None`` if ``AR_ref == 1``.
``curvature_sigma_reduction_pct``
    ``100 (sigma_ref - sigma) / sigma_ref`` of the *area-weighted* standard
    deviation of H (``mean_curvature_std_area``: each vertex weighted by its mixed
    Voronoi area, i.e. the spread of H over the surface). Positive = smoother.
    Area weighting keeps a few collapsed specks (a single-voxel octahedron shrunk
    by smoothing has H ~ 100 /mm on a vanishing area) from dominating the figure.
``curvature_sigma_reduction_vertex_pct``
    The same with the plain per-vertex standard deviation ``mean_curvature_std``.
``mean_curvature_correlation``
    Pearson correlation of H per vertex between the mesh and the reference over
    the vertices valid in both; needs the same vertex count, else ``None`` with
    the reason in ``mean_curvature_correlation_note``.
``hausdorff_mm``, ``hd95_mm``, ``hd95_directed_max_mm``, ``mean_deviation_mm``, ``rms_deviation_mm``
    Exact vertex-to-surface distances both ways (:mod:`meshsmooth.metrics.deviation`
    states the conventions: HD95 over the pooled distances).
"""

from __future__ import annotations

import math

import numpy as np

from meshsmooth.core.compiled import numba_selected
from meshsmooth.core.errors import MeshError, ParameterError
from meshsmooth.core.mesh import topology_report
from meshsmooth.metrics.curvature import compute_curvature_and_quality
from meshsmooth.metrics.deviation import compute_deviation
from meshsmooth.metrics.quality import (
    _area_and_volume,
    compute_area,
    compute_signed_volume,
    count_self_intersections,
    summarize_values,
)

__all__ = ["measure", "measure_pair", "measure_reference", "compare_metrics"]

_TOPOLOGY_KEYS = (
    "watertight",
    "closed",
    "edge_manifold",
    "oriented",
    "boundary_edges",
    "nonmanifold_edges",
    "euler_characteristic",
)


def _arrays(mesh, what="mesh"):
    try:
        v = np.asarray(mesh.vertices, dtype=np.float64)
        f = np.asarray(mesh.faces, dtype=np.int64)
    except AttributeError:
        raise MeshError(
            f"{what} must have .vertices and .faces (a meshsmooth Mesh), got {type(mesh).__name__}"
        ) from None
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise MeshError(f"{what} needs vertices (n, 3) and at least one face (m, 3); got {v.shape} and {f.shape}")
    return v, f


def _clean(value):
    """Python scalars; non-finite floats become None."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (np.bool_,)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    x = float(value)
    return x if math.isfinite(x) else None


def _voxel_truth(mesh, voxel_volume_mm3, voxel_count):
    meta = getattr(mesh, "meta", None) or {}
    count = voxel_count if voxel_count is not None else meta.get("voxel_count")
    vol = voxel_volume_mm3 if voxel_volume_mm3 is not None else meta.get("voxel_volume_mm3")
    if count is None or vol is None:
        truth = meta.get("voxel_truth_mm3") if voxel_count is None and voxel_volume_mm3 is None else None
        return None if truth is None else float(truth)
    count, vol = float(count), float(vol)
    if not (math.isfinite(count) and count >= 0):
        raise ParameterError(f"voxel_count must be a finite count >= 0, got {count!r}")
    if not (math.isfinite(vol) and vol > 0):
        raise ParameterError(f"voxel_volume_mm3 must be finite and > 0 mm^3, got {vol!r}")
    return count * vol


def _connectivity(f, n, topology=None):
    """What the metrics need from the faces alone: topology (``topology`` if given),
    open-fan flags, used vertices."""
    topo = topology if topology is not None else topology_report(f, n)
    # A watertight mesh has every directed edge once and its reverse once: no open fan
    # (else compute_curvature finds the open fans itself).
    boundary = np.zeros(n, bool) if topo["watertight"] else None
    used = np.zeros(n, bool)
    used[f.ravel()] = True
    return topo, boundary, used


def _surface_measures(v, f, connectivity=None):
    """Quality and curvature of one mesh, plus the per-vertex H (for correlation).

    ``connectivity``: :func:`_connectivity` of the same faces, to share it between
    meshes that differ only in their vertex positions.
    """
    topo, boundary, used = connectivity if connectivity is not None else _connectivity(f, len(v))
    curv, ar, ang = compute_curvature_and_quality(v, f, boundary=boundary)
    ar_s = summarize_values(ar)
    ang_s = summarize_values(ang)
    # Only the mean and spread of H and K are reported: no percentiles (a partition each).
    h_s = _mean_std(curv.mean)
    k_s = _mean_std(curv.gaussian)
    if numba_selected("auto"):
        area, volume = _area_and_volume(v, f)
    else:
        area, volume = compute_area(v, f), compute_signed_volume(v, f)
    out = {
        "n_vertices": len(v),
        "n_faces": len(f),
        "volume_mm3": volume,
        "volume_ml": volume / 1000.0,
        "area_mm2": area,
        "aspect_ratio_mean": ar_s["mean"],
        "aspect_ratio_median": ar_s["median"],
        "aspect_ratio_p95": ar_s["p95"],
        "aspect_ratio_max": ar_s["max"],
        # The aspect ratio is inf exactly on degenerate faces (finite otherwise).
        "n_degenerate_faces": ar_s["n_nonfinite"],
        "min_angle_mean": ang_s["mean"],
        "min_angle_min": ang_s["min"],
        "min_angle_p5": ang_s["p5"],
        "mean_curvature_mean": h_s["mean"],
        "mean_curvature_std": h_s["std"],
        "mean_curvature_std_area": _area_weighted_std(curv.mean, curv.mixed_area),
        "gaussian_curvature_mean": k_s["mean"],
        "gaussian_curvature_std": k_s["std"],
        "n_curvature_vertices": int(np.count_nonzero(curv.valid)),
        "n_boundary_vertices": int(np.count_nonzero(curv.boundary)),
        "total_gaussian_curvature": float(curv.angle_defect[used].sum()),
    }
    out.update({k: topo[k] for k in _TOPOLOGY_KEYS})
    return out, curv.mean


def _mean_std(values: np.ndarray) -> dict:
    """``mean`` and ``std`` of the finite entries (None when there is none), as in
    :func:`meshsmooth.metrics.quality.summarize_values`."""
    a = np.asarray(values, dtype=np.float64).ravel()
    fin = a[np.isfinite(a)]
    if fin.size == 0:
        return {"mean": None, "std": None}
    return {"mean": float(fin.mean()), "std": float(fin.std())}


def _area_weighted_std(values: np.ndarray, weights: np.ndarray):
    """Standard deviation of ``values`` weighted by ``weights`` over finite entries; None if empty."""
    ok = np.isfinite(values) & np.isfinite(weights) & (weights > 0)
    if not ok.any():
        return None
    w = weights[ok]
    x = values[ok]
    mean = float(np.sum(w * x) / np.sum(w))
    return float(np.sqrt(np.sum(w * (x - mean) ** 2) / np.sum(w)))


def measure(
    mesh,
    *,
    reference=None,
    voxel_volume_mm3: float | None = None,
    voxel_count: int | None = None,
    self_intersections: bool = False,
) -> dict:
    """Every quality metric of ``mesh`` as a dict of plain Python values.

    Parameters
    ----------
    mesh : Mesh
        Vertices in world mm, faces wound outward.
    reference : Mesh, optional
        The mesh to compare against (normally the unsmoothed surface): adds the
        change, correlation and deviation keys.
    voxel_volume_mm3 : float, optional
        Volume of one voxel, mm^3 (> 0); default ``mesh.meta['voxel_volume_mm3']``.
    voxel_count : int, optional
        Voxels of the label(s) the mesh encloses (>= 0); default
        ``mesh.meta['voxel_count']``.
    self_intersections : bool, default: False
        Also count self-intersecting face pairs (a grid-accelerated exact test;
        about as slow as the rest together).

    Returns
    -------
    dict
        JSON-serialisable; keys and definitions in the module docstring. Values
        that do not apply are ``None``.

    Raises
    ------
    MeshError
        If a mesh has no faces or is not a mesh.
    ParameterError
        If the voxel truth is not a positive volume.
    """
    out, h = _measure_one(mesh, voxel_volume_mm3, voxel_count, self_intersections)
    if reference is not None:
        v, f = _arrays(mesh)
        out.update(_reference_measures(v, f, h, out, reference))
    return {k: _clean(x) for k, x in out.items()}


def measure_pair(
    original,
    smoothed,
    *,
    voxel_volume_mm3: float | None = None,
    voxel_count: int | None = None,
    self_intersections: bool = False,
    original_topology: dict | None = None,
):
    """``(measure(original), measure(smoothed, reference=original))``, each metric computed once.

    The same dicts as the two calls, but the original's geometry and curvature
    are measured once, not twice (the pipeline's before/after pair), and what
    depends on the faces only (topology, open fans) is shared by both meshes
    when they have the same faces.

    ``original_topology``: :func:`meshsmooth.core.mesh.topology_report` of
    ``original.faces`` when the caller already has it (as
    :func:`meshsmooth.surface.extract.extract_surface` stores it in ``meta['topology']``);
    it is used as given, not recomputed.
    """
    v1, f1 = _arrays(smoothed)
    v0, f0 = _arrays(original, "reference")
    conn = _connectivity(f0, len(v0), original_topology)
    before, h0 = _measure_one(original, voxel_volume_mm3, voxel_count, self_intersections, conn)
    same = len(v1) == len(v0) and (f1 is f0 or np.array_equal(f1, f0))
    after, h1 = _measure_one(smoothed, voxel_volume_mm3, voxel_count, self_intersections, conn if same else None)
    after.update(
        measure_reference(after, before, h=h1, reference_h=h0, deviation=compute_deviation(v1, f1, v0, f0).summary())
    )
    return ({k: _clean(x) for k, x in before.items()}, {k: _clean(x) for k, x in after.items()})


def _measure_one(mesh, voxel_volume_mm3, voxel_count, self_intersections, connectivity=None):
    """The reference-free metrics of one mesh (uncleaned) and its per-vertex H."""
    v, f = _arrays(mesh)
    out, h = _surface_measures(v, f, connectivity)
    truth = _voxel_truth(mesh, voxel_volume_mm3, voxel_count)
    out["voxel_truth_mm3"] = truth
    out["volume_error_pct"] = 100.0 * (out["volume_mm3"] - truth) / truth if truth is not None and truth > 0 else None
    if self_intersections:
        si = count_self_intersections(v, f)
        out["self_intersecting_pairs"] = si["pairs"]
        out["self_intersecting_faces"] = si["faces"]
    else:
        out["self_intersecting_pairs"] = None
        out["self_intersecting_faces"] = None
    return out, h


def _reference_measures(v, f, h, cur, reference):
    rv, rf = _arrays(reference, "reference")
    ref, rh = _surface_measures(rv, rf)
    return measure_reference(cur, ref, h=h, reference_h=rh, deviation=compute_deviation(v, f, rv, rf).summary())


def measure_reference(
    current: dict,
    reference: dict,
    *,
    h: np.ndarray | None = None,
    reference_h: np.ndarray | None = None,
    deviation: dict | None = None,
) -> dict:
    """Change keys of :func:`measure` from two metric dicts (and optional arrays).

    Parameters
    ----------
    current, reference : dict
        Outputs of :func:`measure` (or of its per-mesh part) for the mesh and
        for the reference.
    h, reference_h : (n,) float, optional
        Per-vertex mean curvature (NaN where undefined) of both, for the
        correlation.
    deviation : dict, optional
        :meth:`meshsmooth.metrics.deviation.SurfaceDeviation.summary` of the pair.

    Returns
    -------
    dict
        ``volume_change_pct``, ``aspect_ratio_improvement_pct``,
        ``curvature_sigma_reduction_pct``, ``mean_curvature_correlation`` (+
        ``_note``) and, with ``deviation``, the deviation keys in mm.
    """
    out = {}
    vr, vc = reference.get("volume_mm3"), current.get("volume_mm3")
    out["volume_change_pct"] = 100.0 * (vc - vr) / abs(vr) if vr not in (None, 0) and vc is not None else None
    ar_r, ar_c = reference.get("aspect_ratio_mean"), current.get("aspect_ratio_mean")
    both = ar_r is not None and ar_c is not None
    out["aspect_ratio_improvement_pct"] = 100.0 * (ar_r - ar_c) / ar_r if both and ar_r > 0 else None
    out["aspect_ratio_excess_reduction_pct"] = 100.0 * (ar_r - ar_c) / (ar_r - 1.0) if both and ar_r > 1.0 else None
    for key, std_key in (
        ("curvature_sigma_reduction_pct", "mean_curvature_std_area"),
        ("curvature_sigma_reduction_vertex_pct", "mean_curvature_std"),
    ):
        s_r, s_c = reference.get(std_key), current.get(std_key)
        out[key] = 100.0 * (s_r - s_c) / s_r if s_r not in (None, 0) and s_c is not None else None
    out["mean_curvature_correlation"] = None
    out["mean_curvature_correlation_note"] = None
    if h is None or reference_h is None:
        out["mean_curvature_correlation_note"] = "per-vertex curvature not given"
    elif len(h) != len(reference_h):
        out["mean_curvature_correlation_note"] = (
            f"vertex counts differ ({len(h)} vs {len(reference_h)} in the reference); "
            "a per-vertex correlation needs the same vertices"
        )
    else:
        ok = np.isfinite(h) & np.isfinite(reference_h)
        if np.count_nonzero(ok) < 3 or np.std(h[ok]) == 0 or np.std(reference_h[ok]) == 0:
            out["mean_curvature_correlation_note"] = (
                f"fewer than 3 vertices with defined, varying curvature ({int(ok.sum())})"
            )
        else:
            out["mean_curvature_correlation"] = float(np.corrcoef(h[ok], reference_h[ok])[0, 1])
    if deviation is not None:
        out["hausdorff_mm"] = deviation["hausdorff_mm"]
        out["hd95_mm"] = deviation["hd95_mm"]
        out["hd95_directed_max_mm"] = deviation["hd95_directed_max_mm"]
        out["mean_deviation_mm"] = deviation["mean_mm"]
        out["rms_deviation_mm"] = deviation["rms_mm"]
    return out


def compare_metrics(before: dict, after: dict) -> dict:
    """Side-by-side numeric metrics of two :func:`measure` dicts.

    Returns
    -------
    dict
        For every key whose value is a number (not a bool) in both dicts:
        ``{"before": b, "after": a, "delta": a - b, "delta_pct": 100 (a - b) / |b|}``
        (``delta_pct`` is ``None`` when ``b`` is 0).
    """
    out = {}
    for key, b in before.items():
        a = after.get(key)
        if isinstance(a, bool) or isinstance(b, bool):
            continue
        if not isinstance(a, (int, float)) or not isinstance(b, (int, float)):
            continue
        out[key] = {
            "before": b,
            "after": a,
            "delta": _clean(a - b),
            "delta_pct": _clean(100.0 * (a - b) / abs(b)) if b != 0 else None,
        }
    return out
