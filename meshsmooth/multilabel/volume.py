"""Per-component volume constraints on a conforming multi-label surface.

Every connected component of every label's closed surface must enclose the
volume of its voxels. The enclosed volume ``V_c(x)`` of component ``c`` is a
cubic polynomial of the vertex positions ``x``; its gradient is exact and sparse
(``dV/dx_a = (x_b x x_c) / 6`` summed over the component's faces ``(a, b, c)``).
A Newton step moves the vertices by the minimum-norm displacement that meets
all constraints to first order::

    dx = -J^T (J J^T)^-1 (V(x) - V_target)

so each component is inflated or deflated along its own (area-weighted) normals,
not rescaled about an origin. A vertex on the interface of two labels is moved
once; the move changes both labels' volumes by opposite amounts, which the
coupled system accounts for. Two or three steps reach round-off.

Frames: world millimetres; volumes mm^3.
"""

from __future__ import annotations

import numpy as np

from meshsmooth.core.errors import MeshError, ParameterError

__all__ = ["label_components", "signed_volumes", "volume_jacobian", "correct_volumes", "cross_rows"]


def cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of two (k, 3) arrays (faster than ``np.cross`` here)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def label_components(faces: np.ndarray, face_labels: np.ndarray, n_vertices: int) -> dict:
    """Connected components of each label's surface on a multi-label mesh.

    Parameters
    ----------
    faces : (m, 3) int
    face_labels : (m, 2) int
        Labels on the two sides of each face (0 = background, not counted).
    n_vertices : int

    Returns
    -------
    dict
        ``face_component`` (m, 2) int (component of each side, -1 for background),
        ``component_label`` (c,) int and ``n_components`` int. Components are
        numbered by label, then by first face.
    """
    faces = np.asarray(faces, np.int64)
    fl = np.asarray(face_labels, np.int64)
    labs = np.unique(fl[fl != 0])
    out = np.full(fl.shape, -1, np.int64)
    if len(labs) == 0:
        return {"face_component": out, "component_label": np.zeros(0, np.int64), "n_components": 0}
    from meshsmooth.multilabel._kernels.operator import label_component_roots

    done = label_component_roots(faces, fl, n_vertices, labs)
    if done is not None:
        out, comp_label = done
        return {"face_component": out, "component_label": comp_label, "n_components": int(len(comp_label))}
    return _label_components_scipy(faces, fl, n_vertices, labs, out)


def _label_components_scipy(faces, fl, n_vertices, labs, out):
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    li = np.searchsorted(labs, fl)
    fside, side = np.nonzero(fl != 0)
    key = li[fside, side][:, None] * n_vertices + faces[fside]  # (k, 3) (label, vertex)
    # Only the (label, vertex) pairs in use become graph nodes.
    _, node = np.unique(key, return_inverse=True)
    node = node.reshape(key.shape)
    a = np.concatenate([node[:, 0], node[:, 1]])
    b = np.concatenate([node[:, 1], node[:, 2]])
    nn = int(node.max()) + 1
    g = coo_matrix((np.ones(len(a), np.int8), (a, b)), shape=(nn, nn))
    _, comp = connected_components(g, directed=False)
    raw = comp[node[:, 0]]
    # Renumber: by label, then by the first face that uses the component.
    lab_of = labs[li[fside, side]]
    order = np.lexsort((fside, lab_of))
    _, first = np.unique(raw[order], return_index=True)
    seq = raw[order][np.sort(first)]
    remap = np.full(comp.max() + 1, -1, np.int64)
    remap[seq] = np.arange(len(seq))
    out[fside, side] = remap[raw]
    comp_label = np.empty(len(seq), np.int64)
    comp_label[out[fside, side]] = lab_of
    return {"face_component": out, "component_label": comp_label, "n_components": int(len(seq))}


def _centre(vertices):
    # Volumes and gradients are exact in any frame for closed components; a local
    # origin keeps the cubic terms well conditioned far from the world origin.
    return vertices - 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))


