"""One conforming multi-label surface for all labels of a case, and its extraction.

The surface is the *cuberille* of the label map: every voxel face between two
voxels of different labels becomes a quad (split in triangles), so adjacent
labels share their interface exactly (the same vertices and faces) and each
face knows the two labels it separates. Before smoothing, every label's surface
encloses exactly its voxels (voxel count x voxel volume), single voxels included.

Non-manifold configurations are resolved so that every label's surface is
watertight (each edge in exactly two of its faces, consistently oriented):

* a lattice edge around which one label occupies two diagonal voxels (the other
  two holding other labels) is split into two edges, one per *wedge*; each copy
  gets its own mid-edge vertex and the quads using it are fanned from a new
  centre vertex. Where two labels are both diagonal at an edge, the higher label
  is kept connected across the edge (the lower one is separated);
* lattice corners are split into one vertex per fan of faces that are linked
  through shared (wedge-resolved) edges, so voxels of a label that touch only at a
  corner get separate vertices.

Smoothing (:func:`meshsmooth.multilabel.smooth.smooth_multilabel`) moves
each shared vertex once, so no gap or overlap can open between labels.

Frames: lattice and voxel coordinates are ijk of the cropped grid (voxel centres at
integer indices, corners at half-integers); :class:`MultiLabelSurface` vertices
are world millimetres (RAS) through the volume's affine.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from meshsmooth.core.errors import EmptyLabelError, LabelMapError, MeshError, ParameterError
from meshsmooth.core.mesh import Mesh
from meshsmooth.core.volume import LabelVolume, crop_to_labels, require_label_volume
from meshsmooth.multilabel.cuberille import _cuberille
from meshsmooth.multilabel.volume import label_components, signed_volumes

__all__ = [
    "MultiLabelSurface",
    "extract_multilabel_surface",
    "drop_small_components",
    "compute_component_volumes",
]


@dataclass(frozen=True)
class MultiLabelSurface:
    """A conforming triangle surface separating every pair of adjacent labels.

    Parameters
    ----------
    vertices : (n, 3) float
        Vertex positions, world millimetres (RAS).
    faces : (m, 3) int
        Triangles; the normal (counter-clockwise winding) points out of
        ``face_labels[:, 0]`` into ``face_labels[:, 1]``.
    face_labels : (m, 2) int
        The two labels each face separates (0 = background), inside label first.
    voxel_counts : dict
        ``{label: voxels}`` of the (possibly cleaned) label map the surface encloses.
    voxel_volume : float
        Volume of one voxel, mm^3.
    staircase_vertices : (n, 3) float
        Vertex positions on the voxel boundary (the unsmoothed cuberille), world mm.
        Equal to ``vertices`` straight after extraction; kept by smoothing, as the
        reference for volume targets and distance bounds.
    name : str
    meta : dict
        ``labels``, ``dropped_components`` (list of dicts), ``split_edges``,
        ``split_corners``, ``crop_offset``, ``affine`` (of the cropped grid) and, after
        smoothing, its parameters and volume-correction residuals.
    staircase_faces : (m, 3) int, optional
        Triangles of the voxel-boundary surface on ``staircase_vertices`` (row ``i``
        separates ``face_labels[i]``, wound the same way as ``faces[i]``). Default
        ``faces``; smoothing with edge flips changes ``faces`` and keeps these.
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_labels: np.ndarray
    voxel_counts: dict
    voxel_volume: float
    staircase_vertices: np.ndarray
    name: str = "multilabel"
    meta: dict = field(default_factory=dict)
    staircase_faces: np.ndarray | None = None

    def __post_init__(self):
        v = np.asarray(self.vertices, dtype=np.float64)
        f = np.asarray(self.faces, dtype=np.int64)
        fl = np.asarray(self.face_labels, dtype=np.int64)
        s = np.asarray(self.staircase_vertices, dtype=np.float64)
        if fl.shape != (len(f), 2):
            raise MeshError(f"face_labels must have shape ({len(f)}, 2), got {fl.shape}")
        if s.shape != v.shape:
            raise MeshError(f"staircase_vertices must have shape {v.shape}, got {s.shape}")
        Mesh(v, f)  # validates shapes, finiteness and index range
        sf = f if self.staircase_faces is None else np.asarray(self.staircase_faces, dtype=np.int64)
        if sf.shape != f.shape:
            raise MeshError(f"staircase_faces must have shape {f.shape}, got {sf.shape}")
        object.__setattr__(self, "staircase_faces", sf)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        object.__setattr__(self, "face_labels", fl)
        object.__setattr__(self, "staircase_vertices", s)

    @property
    def labels(self) -> list:
        """Sorted non-zero labels that have faces."""
        u = np.unique(self.face_labels)
        return [int(x) for x in u if x != 0]

    @property
    def n_vertices(self) -> int:
        return int(len(self.vertices))

    @property
    def n_faces(self) -> int:
        return int(len(self.faces))

    def with_vertices(self, vertices: np.ndarray, **meta) -> MultiLabelSurface:
        """Return a new surface with the same faces and new vertex positions (world mm)."""
        return replace(self, vertices=np.asarray(vertices, dtype=np.float64), meta={**self.meta, **meta})

    def region_faces(self, labels, *, staircase: bool = False) -> tuple:
        """Faces bounding the union of ``labels``, oriented outward from it.

        Parameters
        ----------
        labels : int or sequence of int
        staircase : bool, default: False
            Take the rows of :attr:`staircase_faces` (the voxel-boundary
            triangulation) instead of :attr:`faces`.

        Returns
        -------
        faces : (k, 3) int
            Triangles indexing :attr:`vertices`, normals pointing out of the region.
        index : (k,) int
            Their rows in :attr:`faces`.
        """
        region = _as_label_list(labels, name="labels")
        idx = self._region_rows(region)
        f = (self.staircase_faces if staircase else self.faces)[idx]  # a new array
        # Reverse the faces whose first label is outside: (a, b, c) -> (c, b, a).
        flip = ~_in_region(self.face_labels[idx, 0], region)
        first = f[:, 0].copy()
        np.copyto(f[:, 0], f[:, 2], where=flip)
        np.copyto(f[:, 2], first, where=flip)
        return f, idx

    def _rows_by_label(self) -> tuple:
        """Rows of :attr:`face_labels` by label, ``(values, starts, rows)``: the rows with
        label ``values[i]`` on a side are ``rows[starts[i]:starts[i + 1]]`` (those with it
        on side 0, then those with it on side 1, each ascending). Built once per surface
        object (its faces' labels never change), so cutting each of many labels from it
        reads only that label's rows instead of every face."""
        got = self.__dict__.get("_label_rows")
        if got is None:
            fl = self.face_labels
            m = len(fl)
            flat = fl.T.ravel()  # side 0 of every row, then side 1
            if m and (flat.min() < 0 or flat.max() > _MAX_LABEL_TABLE):
                values, rank = np.unique(flat, return_inverse=True)
            else:
                counts = np.bincount(flat) if m else np.zeros(0, np.int64)
                values = np.flatnonzero(counts)
                lut = np.zeros(len(counts), np.int64)
                lut[values] = np.arange(len(values))
                rank = lut[flat]
            # Radix sort of small keys; stable, so each label's rows keep their order.
            rank = rank.astype(np.uint16 if len(values) <= 1 << 16 else np.int64)
            order = np.argsort(rank, kind="stable")
            starts = np.searchsorted(rank[order], np.arange(len(values) + 1))
            got = (values.astype(np.int64), starts, order % m if m else order)
            object.__setattr__(self, "_label_rows", got)
        return got

    def _region_rows(self, region: list) -> np.ndarray:
        """Ascending rows of the faces with exactly one side in ``region`` (sorted
        non-zero labels): ``np.flatnonzero(inside[:, 0] ^ inside[:, 1])``."""
        values, starts, rows = self._rows_by_label()
        pos = np.searchsorted(values, region)
        parts = [rows[starts[p] : starts[p + 1]] for p, r in zip(pos, region) if p < len(values) and values[p] == r]
        if not parts:
            return np.zeros(0, np.int64)
        idx = np.sort(np.concatenate(parts), kind="stable")
        if len(parts) > 1:
            # A face between two labels of the region is listed twice (once per label): drop it.
            twice = np.zeros(len(idx) + 1, bool)
            twice[1:-1] = idx[1:] == idx[:-1]
            idx = idx[~(twice[1:] | twice[:-1])]
        return idx

    def region_mesh(self, labels, *, name: str | None = None, staircase: bool = False) -> Mesh:
        """Closed, outward surface of the union of ``labels`` as a :class:`Mesh`.

        Faces between two labels both inside the region are dropped; the others
        are reoriented so their normals point out of the region. Vertices are
        compacted (only those used), world mm (RAS).

        Parameters
        ----------
        labels : int or sequence of int
            Label values forming the region (e.g. ``[1, 3, 4]`` for a tumour core).
        name : str, optional
            Default ``"label_<k>"`` for one label, ``"region_<a>_<b>..."`` otherwise.
        staircase : bool, default: False
            Use the unsmoothed voxel-boundary positions.

        Raises
        ------
        EmptyLabelError
            None of ``labels`` has faces on this surface.
        """
        region = _as_label_list(labels, name="labels")
        f, idx = self.region_faces(region, staircase=staircase)
        if len(f) == 0:
            raise EmptyLabelError(f"labels {region} have no faces on this surface; labels present: {self.labels}")
        used, faces = _compact(f, self.n_vertices)
        pos = self.staircase_vertices[used] if staircase else self.vertices[used]
        vindex = used
        n_split = 0
        if len(region) > 1:
            # Two labels of a region can touch diagonally across an edge whose other
            # two voxels are outside: split such edges for the region alone.
            rows = self.face_labels[idx]
            inside_label = np.where(_in_region(rows[:, 0], region), rows[:, 0], rows[:, 1])
            faces, pos, n_split = _split_region_edges(faces, pos, self.staircase_vertices[used], inside_label)
            vindex = np.concatenate([used, np.full(len(pos) - len(used), -1, np.int64)])
        if name is None:
            name = f"label_{region[0]}" if len(region) == 1 else "region_" + "_".join(map(str, region))
        count = int(sum(self.voxel_counts.get(v, 0) for v in region))
        meta = {
            "labels": region,
            "voxel_count": count,
            "voxel_volume_mm3": float(self.voxel_volume),
            "voxel_truth_mm3": count * float(self.voxel_volume),
            "multilabel_vertex_index": vindex,
            "multilabel_face_index": idx,
            "region_split_edges": n_split,
        }
        return Mesh(pos, faces, name=name, meta=meta)

    def label_mesh(self, label: int, *, name: str | None = None, staircase: bool = False) -> Mesh:
        """Closed, outward surface of one label (see :meth:`region_mesh`)."""
        return self.region_mesh([label], name=name, staircase=staircase)


