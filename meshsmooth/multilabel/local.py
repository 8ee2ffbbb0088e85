"""What a local repair touches: the faces near a change, the volumes it changes, and the
correction of only the components it touches.

The crossing repair (:mod:`meshsmooth.multilabel.crossings`) and the sliver mending
(:mod:`meshsmooth.multilabel.slivers`) change a few vertices and faces at a time, many
times over. Each try here costs what it touches, not the size of the surface:

- :class:`_Incidence`: the faces at each vertex, kept valid while edge flips change
  rows, so growing a neighbourhood by rings reads only the faces there;
- :class:`_FaceGrid`: a uniform grid over the face bounding boxes, built once; faces
  whose vertices moved since are marked and looked up at their positions of the
  moment, so the crossing search after a change tests only the faces in the cells the
  changed faces reach;
- :class:`_VolumeLedger`: every component's enclosed volume, updated by the faces a
  change touches (the volume terms of the other faces do not change);
- :func:`_correct_local`: the volume correction of the components a change touches,
  solved on the faces whose volume terms can move, the rest of their volume a constant.

Frames: world millimetres; volumes mm^3.
"""

from __future__ import annotations

import numpy as np

from meshsmooth.multilabel.volume import _component_points, _correct

# A face whose box spans more grid cells than this is kept on a list of its own, returned by
# every query; the grid has at most _MAX_CELLS_PER_FACE cells per face.
_MAX_FACE_CELLS = 64
_MAX_CELLS_PER_FACE = 8


def _distinct(idx, size):
    """The distinct values of ``idx`` (int, in ``[0, size)``), sorted: by a mask where they
    are many (a scan of ``size`` booleans costs less than sorting them), else by sorting."""
    if len(idx) * 32 < size:
        return np.unique(idx)
    mask = np.zeros(size, bool)
    mask[idx] = True
    return np.flatnonzero(mask)


def _gather_ranges(ptr, rows):
    """Positions ``ptr[r] .. ptr[r + 1] - 1`` for every ``r`` in ``rows``, concatenated (int64)."""
    starts = ptr[rows]
    lens = ptr[rows + 1] - starts
    total = int(lens.sum())
    if not total:
        return np.zeros(0, np.int64)
    return np.repeat(starts - np.cumsum(lens) + lens, lens) + np.arange(total)


class _Incidence:
    """The faces at each vertex of a mesh whose rows change only by edge flips.

    Built once from ``faces`` (m, 3) for ``n`` vertices. Rows that differ from the
    built ones are recorded with :meth:`follow` (recording a row that did not change
    is harmless); the faces of any later version of the rows are then found from the
    built incidence plus those rows, each kept only where it holds one of the vertices.
    """

    def __init__(self, faces, n):
        from meshsmooth.multilabel._kernels.local import face_incidence

        self.n = int(n)
        self.ptr, self.face_of = face_incidence(faces, self.n)
        self.rows = np.zeros(0, np.int64)

    def follow(self, rows):
        """Record that rows ``rows`` (int) may differ from the built faces."""
        rows = np.asarray(rows, np.int64)
        if len(rows):
            self.rows = np.union1d(self.rows, rows)

    def faces_at(self, verts, faces):
        """Sorted indices of the rows of ``faces`` with a vertex in ``verts`` (int indices)."""
        verts = np.asarray(verts, np.int64)
        if not len(verts):
            return np.zeros(0, np.int64)
        cand = _distinct(np.concatenate([self.face_of[_gather_ranges(self.ptr, verts)], self.rows]), len(faces))
        mask = np.zeros(self.n, bool)
        mask[verts] = True
        f = faces[cand]
        return cand[mask[f[:, 0]] | mask[f[:, 1]] | mask[f[:, 2]]]

    def grow(self, verts, faces, rings):
        """``verts`` (int indices) grown by ``rings`` rings of face neighbours in ``faces``:
        sorted indices, the vertices :func:`meshsmooth.multilabel.topology._grow` marks."""
        out = _distinct(np.asarray(verts, np.int64), self.n)
        for _ in range(int(rings)):
            out = _distinct(np.concatenate([out, faces[self.faces_at(out, faces)].ravel()]), self.n)
        return out