def signed_volumes(
    vertices: np.ndarray, faces: np.ndarray, face_component: np.ndarray, n_components: int
) -> np.ndarray:
    """Signed enclosed volume of each component, mm^3.

    A face counts positively for the component of its first label (its normal
    points out of it) and negatively for that of its second.

    Returns
    -------
    (c,) float
    """
    from meshsmooth.multilabel._kernels.volume import component_volumes

    v = np.asarray(vertices, np.float64)
    faces = np.asarray(faces, np.int64)
    face_component = np.asarray(face_component, np.int64)
    origins = v[_component_points(faces, face_component, n_components)]
    return component_volumes(v, faces, face_component, n_components, origins=origins)


def _component_points(faces, face_component, n_components, *, backend="auto"):
    """One vertex of each component, (c,) int: its faces are summed relative to it.

    The first vertex of the last face with the component on side 0, else on side 1
    (``backend`` "numpy" skips the compiled loop, which gives the same vertices)."""
    if backend != "numpy":
        from meshsmooth.multilabel._kernels.volume import component_points

        done = component_points(faces, face_component, n_components)
        if done is not None:
            return done
    idx = np.zeros(int(n_components), np.int64)
    for side in (1, 0):
        c = face_component[:, side]
        ok = c >= 0
        idx[c[ok]] = faces[ok, 0]
    return idx


