"""Cached calls from the app into ``meshsmooth``: the only place pages get data from.

Pages are thin views; everything they show comes from these functions, which
call the library and cache its results:

- loading is keyed by the file's SHA-256 digest (``st.cache_resource``: the
  volume is immutable, so no copy is made);
- surface extraction by digest, schema and label selection (for conforming
  multi-label surfaces also ``min_component_voxels``): a slider change never
  re-extracts;
- smoothing operators by mesh, smoothed positions by method and parameters;
- display decimation by mesh (once per mesh: smoothed versions reuse it);
- metrics by mesh and parameters.

Every cache has ``max_entries`` and a ``ttl``: medical data is not kept longer
than needed, and memory stays bounded. Nothing is written to disk (the kernel
warm-up's child writes only numba's cache of compiled code, from synthetic maps).
"""

from __future__ import annotations

import io
import json
import threading
import zipfile
from pathlib import Path

import numpy as np
import streamlit as st

from meshsmooth.core.errors import MeshsmoothError

ROOT = Path(__file__).resolve().parent
SAMPLE_DIR = ROOT / "sample_data"
TTL_S = 3600
MeshKey = tuple  # (digest, schema key, name, multilabel flag, selection)


# --------------------------------------------------------------------------- kernel warm-up
_WARM_UP: list = []  # the child, once started (a module global: once per server process)
_WARM_UP_LOCK = threading.Lock()
_WARM_UP_COMPILING = threading.Event()  # set once the child says it compiles (a cold cache)


def _follow_warm_up(proc) -> None:
    """Read the child's reports until it ends, then reap it."""
    from meshsmooth.warmup import COMPILING

    try:
        for line in proc.stdout:
            if line.strip() == COMPILING:
                _WARM_UP_COMPILING.set()
    finally:
        proc.wait()


def kernel_warm_up():
    """The background compile of meshsmooth's numba kernels (:func:`meshsmooth.warmup.start_warm_up`),
    started once per server process; None where numba is off or ``MESHSMOOTH_NO_WARMUP`` is set.
    It reads no user data and writes only numba's cache of compiled code. (Not an
    ``st.cache_resource``: every one of those here expires, and this must not start again.)"""
    with _WARM_UP_LOCK:
        if not _WARM_UP:
            from meshsmooth.warmup import start_warm_up

            proc = start_warm_up(report=True)
            if proc is not None:  # followed and reaped, whether or not a page asks
                threading.Thread(
                    target=_follow_warm_up, args=(proc,), name="meshsmooth-warmup-wait", daemon=True
                ).start()
            _WARM_UP.append(proc)
        return _WARM_UP[0]


def kernels_warming() -> bool:
    """Whether the warm-up child is still compiling (a first run may then take up to half a
    minute). False on a warm cache: the child then compiles nothing and says nothing."""
    proc = kernel_warm_up()
    return proc is not None and proc.poll() is None and _WARM_UP_COMPILING.is_set()


# --------------------------------------------------------------------------- loading
def sample_path() -> Path | None:
    """The built-in sample label map (:data:`meshsmooth.sample.SAMPLE_PATH`), or None if absent."""
    from meshsmooth.sample import SAMPLE_PATH

    return Path(SAMPLE_PATH) if Path(SAMPLE_PATH).exists() else None


@st.cache_resource(max_entries=1, ttl=TTL_S, show_spinner=False)
def _load_sample(path: str, mtime: float, affine: str = "auto"):
    from meshsmooth.io.nifti import load_labels

    return load_labels(path, affine=affine)


@st.cache_resource(max_entries=3, ttl=TTL_S, show_spinner=False)
def _load_upload(digest: str, name: str, _data: bytes, affine: str = "auto", threshold: float | None = None):
    # Keyed by digest (hashing hundreds of MB on every rerun would be slow);
    # _data is not hashed by Streamlit because of its leading underscore.
    from meshsmooth.core.naming import case_name_from_filename
    from meshsmooth.io.nifti import load_labels

    # load_labels caps the decompressed size (DEFAULT_MAX_BYTES), so a gzip bomb is refused
    # while decompressing, before it costs the server more than that.
    return load_labels(_data, name=case_name_from_filename(name), affine=affine, threshold=threshold)


