"""Surface smoothing: seven methods behind one calling convention, and their operators.

:func:`smooth` dispatches on :data:`SMOOTHING_METHODS`; sparse operators
(:class:`MeshOperator`) are built once per mesh and reused across parameters.
"""

from meshsmooth.smoothing.methods import (
    SMOOTHING_METHODS,
    smooth,
    smooth_bilateral,
    smooth_curvature_adaptive,
    smooth_hc_laplacian,
    smooth_label_aware_taubin,
    smooth_laplacian,
    smooth_taubin,
    smooth_windowed_sinc,
    validate_params,
)
from meshsmooth.smoothing.operators import MeshOperator, build_operator
from meshsmooth.smoothing.params import MethodSpec, ParamSpec
from meshsmooth.smoothing.vertex_labels import vertex_labels_from_volume

__all__ = [
    "SMOOTHING_METHODS",
    "smooth",
    "smooth_laplacian",
    "smooth_taubin",
    "smooth_label_aware_taubin",
    "smooth_bilateral",
    "smooth_curvature_adaptive",
    "smooth_hc_laplacian",
    "smooth_windowed_sinc",
    "validate_params",
    "vertex_labels_from_volume",
    "MethodSpec",
    "ParamSpec",
    "MeshOperator",
    "build_operator",
]
