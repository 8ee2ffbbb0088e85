"""Core types at the bottom of the package: errors, label volumes, meshes, label schemas.

Also the output names, and the switch between the compiled kernels and their NumPy
twins (:mod:`.compiled`). Nothing here imports another subpackage of meshsmooth.
"""

from meshsmooth.core.errors import *  # noqa: F403
from meshsmooth.core.errors import __all__ as _errors_all
from meshsmooth.core.labels import (
    SCHEMAS,
    Schema,
    SchemaDetection,
    count_components,
    detect_schema,
    label_table,
    resolve_selection,
)
from meshsmooth.core.mesh import Mesh, topology_report
from meshsmooth.core.naming import case_name_from_filename, output_filename, sanitize_name
from meshsmooth.core.volume import LabelVolume, coarsen, crop_to_labels, select_labels, validate_affine

__all__ = [
    *_errors_all,
    "LabelVolume",
    "crop_to_labels",
    "coarsen",
    "validate_affine",
    "select_labels",
    "Mesh",
    "topology_report",
    "Schema",
    "SCHEMAS",
    "SchemaDetection",
    "detect_schema",
    "resolve_selection",
    "label_table",
    "count_components",
    "sanitize_name",
    "case_name_from_filename",
    "output_filename",
]