def load_current(state) -> tuple:
    """The label map the user chose: ``(volume or None, error message or None)``.

    Errors of the package (:class:`MeshsmoothError`) become a message; nothing else
    is swallowed.
    """
    import app_state as S

    affine = state.get(S.AFFINE) or "auto"
    threshold = float(state[S.THRESHOLD]) if state.get(S.USE_THRESHOLD) else None
    try:
        if state.get(S.SOURCE) == S.UPLOAD and state.get(S.UPLOAD_BYTES) is not None:
            vol = _load_upload(
                state[S.UPLOAD_DIGEST],
                state[S.UPLOAD_NAME] or "upload.nii.gz",
                state[S.UPLOAD_BYTES],
                affine,
                threshold,
            )
        else:
            path = sample_path()
            if path is None:
                return None, (
                    "the built-in sample is missing (sample_data/ has no .nii.gz); upload a label map instead"
                )
            vol = _load_sample(str(path), path.stat().st_mtime, affine)
    except MeshsmoothError as exc:
        return None, str(exc)
    return vol, None


def affine_label(volume, choice: str) -> str:
    """Menu text of a ``load_labels(affine=...)`` choice for ``volume``'s file."""
    meta = volume.meta
    if choice == "auto":
        return "auto: nibabel's rule (the sform, else the qform)"
    if choice == "itk":
        return "itk: as 3D Slicer and other ITK-based tools place it"
    code = meta.get(f"{choice}_code")
    return f"{choice} (code {code})" if code is not None else choice


def placement_caption(volume) -> str | None:
    """A line saying which header transform placed the voxels, where it agrees with 3D Slicer's
    (``load_labels`` warns wherever it does not, so then there is no such line)."""
    meta = volume.meta
    choice, source = meta.get("affine_choice", "auto"), meta.get("affine_source")
    if choice == "itk":
        return f"Voxels placed as 3D Slicer places them (by the file's {source})."
    if choice != "auto" or meta.get("warnings") or source not in ("sform", "qform"):
        return None
    return (
        f"Voxels placed by the file's {source} (code {meta.get(source + '_code')}); 3D Slicer places them the same way."
    )


def volume_digest(volume) -> str:
    """Cache key of a volume: the SHA-256 digest of its file, with the header transform
    and the probability threshold it was read with where those are not the defaults
    (one file read two ways gives two volumes)."""
    key = str(volume.meta.get("digest") or volume.name)
    choice = volume.meta.get("affine_choice", "auto")
    if choice != "auto":
        key = f"{key}:{choice}"
    threshold = volume.meta.get("threshold")
    return key if threshold is None else f"{key}:t{float(threshold)!r}"


# --------------------------------------------------------------------------- labels
def detect(volume, override: str):
    """Schema detection with the user's override (``"auto"`` for none)."""
    from meshsmooth.core.labels import detect_schema

    return detect_schema(volume, override=None if override in (None, "auto") else override)


@st.cache_data(max_entries=8, ttl=TTL_S, show_spinner=False)
def label_rows(digest: str, schema_key: str, _volume) -> list:
    """Rows of :func:`meshsmooth.core.labels.label_table` (voxels, mL, components per label and region)."""
    from meshsmooth.core.labels import SCHEMAS, label_table

    return label_table(_volume, schema=SCHEMAS[schema_key])


@st.cache_data(max_entries=8, ttl=TTL_S, show_spinner=False)
def selection_options(digest: str, schema_key: str, _volume) -> dict:
    """``{name: [label values]}`` of every label and region the user can choose."""
    from meshsmooth.core.labels import SCHEMAS, resolve_selection

    return resolve_selection(_volume, "all", schema=SCHEMAS[schema_key])


def default_selection(options: dict, volume) -> list:
    """Labels only (not composite regions): the per-label model clinicians look at."""
    n = len(volume.present_labels)
    return list(options)[:n]


@st.cache_data(max_entries=8, ttl=TTL_S, show_spinner=False)
def slice_image(digest: str, axis: int, schema_key: str, _volume) -> np.ndarray:
    """Colour image of the slice with most labelled voxels, normal to voxel ``axis``."""
    from meshsmooth.core.labels import SCHEMAS
    from meshsmooth.viz import label_slice_rgb

    sch = SCHEMAS[schema_key]
    colors = {v: sch.colors.get(sch.label_name(v), None) for v in _volume.present_labels}
    palette = ("#4a7bd0", "#f2c84b", "#8e5fc2", "#e0413a", "#2ca58d", "#f28e2b")
    colors = {v: c or palette[i % len(palette)] for i, (v, c) in enumerate(colors.items())}
    return label_slice_rgb(_volume.labels, axis=axis, colors=colors, axcodes=_volume.axcodes)


