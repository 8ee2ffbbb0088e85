"""Surface extraction: marching cubes on a label's binary mask, to world millimetres.

Steps, each fixing a measured trap (see ``FACTS.md`` of the project):

1. crop to the selection's bounding box with a one-voxel background margin (the
   margin also pads labels touching the volume border, so surfaces are closed);
2. scikit-image marching cubes (Lewiner) at 0.5 with ``gradient_direction='ascent'``
   so triangles face outward in voxel-index space (its triangles applied by a
   compiled pass where numba is in use: :mod:`meshsmooth.surface._marching`);
3. drop triangles emitted twice with opposite windings (they cancel);
4. split vertices where sheets meet only along an edge or at a point (voxels
   touching diagonally), so every edge has exactly two faces;
5. map vertices through the affine to world mm (RAS) and flip the winding when
   the affine's determinant is negative, so the signed volume stays positive.
"""

from __future__ import annotations

import numpy as np

from meshsmooth.core.compiled import map_in_threads, numba_selected
from meshsmooth.core.errors import EmptyLabelError
from meshsmooth.core.labels import resolve_selection
from meshsmooth.core.mesh import Mesh, topology_report, unique_rows
from meshsmooth.core.volume import LabelVolume, crop_to_labels, require_label_volume, select_labels

__all__ = [
    "extract_surface",
    "extract_surfaces",
    "copy_mesh",
    "mask_surface_ijk",
    "split_nonmanifold",
    "remove_cancelling_faces",
]


def _pack_rows(rows: np.ndarray):
    """One int64 key per row of small non-negative ints (row order kept), or None on overflow."""
    base = int(rows.max()) + 1 if rows.size else 1
    if base ** rows.shape[1] >= 2**62:
        return None
    key = rows[:, 0].astype(np.int64)
    for j in range(1, rows.shape[1]):
        key = key * base + rows[:, j]
    return key


def remove_cancelling_faces(faces: np.ndarray, *, backend: str = "auto") -> np.ndarray:
    """Drop pairs of faces on the same three vertices with opposite windings.

    Exact duplicates with the same winding keep one copy; degenerate faces
    (a repeated vertex) are dropped. Faces keep their order.

    ``backend`` ({"auto", "numba", "numpy"}): ``"auto"`` groups faces in a compiled
    pass over the faces of each smallest vertex where numba is in use, else by
    sorting packed vertex triples. Both keep the same faces.
    """
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) == 0:
        return faces
    ok = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    faces = faces[ok] if not ok.all() else faces
    if len(faces) == 0:
        return faces
    if numba_selected(backend) and faces.min() >= 0:
        from meshsmooth.metrics.kernels import cancelling_keep

        fc = np.ascontiguousarray(faces)
        keep = cancelling_keep(fc, int(fc.max()) + 1)
        return faces if keep.all() else faces[keep]
    key = np.sort(faces, axis=1)
    packed = _pack_rows(key)
    # Repeated triangles are rare: find them with one (unstable, fast) sort of packed
    # keys and work on those faces only.
    if packed is None:
        _, inv, counts = unique_rows(key, return_inverse=True, return_counts=True)
        dup = np.flatnonzero(counts[inv] > 1)
        group = inv[dup]
    else:
        sk = np.sort(packed)
        repeated = np.unique(sk[1:][sk[1:] == sk[:-1]])
        if len(repeated) == 0:
            return faces
        pos = np.minimum(np.searchsorted(repeated, packed), len(repeated) - 1)
        dup = np.flatnonzero(repeated[pos] == packed)
        group = pos[dup]
    if len(dup) == 0:
        return faces
    keep = np.ones(len(faces), dtype=bool)
    keep[dup] = False
    # Winding relative to the sorted order: a rotation of (x < y < z) is "even".
    a, b, c = faces[dup].T
    even = ((a < b).astype(np.int8) + (b < c) + (c < a)) == 2
    net = np.bincount(group, weights=np.where(even, 1.0, -1.0))
    # Among repeated triangles keep one face of the winding in the majority, if any.
    pick = ((net[group] > 0) & even) | ((net[group] < 0) & ~even)
    cand, cand_group = dup[pick], group[pick]
    _, first = np.unique(cand_group, return_index=True)
    keep[cand[first]] = True
    return faces[keep]


