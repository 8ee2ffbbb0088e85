"""Error classes of meshsmooth.

Every error the package raises on purpose derives from :class:`MeshsmoothError`.
The specific classes also derive from a builtin (``ValueError``, ``RuntimeError``,
``MemoryError``), so callers may catch broadly. Messages say what was wrong,
the value received and what was expected; the app and the CLI show them as-is.
"""

__all__ = [
    "MeshsmoothError",
    "InputFileError",
    "LabelMapError",
    "AffineError",
    "EmptyLabelError",
    "ResourceLimitError",
    "ParameterError",
    "MeshError",
]


class MeshsmoothError(Exception):
    """Base class of every error meshsmooth raises on purpose."""


class InputFileError(MeshsmoothError, ValueError):
    """A file (or uploaded bytes) is not a readable NIfTI image or mesh."""


class LabelMapError(MeshsmoothError, ValueError):
    """The image data is not a valid integer label map (NaN, non-integer, wrong shape...)."""


class AffineError(MeshsmoothError, ValueError):
    """The voxel-to-world affine is NaN, infinite or singular."""


class EmptyLabelError(MeshsmoothError, ValueError):
    """A selected label or region has no voxels (or the map has no foreground)."""


class ResourceLimitError(MeshsmoothError, MemoryError):
    """An input would exceed a stated memory or size budget."""


class ParameterError(MeshsmoothError, ValueError):
    """A smoothing or pipeline parameter is outside its valid range."""


class MeshError(MeshsmoothError, ValueError):
    """A mesh given to the package is malformed (bad indices, NaN vertices...)."""
