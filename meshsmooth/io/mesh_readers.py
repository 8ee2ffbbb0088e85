"""Loading uploaded triangle meshes (STL, OBJ, PLY) for smoothing, with validation and repair.

An uploaded mesh is either refused with a message saying what is wrong, or
repaired with a report of every change; it is never silently wrong:

========================== ========================================================
Problem                    What :func:`load_mesh` does
========================== ========================================================
empty file / no triangles  refused (:class:`~meshsmooth.core.errors.MeshError`)
unreadable / wrong format  refused (:class:`~meshsmooth.core.errors.InputFileError`)
face index out of range    refused (the index and the valid range are named)
NaN / infinite vertex      refused (the count is named; positions are unknown)
coincident vertices        merged (an STL is a triangle soup: this restores topology)
degenerate faces           removed (a repeated vertex, or zero area)
duplicate faces            one copy kept (its winding then fixed with its neighbours)
inconsistent winding       faces flipped so each connected part is consistently oriented
inward closed parts        flipped so their signed volume is positive (outward normals)
non-manifold edges         vertices split so every edge has at most two faces
open boundaries            kept and reported (``watertight`` False); refused with
                           ``require_watertight=True``
unused vertices            removed
========================== ========================================================

Coordinates are taken as millimetres. The frame is the one the file names in 3D
Slicer's tag (``SPACE=RAS`` / ``SPACE=LPS`` in a binary STL's header or an ASCII
STL's first line, an OBJ's leading comments, a PLY's header comments), as Slicer
reads it and :mod:`meshsmooth.io.mesh_writers` writes it; RAS where the file names none
(Slicer would assume LPS there: pass ``frame="LPS"`` for its untagged files). LPS
is converted to the RAS frame used by the rest of meshsmooth.
"""

from __future__ import annotations

import io
import os
import struct
from pathlib import Path

import numpy as np

from meshsmooth.core.errors import InputFileError, MeshError, ParameterError, ResourceLimitError
from meshsmooth.core.mesh import Mesh, edge_face_counts, topology_report, unique_rows
from meshsmooth.core.naming import sanitize_name
from meshsmooth.io.mesh_writers import FRAMES, space_tag, to_frame
from meshsmooth.surface.extract import split_nonmanifold

__all__ = [
    "MESH_FORMATS",
    "DEFAULT_MAX_MESH_BYTES",
    "DEFAULT_MAX_FACES",
    "file_frame",
    "load_mesh",
    "parse_mesh",
    "repair_mesh",
    "repair_report",
]

MESH_FORMATS = ("stl", "obj", "ply")
#: Largest accepted mesh file (256 MiB, about 5 million binary-STL triangles).
DEFAULT_MAX_MESH_BYTES = 256 << 20
#: Largest accepted triangle count.
DEFAULT_MAX_FACES = 5_000_000
#: Faces with area below this fraction of (bounding-box diagonal)^2 count as degenerate.
AREA_TOLERANCE = 1e-12


# ----------------------------------------------------------------------------- reading
def _read_source(source, max_bytes: int) -> tuple[bytes, str]:
    if isinstance(source, (bytes, bytearray, memoryview)):
        data = bytes(source)
        display = "uploaded mesh"
    elif hasattr(source, "read") and not isinstance(source, (str, os.PathLike)):
        data = bytes(source.read(max_bytes + 1))
        display = str(getattr(source, "name", "uploaded mesh"))
    else:
        path = Path(source)
        if not path.is_file():
            raise InputFileError(f"no such file: {path} (expected an .stl, .obj or .ply mesh)")
        if path.stat().st_size > max_bytes:
            raise ResourceLimitError(
                f"{path.name} is {path.stat().st_size / 2**20:,.1f} MiB, over the "
                f"{max_bytes / 2**20:,.1f} MiB limit of one mesh"
            )
        data, display = path.read_bytes(), path.name
    if len(data) > max_bytes:
        raise ResourceLimitError(f"{display} is over the {max_bytes / 2**20:,.1f} MiB limit of one mesh")
    return data, display