def slice_edges(volume, axis: int) -> dict:
    """Patient directions (R/L/A/P/S/I) at the edges of :func:`slice_image`'s image."""
    from meshsmooth.viz import slice_edges as edges

    return edges(volume.axcodes, axis)


# --------------------------------------------------------------------------- smoothing methods
def method_specs() -> dict:
    """``{method: [ParamSpec, ...]}`` of every smoother, iterations left out (it has its own slider)."""
    from meshsmooth.smoothing.methods import SMOOTHING_METHODS

    return {name: [p for p in spec.params if p.name != "iterations"] for name, spec in SMOOTHING_METHODS.items()}


def method_help(method: str) -> str:
    """One-line description of a smoother and its reference."""
    from meshsmooth.smoothing.methods import SMOOTHING_METHODS

    spec = SMOOTHING_METHODS[method]
    return f"{spec.help} ({spec.reference})" if spec.reference else spec.help


# --------------------------------------------------------------------------- surfaces and smoothing
def _selection_items(selection: tuple) -> list:
    return [str(s) for s in selection]


@st.cache_resource(max_entries=6, ttl=TTL_S, show_spinner=False)
def surfaces(digest: str, schema_key: str, selection: tuple, _volume) -> dict:
    """Unsmoothed surfaces ``{name: Mesh}`` (world mm, RAS) of the selected labels / regions."""
    from meshsmooth.core.labels import SCHEMAS
    from meshsmooth.surface.extract import extract_surfaces

    return extract_surfaces(_volume, _selection_items(selection), schema=SCHEMAS[schema_key])


@st.cache_resource(max_entries=24, ttl=TTL_S, show_spinner=False)
def _operator(mesh_key: tuple, _mesh):
    """Uniform-weight operator (connectivity only) of a mesh: built once, reused by every smoothing."""
    from meshsmooth.smoothing.operators import build_operator

    return build_operator(_mesh.vertices, _mesh.faces, weights="uniform")


@st.cache_resource(max_entries=8, ttl=TTL_S, show_spinner=False)
def _vertex_labels(mesh_key: tuple, _mesh, _volume) -> np.ndarray:
    from meshsmooth.smoothing.vertex_labels import vertex_labels_from_volume

    return vertex_labels_from_volume(_mesh.vertices, _volume)


@st.cache_resource(max_entries=48, ttl=TTL_S, show_spinner=False)
def _smoothed_vertices(mesh_key: tuple, method: str, iterations: int, params: tuple, _mesh, _volume=None) -> np.ndarray:
    from meshsmooth.smoothing.methods import SMOOTHING_METHODS, smooth

    kwargs = dict(params)
    # Cotangent weights depend on the positions; smooth() builds that operator itself.
    if kwargs.get("weights", "uniform") == "uniform":
        kwargs["operator"] = _operator(mesh_key, _mesh)
    if "vertex_labels" in SMOOTHING_METHODS[method].requires and _volume is not None:
        kwargs["vertex_labels"] = _vertex_labels(mesh_key, _mesh, _volume)
    v = smooth(_mesh.vertices, _mesh.faces, method=method, iterations=int(iterations), **kwargs)
    v = np.asarray(v, dtype=np.float64)
    v.setflags(write=False)
    return v


@st.cache_resource(max_entries=4, ttl=TTL_S, show_spinner=False)
def multilabel_regions(digest: str, schema_key: str, selection: tuple, min_component_voxels: int, _volume):
    """Stage 1 of the conforming surfaces, once per file, selection and ``min_component_voxels``.

    :func:`meshsmooth.multilabel.pipeline.extract_multilabel_regions`: the
    surface and the unsmoothed mesh of every name; no smoothing parameter is in
    the key, so a slider change reuses it.
    """
    from meshsmooth.core.labels import SCHEMAS, resolve_selection
    from meshsmooth.multilabel.pipeline import extract_multilabel_regions

    sel = resolve_selection(_volume, _selection_items(selection), schema=SCHEMAS[schema_key])
    return extract_multilabel_regions(
        _volume, sel, min_component_voxels=int(min_component_voxels), schema=SCHEMAS[schema_key]
    )


