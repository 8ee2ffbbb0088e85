"""Slides of the junction curves a region splits, within the region's surface.

Where a label inside a region meets the region's surface (a one-voxel plate of
BraTS's non-enhancing label on the enhancing rim, under the tumour core's surface),
the region's surface rounds the voxel step over the curve and the curve stays at the
step's middle: the plate loses the corner the rounding cut and its neighbour inside
gains it. Correcting that along the sheets' normals dents the neighbour's surface
next to every such curve. A curve vertex moved across the region's surface, in its
tangent plane there, trades the same volume between the two labels inside without
changing the region's shape.
"""

from __future__ import annotations

import numpy as np

from meshsmooth.metrics.quality import compute_aspect_ratio
from meshsmooth.multilabel.classes import INTERFACE
from meshsmooth.multilabel.slivers import _SLIVER_AR
from meshsmooth.multilabel.topology import _any_corner, _grow
from meshsmooth.multilabel.volume import _component_points, _VolumeSystem, signed_volumes

# Newton steps and their Levenberg-Marquardt damping; the largest slide of a curve
# vertex (voxels), as a share of its edges, and its box around its voxel corner
# (half-width, voxels); rounds of undoing slides that fold triangles, before giving
# them all up; the share of a slide the interface vertices 1, 2, 3 rings away follow
# with. _SLIDE_STEPS = 0 turns the slides off.
_SLIDE_STEPS = 2
_SLIDE_DAMPING = 1.0
_SLIDE_CAP = 0.25
_SLIDE_EDGE_SHARE = 0.3
_SLIDE_BOX = 0.5
_SLIDE_UNDO_TRIES = 3
_SLIDE_RINGS = (0.7, 0.4, 0.15)


def _slide_split_curves(
    x, faces, face_labels, kinds, adjacency, sheets, regions, topo, voxel, *, anchor, to_voxels, frozen=None
):
    """Give the components back the volume they lost along the curves a region splits,
    by sliding those curves within the region's surface.

    Where the labels inside a region meet its surface, the region's surface rounds
    the voxel step over the curve, and the curve stays at the step's middle (see the
    module docstring). Moving the curve across the region's surface (in its tangent
    plane there) trades the same volume between the two labels inside without
    changing the region's shape, and leaves the sheet between them meeting the
    region's surface at a flatter angle.

    Damped Newton steps (``_SLIDE_STEPS``, Levenberg-Marquardt ``_SLIDE_DAMPING``) on
    every component's volume with only these curve vertices moving, each by at most
    ``_SLIDE_CAP`` voxels and ``_SLIDE_EDGE_SHARE`` of its edges to neighbours that do
    not follow, and within the half-voxel box around its voxel corner; the interface
    vertices up to three rings away follow by ``_SLIDE_RINGS`` of their moved
    neighbours' mean displacement, in their own tangent plane. Where that folds a
    triangle past ``_SLIVER_AR``, the slides around it are undone.
    The exact volume correction after the smoothing is still what makes every volume
    exact. ``anchor``: the positions the smoothing started from; ``to_voxels``: world
    displacements to voxel units. Returns a new array (``x`` itself where no curve
    slides).
    """
    from meshsmooth.multilabel._kernels.volume import component_volumes

    if not _SLIDE_STEPS:
        return x
    n = len(x)
    internal = sheets["internal_pair"]
    curves = (internal >= 0) & topo["movable"]
    slide = curves if frozen is None else curves & ~frozen
    if not slide.any():
        return x
    # The region's outward normal at each sliding vertex: its faces on the region's two
    # sheets (not the one inside), each wound out of the region. Only the faces at a
    # sliding vertex change while they slide.
    touch = np.flatnonzero(_any_corner(slide, faces))
    sub = faces[touch]
    nu = _region_normals(x, sub, face_labels, touch, slide, sheets, regions)
    length = np.linalg.norm(nu, axis=1)
    slide &= length > 0
    idx = np.flatnonzero(slide)
    if len(idx) == 0:
        return x
    nu = nu[idx] / length[idx, None]
    comp, targets = topo["components"], topo["targets"]
    fc, nc = comp["face_component"][touch], comp["n_components"]
    system = _VolumeSystem(sub, fc, n, nc, slide)
    scale = np.maximum(np.abs(targets), 1e-12)
    at = np.searchsorted(idx, system.slot_v)  # each slot's row among the sliding vertices
    nv = nu[at]
    start, y = x.copy(), x.copy()
    # The volumes change only through the faces at a sliding vertex. Those are no closed
    # surface, so their share is taken about points that stay put.
    fixed = x[_component_points(sub, fc, nc)]
    res0 = (
        signed_volumes(x, faces, comp["face_component"], nc)
        - targets
        - component_volumes(x, sub, fc, nc, origins=fixed)
    )
    follow = (kinds == INTERFACE) & topo["movable"]
    if frozen is not None:
        follow &= ~frozen
    cap = _slide_caps(x, idx, adjacency, follow, voxel)
    # And none leaves the half-voxel box around its voxel corner (the hold's box, Gibson's
    # cell): the curve stays as close to the voxel boundary as the Taubin steps keep it.
    u0 = (x[idx] - anchor[idx]) @ to_voxels.T
    for _ in range(_SLIDE_STEPS):
        res = res0 + component_volumes(y, sub, fc, nc, origins=fixed)
        _newton_slide(y, start, idx, res, system, scale, nv, nc, cap, u0, to_voxels)
    disp = y - start
    moved = slide.copy()
    disp[~moved] = 0.0
    moved = _follow_in_rings(disp, moved, follow, adjacency, start, faces)
    return _undo_folds(start, disp, moved, faces)


