"""The end-to-end pipeline shared by the CLI, the app and the batch runner.

label map -> (optional coarsening) -> surfaces per label and composite region ->
smoothing -> metrics before/after (with ``metrics=False``: counts and volumes only) ->
outputs. One function, :func:`run_pipeline`, so that ``meshsmooth run``, ``meshsmooth batch``
and the app give the same meshes and the same numbers for the same settings.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

from meshsmooth.core.compiled import map_in_threads
from meshsmooth.core.errors import ParameterError
from meshsmooth.core.labels import detect_schema, label_table, resolve_selection
from meshsmooth.core.mesh import Mesh
from meshsmooth.core.naming import output_filename
from meshsmooth.core.volume import LabelVolume, coarsen, require_label_volume
from meshsmooth.io.mesh_writers import FORMATS, export, write_atomic
from meshsmooth.metrics.measurement import measure_pair
from meshsmooth.metrics.quality import compute_signed_volume
from meshsmooth.multilabel.pipeline import multilabel_pipeline
from meshsmooth.smoothing.methods import smooth
from meshsmooth.smoothing.vertex_labels import vertex_labels_from_volume
from meshsmooth.surface.extract import copy_mesh, extract_surfaces

__all__ = ["PipelineItem", "PipelineResult", "run_pipeline", "write_outputs", "settings_dict", "REDUCED_KEYS"]

#: The keys of each of ``"before"`` and ``"after"`` with ``run_pipeline(metrics=False)``: what
#: the meshes give without measuring them (counts, the signed volume in mm^3 and mL, the voxel
#: truth in mm^3 and the volume error against it in %); ``"after"`` also has ``volume_change_pct``.
REDUCED_KEYS = ("n_vertices", "n_faces", "volume_mm3", "volume_ml", "voxel_truth_mm3", "volume_error_pct")


@dataclass
class PipelineItem:
    """One label or region: its unsmoothed and smoothed meshes and their metrics.

    ``metrics`` is ``{"before": {...}, "after": {...}}``: every key of
    :func:`meshsmooth.metrics.measurement.measure`, or, from ``run_pipeline(metrics=False)``,
    only :data:`REDUCED_KEYS` (``volume_change_pct`` in ``"after"`` only).
    """

    name: str
    labels: list
    original: Mesh
    smoothed: Mesh
    metrics: dict


@dataclass
class PipelineResult:
    """Everything one run produced, keyed by label/region name (stable order)."""

    case: str
    volume: LabelVolume
    schema: str
    schema_reason: str
    label_table: list
    items: dict
    settings: dict
    timings: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)

    def metrics_record(self) -> dict:
        """A JSON-serialisable record of the run: settings, labels, metrics, timings."""
        return {
            "case": self.case,
            "schema": self.schema,
            "schema_reason": self.schema_reason,
            "settings": self.settings,
            "volume": {
                "shape": list(self.volume.shape),
                "spacing_mm": [float(x) for x in self.volume.spacing],
                "axcodes": list(self.volume.axcodes),
                "voxel_volume_mm3": self.volume.voxel_volume,
                **placement_record(self.volume),
            },
            "label_table": self.label_table,
            "meshes": {name: {"labels": it.labels, **it.metrics} for name, it in self.items.items()},
            "timings_s": self.timings,
            "notes": self.notes,
        }


def placement_record(volume) -> dict:
    """Which header transform placed the voxels of ``volume`` (:mod:`meshsmooth.io.nifti_transforms`),
    for ``metrics.json``: the voxel-to-RAS affine (mm) and the choice and header field behind it."""
    return {
        "affine_ras": [[float(x) for x in row] for row in volume.affine],
        "affine_choice": volume.meta.get("affine_choice", "auto"),
        "affine_source": volume.meta.get("affine_source"),
    }


def settings_dict(
    *,
    selection=None,
    method="taubin",
    iterations=15,
    params=None,
    multilabel=False,
    coarsen_factor=1,
    schema=None,
    min_component_voxels=0,
) -> dict:
    """Canonical, JSON-serialisable settings of a run (used to name and to skip finished work)."""
    sel = selection if selection is None or isinstance(selection, str) else [str(s) for s in selection]
    return {
        "selection": sel,
        "method": method,
        "iterations": int(iterations),
        "params": {k: params[k] for k in sorted(params or {})},
        "multilabel": bool(multilabel),
        "coarsen": coarsen_factor if isinstance(coarsen_factor, int) else list(coarsen_factor),
        "schema": schema,
        "min_component_voxels": int(min_component_voxels),
    }


def run_pipeline(
    volume: LabelVolume,
    *,
    selection=None,
    method: str = "taubin",
    iterations: int = 15,
    params: dict | None = None,
    multilabel: bool = False,
    coarsen_factor=1,
    schema: str | None = None,
    min_component_voxels: int = 0,
    metrics: bool = True,
    progress=None,
) -> PipelineResult:
    """Mesh, smooth and measure every selected label and region of ``volume``.

    Parameters
    ----------
    volume : LabelVolume
    selection : see :func:`meshsmooth.core.labels.resolve_selection`; default every label and region.
    method : str, default: "taubin"
        Any key of :data:`meshsmooth.smoothing.methods.SMOOTHING_METHODS`.
    iterations : int, default: 15
    params : dict, optional
        Method parameters (``lam``, ``mu``, ...); validated by the smoother.
    multilabel : bool, default: False
        Build one conforming multi-label surface (shared interfaces, per-label volume
        fidelity; see :mod:`meshsmooth.multilabel.surface`) instead of separate surfaces.
    coarsen_factor : int or (3,) int, default: 1
        Label-preserving majority pooling before meshing.
    schema : str, optional
        Label schema override (see :func:`meshsmooth.core.labels.detect_schema`).
    min_component_voxels : int, default: 0
        Multi-label only: drop connected components smaller than this (reported in notes).
    metrics : bool, default: True
        Measure every item before and after smoothing (curvature, aspect ratio, angles,
        topology, deviation; see :func:`meshsmooth.metrics.measurement.measure_pair`).
        ``False`` skips that: each item's ``"before"`` and ``"after"`` hold only
        :data:`REDUCED_KEYS` (vertex and face counts, signed volume in mm^3 and mL, voxel
        truth in mm^3, volume error in %; ``"after"`` also the volume change in %), with the
        same values as the measured run; ``settings["metrics"]`` is ``"off"`` and
        ``timings["volumes"]`` replaces ``timings["metrics"]``. The meshes are the same.
    progress : callable(fraction: float, message: str), optional

    Returns
    -------
    PipelineResult
    """
    volume = require_label_volume(volume)
    if not isinstance(metrics, bool):
        raise ParameterError(f"metrics must be True or False, got {metrics!r} ({type(metrics).__name__})")

    params = dict(params or {})
    report = progress or (lambda f, m: None)
    timings = {}
    t0 = time.perf_counter()
    detection = detect_schema(volume, override=schema)
    sch = detection.schema
    if coarsen_factor != 1:
        volume = coarsen(volume, coarsen_factor)
    table = label_table(volume, schema=sch)
    sel = resolve_selection(volume, selection, schema=sch)
    timings["labels"] = time.perf_counter() - t0
    # Where tools place this file's voxels differently (meshsmooth.io.nifti_transforms).
    notes = list(volume.meta.get("warnings", ()))
    if sch.key == "generic" and not detection.overridden:
        notes.append(detection.reason)

    if multilabel:
        report(0.05, "building the conforming multi-label surface")
        t = time.perf_counter()
        pairs, ml_notes = multilabel_pipeline(
            volume,
            sel,
            method=method,
            iterations=iterations,
            params=params,
            min_component_voxels=min_component_voxels,
            schema=sch,
        )
        notes.extend(ml_notes)
        timings["surface_and_smoothing"] = time.perf_counter() - t
    else:
        pairs = _smooth_separately(volume, sel, sch, method, iterations, params, report, timings)

    t = time.perf_counter()
    if metrics:
        items = _measure_items(pairs, sel, multilabel, report)
        timings["metrics"] = time.perf_counter() - t
    else:
        items = _volume_items(pairs, sel)
        timings["volumes"] = time.perf_counter() - t
    settings = settings_dict(
        selection=selection,
        method=method,
        iterations=iterations,
        params=params,
        multilabel=multilabel,
        coarsen_factor=coarsen_factor,
        schema=schema,
        min_component_voxels=min_component_voxels,
    )
    if not metrics:
        # Only when off, so that a measured run's settings (and metrics.json) stay as they are.
        settings["metrics"] = "off"
    timings["total"] = time.perf_counter() - t0
    report(1.0, "done")
    return PipelineResult(
        case=volume.name,
        volume=volume,
        schema=sch.key,
        schema_reason=detection.reason,
        label_table=table,
        items=items,
        settings=settings,
        timings=timings,
        notes=notes,
    )


def _smooth_separately(volume, sel, sch, method, iterations, params, report, timings) -> dict:
    """Separate surfaces of every selected item, each smoothed on its own: name ->
    (original, smoothed). Items of the same labels share one smoothing (their
    surfaces are copies). Adds the ``surface`` and ``smoothing`` seconds to ``timings``."""
    report(0.05, "extracting surfaces")
    t = time.perf_counter()
    originals = extract_surfaces(volume, sel, schema=sch)
    timings["surface"] = time.perf_counter() - t
    t = time.perf_counter()
    n = len(sel)
    pairs = {}
    smoothed_by_labels = {}
    for i, (name, mesh) in enumerate(originals.items()):
        report(0.1 + 0.5 * i / max(n, 1), f"smoothing {name} ({method}, {iterations} iterations)")
        key = frozenset(sel[name])
        if key in smoothed_by_labels:
            # The same labels give the same surface (extract_surfaces copied it): copy its result.
            pairs[name] = (mesh, copy_mesh(smoothed_by_labels[key], name=name))
            continue
        extra = {}
        if method == "label_aware_taubin" and "vertex_labels" not in params:
            # Each vertex takes the label of the nearest voxel of this surface's labels.
            extra["vertex_labels"] = vertex_labels_from_volume(mesh.vertices, volume, labels=sel[name])
        v = smooth(mesh.vertices, mesh.faces, method=method, iterations=iterations, **params, **extra)
        pairs[name] = (
            mesh,
            mesh.with_vertices(v, smoothing={"method": method, "iterations": iterations, **params}),
        )
        smoothed_by_labels[key] = pairs[name][1]
    timings["smoothing"] = time.perf_counter() - t
    return pairs


def _measure_items(pairs: dict, sel: dict, multilabel: bool, report) -> dict:
    """:class:`PipelineItem` of every (original, smoothed) pair, its metrics before and
    after. The same labels give the same meshes (a region of one label): measured once."""
    labels_of = {name: list(sel.get(name, orig.meta.get("labels", []))) for name, (orig, _) in pairs.items()}
    jobs = {}
    for name, (orig, smoothed) in pairs.items():
        key = frozenset(labels_of[name])
        if key not in jobs:
            # extract_surfaces computed the topology of these very faces a moment ago.
            jobs[key] = (name, orig, smoothed, orig.meta.get("topology") if not multilabel else None)
    measured = _measure_pairs(jobs, lambda i, name: report(0.6 + 0.4 * i / max(len(jobs), 1), f"measuring {name}"))
    items = {}
    for name, (orig, smoothed) in pairs.items():
        before, after = (dict(m) for m in measured[frozenset(labels_of[name])])
        items[name] = PipelineItem(name, labels_of[name], orig, smoothed, {"before": before, "after": after})
    return items


def _volume_items(pairs: dict, sel: dict) -> dict:
    """:class:`PipelineItem` of every (original, smoothed) pair with :data:`REDUCED_KEYS` only:
    the values :func:`_measure_items` gives for those keys (the same volume sum), without the
    measuring. The same labels give the same meshes: their volumes are summed once."""
    done = {}
    items = {}
    for name, (orig, smoothed) in pairs.items():
        labels = list(sel.get(name, orig.meta.get("labels", [])))
        key = frozenset(labels)
        if key not in done:
            before = _counts_and_volume(orig)
            after = _counts_and_volume(smoothed)
            vr, vc = before["volume_mm3"], after["volume_mm3"]
            after["volume_change_pct"] = _finite(100.0 * (vc - vr) / abs(vr)) if vr not in (None, 0) else None
            done[key] = (before, after)
        before, after = (dict(m) for m in done[key])
        items[name] = PipelineItem(name, labels, orig, smoothed, {"before": before, "after": after})
    return items


def _counts_and_volume(mesh: Mesh) -> dict:
    """Counts, signed volume (mm^3, mL), voxel truth (mm^3, from ``mesh.meta``) and the volume
    error against it (%) of one mesh; non-finite values are ``None``, as in ``measure``."""
    volume = _finite(compute_signed_volume(mesh.vertices, mesh.faces))
    truth = mesh.meta.get("voxel_truth_mm3")
    truth = None if truth is None else float(truth)
    err = _finite(100.0 * (volume - truth) / truth) if volume is not None and truth is not None and truth > 0 else None
    return {
        "n_vertices": mesh.n_vertices,
        "n_faces": mesh.n_faces,
        "volume_mm3": volume,
        "volume_ml": None if volume is None else _finite(volume / 1000.0),
        "voxel_truth_mm3": truth,
        "volume_error_pct": err,
    }


def _finite(x):
    """``float(x)``, or ``None`` where it is not finite."""
    x = float(x)
    return x if math.isfinite(x) else None


def _measure_pairs(jobs: dict, report) -> dict:
    """``measure_pair`` of every job (key -> (name, original, smoothed, topology)), in
    threads where free cores allow (:func:`meshsmooth.core.compiled.thread_count`).

    The metric kernels release the GIL, so two surfaces are measured side by side
    (BraTS pat0001's six pairs: 193 -> 137 ms on two cores); where only one core is
    free (a busy machine, a batch worker beside others) or numba has no thread-safe
    threading layer, one after another. Same results either way. ``report(i, name)``
    is called from this thread only, before each job's result is taken.
    """

    def run(job):
        _, orig, smoothed, topo = job
        return measure_pair(orig, smoothed, original_topology=topo)

    results = map_in_threads(run, jobs.values(), name="meshsmooth-measure")
    out = {}
    for i, (key, job) in enumerate(jobs.items()):
        report(i, job[0])
        out[key] = next(results)
    return out


def write_outputs(result: PipelineResult, out_dir, *, fmt: str = "stl", frame: str = "RAS") -> list:
    """Write one mesh per item and ``metrics.json`` (last) into ``out_dir``, atomically.

    File names are ``<case>_<label or region>.<fmt>`` (sanitised). ``metrics.json``
    being present means the folder is complete.

    Returns
    -------
    list of pathlib.Path
        The files written, ``metrics.json`` last.
    """
    if not isinstance(result, PipelineResult):
        raise ParameterError(f"result must be the PipelineResult of run_pipeline, got {type(result).__name__}")

    if fmt not in FORMATS:
        raise ParameterError(f"unknown mesh format {fmt!r}; expected one of {FORMATS}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    files = {}
    for name, item in result.items.items():
        path = out / output_filename(result.case, name, fmt)
        export(item.smoothed, path, frame=frame)
        written.append(path)
        files[name] = path.name
    record = result.metrics_record()
    record["files"] = files
    record["frame"] = frame
    written.append(write_atomic(out / "metrics.json", json.dumps(record, indent=2, default=_json_default).encode()))
    return written


def _json_default(o):
    import numpy as np

    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")
