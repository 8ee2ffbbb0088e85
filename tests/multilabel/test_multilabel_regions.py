"""Region-aware smoothing of the conforming surface: composite regions (BraTS tumour core,
whole tumour, enhancing tumour) kept smooth where the labels inside them meet.

Checked against dense references (the operator's weights from the faces, the vertex
weights from the label pairs), against the same smoothing without regions (a region's
curvature spread falls, every label keeps its voxel volume and watertight surface, no
crossing), and through the pipeline's defaults.
"""

from __future__ import annotations

import importlib

import numpy as np
import pytest

from meshsmooth.core.errors import ParameterError
from meshsmooth.core.labels import SCHEMAS
from meshsmooth.core.mesh import topology_report
from meshsmooth.core.volume import LabelVolume
from meshsmooth.metrics.curvature import compute_curvature
from meshsmooth.metrics.quality import compute_aspect_ratio, count_self_intersections
from meshsmooth.multilabel.classes import CORNER, CURVE, INTERFACE, classify_vertices
from meshsmooth.multilabel.operator import build_multilabel_operator
from meshsmooth.multilabel.pipeline import (
    REGION_PRIORITY,
    extract_multilabel_regions,
    smooth_multilabel_regions,
    smoothing_regions,
)
from meshsmooth.multilabel.regions import _CORRECTION_BASE, region_sheets
from meshsmooth.multilabel.smooth import smooth_multilabel
from meshsmooth.multilabel.surface import extract_multilabel_surface
from meshsmooth.multilabel.volume import correct_volumes, label_components
from tests.multilabel.test_multilabel import area_weighted_h_sigma, check_label_surfaces, signed_volume

CORE = (1, 3)
WHOLE = (1, 2, 3)
REGIONS = (CORE, WHOLE)


def check_labels_and_regions(surface, lab, regions):
    """Every label and region watertight, outward, at its voxel volume; no crossing."""
    check_label_surfaces(surface, lab, 1.0)
    for vals in regions:
        m = surface.region_mesh(list(vals))
        assert topology_report(m.faces)["watertight"], vals
        assert signed_volume(m.vertices, m.faces) == pytest.approx(float(np.isin(lab, vals).sum()), rel=1e-9)
    assert count_self_intersections(surface.vertices, surface.faces)["pairs"] == 0


def core_in_shell(n=24, r_core=6.5, r_shell=9.5):
    """A ball of label 2 around a ball cut by an oblique plane into labels 1 and 3:
    the core {1, 3} meets the shell along a staircase junction curve (1, 2, 3)."""
    g = np.mgrid[:n, :n, :n].astype(float) - (n - 1) / 2
    r = np.sqrt((g**2).sum(0))
    lab = np.zeros(r.shape, np.int16)
    lab[r <= r_shell] = 2
    core = r <= r_core
    side = g[0] + 0.4 * g[1] + 0.2 * g[2] < 0.3
    lab[core & side] = 1
    lab[core & ~side] = 3
    return lab


@pytest.fixture(scope="module")
def shell():
    lab = core_in_shell()
    return lab, extract_multilabel_surface(LabelVolume(lab, np.eye(4)))


def _labels_around(faces, face_labels, n):
    around = [set() for _ in range(n)]
    pairs = [set() for _ in range(n)]
    for f, (a, b) in zip(faces, face_labels):
        for v in f:
            around[v].update((int(a), int(b)))
            pairs[v].add((min(int(a), int(b)), max(int(a), int(b))))
    return around, pairs


def test_region_sheets_against_the_label_pairs_of_every_vertex(shell):
    lab, s = shell
    kind = classify_vertices(s.faces, s.face_labels, s.n_vertices)["kind"]
    sh = region_sheets(s.faces, s.face_labels, kind, REGIONS)
    base = int(s.face_labels.max()) + 1
    around, pairs = _labels_around(s.faces, s.face_labels, s.n_vertices)
    curves = np.flatnonzero(kind == CURVE)
    assert len(curves) and sh["split_curves"] == len(curves)
    for v in range(s.n_vertices):
        if kind[v] == INTERFACE:
            ((a, b),) = pairs[v]
            assert sh["vertex_pair"][v] == a * base + b
        else:
            assert sh["vertex_pair"][v] == -1
        if kind[v] == CURVE:
            # Every curve here is where 1, 3 (the core) meet 2: the core splits it and
            # the sheet between 1 and 3, inside the core, is the one left behind.
            assert around[v] == {1, 2, 3}
            assert sh["internal_pair"][v] == 1 * base + 3
        # Weights: the first region's surface (a 1|2 or 2|3 face) 0.5 ** 2, the whole
        # surface's only (0|2) 0.5 ** 1, inside both (1|3) 1.
        cost = max({(1, 2): 2, (2, 3): 2, (0, 2): 1, (1, 3): 0}[p] for p in pairs[v])
        assert sh["weights"][v] == pytest.approx(_CORRECTION_BASE**cost)
    # Without regions: nothing split, every weight 1.
    none = region_sheets(s.faces, s.face_labels, kind, ())
    assert none["split_curves"] == 0 and np.all(none["internal_pair"] == -1) and np.all(none["weights"] == 1)


