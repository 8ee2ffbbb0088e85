"""Writing meshes: OBJ, binary STL and PLY, to a file (atomically) or to bytes.

Coordinates are world millimetres, RAS by default (NIfTI's frame) or LPS
(DICOM's, 3D Slicer's default export): LPS negates x and y, a rotation by 180
degrees about z, so the winding, and the outward orientation, is unchanged.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path

import numpy as np

from .errors import ParameterError
from .mesh import Mesh

__all__ = ["FORMATS", "FRAMES", "export", "mesh_to_bytes", "write_atomic", "to_frame"]

FORMATS = ("stl", "obj", "ply")
FRAMES = ("RAS", "LPS")


def to_frame(vertices: np.ndarray, frame: str) -> np.ndarray:
    """Vertices (RAS mm) expressed in ``frame`` ("RAS" or "LPS"), as a new array."""
    frame = _check_frame(frame)
    v = np.array(vertices, dtype=np.float64, copy=True)
    if frame == "LPS":
        v[:, :2] *= -1.0
    return v


def _check_frame(frame: str) -> str:
    f = str(frame).upper()
    if f not in FRAMES:
        raise ParameterError(f"unknown coordinate frame {frame!r}; expected one of {FRAMES}")
    return f


def _check_format(fmt: str) -> str:
    f = str(fmt).lower().lstrip(".")
    if f not in FORMATS:
        raise ParameterError(f"unknown mesh format {fmt!r}; expected one of {FORMATS}")
    return f


def mesh_to_bytes(mesh: Mesh, fmt: str = "stl", *, frame: str = "RAS") -> bytes:
    """Encode ``mesh`` as ``fmt`` ("stl" binary, "obj", "ply" binary) in ``frame``."""
    import trimesh

    fmt = _check_format(fmt)
    tm = trimesh.Trimesh(to_frame(mesh.vertices, frame), mesh.faces, process=False)
    if fmt == "stl":
        data = trimesh.exchange.stl.export_stl(tm)
    elif fmt == "ply":
        data = trimesh.exchange.ply.export_ply(tm, encoding="binary", vertex_normal=False)
    else:
        text = trimesh.exchange.obj.export_obj(tm, include_normals=False, include_texture=False,
                                               header=f"meshsmooth {mesh.name} ({_check_frame(frame)} mm)")
        data = text.encode("utf-8")
    return bytes(data)


def _create_part_file(path: Path) -> tuple[int, str]:
    """Open a new ``.<name>.<random>.part`` file beside ``path`` with an ordinary file's mode.

    ``os.open(..., 0o666)`` lets the kernel apply the umask (``mkstemp`` would give
    0600, and reading the umask means setting it, which races with other threads).
    """
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    for _ in range(100):
        tmp = path.parent / f".{path.name}.{secrets.token_hex(6)}.part"
        try:
            return os.open(tmp, flags, 0o666), str(tmp)
        except FileExistsError:
            continue
    raise FileExistsError(f"could not create a temporary file beside {path}")


def write_atomic(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` via a temporary file in the same folder and ``os.replace``.

    A reader never sees a half-written file: it is either absent, the old one, or complete.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _create_part_file(path)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def export(mesh: Mesh, path_or_format, *, frame: str = "RAS"):
    """Write ``mesh`` to a file, or return its bytes.

    Parameters
    ----------
    mesh : Mesh
        Vertices in world mm (RAS).
    path_or_format : str or os.PathLike
        ``"stl"``, ``"obj"`` or ``"ply"`` to get bytes; otherwise a path whose
        suffix picks the format (written atomically).
    frame : {"RAS", "LPS"}, default: "RAS"

    Returns
    -------
    bytes or pathlib.Path
    """
    if isinstance(path_or_format, str) and path_or_format.lower().lstrip(".") in FORMATS and not os.sep in path_or_format:
        return mesh_to_bytes(mesh, path_or_format, frame=frame)
    path = Path(path_or_format)
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in FORMATS:
        raise ParameterError(f"cannot tell the mesh format from {str(path)!r}; expected a suffix in {FORMATS}")
    return write_atomic(path, mesh_to_bytes(mesh, fmt, frame=frame))
