"""The volume correction without self-intersections: where the correction (or the
smoothing before it) pushes one sheet of the surface through another, the
neighbourhood of the crossing faces goes back toward the crossing-free voxel
boundary and is corrected again locally.

Each retry touches only the neighbourhood of its change
(:mod:`meshsmooth.multilabel.local`): its rings come from the faces at each vertex,
its crossing search tests only the faces a grid over the face boxes finds in the
cells the changed faces reach (:func:`_crossings_near`), its volume correction runs
on the faces whose volume terms move, and its acceptance reads every component's
volume kept up to date from the faces it touched. :func:`_crossings_at` with
``changed`` (:func:`_faces_near`: a grid rebuilt per search) is the same search
from scratch.
"""

from __future__ import annotations

import numpy as np

from meshsmooth.core.errors import MeshError
from meshsmooth.metrics.quality import find_self_intersections
from meshsmooth.multilabel.local import _correct_local, _FaceGrid, _Incidence, _VolumeLedger
from meshsmooth.multilabel.surface import _MID_EDGE_OFFSET
from meshsmooth.multilabel.volume import _correct, _VolumeSystem, signed_volumes

# Retries where crossings are left: the first _REVERT_HALVINGS blend the neighbourhood
# of the crossing faces halfway back toward the voxel boundary, the rest put it on it
# (see _correct_without_crossings).
_REVERT_TRIES = 10
_REVERT_HALVINGS = 3
_REVERT_BLEND = 0.5
# A retry is kept only if every component is within this of its voxel volume.
_ACCEPT_RESIDUAL = 1e-9