def test_operator_with_regions_matches_a_dense_reference(shell):
    lab, s = shell
    w_cross = 0.3
    cls = classify_vertices(s.faces, s.face_labels, s.n_vertices)
    kind = cls["kind"]
    sh = region_sheets(s.faces, s.face_labels, kind, REGIONS)
    lap, _ = build_multilabel_operator(s.faces, s.face_labels, s.n_vertices, w_cross=w_cross, sheets=sh)
    n = s.n_vertices
    edge_pairs = {}
    for f, (a, b) in zip(s.faces, s.face_labels):
        for i in range(3):
            e = tuple(sorted((int(f[i]), int(f[(i + 1) % 3]))))
            edge_pairs.setdefault(e, set()).add((min(int(a), int(b)), max(int(a), int(b))))
    ref = np.zeros((n, n))
    for (a, b), p in edge_pairs.items():
        for u, v in ((a, b), (b, a)):
            if kind[u] == INTERFACE:
                ref[u, v] = 1.0
            elif kind[u] == CURVE:
                if len(p) >= 2:
                    ref[u, v] = 1.0  # along the curve
                elif kind[v] == INTERFACE:
                    ref[u, v] = 0.0 if p == {(1, 3)} else 1.0  # the core's surface, not inside it
                else:
                    ref[u, v] = w_cross
    deg = ref.sum(axis=1)
    mov = deg > 0
    ref[mov] /= deg[mov, None]
    ref[mov, np.flatnonzero(mov)] -= 1.0
    dense = lap.toarray()
    assert np.allclose(dense, ref)
    # The rule is what changed: without regions the same curve rows use w_cross.
    plain, _ = build_multilabel_operator(s.faces, s.face_labels, s.n_vertices, w_cross=w_cross)
    curve = kind == CURVE
    assert not np.allclose(plain.toarray()[curve], dense[curve])
    assert np.allclose(plain.toarray()[~curve], dense[~curve])


def test_a_region_gets_smoother_and_every_label_keeps_its_volume(shell):
    lab, s = shell
    plain = smooth_multilabel(s)
    aware = smooth_multilabel(s, regions=[list(CORE), list(WHOLE)])
    # Measured: the core {1, 3} 0.179 -> 0.119 1/mm; its labels, which meet its
    # surface at a crease, 0.283 -> 0.305 and 0.273 -> 0.286; the shell 0.181 -> 0.165.
    core0 = area_weighted_h_sigma(*_vf(plain.region_mesh(list(CORE))))
    core1 = area_weighted_h_sigma(*_vf(aware.region_mesh(list(CORE))))
    assert core1 < 0.8 * core0
    shell0 = area_weighted_h_sigma(*_vf(plain.label_mesh(2)))
    shell1 = area_weighted_h_sigma(*_vf(aware.label_mesh(2)))
    assert shell1 < shell0
    check_labels_and_regions(aware, lab, (CORE, WHOLE))
    info = aware.meta["smoothing"]
    assert info["regions"] == [list(CORE), list(WHOLE)]
    assert info["region_split_curve_vertices"] > 0
    assert info["volume_correction"]["max_rel_residual"] < 1e-9
    assert "regions" not in plain.meta["smoothing"]


def core_of_three_in_shell(n=24, r_core=6.5, r_shell=9.5):
    """A ball of label 2 around a ball cut in three sectors, labels 1, 3 and 4, that
    meet along an oblique axis: that junction curve (1, 3, 4) lies inside the core
    {1, 3, 4} and ends on its surface at corners where all four labels meet."""
    g = np.mgrid[:n, :n, :n].astype(float) - (n - 1) / 2
    r = np.sqrt((g**2).sum(0))
    lab = np.zeros(r.shape, np.int16)
    lab[r <= r_shell] = 2
    core = r <= r_core
    u = g[0] + 0.3 * g[2]
    w = g[1] - 0.2 * g[2]
    lab[core & (u <= 0)] = 1
    lab[core & (u > 0) & (w > 0)] = 3
    lab[core & (u > 0) & (w <= 0)] = 4
    return lab