def _guess_format(data: bytes, display: str) -> str:
    suffix = Path(display).suffix.lower().lstrip(".")
    if suffix in MESH_FORMATS:
        return suffix
    if data[:3].lower() == b"ply":
        return "ply"
    if len(data) >= 84 and len(data) == 84 + 50 * struct.unpack("<I", data[80:84])[0]:
        return "stl"
    if data.lstrip()[:5].lower() == b"solid":
        return "stl"
    head = data[:4096].decode("latin-1")
    if any(line.startswith(("v ", "f ")) for line in head.splitlines()):
        return "obj"
    raise InputFileError(f"cannot tell the format of {display}; expected an .stl, .obj or .ply mesh (or pass fmt=)")


def _parse_stl(data: bytes, display: str):
    if len(data) >= 84:
        (n,) = struct.unpack("<I", data[80:84])
        if len(data) == 84 + 50 * n:
            rec = np.frombuffer(
                data, dtype=np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")]), count=n, offset=84
            )
            verts = rec["v"].reshape(-1, 3).astype(np.float64)
            return verts, np.arange(3 * n, dtype=np.int64).reshape(-1, 3)
    text = data.decode("latin-1")
    if not text.lstrip().lower().startswith("solid"):
        raise InputFileError(
            f"{display} is not an STL file: a binary STL of {len(data):,} bytes would need "
            f"84 + 50 x (triangle count) bytes, and it does not start with 'solid' (ASCII STL)"
        )
    coords = []
    for line in text.splitlines():
        parts = line.split()
        if parts and parts[0].lower() == "vertex":
            if len(parts) != 4:
                raise InputFileError(f"{display}: malformed STL vertex line {line.strip()!r}")
            try:
                coords.append([float(x) for x in parts[1:]])
            except ValueError:
                raise InputFileError(f"{display}: malformed STL vertex line {line.strip()!r}") from None
    if len(coords) % 3:
        raise InputFileError(
            f"{display}: ASCII STL holds {len(coords)} vertices, not a multiple of 3 (a facet is truncated)"
        )
    verts = np.asarray(coords, dtype=np.float64).reshape(-1, 3)
    return verts, np.arange(len(verts), dtype=np.int64).reshape(-1, 3)


def _parse_obj(data: bytes, display: str):
    verts, faces = [], []
    for lineno, raw in enumerate(data.decode("utf-8", errors="replace").splitlines(), 1):
        parts = raw.split("#", 1)[0].split()
        if not parts:
            continue
        if parts[0] == "v":
            try:
                verts.append([float(x) for x in parts[1:4]])
            except ValueError:
                raise InputFileError(f"{display}: line {lineno}: malformed vertex {raw.strip()!r}") from None
            if len(verts[-1]) != 3:
                raise InputFileError(f"{display}: line {lineno}: a vertex needs 3 coordinates, got {raw.strip()!r}")
        elif parts[0] == "f":
            try:
                idx = [int(tok.split("/")[0]) for tok in parts[1:]]
            except ValueError:
                raise InputFileError(f"{display}: line {lineno}: malformed face {raw.strip()!r}") from None
            if len(idx) < 3:
                raise MeshError(f"{display}: line {lineno}: a face needs at least 3 vertices, got {raw.strip()!r}")
            n = len(verts)
            # OBJ indices are 1-based; negative ones count back from the last vertex read.
            idx = [i - 1 if i > 0 else (n + i if i < 0 else -(10**18)) for i in idx]
            if min(idx) == -(10**18):
                raise MeshError(f"{display}: line {lineno}: OBJ face index 0 is invalid (indices start at 1)")
            faces.extend([idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1))
    v = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    return v, f


