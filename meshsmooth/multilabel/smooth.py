"""Junction-aware, label-aware Taubin smoothing of a conforming multi-label surface.

:func:`smooth_multilabel` moves every vertex of a
:class:`~meshsmooth.multilabel.surface.MultiLabelSurface` once for all the labels that
share it, so no gap or overlap can open between labels, and then gives every connected
component of every label back its voxel volume.

The steps, in order:

1. Vertex classes (:mod:`meshsmooth.multilabel.classes`): interface vertices move
   within their interface, curve vertices along their junction curve (their
   off-curve neighbours weighted ``w_cross``), corners stay. With ``regions``
   (:mod:`meshsmooth.multilabel.regions`), a curve that the first region holding one
   or two of its three labels splits is smoothed as a vertex of that region's
   surface, and a corner moves on the first region's surface where that surface
   makes one closed fan around it.
2. Optionally (``placement="surface_nets"``), constrained smoothing moves every
   vertex off the voxel staircase within the voxel-sized cube around its start
   (:func:`~meshsmooth.multilabel.operator.place_vertices`).
3. ``iterations`` Taubin iterations (one shrink, one inflate step) with one sparse
   operator (:mod:`meshsmooth.multilabel.operator`), every vertex held in the box of
   half-width ``hold_voxels`` voxels around its start (Gibson's constrained surface
   nets); of more than ``_FLIP_AFTER`` iterations, the triangles are relaxed and
   flipped once after the first ``_FLIP_AFTER``, so the rest run on near-equilateral
   triangles (:mod:`meshsmooth.multilabel.steps`).
4. ``fair_passes`` passes of curvature fairing (Schneider & Kobbelt's criterion)
   move each interface vertex along its normal, at most 0.03 voxel a pass.
5. With ``regions``, the curves a region splits slide within its surface
   (:mod:`meshsmooth.multilabel.slides`).
6. Tangential relaxation, then ``passes`` times Delaunay edge flips inside each
   interface (:mod:`meshsmooth.multilabel.flips`) and relaxation again.
7. The volume correction of every component
   (:func:`meshsmooth.multilabel.volume.correct_volumes`), with the repair of any
   crossing it or the steps before made (:mod:`meshsmooth.multilabel.crossings`) and
   the mending of any triangle it folds nearly flat
   (:mod:`meshsmooth.multilabel.slivers`).

Where flips leave crossings (noisy label maps), the smoothing runs again with no
flip or relaxation within ``_FREEZE_RINGS`` rings of the faces that still cross, up
to ``_FREEZE_TRIES`` times, and once without flips (the frozen tries and the run
without flips side by side in two threads where a second core is free,
:func:`meshsmooth.core.compiled.thread_count`, else in turn: the same results either
way); the result kept has the fewest crossings, then the fewest faces of aspect ratio
above ``_SELECT_AR``, then the lowest mean aspect ratio. What depends on the surface's
topology alone is computed once per surface and cached (:mod:`meshsmooth.multilabel.topology`).

Notes
-----
Guarantees: the topology is the cuberille's (flips change triangles only inside an
interface), so every label's surface stays closed and adjacent labels stay
conforming; every component of every label is at its voxel volume to a relative
residual of about 1e-10; the result is deterministic. Crossings are repaired
wherever the repair can undo them; ``meta['smoothing']`` records what was left.

Design choices and the alternatives measured: ``docs/decisions/``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from meshsmooth.core.compiled import map_in_threads
from meshsmooth.core.errors import ParameterError
from meshsmooth.core.kernels import build_adjacency
from meshsmooth.metrics.quality import compute_aspect_ratio
from meshsmooth.multilabel.classes import CORNER, CURVE, INTERFACE
from meshsmooth.multilabel.crossings import _correct_without_crossings, _max_residual
from meshsmooth.multilabel.flips import flip_interface_edges
from meshsmooth.multilabel.operator import PLACEMENTS, _operator_after_flips, build_multilabel_operator, place_vertices
from meshsmooth.multilabel.regions import region_sheets
from meshsmooth.multilabel.slides import _slide_split_curves
from meshsmooth.multilabel.slivers import _mend_slivers
from meshsmooth.multilabel.steps import _relax_tangentially, _taubin_steps
from meshsmooth.multilabel.surface import MultiLabelSurface
from meshsmooth.multilabel.topology import _around_pairs, _to_voxels, _topology, _voxel_size
from meshsmooth.multilabel.volume import _VolumeSystem

__all__ = ["smooth_multilabel"]

# Flip rounds per pass: on BraTS the first round makes >99% of the flips (7673 then
# 11, then none); what a round leaves is picked up by the next pass.
_FLIP_ROUNDS = 1
# Of more Taubin iterations than this, the triangles are relaxed and flipped once after
# this many, so the rest run on near-equilateral triangles, where the umbrella smooths
# more evenly than on the cuberille's split squares.
_FLIP_AFTER = 5
# Where flips left crossings: rings around the crossing faces kept unflipped and unrelaxed.
_FREEZE_RINGS = 3
# Tries with flips frozen there, each freezing also the rings around the crossings the
# try before left, before the flips are dropped (BraTS pat0001 with 3 % label noise: the
# first try leaves crossings, the third none; mean aspect ratio 1.304 with the flips
# dropped, 1.157 with the third try).
_FREEZE_TRIES = 3
# Of the results with and without flips the one kept has the fewest crossings, then the fewest
# faces of aspect ratio above this, then the lowest mean aspect ratio (_result_key).
_SELECT_AR = 100.0
# Curvature fairing after the Taubin steps (fair_steps): step factor and largest move per
# pass, in voxels. Three passes lower every BraTS label's curvature spread; more cost Dice
# on the smallest labels, and without a cap the passes fold faces.
_FAIR_STEP = 0.3
_FAIR_CAP = 0.03
# Components under this many voxels are counted as specks in meta['smoothing']['volume_correction']
# (the run's notes point at min_component_voxels): kept at their voxel volume, they are about half
# of the tumour core's curvature excess over marching cubes + Taubin on BraTS.
_SPECK_VOXELS = 5


def _is_count(value) -> bool:
    """Whether ``value`` is a whole number >= 0 (not a bool; text, None and NaN are not)."""
    try:
        return not isinstance(value, (bool, np.bool_)) and int(value) == value >= 0
    except (TypeError, ValueError):
        return False


def _check_regions(regions):
    """``regions`` as a tuple of sorted label tuples (empty ones dropped), or ParameterError."""
    if regions is None:
        return ()
    if isinstance(regions, (str, bytes)) or not hasattr(regions, "__iter__"):
        raise ParameterError(
            f"regions must be a sequence of label sets (e.g. [[1, 3, 4], [1, 2, 3, 4]]), got {regions!r}"
        )
    out = []
    for r in regions:
        if isinstance(r, (str, bytes)) or not hasattr(r, "__iter__"):
            raise ParameterError(f"each region must be a collection of integer labels, got {r!r}")
        vals = []
        for v in r:
            if not _is_count(v):
                raise ParameterError(f"region labels must be integers >= 0, got {v!r} in {r!r}")
            vals.append(int(v))
        vals = tuple(sorted(set(vals)))
        if vals and vals not in out:
            out.append(vals)
    return tuple(out)


def _check_params(iterations, lam, mu, w_cross, newton_steps):
    if int(iterations) != iterations or iterations < 0:
        raise ParameterError(f"iterations must be an integer >= 0, got {iterations!r}")
    if not 0.0 < lam < 1.0:
        raise ParameterError(f"lam must be in (0, 1), got {lam!r}")
    if not -1.0 < mu < -lam:
        raise ParameterError(f"mu must be in (-1, -lam) = (-1, {-lam:g}), got {mu!r}")
    if not 0.0 <= w_cross <= 1.0:
        raise ParameterError(f"w_cross must be in [0, 1], got {w_cross!r}")
    if int(newton_steps) != newton_steps or newton_steps < 0:
        raise ParameterError(f"newton_steps must be an integer >= 0, got {newton_steps!r}")


def smooth_multilabel(
    surface: MultiLabelSurface,
    *,
    iterations: int = 15,
    lam: float = 0.5,
    mu: float = -0.53,
    w_cross: float = 0.3,
    preserve_volume: bool = True,
    newton_steps: int = 6,
    relax_iterations: int = 4,
    flip_edges: bool = True,
    passes: int = 3,
    placement: str = "corners",
    operator=None,
    regions=None,
    fair_passes: int = 3,
    hold_voxels: float = 0.5,
) -> MultiLabelSurface:
    """Smooth a conforming multi-label surface, keeping every component's voxel volume.

    Steps: ``iterations`` Taubin iterations on the cuberille's own triangles (of
    more than five: relaxation and one round of flips after the first five), every
    vertex held within ``hold_voxels`` of where it started; ``fair_passes``
    curvature-fairing passes; ``relax_iterations`` tangential relaxation steps, then
    (when ``flip_edges``) ``passes`` times: Delaunay flips of the edges inside every
    interface (:func:`meshsmooth.multilabel.flips.flip_interface_edges`) and
    ``relax_iterations`` relaxation steps on the new triangles; last, the volume
    correction, and the local mending of any triangle it folds nearly flat. Flips
    and relaxation move the surface within itself; the flips replace the voxel
    grid's right isosceles triangles by near-equilateral ones once the staircase has
    been rounded, and the Taubin steps after the first flips smooth on those.

    Parameters
    ----------
    surface : MultiLabelSurface
        Not modified.
    iterations : int, default: 15
        Taubin iterations in total (one shrink + one inflate step each), >= 0.
    lam : float, default: 0.5
        Shrink factor, in (0, 1).
    mu : float, default: -0.53
        Inflate factor, in (-1, -lam).
    w_cross : float, default: 0.3
        Weight, in [0, 1], of the off-curve (cross-label) neighbours of a
        junction-curve vertex; see the module notes.
    preserve_volume : bool, default: True
        Restore the voxel volume of every connected component of every label
        (Newton steps on the exact volume constraints).
    newton_steps : int, default: 6
    relax_iterations : int, default: 4
        Tangential relaxation steps after Taubin and after each flip pass: the umbrella displacement
        projected on each interface vertex's tangent plane (on the curve tangent at
        junction-curve vertices), which evens out triangles without moving the
        surface across itself; 0 turns it off.
    flip_edges : bool, default: True
        Delaunay edge flips inside interfaces after smoothing.
        The result then has new ``faces`` (same rows, labels and components);
        ``staircase_faces`` keeps the voxel-boundary triangulation.
    passes : int, default: 3
        Rounds of flips + relaxation, >= 1.
    placement : {"corners", "surface_nets"}, default: "corners"
        Where vertices start: at their voxel-boundary (cuberille) positions, or
        moved off the staircase by :func:`place_vertices` (clamped to 1 voxel).
    operator : scipy.sparse matrix, optional
        A Laplacian from :func:`build_multilabel_operator` for the same faces and
        ``w_cross``, to reuse across calls. Only used with ``flip_edges=False``
        (flips change the faces, so the operator is rebuilt after them); it also
        turns the relaxation off.
    regions : sequence of label collections, optional
        Composite regions (e.g. BraTS tumour core ``(1, 3, 4)``, whole tumour
        ``(1, 2, 3, 4)``, enhancing tumour ``(4,)``), first kept smoothest. A
        junction curve that the first region holding one or two of its three labels
        splits is smoothed as part of that region's surface, and the volume
        correction moves the sheets inside a region before its surface (see
        :func:`region_sheets`). Default none: every curve follows the ``w_cross``
        rule and every vertex moves alike in the correction.
    fair_passes : int, default: 3
        Curvature-fairing passes after the Taubin steps, >= 0 (0 turns it off):
        each interface vertex moves along its normal toward a mean curvature equal
        to its 1-ring average, at most 0.03 voxel a pass
        (:func:`meshsmooth.multilabel._kernels.steps.fair_steps`). It evens out the
        curvature the Taubin steps leave at the scale of single vertices; curve and
        corner vertices are not moved. Not with ``operator``.
    hold_voxels : float, default: 0.5
        During the Taubin steps every vertex stays in the box of this half-width, in
        voxels (along the volume's own axes), around its starting position: with 0.5,
        the cube between the eight voxel centres around its voxel corner, as in
        constrained surface nets (Gibson 1998). It keeps small labels on their voxels
        while the flips after the first five iterations smooth more (BraTS: every
        label's curvature spread lower or within 0.001, its Dice higher or within
        0.001; see the module notes), but it also keeps some of the terraces of large,
        gently curved surfaces smoothed for 40 or more iterations, where 0 (off) is
        better. In [0, 10].

    Returns
    -------
    MultiLabelSurface
        New vertex positions (world mm); ``meta['smoothing']`` holds the parameters,
        vertex-class counts, the number of flips and the volume-correction record
        (residual, crossing repair, ``slivers_mended`` where near-flat faces were).
    """
    common = _checked(
        surface,
        iterations=iterations,
        lam=lam,
        mu=mu,
        w_cross=w_cross,
        preserve_volume=preserve_volume,
        newton_steps=newton_steps,
        relax_iterations=relax_iterations,
        flip_edges=flip_edges,
        passes=passes,
        placement=placement,
        regions=regions,
        fair_passes=fair_passes,
        hold_voxels=hold_voxels,
    )
    out, pairs, n_flips = _smooth_once(surface, flip_edges=flip_edges, operator=operator, **common)
    if not (pairs and n_flips):
        return out
    # On noisy label maps flips and relaxation next to labels that touch at an edge or a
    # corner can fold the surface through a sheet it touches, beyond what blending back
    # toward the staircase undoes. Again with no flip or relaxation within a few rings of
    # the faces that still cross, the frozen set growing around the crossings each try
    # leaves (up to _FREEZE_TRIES tries), and with no flips at all; kept: the fewest
    # crossings, then the fewest faces of aspect ratio above _SELECT_AR (where the crossing
    # repair put flipped faces back on the staircase, a face can lie flat along a split
    # edge), then the lowest mean aspect ratio (_result_key).
    left = len(pairs)

    def frozen_tries():
        return _frozen_tries(surface, out, pairs, common)

    def without_flips():
        plain, pairs_plain, _ = _smooth_once(surface, flip_edges=False, operator=None, mend_flips=True, **common)
        return plain, _result_key(plain, pairs_plain)

    # The frozen tries and the run without flips depend on the first run and the input
    # alone: where a second core is free (thread_count), they run side by side in two
    # threads (the compiled kernels release the GIL; nothing they share is written), else
    # in turn. Either way the same results, compared in the same order.
    (best, best_key), (plain, plain_key) = map_in_threads(
        lambda job: job(), (frozen_tries, without_flips), name="meshsmooth-retry"
    )
    if plain_key < best_key:
        plain.meta["smoothing"]["flips_dropped"] = {"crossings_with_flips": int(left), "edge_flips": int(n_flips)}
        return plain
    return best


def _frozen_tries(surface, out, pairs, common) -> tuple:
    """The tries of :func:`smooth_multilabel` with flips frozen around the crossings the
    first run (``out``, its crossing face pairs ``pairs``) left: ``(best, its _result_key)``
    of the first run and the tries, the frozen set growing around the crossings each try
    leaves, up to ``_FREEZE_TRIES`` tries, stopping at the first without crossings. A try
    kept records ``meta['smoothing']['flips_frozen']``."""
    left = len(pairs)
    best, best_key = out, _result_key(out, pairs)
    frozen = np.zeros(out.n_vertices, bool)
    for attempt in range(1, _FREEZE_TRIES + 1):
        frozen |= _around_pairs(out.faces, pairs, out.n_vertices, rings=_FREEZE_RINGS)
        out, pairs, _ = _smooth_once(surface, flip_edges=True, operator=None, frozen=frozen, **common)
        key = _result_key(out, pairs)
        if key < best_key:
            best, best_key = out, key
            best.meta["smoothing"]["flips_frozen"] = {
                "crossings_with_flips": int(left),
                "frozen_vertices": int(frozen.sum()),
                "tries": attempt,
            }
        if not pairs:
            break
    return best, best_key


def _checked(
    surface,
    *,
    iterations,
    lam,
    mu,
    w_cross,
    preserve_volume,
    newton_steps,
    relax_iterations,
    flip_edges,
    passes,
    placement,
    regions,
    fair_passes,
    hold_voxels,
) -> dict:
    """:func:`smooth_multilabel`'s parameters, validated (ParameterError), as the keywords
    of :func:`_smooth_once` (all but ``flip_edges``)."""
    if not isinstance(surface, MultiLabelSurface):
        raise ParameterError(
            f"surface must be a MultiLabelSurface (from extract_multilabel_surface), got {type(surface).__name__}"
        )
    _check_params(iterations, lam, mu, w_cross, newton_steps)
    if int(passes) != passes or passes < 1:
        raise ParameterError(f"passes must be an integer >= 1, got {passes!r}")
    if int(relax_iterations) != relax_iterations or relax_iterations < 0:
        raise ParameterError(f"relax_iterations must be an integer >= 0, got {relax_iterations!r}")
    if not isinstance(flip_edges, (bool, np.bool_)):
        raise ParameterError(f"flip_edges must be true or false, got {flip_edges!r}")
    if placement not in PLACEMENTS:
        raise ParameterError(f"placement must be one of {list(PLACEMENTS)}, got {placement!r}")
    if not _is_count(fair_passes):
        raise ParameterError(f"fair_passes must be an integer >= 0, got {fair_passes!r}")
    numeric = isinstance(hold_voxels, (int, float, np.integer, np.floating))
    if isinstance(hold_voxels, (bool, np.bool_)) or not numeric or not 0 <= float(hold_voxels) <= 10:
        raise ParameterError(
            f"hold_voxels must be a number in [0, 10] (voxels; 0 turns the hold off), got {hold_voxels!r}"
        )
    regions = _check_regions(regions)
    return dict(
        iterations=iterations,
        lam=lam,
        mu=mu,
        w_cross=w_cross,
        preserve_volume=preserve_volume,
        newton_steps=newton_steps,
        relax_iterations=relax_iterations,
        passes=passes,
        placement=placement,
        regions=regions,
        fair_passes=int(fair_passes),
        hold_voxels=float(hold_voxels),
    )


def _result_key(surface, pairs) -> tuple:
    """How a smoothing result ranks against another (lower is better): its crossing face
    pairs, then its faces of aspect ratio above ``_SELECT_AR`` (or of zero area), then its
    mean aspect ratio over the others."""
    ar = compute_aspect_ratio(surface.vertices, surface.faces)
    ok = ar <= _SELECT_AR
    return len(pairs), int(np.count_nonzero(~ok)), float(ar[ok].mean()) if ok.any() else np.inf


def _smooth_once(
    surface,
    *,
    iterations,
    lam,
    mu,
    w_cross,
    preserve_volume,
    newton_steps,
    relax_iterations,
    flip_edges,
    passes,
    placement,
    operator,
    regions=(),
    fair_passes=0,
    hold_voxels=0.0,
    frozen=None,
    mend_flips=False,
):
    """One run of :func:`smooth_multilabel`'s steps on validated parameters: ``(result,
    the crossing face pairs left, edge flips made)``. ``frozen`` (n,) bool, optional: vertices
    whose faces are not flipped and which relaxation does not move."""
    topo = _topology(surface)  # faces wound out of their smaller label, with or without flips
    faces, face_labels, stair_faces = topo["faces"], topo["face_labels"], topo["staircase_faces"]
    if flip_edges:
        operator = None
    n = surface.n_vertices
    x = place_vertices(surface, classes=topo["classes"]) if placement == "surface_nets" else surface.vertices.copy()
    n_flips = 0
    sheets = _sheets_for(topo, regions)
    if operator is None:
        lap, cls, adjacency = _operator_for(topo, n, w_cross, regions, sheets)
        kinds = cls["kind"]
    else:
        lap, kinds = operator, None
        cls = adjacency = None
    flip_labels, relax_kinds = _frozen_rules(frozen, face_labels, faces, kinds)

    def relax(x):
        if relax_iterations and kinds is not None:
            x = _relax_tangentially(
                x,
                lap,
                faces,
                face_labels,
                kinds if relax_kinds is None else relax_kinds,
                None,
                iterations=relax_iterations,
                ends=topo["curve_ends"],
            )
        return x

    def flip(x):
        nonlocal faces, lap, adjacency, n_flips
        old_faces = faces
        faces, done = flip_interface_edges(
            x, faces, face_labels if flip_labels is None else flip_labels, rounds=_FLIP_ROUNDS
        )
        n_flips += done
        # Flips keep every vertex's class and junction edge; the operator follows the new edges,
        # updated where they changed (none flipped: the operator of the pass before).
        if done:
            lap, adjacency = _operator_after_flips(
                adjacency, old_faces, faces, n, w_cross=w_cross, classes=cls, sheets=sheets
            )

    # Every vertex is held within hold_voxels of where it started during the Taubin steps;
    # after the first _FLIP_AFTER of them the triangles are relaxed and flipped once, so the
    # rest run on near-equilateral ones.
    hold = {"anchor": x.copy(), "to_voxels": _to_voxels(surface, topo), "half": float(hold_voxels)}
    first = int(iterations)
    if flip_edges and kinds is not None and int(iterations) > _FLIP_AFTER:
        first = _FLIP_AFTER
    x = _taubin_steps(x, lap, lam, mu, first, **hold)
    if first < int(iterations):
        x = relax(x)
        flip(x)
        x = _taubin_steps(x, lap, lam, mu, int(iterations) - first, **hold)
    if fair_passes and kinds is not None:
        from meshsmooth.multilabel._kernels.steps import fair_steps

        interface = kinds == INTERFACE
        x = fair_steps(
            x,
            faces,
            *adjacency,
            interface,
            interface if frozen is None else interface & ~frozen,
            passes=fair_passes,
            beta=_FAIR_STEP,
            cap=_FAIR_CAP * _voxel_size(surface, topo),
        )
    if preserve_volume and sheets is not None and kinds is not None and sheets["split_curves"]:
        # The curves a region splits slide within its surface to give back the volume the
        # smoothing moved across them, before relaxation and flips even out the triangles.
        x = _slide_split_curves(
            x,
            faces,
            face_labels,
            kinds,
            adjacency,
            sheets,
            regions,
            topo,
            _voxel_size(surface, topo),
            anchor=hold["anchor"],
            to_voxels=hold["to_voxels"],
            frozen=frozen,
        )
    n_pass = int(passes) if flip_edges else 0
    for i in range(n_pass + 1):
        x = relax(x)
        if i == n_pass:
            break
        flip(x)
    info = _smoothing_info(
        iterations=iterations,
        lam=lam,
        mu=mu,
        w_cross=w_cross,
        fair_passes=fair_passes,
        relax_iterations=relax_iterations,
        hold_voxels=hold_voxels,
        flip_edges=flip_edges,
        passes=n_pass,
        edge_flips=n_flips,
        placement=placement,
        regions=regions,
        sheets=sheets,
        kinds=kinds,
    )
    mend = (flip_edges or mend_flips) and kinds is not None
    x, faces, record, pairs, sliver_flips = _restore_volumes(
        x,
        faces,
        surface,
        topo,
        sheets,
        preserve_volume=preserve_volume,
        newton_steps=newton_steps,
        mend=mend,
        flip_labels=face_labels if flip_labels is None else flip_labels,
        kinds=kinds if relax_kinds is None else relax_kinds,
        lap=lap,
        relax_iterations=relax_iterations,
    )
    if sliver_flips is not None:
        n_flips += sliver_flips
        info["edge_flips"] = int(n_flips)
    info["volume_correction" if preserve_volume else "crossing_repair"] = record
    return _result_surface(surface, topo, faces, face_labels, stair_faces, x, info), pairs, n_flips


def _sheets_for(topo, regions):
    """:func:`region_sheets` of the cached surface ``topo`` for ``regions`` (cached with
    it); None without regions."""
    if not regions:
        return None
    cache = topo.setdefault("sheets", {})
    if regions not in cache:
        cache[regions] = region_sheets(topo["faces"], topo["face_labels"], topo["classes"]["kind"], regions)
    return cache[regions]


def _operator_for(topo, n, w_cross, regions, sheets):
    """The operator of the surface's own faces, its classes and the faces' adjacency:
    ``(L, classes, (indptr, indices))``, cached with the topology."""
    faces, face_labels = topo["faces"], topo["face_labels"]
    if "adjacency" not in topo:
        topo["adjacency"] = build_adjacency(faces, n)[:2]
    adjacency = topo["adjacency"]
    # The operator of the surface's own faces depends only on them, w_cross and the regions.
    ops = topo.setdefault("operators", {})
    key = (float(w_cross), regions)
    if key not in ops:
        while len(ops) >= 2:  # a w_cross slider: keep the last two (5 MB each on BraTS)
            del ops[next(iter(ops))]
        ops[key] = build_multilabel_operator(
            faces, face_labels, n, w_cross=w_cross, classes=topo["classes"], adjacency=adjacency, sheets=sheets
        )
    lap, cls = ops[key]
    return lap, cls, adjacency


def _frozen_rules(frozen, face_labels, faces, kinds):
    """``(flip_labels, relax_kinds)`` that keep the ``frozen`` vertices out of the flips and
    the relaxation; ``(None, None)`` where nothing is frozen (or without vertex classes)."""
    if frozen is None or kinds is None:
        return None, None
    # No flip of an edge with a frozen vertex on its two faces (a face touching one
    # gets labels of its own, so no pair matches), no relaxation of frozen vertices.
    touch = np.flatnonzero(frozen[faces].any(axis=1))
    flip_labels = face_labels.copy()
    flip_labels[touch] = -1 - np.arange(len(touch))[:, None]
    relax_kinds = kinds.copy()
    relax_kinds[frozen] = CORNER
    return flip_labels, relax_kinds


def _smoothing_info(
    *,
    iterations,
    lam,
    mu,
    w_cross,
    fair_passes,
    relax_iterations,
    hold_voxels,
    flip_edges,
    passes,
    edge_flips,
    placement,
    regions,
    sheets,
    kinds,
) -> dict:
    """``meta['smoothing']`` of one run, before its volume-correction record."""
    info = {
        "iterations": int(iterations),
        "lam": float(lam),
        "mu": float(mu),
        "w_cross": float(w_cross),
        "fair_passes": int(fair_passes) if kinds is not None else 0,
        "relax_iterations": int(relax_iterations),
        "hold_voxels": float(hold_voxels),
        "flip_edges": bool(flip_edges),
        "passes": int(passes),
        "edge_flips": int(edge_flips),
        "placement": placement,
    }
    if regions:
        info["regions"] = [list(r) for r in regions]
        info["region_split_curve_vertices"] = sheets["split_curves"]
        info["region_free_corners"] = sheets["free_corners"]
    if kinds is not None:
        info["vertex_classes"] = {
            "interface": int(np.sum(kinds == INTERFACE)),
            "curve": int(np.sum(kinds == CURVE)),
            "corner": int(np.sum(kinds == CORNER)),
        }
    return info


def _restore_volumes(
    x, faces, surface, topo, sheets, *, preserve_volume, newton_steps, mend, flip_labels, kinds, lap, relax_iterations
):
    """The volume correction (or, without ``preserve_volume``, the crossing repair alone) and,
    where ``mend`` and it left no crossing, the mending of the near-flat faces it folded:
    ``(x, faces, record, crossing pairs, sliver flips)``, the flips None where nothing was
    mended. ``flip_labels``, ``kinds``: the flips' labels and the relaxation's classes."""
    n = surface.n_vertices
    face_labels = topo["face_labels"]
    comp, targets, movable = topo["components"], topo["targets"], topo["movable"]
    system = None
    if preserve_volume:
        if "volume_system" not in topo and comp["n_components"]:
            topo["volume_system"] = _VolumeSystem(
                topo["faces"], comp["face_component"], n, comp["n_components"], movable
            )
        system = topo.get("volume_system")
        if system is not None:
            system = system.with_faces(faces)
    smoothed = x
    reuse = {}  # the crossing repair's local indexes, for the sliver mending
    x, vinfo, pairs = _correct_without_crossings(
        x,
        faces,
        comp,
        targets,
        movable,
        staircase=surface.staircase_vertices,
        contacts=topo["contact_copies"],
        steps=newton_steps,
        system=system,
        correct=bool(preserve_volume),
        weights=None if sheets is None else sheets["weights"],
        reuse=reuse,
    )
    flips = None
    if preserve_volume and mend and system is not None and not pairs:
        x, faces, mended, sliver_flips = _mend_slivers(
            x,
            faces,
            face_labels,
            flip_labels,
            kinds,
            lap,
            topo["curve_ends"],
            comp,
            targets,
            movable,
            staircase=surface.staircase_vertices,
            steps=newton_steps,
            weights=None if sheets is None else sheets["weights"],
            relax_iterations=relax_iterations,
            reuse=reuse,
        )
        if mended:
            flips = sliver_flips
            res = _max_residual(x, faces, comp["face_component"], comp["n_components"], targets)
            vinfo = {
                **vinfo,
                "slivers_mended": mended,
                "sliver_flips": int(sliver_flips),
                "max_rel_residual": res,
                "max_move_mm": float(np.linalg.norm(x - smoothed, axis=1).max()),
            }
    if not preserve_volume:
        return x, faces, vinfo, pairs, flips
    # Specks: components under _SPECK_VOXELS voxels, held at their volume as small bumps or
    # pits (positive targets: a cavity's wall, a shell of its own, has a negative one).
    specks = int(np.count_nonzero((targets > 0) & (targets < (_SPECK_VOXELS - 0.5) * surface.voxel_volume)))
    record = {**vinfo, "components": comp["n_components"], "specks": specks, "speck_voxels": _SPECK_VOXELS}
    return x, faces, record, pairs, flips


def _result_surface(surface, topo, faces, face_labels, stair_faces, x, info):
    """The smoothed surface: ``surface`` with positions ``x``, triangles ``faces`` and
    ``meta['smoothing']`` ``info``."""
    # Copies: the cached topology arrays must not be shared with the caller. Where no edge
    # is flipped the triangles are the surface's own, and so are its rows.
    if faces is topo["faces"]:
        out = replace(
            surface,
            faces=surface.faces.copy(),
            face_labels=surface.face_labels.copy(),
            staircase_faces=surface.staircase_faces.copy(),
        )
    else:
        out = replace(surface, faces=faces, face_labels=face_labels.copy(), staircase_faces=stair_faces.copy())
    return out.with_vertices(x, smoothing=info)