THREE_CORE = ((1, 3, 4), (1, 2, 3, 4))


@pytest.fixture(scope="module")
def three_core():
    lab = core_of_three_in_shell()
    return lab, extract_multilabel_surface(LabelVolume(lab, np.eye(4)))


def _fan_region(v, faces, face_labels, regions):
    """Brute force: the first region with a face of its surface at vertex ``v``, if those
    faces make one closed fan around it (walked edge to edge), else -1; and that
    region's neighbours of ``v``."""
    around = [i for i, f in enumerate(faces) if v in f]
    for r, region in enumerate(regions):
        on = [i for i in around if (face_labels[i][0] in region) != (face_labels[i][1] in region)]
        if not on:
            continue
        edges = [tuple(int(u) for u in faces[i] if u != v) for i in on]
        ends = [u for e in edges for u in e]
        if len(on) < 3 or any(ends.count(u) != 2 for u in ends):
            return -1, set()
        # Walk the fan: from one edge to the other edge through each shared neighbour.
        todo, seen, stack = list(edges), set(), [edges[0]]
        while stack:
            e = stack.pop()
            if e in seen:
                continue
            seen.add(e)
            stack += [x for x in todo if x not in seen and set(x) & set(e)]
        return (r, set(ends)) if len(seen) == len(edges) else (-1, set())
    return -1, set()


def test_corners_move_on_the_first_region_whose_surface_is_a_disk_there(three_core):
    lab, s = three_core
    cls = classify_vertices(s.faces, s.face_labels, s.n_vertices)
    kind = cls["kind"]
    sh = region_sheets(s.faces, s.face_labels, kind, THREE_CORE)
    corners = np.flatnonzero(kind == CORNER)
    around, _ = _labels_around(s.faces, s.face_labels, s.n_vertices)
    assert any(around[c] == {1, 2, 3, 4} for c in corners)
    ref = np.full(s.n_vertices, -1)
    nbrs = {}
    for c in corners:
        ref[c], nbrs[c] = _fan_region(c, s.faces.tolist(), s.face_labels.tolist(), THREE_CORE)
    assert np.array_equal(sh["corner_region"], ref)
    assert sh["free_corners"] == np.count_nonzero(ref >= 0) > 0
    # Where the core's three labels end on its surface, the corner is a regular point of it.
    assert all(ref[c] == 0 for c in corners if around[c] == {1, 2, 3, 4})
    # The operator: a free corner's row averages its neighbours on that surface.
    lap, _ = build_multilabel_operator(s.faces, s.face_labels, s.n_vertices, classes=cls, sheets=sh)
    dense = lap.toarray()
    for c in corners:
        row = np.zeros(s.n_vertices)
        if ref[c] >= 0:
            row[sorted(nbrs[c])] = 1.0 / len(nbrs[c])
            row[c] = -1.0
        assert np.allclose(dense[c], row), c
    # Without regions corners keep empty rows.
    plain, _ = build_multilabel_operator(s.faces, s.face_labels, s.n_vertices, classes=cls)
    assert np.all(plain.toarray()[corners] == 0)


def test_free_corners_make_the_region_smoother_and_keep_every_volume(three_core, monkeypatch):

    lab, s = three_core
    aware = smooth_multilabel(s, regions=THREE_CORE)
    kind = classify_vertices(s.faces, s.face_labels, s.n_vertices)["kind"]
    free = region_sheets(s.faces, s.face_labels, kind, THREE_CORE)["corner_region"] >= 0
    assert aware.meta["smoothing"]["region_free_corners"] == np.count_nonzero(free)
    # The same with every corner held (the rule before corners moved), from a fresh
    # topology (the sheets are cached with it).
    monkeypatch.setattr(
        importlib.import_module("meshsmooth.multilabel.regions"),
        "_corner_regions",
        lambda *a: np.full(len(a[2]), -1, np.int64),
    )
    monkeypatch.setattr(importlib.import_module("meshsmooth.multilabel.topology"), "_TOPOLOGY_CACHE", {})
    held = smooth_multilabel(s, regions=THREE_CORE)
    still = smooth_multilabel(s, regions=THREE_CORE, preserve_volume=False)
    monkeypatch.undo()
    moving = smooth_multilabel(s, regions=THREE_CORE, preserve_volume=False)
    # Before the volume correction (which moves every vertex a little), held corners stay.
    assert np.array_equal(still.vertices[free], s.vertices[free])
    assert np.linalg.norm(moving.vertices[free] - s.vertices[free], axis=1).min() > 0.02
    # A held corner is a spike on the core's surface: measured, its mean curvature
    # 0.280 and 0.274 1/mm against 0.257 and 0.237 free, on a ball of 1/r = 0.154.
    core = list(THREE_CORE[0])
    spike = []
    for out in (aware, held):
        m = out.region_mesh(core)
        at = np.isin(m.meta["multilabel_vertex_index"], np.flatnonzero(free))
        h = compute_curvature(m.vertices, m.faces).mean
        spike.append(np.abs(h[at] - 1 / 6.5))
    assert np.all(spike[0] < spike[1])
    check_labels_and_regions(aware, lab, THREE_CORE)


