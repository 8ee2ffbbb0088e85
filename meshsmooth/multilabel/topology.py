"""What the smoothing of a multi-label surface derives from its topology alone, cached
per surface, and the neighbourhoods (rings of faces) the repairs work in.

The oriented faces, vertex classes, curve ends, components, volume targets, split
contacts and movable vertices do not depend on the smoothing's parameters, and flips
inside interfaces keep them (each face keeps its labels and components, a component
its vertex set). They are computed once per surface and kept for the last few
surfaces: the app smooths one extracted surface again for every slider change.
"""

from __future__ import annotations

import numpy as np

from meshsmooth.multilabel.classes import _classify_for_smoothing, _curve_ends
from meshsmooth.multilabel.flips import orient_by_label
from meshsmooth.multilabel.surface import MultiLabelSurface
from meshsmooth.multilabel.volume import label_components, signed_volumes

# What smooth_multilabel derives from a surface's topology alone (oriented faces,
# vertex classes, components, volume targets, movable vertices), kept for the last
# few surfaces: the app smooths one extracted surface again for every slider change.
_TOPOLOGY_CACHE: dict = {}
_TOPOLOGY_CACHE_SIZE = 4


def _fingerprint(surface) -> int:
    """Checksum of everything the topology data depends on (catches in-place edits).

    CRC-32 over the arrays' bytes, dtypes and shapes: it only guards a cache entry
    already keyed by the surface object, and is 2.5x faster than SHA-1 here (3 ms
    vs 8.5 ms on BraTS pat0001's 9.5 MB), a slider change's share of its time.
    """
    import zlib

    crc = 0
    aff = surface.meta.get("affine")
    for a in (
        surface.faces,
        surface.face_labels,
        surface.staircase_faces,
        surface.staircase_vertices,
        np.zeros(0) if aff is None else np.asarray(aff, np.float64),
    ):
        a = np.ascontiguousarray(a)
        crc = zlib.crc32(str((a.dtype.str, a.shape)).encode(), crc)
        crc = zlib.crc32(memoryview(a).cast("B"), crc)
    return crc


def _topology(surface: MultiLabelSurface) -> dict:
    """Parameter-independent data of ``surface`` for smoothing, cached per surface.

    Its faces are wound out of their smaller label (:func:`orient_by_label`): the
    flips need one winding per interface, and so do the relaxation and the fairing,
    which sum face normals at each vertex (rows as given may be wound out of either
    label, and their normals would partly cancel at a vertex). The volume targets,
    components and movable vertices do not change with flips inside interfaces (each
    face keeps its labels, its components and a component its vertex set), so they
    are computed once here. Treat the returned arrays as read-only.
    """
    import weakref

    key = id(surface)
    fp = _fingerprint(surface)
    hit = _TOPOLOGY_CACHE.get(key)
    if hit is not None and hit[0]() is surface and hit[1] == fp:
        return hit[2]
    faces, face_labels = orient_by_label(surface.faces, surface.face_labels)
    stair_faces, _ = orient_by_label(surface.staircase_faces, surface.face_labels)
    n = surface.n_vertices
    cls = _classify_for_smoothing(faces, face_labels, n)
    je = cls["junction_edges"]
    comp = label_components(faces, face_labels, n)
    copies = _contact_copies(surface)
    data = {
        "faces": faces,
        "face_labels": face_labels,
        "staircase_faces": stair_faces,
        "classes": cls,
        "curve_ends": _curve_ends(cls["kind"], je, n),
        "components": comp,
        "targets": signed_volumes(
            surface.staircase_vertices, stair_faces, comp["face_component"], comp["n_components"]
        ),
        "contact_copies": copies,
        "movable": _away_from_contacts(surface, comp["face_component"], comp["n_components"], copies),
    }

    def _drop(ref, key=key):
        entry = _TOPOLOGY_CACHE.get(key)
        if entry is not None and entry[0] is ref:
            del _TOPOLOGY_CACHE[key]

    while len(_TOPOLOGY_CACHE) >= _TOPOLOGY_CACHE_SIZE:
        del _TOPOLOGY_CACHE[next(iter(_TOPOLOGY_CACHE))]
    _TOPOLOGY_CACHE[key] = (weakref.ref(surface, _drop), fp, data)
    return data