#: Largest label value indexed through a dense table (above it, by sorting).
_MAX_LABEL_TABLE = 1 << 20


def _in_region(face_labels: np.ndarray, region: list) -> np.ndarray:
    """``np.isin(face_labels, region)``, by a lookup table over the label values where none is negative."""
    if face_labels.size == 0 or face_labels.min() < 0 or min(region) < 0:
        return np.isin(face_labels, region)
    lut = np.zeros(max(int(face_labels.max()), max(region)) + 1, bool)
    lut[region] = True
    return lut[face_labels]


def _compact(faces: np.ndarray, n_vertices: int) -> tuple:
    """The vertices ``faces`` use, ascending, and ``faces`` re-indexed into them:
    ``np.unique(faces, return_inverse=True)`` by marking instead of sorting."""
    mark = np.zeros(n_vertices, bool)
    mark[faces.ravel()] = True
    used = np.flatnonzero(mark)
    new_index = np.cumsum(mark) - 1
    return used, new_index[faces]


#: Offset of the two mid-edge vertices of a split region edge from the midpoint, as a
#: fraction of the edge (~1e-3 mm on 1 mm voxels: far above float32's resolution in STL).
_MID_EDGE_OFFSET = 1e-3


def _split_region_edges(faces, pos, stair, inside_label=None):
    """Make a region's surface edge-manifold where it has edges with four faces.

    At such an edge two faces run a->b and two b->a. Each a->b face is paired
    with the b->a face next to it around the edge, on the side of the lower-index
    quadrant (a fixed rule on the axis-aligned staircase directions), and each
    pair gets its own mid-edge vertex; the faces are split there (planar, so
    areas and volumes are unchanged). The two vertices lie on the edge at distinct
    points (``_MID_EDGE_OFFSET`` either side of the midpoint) so the surface stays
    edge-manifold when a file format drops the vertex indices. ``inside_label``
    (k,) int, optional: the region label on each face's inside, to pair the faces
    of each touching label where the angular rule pairs two faces of one direction
    (after edge flips).

    Returns
    -------
    faces : (k, 3) int, pos : (p, 3) float, n_split : int
    """
    if len(faces) == 0:
        return faces, pos, 0
    n = len(pos)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1])
    # Edges of a closed region surface have two faces or four (four voxels meet at a
    # lattice edge), never more: find the keys seen four times in one (vectorised)
    # sort, then their occurrences.
    sk = np.sort(key)
    bad = np.unique(sk[3:][sk[3:] == sk[:-3]])
    if len(bad) == 0:
        return faces, pos, 0
    m = len(faces)
    occ = np.flatnonzero(np.isin(key, bad))  # half-edge occurrences on bad edges
    occ = occ[np.argsort(key[occ], kind="stable")].reshape(-1, 4)
    face_of = occ % m
    local = occ // m  # the edge runs local -> local + 1 in that face
    a = faces[face_of, local]
    b = faces[face_of, (local + 1) % 3]
    c = faces[face_of, (local + 2) % 3]
    lo = np.minimum(a, b)
    hi = np.maximum(a, b)
    forward = a == lo[:, :1]
    axis = stair[hi[:, 0]] - stair[lo[:, 0]]
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    d = stair[c] - stair[lo]
    d -= np.einsum("ijk,ik->ij", d, axis)[:, :, None] * axis[:, None, :]
    ref = np.cross(axis, [0.0, 0.0, 1.0])
    small = np.linalg.norm(ref, axis=1) < 0.5
    ref[small] = np.cross(axis[small], [1.0, 0.0, 0.0])
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    ref2 = np.cross(axis, ref)
    ang = np.arctan2(np.einsum("ijk,ik->ij", d, ref2), np.einsum("ijk,ik->ij", d, ref))
    order = np.argsort(ang, axis=1, kind="stable")
    fwd_sorted = np.take_along_axis(forward, order, axis=1)
    # Rotate so a forward face comes first; faces then alternate around the edge.
    start = np.where(fwd_sorted[:, 0], 0, 1)
    rot = (start[:, None] + np.arange(4)[None, :]) % 4
    order = np.take_along_axis(order, rot, axis=1)
    group = np.empty_like(order)
    rows = np.arange(len(order))[:, None]
    group[rows, order] = np.array([0, 0, 1, 1])[None, :]
    if inside_label is not None:
        # Each pair must be one face a->b and one b->a. The angular rule gives that on
        # the voxel-boundary triangulation; after edge flips a face at the edge can
        # have its third vertex across a step, where the angle misplaces it. Such rows
        # pair each touching label's two faces (its wedge) instead.
        bad = ((forward & (group == 0)).sum(axis=1) != 1) | ((forward & (group == 1)).sum(axis=1) != 1)
        lab = inside_label[face_of]
        by_label = (lab != lab[:, :1]).astype(group.dtype)
        two_each = (
            (by_label.sum(axis=1) == 2)
            & ((forward & (by_label == 0)).sum(axis=1) == 1)
            & ((forward & (by_label == 1)).sum(axis=1) == 1)
        )
        fix = bad & two_each
        group[fix] = by_label[fix]
    nb = len(bad)
    mid = n + 2 * np.arange(nb)[:, None] + group  # (nb, 4)
    new_pos = np.empty((2 * nb, 3))
    mp = 0.5 * (pos[lo[:, 0]] + pos[hi[:, 0]])
    # The two mid-edge vertices sit on the edge a thousandth of its length either side
    # of its midpoint, not both on it: still planar splits (areas and volumes as
    # before), but at distinct positions, so a reader that welds vertices by position
    # (every STL reader) keeps the two pairs apart and the surface edge-manifold.
    half = _MID_EDGE_OFFSET * (pos[hi[:, 0]] - pos[lo[:, 0]])
    new_pos[0::2] = mp + half
    new_pos[1::2] = mp - half
    # A face may carry more than one split edge: split the faces one edge at a time.
    out = faces.tolist()
    pending = {}
    for r in range(nb):
        for k in range(4):
            pending.setdefault(int(face_of[r, k]), []).append((int(a[r, k]), int(b[r, k]), int(mid[r, k])))
    extra = []
    for fi, splits in pending.items():
        tris = [tuple(out[fi])]
        for ea, eb, em in splits:
            nxt = []
            for t in tris:
                for j in range(3):
                    if t[j] == ea and t[(j + 1) % 3] == eb:
                        oc = t[(j + 2) % 3]
                        nxt += [(ea, em, oc), (em, eb, oc)]
                        break
                else:
                    nxt.append(t)
            tris = nxt
        out[fi] = tris[0]
        extra += tris[1:]
    faces = np.array(out + extra, dtype=np.int64).reshape(-1, 3)
    return faces, np.concatenate([pos, new_pos]), int(nb)


