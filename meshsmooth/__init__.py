"""meshsmooth: smooth, volume-faithful, watertight surface meshes from NIfTI label maps.

Public API (everything else is an implementation detail):

- :func:`load_labels` reads a NIfTI label map (path or bytes) into a :class:`LabelVolume`.
- :func:`extract_surface` gives a closed, outward :class:`Mesh` in world mm (RAS).
- :func:`smooth` smooths vertices with any method of :data:`SMOOTHING_METHODS`.
- :func:`measure` computes the quality metrics of a mesh.
- :func:`export` writes OBJ / STL / PLY to a file or to bytes.
"""

from .errors import *  # noqa: F401,F403
from .errors import __all__ as _errors_all
from .mesh import Mesh, topology_report
from .volume import LabelVolume, coarsen, crop_to_labels

__version__ = "0.1.0"

__all__ = [
    *_errors_all,
    "Mesh",
    "LabelVolume",
    "topology_report",
    "coarsen",
    "crop_to_labels",
]