def _voxel_size(surface, topo):
    """The voxel's edge length (mm), the median shortest edge of the staircase triangles
    (right triangles whose legs are voxel edges); cached with the topology."""
    if "voxel_size" not in topo:
        sv, sf = surface.staircase_vertices, topo["staircase_faces"]
        a, b, c = sv[sf[:, 0]], sv[sf[:, 1]], sv[sf[:, 2]]
        # The shortest edge's squared length, then one square root a face (the same
        # numbers as the norms of all three: the root is monotonic and correctly rounded).
        sq = np.minimum(np.minimum(((b - a) ** 2).sum(axis=1), ((c - b) ** 2).sum(axis=1)), ((a - c) ** 2).sum(axis=1))
        topo["voxel_size"] = float(np.median(np.sqrt(sq))) if len(sq) else 1.0
    return topo["voxel_size"]


def _to_voxels(surface, topo):
    """(3, 3): world-mm displacements to voxel units, the inverse of the extraction
    affine's 3 x 3 part (``meta['affine']``); without one, 1 / the voxel edge."""
    aff = surface.meta.get("affine")
    if aff is not None:
        lin = np.asarray(aff, np.float64)[:3, :3]
        if np.isfinite(lin).all() and abs(np.linalg.det(lin)) > 0:
            return np.linalg.inv(lin)
    return np.eye(3) / _voxel_size(surface, topo)


def _away_from_contacts(surface, face_component, n_components, copies):
    """Vertices the volume correction may move: all but the split copies
    (``copies``, from :func:`_contact_copies`).

    Where a label touches itself (or another part of the surface) only along an
    edge or at a corner, the extraction made several vertices at one position;
    inflating both sides there along their normals pushes them into each other,
    so those vertices keep their smoothed position. A component left with no
    movable vertex (a speck touching others only through such contacts) gets
    its vertices back.
    """
    movable = ~copies
    faces = surface.faces
    has = np.zeros(n_components, bool)
    for side in (0, 1):
        c = face_component[:, side]
        ok = c >= 0
        np.logical_or.at(has, c[ok], movable[faces[ok]].any(axis=1))
    lost = np.flatnonzero(~has)
    if len(lost):
        for side in (0, 1):
            c = face_component[:, side]
            sel = np.isin(c, lost)
            movable[faces[sel].ravel()] = True
    return movable


def _contact_copies(surface):
    """Vertices that share their staircase position with another (the copies of a split
    corner or edge, where labels touch), (n,) bool."""
    aff = surface.meta.get("affine")
    if aff is None:
        _, inv, cnt = np.unique(surface.staircase_vertices, axis=0, return_inverse=True, return_counts=True)
    else:
        # Staircase vertices sit on a quarter-voxel lattice (corners, mid-edges, face
        # centres): an integer key per position is exact and faster than row-unique.
        a_inv = np.linalg.inv(aff)
        q = np.round(4.0 * (surface.staircase_vertices @ a_inv[:3, :3].T + a_inv[:3, 3])).astype(np.int64)
        q -= q.min(axis=0)
        base = int(q.max()) + 1
        _, inv, cnt = np.unique((q[:, 0] * base + q[:, 1]) * base + q[:, 2], return_inverse=True, return_counts=True)
    return cnt[inv.ravel()] > 1


def _any_corner(mask, faces):
    """Faces with a vertex in ``mask``, (m,) bool (three gathers: faster than
    ``mask[faces].any(axis=1)``, the same result)."""
    return mask[faces[:, 0]] | mask[faces[:, 1]] | mask[faces[:, 2]]


def _grow(faces, mask, *, rings):
    """``mask`` grown by ``rings`` rings of face neighbours."""
    out = mask.copy()
    for _ in range(int(rings)):
        out[faces[_any_corner(out, faces)].ravel()] = True
    return out


def _around_pairs(faces, pairs, n, *, rings):
    """The vertices of the faces in ``pairs`` (face index pairs), grown by ``rings``
    rings of face neighbours, (n,) bool."""
    hit = np.zeros(n, bool)
    hit[faces[np.asarray(pairs).ravel()].ravel()] = True
    return _grow(faces, hit, rings=rings)