class _VolumeSystem:
    """Fixed sparsity of the volume constraints of one mesh, built once.

    A *slot* is one (component, vertex) pair; the gradient of component ``c``
    with respect to vertex ``v`` is accumulated in its slot, and ``J J^T`` only
    couples components through the vertices they share.
    """

    def __init__(self, faces, face_component, n_vertices, n_components, movable=None, *, backend="auto"):
        self.n = int(n_vertices)
        self.nc = int(n_components)
        self.faces = faces
        self.face_component = face_component
        self.movable = None if movable is None else np.asarray(movable, bool)
        built = None
        if backend != "numpy":
            from meshsmooth.multilabel._kernels.volume import volume_slots

            built = volume_slots(
                faces, face_component, self.n, self.nc, np.ones(self.n, bool) if self.movable is None else self.movable
            )
        if built is None:
            built = self._slots_numpy(faces)
        (self.slot_c, self.slot_v, self.slot_fsc, self.pair_a, self.pair_b, self.pair_out, self.pat_r, self.pat_c) = (
            built
        )
        self.keys = self.slot_c * self.n + self.slot_v

    def _slots_numpy(self, faces):
        """The slots and the pattern of ``J J^T`` by sorting (the compiled
        :func:`meshsmooth.multilabel._kernels.volume.volume_slots` gives the same arrays in linear time)."""
        # Only faces with a vertex that moves contribute slots.
        rows = np.arange(len(faces)) if self.movable is None else np.flatnonzero(self.movable[faces].any(axis=1))
        ent_face, ent_side, ent_corner, ent_c, ent_v = self._entries(faces, rows)
        keys, slot_of_ent = np.unique(ent_c * self.n + ent_v, return_inverse=True)
        slot_fsc = np.full((len(faces), 2, 3), -1, np.int64)
        slot_fsc[ent_face, ent_side, ent_corner] = slot_of_ent.ravel()
        slot_c = keys // self.n
        slot_v = keys % self.n
        # All ordered pairs of slots sharing a vertex.
        order = np.argsort(slot_v, kind="stable")
        sizes = np.bincount(slot_v, minlength=self.n)
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        k = sizes[slot_v[order]]
        a = np.repeat(order, k)
        first = np.repeat(starts[slot_v[order]], k)
        offs = np.arange(k.sum()) - np.repeat(np.cumsum(k) - k, k)
        b = order[first + offs]
        pk = slot_c[a] * self.nc + slot_c[b]
        pkeys, pair_out = np.unique(pk, return_inverse=True)
        return slot_c, slot_v, slot_fsc, a, b, pair_out.ravel(), pkeys // self.nc, pkeys % self.nc

    def _entries(self, faces, rows):
        """(face, side, corner, component, vertex) of every slot entry of faces ``rows``."""
        fc = self.face_component[rows]
        fv = faces[rows]
        # Every (face, side, corner) with a component on that side, in row-major order;
        # with ``movable``, only corners whose vertex moves (the others have no column in J).
        valid = (fc >= 0)[:, :, None]
        valid = valid & (self.movable[fv][:, None, :] if self.movable is not None else np.ones((1, 1, 3), bool))
        fi, ent_side, ent_corner = np.nonzero(valid)
        return rows[fi], ent_side, ent_corner, fc[fi, ent_side], fv[fi, ent_corner]

    def with_faces(self, faces, *, backend="auto"):
        """The same system for ``faces`` that differ from this one's by edge flips inside
        interfaces (same face components, same vertex set per component): the slots and
        their pairs are kept, only the rows of the changed faces are looked up again."""
        import copy

        faces = np.asarray(faces, np.int64)
        out = copy.copy(self)
        out.faces = faces
        out.slot_fsc = self.slot_fsc.copy()
        ne = faces != self.faces
        rows = np.flatnonzero(ne[:, 0] | ne[:, 1] | ne[:, 2])
        found = None
        if backend != "numpy":
            from meshsmooth.multilabel._kernels.volume import slots_of_rows

            movable = np.ones(self.n, bool) if self.movable is None else self.movable
            found = slots_of_rows(faces, self.face_component, movable, rows, self.slot_c, self.slot_v, self.n)
        if found is not None:
            out.slot_fsc[rows], complete = found
        else:
            out.slot_fsc[rows] = -1
            ent_face, ent_side, ent_corner, ent_c, ent_v = self._entries(faces, rows)
            key = ent_c * self.n + ent_v
            pos = np.searchsorted(self.keys, key)
            complete = not (
                np.any(pos >= len(self.keys)) or np.any(self.keys[np.minimum(pos, len(self.keys) - 1)] != key)
            )
            if complete:
                out.slot_fsc[ent_face, ent_side, ent_corner] = pos
        if not complete:
            raise MeshError("faces changed more than by flips inside interfaces: a (component, vertex) pair is new")
        return out

    def gradients(self, x, *, centred=False):
        """(slots, 3) gradient of each slot's component volume at its vertex, mm^2.

        ``centred``: ``x`` is already in a local frame near the origin (see ``_centre``).
        """
        from meshsmooth.multilabel._kernels.volume import slot_gradients

        return slot_gradients(x if centred else _centre(x), self.faces, self.slot_fsc, len(self.slot_c))

    def normal_matrix(self, grads):
        """``J J^T`` as a sparse (c, c) CSC matrix, mm^4."""
        from scipy.sparse import coo_matrix

        from meshsmooth.multilabel._kernels.volume import pair_dots

        data = pair_dots(grads, self.pair_a, self.pair_b, self.pair_out, len(self.pat_r))
        return coo_matrix((data, (self.pat_r, self.pat_c)), shape=(self.nc, self.nc)).tocsc()

    def transpose_apply(self, grads, lam):
        """``J^T lam`` as an (n, 3) displacement, mm."""
        from scipy.sparse import csr_matrix

        if not hasattr(self, "_gather"):
            ns = len(self.slot_v)
            self._gather = csr_matrix((np.ones(ns), (self.slot_v, np.arange(ns))), shape=(self.n, ns))
        return self._gather @ (lam[self.slot_c][:, None] * grads)


def volume_jacobian(
    vertices: np.ndarray,
    faces: np.ndarray,
    face_component: np.ndarray,
    n_components: int,
    *,
    movable: np.ndarray | None = None,
):
    """Sparse Jacobian of the component volumes with respect to vertex coordinates.

    Returns
    -------
    scipy.sparse.csr_matrix, shape (c, 3 n)
        Column ``3 v + k`` is coordinate ``k`` of vertex ``v``; mm^2. Columns of
        vertices not ``movable`` are zero.
    """
    from scipy.sparse import coo_matrix

    faces = np.asarray(faces, np.int64)
    system = _VolumeSystem(faces, np.asarray(face_component), len(vertices), n_components, movable)
    g = system.gradients(np.asarray(vertices, np.float64))
    rows = np.repeat(system.slot_c, 3)
    cols = (3 * system.slot_v[:, None] + np.arange(3)[None, :]).ravel()
    return coo_matrix((g.ravel(), (rows, cols)), shape=(n_components, 3 * len(vertices))).tocsr()