def _as_label_list(labels, *, name: str) -> list:
    if isinstance(labels, (int, np.integer)):
        labels = [labels]
    try:
        vals = [int(x) for x in labels]
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be an int or a sequence of ints, got {labels!r}") from None
    if any(int(x) != x for x in labels):
        raise ParameterError(f"{name} must be integers, got {list(labels)!r}")
    if not vals:
        raise ParameterError(f"{name} must not be empty")
    if 0 in vals:
        raise ParameterError(f"{name} must be foreground labels (non-zero), got {vals}")
    return sorted(set(vals))


# ----------------------------------------------------------------------------
# Small components
# ----------------------------------------------------------------------------


def drop_small_components(labels: np.ndarray, min_voxels: int) -> tuple:
    """Relabel connected components of fewer than ``min_voxels`` voxels.

    Components are 6-connected per label. A dropped component takes the most
    frequent label among the voxels face-adjacent to it (background when it
    touches only background), so a speck of one label inside another does not
    become a hole. Relabelling can leave a new small component (a one-voxel hole of
    a dropped speck, relabelled with it in one pass, takes the speck's label while the
    speck takes its surroundings'), so passes repeat on the result until none is
    left; a component next to one relabelled in the same pass waits for the next (at
    most ``_DROP_PASSES``; on BraTS pat0001, components under 5 voxels: 491 in all).

    Parameters
    ----------
    labels : (i, j, k) int
        Label map (not modified).
    min_voxels : int
        Components strictly smaller are dropped; 0 or 1 keeps everything.

    Returns
    -------
    cleaned : (i, j, k) int
        A new label map.
    dropped : list of dict
        One per dropped component: ``label``, ``voxels``, ``relabelled_to``,
        ``first_voxel_ijk`` (voxel index of its first voxel in C order).
    """
    if int(min_voxels) != min_voxels or min_voxels < 0:
        raise ParameterError(f"min_component_voxels must be an integer >= 0, got {min_voxels!r}")
    out = np.array(labels, copy=True)
    dropped = []
    if min_voxels <= 1:
        return out, dropped
    only = None
    for _ in range(_DROP_PASSES):
        only = _drop_pass(out.copy(), out, int(min_voxels), dropped, only)
        if not only:
            break
    return out, dropped