@st.cache_resource(max_entries=12, ttl=TTL_S, show_spinner=False)
def _multilabel(
    digest: str,
    schema_key: str,
    selection: tuple,
    min_component_voxels: int,
    method: str,
    iterations: int,
    params: tuple,
    _volume,
) -> dict:
    # Stage 2, keyed by the parameters (stage 1 comes from its own cache).
    from meshsmooth.multilabel.pipeline import smooth_multilabel_regions

    regions = multilabel_regions(digest, schema_key, selection, min_component_voxels, _volume)
    pairs, notes = smooth_multilabel_regions(regions, method=method, iterations=int(iterations), params=dict(params))
    return {"pairs": pairs, "notes": list(notes)}


def multilabel_available() -> bool:
    """Whether :mod:`meshsmooth.multilabel.pipeline` (conforming surfaces) is installed in this tree."""
    try:
        from meshsmooth.multilabel.pipeline import smooth_multilabel_regions  # noqa: F401
    except ImportError:
        return False
    return True


def multilabel_methods() -> tuple:
    """Smoothers the conforming multi-label surface supports (junction-aware Taubin)."""
    try:
        from meshsmooth.multilabel.pipeline import _TAUBIN_METHODS
    except ImportError:
        return ()
    return tuple(_TAUBIN_METHODS)


def ensure_multilabel_default(state, volume) -> None:
    """Conforming surfaces are the default for a map with several labels (when available)."""
    import app_state as S

    if S.MULTILABEL not in state:
        state[S.MULTILABEL] = multilabel_available() and len(volume.present_labels) > 1


def use_multilabel(requested: bool, method: str, selection: tuple, options: dict) -> bool:
    """Whether the conforming multi-label surface is used: asked for, available, supported, > 1 label."""
    labels = {v for name in selection for v in options.get(name, [])}
    return bool(requested) and multilabel_available() and method in multilabel_methods() and len(labels) > 1


def min_component_voxels(state, multilabel: bool) -> int:
    """The Smooth page's "drop components under N voxels" (conforming surfaces only; 0 keeps all)."""
    import app_state as S

    return max(int(state.get(S.MIN_COMPONENT_VOXELS) or 0), 0) if multilabel else 0


def multilabel_params(state, multilabel: bool) -> dict:
    """The Smooth page's conforming-surface options as smoothing parameters
    (``region_aware``, ``fair_passes``, ``hold_voxels``; see
    :func:`meshsmooth.multilabel.pipeline.smooth_multilabel_regions`); ``{}`` for
    separate surfaces, which have neither."""
    import app_state as S

    if not multilabel:
        return {}
    return {
        "region_aware": bool(state.get(S.REGION_AWARE, True)),
        "fair_passes": max(int(state.get(S.FAIR_PASSES) or 0), 0),
        "hold_voxels": float(state.get(S.HOLD_VOXELS, 0.5)),
    }


def schema_has_regions(schema_key: str) -> bool:
    """Whether the schema names composite regions (BraTS: whole tumour, tumour core...)."""
    from meshsmooth.core.labels import SCHEMAS

    return bool(SCHEMAS[schema_key].regions)


def prepare_surfaces(
    volume, schema_key: str, selection: tuple, *, multilabel: bool, min_component_voxels: int = 0
) -> None:
    """Extract (or find cached) the unsmoothed surfaces :func:`smoothed_pairs` will smooth.

    The slow first step of a new file or selection, separate so a page can show
    progress for it alone; a parameter change finds it cached.
    """
    digest = volume_digest(volume)
    if multilabel:
        multilabel_regions(digest, schema_key, tuple(selection), int(min_component_voxels), volume)
    else:
        surfaces(digest, schema_key, tuple(selection), volume)