def _boxes(y, faces):
    """Bounding boxes ``(lo, hi)`` (k, 3) of the triangles ``faces`` at positions ``y``."""
    a, b, c = y[faces[:, 0]], y[faces[:, 1]], y[faces[:, 2]]
    return np.minimum(np.minimum(a, b), c), np.maximum(np.maximum(a, b), c)


class _FaceGrid:
    """A dense uniform grid over the bounding boxes of a mesh's faces, for finding the
    faces whose boxes can overlap those of a few changed faces.

    Each face is listed in every cell its box overlaps at the positions the grid was
    built at (cells twice the median box extent, coarser where the grid would exceed
    ``_MAX_CELLS_PER_FACE`` cells a face; boxes beyond the grid take its edge cells).
    Faces whose box may have changed since (their vertices moved or their row changed)
    are marked with :meth:`moved` and looked up at the positions given to :meth:`near`.
    Two boxes that overlap share a cell, so :meth:`near` returns a superset of the faces
    whose boxes overlap a changed face's.
    """

    def __init__(self, y, faces):
        from meshsmooth.multilabel._kernels.local import grid_of_faces

        self.m = len(faces)
        self.stale = np.zeros(self.m, bool)
        # The cell from every 16th face (the median's only use is the grid's resolution);
        # the extent from the vertices (a superset of the faces' boxes).
        lo, hi = _boxes(y, faces[::16])
        ext = (hi - lo).max(axis=1) if len(lo) else np.zeros(1)
        med = float(np.median(ext))
        h = 2.0 * med if med > 0 else max(float(ext.max()), 1e-9)
        self.origin = y.min(axis=0) if len(y) else np.zeros(3)
        size = np.maximum((y.max(axis=0) if len(y) else np.zeros(3)) - self.origin, 1e-9)
        cap = max(4096, _MAX_CELLS_PER_FACE * self.m)
        dims = np.floor(size / h).astype(np.int64) + 1
        while np.prod(dims) > cap:  # flat or sparse surfaces: keep the grid within budget
            h *= 1.26
            dims = np.floor(size / h).astype(np.int64) + 1
        self.h, self.dims = h, dims
        self.indptr, self.items, self.big = grid_of_faces(y, faces, self.origin, h, dims, _MAX_FACE_CELLS)

    def moved(self, rows):
        """Mark faces ``rows`` (int) as possibly moved since the grid was built."""
        self.stale[np.asarray(rows, np.int64)] = True

    def _cells(self, y, faces, idx):
        """``(face, cell)`` for every cell the boxes of faces ``idx`` at ``y`` overlap, and the
        faces of ``idx`` whose boxes span more than ``_MAX_FACE_CELLS`` cells (not listed)."""
        from meshsmooth.multilabel._kernels.local import box_cells, cells_of_boxes

        lo, hi = _boxes(y, faces[idx])
        a, b = box_cells(lo, hi, self.origin, self.h, self.dims)
        big = (b - a + 1).prod(axis=1) > _MAX_FACE_CELLS
        box, cell = cells_of_boxes(a[~big], b[~big], self.dims)
        return idx[~big][box], cell, idx[big]

    def near(self, y, faces, changed):
        """Sorted indices of the faces whose boxes at ``y`` can overlap those of the faces
        ``changed`` (int indices, themselves included)."""
        changed = np.asarray(changed, np.int64)
        self.moved(changed)
        _, want, big_c = self._cells(y, faces, changed)
        want = np.unique(want)
        hits = self.items[_gather_ranges(self.indptr, want)]
        hits = hits[~self.stale[hits]]
        s_face, s_cell, s_big = self._cells(y, faces, np.flatnonzero(self.stale))
        parts = [hits, s_face[np.isin(s_cell, want)], changed, self.big, s_big]
        if len(big_c):  # a changed face too large for the cells: every face its box can reach
            parts.append(self._overlapping(y, faces, big_c))
        return np.unique(np.concatenate(parts))

    def _overlapping(self, y, faces, idx):
        """Faces whose box at ``y`` overlaps the box of a face in ``idx``: a whole-surface
        test, for the rare faces larger than the cells."""
        lo, hi = _boxes(y, faces[idx])
        f_lo, f_hi = _boxes(y, faces)
        out = np.zeros(self.m, bool)
        for b_lo, b_hi in zip(lo, hi):
            out |= np.all((f_lo <= b_hi) & (f_hi >= b_lo), axis=1)
        return np.flatnonzero(out)


