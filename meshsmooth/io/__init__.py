"""Reading and writing: NIfTI label maps and their header transforms, mesh files.

Label maps load into a :class:`meshsmooth.core.volume.LabelVolume` in world RAS mm;
meshes are written as STL, OBJ or PLY in RAS or LPS, and uploaded meshes read back.
"""

from meshsmooth.io.mesh_readers import load_mesh, parse_mesh, repair_mesh
from meshsmooth.io.mesh_writers import FORMATS, FRAMES, export, mesh_to_bytes, to_frame, write_atomic
from meshsmooth.io.nifti import load_labels
from meshsmooth.io.nifti_transforms import AFFINE_CHOICES, transform_choices

__all__ = [
    "load_labels",
    "AFFINE_CHOICES",
    "transform_choices",
    "FORMATS",
    "FRAMES",
    "export",
    "mesh_to_bytes",
    "write_atomic",
    "to_frame",
    "load_mesh",
    "repair_mesh",
    "parse_mesh",
]