def test_regions_are_checked_and_normalised(shell):
    _, s = shell
    for bad in ("tumor_core", [[1.5]], [[-1]], [[True]], [3], 7, [["a"]], [[None]], [[float("nan")]]):
        with pytest.raises(ParameterError, match="region"):
            smooth_multilabel(s, iterations=1, regions=bad)
    out = smooth_multilabel(s, iterations=2, regions=[[3, 1], (1, 3), [], [2, 1, 3]])
    assert out.meta["smoothing"]["regions"] == [[1, 3], [1, 2, 3]]
    # No region, or one of a label the surface lacks (it splits no curve and bounds no
    # face): the plain result, bit for bit.
    ref = smooth_multilabel(s, iterations=2)
    for same in (None, [], [[7]]):
        assert np.array_equal(smooth_multilabel(s, iterations=2, regions=same).vertices, ref.vertices), same


def test_weighted_volume_correction_moves_low_weight_vertices_less():
    lab = np.zeros((4, 4, 4), np.int16)
    lab[1:3, 1:3, 1:3] = 1
    s = extract_multilabel_surface(LabelVolume(lab, np.eye(4)))
    comp = label_components(s.faces, s.face_labels, s.n_vertices)
    centre = s.vertices.mean(axis=0)
    shrunk = centre + 0.9 * (s.vertices - centre)
    top = s.vertices[:, 2] > centre[2]
    w = np.where(top, 1.0, 0.01)
    target = np.array([8.0])
    plain, _ = correct_volumes(shrunk, s.faces, comp["face_component"], target, steps=8)
    x, info = correct_volumes(shrunk, s.faces, comp["face_component"], target, steps=8, weights=w)
    m = s.label_mesh(1)
    idx = m.meta["multilabel_vertex_index"]
    assert signed_volume(x[idx], m.faces) == pytest.approx(8.0, rel=1e-10)
    assert info["max_rel_residual"] < 1e-10
    move_w = np.linalg.norm(x - shrunk, axis=1)
    move_p = np.linalg.norm(plain - shrunk, axis=1)
    # The bottom barely moves (weight 0.01; measured 3-8 % of its unweighted move, the
    # multiplier being larger); the top takes the volume and moves more than unweighted.
    assert np.all(move_w[~top] < 0.1 * move_p[~top])
    assert move_w[top].min() > move_p[top].max()
    for bad in (np.ones(3), np.where(top, 1.0, 0.0), np.where(top, 1.0, np.nan)):
        with pytest.raises(ParameterError, match="weights"):
            correct_volumes(shrunk, s.faces, comp["face_component"], target, weights=bad)


def test_smoothing_regions_follow_the_priority_and_the_labels_present():
    b15 = SCHEMAS["brats2015"]
    assert REGION_PRIORITY[0] == "tumor_core"
    assert smoothing_regions(b15, [1, 2, 3, 4]) == ((1, 3, 4), (1, 2, 3, 4), (4,))
    # Restricted to the labels on the surface; empty regions and repeats dropped.
    assert smoothing_regions(b15, [1, 2]) == ((1,), (1, 2))
    assert smoothing_regions(b15, [2]) == ((2,),)
    assert smoothing_regions(SCHEMAS["brats2021"], [1, 2, 4]) == ((1, 4), (1, 2, 4), (4,))
    # The 2024 post-treatment resection cavity is in no region.
    assert smoothing_regions(SCHEMAS["brats2024"], [1, 2, 3, 4]) == ((1, 3), (1, 2, 3), (3,))
    assert smoothing_regions(SCHEMAS["generic"], [1, 2, 3]) == ()
    assert smoothing_regions(b15, [1, 2], names=True) == (((1,), (1, 2)), ("tumor_core", "whole_tumor"))


