"""Every Streamlit cache of the app, with its bounds: the cached calls into ``meshsmooth``.

Keys, so that a widget change recomputes only what it affects:

- loading by the file's SHA-256 digest (``st.cache_resource``: the volume is
  immutable, so no copy is made);
- surface extraction by digest, schema and label selection (for conforming
  multi-label surfaces also ``min_component_voxels``): a slider change never
  re-extracts;
- smoothing operators by mesh, smoothed positions by method and parameters;
- display decimation by mesh (once per mesh: smoothed versions reuse it);
- metrics by mesh and parameters.

Every cache has ``max_entries`` and a ``ttl`` (:data:`TTL_S`): medical data is not
kept longer than needed, and memory stays bounded. Nothing is written to disk.
Arguments with a leading underscore are not hashed by Streamlit; the arguments
before them are the key.
"""

from __future__ import annotations

import numpy as np
import streamlit as st

import meshsmooth as ms
from meshsmooth import viz
from meshsmooth.batch import read_results
from meshsmooth.core import SCHEMAS, case_name_from_filename
from meshsmooth.metrics import compute_aspect_ratio, compute_mean_curvature, compute_signed_volume
from meshsmooth.multilabel import extract_multilabel_regions, smooth_multilabel_regions

__all__ = [
    "TTL_S",
    "load_sample",
    "load_upload",
    "label_rows",
    "selection_options",
    "slice_image",
    "surfaces",
    "smoothed_vertices",
    "multilabel_regions",
    "multilabel_smoothed",
    "display_mesh",
    "vertex_scalars",
    "metrics",
    "convergence",
    "distributions",
    "batch_rows",
]

#: Seconds an entry of any cache lives.
TTL_S = 3600
#: Colours of labels the schema does not colour (the slice preview).
_SLICE_PALETTE = ("#4a7bd0", "#f2c84b", "#8e5fc2", "#e0413a", "#2ca58d", "#f28e2b")


# --------------------------------------------------------------------------- loading
@st.cache_resource(max_entries=1, ttl=TTL_S, show_spinner=False)
def load_sample(path: str, mtime: float, affine: str = "auto"):
    """The built-in sample, read with header transform ``affine`` (``mtime``: a new file is read again)."""
    return ms.load_labels(path, affine=affine)


@st.cache_resource(max_entries=3, ttl=TTL_S, show_spinner=False)
def load_upload(digest: str, name: str, _data: bytes, affine: str = "auto", threshold: float | None = None):
    """An uploaded label map, keyed by the digest of its bytes (hashing hundreds of MB on every
    rerun would be slow). ``load_labels`` caps the decompressed size, so a gzip bomb is refused
    while decompressing, before it costs the server more than that."""
    return ms.load_labels(_data, name=case_name_from_filename(name), affine=affine, threshold=threshold)


# --------------------------------------------------------------------------- labels
@st.cache_data(max_entries=8, ttl=TTL_S, show_spinner=False)
def label_rows(digest: str, schema_key: str, _volume) -> list:
    """Rows of :func:`meshsmooth.label_table` (voxels, mL, components per label and region)."""
    return ms.label_table(_volume, schema=SCHEMAS[schema_key])


@st.cache_data(max_entries=8, ttl=TTL_S, show_spinner=False)
def selection_options(digest: str, schema_key: str, _volume) -> dict:
    """``{name: [label values]}`` of every label and region the user can choose."""
    return ms.resolve_selection(_volume, "all", schema=SCHEMAS[schema_key])


@st.cache_data(max_entries=8, ttl=TTL_S, show_spinner=False)
def slice_image(digest: str, axis: int, schema_key: str, _volume) -> np.ndarray:
    """Colour image of the slice with most labelled voxels, normal to voxel ``axis``."""
    sch = SCHEMAS[schema_key]
    colors = {v: sch.colors.get(sch.label_name(v), None) for v in _volume.present_labels}
    colors = {v: c or _SLICE_PALETTE[i % len(_SLICE_PALETTE)] for i, (v, c) in enumerate(colors.items())}
    return viz.label_slice_rgb(_volume.labels, axis=axis, colors=colors, axcodes=_volume.axcodes)