def smoothed_pairs(
    volume,
    schema_key: str,
    selection: tuple,
    method: str,
    iterations: int,
    params: dict,
    *,
    multilabel: bool,
    min_component_voxels: int = 0,
) -> tuple:
    """``({name: (original Mesh, smoothed Mesh)}, notes)`` for the current settings, cached.

    Separate surfaces: one surface per name, smoothed independently (the operator
    of each mesh is built once). Multi-label: one conforming surface whose
    shared interfaces move together (:mod:`meshsmooth.multilabel.surface`), without the
    label components under ``min_component_voxels`` voxels (0: keep all; the
    notes say what was dropped).
    """
    digest = volume_digest(volume)
    ptuple = tuple(sorted(params.items()))
    if multilabel:
        res = _multilabel(
            digest, schema_key, tuple(selection), int(min_component_voxels), method, int(iterations), ptuple, volume
        )
        return res["pairs"], res["notes"]
    meshes = surfaces(digest, schema_key, tuple(selection), volume)
    out = {}
    for name, mesh in meshes.items():
        key = (digest, schema_key, name, False)
        v = _smoothed_vertices(key, method, int(iterations), ptuple, mesh, volume)
        out[name] = (
            mesh,
            mesh.with_vertices(v, smoothing={"method": method, "iterations": int(iterations), **dict(ptuple)}),
        )
    return out, []


# --------------------------------------------------------------------------- display
@st.cache_resource(max_entries=24, ttl=TTL_S, show_spinner=False)
def display_mesh(mesh_key: tuple, max_faces: int, _mesh):
    """Display decimation of a mesh (:func:`meshsmooth.viz.decimate_for_display`), once per mesh."""
    from meshsmooth.viz import decimate_for_display

    return decimate_for_display(_mesh.vertices, _mesh.faces, max_faces=int(max_faces))


def mesh_key(
    volume, schema_key: str, name: str, multilabel: bool, selection: tuple, min_component_voxels: int = 0
) -> tuple:
    """Cache key of the unsmoothed mesh ``name`` (its display decimation is shared by every smoothing).

    A conforming surface depends on the whole selection and on the components dropped."""
    if not multilabel:
        return (volume_digest(volume), schema_key, name, False, ())
    return (volume_digest(volume), schema_key, name, True, tuple(selection), int(min_component_voxels))


@st.cache_resource(max_entries=24, ttl=TTL_S, show_spinner=False)
def vertex_scalars(mesh_key: tuple, mode: str, settings: tuple, _original, _smoothed) -> np.ndarray:
    """Per-vertex values of the full smoothed mesh for colour mode ``mode``.

    ``mean_curvature`` (1/mm), ``aspect_ratio`` (mean over the triangles around
    each vertex) or ``displacement`` (mm from the unsmoothed vertex).
    """
    from meshsmooth import viz

    v, f = _smoothed.vertices, _smoothed.faces
    if mode == "displacement":
        return viz.vertex_displacement(_original.vertices, v)
    if mode == "aspect_ratio":
        from meshsmooth.metrics.quality import compute_aspect_ratio

        ar = compute_aspect_ratio(v, f)
        return viz.vertex_face_average(np.minimum(ar, 50.0), f, len(v))
    if mode == "mean_curvature":
        from meshsmooth.metrics.curvature import compute_mean_curvature

        return np.asarray(compute_mean_curvature(v, f), dtype=np.float64)
    raise ValueError(f"unknown colour mode {mode!r}")


# --------------------------------------------------------------------------- metrics
@st.cache_data(max_entries=16, ttl=TTL_S, show_spinner=False)
def metrics(mesh_key: tuple, settings: tuple, _original, _smoothed) -> dict:
    """``{"before": measure(original), "after": measure(smoothed, reference=original)}``."""
    from meshsmooth.metrics.measurement import measure

    return {"before": measure(_original), "after": measure(_smoothed, reference=_original)}


@st.cache_data(max_entries=8, ttl=TTL_S, show_spinner=False)
def convergence(mesh_key: tuple, methods: tuple, max_iterations: int, step: int, _mesh) -> dict:
    """Volume change (%) and mean aspect ratio every ``step`` iterations, per method (default parameters).

    Each point continues from the previous one (``step`` more iterations), which
    equals smoothing from scratch for the stateless Laplacian and Taubin filters.
    """
    from meshsmooth.metrics.quality import compute_aspect_ratio, compute_signed_volume
    from meshsmooth.smoothing.methods import smooth

    v0 = _mesh.vertices
    vol0 = compute_signed_volume(v0, _mesh.faces)
    out = {}
    for method in methods:
        its, dv, ar = [0], [0.0], [float(np.mean(np.minimum(compute_aspect_ratio(v0, _mesh.faces), 50.0)))]
        op = _operator(mesh_key, _mesh)
        v = v0
        for it in range(step, max_iterations + 1, step):
            v = smooth(v, _mesh.faces, method=method, iterations=step, operator=op)
            its.append(it)
            dv.append(100.0 * (compute_signed_volume(v, _mesh.faces) - vol0) / vol0)
            ar.append(float(np.mean(np.minimum(compute_aspect_ratio(v, _mesh.faces), 50.0))))
        out[method] = {"iterations": its, "volume_change_pct": dv, "aspect_ratio": ar}
    return out


