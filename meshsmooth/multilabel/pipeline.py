"""Multi-label meshing: extract, smooth, volume-correct, split by label/region.

:func:`multilabel_pipeline` is the entry point for the CLI's ``--multilabel``
and the pipeline: it returns, per label and composite region, the unsmoothed
voxel-boundary mesh and the smoothed one, both cut from the same conforming
surface. It is two stages, also public, so that an interactive caller (the app)
extracts once and smooths many times:

1. :func:`extract_multilabel_regions` (depends on the volume, the selection and
   ``min_component_voxels`` only): the conforming surface and the unsmoothed
   mesh of every label and region;
2. :func:`smooth_multilabel_regions` (depends on the smoothing parameters):
   smooths that surface and cuts the smoothed mesh of every label and region.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from meshsmooth.core.errors import ParameterError
from meshsmooth.core.labels import detect_schema, resolve_selection
from meshsmooth.core.mesh import Mesh
from meshsmooth.core.volume import LabelVolume, require_label_volume
from meshsmooth.multilabel.smooth import smooth_multilabel
from meshsmooth.multilabel.surface import MultiLabelSurface, extract_multilabel_surface

__all__ = [
    "MultiLabelRegions",
    "REGION_PRIORITY",
    "extract_multilabel_regions",
    "multilabel_pipeline",
    "multilabel_surfaces",
    "smooth_multilabel_regions",
    "smoothing_regions",
]


def multilabel_surfaces(
    volume: LabelVolume,
    labels=None,
    *,
    iterations: int = 15,
    lam: float = 0.5,
    mu: float = -0.53,
    w_cross: float = 0.3,
    min_component_voxels: int = 0,
    relax_iterations: int = 4,
    flip_edges: bool = True,
    passes: int = 3,
    placement: str = "corners",
    regions=None,
    fair_passes: int = 3,
    hold_voxels: float = 0.5,
) -> tuple:
    """Extract and smooth the conforming surface of ``labels``.

    ``regions``: composite regions to keep smooth where their labels meet, first
    smoothest (see :func:`meshsmooth.multilabel.smooth.smooth_multilabel`; the
    pipeline passes :func:`smoothing_regions` of the schema); default none.

    Returns
    -------
    original : MultiLabelSurface
        The voxel-boundary surface.
    smoothed : MultiLabelSurface
        Smoothed vertices (every component at its voxel volume); with
        ``flip_edges`` its faces are Delaunay-flipped within interfaces.
    """
    original = extract_multilabel_surface(volume, labels, min_component_voxels=min_component_voxels)
    smoothed = smooth_multilabel(
        original,
        iterations=iterations,
        lam=lam,
        mu=mu,
        w_cross=w_cross,
        relax_iterations=relax_iterations,
        flip_edges=flip_edges,
        passes=passes,
        placement=placement,
        regions=regions,
        fair_passes=fair_passes,
        hold_voxels=hold_voxels,
    )
    return original, smoothed


_TAUBIN_METHODS = ("taubin", "label_aware_taubin")
_PARAMS = (
    "lam",
    "mu",
    "w_cross",
    "relax_iterations",
    "flip_edges",
    "passes",
    "placement",
    "region_aware",
    "fair_passes",
    "hold_voxels",
)

#: The order in which a schema's composite regions are kept smooth where their
#: labels meet (see :func:`meshsmooth.multilabel.regions.region_sheets`): the tumour
#: core first. On the BraTS 2015 cases (``benchmarks/bench_multilabel.py``, without the
#: curvature fairing: ``fair_passes=0``) it takes the tumour core's curvature sigma
#: 0.461 / 0.603 -> 0.394 / 0.527, the whole tumour's
#: stays within 1 %, the enhancing label's 0.485 / 0.634 -> 0.482 / 0.667. With the curve
#: rule alone, the whole tumour first gave the whole tumour 0.385 (from 0.401) on pat0001
#: and left the core at 0.470. Regions not named here follow in the schema's order.
REGION_PRIORITY = ("tumor_core", "whole_tumor", "enhancing_tumor")


def smoothing_regions(schema, labels, *, names: bool = False) -> tuple:
    """The composite regions of ``schema`` that conforming-surface smoothing keeps
    smooth, as label tuples restricted to ``labels`` (those on the surface), in the
    order of :data:`REGION_PRIORITY` (regions left with no label, and repeats, are
    dropped). ``()`` for a schema without regions (generic labels). ``names``: also
    return the region names, ``(regions, names)``."""
    labels = {int(v) for v in labels}
    order = [n for n in REGION_PRIORITY if n in schema.regions]
    order += [n for n in schema.regions if n not in order]
    out, kept = [], []
    for name in order:
        vals = tuple(sorted(labels.intersection(int(v) for v in schema.regions[name])))
        if vals and vals not in out:
            out.append(vals)
            kept.append(name)
    return (tuple(out), tuple(kept)) if names else tuple(out)


@dataclass(frozen=True)
class MultiLabelRegions:
    """The conforming surface of a selection and its unsmoothed label / region meshes.

    What :func:`extract_multilabel_regions` returns and
    :func:`smooth_multilabel_regions` smooths. Treat it as read-only: it is
    meant to be cached and shared.

    Parameters
    ----------
    surface : MultiLabelSurface
        The voxel-boundary conforming surface of the union of the selected labels
        (world mm, RAS).
    selection : dict
        ``{name: [label values]}``, every name asked for, in order.
    originals : dict
        ``{name: Mesh}``: the unsmoothed, closed, outward mesh of each name that has
        voxels left on ``surface`` (``meta['multilabel']`` is True).
    min_component_voxels : int
        What the surface was extracted with.
    notes : tuple of str
        What a user should know about the extraction (dropped components, names
        left without voxels).
    regions : tuple of label tuples
        The schema's composite regions that smoothing keeps smooth where their
        labels meet (:func:`smoothing_regions`), first kept smoothest; ``()``
        without a schema's regions.
    region_names : tuple of str
        Their names, for the notes.
    """

    surface: MultiLabelSurface
    selection: dict
    originals: dict
    min_component_voxels: int = 0
    notes: tuple = field(default=())
    regions: tuple = field(default=())
    region_names: tuple = field(default=())


def _check_method(method: str, params: dict | None) -> dict:
    if method not in _TAUBIN_METHODS:
        raise ParameterError(f"multi-label smoothing supports methods {list(_TAUBIN_METHODS)}, got {method!r}")
    params = dict(params or {})
    unknown = sorted(set(params) - set(_PARAMS))
    if unknown:
        raise ParameterError(f"unknown multi-label smoothing parameters {unknown}; expected any of {list(_PARAMS)}")
    return params


def extract_multilabel_regions(
    volume: LabelVolume, selection=None, *, min_component_voxels: int = 0, schema=None
) -> MultiLabelRegions:
    """Stage 1: the conforming surface of ``selection`` and each name's unsmoothed mesh.

    Independent of every smoothing parameter: compute it once per volume and
    selection, then call :func:`smooth_multilabel_regions` for each parameter set.

    Parameters
    ----------
    volume : LabelVolume
    selection : dict, sequence or None, optional
        As in :func:`multilabel_pipeline`.
    min_component_voxels : int, default: 0
        See :func:`meshsmooth.multilabel.surface.extract_multilabel_surface`.
    schema : meshsmooth.core.labels.Schema, optional
        Names the default selection and the composite regions smoothing keeps
        smooth; default :func:`meshsmooth.core.labels.detect_schema`.

    Returns
    -------
    MultiLabelRegions
        Its ``notes`` say which components were dropped and which names have no
        voxels left.
    """
    schema = schema or detect_schema(volume).schema
    if not isinstance(selection, dict):
        selection = resolve_selection(volume, selection, schema=schema)
    selection = {name: [int(v) for v in vals] for name, vals in selection.items()}
    values = sorted({v for vals in selection.values() for v in vals})
    surface = extract_multilabel_surface(volume, values, min_component_voxels=min_component_voxels)
    meshed = surface.labels
    originals = {}
    for name, vals in selection.items():
        vals = [v for v in vals if v in meshed]
        if vals:
            a = surface.region_mesh(vals, name=name)
            originals[name] = Mesh(a.vertices, a.faces, name=name, meta={**a.meta, "multilabel": True})
    notes = []
    dropped = surface.meta.get("dropped_components", [])
    if dropped:
        vox = sum(d["voxels"] for d in dropped)
        notes.append(
            f"multi-label: dropped {len(dropped)} components under {min_component_voxels} "
            f"voxels ({vox} voxels relabelled to their surrounding label)"
        )
    gone = [name for name in selection if name not in originals]
    if gone:
        notes.append(f"multi-label: {gone} have no voxels left after dropping small components")
    regions, region_names = smoothing_regions(schema, meshed, names=True)
    return MultiLabelRegions(
        surface=surface,
        selection=selection,
        originals=originals,
        min_component_voxels=int(min_component_voxels),
        notes=tuple(notes),
        regions=regions,
        region_names=region_names,
    )


def smooth_multilabel_regions(
    regions: MultiLabelRegions, *, method: str = "taubin", iterations: int = 15, params: dict | None = None
) -> tuple:
    """Stage 2: smooth the conforming surface of ``regions`` and cut each name from it.

    Parameters
    ----------
    regions : MultiLabelRegions
        From :func:`extract_multilabel_regions`; not modified.
    method, iterations, params
        As in :func:`multilabel_pipeline`.

    Returns
    -------
    pairs : dict
        ``{name: (original Mesh, smoothed Mesh)}``; the original meshes are the
        (shared) objects of ``regions.originals``.
    notes : list of str
        ``regions.notes`` and the volume-correction residual.

    Raises
    ------
    ParameterError
        Unknown method or parameter, or a parameter out of range.
    """
    params = _check_method(method, params)
    original = regions.surface
    region_aware = params.get("region_aware", True)
    if not isinstance(region_aware, (bool, np.bool_)):
        raise ParameterError(f"region_aware must be true or false, got {region_aware!r}")
    smoothed = smooth_multilabel(
        original,
        iterations=iterations,
        lam=params.get("lam", 0.5),
        mu=params.get("mu", -0.53),
        w_cross=params.get("w_cross", 0.3),
        relax_iterations=params.get("relax_iterations", 4),
        flip_edges=params.get("flip_edges", True),
        passes=params.get("passes", 3),
        placement=params.get("placement", "corners"),
        regions=regions.regions if region_aware else None,
        fair_passes=params.get("fair_passes", 3),
        hold_voxels=params.get("hold_voxels", 0.5),
    )
    extra = {
        "smoothing": smoothed.meta.get("smoothing", {}),
        "dropped_components": original.meta.get("dropped_components", []),
        "multilabel": True,
    }
    meshed = original.labels
    pairs = {}
    for name, orig in regions.originals.items():
        b = smoothed.region_mesh([v for v in regions.selection[name] if v in meshed], name=name)
        pairs[name] = (orig, Mesh(b.vertices, b.faces, name=name, meta={**b.meta, **extra}))
    notes = list(regions.notes) + _smoothing_notes(smoothed.meta.get("smoothing", {}))
    if region_aware and regions.regions:
        listed = ", ".join(
            f"{name} ({', '.join(map(str, vals))})" for name, vals in zip(regions.region_names, regions.regions)
        )
        notes.append(
            f"multi-label: composite regions kept smooth where their labels meet, the first smoothest: {listed}"
        )
    return pairs, notes


#: Largest relative volume residual still reported as "held at the voxel volume".
_HELD_RESIDUAL = 1e-6


def _smoothing_notes(info: dict) -> list:
    """One line each on the volume correction and on any crossing repair of a
    :func:`smooth_multilabel` run (``meta['smoothing']``), for the run's notes."""
    notes = []
    vc = info.get("volume_correction")
    if vc:
        if vc["max_rel_residual"] <= _HELD_RESIDUAL:
            notes.append(
                f"multi-label: {vc['components']} components held at their voxel volume "
                f"(largest relative residual {vc['max_rel_residual']:.1e})"
            )
            if vc.get("specks"):
                notes.append(
                    f"multi-label: {vc['specks']} of these components have fewer than "
                    f"{vc['speck_voxels']} voxels; held at their volume they show as small bumps "
                    f"or pits. Dropping components under {vc['speck_voxels']} voxels ('Drop "
                    f"components under' in the app, --min-component-voxels in the CLI) relabels "
                    f"them to their surroundings"
                )
        else:
            notes.append(
                f"multi-label: the volume correction did not converge: largest relative residual "
                f"{vc['max_rel_residual']:.1e} over {vc['components']} components (see the volume "
                f"error per label)"
            )
    fix = vc or info.get("crossing_repair") or {}
    if "flips_frozen" in info:
        notes.append(
            f"multi-label: edge flips left {info['flips_frozen']['crossings_with_flips']} crossing "
            f"face pairs next to labels that touch at an edge or a corner; smoothed again with no "
            f"flips or relaxation near them ({info['flips_frozen']['frozen_vertices']} vertices)"
        )
    if "flips_dropped" in info:
        mend = (
            f"; {vc['sliver_flips']} edges of near-flat triangles flipped where that made no crossing"
            if (vc or {}).get("sliver_flips")
            else ""
        )
        notes.append(
            f"multi-label: edge flips left {info['flips_dropped']['crossings_with_flips']} crossing "
            f"face pairs next to labels that touch at an edge or a corner; smoothed again without "
            f"flips (the extracted triangles){mend}"
        )
    if fix.get("new_crossings"):
        notes.append(
            f"multi-label: {fix['new_crossings']} crossing face pairs are left where labels touch "
            f"at an edge or a corner"
        )
    return notes