# --------------------------------------------------------------------------- surfaces and smoothing
def _selection_items(selection: tuple) -> list:
    return [str(s) for s in selection]


@st.cache_resource(max_entries=6, ttl=TTL_S, show_spinner=False)
def surfaces(digest: str, schema_key: str, selection: tuple, _volume) -> dict:
    """Unsmoothed surfaces ``{name: Mesh}`` (world mm, RAS) of the selected labels / regions."""
    return ms.extract_surfaces(_volume, _selection_items(selection), schema=SCHEMAS[schema_key])


@st.cache_resource(max_entries=24, ttl=TTL_S, show_spinner=False)
def _operator(mesh_key: tuple, _mesh):
    """Uniform-weight operator (connectivity only) of a mesh: built once, reused by every smoothing."""
    return ms.build_operator(_mesh.vertices, _mesh.faces, weights="uniform")


@st.cache_resource(max_entries=8, ttl=TTL_S, show_spinner=False)
def _vertex_labels(mesh_key: tuple, _mesh, _volume) -> np.ndarray:
    return ms.vertex_labels_from_volume(_mesh.vertices, _volume)


@st.cache_resource(max_entries=48, ttl=TTL_S, show_spinner=False)
def smoothed_vertices(mesh_key: tuple, method: str, iterations: int, params: tuple, _mesh, _volume=None) -> np.ndarray:
    """Smoothed positions (read-only) of a separate surface for ``method`` and ``params``
    (``((name, value), ...)``)."""
    kwargs = dict(params)
    # Cotangent weights depend on the positions; smooth() builds that operator itself.
    if kwargs.get("weights", "uniform") == "uniform":
        kwargs["operator"] = _operator(mesh_key, _mesh)
    if "vertex_labels" in ms.SMOOTHING_METHODS[method].requires and _volume is not None:
        kwargs["vertex_labels"] = _vertex_labels(mesh_key, _mesh, _volume)
    v = ms.smooth(_mesh.vertices, _mesh.faces, method=method, iterations=int(iterations), **kwargs)
    v = np.asarray(v, dtype=np.float64)
    v.setflags(write=False)
    return v


@st.cache_resource(max_entries=4, ttl=TTL_S, show_spinner=False)
def multilabel_regions(digest: str, schema_key: str, selection: tuple, min_component_voxels: int, _volume):
    """Stage 1 of the conforming surfaces, once per file, selection and ``min_component_voxels``.

    :func:`meshsmooth.multilabel.extract_multilabel_regions`: the surface and the unsmoothed
    mesh of every name; no smoothing parameter is in the key, so a slider change
    reuses it.
    """
    sel = ms.resolve_selection(_volume, _selection_items(selection), schema=SCHEMAS[schema_key])
    return extract_multilabel_regions(
        _volume, sel, min_component_voxels=int(min_component_voxels), schema=SCHEMAS[schema_key]
    )


@st.cache_resource(max_entries=12, ttl=TTL_S, show_spinner=False)
def multilabel_smoothed(
    digest: str,
    schema_key: str,
    selection: tuple,
    min_component_voxels: int,
    method: str,
    iterations: int,
    params: tuple,
    _volume,
) -> dict:
    """Stage 2 of the conforming surfaces (:func:`meshsmooth.multilabel.smooth_multilabel_regions`), keyed by
    the parameters: ``{"pairs": {name: (original, smoothed)}, "notes": [...]}``."""
    regions = multilabel_regions(digest, schema_key, selection, min_component_voxels, _volume)
    pairs, notes = smooth_multilabel_regions(regions, method=method, iterations=int(iterations), params=dict(params))
    return {"pairs": pairs, "notes": list(notes)}