# --------------------------------------------------------------------------- export
def mesh_bytes(mesh, fmt: str, frame: str) -> bytes:
    """The mesh file (``meshsmooth.io.mesh_writers``) in ``fmt`` and ``frame``."""
    from meshsmooth.io.mesh_writers import export

    return export(mesh, fmt, frame=frame)


def zip_bytes(case: str, meshes: dict, fmt: str, frame: str, record: dict) -> bytes:
    """A zip (in memory) of one file per mesh, named ``<case>_<label>.<fmt>``, plus ``metrics.json``."""
    from meshsmooth.core.naming import output_filename

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        files = {}
        for name, mesh in meshes.items():
            fname = output_filename(case, name, fmt)
            zf.writestr(fname, mesh_bytes(mesh, fmt, frame))
            files[name] = fname
        zf.writestr(
            "metrics.json", json.dumps({**record, "files": files, "frame": frame}, indent=2, default=_json_default)
        )
    return buf.getvalue()


def _json_default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


# --------------------------------------------------------------------------- 3D figure
def view_figure(
    volume,
    schema_key: str,
    pairs: dict,
    *,
    selection: tuple,
    multilabel: bool,
    color_mode: str = "label",
    show_before: bool = False,
    lighting: dict | None = None,
    light_position: dict | None = None,
    max_faces: int = 60_000,
    settings: tuple = (),
    height: int = 560,
    min_component_voxels: int = 0,
) -> tuple:
    """The 3D figure of the current meshes: ``(figure, revision, notes)``.

    Each mesh is decimated once for display (cached per mesh); smoothed positions
    and colours are sampled at the same display vertices. ``notes`` says which
    meshes are shown decimated. ``revision`` identifies the figure's content.
    """
    import hashlib

    from meshsmooth import viz
    from meshsmooth.core.labels import SCHEMAS

    sch = SCHEMAS[schema_key]
    title, scale = viz.COLOR_MODES[color_mode]
    after_traces, before_traces, notes = [], [], []
    values = {}
    if color_mode != "label":
        for name, (orig, smoothed) in pairs.items():
            key = mesh_key(volume, schema_key, name, multilabel, selection, min_component_voxels)
            values[name] = vertex_scalars(key, color_mode, settings, orig, smoothed)
            if show_before:
                values[name + "\0before"] = vertex_scalars(key, color_mode, ("before",), orig, orig)
        allv = np.concatenate([v[np.isfinite(v)] for v in values.values()] or [np.zeros(1)])
        if color_mode == "mean_curvature":
            m = float(np.percentile(np.abs(allv), 98)) or 1.0
            cmin, cmax = -m, m
        else:
            cmin, cmax = float(np.percentile(allv, 1)), float(np.percentile(allv, 99))
            if cmax <= cmin:
                cmax = cmin + 1e-6
    for idx, (name, (orig, smoothed)) in enumerate(pairs.items()):
        key = mesh_key(volume, schema_key, name, multilabel, selection, min_component_voxels)
        disp = display_mesh(key, int(max_faces), orig)
        if disp.decimated:
            notes.append(f"{name}: {disp.n_faces:,} of {disp.n_full_faces:,} triangles shown")
        color, opacity = viz.label_style(name, idx)
        color = sch.colors.get(name, color)
        for which, mesh, bucket in (("after", smoothed, after_traces), ("before", orig, before_traces)):
            if which == "before" and not show_before:
                continue
            common = dict(name=name, opacity=opacity, lighting=lighting, light_position=light_position)
            pos = viz.display_positions(disp, mesh.vertices)
            if color_mode == "label":
                tr = viz.build_mesh_trace(pos, disp.faces, color=color, **common)
            else:
                vals = values[name if which == "after" else name + "\0before"]
                tr = viz.build_mesh_trace(
                    pos,
                    disp.faces,
                    intensity=viz.display_values(disp, vals),
                    colorscale=scale,
                    cmin=cmin,
                    cmax=cmax,
                    colorbar_title=title,
                    showscale=(idx == 0 and which == "after"),
                    **common,
                )
            bucket.append(tr)
    revision = hashlib.sha1(
        repr(
            (
                volume_digest(volume),
                schema_key,
                tuple(selection),
                multilabel,
                color_mode,
                show_before,
                sorted((lighting or {}).items()),
                sorted((light_position or {}).items()),
                int(max_faces),
                settings,
            )
        ).encode()
    ).hexdigest()[:16]
    panels = [before_traces, after_traces] if show_before else [after_traces]
    before_title = "Before (voxel-boundary surface)" if multilabel else "Before (marching cubes)"
    titles = [before_title, "After smoothing"] if show_before else None
    # uirevision: constant for one case and selection, so the camera survives parameter changes.
    uirev = hashlib.sha1(repr((volume_digest(volume), tuple(selection), show_before)).encode()).hexdigest()[:12]
    fig = viz.build_mesh_figure(panels, titles=titles, height=height, uirevision=uirev, meta=revision)
    return fig, revision, notes