def brats_like():
    """Labels 1-4 nested as in BraTS 2015 (edema around a core of necrosis, a
    non-enhancing patch and an enhancing rim)."""
    n = 22
    g = np.mgrid[:n, :n, :n].astype(float) - (n - 1) / 2
    r = np.sqrt((g**2).sum(0))
    lab = np.zeros(r.shape, np.int16)
    lab[r <= 9] = 2
    lab[r <= 6] = 4
    lab[r <= 4] = 1
    lab[(r <= 6) & (g[0] > 2.5) & (g[1] > 0)] = 3
    return lab


def test_pipeline_smooths_the_schema_regions_by_default_and_can_switch_it_off():
    vol = LabelVolume(brats_like(), np.eye(4), name="synthetic")
    regions = extract_multilabel_regions(vol, schema=SCHEMAS["brats2015"])
    assert regions.regions == ((1, 3, 4), (1, 2, 3, 4), (4,))
    assert regions.region_names == ("tumor_core", "whole_tumor", "enhancing_tumor")
    pairs, notes = smooth_multilabel_regions(regions)
    assert any(
        "kept smooth" in n and n.endswith("tumor_core (1, 3, 4), whole_tumor (1, 2, 3, 4), enhancing_tumor (4)")
        for n in notes
    ), notes
    info = pairs["tumor_core"][1].meta["smoothing"]
    assert info["regions"] == [[1, 3, 4], [1, 2, 3, 4], [4]]
    assert info["region_split_curve_vertices"] > 0
    off, off_notes = smooth_multilabel_regions(regions, params={"region_aware": False})
    assert "regions" not in off["tumor_core"][1].meta["smoothing"]
    assert not any("kept smooth" in n for n in off_notes)
    ref = smooth_multilabel(regions.surface)
    assert np.array_equal(off["tumor_core"][1].vertices, ref.region_mesh([1, 3, 4]).vertices)
    assert not np.array_equal(pairs["tumor_core"][1].vertices, off["tumor_core"][1].vertices)
    with pytest.raises(ParameterError, match="region_aware"):
        smooth_multilabel_regions(regions, params={"region_aware": "yes"})
    # Generic labels: no regions, the plain smoothing.
    generic = extract_multilabel_regions(vol, schema=SCHEMAS["generic"])
    assert generic.regions == ()


def test_run_pipeline_passes_its_schema_to_the_conforming_surface():
    from meshsmooth.pipeline import run_pipeline

    vol = LabelVolume(brats_like(), np.eye(4), name="synthetic")
    res = run_pipeline(vol, multilabel=True, iterations=5)
    assert res.schema == "brats2015"
    assert res.items["tumor_core"].smoothed.meta["smoothing"]["regions"] == [[1, 3, 4], [1, 2, 3, 4], [4]]
    generic = run_pipeline(vol, multilabel=True, iterations=5, schema="generic")
    assert all("regions" not in it.smoothed.meta["smoothing"] for it in generic.items.values())


def _vf(m):
    return m.vertices, m.faces


def rim_with_plates(n=26, r_in=7.5, r_out=10.5, count=120, seed=3):
    """A ball of label 4 (an enhancing rim) inside a ball of label 2, with ``count``
    single voxels of label 3 laid on the inner ball's surface (94 components of 1-3
    voxels at seed 3): each meets the rim and the shell along a curve that the core
    {1, 3, 4} splits, like the non-enhancing specks on BraTS pat0002's enhancing rim."""
    from scipy import ndimage as ndi

    g = np.mgrid[:n, :n, :n].astype(float) - (n - 1) / 2
    r = np.sqrt((g**2).sum(0))
    lab = np.zeros(r.shape, np.int16)
    lab[r <= r_out] = 2
    ball = r <= r_in
    lab[ball] = 4
    layer = np.argwhere(ndi.binary_dilation(ball) & ~ball)
    pick = layer[np.random.default_rng(seed).choice(len(layer), count, replace=False)]
    lab[tuple(pick.T)] = 3
    return lab


RIM_REGIONS = ((1, 3, 4), (1, 2, 3, 4), (4,))


@pytest.fixture(scope="module")
def rim():
    lab = rim_with_plates()
    return lab, extract_multilabel_surface(LabelVolume(lab, np.eye(4)))


