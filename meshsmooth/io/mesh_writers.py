"""Writing meshes: OBJ, binary STL and PLY, to a file (atomically) or to bytes.

Coordinates are world millimetres, RAS by default (NIfTI's frame) or LPS
(DICOM's, 3D Slicer's default export): LPS negates x and y, a rotation by 180
degrees about z, so the winding, and the outward orientation, is unchanged.

Every file names its frame as 3D Slicer writes and reads it (``SPACE=RAS`` or
``SPACE=LPS``: in the 80-byte header of a binary STL, the first comment of an OBJ,
a ``comment`` line of a PLY header). Slicer (4.11 and later) reads a model file
without that tag as LPS, so an untagged RAS file would open there rotated by 180
degrees about the vertical axis, left and right swapped; with the tag it opens
where it belongs in either frame. :func:`meshsmooth.io.mesh_readers.load_mesh` reads the
tag back.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path

import numpy as np

from meshsmooth.core.errors import ParameterError
from meshsmooth.core.mesh import Mesh

__all__ = ["FORMATS", "FRAMES", "export", "mesh_to_bytes", "space_tag", "write_atomic", "to_frame"]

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


def space_tag(frame: str) -> str:
    """3D Slicer's coordinate-system tag for ``frame``: ``"SPACE=RAS"`` or ``"SPACE=LPS"``."""
    return f"SPACE={_check_frame(frame)}"


_STL_RECORD = np.dtype([("normal", "<f4", (3,)), ("vertices", "<f4", (3, 3)), ("attributes", "<u2")])


def _binary_stl(vertices: np.ndarray, faces: np.ndarray, label: str) -> bytes:
    """Binary STL of a triangle mesh: an 80-byte header, the face count, then per face its unit
    normal (right-handed over the corner order; zero for a degenerate face) and corners, float32.

    The same bytes as trimesh's writer (normals from the float64 cross product of the edges
    ``v1 - v0`` and ``v2 - v1``, zero where its length is at most 1e-13), without its import.
    The header must not begin with "solid" (readers would take the file for ASCII).
    """
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    corners = v[f]
    edges = corners[:, 1:, :] - corners[:, :2, :]
    cross = np.cross(edges[:, 0], edges[:, 1]).reshape(-1, 3)
    length = np.sqrt(np.dot(cross * cross, [1.0, 1.0, 1.0]))
    valid = length > 1e-13
    normal = np.zeros_like(cross)
    normal[valid] = cross[valid] * (1.0 / length[valid])[:, None]
    records = np.zeros(len(f), dtype=_STL_RECORD)
    records["normal"] = normal
    records["vertices"] = corners
    header = label.encode("ascii", errors="replace")[:80].ljust(80, b"\0")
    return header + np.uint32(len(f)).tobytes() + records.tobytes()


def mesh_to_bytes(mesh: Mesh, fmt: str = "stl", *, frame: str = "RAS") -> bytes:
    """Encode ``mesh`` as ``fmt`` ("stl" binary, "obj", "ply" binary) in ``frame``,
    the frame named in the file as 3D Slicer reads it (see the module docstring)."""

    fmt = _check_format(fmt)
    tag = space_tag(frame)
    label = f"{tag} meshsmooth {mesh.name} (mm)"
    if fmt == "stl":
        return _binary_stl(to_frame(mesh.vertices, frame), mesh.faces, label)
    import trimesh

    tm = trimesh.Trimesh(to_frame(mesh.vertices, frame), mesh.faces, process=False)
    if fmt == "ply":
        data = bytes(trimesh.exchange.ply.export_ply(tm, encoding="binary", vertex_normal=False))
        first = data.index(b"\n", data.index(b"\nformat ") + 1) + 1  # after the format line
        comment = f"comment {label}\n".encode("ascii", errors="replace")
        data = data[:first] + comment + data[first:]
    else:
        text = trimesh.exchange.obj.export_obj(tm, include_normals=False, include_texture=False, header=label)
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
    if (
        isinstance(path_or_format, str)
        and path_or_format.lower().lstrip(".") in FORMATS
        and os.sep not in path_or_format
    ):
        return mesh_to_bytes(mesh, path_or_format, frame=frame)
    path = Path(path_or_format)
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in FORMATS:
        raise ParameterError(f"cannot tell the mesh format from {str(path)!r}; expected a suffix in {FORMATS}")
    return write_atomic(path, mesh_to_bytes(mesh, fmt, frame=frame))