def multilabel_pipeline(
    volume: LabelVolume,
    selection=None,
    *,
    method: str = "taubin",
    iterations: int = 15,
    params: dict | None = None,
    min_component_voxels: int = 0,
    schema=None,
) -> tuple:
    """Per label and region, the voxel-boundary mesh and the smoothed mesh.

    :func:`extract_multilabel_regions` then :func:`smooth_multilabel_regions`.

    Parameters
    ----------
    volume : LabelVolume
    selection : dict, sequence or None, optional
        ``{name: [label values]}`` (as :func:`meshsmooth.core.labels.resolve_selection`
        returns), or anything that function accepts; default every label present and
        every composite region of the schema. The union of the selected labels is
        meshed as one conforming surface (other labels become background); each
        name is cut from it (faces between two labels of a region are dropped).
    method : {"taubin", "label_aware_taubin"}, default: "taubin"
        The multi-label smoother is junction-aware Taubin; both names select it.
    iterations : int, default: 15
    params : dict, optional
        ``lam`` (0.5), ``mu`` (-0.53), ``w_cross`` (0.3), ``relax_iterations`` (4),
        ``flip_edges`` (True), ``passes`` (3), ``placement`` ("corners" or
        "surface_nets"), ``region_aware`` (True: keep the schema's composite regions
        smooth where their labels meet, :func:`smoothing_regions`), ``fair_passes``
        (3: curvature fairing after the Taubin steps), ``hold_voxels`` (0.5: every
        vertex kept within that many voxels of its start during the Taubin steps, 0
        turns it off); see
        :func:`meshsmooth.multilabel.smooth.smooth_multilabel`. ``iterations`` Taubin
        iterations are run in total, spread over the passes.
    min_component_voxels : int, default: 0
        See :func:`meshsmooth.multilabel.surface.extract_multilabel_surface`.
    schema : meshsmooth.core.labels.Schema, optional
        Names labels and default regions; default :func:`meshsmooth.core.labels.detect_schema`.

    Returns
    -------
    pairs : dict
        ``{name: (original Mesh, smoothed Mesh)}`` in selection order. Each mesh is
        closed and outward, world mm (RAS); ``meta`` holds ``labels``,
        ``voxel_count``, ``voxel_volume_mm3``; the smoothed one also ``smoothing``
        (parameters, vertex classes, volume residual) and ``dropped_components``.
    notes : list of str
        What a user should know (dropped components, volume residual).

    Raises
    ------
    ParameterError
        Unknown method or parameter.
    """
    volume = require_label_volume(volume)
    # Checked before extracting, so a wrong name costs nothing.
    params = _check_method(method, params)
    regions = extract_multilabel_regions(volume, selection, min_component_voxels=min_component_voxels, schema=schema)
    return smooth_multilabel_regions(regions, method=method, iterations=iterations, params=params)