def split_nonmanifold(vertices: np.ndarray, faces: np.ndarray, *, backend: str = "auto"):
    """Split vertices so that faces meet only across consistently oriented manifold edges.

    Face corners around a vertex are grouped into fans joined across edges that
    have exactly two faces with opposite directions; each fan gets its own copy
    of the vertex. Sheets that touched along an edge (four faces on it) or at a
    point then become separate, each closed. Unused vertices are dropped.
    Output vertices are numbered by the first face corner that uses them.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int
    backend : {"auto", "numba", "numpy"}, default: "auto"
        ``"auto"``: a compiled pass over each vertex's corners where numba imports
        and no face repeats a vertex, else a connected-components pass over the
        corner graph (scipy). Both give the same arrays.

    Returns
    -------
    vertices : (n', 3) float
    faces : (m, 3) int
    source : (n',) int
        Index of the input vertex each output vertex copies.
    """
    use_numba = numba_selected(backend)
    faces = np.asarray(faces, dtype=np.int64)
    m = len(faces)
    if m == 0:
        return np.zeros((0, 3)), faces, np.zeros(0, np.int64)
    if (
        use_numba
        and faces.min() >= 0
        and not np.any((faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2]))
    ):
        from meshsmooth.metrics.kernels import split_fans

        fc = np.ascontiguousarray(faces)
        new_faces, source = split_fans(fc, int(fc.max()) + 1)
        return np.asarray(vertices)[source], new_faces, source
    return _split_nonmanifold_scipy(vertices, faces)


