"""meshsmooth: smooth, volume-faithful, watertight surface meshes from NIfTI label maps.

Public API (everything else is an implementation detail):

- :func:`load_labels` reads a NIfTI label map (path or bytes) into a :class:`LabelVolume`.
- :func:`extract_surface` gives a closed, outward :class:`Mesh` in world mm (RAS).
- :func:`smooth` smooths vertices with any method of :data:`SMOOTHING_METHODS`.
- :func:`measure` computes the quality metrics of a mesh.
- :func:`export` writes OBJ / STL / PLY to a file or to bytes.
- :func:`run_pipeline` does all of it for every label and region, as the CLI and the app do.

Heavy modules (scipy, scikit-image, numba) load on first use, so ``import meshsmooth``
and ``meshsmooth --help`` stay fast.
"""

import logging
from importlib import import_module

from meshsmooth.core.errors import *  # noqa: F401,F403
from meshsmooth.core.errors import __all__ as _errors_all
from meshsmooth.core.mesh import Mesh, topology_report
from meshsmooth.core.volume import LabelVolume, coarsen, crop_to_labels

__version__ = "0.1.0"

# A library's logger: silent unless the application configures logging (the first
# numba compile is logged at INFO, see meshsmooth.core.numba_cache).
logging.getLogger(__name__).addHandler(logging.NullHandler())

_LAZY = {
    "load_labels": "io.nifti",
    "extract_surface": "surface.extract",
    "extract_surfaces": "surface.extract",
    "smooth": "smoothing.methods",
    "SMOOTHING_METHODS": "smoothing.methods",
    "build_operator": "smoothing.operators",
    "measure": "metrics.measurement",
    "export": "io.mesh_writers",
    "run_pipeline": "pipeline",
    "write_outputs": "pipeline",
    "placement_record": "pipeline",
    "detect_schema": "core.labels",
    "label_table": "core.labels",
    "resolve_selection": "core.labels",
    "compare_methods": "compare",
    "load_sample": "sample",
    "smooth_laplacian": "smoothing.methods",
    "smooth_taubin": "smoothing.methods",
    "smooth_label_aware_taubin": "smoothing.methods",
    "smooth_bilateral": "smoothing.methods",
    "smooth_curvature_adaptive": "smoothing.methods",
    "smooth_hc_laplacian": "smoothing.methods",
    "smooth_windowed_sinc": "smoothing.methods",
    "vertex_labels_from_volume": "smoothing.vertex_labels",
    "MeshOperator": "smoothing.operators",
    "extract_multilabel_surface": "multilabel",
    "smooth_multilabel": "multilabel",
    "multilabel_pipeline": "multilabel",
    "MultiLabelSurface": "multilabel",
    "compute_dice": "metrics.revoxelize",
    "voxelize_mesh": "metrics.revoxelize",
    "load_mesh": "io.mesh_readers",
    "repair_mesh": "io.mesh_readers",
    "run_batch": "batch.runner",
    "find_label_maps": "batch.discovery",
    "write_report": "batch.report",
}

__all__ = [
    *_errors_all,
    "Mesh",
    "LabelVolume",
    "topology_report",
    "coarsen",
    "crop_to_labels",
    *_LAZY,
]


def __getattr__(name):
    if name in _LAZY:
        value = getattr(import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'meshsmooth' has no attribute {name!r}")


def __dir__():
    return sorted(__all__)