def correct_volumes(
    vertices: np.ndarray,
    faces: np.ndarray,
    face_component: np.ndarray,
    targets: np.ndarray,
    *,
    steps: int = 3,
    movable: np.ndarray | None = None,
    rtol: float = 1e-10,
    staircase: np.ndarray | None = None,
    weights: np.ndarray | None = None,
) -> tuple:
    """Move vertices so every component encloses its target volume.

    Parameters
    ----------
    vertices : (n, 3) float
        World mm (not modified).
    faces : (m, 3) int
    face_component : (m, 2) int
        From :func:`label_components`.
    targets : (c,) float
        Target signed volume of each component, mm^3.
    steps : int, default: 3
        Newton steps (each a minimum-norm correction); stops early once every
        residual is below ``rtol`` times its target.
    movable : (n,) bool, optional
        Vertices allowed to move; default all.
    staircase : (n, 3) float, optional
        Positions at which every component has its target volume (the voxel
        boundary); components that smoothing collapsed are first blended back
        toward them (see ``_rescue_collapsed``).
    weights : (n,) float, optional
        Positive vertex weights of the minimum-norm step, ``dx = W J^T (J W J^T)^-1 r``:
        a vertex with a smaller weight moves less (default: all 1).

    Returns
    -------
    vertices : (n, 3) float
        A new array.
    info : dict
        ``steps`` taken, ``max_rel_residual`` after the last step, ``max_move_mm``
        (largest displacement of a vertex by the correction).
    """
    x = np.array(vertices, dtype=np.float64, copy=True)
    faces = np.asarray(faces, np.int64)
    face_component = np.asarray(face_component, np.int64)
    targets = np.asarray(targets, np.float64)
    if weights is not None:
        weights = np.asarray(weights, np.float64)
        if weights.shape != (len(x),):
            raise ParameterError(f"weights must be one value per vertex, shape ({len(x)},); got shape {weights.shape}")
        bad = ~(np.isfinite(weights) & (weights > 0))
        if bad.any():
            raise ParameterError(
                f"weights must be finite and > 0; {int(bad.sum())} are not (the first "
                f"{weights[bad][0]!r} at vertex {int(np.flatnonzero(bad)[0])})"
            )
    return _correct(
        x, faces, face_component, targets, steps=steps, movable=movable, rtol=rtol, staircase=staircase, weights=weights
    )


def _volumes_about(points, offset=None):
    """Component volumes relative to fixed per-component ``points`` (c, 3), plus
    ``offset`` (c,) where given (the volume of faces not summed)."""
    from meshsmooth.multilabel._kernels.volume import component_volumes

    def volumes(x, faces, face_component, n_components):
        v = component_volumes(x, faces, face_component, n_components, origins=points)
        return v if offset is None else offset + v

    return volumes


#: A correction whose largest relative residual stays above this is tried again with
#: the thorough rescue of collapsed components (see :func:`_rescue_collapsed`).
_RETRY_ABOVE = 1e-6


def _correct(
    x, faces, face_component, targets, *, steps, movable, rtol, staircase, system=None, weights=None, base=None
):
    """:func:`correct_volumes` on validated arrays; ``system`` a ``_VolumeSystem`` to reuse.

    ``base`` (c,), optional: each component's volume at ``x`` where ``faces`` are only
    those of its faces whose volume terms can change (those with a ``movable`` vertex,
    and all of a collapsed component's): the terms of the others enter as the constant
    ``base`` minus the given faces' terms at ``x``.

    Where the Newton steps stall (a speck inside another label that smoothing
    collapsed: its volume's gradient vanishes), once more from ``x`` with the
    thorough rescue; the result with the smaller residual is kept.
    """
    y, info = _correct_once(
        x,
        faces,
        face_component,
        targets,
        steps=steps,
        movable=movable,
        rtol=rtol,
        staircase=staircase,
        system=system,
        weights=weights,
        base=base,
    )
    if info["max_rel_residual"] > _RETRY_ABOVE and staircase is not None and len(targets):
        y2, info2 = _correct_once(
            x,
            faces,
            face_component,
            targets,
            steps=steps,
            movable=movable,
            rtol=rtol,
            staircase=staircase,
            system=system,
            thorough=True,
            weights=weights,
            base=base,
        )
        if info2["max_rel_residual"] < info["max_rel_residual"]:
            return y2, {**info2, "thorough_rescue": True}
    return y, info


