"""Mending of the near-flat triangles the volume correction folds.

Where the correction pushes neighbouring vertices unequally (next to a junction
curve, where the region weights change, or around a re-inflated speck), an obtuse
corner can be pushed onto the opposite edge. Each such face's neighbourhood is
relaxed within the surface, its edges flipped within their interface, and the
volumes there corrected again locally; a round is kept only if it holds every volume,
makes no crossing and leaves fewer such faces.
"""

from __future__ import annotations

import numpy as np

from meshsmooth.core.errors import MeshError
from meshsmooth.metrics.quality import compute_aspect_ratio
from meshsmooth.multilabel.classes import CORNER
from meshsmooth.multilabel.crossings import _ACCEPT_RESIDUAL, _crossings_near
from meshsmooth.multilabel.flips import flip_interface_edges
from meshsmooth.multilabel.local import _correct_local, _FaceGrid, _Incidence, _VolumeLedger
from meshsmooth.multilabel.steps import _relax_tangentially

# Faces of aspect ratio R / (2 r) above this after the volume correction are mended, in up to
# _SLIVER_ROUNDS rounds (see _mend_slivers).
_SLIVER_AR = 8.0
_SLIVER_ROUNDS = 3
# Where a round cannot mend them all together, they are tried cluster by cluster, the
# worst first, in at most this many tries in all (a try: one variant of a round).
_MEND_TRIES = 16