class _VolumeLedger:
    """Every component's signed enclosed volume at the positions of a repair, mm^3,
    updated from the faces a change touches.

    Each face's volume term is taken relative to a fixed point of its component
    (``origins``), so the terms of the faces a change does not touch are the same
    before and after it, and the change in a component's volume is the change in the
    terms of the touched faces.
    """

    def __init__(self, y, faces, face_component, n_components, *, volumes=None):
        from meshsmooth.multilabel._kernels.volume import component_volumes

        self.fc = face_component
        self.nc = int(n_components)
        self.origins = y[_component_points(faces, face_component, self.nc)].copy()
        # ``volumes`` (nc,), optional: the volumes at ``y``, already known.
        if volumes is None:
            volumes = component_volumes(y, faces, face_component, self.nc, origins=self.origins)
        self.volumes = volumes

    def after(self, volumes, y0, faces0, y1, faces1, rows):
        """The volumes ``volumes`` at positions ``y0`` and faces ``faces0`` moved to ``y1``,
        ``faces1``, where only the rows ``rows`` (int) have a vertex that moved or a row that
        changed."""
        from meshsmooth.multilabel._kernels.volume import component_volumes

        rows = np.asarray(rows, np.int64)
        if not len(rows) or not self.nc:
            return volumes.copy()
        fc = self.fc[rows]
        new = component_volumes(y1, faces1[rows], fc, self.nc, origins=self.origins)
        old = component_volumes(y0, faces0[rows], fc, self.nc, origins=self.origins)
        return volumes + (new - old)

    @staticmethod
    def residual(volumes, targets) -> float:
        """Largest relative volume residual ``|V - target| / |target|``; 0 without components."""
        if not len(targets):
            return 0.0
        return float(np.max(np.abs(volumes - targets) / np.maximum(np.abs(targets), 1e-12)))


def _correct_local(y, faces, fc, nc, targets, moving, near, volumes, incidence, *, steps, staircase, weights):
    """The volume correction of only the components with a face in ``near`` (int indices),
    moving only the vertices ``moving`` (int indices): ``(positions, info)``.

    ``volumes`` (nc,): every component's volume at ``y`` (a :class:`_VolumeLedger`'s).
    The Newton steps run on the faces with a vertex in ``moving`` (the only volume terms
    that change; the rest of each component's volume enters as a constant); a component
    collapsed or swollen beyond what the Newton steps start from (the rescue of
    :func:`meshsmooth.multilabel.volume._correct_once`) brings all its faces and those
    at its vertices. Raises MeshError where such a component has no vertex in
    ``moving``, as the correction of all its faces does.
    """
    held = np.unique(fc[near])
    held = held[held >= 0]
    rows = [incidence.faces_at(moving, faces)]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = volumes[held] / targets[held]
    wild = held[~((ratio >= 0.5) & (ratio <= 2.0))]  # as _rescue_collapsed's low and high
    if len(wild):
        own = np.flatnonzero(np.isin(fc[:, 0], wild) | np.isin(fc[:, 1], wild))
        rows += [own, incidence.faces_at(np.unique(faces[own]), faces)]
    rows = np.unique(np.concatenate(rows))
    remap = np.full(nc + 1, -1, np.int64)  # index -1 (background) stays -1
    remap[held] = np.arange(len(held))
    sub_fc = remap[fc[rows]]
    keep = (sub_fc[:, 0] >= 0) | (sub_fc[:, 1] >= 0)
    rows, sub_fc = rows[keep], sub_fc[keep]
    verts, inv = np.unique(faces[rows], return_inverse=True)
    movable = np.zeros(len(y), bool)
    movable[moving] = True
    z, info = _correct(
        y[verts],
        inv.reshape(-1, 3),
        sub_fc,
        targets[held],
        steps=steps,
        movable=movable[verts],
        rtol=1e-10,
        staircase=None if staircase is None else staircase[verts],
        weights=None if weights is None else weights[verts],
        base=volumes[held],
    )
    out = y.copy()
    out[verts] = z
    return out, info