# --------------------------------------------------------------------------- display
@st.cache_resource(max_entries=24, ttl=TTL_S, show_spinner=False)
def display_mesh(mesh_key: tuple, max_faces: int, _mesh):
    """Display decimation of a mesh (:func:`meshsmooth.viz.decimate_for_display`), once per mesh."""
    return viz.decimate_for_display(_mesh.vertices, _mesh.faces, max_faces=int(max_faces))


@st.cache_resource(max_entries=24, ttl=TTL_S, show_spinner=False)
def vertex_scalars(mesh_key: tuple, mode: str, settings: tuple, _original, _smoothed) -> np.ndarray:
    """Per-vertex values of the full smoothed mesh for colour mode ``mode``.

    ``mean_curvature`` (1/mm), ``aspect_ratio`` (mean over the triangles around
    each vertex) or ``displacement`` (mm from the unsmoothed vertex).
    """
    v, f = _smoothed.vertices, _smoothed.faces
    if mode == "displacement":
        return viz.vertex_displacement(_original.vertices, v)
    if mode == "aspect_ratio":
        return viz.vertex_face_average(np.minimum(compute_aspect_ratio(v, f), 50.0), f, len(v))
    if mode == "mean_curvature":
        return np.asarray(compute_mean_curvature(v, f), dtype=np.float64)
    raise ValueError(f"unknown colour mode {mode!r}")


# --------------------------------------------------------------------------- metrics
@st.cache_data(max_entries=16, ttl=TTL_S, show_spinner=False)
def metrics(mesh_key: tuple, settings: tuple, _original, _smoothed) -> dict:
    """``{"before": measure(original), "after": measure(smoothed, reference=original)}``."""
    return {"before": ms.measure(_original), "after": ms.measure(_smoothed, reference=_original)}


@st.cache_data(max_entries=8, ttl=TTL_S, show_spinner=False)
def convergence(mesh_key: tuple, methods: tuple, max_iterations: int, step: int, _mesh) -> dict:
    """Volume change (%) and mean aspect ratio every ``step`` iterations, per method (default parameters).

    Each point continues from the previous one (``step`` more iterations), which
    equals smoothing from scratch for the stateless Laplacian and Taubin filters.
    """
    v0 = _mesh.vertices
    vol0 = compute_signed_volume(v0, _mesh.faces)
    out = {}
    for method in methods:
        its, dv, ar = [0], [0.0], [float(np.mean(np.minimum(compute_aspect_ratio(v0, _mesh.faces), 50.0)))]
        op = _operator(mesh_key, _mesh)
        v = v0
        for it in range(step, max_iterations + 1, step):
            v = ms.smooth(v, _mesh.faces, method=method, iterations=step, operator=op)
            its.append(it)
            dv.append(100.0 * (compute_signed_volume(v, _mesh.faces) - vol0) / vol0)
            ar.append(float(np.mean(np.minimum(compute_aspect_ratio(v, _mesh.faces), 50.0))))
        out[method] = {"iterations": its, "volume_change_pct": dv, "aspect_ratio": ar}
    return out


@st.cache_resource(max_entries=16, ttl=TTL_S, show_spinner=False)
def distributions(mesh_key: tuple, settings: tuple, _original, _smoothed) -> dict:
    """Per-face aspect ratio and per-vertex mean curvature (1/mm), before and after."""
    out = {}
    for stage, mesh in (("before", _original), ("after", _smoothed)):
        out[stage] = {
            "aspect_ratio": compute_aspect_ratio(mesh.vertices, mesh.faces),
            "mean_curvature": compute_mean_curvature(mesh.vertices, mesh.faces),
        }
    return out


# --------------------------------------------------------------------------- batch report
@st.cache_data(max_entries=8, ttl=TTL_S, show_spinner=False)
def batch_rows(csv_path: str, mtime_ns: int) -> list:
    """The rows of a batch run's ``results.csv`` (``mtime_ns`` is in the key: a rerun of the
    batch rewrites the file)."""
    return read_results(csv_path)