def _parse_ply(data: bytes, display: str):
    import trimesh

    if data[:3].lower() != b"ply":
        raise InputFileError(f"{display} is not a PLY file (it does not start with 'ply')")
    try:
        tm = trimesh.load(io.BytesIO(data), file_type="ply", process=False, force="mesh")
    except Exception as exc:  # trimesh raises many types on broken files
        raise InputFileError(f"{display}: unreadable PLY ({type(exc).__name__}: {exc})") from None
    faces = np.asarray(getattr(tm, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    return np.asarray(tm.vertices, dtype=np.float64).reshape(-1, 3), faces


def parse_mesh(source, *, fmt: str | None = None, max_bytes: int = DEFAULT_MAX_MESH_BYTES):
    """Raw arrays of a mesh file, without validation or repair.

    Returns
    -------
    vertices : (n, 3) float64
        As stored (mm).
    faces : (m, 3) int64
        Polygons fan-triangulated; indices not checked.
    fmt : str
        The format read.
    display : str
        The file's name (unsanitised, for messages) or ``"uploaded mesh"``.
    """
    data, display = _read_source(source, max_bytes)
    return _parse_bytes(data, display, fmt)


def _parse_bytes(data: bytes, display: str, fmt: str | None):
    """:func:`parse_mesh` of a file's content."""
    if len(data) == 0:
        raise MeshError(f"{display} is empty (0 bytes); expected an .stl, .obj or .ply mesh")
    if fmt is None:
        fmt = _guess_format(data, display)
    fmt = str(fmt).lower().lstrip(".")
    if fmt not in MESH_FORMATS:
        raise ParameterError(f"unknown mesh format {fmt!r}; expected one of {MESH_FORMATS}")
    parser = {"stl": _parse_stl, "obj": _parse_obj, "ply": _parse_ply}[fmt]
    vertices, faces = parser(data, display)
    return vertices, faces, fmt, display


# ----------------------------------------------------------------------------- checks and repair
def _check_refusals(vertices: np.ndarray, faces: np.ndarray, display: str, max_faces: int) -> None:
    if len(faces) == 0 or len(vertices) == 0:
        raise MeshError(
            f"{display} holds no triangles ({len(vertices)} vertices, {len(faces)} faces); expected a triangle mesh"
        )
    if len(faces) > max_faces:
        raise ResourceLimitError(f"{display} holds {len(faces):,} triangles, over the limit of {max_faces:,}")
    lo, hi = int(faces.min()), int(faces.max())
    if lo < 0 or hi >= len(vertices):
        bad = int(np.count_nonzero(((faces < 0) | (faces >= len(vertices))).any(axis=1)))
        raise MeshError(
            f"{display}: {bad} faces index missing vertices (indices in [{lo}, {hi}], "
            f"valid [0, {len(vertices) - 1}]); refused, the file is inconsistent"
        )
    finite = np.isfinite(vertices).all(axis=1)
    if not finite.all():
        raise MeshError(
            f"{display}: {int((~finite).sum())} of {len(vertices)} vertices have NaN or infinite "
            "coordinates; refused (their positions are unknown)"
        )


def _merge_coincident(vertices: np.ndarray):
    """``(unique (k, 3), inverse (n,))`` of exactly coincident vertices (lexsort; -0.0 equals 0.0)."""
    order = np.lexsort(vertices.T[::-1])
    sv = vertices[order]
    new = np.ones(len(sv), dtype=bool)
    new[1:] = np.any(sv[1:] != sv[:-1], axis=1)
    group = np.cumsum(new) - 1
    inverse = np.empty(len(sv), dtype=np.int64)
    inverse[order] = group
    return sv[new], inverse


def _face_areas2(vertices, faces):
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    return np.linalg.norm(np.cross(b - a, c - a), axis=1)  # twice the area


def _orientation_flips(faces: np.ndarray):
    """Per-face flips that make every connected part consistently wound.

    Returns ``(flip (m,) bool, conflicts int, part (m,) int)``: conflicts counts
    manifold edges still traversed twice in the same direction (a non-orientable
    part); ``part`` numbers the edge-connected parts.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import breadth_first_order, connected_components

    m = len(faces)
    he = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    hface = np.tile(np.arange(m), 3)
    key = np.sort(he, axis=1)
    _, inv, counts = unique_rows(key, return_inverse=True, return_counts=True)
    manifold = counts[inv] == 2
    idx = np.flatnonzero(manifold)
    order = idx[np.argsort(inv[idx], kind="stable")]
    h1, h2 = order[0::2], order[1::2]
    same = he[h1, 0] == he[h2, 0]  # both traverse the edge the same way: one must flip
    f1, f2 = hface[h1], hface[h2]
    n_comp, comp = connected_components(coo_matrix((np.ones(len(f1), np.int8), (f1, f2)), shape=(m, m)), directed=False)
    # One BFS from a virtual root (node m) joined to the first face of every part.
    roots = np.unique(comp, return_index=True)[1]
    rows = np.r_[f1, f2, np.full(len(roots), m), roots]
    cols = np.r_[f2, f1, roots, np.full(len(roots), m)]
    data = np.r_[same, same, np.zeros(2 * len(roots), bool)].astype(np.int8) + 1
    rel = coo_matrix((data, (rows, cols)), shape=(m + 1, m + 1)).tocsr()
    order, pred = breadth_first_order(rel, m, directed=False, return_predecessors=True)
    order = order[1:]
    tree_flip = np.asarray(rel[pred[order], order]).ravel() == 2
    parent = pred[order].tolist()
    flip_l = [False] * (m + 1)
    for f, p, t in zip(order.tolist(), parent, tree_flip.tolist()):
        flip_l[f] = flip_l[p] ^ t
    flip = np.asarray(flip_l[:m], dtype=bool)
    conflicts = int(np.count_nonzero(same ^ (flip[f1] != flip[f2])))
    return flip, conflicts, comp


def _signed_volume(vertices, faces) -> float:
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def repair_report(vertices, faces) -> dict:
    """Diagnose a triangle mesh without changing it.

    Parameters
    ----------
    vertices : (n, 3) float
        Positions in mm.
    faces : (m, 3) int
        Vertex indices.

    Returns
    -------
    dict
        ``n_vertices``, ``n_faces``, ``out_of_range_faces``, ``nonfinite_vertices``
        (problems that make :func:`load_mesh` refuse the mesh), and, when those are
        zero, ``coincident_vertices`` (vertices at exactly the same position as an
        earlier one), ``degenerate_faces`` (a repeated vertex or zero area),
        ``duplicate_faces`` (faces on the same three vertices beyond the first),
        ``nonmanifold_edges`` (edges with more than two faces), ``boundary_edges``,
        ``unused_vertices``, ``watertight`` and ``signed_volume_mm3`` (of the
        mesh as given).
    """
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    out = {"n_vertices": int(len(v)), "n_faces": int(len(f))}
    bad_idx = ((f < 0) | (f >= len(v))).any(axis=1) if len(f) else np.zeros(0, bool)
    out["out_of_range_faces"] = int(bad_idx.sum())
    out["nonfinite_vertices"] = int((~np.isfinite(v).all(axis=1)).sum())
    if out["out_of_range_faces"] or out["nonfinite_vertices"] or not len(f):
        return out
    uniq, vinv = _merge_coincident(v)
    out["coincident_vertices"] = int(len(v) - len(uniq))
    fm = vinv[f]
    repeated = (fm[:, 0] == fm[:, 1]) | (fm[:, 1] == fm[:, 2]) | (fm[:, 0] == fm[:, 2])
    scale = float(np.ptp(v, axis=0).max()) if len(v) else 0.0
    zero_area = _face_areas2(v, f) <= AREA_TOLERANCE * max(scale, 1e-300) ** 2
    out["degenerate_faces"] = int((repeated | zero_area).sum())
    good = fm[~(repeated | zero_area)]
    out["duplicate_faces"] = int(len(good) - len(unique_rows(np.sort(good, axis=1)))) if len(good) else 0
    topo = topology_report(f, len(v))
    out["nonmanifold_edges"] = topo["nonmanifold_edges"]
    out["boundary_edges"] = topo["boundary_edges"]
    out["unused_vertices"] = topo["unused_vertices"]
    out["oriented"] = topo["oriented"]
    out["watertight"] = topo["watertight"]
    out["signed_volume_mm3"] = _signed_volume(v, f)
    return out


def _remove_duplicate_faces(f, rep: dict, actions: list):
    """``f`` without repeated faces (the same three vertices, either winding), the
    first copy of each kept; counts them in ``rep`` and says so in ``actions``."""
    rep["duplicate_faces_removed"] = 0
    if len(f):
        key = np.sort(f, axis=1)
        _, first, inv = np.unique(unique_rows(key, return_inverse=True)[1], return_index=True, return_inverse=True)
        if len(first) < len(f):
            keep = np.zeros(len(f), dtype=bool)
            keep[first] = True
            a, b, c = f.T
            even = ((a < b).astype(np.int8) + (b < c) + (c < a)) == 2
            opposite = int(np.count_nonzero(~keep & (even != even[first][inv.ravel()])))
            removed = int(len(f) - len(first))
            rep["duplicate_faces_removed"] = removed
            actions.append(
                f"removed {removed:,} duplicate faces (same three vertices"
                + (f"; {opposite:,} of them with the opposite winding" if opposite else "")
                + ")"
            )
            f = f[np.sort(first)]
    return f


def _wind_consistently(f, rep: dict, actions: list, warnings: list):
    """``f`` wound consistently within each connected part (of a part's two sides, the
    smaller is flipped, so a mostly consistent mesh keeps its winding); counts the
    flips in ``rep``, says so in ``actions`` and warns of edges that cannot be oriented."""
    flip, conflicts, comp = _orientation_flips(f)
    # Flip the smaller side of each part so a mostly consistent mesh keeps its winding.
    for c in np.unique(comp[flip]):
        in_c = comp == c
        if flip[in_c].sum() * 2 > in_c.sum():
            flip[in_c] = ~flip[in_c]
    rep["faces_flipped"] = int(flip.sum())
    if rep["faces_flipped"]:
        f = f.copy()
        f[flip] = f[flip][:, ::-1]
        actions.append(f"flipped {rep['faces_flipped']:,} faces to make the winding consistent")
    if conflicts:
        warnings.append(
            f"{conflicts:,} edges cannot be oriented consistently (a non-orientable part, "
            "e.g. a Moebius strip); normals there are arbitrary"
        )
    return f


def _orient_parts_outward(v, f, rep: dict, actions: list):
    """``(f, n_parts, open_parts)``: ``f`` with each closed connected part that encloses
    a negative volume reversed, the number of parts and of open ones; counts the
    reversed faces in ``rep`` and says so in ``actions``."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    rows = np.repeat(np.arange(len(f)), 3)
    g = coo_matrix((np.ones(len(rows), np.int8), (rows, f.ravel())), shape=(len(f), len(v))).tocsr()
    n_parts, part_of_vertex = connected_components(g.T @ g, directed=False)
    part = part_of_vertex[f[:, 0]]
    edges, inv_e, ecount = unique_rows(
        np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1),
        return_inverse=True,
        return_counts=True,
    )
    edge_part = np.tile(part, 3)
    open_part = np.zeros(n_parts, dtype=bool)
    open_part[edge_part[ecount[inv_e] != 2]] = True
    a, b, c = (v[f[:, k]] for k in range(3))
    part_volume = np.bincount(part, weights=np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0, minlength=n_parts)
    flip_part = ~open_part & (part_volume < 0)
    sel = flip_part[part]
    f = f.copy()
    f[sel] = f[sel][:, ::-1]
    inward = int(sel.sum())
    open_parts = int(open_part.sum())
    rep["faces_flipped_outward"] = inward
    if inward:
        actions.append(f"reversed {inward:,} faces of closed parts that faced inward (negative volume)")
    return f, n_parts, open_parts


def repair_mesh(vertices, faces, *, display: str = "mesh", max_faces: int = DEFAULT_MAX_FACES):
    """Refuse or repair a triangle mesh; see the module table for what is done.

    Parameters
    ----------
    vertices : (n, 3) float
        Positions in mm; not modified.
    faces : (m, 3) int
        Vertex indices; not modified.
    display : str
        Name used in messages.

    Returns
    -------
    vertices : (n', 3) float64
    faces : (m', 3) int64
        Consistently wound; closed parts outward.
    report : dict
        ``actions`` (list of sentences, one per change made; empty if none),
        ``warnings`` (what is still not ideal, e.g. open boundaries), the counts
        ``merged_vertices``, ``degenerate_faces_removed``,
        ``duplicate_faces_removed``,
        ``faces_flipped``, ``nonmanifold_edges_split``, ``unused_vertices_removed``,
        and the final ``topology`` (see :func:`meshsmooth.core.mesh.topology_report`).

    Raises
    ------
    MeshError
        Empty, out-of-range indices, NaN/infinite vertices, or nothing left after repair.
    ResourceLimitError
        More than ``max_faces`` triangles.
    """
    v = np.array(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.array(faces, dtype=np.int64).reshape(-1, 3)
    _check_refusals(v, f, display, max_faces)
    actions, warnings = [], []
    rep = {}

    uniq, vinv = _merge_coincident(v)
    rep["merged_vertices"] = int(len(v) - len(uniq))
    if rep["merged_vertices"]:
        actions.append(f"merged {rep['merged_vertices']:,} coincident vertices")
    v, f = uniq, vinv[f]

    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    scale = float(np.ptp(v, axis=0).max())
    zero_area = _face_areas2(v, f) <= AREA_TOLERANCE * max(scale, 1e-300) ** 2
    degenerate = repeated | zero_area
    rep["degenerate_faces_removed"] = int(degenerate.sum())
    if rep["degenerate_faces_removed"]:
        actions.append(f"removed {rep['degenerate_faces_removed']:,} degenerate faces (a repeated vertex or zero area)")
    f = f[~degenerate]

    # Duplicates keep their first copy; the orientation pass below then fixes its winding.
    f = _remove_duplicate_faces(f, rep, actions)
    if len(f) == 0:
        raise MeshError(f"{display}: no triangles are left after removing degenerate and duplicate faces")

    f = _wind_consistently(f, rep, actions, warnings)

    _, counts = edge_face_counts(f)
    n_nonmanifold = int(np.count_nonzero(counts > 2))
    rep["nonmanifold_edges_split"] = n_nonmanifold
    nv_before = len(np.unique(f))
    v, f, _ = split_nonmanifold(v, f)
    if n_nonmanifold:
        actions.append(
            f"split {n_nonmanifold:,} non-manifold edges (more than two faces) by duplicating "
            f"vertices ({len(v) - nv_before:,} added); the sheets that met there are now separate"
        )
    rep["unused_vertices_removed"] = int(len(uniq) - nv_before)
    if rep["unused_vertices_removed"]:
        actions.append(f"removed {rep['unused_vertices_removed']:,} unused vertices")

    # Outward: each closed connected part must enclose a positive volume.
    f, n_parts, open_parts = _orient_parts_outward(v, f, rep, actions)
    topo = topology_report(f, len(v))
    rep["parts"] = int(n_parts)
    rep["open_parts"] = int(open_parts)
    if topo["boundary_edges"]:
        warnings.append(
            f"open surface: {topo['boundary_edges']:,} boundary edges in {open_parts} of {n_parts} "
            "parts; its volume is not defined and smoothing moves the boundary as a curve"
        )
    rep["topology"] = topo
    rep["actions"] = actions
    rep["warnings"] = warnings
    return v, f, rep


def file_frame(data: bytes, fmt: str) -> str | None:
    """The frame a mesh file names in 3D Slicer's ``SPACE=RAS`` / ``SPACE=LPS`` tag, or None.

    Looked for where Slicer writes it: the 80-byte header of a binary STL (the
    first line of an ASCII one), the comment lines before an OBJ's first
    statement, the ``comment`` lines of a PLY header.
    """
    if fmt == "stl":
        if len(data) >= 84 and len(data) == 84 + 50 * struct.unpack("<I", data[80:84])[0]:
            text = data[:80]
        else:
            text = data[: data.find(b"\n")] if b"\n" in data[:4096] else data[:4096]
    elif fmt == "obj":
        lines = []
        for line in data[:65536].splitlines():
            stripped = line.strip()
            if stripped and not stripped.startswith(b"#"):
                break
            lines.append(stripped)
        text = b"\n".join(lines)
    elif fmt == "ply":
        end = data.find(b"end_header")
        head = data[: end if end >= 0 else 65536]
        text = b"\n".join(ln for ln in head.splitlines() if ln.strip().startswith(b"comment"))
    else:
        return None

    tags = [(space_tag(frame).encode(), frame) for frame in FRAMES]
    found = [(text.find(tag), frame) for tag, frame in tags if tag in text]
    return min(found)[1] if found else None


def load_mesh(
    source,
    *,
    fmt: str | None = None,
    name: str | None = None,
    frame: str | None = None,
    require_watertight: bool = False,
    max_bytes: int = DEFAULT_MAX_MESH_BYTES,
    max_faces: int = DEFAULT_MAX_FACES,
) -> Mesh:
    """Load an uploaded STL, OBJ or PLY mesh, refusing or repairing what is wrong.

    Parameters
    ----------
    source : str, os.PathLike, bytes or binary file-like
        The file or its content.
    fmt : {"stl", "obj", "ply"}, optional
        Default from the file's suffix, else from its content.
    name : str, optional
        Mesh name; default the file's stem. Always sanitised.
    frame : {"RAS", "LPS"}, optional
        Frame of the file's coordinates (mm); LPS is converted to RAS. Default: the
        frame the file names (:func:`file_frame`), else RAS. Given, it must agree
        with the file's tag where there is one.
    require_watertight : bool, default: False
        Refuse a mesh that is still open after repair.
    max_bytes, max_faces : int
        Size limits (file bytes, triangles).

    Returns
    -------
    Mesh
        Vertices (n, 3) in world mm (RAS), faces (m, 3), consistently wound, closed
        parts outward. ``meta["frame_in"]`` is the file's frame and
        ``meta["frame_source"]`` where it came from ("file", "argument" or
        "default"). ``meta["repair"]`` holds the report of :func:`repair_mesh`
        (``actions``: what was changed; ``warnings``: what is still not ideal),
        ``meta["diagnosis"]`` that of :func:`repair_report` on the file as read.

    Raises
    ------
    InputFileError
        Unreadable or not a mesh file.
    MeshError
        Empty, out-of-range face indices, NaN/infinite vertices, or open when
        ``require_watertight``.
    ResourceLimitError
        Over ``max_bytes`` or ``max_faces``.
    ParameterError
        An unknown ``frame``, or one the file's tag contradicts.
    """
    if frame is not None:
        frame = str(frame).upper()
        if frame not in ("RAS", "LPS"):
            raise ParameterError(
                f"unknown coordinate frame {frame!r}; expected 'RAS', 'LPS' or None (the frame the file names)"
            )
    data, display = _read_source(source, max_bytes)
    vertices, faces, fmt, display = _parse_bytes(data, display, fmt)
    safe_display = display if display == "uploaded mesh" else sanitize_name(display, default="mesh")
    tagged = file_frame(data, fmt)
    if frame is None:
        frame, frame_source = (tagged, "file") if tagged else ("RAS", "default")
    elif tagged is not None and tagged != frame:
        raise ParameterError(
            f"{safe_display} names its frame SPACE={tagged}, but frame={frame!r} was given; "
            "leave frame out to use the file's, or give the one the file names"
        )
    else:
        frame_source = "argument"
    diagnosis = repair_report(vertices, faces)
    v, f, rep = repair_mesh(vertices, faces, display=safe_display, max_faces=max_faces)
    if require_watertight and not rep["topology"]["watertight"]:
        raise MeshError(
            f"{safe_display} is not watertight after repair "
            f"({rep['topology']['boundary_edges']} boundary edges); a closed surface is required"
        )
    if frame == "LPS":
        v = to_frame(v, "LPS")  # the LPS<->RAS map is its own inverse
    if name is None:
        stem = Path(display).name
        for suf in (".stl", ".obj", ".ply"):
            if stem.lower().endswith(suf):
                stem = stem[: -len(suf)]
        name = stem if display != "uploaded mesh" else "mesh"
    return Mesh(
        v,
        f,
        name=sanitize_name(name, default="mesh"),
        meta={
            "source_format": fmt,
            "filename": safe_display,
            "frame_in": frame,
            "frame_source": frame_source,
            "repair": rep,
            "diagnosis": diagnosis,
        },
    )