def _region_normals(x, sub, face_labels, touch, slide, sheets, regions):
    """Per vertex (n, 3), the sum of the cross products of its faces among ``sub``
    (the faces ``touch`` of the surface) on the two sheets of the region that splits
    it (not the one inside), each wound out of that region; zero off ``slide``."""
    n = len(x)
    internal, region_of = sheets["internal_pair"], sheets["split_region"]
    sub_labels = face_labels[touch]
    pid = sheets["face_pair"][touch]  # flips keep each face's labels
    member = np.zeros((len(regions), max(int(face_labels.max()), max(max(r) for r in regions)) + 1), bool)
    for r, region in enumerate(regions):
        member[r, list(region)] = True
    fv = sub.ravel()
    fi = np.repeat(np.arange(len(sub)), 3)
    sel = slide[fv] & (pid[fi] != internal[fv])
    v, f = fv[sel], fi[sel]
    fn = np.cross(x[sub[:, 1]] - x[sub[:, 0]], x[sub[:, 2]] - x[sub[:, 0]])
    out_of = np.where(member[region_of[v], sub_labels[f, 0]], 1.0, -1.0)
    nu = np.zeros((n, 3))
    np.add.at(nu, v, fn[f] * out_of[:, None])
    return nu


def _slide_caps(x, idx, adjacency, follow, voxel):
    """The largest slide of each sliding vertex ``idx`` (mm): within ``_SLIDE_CAP`` voxels
    and ``_SLIDE_EDGE_SHARE`` of its edges (those to interface neighbours, which follow by
    ``_SLIDE_RINGS[0]`` of its slide, count 1 / (1 - that) as long), so no triangle folds."""
    n = len(x)
    indptr, indices = adjacency
    deg = np.diff(indptr)[idx]
    owner = np.repeat(idx, deg)
    nbr = indices[np.repeat(indptr[idx] - np.cumsum(deg) + deg, deg) + np.arange(deg.sum())]
    keep = np.where(follow[nbr], 1.0 - _SLIDE_RINGS[0], 1.0)
    edge = np.linalg.norm(x[nbr] - x[owner], axis=1) / keep
    short = np.full(n, np.inf)
    np.minimum.at(short, owner, edge)
    return np.minimum(_SLIDE_CAP * voxel, _SLIDE_EDGE_SHARE * short[idx])