def _correct_once(
    x,
    faces,
    face_component,
    targets,
    *,
    steps,
    movable,
    rtol,
    staircase,
    system=None,
    thorough=False,
    weights=None,
    base=None,
):
    from scipy.sparse import identity
    from scipy.sparse.linalg import splu

    nc = len(targets)
    if nc == 0:
        return x.copy(), {"steps": 0, "max_rel_residual": 0.0, "max_move_mm": 0.0}
    scale = np.maximum(np.abs(targets), 1e-12)
    # One local frame for the whole correction (volumes are translation invariant
    # for closed components); the result is x plus the displacement, so vertices
    # that are not moved keep their exact input position.
    origin = 0.5 * (x.min(axis=0) + x.max(axis=0))
    x0 = x - origin
    _local_volumes = _volumes_about(x0[_component_points(faces, face_component, nc)])
    taken = 0
    vols = _local_volumes(x0, faces, face_component, nc)
    if base is not None:  # the faces given are part of each component's: the rest is a constant
        _local_volumes = _volumes_about(x0[_component_points(faces, face_component, nc)], base - vols)
        vols = _local_volumes(x0, faces, face_component, nc)
    xl, n_rescued = _rescue_collapsed(
        x0,
        faces,
        face_component,
        targets,
        vols,
        movable,
        staircase=None if staircase is None else staircase - origin,
        volumes=_local_volumes,
        thorough=thorough,
    )
    # Nothing rescued: the volumes at xl are those just computed (xl is x0).
    res = (vols if xl is x0 else _local_volumes(xl, faces, face_component, nc)) - targets
    lu = None
    chord_below = 1e-7
    for _ in range(int(steps)):
        err = np.max(np.abs(res) / scale)
        if err < rtol:
            break
        if system is None:
            system = _VolumeSystem(faces, face_component, len(x), nc, movable)
        if lu is None or err > chord_below:
            # Rows scaled by 1 / |target|: the same step where the constraints are
            # consistent, and where they are not to round-off (components whose shared
            # vertices cannot change their total, as in a local retry), the leftover
            # goes to the large components, whose relative tolerance it barely touches.
            grads = system.gradients(xl, centred=True) / scale[system.slot_c][:, None]
            if weights is not None:
                # Weighted minimum norm, dx = W J^T (J W J^T)^-1 r: J W J^T from the
                # gradients scaled by sqrt(w), the step from those scaled by w.
                w_slot = weights[system.slot_v][:, None]
                jjt = system.normal_matrix(grads * np.sqrt(w_slot))
                grads = grads * w_slot
            else:
                jjt = system.normal_matrix(grads)
            diag = jjt.diagonal()
            if np.any(diag <= 0):
                bad = int(np.flatnonzero(diag <= 0)[0])
                raise MeshError(f"component {bad} has no movable vertex; its volume cannot be corrected")
            # Nested shells (a cavity's wall and the label filling it) give opposite,
            # identical rows; a tiny ridge keeps the consistent system solvable.
            jjt = jjt + identity(nc, format="csc") * (1e-12 * float(diag.mean()))
            lu = splu(jjt)
        # Close to the solution the last Jacobian is kept (chord steps): the
        # residual is then already small and the saved factorisation is exact enough.
        dx = system.transpose_apply(grads, lu.solve(res / scale))
        # Backtrack if the cubic terms make the full step overshoot.
        improved = False
        for _half in range(8):
            trial = xl - dx
            tres = _local_volumes(trial, faces, face_component, nc) - targets
            if np.max(np.abs(tres) / scale) < err:
                improved = True
                break
            dx *= 0.5
        if not improved:  # at the round-off floor of the coupled volumes
            break
        xl, res = trial, tres
        taken += 1
    d = xl - x0
    info = {
        "steps": taken,
        "rescaled_components": n_rescued,
        "max_rel_residual": float(np.max(np.abs(res) / scale)),
        "max_move_mm": float(np.linalg.norm(d, axis=1).max()),
    }
    return x + d, info