def show_figure(fig, revision: str, *, key: str, renderer: str = "in-place", height: int = 560) -> None:
    """Draw ``fig``: in the in-place chart (keeps the camera) or, as a reference, ``st.plotly_chart``."""
    if renderer == "st.plotly_chart":
        st.plotly_chart(fig, key=key + "_plain", config={"displaylogo": False})
        return
    from app_components.plotly_view import plotly_view

    plotly_view(fig, key=key, revision=revision, height=height, link_cameras=True)


def quick_summary(pairs: dict) -> dict:
    """Columns of a small table: size, volume before / after and against the voxel count (mm^3, %)."""
    from meshsmooth.metrics.quality import compute_signed_volume

    cols = {
        "mesh": [],
        "vertices": [],
        "triangles": [],
        "voxels (mm³)": [],
        "before (mm³)": [],
        "after (mm³)": [],
        "after vs voxels": [],
    }
    for name, (orig, smoothed) in pairs.items():
        truth = orig.meta.get("voxel_truth_mm3")
        before = compute_signed_volume(orig.vertices, orig.faces)
        after = compute_signed_volume(smoothed.vertices, smoothed.faces)
        cols["mesh"].append(name)
        cols["vertices"].append(orig.n_vertices)
        cols["triangles"].append(orig.n_faces)
        cols["voxels (mm³)"].append(round(float(truth), 1) if truth else None)
        cols["before (mm³)"].append(round(before, 1))
        cols["after (mm³)"].append(round(after, 1))
        cols["after vs voxels"].append(
            format_value(100.0 * (after - truth) / truth, "{:+.2f}") + " %" if truth else None
        )
    return cols


def current_pairs(state) -> tuple:
    """The meshes for the settings in session ``state``: ``(volume, schema_key, selection, pairs, notes, settings)``.

    Raises
    ------
    MeshsmoothError
        Loading, meshing or smoothing failed (the page shows the message).
    """
    import app_state as S
    from meshsmooth.core.errors import InputFileError

    volume, error = load_current(state)
    if error:
        raise InputFileError(error)
    schema_key = detect(volume, state[S.SCHEMA_OVERRIDE]).schema.key
    options = selection_options(volume_digest(volume), schema_key, volume)
    selection = tuple(n for n in (state.get(S.SELECTION) or []) if n in options) or tuple(
        default_selection(options, volume)
    )
    specs = method_specs()
    method = state[S.METHOD] if state[S.METHOD] in specs else "taubin"
    params = {}
    for spec in specs[method]:
        value = state.get(S.param_key(method, spec.name), spec.default)
        if value is not None:
            params[spec.name] = value
    iterations = int(state[S.ITERATIONS])
    ensure_multilabel_default(state, volume)
    multilabel = use_multilabel(state[S.MULTILABEL], method, selection, options)
    min_voxels = min_component_voxels(state, multilabel)
    params.update(multilabel_params(state, multilabel))
    pairs, notes = smoothed_pairs(
        volume,
        schema_key,
        selection,
        method,
        iterations,
        params,
        multilabel=multilabel,
        min_component_voxels=min_voxels,
    )
    settings = (method, iterations, tuple(sorted(params.items())), multilabel, min_voxels)
    return volume, schema_key, selection, pairs, notes, settings