def _mend_slivers(
    x,
    faces,
    face_labels,
    flip_labels,
    kinds,
    lap,
    ends,
    comp,
    targets,
    movable,
    *,
    staircase,
    steps,
    weights,
    relax_iterations,
    reuse=None,
):
    """Mend the near-flat triangles the volume correction left; ``(x, faces, mended, flips)``.

    The correction moves each vertex along its component's volume gradient, and where
    neighbouring vertices are pushed unequally (next to a junction curve, where the
    region weights change, or around a re-inflated speck) a triangle can fold nearly
    flat: an obtuse corner pushed onto the opposite edge (BraTS pat0002 at 20
    iterations: one face of aspect ratio 223 made from one of 1.03). For up to
    ``_SLIVER_ROUNDS`` rounds, while faces of aspect ratio above ``_SLIVER_AR`` are
    left: their vertices and one ring around them are relaxed within the surface
    (:func:`_relax_tangentially`, the others held), the edges of those faces are
    Delaunay-flipped within their interface, and the volumes of the components there
    are corrected again by moving only vertices within two rings (as the crossing
    repair does). A round is kept only if every component stays within
    ``_ACCEPT_RESIDUAL`` of its volume, no crossing appears near it, it leaves fewer
    such faces and no worse a face there (:func:`_mend_round`); else it is tried again
    without the relaxation. Where neither is kept for all the faces together, each
    cluster of them (faces sharing a vertex) is tried on its own, the worst first, one
    after another, with the relaxation's full, half, one and no steps, in at most
    ``_MEND_TRIES`` tries in all, so that one fold that cannot be mended, such as a
    one-voxel tube collapsed to a thread, does not hold back the others.
    ``mended`` counts the faces above ``_SLIVER_AR`` that the kept rounds removed (0:
    nothing changed). ``reuse`` (dict), optional: local indexes of ``x`` and ``faces``
    (from :func:`meshsmooth.multilabel.crossings._correct_without_crossings`) to start from.
    """
    fc, nc = comp["face_component"], comp["n_components"]
    if not nc:
        return x, faces, 0, 0
    relax = int(relax_iterations)
    together = sorted({relax, 0}, reverse=True)
    alone = sorted({relax, relax // 2, min(1, relax), 0}, reverse=True)

    tries = 0  # one-by-one tries made, at most _MEND_TRIES
    near = None  # what the tries touch: built once there are faces to mend

    def attempt(x, faces, bad, variants, *, count=False):
        nonlocal tries
        for k in variants:
            if count:
                if tries >= _MEND_TRIES:
                    return None
                tries += 1
            got = _mend_round(
                x,
                faces,
                bad,
                face_labels,
                flip_labels,
                kinds,
                lap,
                ends,
                fc,
                nc,
                targets,
                movable,
                staircase=staircase,
                steps=steps,
                weights=weights,
                relax_iterations=k,
                near=near,
            )
            if got is not None:
                return got
        return None

    mended = flips = 0
    bad = compute_aspect_ratio(x, faces) > _SLIVER_AR
    if bad.any():
        near = _Near(x, faces, fc, nc, bad, reuse or {})
    # Once a round fails on all the faces together, the rest go cluster by cluster; faces of
    # clusters that no variant mended are not tried again (the same faces in the same
    # neighbourhood give the same verdict) and are still counted as left.
    one_by_one = False
    given_up = np.zeros(len(faces), bool)
    for _ in range(_SLIVER_ROUNDS):
        todo = bad & ~given_up
        if not todo.any():
            break
        got = None if one_by_one else attempt(x, faces, np.flatnonzero(todo), together)
        if got is None:
            clusters = _face_clusters(faces, todo)
            variants = alone if one_by_one or len(clusters) > 1 else [k for k in alone if k not in together]
            one_by_one = True
            # The worst first, at most _MEND_TRIES tries in all (each costs a local volume
            # correction, ~30 ms on BraTS: a noisy map can have hundreds of such faces).
            ar = np.zeros(len(faces))
            ar[todo] = compute_aspect_ratio(x, faces[todo])
            worst = [float(ar[c].max()) for c in clusters]
            order = sorted(range(len(clusters)), key=lambda i: (-worst[i], i))
            y, new_faces, done, still = x, faces, 0, bad
            for i in order:
                if tries >= _MEND_TRIES:
                    break
                one = attempt(y, new_faces, clusters[i], variants, count=True)
                if one is None:
                    given_up[clusters[i]] = True
                else:
                    y, new_faces, d, still = one
                    done += d
            if y is x:
                break
            got = y, new_faces, done, still
        y, new_faces, done, still = got
        mended += int(bad.sum() - still.sum())
        flips += done
        x, faces, bad = y, new_faces, still
    return x, faces, mended, flips


def _face_clusters(faces, sel):
    """The faces ``sel`` (m,) bool split into groups joined by shared vertices: a list of
    sorted face index arrays, ordered by each group's first face."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    idx = np.flatnonzero(sel)
    if not len(idx):
        return []
    verts, inv = np.unique(faces[idx].ravel(), return_inverse=True)
    k = len(idx)
    rows = np.repeat(np.arange(k), 3)
    graph = coo_matrix((np.ones(3 * k), (rows, k + inv)), shape=(k + len(verts), k + len(verts)))
    _, lab = connected_components(graph, directed=False)
    lab = lab[:k]
    return [idx[lab == c] for c in lab[np.sort(np.unique(lab, return_index=True)[1])]]


class _Near:
    """What the mending's tries read and keep up to date: the faces at each vertex, a grid
    over the face boxes, every component's volume and the faces above ``_SLIVER_AR``
    (``bad`` (m,) bool) at the positions and faces kept so far."""

    def __init__(self, x, faces, fc, nc, bad, reuse):
        # Indexes of the same positions and faces are taken over (the grid with its moved faces).
        self.incidence = reuse.get("incidence") or _Incidence(faces, len(x))
        self.grid = reuse.get("grid") or _FaceGrid(x, faces)
        self.ledger = _VolumeLedger(x, faces, fc, nc, volumes=reuse.get("volumes"))
        self.volumes = self.ledger.volumes
        self.bad = bad


def _mend_round(
    x,
    faces,
    bad,
    face_labels,
    flip_labels,
    kinds,
    lap,
    ends,
    fc,
    nc,
    targets,
    movable,
    *,
    staircase,
    steps,
    weights,
    relax_iterations,
    near,
):
    """One round of :func:`_mend_slivers` on the faces ``bad`` (int indices): ``(x, faces,
    flips, faces above _SLIVER_AR)``, or None where it is not kept. ``near``: the
    :class:`_Near` of ``x`` and ``faces``, brought to the result where it is kept."""
    n = len(x)
    incidence = near.incidence
    at = np.unique(faces[bad].ravel())
    ring_idx = incidence.grow(at, faces, 1)
    ring = np.zeros(n, bool)
    ring[ring_idx] = True
    # Every face of a vertex in the ring: all that relaxing the ring reads, and every face
    # at the ends of a new edge (so a flip cannot make an edge that exists outside).
    sub = incidence.faces_at(ring_idx, faces)
    y = x
    if relax_iterations:
        held_kinds = np.where(ring, kinds, CORNER).astype(kinds.dtype)
        y = _relax_tangentially(
            x, lap, faces[sub], face_labels[sub], held_kinds, None, iterations=relax_iterations, ends=ends
        )
    # Flip only the edges of the slivers (a face keeps its labels where two of its
    # vertices are theirs; every other face gets a label of its own, below every label
    # in use: faces next to frozen vertices already carry negative labels of their own).
    in_at = np.zeros(n, bool)
    in_at[at] = True
    labels = flip_labels[sub].copy()
    other = np.flatnonzero(in_at[faces[sub]].sum(axis=1) < 2)
    below = min(int(labels.min()), 0) if len(labels) else 0
    labels[other] = below - 1 - np.arange(len(other))[:, None]
    new_faces = faces.copy()
    new_faces[sub], done = flip_interface_edges(y, faces[sub], labels, rounds=1)
    if done:
        incidence.follow(sub[np.any(new_faces[sub] != faces[sub], axis=1)])
    local = incidence.grow(ring_idx, new_faces, 2)
    touched = np.union1d(incidence.faces_at(local, new_faces), incidence.faces_at(local, faces))
    ledger = near.ledger
    at_y = ledger.after(near.volumes, x, faces, y, new_faces, touched)
    try:
        z, _ = _correct_local(
            y,
            new_faces,
            fc,
            nc,
            targets,
            local[movable[local]],
            touched,
            at_y,
            incidence,
            steps=steps,
            staircase=staircase,
            weights=weights,
        )
    except MeshError:  # a component there has no movable vertex near
        return None
    at_z = ledger.after(at_y, y, new_faces, z, new_faces, touched)
    if ledger.residual(at_z, targets) > _ACCEPT_RESIDUAL:
        return None
    if _crossings_near(z, new_faces, near.grid, touched):
        return None
    # Faces with no vertex in `local` neither moved nor changed. Kept only with fewer faces
    # above _SLIVER_AR there (counting any of them, not only those of `bad`: near a
    # cluster mended on its own lie faces of others) and no worse a face than before.
    before = compute_aspect_ratio(x, faces[touched])
    after = compute_aspect_ratio(z, new_faces[touched])
    if np.count_nonzero(after > _SLIVER_AR) >= np.count_nonzero(before > _SLIVER_AR) or after.max() > before.max():
        return None
    still = near.bad.copy()
    still[touched] = after > _SLIVER_AR
    near.volumes, near.bad = at_z, still
    return z, new_faces, done, still
