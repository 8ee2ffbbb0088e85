"""Smoothing from the pages' settings: methods and their parameters, surfaces, smoothed pairs.

Separate surfaces are smoothed one by one (:func:`app_services.cache.smoothed_vertices`);
conforming multi-label surfaces in two cached stages (extraction, then smoothing), so a
parameter change smooths again without extracting again.
"""

from __future__ import annotations

import app_state as S
import meshsmooth as ms
from app_services import cache
from app_services.inputs import default_selection, detect, load_current, volume_digest
from meshsmooth.multilabel import MULTILABEL_METHODS

__all__ = [
    "method_specs",
    "method_help",
    "multilabel_available",
    "multilabel_methods",
    "ensure_multilabel_default",
    "use_multilabel",
    "min_component_voxels",
    "multilabel_params",
    "prepare_surfaces",
    "smoothed_pairs",
    "mesh_key",
    "current_pairs",
]


def method_specs() -> dict:
    """``{method: [ParamSpec, ...]}`` of every smoother, iterations left out (it has its own slider)."""
    return {name: [p for p in spec.params if p.name != "iterations"] for name, spec in ms.SMOOTHING_METHODS.items()}


def method_help(method: str) -> str:
    """One-line description of a smoother and its reference."""
    spec = ms.SMOOTHING_METHODS[method]
    return f"{spec.help} ({spec.reference})" if spec.reference else spec.help


def multilabel_available() -> bool:
    """Whether conforming multi-label surfaces can be made (some smoother supports them)."""
    return bool(MULTILABEL_METHODS)


def multilabel_methods() -> tuple:
    """Smoothers the conforming multi-label surface supports (junction-aware Taubin)."""
    return tuple(MULTILABEL_METHODS)


def ensure_multilabel_default(state, volume) -> None:
    """Conforming surfaces are the default for a map with several labels (when available)."""
    if S.MULTILABEL not in state:
        state[S.MULTILABEL] = multilabel_available() and len(volume.present_labels) > 1


def use_multilabel(requested: bool, method: str, selection: tuple, options: dict) -> bool:
    """Whether the conforming multi-label surface is used: asked for, available, supported, > 1 label."""
    labels = {v for name in selection for v in options.get(name, [])}
    return bool(requested) and multilabel_available() and method in multilabel_methods() and len(labels) > 1


def min_component_voxels(state, multilabel: bool) -> int:
    """The Smooth page's "drop components under N voxels" (conforming surfaces only; 0 keeps all)."""
    return max(int(state.get(S.MIN_COMPONENT_VOXELS) or 0), 0) if multilabel else 0


def multilabel_params(state, multilabel: bool) -> dict:
    """The Smooth page's conforming-surface options as smoothing parameters
    (``region_aware``, ``fair_passes``, ``hold_voxels``; see
    :func:`meshsmooth.multilabel.smooth_multilabel_regions`); ``{}`` for
    separate surfaces, which have neither."""
    if not multilabel:
        return {}
    return {
        "region_aware": bool(state.get(S.REGION_AWARE, True)),
        "fair_passes": max(int(state.get(S.FAIR_PASSES) or 0), 0),
        "hold_voxels": float(state.get(S.HOLD_VOXELS, 0.5)),
    }


def prepare_surfaces(
    volume, schema_key: str, selection: tuple, *, multilabel: bool, min_component_voxels: int = 0
) -> None:
    """Extract (or find cached) the unsmoothed surfaces :func:`smoothed_pairs` will smooth.

    The slow first step of a new file or selection, separate so a page can show
    progress for it alone; a parameter change finds it cached.
    """
    digest = volume_digest(volume)
    if multilabel:
        cache.multilabel_regions(digest, schema_key, tuple(selection), int(min_component_voxels), volume)
    else:
        cache.surfaces(digest, schema_key, tuple(selection), volume)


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
    shared interfaces move together (:mod:`meshsmooth.multilabel`), without the
    label components under ``min_component_voxels`` voxels (0: keep all; the
    notes say what was dropped).
    """
    digest = volume_digest(volume)
    ptuple = tuple(sorted(params.items()))
    if multilabel:
        res = cache.multilabel_smoothed(
            digest, schema_key, tuple(selection), int(min_component_voxels), method, int(iterations), ptuple, volume
        )
        return res["pairs"], res["notes"]
    meshes = cache.surfaces(digest, schema_key, tuple(selection), volume)
    out = {}
    for name, mesh in meshes.items():
        key = (digest, schema_key, name, False)
        v = cache.smoothed_vertices(key, method, int(iterations), ptuple, mesh, volume)
        out[name] = (
            mesh,
            mesh.with_vertices(v, smoothing={"method": method, "iterations": int(iterations), **dict(ptuple)}),
        )
    return out, []


def mesh_key(
    volume, schema_key: str, name: str, multilabel: bool, selection: tuple, min_component_voxels: int = 0
) -> tuple:
    """Cache key of the unsmoothed mesh ``name`` (its display decimation is shared by every smoothing).

    A conforming surface depends on the whole selection and on the components dropped."""
    if not multilabel:
        return (volume_digest(volume), schema_key, name, False, ())
    return (volume_digest(volume), schema_key, name, True, tuple(selection), int(min_component_voxels))


def current_pairs(state) -> tuple:
    """The meshes for the settings in session ``state``: ``(volume, schema_key, selection, pairs, notes, settings)``.

    Raises
    ------
    meshsmooth.MeshsmoothError
        Loading, meshing or smoothing failed (the page shows the message).
    """
    volume, error = load_current(state)
    if error:
        raise ms.InputFileError(error)
    schema_key = detect(volume, state[S.SCHEMA_OVERRIDE]).schema.key
    options = cache.selection_options(volume_digest(volume), schema_key, volume)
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
