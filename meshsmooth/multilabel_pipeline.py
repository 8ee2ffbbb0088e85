"""Multi-label meshing in one call: extract, smooth, volume-correct, split by label/region.

This is the entry point for the CLI's ``--multilabel`` and the pipeline: it
returns, per label and composite region, the unsmoothed voxel-boundary mesh and
the smoothed one, both cut from the same conforming surface.
"""

from __future__ import annotations

from .errors import ParameterError
from .mesh import Mesh
from .multilabel import MultiLabelSurface, extract_multilabel_surface
from .multilabel_smooth import smooth_multilabel
from .volume import LabelVolume

__all__ = ["multilabel_pipeline", "multilabel_surfaces"]


def multilabel_surfaces(volume: LabelVolume, labels=None, *, iterations: int = 15, lam: float = 0.5,
                        mu: float = -0.53, w_cross: float = 0.3, min_component_voxels: int = 0,
                        relax_iterations: int = 4, flip_edges: bool = True, passes: int = 3,
                        placement: str = "corners") -> tuple:
    """Extract and smooth the conforming surface of ``labels``.

    Returns
    -------
    original : MultiLabelSurface
        The voxel-boundary surface.
    smoothed : MultiLabelSurface
        Smoothed vertices (every component at its voxel volume); with
        ``flip_edges`` its faces are Delaunay-flipped within interfaces.
    """
    original = extract_multilabel_surface(volume, labels, min_component_voxels=min_component_voxels)
    smoothed = smooth_multilabel(original, iterations=iterations, lam=lam, mu=mu, w_cross=w_cross,
                                 relax_iterations=relax_iterations, flip_edges=flip_edges,
                                 passes=passes, placement=placement)
    return original, smoothed


_TAUBIN_METHODS = ("taubin", "label_aware_taubin")
_PARAMS = ("lam", "mu", "w_cross", "relax_iterations", "flip_edges", "passes", "placement")


def multilabel_pipeline(volume: LabelVolume, selection=None, *, method: str = "taubin",
                        iterations: int = 15, params: dict | None = None,
                        min_component_voxels: int = 0, schema=None) -> tuple:
    """Per label and region, the voxel-boundary mesh and the smoothed mesh.

    Parameters
    ----------
    volume : LabelVolume
    selection : dict, sequence or None, optional
        ``{name: [label values]}`` (as :func:`meshsmooth.labels.resolve_selection`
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
        "surface_nets"); see
        :func:`meshsmooth.multilabel_smooth.smooth_multilabel`. ``iterations`` Taubin
        iterations are run in total, spread over the passes.
    min_component_voxels : int, default: 0
        See :func:`meshsmooth.multilabel.extract_multilabel_surface`.
    schema : meshsmooth.labels.Schema, optional
        Names labels and default regions; default :func:`meshsmooth.labels.detect_schema`.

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
    from .labels import detect_schema, resolve_selection

    if method not in _TAUBIN_METHODS:
        raise ParameterError(
            f"multi-label smoothing supports methods {list(_TAUBIN_METHODS)}, got {method!r}"
        )
    params = dict(params or {})
    unknown = sorted(set(params) - set(_PARAMS))
    if unknown:
        raise ParameterError(
            f"unknown multi-label smoothing parameters {unknown}; expected any of {list(_PARAMS)}"
        )
    schema = schema or detect_schema(volume).schema
    if not isinstance(selection, dict):
        selection = resolve_selection(volume, selection, schema=schema)
    values = sorted({int(v) for vals in selection.values() for v in vals})
    original, smoothed = multilabel_surfaces(
        volume, values, iterations=iterations, min_component_voxels=min_component_voxels,
        lam=params.get("lam", 0.5), mu=params.get("mu", -0.53),
        w_cross=params.get("w_cross", 0.3), relax_iterations=params.get("relax_iterations", 4),
        flip_edges=params.get("flip_edges", True), passes=params.get("passes", 3),
        placement=params.get("placement", "corners"))
    meshed = original.labels
    pairs = {}
    for name, vals in selection.items():
        vals = [int(v) for v in vals if int(v) in meshed]
        if vals:
            pairs[name] = _pair(original, smoothed, vals, name)
    notes = []
    dropped = original.meta.get("dropped_components", [])
    if dropped:
        vox = sum(d["voxels"] for d in dropped)
        notes.append(f"multi-label: dropped {len(dropped)} components under {min_component_voxels} "
                     f"voxels ({vox} voxels relabelled to their surrounding label)")
    gone = [name for name in selection if name not in pairs]
    if gone:
        notes.append(f"multi-label: {gone} have no voxels left after dropping small components")
    vc = smoothed.meta.get("smoothing", {}).get("volume_correction")
    if vc:
        notes.append(f"multi-label: {vc['components']} components held at their voxel volume "
                     f"(largest relative residual {vc['max_rel_residual']:.1e})")
    return pairs, notes


def _pair(original: MultiLabelSurface, smoothed: MultiLabelSurface, vals, name) -> tuple:
    a = original.region_mesh(vals, name=name)
    b = smoothed.region_mesh(vals, name=name)
    extra = {"smoothing": smoothed.meta.get("smoothing", {}),
             "dropped_components": original.meta.get("dropped_components", []),
             "multilabel": True}
    return (Mesh(a.vertices, a.faces, name=name, meta={**a.meta, "multilabel": True}),
            Mesh(b.vertices, b.faces, name=name, meta={**b.meta, **extra}))