#: Most relabelling passes of :func:`drop_small_components`. Each relabelling merges a
#: component into a neighbouring one or the background, so the components only get
#: fewer and the passes end; on noisy 4-16 voxel maps (up to 6 labels, 2-29 voxels)
#: 3,000 of 3,000 ended within it.
_DROP_PASSES = 64


def _drop_pass(labels, out, min_voxels, dropped, only=None):
    """One pass of :func:`drop_small_components` over the labels ``only`` (default all):
    relabel, in ``out``, the components of ``labels`` under ``min_voxels`` voxels whose
    neighbourhood no earlier relabelling of this pass has changed (the others wait for
    the next pass, from fresh components: relabelled at once, two specks side by side
    could swap labels for ever); append them to ``dropped``. Returns the labels the next
    pass must look at again (empty: none under ``min_voxels`` is left)."""
    from scipy import ndimage

    struct = ndimage.generate_binary_structure(3, 1)
    changed = np.zeros(labels.shape, bool)
    dirty = set()
    values = [int(x) for x in np.unique(labels) if x != 0]
    for lab in values if only is None else [v for v in values if v in only]:
        comp, n = ndimage.label(labels == lab, structure=struct)
        if n == 0:
            continue
        sizes = np.bincount(comp.ravel(), minlength=n + 1)
        small = np.flatnonzero(sizes[1:] < min_voxels) + 1
        if len(small) == 0:
            continue
        objs = ndimage.find_objects(comp)
        for c in small:
            sl = tuple(slice(max(s.start - 1, 0), s.stop + 1) for s in objs[c - 1])
            m = comp[sl] == c
            ring = ndimage.binary_dilation(m, structure=struct) & ~m
            if changed[sl][ring | m].any():
                dirty.add(lab)
                continue
            around = labels[sl][ring]
            around = around[around != lab]
            if around.size:
                vals, cnt = np.unique(around, return_counts=True)
                # Ties go to the larger label, as in meshsmooth.core.volume.coarsen.
                new = int(vals[np.flatnonzero(cnt == cnt.max())[-1]])
            else:
                new = 0
            out[sl][m] = new
            changed[sl][m] = True
            dirty.update((lab, new))
            first = np.argwhere(m)[0] + np.array([s.start for s in sl])
            dropped.append(
                {
                    "label": lab,
                    "voxels": int(sizes[c]),
                    "relabelled_to": new,
                    "first_voxel_ijk": tuple(int(x) for x in first),
                }
            )
    dirty.discard(0)
    return dirty