def test_sliding_the_split_curves_lowers_every_spread_and_keeps_every_volume(rim, monkeypatch):
    """The curves where the specks meet the rim under the core's surface slide within
    that surface (``_slide_split_curves``). Measured sigma (1/mm) without -> with: the
    rim (label 4) 0.506 -> 0.469, the core 0.582 -> 0.552, the shell 0.397 -> 0.372,
    the specks 0.496 -> 0.447."""

    lab, s = rim
    slid = smooth_multilabel(s, regions=RIM_REGIONS)
    monkeypatch.setattr(importlib.import_module("meshsmooth.multilabel.slides"), "_SLIDE_STEPS", 0)
    held = smooth_multilabel(s, regions=RIM_REGIONS)
    monkeypatch.undo()
    for vals in ([4], [1, 3, 4], [2], [3]):
        h = [area_weighted_h_sigma(*_vf(m.region_mesh(vals))) for m in (held, slid)]
        assert h[1] < 0.96 * h[0], (vals, h)
    check_labels_and_regions(slid, lab, RIM_REGIONS)
    ar = compute_aspect_ratio(slid.vertices, slid.faces)
    assert ar.max() < 8, ar.max()


def test_the_curves_slide_within_the_region_surface_and_give_volume_back(rim, monkeypatch):
    """What one slide does, checked against a dense recomputation: only the curve
    vertices the core splits and interface vertices up to three rings from them move;
    each curve vertex moves in the tangent plane of the core's surface there (its faces
    on the core's two sheets), by at most a quarter voxel; the components' volume
    residuals fall; no triangle is folded past aspect ratio 8 that was not (and, on this
    surface, no faces cross that did not before)."""
    import meshsmooth.multilabel.smooth as ms
    from meshsmooth.metrics.quality import find_self_intersections
    from meshsmooth.multilabel.volume import signed_volumes

    lab, s = rim
    seen = []
    real = ms._slide_split_curves

    def spy(x, faces, face_labels, kinds, adjacency, sheets, regions, topo, voxel, **kw):
        out = real(x, faces, face_labels, kinds, adjacency, sheets, regions, topo, voxel, **kw)
        seen.append((x.copy(), out, faces.copy(), face_labels, kinds, sheets, topo))
        return out

    monkeypatch.setattr(ms, "_slide_split_curves", spy)
    smooth_multilabel(s, regions=RIM_REGIONS)
    assert len(seen) == 1
    x, y, faces, fl, kinds, sheets, topo = seen[0]
    d = y - x
    moved = np.linalg.norm(d, axis=1) > 0
    split = sheets["internal_pair"] >= 0
    assert np.count_nonzero(moved & split) > 100
    # Nothing but split curve vertices and interface vertices moves.
    assert not np.any(moved & ~split & (kinds != INTERFACE))
    # Interface movers lie within three rings of a sliding vertex.
    near = split & moved
    for _ in range(3):
        near = near | np.isin(np.arange(len(x)), faces[near[faces].any(axis=1)].ravel())
    assert not np.any(moved & ~near)
    # Each sliding vertex in the tangent plane of the core's surface: the area-weighted
    # normal of its faces not on its internal sheet, wound out of the core.
    core = set(RIM_REGIONS[0])
    base = int(fl.max()) + 1
    for v in np.flatnonzero(moved & split):
        nrm = np.zeros(3)
        for f in np.flatnonzero((faces == v).any(axis=1)):
            a, b = int(fl[f, 0]), int(fl[f, 1])
            if min(a, b) * base + max(a, b) == sheets["internal_pair"][v]:
                continue
            p = x[faces[f]]
            n = np.cross(p[1] - p[0], p[2] - p[0])
            nrm += n if a in core else -n
        nrm /= np.linalg.norm(nrm)
        assert abs(d[v] @ nrm) < 1e-9 * max(1.0, np.linalg.norm(d[v])) + 1e-12, v
        assert np.linalg.norm(d[v]) <= 0.25 + 1e-12
    comp = topo["components"]
    res = [
        np.abs(signed_volumes(p, faces, comp["face_component"], comp["n_components"]) - topo["targets"]).sum()
        for p in (x, y)
    ]
    assert res[1] < 0.9 * res[0], res
    ar0, ar1 = compute_aspect_ratio(x, faces), compute_aspect_ratio(y, faces)
    assert not np.any((ar1 > 8) & (ar1 > ar0))
    before = {tuple(p) for p in np.sort(find_self_intersections(x, faces), axis=1).tolist()}
    after = {tuple(p) for p in np.sort(find_self_intersections(y, faces), axis=1).tolist()}
    assert after <= before