def _rescue_collapsed(
    x, faces, face_component, targets, vols, movable, *, low=0.5, high=2.0, staircase=None, volumes=None, thorough=False
):
    """Pull badly shrunk (or swollen) components back toward their voxel boundary.

    Taubin smoothing collapses specks (a single voxel, a two-voxel bar) to almost
    a point or a line, where the volume's gradient vanishes and Newton steps
    overshoot. For such a component (volume ratio outside [low, high]) its own
    vertices are blended back toward the staircase, ``x = s + a (x - s)``, with
    the largest ``a`` in {1, 0.75, 0.5, 0.25, 0} that brings its volume within
    20% of the target (``a = 0`` is the exact voxel boundary). Only vertices all
    of whose components are such are moved (a vertex shared by several goes
    with the smallest); vertices shared with a well-behaved component are left
    to the Newton steps that follow, so large neighbours are not dented; except
    for a component with no vertex of its own (a speck inside another label),
    which takes its shared ones, and movable or not (moving back toward the
    staircase cannot push a contact through a sheet), when ``thorough``: the
    second try of :func:`_correct` where the Newton steps did not converge.
    Without ``staircase`` positions the component is scaled about its own
    centroid instead (never about the world origin). ``volumes`` computes the
    component volumes (default :func:`signed_volumes`).
    """
    volumes = signed_volumes if volumes is None else volumes
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = vols / targets
    bad = ~((ratio >= low) & (ratio <= high))
    if not bad.any():
        return x, 0
    comp_s, vert_s = [], []
    shared_good = np.zeros(len(x), bool)
    for side in (0, 1):
        c = face_component[:, side]
        ok = c >= 0
        good = ok.copy()
        ok[ok] = bad[c[ok]]
        good[good] = ~bad[c[good]]
        shared_good[faces[good].ravel()] = True
        comp_s.append(np.repeat(c[ok], 3))
        vert_s.append(faces[ok].ravel())
    comp_s = np.concatenate(comp_s)
    vert_s = np.concatenate(vert_s)
    own = ~shared_good[vert_s]
    if thorough:
        # A speck inside another label shares every vertex with it: such a component
        # takes its shared vertices too (moving them back toward the staircase dents the
        # surrounding component by the speck's volume only, which the Newton steps restore).
        none_own = np.bincount(comp_s[own], minlength=len(targets)) == 0
        own |= none_own[comp_s]
    comp_s, vert_s = comp_s[own], vert_s[own]
    pair = np.unique(comp_s * len(x) + vert_s)
    comp_s, vert_s = pair // len(x), pair % len(x)
    order = np.lexsort((np.abs(targets)[comp_s], vert_s))
    vs, cs = vert_s[order], comp_s[order]
    firstv = np.r_[True, vs[1:] != vs[:-1]][: len(vs)]
    vs, cs = vs[firstv], cs[firstv]
    if movable is not None and not (thorough and staircase is not None):
        keep = np.asarray(movable, bool)[vs]
        vs, cs = vs[keep], cs[keep]
    out = x.copy()
    nc = len(targets)
    if staircase is None:
        cnt = np.bincount(cs, minlength=nc).astype(float)
        cen = np.stack([np.bincount(cs, weights=x[vs, k], minlength=nc) for k in range(3)], 1)
        cen /= np.maximum(cnt, 1)[:, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            sc = np.cbrt(np.where(ratio > 0, 1.0 / ratio, np.nan))
        sc = np.where(np.isfinite(sc), sc, 1.0)
        out[vs] = cen[cs] + sc[cs][:, None] * (x[vs] - cen[cs])
        return out, int(bad.sum())
    alpha = np.zeros(nc)
    chosen = ~bad
    for a in (1.0, 0.75, 0.5, 0.25):
        trial = x.copy()
        trial[vs] = staircase[vs] + a * (x[vs] - staircase[vs])
        r = volumes(trial, faces, face_component, nc) / targets
        take = ~chosen & (r >= 0.8) & (r <= 1.25)
        alpha[take] = a
        chosen |= take
    out[vs] = staircase[vs] + alpha[cs][:, None] * (x[vs] - staircase[vs])
    return out, int(bad.sum())