# ----------------------------------------------------------------------------
def extract_multilabel_surface(
    volume: LabelVolume, labels=None, *, min_component_voxels: int = 0, name: str | None = None
) -> MultiLabelSurface:
    """Extract one conforming surface for all labels of ``volume``.

    Parameters
    ----------
    volume : LabelVolume
        Integer label map and its voxel-to-world affine (any orientation,
        negative determinant included).
    labels : sequence of int, optional
        Labels to mesh; the others are treated as background. Default: every
        non-zero label present.
    min_component_voxels : int, default: 0
        Drop (relabel to the surrounding label, see :func:`drop_small_components`)
        6-connected components of fewer voxels; 0 keeps everything, single voxels
        included. Dropped components are listed in ``meta['dropped_components']``.
    name : str, optional
        Default: the volume's name.

    Returns
    -------
    MultiLabelSurface
        Vertices in world mm (RAS); each label's surface (:meth:`~MultiLabelSurface.label_mesh`)
        is watertight, outward, and encloses exactly its voxel volume.

    Raises
    ------
    EmptyLabelError
        A requested label is absent, or nothing is left to mesh.
    ParameterError
        ``labels`` or ``min_component_voxels`` is malformed.
    """
    volume = require_label_volume(volume)
    present = volume.present_labels
    if present and present[0] < 0:
        raise LabelMapError(f"labels must be >= 0 (0 = background) for multi-label meshing, got {present[0]}")
    if labels is None:
        sel = present
        if not sel:
            raise EmptyLabelError("the label map has no foreground (every voxel is 0)")
    else:
        sel = _as_label_list(labels, name="labels")
        missing = [v for v in sel if v not in present]
        if missing:
            raise EmptyLabelError(f"labels {missing} are not in the volume; labels present: {present}")
    # Crop first (one pass over the full map), then work on the small box.
    cropped = crop_to_labels(volume, None if labels is None else sel, margin=1)
    box = cropped.labels
    lab = (box if labels is None else np.where(np.isin(box, sel), box, 0)).astype(np.int32)
    lab, dropped = drop_small_components(lab, min_component_voxels)
    if not lab.any():
        raise EmptyLabelError(
            f"every component of labels {sel} is smaller than min_component_voxels="
            f"{min_component_voxels}; nothing is left to mesh"
        )
    # Report voxel indices in the input volume, not in the crop box.
    shift = np.asarray(cropped.meta.get("crop_offset", (0, 0, 0))) - np.asarray(
        volume.meta.get("crop_offset", (0, 0, 0))
    )
    for item in dropped:
        item["first_voxel_ijk"] = tuple(int(x) for x in np.asarray(item["first_voxel_ijk"]) + shift)
    if dropped:
        cropped = crop_to_labels(cropped.with_labels(lab), margin=1)
        lab = cropped.labels
    grid = lab
    verts_ijk, tris, tri_labels, info = _cuberille(grid)
    aff = cropped.affine
    verts = verts_ijk @ aff[:3, :3].T + aff[:3, 3]
    if np.linalg.det(aff[:3, :3]) < 0:
        # A mirroring affine reverses the winding seen in world space.
        tris = tris[:, ::-1].copy()
    vals, counts = np.unique(grid, return_counts=True)
    voxel_counts = {int(v): int(c) for v, c in zip(vals, counts) if v != 0}
    meta = {
        "labels": [int(v) for v in voxel_counts],
        "dropped_components": dropped,
        "min_component_voxels": int(min_component_voxels),
        "crop_offset": cropped.meta.get("crop_offset"),
        "affine": aff,
        **info,
    }
    return MultiLabelSurface(
        verts, tris, tri_labels, voxel_counts, volume.voxel_volume, verts.copy(), name=name or volume.name, meta=meta
    )


def compute_component_volumes(surface: MultiLabelSurface, *, staircase: bool = False) -> dict:
    """Signed volume (mm^3) of every connected component of every label's surface.

    Components are those of each label's closed surface (faces linked through
    shared vertices): an outer shell has positive volume, a cavity's shell negative.

    Returns
    -------
    dict
        ``component_label`` (c,) int, ``volume`` (c,) float mm^3, and
        ``face_component`` (m, 2) int: the component of each face for its first
        and second label (-1 for background).
    """
    comp = label_components(surface.faces, surface.face_labels, surface.n_vertices)
    pos = surface.staircase_vertices if staircase else surface.vertices
    faces = surface.staircase_faces if staircase else surface.faces
    vol = signed_volumes(pos, faces, comp["face_component"], comp["n_components"])
    return {"component_label": comp["component_label"], "volume": vol, "face_component": comp["face_component"]}