def _newton_slide(y, start, idx, res, system, scale, nv, nc, cap, u0, to_voxels):
    """One damped Newton step of the slides on the volume residuals ``res``, in place on
    ``y``: the volume gradients of the sliding vertices ``idx`` projected on their
    region's tangent plane (``nv``: the normal of each slot's vertex), each slide from
    ``start`` cut back to ``cap`` and to the half-voxel box (``u0``: the start's offset
    from the box's centre, in voxels)."""
    from scipy.sparse import diags
    from scipy.sparse.linalg import splu

    g = system.gradients(y) / scale[system.slot_c][:, None]
    # Damped by the gradients before the projection: a component whose volume the
    # slides barely change (its gradient across the region's surface, as the edema's
    # is) keeps a small multiplier instead of a large one along what is left.
    full = np.bincount(system.slot_c, weights=np.einsum("ij,ij->i", g, g), minlength=nc)
    g -= np.einsum("ij,ij->i", g, nv)[:, None] * nv
    jjt = system.normal_matrix(g)
    # A component without a sliding vertex gets a unit row (and no move).
    jjt = jjt + diags(_SLIDE_DAMPING * full + np.where(full > 0, 0.0, 1.0), format="csc")
    lam = splu(jjt).solve(res / scale)
    t = y[idx] - system.transpose_apply(g, lam)[idx] - start[idx]
    w = t @ to_voxels.T
    with np.errstate(divide="ignore", invalid="ignore"):
        room = np.where(w > 0, (_SLIDE_BOX - u0) / w, np.where(w < 0, (-_SLIDE_BOX - u0) / w, np.inf))
    frac = np.clip(np.minimum(room.min(axis=1), cap / np.maximum(np.linalg.norm(t, axis=1), 1e-300)), 0.0, 1.0)
    y[idx] = start[idx] + t * frac[:, None]


def _follow_in_rings(disp, moved, follow, adjacency, start, faces):
    """The ``follow`` vertices up to ``len(_SLIDE_RINGS)`` rings from the ``moved`` ones
    take ``_SLIDE_RINGS`` of their moved neighbours' mean displacement, in their own
    tangent plane (in place on ``disp``); returns the vertices moved, (n,) bool."""
    from scipy.sparse import csr_matrix

    from meshsmooth.multilabel._kernels.steps import normals_and_centroids

    n = len(disp)
    indptr, indices = adjacency
    adj = csr_matrix((np.ones(len(indices)), indices, indptr), shape=(n, n))
    vn = normals_and_centroids(start, faces)[0]  # faces wound out of their smaller label
    vn /= np.maximum(np.linalg.norm(vn, axis=1), 1e-300)[:, None]
    for share in _SLIDE_RINGS:
        count = adj @ moved.astype(np.float64)
        ring = follow & ~moved & (count > 0)
        if not ring.any():
            break
        dr = (adj @ disp)[ring] / count[ring, None] * share
        dr -= np.einsum("ij,ij->i", dr, vn[ring])[:, None] * vn[ring]
        disp[ring] = dr
        moved |= ring
    return moved


def _undo_folds(start, disp, moved, faces):
    """``start + disp``, with the slides around every triangle they fold nearly flat
    undone (up to ``_SLIDE_UNDO_TRIES`` rounds; then ``start``)."""
    # Where the slides fold a triangle nearly flat, the vertices around it stay where they
    # were: no Taubin step follows to even it out. (Crossings are the correction's repair's:
    # on BraTS the slides made at most one pair, and a search for them took ~50 ms.)
    n = len(start)
    near = np.flatnonzero(_any_corner(moved, faces))
    ar0 = compute_aspect_ratio(start, faces[near])
    for _ in range(_SLIDE_UNDO_TRIES):
        ar1 = compute_aspect_ratio(start + disp, faces[near])
        folded = near[(ar1 > _SLIVER_AR) & (ar1 > ar0)]
        if not len(folded):
            return start + disp
        undone = np.zeros(n, bool)
        undone[faces[folded].ravel()] = True
        disp[_grow(faces, undone, rings=1)] = 0.0
    return start