def _correct_without_crossings(
    x,
    faces,
    comp,
    targets,
    movable,
    *,
    staircase,
    contacts,
    steps,
    system=None,
    correct=True,
    weights=None,
    reuse=None,
):
    """Volume correction that leaves no self-intersections where it can; ``(y, info, pairs)``.

    The correction inflates each component along its normals. Where a collapsed
    speck (a one-voxel inclusion or hole) sits next to another sheet of the
    surface (it touches it at a pinched corner or edge on the voxel grid), the
    re-inflation can push one through the other; freezing the crossing faces does
    not help, since the few other vertices of the speck must then move further.
    The smoothing steps before it can make such crossings too (on noisy label
    maps). The voxel-boundary (staircase) surface has none and every component's
    exact volume, so the neighbourhood of every crossing left (the vertices of the
    crossing faces and one ring around them, a ring more every second try) is
    blended halfway back toward it, ``s + (y - s) / 2``, in the first
    ``_REVERT_HALVINGS`` of ``_REVERT_TRIES`` tries and put on it in the others
    (where two sheets touch on the staircase, at a split edge or corner, any
    offset of both toward each other crosses them, however small; the copies of
    such a contact are kept 1/1000 of an edge apart, :func:`_contacts_apart`).
    Each try goes on from the positions of the one before; the volumes of the
    components it touches are then corrected again by moving only vertices
    within two rings of it; the rest of the surface keeps its corrected
    positions, so only the faces near the retried area are tested for crossings
    again (everywhere, from there, where that local correction cannot hold every
    volume within ``_ACCEPT_RESIDUAL``). Kept: the first try without crossings,
    else the one with the fewest (``info['new_crossings']``) among those that hold
    every volume, and its crossing pairs. ``contacts``: the split copies
    (:func:`meshsmooth.multilabel.topology._contact_copies`). ``correct=False``: the same without volume correction
    (``comp``, ``targets`` and ``system`` unused). ``weights`` (n,), optional: the
    correction's vertex weights (:func:`meshsmooth.multilabel.regions.region_sheets`).
    ``reuse`` (dict), optional: receives the retries' local indexes that still hold at the
    result (``incidence``, ``grid``, ``volumes``), for the sliver mending after it.
    """
    fc = comp["face_component"]
    nc = comp["n_components"] if correct else 0

    def residual(y):
        return _max_residual(y, faces, fc, nc, targets)

    if system is None and nc:
        system = _VolumeSystem(faces, fc, len(x), nc, movable)

    def correct_everywhere(y):
        # The volume correction of every face, to the volume system's tolerance.
        return _correct(
            y,
            faces,
            fc,
            targets,
            steps=steps,
            movable=movable,
            rtol=1e-10,
            staircase=staircase,
            system=system,
            weights=weights,
        )

    if nc:
        y, vinfo = correct_everywhere(x)
    else:
        y, vinfo = x, {}
    thorough = bool(vinfo.get("thorough_rescue"))
    pairs = _crossings_at(y, faces, find_self_intersections)  # every vertex moved: the whole surface
    best = state = (y, {**vinfo, "new_crossings": len(pairs), "reverted_vertices": 0, "attempt": 0}, pairs)
    reverted = np.zeros(len(x), bool)
    apart = None
    # Each retry touches the faces near it: the faces at each vertex, a grid over the face
    # boxes (the crossing search) and every component's volume, kept up to date by the faces
    # each retry changes; built at the first retry.
    incidence = grid = ledger = volumes = None
    for attempt in range(1, _REVERT_TRIES + 1):
        pairs = state[2]
        if not pairs:
            break
        if incidence is None:
            incidence = _Incidence(faces, len(x))
        if grid is None:
            grid = _FaceGrid(state[0], faces)
        if ledger is None and nc:
            ledger = _VolumeLedger(state[0], faces, fc, nc)
            volumes = ledger.volumes
        hit = np.unique(faces[np.asarray(pairs).ravel()].ravel())
        region = incidence.grow(hit, faces, 1 + (attempt - 1) // 2)
        local = incidence.grow(region, faces, 2)
        start = state[0].copy()
        if attempt <= _REVERT_HALVINGS:
            start[region] = staircase[region] + _REVERT_BLEND * (start[region] - staircase[region])
        else:
            if apart is None:
                apart = _contacts_apart(staircase, faces, contacts)
            start[region] = apart[region]
        near = incidence.faces_at(local, faces)  # every face with a vertex that can move
        if nc:
            at_start = ledger.after(volumes, state[0], faces, start, faces, near)
            try:
                y, vinfo = _correct_local(
                    start,
                    faces,
                    fc,
                    nc,
                    targets,
                    local[movable[local]],
                    near,
                    at_start,
                    incidence,
                    steps=steps,
                    staircase=staircase,
                    weights=weights,
                )
                at_y = ledger.after(at_start, start, faces, y, faces, near)
                local_ok = ledger.residual(at_y, targets) <= _ACCEPT_RESIDUAL
            except MeshError:  # a held component with no movable vertex near
                y, local_ok, at_y = start, False, at_start
        else:
            y, local_ok = start, True
        if local_ok:
            pairs = _crossings_near(y, faces, grid, near)
            res = ledger.residual(at_y, targets) if nc else 0.0
        else:  # the local correction cannot hold the volumes: correct everywhere from there
            y, vinfo = correct_everywhere(y)
            pairs = _crossings_at(y, faces, find_self_intersections)
            grid = None  # every vertex moved
            if nc:
                ledger = _VolumeLedger(y, faces, fc, nc)
                at_y = ledger.volumes
            res = residual(y)
        thorough |= bool(vinfo.get("thorough_rescue"))
        if res > _ACCEPT_RESIDUAL:
            break  # the volumes no longer hold: keep the best so far
        volumes = at_y if nc else None
        reverted[region] = True
        state = (
            y,
            {**vinfo, "new_crossings": len(pairs), "reverted_vertices": int(reverted.sum()), "attempt": attempt},
            pairs,
        )
        if len(pairs) < best[1]["new_crossings"]:
            best = state
    if reuse is not None:
        reuse.update(incidence=incidence, grid=grid, volumes=volumes if best is state else None)
    info = dict(best[1])
    info.pop("thorough_rescue", None)
    if thorough:
        info["thorough_rescue"] = True  # collapsed specks were pulled back the thorough way
    if nc:
        # Over all components (the retries report only those they held), from the smoothed positions.
        info["max_rel_residual"] = residual(best[0])
        info["max_move_mm"] = float(np.linalg.norm(best[0] - x, axis=1).max()) if len(x) else 0.0
    return best[0], info, best[2]


def _max_residual(y, faces, fc, nc, targets) -> float:
    """Largest relative volume residual ``|V - target| / |target|`` over the ``nc``
    components (face components ``fc``) at positions ``y``; 0 without components."""
    if not nc:
        return 0.0
    return float(np.max(np.abs(signed_volumes(y, faces, fc, nc) - targets) / np.maximum(np.abs(targets), 1e-12)))


def _contacts_apart(staircase, faces, shared):
    """The staircase positions, with the vertices that share a position (``shared``: the
    copies of a split corner or edge, where labels touch) moved ``_MID_EDGE_OFFSET`` of
    the way to the mean of their neighbours: each copy goes into its own fan, so the
    copies stay apart in a file whose reader welds vertices by position (STL) and
    touching sheets do not cross."""
    out = staircase.copy()
    if not shared.any():
        return out
    n = len(staircase)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = e[shared[e[:, 0]]]
    total = np.zeros((n, 3))
    np.add.at(total, e[:, 0], staircase[e[:, 1]])
    deg = np.bincount(e[:, 0], minlength=n)
    idx = np.flatnonzero(shared & (deg > 0))
    out[idx] += _MID_EDGE_OFFSET * (total[idx] / deg[idx, None] - staircase[idx])
    return out


def _crossings_near(y, faces, grid, changed):
    """Crossing face pairs at positions ``y`` with a face in ``changed`` (int indices: the
    only faces that moved or changed since positions already tested), sorted rows as a
    list of tuples: only the faces ``grid`` (a :class:`_FaceGrid`) finds in the cells the
    changed faces reach are tested."""
    sub = grid.near(y, faces, changed)
    after = sub[find_self_intersections(y, faces[sub])] if len(sub) > 1 else np.zeros((0, 2), np.int64)
    if len(after):
        hit = np.zeros(len(faces), bool)
        hit[changed] = True
        after = after[hit[after].any(axis=1)]
    return [tuple(p) for p in np.sort(after, axis=1).tolist()]


def _crossings_at(y, faces, find, *, changed=None):
    """Crossing face pairs at positions ``y``, sorted rows as a list of tuples.

    ``changed`` (m,) bool, optional: the only faces that moved (or changed) since
    positions already tested; then only pairs with one of them are looked for,
    among the faces whose bounding boxes can reach theirs.
    """
    if changed is None:
        sub = np.arange(len(faces))
    else:
        sub = np.flatnonzero(_faces_near(y, faces, changed))
    after = sub[find(y, faces[sub])] if len(sub) > 1 else np.zeros((0, 2), np.int64)
    if changed is not None and len(after):
        after = after[changed[after].any(axis=1)]
    return [tuple(p) for p in np.sort(after, axis=1).tolist()]


def _faces_near(y, faces, sel, *, backend="auto"):
    """Faces whose bounding box can overlap that of a face in ``sel`` (a superset), (m,) bool.

    Two overlapping boxes have centres within the largest box extent ``c`` on every
    axis, so their centres fall in the same or adjacent cells of a grid of size ``c``.
    """
    if backend != "numpy":
        from meshsmooth.multilabel._kernels.operator import faces_near

        out = faces_near(y, faces, sel)
        if out is not None:
            return out
    tri = y[faces]
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    cell = float((hi - lo).max())
    if not cell > 0:
        return np.ones(len(faces), bool)
    k = np.floor(0.5 * (lo + hi) / cell).astype(np.int64)
    k -= k.min(axis=0) - 1
    dims = k.max(axis=0) + 2
    key = (k[:, 0] * dims[1] + k[:, 1]) * dims[2] + k[:, 2]
    off = np.stack(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1], indexing="ij"), -1).reshape(-1, 3)
    ks = k[sel]
    ks = (ks[:, None, :] + off[None, :, :]).reshape(-1, 3)
    want = np.unique((ks[:, 0] * dims[1] + ks[:, 1]) * dims[2] + ks[:, 2])
    return np.isin(key, want)