def metrics_table(all_metrics: dict) -> dict:
    """Columns of the before / after table: one row per mesh and stage, scalar metrics only.

    Nested dicts are flattened with ``.`` (``aspect_ratio.mean``); lists and arrays
    (histograms) are left out.
    """
    rows = []
    for name, m in all_metrics.items():
        for stage in ("before", "after"):
            flat = {"mesh": name, "stage": stage}
            flat.update(_flatten(m.get(stage, {})))
            rows.append(flat)
    columns = []
    for r in rows:
        for k in r:
            if k not in columns:
                columns.append(k)
    return {c: [r.get(c) for r in rows] for c in columns}


#: Rows of the Metrics page's key table: (flattened metric key, label with unit, number format).
KEY_METRICS = (
    ("n_vertices", "vertices", "{:,.0f}"),
    ("n_faces", "triangles", "{:,.0f}"),
    ("volume_mm3", "volume (mm³)", "{:,.1f}"),
    ("voxel_truth_mm3", "voxel volume (mm³)", "{:,.1f}"),
    ("volume_error_pct", "volume vs voxels (%)", "{:+.3f}"),
    ("area_mm2", "area (mm²)", "{:,.1f}"),
    ("aspect_ratio_mean", "aspect ratio, mean", "{:.3f}"),
    ("aspect_ratio_p95", "aspect ratio, p95", "{:.3f}"),
    ("min_angle_min", "min angle (°)", "{:.1f}"),
    ("min_angle_p5", "min angle, p5 (°)", "{:.1f}"),
    ("mean_curvature_std_area", "mean curvature σ (1/mm)", "{:.3f}"),
    ("hausdorff_mm", "Hausdorff (mm)", "{:.3f}"),
    ("hd95_mm", "HD95 (mm)", "{:.3f}"),
    ("mean_deviation_mm", "mean deviation (mm)", "{:.3f}"),
    ("watertight", "watertight", None),
)
#: Separates the before and after values in a cell of the key table.
ARROW = " → "


def format_value(value, fmt) -> str:
    """A metric value as table text: ``fmt`` (a ``str.format`` pattern; None: ``str``),
    "–" for a missing value, yes/no for a flag, never a negative zero."""
    if value is None:
        return "–"
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if fmt is None:
        return str(value)
    text = fmt.format(value)
    # -1e-10 rounded must not read as a negative error ("-0.000").
    if text.startswith("-") and float(text.replace(",", "")) == 0.0:
        text = ("+" if "+" in fmt else "") + text[1:]
    return text


def key_metrics_table(all_metrics: dict) -> dict:
    """Columns of the key metrics table: one row per metric of :data:`KEY_METRICS`, one column per mesh.

    Each cell reads ``before → after`` (formatted text, units in the row label),
    so several meshes fit the page without scrolling sideways; metrics measured
    against the unsmoothed surface (Hausdorff, HD95, mean deviation) have only
    the after value.
    """
    cols = {"metric": [label for _, label, _ in KEY_METRICS]}
    for name, m in all_metrics.items():
        before, after = _flatten(m.get("before", {})), _flatten(m.get("after", {}))
        cells = []
        for key, _, fmt in KEY_METRICS:
            b, a = before.get(key), after.get(key)
            cells.append(format_value(a, fmt) if b is None else format_value(b, fmt) + ARROW + format_value(a, fmt))
        cols[name] = cells
    return cols


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        elif isinstance(v, (bool, np.bool_)):
            out[key] = bool(v)
        elif isinstance(v, (int, float, np.integer, np.floating)):
            out[key] = float(v) if isinstance(v, (float, np.floating)) else int(v)
        elif isinstance(v, str):
            out[key] = v
    return out


@st.cache_resource(max_entries=16, ttl=TTL_S, show_spinner=False)
def distributions(mesh_key: tuple, settings: tuple, _original, _smoothed) -> dict:
    """Per-face aspect ratio and per-vertex mean curvature (1/mm), before and after."""
    from meshsmooth.metrics.curvature import compute_mean_curvature
    from meshsmooth.metrics.quality import compute_aspect_ratio

    out = {}
    for stage, mesh in (("before", _original), ("after", _smoothed)):
        out[stage] = {
            "aspect_ratio": compute_aspect_ratio(mesh.vertices, mesh.faces),
            "mean_curvature": compute_mean_curvature(mesh.vertices, mesh.faces),
        }
    return out
