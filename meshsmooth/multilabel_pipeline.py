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
                        relax_iterations: int = 10) -> tuple:
    """Extract and smooth the conforming surface of ``labels``.

    Returns
    -------
    original : MultiLabelSurface
        The voxel-boundary surface.
    smoothed : MultiLabelSurface
        Same faces, smoothed vertices (every component at its voxel volume).
    """
    original = extract_multilabel_surface(volume, labels, min_component_voxels=min_component_voxels)
    smoothed = smooth_multilabel(original, iterations=iterations, lam=lam, mu=mu, w_cross=w_cross,
                                 relax_iterations=relax_iterations)
    return original, smoothed


def multilabel_pipeline(volume: LabelVolume, labels=None, regions=None, *, iterations: int = 15,
                        lam: float = 0.5, mu: float = -0.53, w_cross: float = 0.3,
                        min_component_voxels: int = 0, relax_iterations: int = 10,
                        schema=None) -> dict:
    """Per label and region, the voxel-boundary mesh and the smoothed mesh.

    Parameters
    ----------
    volume : LabelVolume
    labels : sequence of int, optional
        Labels to mesh (others are background); default every label present.
    regions : dict or None, optional
        ``{name: [label values]}`` composite regions cut from the same surface (faces
        between two labels of the region are dropped). ``None``: the regions of the
        detected schema (whole tumour, tumour core, enhancing tumour for BraTS) whose
        labels are meshed; ``{}``: none.
    iterations, lam, mu, w_cross
        See :func:`meshsmooth.multilabel_smooth.smooth_multilabel`.
    min_component_voxels : int, default: 0
        See :func:`meshsmooth.multilabel.extract_multilabel_surface`.
    relax_iterations : int, default: 10
    schema : meshsmooth.labels.Schema, optional
        Names labels and default regions; default :func:`meshsmooth.labels.detect_schema`.

    Returns
    -------
    dict
        ``{name: (original Mesh, smoothed Mesh)}``, labels first (by value), then
        regions. Each mesh is closed and outward, world mm (RAS); ``meta`` holds
        ``labels``, ``voxel_count``, ``voxel_volume_mm3`` and, on the smoothed mesh,
        ``smoothing`` (parameters, vertex classes, volume residual) and
        ``dropped_components``.
    """
    from .labels import detect_schema

    schema = schema or detect_schema(volume).schema
    original, smoothed = multilabel_surfaces(
        volume, labels, iterations=iterations, lam=lam, mu=mu, w_cross=w_cross,
        min_component_voxels=min_component_voxels, relax_iterations=relax_iterations)
    meshed = original.labels
    out = {}
    for v in meshed:
        out[schema.label_name(v)] = _pair(original, smoothed, [v], schema.label_name(v))
    if regions is None:
        regions = {k: [v for v in vals if v in meshed] for k, vals in schema.regions.items()}
        if schema.key == "generic" and len(meshed) > 1:
            regions = {"foreground": list(meshed)}
        # A region equal to one label (enhancing tumour = enhancing) is still listed.
        regions = {k: v for k, v in regions.items() if v}
    for name, vals in regions.items():
        vals = [int(v) for v in vals]
        missing = [v for v in vals if v not in meshed]
        if missing:
            raise ParameterError(
                f"region {name!r} needs labels {missing} that are not meshed; meshed labels: {meshed}"
            )
        out[name] = _pair(original, smoothed, vals, name)
    return out


def _pair(original: MultiLabelSurface, smoothed: MultiLabelSurface, vals, name) -> tuple:
    a = original.region_mesh(vals, name=name)
    b = smoothed.region_mesh(vals, name=name)
    extra = {"smoothing": smoothed.meta.get("smoothing", {}),
             "dropped_components": original.meta.get("dropped_components", []),
             "multilabel": True}
    return (Mesh(a.vertices, a.faces, name=name, meta={**a.meta, "multilabel": True}),
            Mesh(b.vertices, b.faces, name=name, meta={**b.meta, **extra}))