def _split_nonmanifold_scipy(vertices, faces):
    """The corner-graph connected components behind :func:`split_nonmanifold`."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    m = len(faces)
    corner_vertex = faces.ravel()
    c0 = np.arange(3 * m)
    # Corner at the end of half-edge c0 -> c1: the next corner of the same face.
    c1 = (c0.reshape(m, 3)[:, [1, 2, 0]]).ravel()
    a, b = corner_vertex, corner_vertex[c1]
    n = int(corner_vertex.max()) + 1
    key = np.minimum(a, b) * n + np.maximum(a, b)
    shift = (3 * m - 1).bit_length()
    if int(key.max()) < 2 ** (62 - shift):
        # A stable argsort of the edge keys, as one fast sort of (key, index) packed in int64.
        packed = np.sort((key << shift) | c0)
        order = packed & ((1 << shift) - 1)
        ks = packed >> shift
    else:
        order = np.argsort(key, kind="stable")
        ks = key[order]
    starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    sizes = np.diff(np.r_[starts, len(ks)])
    pair = starts[sizes == 2]
    h1, h2 = order[pair], order[pair + 1]
    opposite = (a[h1] == b[h2]) & (b[h1] == a[h2])
    h1, h2 = h1[opposite], h2[opposite]
    rows = np.concatenate([c0[h1], c1[h1]])
    cols = np.concatenate([c1[h2], c0[h2]])
    g = coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(3 * m, 3 * m))
    _, comp = connected_components(g, directed=False)
    new_faces = comp.reshape(m, 3).astype(np.int64)
    source = np.zeros(comp.max() + 1, dtype=np.int64)
    source[comp] = corner_vertex
    return np.asarray(vertices)[source], new_faces, source


def mask_surface_ijk(mask: np.ndarray):
    """Closed, outward marching-cubes surface of a boolean mask, in voxel indices.

    The mask must already carry a background margin on every side.

    Returns
    -------
    vertices : (n, 3) float
        Voxel-index coordinates (ijk; voxel centres at integers).
    faces : (m, 3) int
        Counter-clockwise seen from outside in ijk space (positive signed volume
        for a right-handed ijk frame).
    """
    verts = None
    if numba_selected("auto"):
        # scikit-image's triangles from a compiled pass (2.5-3.4x faster on the BraTS
        # labels, and it releases the GIL); see meshsmooth.surface._marching.
        from meshsmooth.surface._marching import MAX_VOXELS, marching_cubes_mask

        if mask.size <= MAX_VOXELS:
            verts, faces = marching_cubes_mask(mask)
    if verts is None:
        from skimage.measure import marching_cubes

        # On a 0/1 volume at level 0.5 every vertex is the midpoint of its own cube
        # edge (or a cube's centre), so no two vertices coincide and skimage's
        # degenerate-face pass (merging equal vertices, 30% of the call) has nothing
        # to do; faces with a repeated vertex index would be dropped by
        # remove_cancelling_faces anyway.
        verts, faces, _, _ = marching_cubes(
            mask.astype(np.float32), level=0.5, gradient_direction="ascent", allow_degenerate=True
        )
    faces = remove_cancelling_faces(faces)
    verts, faces, _ = split_nonmanifold(verts.astype(np.float64), faces)
    return verts, faces


def extract_surface(volume: LabelVolume, labels=None, *, name: str | None = None, schema=None) -> Mesh:
    """Marching-cubes surface of the union of ``labels``, in world millimetres (RAS).

    Parameters
    ----------
    volume : LabelVolume
    labels : int, str, or sequence of int/str, optional
        Label values, label names or a region name (``"whole_tumor"``); default
        every non-zero label (their union).
    name : str, optional
        Name of the mesh; default from the selection.
    schema : meshsmooth.core.labels.Schema, optional
        For resolving names; default detected.

    Returns
    -------
    Mesh
        Watertight (unless reported otherwise in ``meta['topology']``), outward,
        vertices in world mm. ``meta`` holds ``labels``, ``voxel_count``,
        ``voxel_volume_mm3`` and ``voxel_truth_mm3`` (voxel count x voxel volume).
    """
    volume = require_label_volume(volume)

    if labels is None:
        values = volume.present_labels
        mesh_name = name or "foreground"
    else:
        sel = resolve_selection(volume, labels, schema=schema)
        values = sorted({v for vals in sel.values() for v in vals})
        mesh_name = name or "_".join(sel.keys())
    if not values:
        raise EmptyLabelError("the volume has no foreground labels to mesh")
    cropped = crop_to_labels(volume, values, margin=1)
    mask = select_labels(cropped.labels, values)
    nvox = int(np.count_nonzero(mask))
    verts_ijk, faces = mask_surface_ijk(mask)
    vertices = cropped.voxel_to_world(verts_ijk)
    if np.linalg.det(volume.affine[:3, :3]) < 0:
        faces = faces[:, ::-1].copy()
    topo = topology_report(faces, len(vertices))
    return Mesh(
        vertices,
        faces,
        name=mesh_name,
        meta={
            "labels": [int(v) for v in values],
            "voxel_count": nvox,
            "voxel_volume_mm3": volume.voxel_volume,
            "voxel_truth_mm3": nvox * volume.voxel_volume,
            "topology": topo,
            "case": volume.name,
        },
    )


def extract_surfaces(volume: LabelVolume, selection=None, *, schema=None) -> dict:
    """One surface per label/region of ``selection`` (see :func:`meshsmooth.core.labels.resolve_selection`)."""
    volume = require_label_volume(volume)

    sel = resolve_selection(volume, selection, schema=schema)
    values = sorted({v for vals in sel.values() for v in vals})
    # Crop once to the selection: each label's own crop then works on a small array.
    cropped = crop_to_labels(volume, values, margin=1)
    jobs = {}  # distinct label set -> (first name, labels)
    for name, vals in sel.items():
        jobs.setdefault(frozenset(int(v) for v in vals), (name, vals))

    def build(job):
        mesh = extract_surface(cropped, job[1], name=job[0], schema=schema)
        mesh.meta["case"] = volume.name
        return mesh

    # The compiled marching cubes and mesh repairs release the GIL: two label sets at a
    # time where two cores are free (pat0001's six: 66 -> 48 ms).
    done = dict(zip(jobs, map_in_threads(build, jobs.values(), name="meshsmooth-extract")))
    out = {}
    for name, vals in sel.items():
        mesh = done[frozenset(int(v) for v in vals)]
        # A region made of one label (BraTS "enhancing_tumor" = "enhancing") is the
        # same surface: a copy rather than the same mask meshed twice.
        out[name] = mesh if mesh.name == name else copy_mesh(mesh, name=name)
    return out


def copy_mesh(mesh: Mesh, *, name: str | None = None) -> Mesh:
    """An independent copy of ``mesh`` (arrays and metadata), optionally renamed."""
    import copy

    return Mesh(
        mesh.vertices.copy(), mesh.faces.copy(), name=mesh.name if name is None else name, meta=copy.deepcopy(mesh.meta)
    )
