"""Conforming multi-label surfaces: topology, shared interfaces, junctions, volume fidelity.

Truth: voxel counts, analytic shapes, a dense operator written here, independent
marching cubes + Taubin on the same labels, and the real BraTS 2015 cases.
"""

import importlib
from dataclasses import replace

import numpy as np
import pytest
from conftest import BRATS_VOXELS
from helpers_labels import noisy_labels

from meshsmooth.core.errors import EmptyLabelError, LabelMapError, MeshError, ParameterError
from meshsmooth.core.mesh import Mesh, topology_report
from meshsmooth.core.volume import LabelVolume
from meshsmooth.metrics.curvature import compute_curvature
from meshsmooth.metrics.quality import compute_signed_volume
from meshsmooth.metrics.revoxelize import compute_dice, compute_winding_grid, voxelize_mesh
from meshsmooth.multilabel._kernels import _shared as kernels_shared
from meshsmooth.multilabel._kernels import flips as kernels_flips
from meshsmooth.multilabel._kernels import operator as kernels_operator
from meshsmooth.multilabel._kernels import steps as kernels_steps
from meshsmooth.multilabel._kernels import surface as kernels_surface
from meshsmooth.multilabel._kernels import volume as kernels_volume
from meshsmooth.multilabel.classes import CORNER, CURVE, INTERFACE, classify_vertices
from meshsmooth.multilabel.measure import compute_staircase_distance
from meshsmooth.multilabel.operator import build_multilabel_operator
from meshsmooth.multilabel.pipeline import multilabel_pipeline
from meshsmooth.multilabel.smooth import smooth_multilabel
from meshsmooth.multilabel.surface import (
    MultiLabelSurface,
    compute_component_volumes,
    drop_small_components,
    extract_multilabel_surface,
)
from meshsmooth.multilabel.volume import correct_volumes, label_components, volume_jacobian


class _KernelModules:
    """The multi-label kernel modules read as one namespace: ``MULTILABEL_KERNELS.name`` is the
    kernel of that name in whichever stage module defines it."""

    _modules = (kernels_shared, kernels_flips, kernels_operator, kernels_steps, kernels_surface, kernels_volume)

    def __getattr__(self, name):
        if name == "_compiled":
            return kernels_shared.compiled
        for module in self._modules:
            if hasattr(module, name):
                return getattr(module, name)
        raise AttributeError(name)


MULTILABEL_KERNELS = _KernelModules()

# ---------------------------------------------------------------------------
# Synthetic label maps
# ---------------------------------------------------------------------------


def _grid(n):
    return np.mgrid[:n, :n, :n].astype(float) - (n - 1) / 2


def adjacent_boxes():
    lab = np.zeros((12, 10, 9), np.int16)
    lab[2:6, 2:8, 2:7] = 1
    lab[6:10, 3:7, 2:6] = 2
    return lab


def nested_balls():
    g = _grid(20)
    r = np.sqrt((g**2).sum(0))
    lab = np.zeros(r.shape, np.int16)
    lab[r <= 7] = 2
    lab[r <= 4] = 1
    return lab


def three_sectors():
    """A ball cut in three labels meeting along its axis (three-way junction curves)."""
    g = _grid(18)
    r = np.sqrt((g**2).sum(0))
    lab = np.zeros(r.shape, np.int16)
    inside = r <= 7
    lab[inside & (g[0] <= 0)] = 2
    lab[inside & (g[0] > 0) & (g[1] > 0)] = 1
    lab[inside & (g[0] > 0) & (g[1] <= 0)] = 3
    return lab


def random_labels(seed, shape=(8, 9, 7), n_labels=4):
    rng = np.random.default_rng(seed)
    lab = rng.integers(0, n_labels + 1, size=shape).astype(np.int16)
    lab[rng.random(shape) < 0.3] = 0
    return lab


AFFINES = {
    "identity": np.eye(4),
    "anisotropic": np.diag([0.9, 1.1, 2.0, 1.0]),
    "mirrored": np.array([[-1.0, 0, 0, 10], [0, 1.2, 0, -5], [0, 0, 0.8, 3], [0, 0, 0, 1]]),
    "brats": np.array([[-1.0, 0, 0, 0], [0, -1, 0, 239], [0, 0, 1, 0], [0, 0, 0, 1]]),
    "oblique": np.array([[0.8, 0.6, 0, 1], [-0.6, 0.8, 0, 2], [0, 0, 1.5, 3], [0, 0, 0, 1]]),
}

SYNTHETIC = {
    "adjacent_boxes": adjacent_boxes,
    "nested_balls": nested_balls,
    "three_sectors": three_sectors,
    "random0": lambda: random_labels(0),
    "random1": lambda: random_labels(1, n_labels=2),
    "random2": lambda: random_labels(2, shape=(6, 6, 6), n_labels=5),
}


def signed_volume(v, f):
    v = v - v.mean(axis=0)
    return float(np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6.0)


def compute_aspect_ratio(v, f):
    """R / (2 r) per triangle from its edge lengths (1 for equilateral)."""
    p = v[f]
    a = np.linalg.norm(p[:, 1] - p[:, 2], axis=1)
    b = np.linalg.norm(p[:, 2] - p[:, 0], axis=1)
    c = np.linalg.norm(p[:, 0] - p[:, 1], axis=1)
    s = 0.5 * (a + b + c)
    den = 8.0 * (s - a) * (s - b) * (s - c)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = a * b * c / den
    return np.where(den > 0, np.maximum(r, 1.0), np.inf)


def count_crossings(v, f):
    """Brute force over candidate pairs: vertex-disjoint triangles where an edge of one
    pierces the other. Candidates: every pair of faces whose centroids are closer than
    the largest face diameter (a superset of the pairs that can touch)."""
    from scipy.spatial import cKDTree

    p = v[f]
    cen = p.mean(axis=1)
    diam = 2.0 * np.linalg.norm(p - cen[:, None], axis=2).max()
    pairs = np.array(sorted(cKDTree(cen).query_pairs(diam)), dtype=np.int64).reshape(-1, 2)
    share = (f[pairs[:, 0], :, None] == f[pairs[:, 1], None, :]).any(axis=(1, 2))
    pairs = pairs[~share]
    a, b = p[pairs[:, 0]], p[pairs[:, 1]]
    return int((_edges_pierce(a, b) | _edges_pierce(b, a)).sum())


def _edges_pierce(tri_a, tri_b):
    """Does any edge of triangles ``tri_a`` (k, 3, 3) cross the interior of ``tri_b``?"""
    tri_a, tri_b = np.broadcast_arrays(tri_a, tri_b)
    out = np.zeros(len(tri_a), bool)
    p0, p1, p2 = tri_b[:, 0], tri_b[:, 1], tri_b[:, 2]
    nrm = np.cross(p1 - p0, p2 - p0)
    for e in range(3):
        q0, q1 = tri_a[:, e], tri_a[:, (e + 1) % 3]
        d0 = np.einsum("ij,ij->i", q0 - p0, nrm)
        d1 = np.einsum("ij,ij->i", q1 - p0, nrm)
        straddle = d0 * d1 < 0
        t = d0 / np.where(straddle, d0 - d1, 1.0)
        x = q0 + t[:, None] * (q1 - q0)
        inside = np.ones(len(x), bool)
        for a, b in ((p0, p1), (p1, p2), (p2, p0)):
            inside &= np.einsum("ij,ij->i", np.cross(b - a, x - a), nrm) > 0
        out |= straddle & inside
    return out


def area_weighted_h_sigma(v, f):
    cur = compute_curvature(v, f)
    ok = np.isfinite(cur.mean) & (cur.mixed_area > 0)
    h, w = cur.mean[ok], cur.mixed_area[ok]
    m = np.average(h, weights=w)
    return float(np.sqrt(np.average((h - m) ** 2, weights=w)))


def check_label_surfaces(surface, lab, vv, *, rel=1e-9):
    """Every label watertight, outward, enclosing exactly its voxels."""
    for value in np.unique(lab[lab != 0]):
        m = surface.label_mesh(int(value))
        rep = topology_report(m.faces)
        assert rep["watertight"], (int(value), rep)
        truth = float((lab == value).sum()) * vv
        assert signed_volume(m.vertices, m.faces) == pytest.approx(truth, rel=rel)


# ---------------------------------------------------------------------------
# Extraction
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("case", sorted(SYNTHETIC))
@pytest.mark.parametrize("aff", sorted(AFFINES))
def test_staircase_encloses_voxels_exactly(case, aff):
    lab = SYNTHETIC[case]()
    vol = LabelVolume(lab, AFFINES[aff])
    s = extract_multilabel_surface(vol)
    assert s.voxel_counts == {int(v): int((lab == v).sum()) for v in np.unique(lab) if v}
    check_label_surfaces(s, lab, vol.voxel_volume)
    # The union of all labels (the background's complement) too.
    m = s.region_mesh(s.labels)
    assert topology_report(m.faces)["watertight"]
    assert signed_volume(m.vertices, m.faces) == pytest.approx((lab != 0).sum() * vol.voxel_volume)


@pytest.mark.parametrize("aff", ["identity", "mirrored", "oblique"])
def test_vertices_lie_on_voxel_corners_in_world_mm(aff):
    lab = adjacent_boxes()
    vol = LabelVolume(lab, AFFINES[aff])
    s = extract_multilabel_surface(vol)
    m = s.label_mesh(1, staircase=True)
    inv = np.linalg.inv(vol.affine)
    ijk = m.vertices @ inv[:3, :3].T + inv[:3, 3]
    # Label 1 is a box without splits: every vertex is a voxel corner (half-integer).
    assert np.allclose(ijk + 0.5, np.round(ijk + 0.5), atol=1e-9)
    idx = np.argwhere(lab == 1)
    assert np.allclose(ijk.min(axis=0), idx.min(axis=0) - 0.5)
    assert np.allclose(ijk.max(axis=0), idx.max(axis=0) + 0.5)


def test_adjacent_labels_share_interface_vertices_and_faces():
    lab = adjacent_boxes()
    s = smooth_multilabel(extract_multilabel_surface(LabelVolume(lab, np.eye(4))))
    shared = np.flatnonzero(np.all(np.sort(s.face_labels, axis=1) == [1, 2], axis=1))
    # Interface: the 4 x 4 voxel faces at i = 5.5 between the two boxes, 2 triangles each.
    assert len(shared) == 2 * 4 * 4
    m1, m2 = s.label_mesh(1), s.label_mesh(2)
    f1 = set(m1.meta["multilabel_face_index"].tolist())
    f2 = set(m2.meta["multilabel_face_index"].tolist())
    assert set(shared.tolist()) == f1 & f2
    # Zero gap: the same multi-label vertices, at bit-identical positions, in both.
    v_shared = np.unique(s.faces[shared])
    for m in (m1, m2):
        local = np.searchsorted(m.meta["multilabel_vertex_index"], v_shared)
        assert np.array_equal(m.meta["multilabel_vertex_index"][local], v_shared)
        assert np.array_equal(m.vertices[local], s.vertices[v_shared])
    # Shared faces are reoriented: opposite windings in the two label meshes.
    i1 = np.searchsorted(m1.meta["multilabel_face_index"], shared[0])
    i2 = np.searchsorted(m2.meta["multilabel_face_index"], shared[0])
    g1 = m1.meta["multilabel_vertex_index"][m1.faces[i1]]
    g2 = m2.meta["multilabel_vertex_index"][m2.faces[i2]]
    assert sorted(g1) == sorted(g2)
    assert any(np.array_equal(g1, np.roll(g2[::-1], k)) for k in range(3))


NONMANIFOLD = {
    # Two voxels of one label touching along an edge only.
    "edge_pair": ({(1, 1, 1): 1, (2, 2, 1): 1}, 1, 0),
    # ... along a corner only: two separate components, split at the corner.
    "corner_pair": ({(1, 1, 1): 1, (2, 2, 2): 1}, 2, 1),
    # One label diagonal across an edge, two different labels on the other diagonal.
    "edge_three_labels": ({(1, 1, 1): 1, (2, 2, 1): 1, (2, 1, 1): 2, (1, 2, 1): 3}, None, None),
    # Two labels both diagonal at an edge.
    "edge_two_labels": ({(1, 1, 1): 1, (2, 2, 1): 1, (2, 1, 1): 2, (1, 2, 1): 2}, None, None),
    # 2 x 2 x 2 checkerboard of two labels.
    "checker3d": ({(i, j, k): 1 + (i + j + k) % 2 for i in (1, 2) for j in (1, 2) for k in (1, 2)}, None, None),
    # Four labels around every edge of a corner shared by eight voxels, each label
    # on two opposite voxels: manifold at every edge, so nothing needs splitting.
    "four_labels": (
        {
            (1, 1, 1): 1,
            (2, 1, 1): 2,
            (2, 2, 1): 3,
            (1, 2, 1): 4,
            (1, 1, 2): 3,
            (2, 1, 2): 4,
            (2, 2, 2): 1,
            (1, 2, 2): 2,
        },
        None,
        None,
    ),
}


@pytest.mark.parametrize("name", sorted(NONMANIFOLD))
def test_nonmanifold_contacts_give_watertight_label_surfaces(name):
    voxels, n_comp_label1, min_corner_splits = NONMANIFOLD[name]
    lab = np.zeros((4, 4, 4), np.int16)
    for ijk, v in voxels.items():
        lab[ijk] = v
    vol = LabelVolume(lab, np.eye(4))
    s = extract_multilabel_surface(vol)
    if name != "four_labels":
        assert s.meta["split_edges"] + s.meta["split_corners"] > 0
    check_label_surfaces(s, lab, 1.0)
    # A consistent orientation survives smoothing (topology does not change) and so
    # does every label's volume.
    sm = smooth_multilabel(s)
    check_label_surfaces(sm, lab, 1.0, rel=1e-7)
    comps = compute_component_volumes(s)
    if n_comp_label1 is not None:
        assert int(np.sum(comps["component_label"] == 1)) == n_comp_label1
    if min_corner_splits is not None:
        assert s.meta["split_corners"] >= min_corner_splits
    # Every composite of two or more labels is watertight as well.
    labels = s.labels
    for a in labels:
        for b in labels:
            if a < b:
                m = s.region_mesh([a, b])
                assert topology_report(m.faces)["watertight"], (a, b)
                truth = float(np.isin(lab, [a, b]).sum())
                assert signed_volume(m.vertices, m.faces) == pytest.approx(truth)


def test_edge_contact_is_kept_connected_for_the_higher_label():
    lab = np.zeros((4, 4, 3), np.int16)
    lab[1, 1, 1] = lab[2, 2, 1] = 1
    s = extract_multilabel_surface(LabelVolume(lab, np.eye(4)))
    comps = compute_component_volumes(s)
    # Label 1 (higher than background) stays one component of two voxels (a sphere).
    assert list(comps["component_label"]) == [1]
    assert comps["volume"][0] == pytest.approx(2.0)
    assert topology_report(s.label_mesh(1).faces)["euler_characteristic"] == 2


def test_labels_argument_treats_others_as_background():
    lab = three_sectors()
    s = extract_multilabel_surface(LabelVolume(lab, np.eye(4)), labels=[1, 3])
    assert s.labels == [1, 3]
    check_label_surfaces(s, np.where(np.isin(lab, [1, 3]), lab, 0), 1.0)


# ---------------------------------------------------------------------------
# Smoothing
# ---------------------------------------------------------------------------


def test_vertex_classes_on_three_way_junctions():
    lab = three_sectors()
    s = extract_multilabel_surface(LabelVolume(lab, np.eye(4)))
    cls = classify_vertices(s.faces, s.face_labels, s.n_vertices)
    kind = cls["kind"]
    for k in (INTERFACE, CURVE, CORNER):
        assert np.any(kind == k)
    # Brute force: labels around each vertex, from its faces.
    around = [set() for _ in range(s.n_vertices)]
    pairs = [set() for _ in range(s.n_vertices)]
    for f, (a, b) in zip(s.faces, s.face_labels):
        for v in f:
            around[v].update((int(a), int(b)))
            pairs[v].add((min(a, b), max(a, b)))
    n_pairs = np.array([len(p) for p in pairs])
    n_lab = np.array([len(a) for a in around])
    assert np.array_equal(kind == INTERFACE, n_pairs == 1)
    assert np.all(kind[n_lab >= 4] == CORNER)
    # The axis of the ball (i = j = 8.5 in voxel corners), inside it, is a three-label curve.
    ijk = s.staircase_vertices
    c = (lab.shape[0] - 1) / 2
    on_axis = np.all(np.isclose(ijk[:, :2], [c + 0.5 - 0.5, c + 0.5 - 0.5]), axis=1)
    assert on_axis.any()
    inner = on_axis & (n_lab == 3)
    assert np.all(kind[inner] == CURVE)


def test_operator_matches_dense_reference():
    lab = three_sectors()
    s = extract_multilabel_surface(LabelVolume(lab, np.eye(4)))
    w_cross = 0.3
    lap, cls = build_multilabel_operator(s.faces, s.face_labels, s.n_vertices, w_cross=w_cross)
    n = s.n_vertices
    kind = cls["kind"]
    # Dense reference: label pairs of every edge from the faces, then the weights.
    edge_pairs = {}
    for f, (a, b) in zip(s.faces, s.face_labels):
        for i in range(3):
            e = tuple(sorted((int(f[i]), int(f[(i + 1) % 3]))))
            edge_pairs.setdefault(e, set()).add((min(a, b), max(a, b)))
    w = np.zeros((n, n))
    for (a, b), p in edge_pairs.items():
        junction = len(p) >= 2
        for u, v in ((a, b), (b, a)):
            if kind[u] == INTERFACE:
                w[u, v] = 1.0
            elif kind[u] == CURVE:
                w[u, v] = 1.0 if junction else w_cross
    deg = w.sum(axis=1)
    ref = np.zeros((n, n))
    mov = deg > 0
    ref[mov] = w[mov] / deg[mov, None]
    ref[mov, np.flatnonzero(mov)] -= 1.0
    assert np.allclose(lap.toarray(), ref)
    # Curve vertices have exactly two curve neighbours; corners have no row.
    assert np.all(np.abs(lap.toarray()[kind == CORNER]).sum(axis=1) == 0)


def test_strict_curve_smoothing_keeps_the_axis_curve_on_its_line():
    lab = three_sectors()
    s = extract_multilabel_surface(LabelVolume(lab, np.eye(4)))
    sm = smooth_multilabel(s, w_cross=0.0, preserve_volume=False, relax_iterations=0)
    kind = classify_vertices(s.faces, s.face_labels, s.n_vertices)["kind"]
    c = (lab.shape[0] - 1) / 2
    on_axis = np.all(np.isclose(s.staircase_vertices[:, :2], [c, c]), axis=1) & (kind == CURVE)
    assert on_axis.sum() >= 4
    # Along-curve smoothing of a straight curve moves its vertices along it only.
    assert np.allclose(sm.vertices[on_axis, :2], s.staircase_vertices[on_axis, :2])
    # Corners never move.
    corners = kind == CORNER
    assert np.array_equal(sm.vertices[corners], s.vertices[corners])
    # Interface vertices do move.
    assert np.abs(sm.vertices[kind == INTERFACE] - s.vertices[kind == INTERFACE]).max() > 0.1


@pytest.mark.parametrize("case", ["nested_balls", "three_sectors", "random0", "random2"])
@pytest.mark.parametrize("aff", ["anisotropic", "mirrored"])
def test_smoothing_holds_every_component_at_its_voxel_volume(case, aff):
    lab = SYNTHETIC[case]()
    vol = LabelVolume(lab, AFFINES[aff])
    s = extract_multilabel_surface(vol)
    sm = smooth_multilabel(s)
    assert np.abs(sm.vertices - s.vertices).max() > 0.05  # it did smooth
    before = compute_component_volumes(s)
    after = compute_component_volumes(sm)
    assert np.allclose(after["volume"], before["volume"], rtol=1e-8, atol=1e-9)
    check_label_surfaces(sm, lab, vol.voxel_volume, rel=1e-8)
    if case == "nested_balls":
        # Label 2 is a shell: an outer component and a cavity (negative volume).
        vols2 = before["volume"][before["component_label"] == 2]
        assert len(vols2) == 2 and (vols2 < 0).sum() == 1
        assert vols2.sum() == pytest.approx((lab == 2).sum() * vol.voxel_volume)


def test_without_volume_constraint_taubin_loses_volume_on_small_parts():
    lab = random_labels(0)
    s = extract_multilabel_surface(LabelVolume(lab, np.eye(4)))
    free = smooth_multilabel(s, preserve_volume=False)
    target = compute_component_volumes(s)["volume"]
    lost = compute_component_volumes(free)["volume"]
    # The constraint is doing real work: uncorrected smoothing is far off on specks.
    assert np.max(np.abs(lost - target) / np.abs(target)) > 0.2


def test_volume_jacobian_matches_finite_differences():
    lab = random_labels(3, shape=(5, 5, 5), n_labels=3)
    s = smooth_multilabel(extract_multilabel_surface(LabelVolume(lab, np.eye(4))), preserve_volume=False)
    comp = label_components(s.faces, s.face_labels, s.n_vertices)
    j = volume_jacobian(s.vertices, s.faces, comp["face_component"], comp["n_components"]).toarray()
    rng = np.random.default_rng(0)
    from meshsmooth.multilabel.volume import signed_volumes

    for _ in range(5):
        v, k = int(rng.integers(s.n_vertices)), int(rng.integers(3))
        h = 1e-6
        xp, xm = s.vertices.copy(), s.vertices.copy()
        xp[v, k] += h
        xm[v, k] -= h
        fd = (
            signed_volumes(xp, s.faces, comp["face_component"], comp["n_components"])
            - signed_volumes(xm, s.faces, comp["face_component"], comp["n_components"])
        ) / (2 * h)
        assert np.allclose(j[:, 3 * v + k], fd, atol=1e-6)


@pytest.mark.parametrize(
    "kernel",
    [
        "component_volumes",
        "component_volumes_about",
        "normals_and_centroids",
        "slot_gradients",
        "umbrella_rows",
        "umbrella_rows_regions",
        "pair_dots",
    ],
)
def test_compiled_kernels_match_numpy(kernel):
    mk = MULTILABEL_KERNELS
    from meshsmooth.multilabel.volume import _VolumeSystem

    if not mk._compiled():
        pytest.skip("numba is not installed or MESHSMOOTH_NO_NUMBA is set")
    lab = random_labels(5)
    s = smooth_multilabel(extract_multilabel_surface(LabelVolume(lab, AFFINES["oblique"])), preserve_volume=False)
    comp = label_components(s.faces, s.face_labels, s.n_vertices)
    v = s.vertices - s.vertices.mean(axis=0)
    kw = {}
    if kernel.startswith("component_volumes"):
        args = (v, s.faces, comp["face_component"], comp["n_components"])
        if kernel == "component_volumes_about":
            kernel = "component_volumes"
            kw = {"origins": np.random.default_rng(1).normal(size=(comp["n_components"], 3))}
    elif kernel == "normals_and_centroids":
        args = (v, s.faces)
    elif kernel.startswith("umbrella_rows"):
        from meshsmooth.core.kernels import build_adjacency
        from meshsmooth.multilabel.regions import _corner_keys, region_sheets

        cls = classify_vertices(s.faces, s.face_labels, s.n_vertices)
        assert np.any(cls["kind"] == CURVE) and np.any(cls["kind"] == CORNER)
        je = cls["edges"][cls["junction_edge"]]
        indptr, indices, _ = build_adjacency(s.faces, s.n_vertices)
        args = (indptr, indices, cls["kind"], np.sort(je[:, 0] * s.n_vertices + je[:, 1]), 0.3)
        if kernel == "umbrella_rows_regions":
            kernel = "umbrella_rows"
            sh = region_sheets(s.faces, s.face_labels, cls["kind"], ((1, 3, 4), (1, 2, 3, 4), (4,)))
            assert sh["split_curves"] > 0 and sh["free_corners"] > 0
            kw = {
                "vertex_pair": sh["vertex_pair"],
                "internal_pair": sh["internal_pair"],
                "corner_keys": _corner_keys(s.faces, sh),
            }
    else:
        system = _VolumeSystem(s.faces, comp["face_component"], s.n_vertices, comp["n_components"])
        if kernel == "pair_dots":
            g = system.gradients(v)
            args = (g, system.pair_a, system.pair_b, system.pair_out, len(system.pat_r))
        else:
            args = (v, s.faces, system.slot_fsc, len(system.slot_c))
    fn = getattr(mk, kernel)
    a, b = fn(*args, backend="numba", **kw), fn(*args, backend="numpy", **kw)
    for u, w in zip(a if isinstance(a, tuple) else (a,), b if isinstance(b, tuple) else (b,)):
        assert u.shape == w.shape
        assert np.allclose(u, w, rtol=1e-12, atol=1e-12)


def test_component_volumes_do_not_depend_on_the_reference_points():
    mk = MULTILABEL_KERNELS

    lab = random_labels(4)
    s = smooth_multilabel(extract_multilabel_surface(LabelVolume(lab, AFFINES["oblique"])), preserve_volume=False)
    comp = label_components(s.faces, s.face_labels, s.n_vertices)
    args = (s.vertices, s.faces, comp["face_component"], comp["n_components"])
    far = np.random.default_rng(2).normal(scale=50.0, size=(comp["n_components"], 3))
    for backend in ("numpy", "auto"):
        assert np.allclose(
            mk.component_volumes(*args, backend=backend),
            mk.component_volumes(*args, origins=far, backend=backend),
            rtol=1e-9,
            atol=1e-9,
        )


@pytest.mark.parametrize("case", ["three_sectors", "random0", "random2"])
def test_compiled_flip_round_matches_numpy(case):
    """Same flips, same faces, on the staircase and on smoothed and jittered positions."""
    from meshsmooth.multilabel.flips import _flip_once, orient_by_label

    mk = MULTILABEL_KERNELS

    if not mk._compiled():
        pytest.skip("numba is not installed or MESHSMOOTH_NO_NUMBA is set")
    s = extract_multilabel_surface(LabelVolume(SYNTHETIC[case](), AFFINES["oblique"]))
    f, fl = orient_by_label(s.faces, s.face_labels)
    sm = smooth_multilabel(s, flip_edges=False, preserve_volume=False)
    rng = np.random.default_rng(3)
    flipped = 0
    for x in (s.vertices, sm.vertices, sm.vertices + rng.normal(scale=0.1, size=sm.vertices.shape)):
        ff = f
        for _ in range(3):
            ref, k_ref = _flip_once(x, ff, fl, len(x), 0.2)
            got, k_got = mk.flip_round(x, ff, fl, 0.2)
            assert k_got == k_ref and np.array_equal(got, ref)
            got, k_got = mk.flip_round(x, ff, fl, 0.2, build=mk._flip_round_parallel)
            assert k_got == k_ref and np.array_equal(got, ref)
            flipped += k_ref
            ff = ref
    assert flipped > 0


def _same_surface_cases():
    """(name, surface) of synthetic surfaces for the fast paths of the same-surface call."""
    for case in ("three_sectors", "random0", "random2"):
        yield case, extract_multilabel_surface(LabelVolume(SYNTHETIC[case](), AFFINES["oblique"]))


def _check_taubin_steps(s):
    from meshsmooth.multilabel.flips import orient_by_label
    from meshsmooth.multilabel.steps import _taubin_steps

    mk = MULTILABEL_KERNELS

    f, fl = orient_by_label(s.faces, s.face_labels)
    for w in (0.0, 0.3):
        lap, _ = build_multilabel_operator(f, fl, s.n_vertices, w_cross=w)
        ref = _taubin_steps(s.vertices, lap, 0.5, -0.53, 15, backend="numpy")
        got = _taubin_steps(s.vertices, lap, 0.5, -0.53, 15)
        assert np.abs(ref - s.vertices).max() > 0.05  # it does smooth
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
        assert mk.taubin_steps(s.vertices, lap.indptr, lap.indices, lap.data, 0.5, -0.53, 0) is not None
        # Held in a box of half a voxel around the start (voxel axes from the affine).
        hold = {"anchor": s.vertices, "to_voxels": np.linalg.inv(s.meta["affine"][:3, :3]), "half": 0.5}
        ref_h = _taubin_steps(s.vertices, lap, 0.5, -0.53, 15, backend="numpy", **hold)
        got_h = _taubin_steps(s.vertices, lap, 0.5, -0.53, 15, **hold)
        np.testing.assert_allclose(got_h, ref_h, rtol=0, atol=1e-12)
        assert np.abs(got_h - ref).max() > 1e-3  # the hold acts
        off = np.abs((got_h - s.vertices) @ hold["to_voxels"].T).max()
        assert 0.49 < off <= 0.5 + 1e-9


def _check_adjacency_after_flips(s):
    """Three flip passes on smoothed positions: the updated adjacency is the rebuilt one."""
    from meshsmooth.core.kernels import build_adjacency
    from meshsmooth.multilabel.flips import flip_interface_edges, orient_by_label
    from meshsmooth.multilabel.operator import _operator_after_flips
    from meshsmooth.multilabel.topology import _topology

    mk = MULTILABEL_KERNELS

    f, fl = orient_by_label(s.faces, s.face_labels)
    x = smooth_multilabel(s, flip_edges=False, preserve_volume=False).vertices
    cls = _topology(s)["classes"]
    adj = build_adjacency(f, s.n_vertices)[:2]
    flipped = 0
    for _ in range(3):
        g, k = flip_interface_edges(x, f, fl, rounds=1)
        flipped += k
        got = mk.adjacency_after_flips(*adj, f, g)
        ref = build_adjacency(g, s.n_vertices)[:2]
        assert np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])
        lap, adj = _operator_after_flips(adj, f, g, s.n_vertices, w_cross=0.3, classes=cls)
        full, _ = build_multilabel_operator(g, fl, s.n_vertices, w_cross=0.3, classes=cls)
        assert (lap != full).nnz == 0 and np.array_equal(lap.indices, full.indices)
        f = g
    assert flipped > 0


def _check_component_points(s):
    from meshsmooth.multilabel.volume import _component_points

    comp = label_components(s.faces, s.face_labels, s.n_vertices)
    for fc in (comp["face_component"], comp["face_component"][:, ::-1]):
        got = _component_points(s.faces, fc, comp["n_components"])
        ref = _component_points(s.faces, fc, comp["n_components"], backend="numpy")
        assert comp["n_components"] > 0 and np.array_equal(got, ref)


def _check_volume_slots(s):
    """The compiled slots of the volume system are the sorted ones, array for array."""
    from meshsmooth.multilabel.topology import _topology
    from meshsmooth.multilabel.volume import _VolumeSystem

    topo = _topology(s)
    comp = topo["components"]
    assert comp["n_components"] > 1
    args = (topo["faces"], comp["face_component"], s.n_vertices, comp["n_components"])
    some = np.random.default_rng(3).random(s.n_vertices) < 0.5
    for movable in (None, topo["movable"], topo["movable"] & some):
        got = _VolumeSystem(*args, movable)
        ref = _VolumeSystem(*args, movable, backend="numpy")
        assert len(ref.pair_out) > len(ref.slot_c) > 0
        for name in ("keys", "slot_c", "slot_v", "slot_fsc", "pair_a", "pair_b", "pair_out", "pat_r", "pat_c"):
            a, b = getattr(got, name), getattr(ref, name)
            assert a.dtype == b.dtype and np.array_equal(a, b), name
    # After edge flips, the rows of the changed faces looked up again, both ways, and a
    # face that no flip makes (a vertex of another component) refused both ways.
    from meshsmooth.multilabel.flips import flip_interface_edges

    f = topo["faces"]
    x = smooth_multilabel(s, flip_edges=False, preserve_volume=False).vertices
    g, flipped = flip_interface_edges(x, f, topo["face_labels"], rounds=2)
    assert flipped > 0
    system = _VolumeSystem(*args, topo["movable"])
    a, b = system.with_faces(g), system.with_faces(g, backend="numpy")
    assert np.array_equal(a.slot_fsc, b.slot_fsc) and not np.array_equal(a.slot_fsc, system.slot_fsc)
    assert np.array_equal(a.slot_fsc, _VolumeSystem(g, *args[1:], topo["movable"], backend="numpy").slot_fsc)
    fc = comp["face_component"]
    row = int(np.flatnonzero(topo["movable"][f].all(axis=1) & (fc[:, 1] >= 0))[0])
    others = np.flatnonzero(
        ~np.isin(np.arange(s.n_vertices), f[np.isin(fc[:, 0], fc[row]) | np.isin(fc[:, 1], fc[row])].ravel())
        & topo["movable"]
    )
    bad = f.copy()
    bad[row, 0] = others[0]
    for backend in ("auto", "numpy"):
        with pytest.raises(MeshError, match="a \\(component, vertex\\) pair is new"):
            system.with_faces(bad, backend=backend)


@pytest.mark.parametrize(
    "check", [_check_taubin_steps, _check_adjacency_after_flips, _check_component_points, _check_volume_slots]
)
def test_same_surface_fast_paths_match_numpy_on_synthetic(check):
    mk = MULTILABEL_KERNELS

    if not mk._compiled():
        pytest.skip("numba is not installed or MESHSMOOTH_NO_NUMBA is set")
    for _, s in _same_surface_cases():
        check(s)


@pytest.mark.parametrize(
    "check", [_check_taubin_steps, _check_adjacency_after_flips, _check_component_points, _check_volume_slots]
)
def test_same_surface_fast_paths_match_numpy_on_brats(check, brats_case, brats_results):
    mk = MULTILABEL_KERNELS

    if not mk._compiled():
        pytest.skip("numba is not installed or MESHSMOOTH_NO_NUMBA is set")
    case, path = brats_case
    _, s, _ = brats_results(case, path)
    check(s)


def _all_rows_region(s, region):
    from meshsmooth.multilabel.surface import _in_region

    inside = _in_region(s.face_labels, region)
    return np.flatnonzero(inside[:, 0] ^ inside[:, 1])


def test_region_rows_from_the_label_index_are_the_full_scan():
    """Each label's rows, taken from the surface's index by label, are the rows a scan
    of every face finds: single labels, unions (faces inside dropped), absent labels."""
    import itertools

    for _, s in _same_surface_cases():
        labs = s.labels
        assert len(labs) >= 3
        regions = (
            [[v] for v in labs]
            + [list(c) for c in itertools.combinations(labs, 2)]
            + [labs, labs + [max(labs) + 7], [max(labs) + 5]]
        )
        for region in regions:
            got = s._region_rows(sorted(region))
            assert np.array_equal(got, _all_rows_region(s, sorted(region))), region
        # A large label value goes through the sorted index, with the same rows.
        big = replace(s, face_labels=np.where(s.face_labels == labs[0], 5_000_000, s.face_labels))
        assert np.array_equal(big._region_rows([5_000_000]), _all_rows_region(s, [labs[0]]))
        assert np.array_equal(big.region_mesh([5_000_000]).faces, s.region_mesh([labs[0]]).faces)


def test_compiled_flip_round_matches_numpy_on_brats(brats_case, brats_results):
    """The compiled round's shortcut (no atan2 where both opposite angles are at most
    90 degrees) keeps every flip of the NumPy rule on real smoothed positions."""
    from meshsmooth.multilabel.flips import _flip_once, orient_by_label

    mk = MULTILABEL_KERNELS

    if not mk._compiled():
        pytest.skip("numba is not installed or MESHSMOOTH_NO_NUMBA is set")
    case, path = brats_case
    _, s, _ = brats_results(case, path)
    f, fl = orient_by_label(s.faces, s.face_labels)
    x = smooth_multilabel(s, flip_edges=False, preserve_volume=False).vertices
    flipped = 0
    for _ in range(2):
        ref, k_ref = _flip_once(x, f, fl, len(x), 0.2)
        for build in (mk._flip_round_serial, mk._flip_round_parallel):  # both, whatever the load
            got, k_got = mk.flip_round(x, f, fl, 0.2, build=build)
            assert k_got == k_ref and np.array_equal(got, ref)
        flipped += k_ref
        f = ref
    assert flipped > 1000


def test_smoothing_unchanged_by_cached_operator_and_topology(brats_case, brats_results):
    """A second call on the same surface (cached topology, operator, adjacency) gives
    exactly the first call's result, and that of a fresh copy of the surface."""
    from dataclasses import replace

    case, path = brats_case
    _, s, sm = brats_results(case, path)
    again = smooth_multilabel(s)
    fresh = smooth_multilabel(replace(s, faces=s.faces.copy()))
    for out in (again, fresh):
        assert np.array_equal(out.vertices, sm.vertices) and np.array_equal(out.faces, sm.faces)
        assert out.meta["smoothing"] == sm.meta["smoothing"]


@pytest.mark.parametrize("flip_edges", [False, True])
def test_smoothing_does_not_depend_on_how_each_face_row_is_written(flip_edges):
    """A face separating labels a and b may be written (a, b) wound out of a, or (b, a)
    wound out of b: the same surface. Smoothing must give the same positions either way.
    Used as given, without flips, the rows would make the relaxation and the fairing sum
    oppositely wound faces into vertex normals (on BraTS pat0001 at 28,844 of 51,553
    interface vertices)."""
    from dataclasses import replace

    s = extract_multilabel_surface(LabelVolume(three_sectors(), AFFINES["oblique"]))
    rng = np.random.default_rng(3)
    swap = rng.random(s.n_faces) < 0.5
    faces, stair, fl = s.faces.copy(), s.staircase_faces.copy(), s.face_labels.copy()
    faces[swap] = faces[swap][:, ::-1]
    stair[swap] = stair[swap][:, ::-1]
    fl[swap] = fl[swap][:, ::-1]
    other = replace(s, faces=faces, staircase_faces=stair, face_labels=fl)
    a = smooth_multilabel(s, flip_edges=flip_edges)
    b = smooth_multilabel(other, flip_edges=flip_edges)
    assert np.abs(a.vertices - s.vertices).max() > 0.1  # it does smooth
    assert np.allclose(a.vertices, b.vertices, rtol=0, atol=1e-9)


def test_compiled_relaxation_matches_numpy():
    from meshsmooth.multilabel.flips import orient_by_label
    from meshsmooth.multilabel.steps import _relax_tangentially

    mk = MULTILABEL_KERNELS

    if not mk._compiled():
        pytest.skip("numba is not installed or MESHSMOOTH_NO_NUMBA is set")
    s = extract_multilabel_surface(LabelVolume(three_sectors(), AFFINES["oblique"]))
    f, fl = orient_by_label(s.faces, s.face_labels)
    x = smooth_multilabel(s, flip_edges=False, preserve_volume=False).vertices
    lap, cls = build_multilabel_operator(f, fl, s.n_vertices)
    je = cls["edges"][cls["junction_edge"]]
    ref = _relax_tangentially(x, lap, f, fl, cls["kind"], je, iterations=4, backend="numpy")
    got = _relax_tangentially(x, lap, f, fl, cls["kind"], je, iterations=4)
    assert np.abs(ref - x).max() > 1e-3  # it does move vertices
    assert np.allclose(got, ref, rtol=0, atol=1e-12)
    corner = cls["kind"] == CORNER
    assert np.array_equal(got[corner], x[corner])


@pytest.mark.parametrize("affine", ["anisotropic", "oblique", "mirrored"])
def test_the_hold_keeps_every_vertex_in_its_voxel_box_during_the_taubin_steps(affine):
    """With nothing after the Taubin steps (no fairing, relaxation, flips or volume
    correction), every vertex ends within ``hold_voxels`` of its voxel-boundary position
    along each voxel axis, in any affine; without the hold some go further."""
    aff = AFFINES[affine]
    s = extract_multilabel_surface(LabelVolume(nested_balls(), aff))
    to_vox = np.linalg.inv(aff[:3, :3])
    only_taubin = dict(iterations=30, preserve_volume=False, flip_edges=False, relax_iterations=0, fair_passes=0)
    for half in (0.5, 0.3):
        sm = smooth_multilabel(s, hold_voxels=half, **only_taubin)
        off = np.abs((sm.vertices - s.staircase_vertices) @ to_vox.T).max(axis=1)
        assert off.max() <= half + 1e-9, (half, off.max())
        assert sm.meta["smoothing"]["hold_voxels"] == half
    free = smooth_multilabel(s, hold_voxels=0, **only_taubin)
    assert np.abs((free.vertices - s.staircase_vertices) @ to_vox.T).max() > 0.5


def blurred_blobs(seed, n=20, k=4):
    """Four labels of Gaussian-blurred noise inside a ball: curved interfaces, junction
    curves and thin parts, where the volume correction folds a few triangles flat."""
    from scipy import ndimage

    rng = np.random.default_rng(seed)
    lab = (ndimage.gaussian_filter(rng.random((k, n, n, n)), 2.0).argmax(axis=0) + 1).astype(np.uint8)
    g = np.indices((n, n, n)) - n / 2 + 0.5
    lab[np.sqrt((g**2).sum(axis=0)) > n / 2 - 1.5] = 0
    return lab


@pytest.mark.parametrize("seed, iterations, hold", [(0, 30, 0.0), (0, 20, 0.5), (3, 40, 0.5), (2, 20, 0.0)])
def test_slivers_the_volume_correction_folds_are_mended(seed, iterations, hold, monkeypatch):
    """Where the volume correction pushes neighbouring vertices unequally it folds a few
    triangles nearly flat (measured worst aspect ratio on these maps without the mending:
    84, 10.4, 19.7, 30.5; after it 7.5, 7.0, 6.5, 7.5). The mending relaxes and flips
    them locally and corrects the volumes there again: every face at most _SLIVER_AR
    (8), every label watertight at its voxel volume, no crossing, the count in the
    volume correction's record."""
    from meshsmooth.multilabel import slivers as ms

    lab = blurred_blobs(seed)
    s = extract_multilabel_surface(LabelVolume(lab, np.eye(4)))
    sm = smooth_multilabel(s, iterations=iterations, hold_voxels=hold)
    vc = sm.meta["smoothing"]["volume_correction"]
    assert vc["slivers_mended"] >= 1, vc
    assert compute_aspect_ratio(sm.vertices, sm.faces).max() <= ms._SLIVER_AR
    check_label_surfaces(sm, lab, 1.0)
    assert count_crossings(sm.vertices, sm.faces) == 0
    assert vc["new_crossings"] == 0
    # Without the mending the same smoothing leaves such faces.
    monkeypatch.setattr(importlib.import_module("meshsmooth.multilabel.slivers"), "_SLIVER_ROUNDS", 0)
    plain = smooth_multilabel(s, iterations=iterations, hold_voxels=hold)
    assert "slivers_mended" not in plain.meta["smoothing"]["volume_correction"]
    assert compute_aspect_ratio(plain.vertices, plain.faces).max() > 10


@pytest.mark.parametrize("bad", [-0.1, 10.5, float("nan"), "0.5", True, None])
def test_hold_voxels_out_of_range_is_refused_by_name(bad):
    s = extract_multilabel_surface(LabelVolume(three_sectors(), np.eye(4)))
    with pytest.raises(ParameterError, match="hold_voxels must be a number in \\[0, 10\\]"):
        smooth_multilabel(s, hold_voxels=bad)


def test_compiled_faces_near_matches_numpy_and_covers_every_overlap():
    from scipy.spatial import cKDTree

    from meshsmooth.multilabel.crossings import _faces_near

    mk = MULTILABEL_KERNELS

    if not mk._compiled():
        pytest.skip("numba is not installed or MESHSMOOTH_NO_NUMBA is set")
    s = smooth_multilabel(extract_multilabel_surface(LabelVolume(nested_balls(), AFFINES["oblique"])))
    x, f = s.vertices, s.faces
    sel = np.random.default_rng(4).random(len(f)) < 0.02
    ref = _faces_near(x, f, sel, backend="numpy")
    got = _faces_near(x, f, sel)
    assert np.array_equal(ref, got) and 0 < got.sum() < len(f)
    # Every face whose box overlaps a selected face's box is in it (brute force by box test).
    lo, hi = x[f].min(axis=1), x[f].max(axis=1)
    cen = 0.5 * (lo + hi)
    tree = cKDTree(cen)
    for i in np.flatnonzero(sel):
        cand = tree.query_ball_point(cen[i], r=2.0 * float((hi - lo).max()))
        cand = np.asarray(cand)
        overlap = np.all((lo[cand] <= hi[i]) & (hi[cand] >= lo[i]), axis=1)
        assert got[cand[overlap]].all()


def test_compiled_local_indexes_match_numpy():
    """The faces at each vertex and the grid over face boxes of the local repairs: the
    compiled loops give the NumPy twins' arrays."""
    from meshsmooth.multilabel._kernels import local as kernels_local
    from meshsmooth.multilabel.local import _MAX_FACE_CELLS, _FaceGrid

    if not kernels_local._compiled():
        pytest.skip("numba is not installed or MESHSMOOTH_NO_NUMBA is set")
    s = smooth_multilabel(extract_multilabel_surface(LabelVolume(nested_balls(), AFFINES["oblique"])))
    x, f = s.vertices, s.faces.astype(np.int64)
    for got, ref in zip(
        kernels_local.face_incidence(f, len(x)), kernels_local.face_incidence(f, len(x), backend="numpy")
    ):
        assert np.array_equal(got, ref)
    g = _FaceGrid(x, f)
    # Half the cells of the grid the repairs use: some faces span several cells, some too many.
    args = (x, f, g.origin, 0.5 * g.h, 2 * g.dims, 4)
    got = kernels_local.grid_of_faces(*args)
    ref = kernels_local.grid_of_faces(*args, backend="numpy")
    assert len(got[2]) > 0 and len(got[1]) > len(f)
    assert all(np.array_equal(a, b) for a, b in zip(got, ref))
    assert _MAX_FACE_CELLS >= 8


def test_local_indexes_follow_moved_vertices_and_flips():
    """What the local repairs read stays exact as they change the surface: the grid finds
    every face whose box overlaps a changed face's after vertices moved (brute force by box
    test), the incidence grows rings as a whole-surface pass does after rows changed, and the
    volume ledger gives every component's volume as a whole-surface sum does."""
    from meshsmooth.multilabel.local import _FaceGrid, _Incidence, _VolumeLedger
    from meshsmooth.multilabel.topology import _grow
    from meshsmooth.multilabel.volume import signed_volumes

    s = smooth_multilabel(extract_multilabel_surface(LabelVolume(random_labels(3), AFFINES["oblique"])))
    x, f = s.vertices.copy(), s.faces.astype(np.int64)
    comp = label_components(f, s.face_labels, s.n_vertices)
    fc, nc = comp["face_component"], comp["n_components"]
    rng = np.random.default_rng(7)
    grid, incidence, ledger = _FaceGrid(x, f), _Incidence(f, len(x)), _VolumeLedger(x, f, fc, nc)
    volumes = ledger.volumes
    y = x
    for _ in range(4):
        moved = incidence.grow(rng.choice(len(x), 3, replace=False), f, 2)
        z = y.copy()
        z[moved] += rng.normal(scale=0.6, size=(len(moved), 3))
        changed = incidence.faces_at(moved, f)
        volumes = ledger.after(volumes, y, f, z, f, changed)
        y = z
        np.testing.assert_allclose(volumes, signed_volumes(y, f, fc, nc), rtol=1e-12, atol=1e-9)
        near = np.zeros(len(f), bool)
        near[grid.near(y, f, changed)] = True
        lo, hi = y[f].min(axis=1), y[f].max(axis=1)
        for i in changed:
            overlap = np.all((lo <= hi[i]) & (hi >= lo[i]), axis=1)
            assert near[overlap].all()
    # Rows rewritten (as flips do: a face's vertices change): the rings follow the new rows.
    g = f.copy()
    rows = rng.choice(len(f), 50, replace=False)
    g[rows] = g[rng.permutation(rows)]
    incidence.follow(rows)
    seed = rng.choice(len(x), 5, replace=False)
    mask = np.zeros(len(x), bool)
    mask[seed] = True
    assert np.array_equal(incidence.grow(seed, g, 2), np.flatnonzero(_grow(g, mask, rings=2)))


def test_local_volume_correction_matches_the_correction_of_whole_components():
    """The local correction (Newton steps on the faces whose volume terms move, the rest of
    each component's volume a constant) moves the vertices as the correction of every face
    of the touched components does, to round-off, and holds their volumes."""
    from meshsmooth.multilabel.local import _correct_local, _Incidence
    from meshsmooth.multilabel.volume import _correct, signed_volumes

    s = smooth_multilabel(extract_multilabel_surface(LabelVolume(random_labels(3), AFFINES["oblique"])))
    x, f = s.vertices, s.faces.astype(np.int64)
    comp = label_components(f, s.face_labels, s.n_vertices)
    fc, nc = comp["face_component"], comp["n_components"]
    stair = s.staircase_vertices
    targets = signed_volumes(stair, f, fc, nc)
    incidence = _Incidence(f, len(x))
    rng = np.random.default_rng(2)
    region = incidence.grow(rng.choice(len(x), 2, replace=False), f, 1)
    local = incidence.grow(region, f, 2)
    start = x.copy()
    start[region] = stair[region] + 0.5 * (start[region] - stair[region])
    near = incidence.faces_at(local, f)
    got, _ = _correct_local(
        start,
        f,
        fc,
        nc,
        targets,
        local,
        near,
        signed_volumes(start, f, fc, nc),
        incidence,
        steps=6,
        staircase=stair,
        weights=None,
    )
    held = np.unique(fc[near])
    held = held[held >= 0]
    remap = np.full(nc + 1, -1)
    remap[held] = np.arange(len(held))
    sub = remap[fc]
    keep = (sub >= 0).any(axis=1)
    movable = np.zeros(len(x), bool)
    movable[local] = True
    ref, _ = _correct(start, f[keep], sub[keep], targets[held], steps=6, movable=movable, rtol=1e-10, staircase=stair)
    assert np.abs(start[local] - ref[local]).max() > 1e-6  # the correction moved something
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
    assert np.array_equal(got[~movable], start[~movable])
    vol = signed_volumes(got, f, fc, nc)
    assert np.max(np.abs(vol[held] - targets[held]) / np.abs(targets[held])) < 1e-9


def test_topology_cache_follows_in_place_edits():
    """A second smoothing of the same surface object gives the same result; after an
    in-place edit of its arrays it gives what a fresh surface with those arrays gives."""
    from dataclasses import replace

    s = extract_multilabel_surface(LabelVolume(three_sectors(), AFFINES["oblique"]))
    a = smooth_multilabel(s)
    b = smooth_multilabel(s)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    # Scaling the voxel-boundary reference scales every volume target by 1.331.
    s.staircase_vertices[:] *= 1.1
    s.vertices[:] *= 1.1
    edited = smooth_multilabel(s)
    assert compute_component_volumes(edited)["volume"] == pytest.approx(
        1.331 * compute_component_volumes(a)["volume"], rel=1e-8
    )
    fresh = smooth_multilabel(
        replace(s, vertices=s.vertices.copy(), staircase_vertices=s.staircase_vertices.copy(), faces=s.faces.copy())
    )
    assert np.array_equal(edited.vertices, fresh.vertices)
    assert not np.array_equal(edited.vertices, a.vertices)


@pytest.mark.parametrize("case", sorted(SYNTHETIC))
def test_compiled_label_components_match_scipy(case, monkeypatch):
    mk = MULTILABEL_KERNELS

    if not mk._compiled():
        pytest.skip("numba is not installed or MESHSMOOTH_NO_NUMBA is set")
    s = extract_multilabel_surface(LabelVolume(SYNTHETIC[case](), np.eye(4)))
    for fl in (s.face_labels, s.face_labels[:, ::-1]):
        got = label_components(s.faces, fl, s.n_vertices)
        monkeypatch.setattr(kernels_shared, "HAVE_NUMBA", False)
        ref = label_components(s.faces, fl, s.n_vertices)
        monkeypatch.setattr(kernels_shared, "HAVE_NUMBA", True)
        assert got["n_components"] == ref["n_components"] > 0
        assert np.array_equal(got["face_component"], ref["face_component"])
        assert np.array_equal(got["component_label"], ref["component_label"])


@pytest.mark.parametrize("case", sorted(SYNTHETIC))
def test_compiled_vertex_classes_match_classify_vertices(case):
    from meshsmooth.multilabel.classes import _pair_ids

    mk = MULTILABEL_KERNELS

    if not mk._compiled():
        pytest.skip("numba is not installed or MESHSMOOTH_NO_NUMBA is set")
    s = extract_multilabel_surface(LabelVolume(SYNTHETIC[case](), np.eye(4)))
    ref = classify_vertices(s.faces, s.face_labels, s.n_vertices)
    kind, n_labels, a, b = mk.vertex_classes(s.faces, s.face_labels, _pair_ids(s.face_labels)[0], s.n_vertices)
    assert np.array_equal(kind, ref["kind"]) and np.array_equal(n_labels, ref["n_labels"])
    je = ref["edges"][ref["junction_edge"]]
    assert np.array_equal(a, je[:, 0]) and np.array_equal(b, je[:, 1])


def test_operator_after_flips_matches_a_fresh_classification():
    """Flips keep vertex classes and junction edges: reusing the first classification
    gives the operator of the flipped faces."""
    from meshsmooth.multilabel.flips import flip_interface_edges, orient_by_label

    s = extract_multilabel_surface(LabelVolume(three_sectors(), AFFINES["oblique"]))
    f, fl = orient_by_label(s.faces, s.face_labels)
    x = smooth_multilabel(s, flip_edges=False, preserve_volume=False).vertices
    _, cls = build_multilabel_operator(f, fl, s.n_vertices, w_cross=0.3)
    f2, n_flips = flip_interface_edges(x, f, fl)
    assert n_flips > 0
    fresh = classify_vertices(f2, fl, s.n_vertices)
    assert np.array_equal(fresh["kind"], cls["kind"])
    reused, _ = build_multilabel_operator(f2, fl, s.n_vertices, w_cross=0.3, classes=cls)
    rebuilt, _ = build_multilabel_operator(f2, fl, s.n_vertices, w_cross=0.3)
    assert abs(reused - rebuilt).max() == 0.0


def test_local_crossing_check_finds_what_the_global_one_finds():
    """Moving a few faces through the surface: the check restricted to the moved faces and
    their neighbourhood reports the same new pairs as the test of every face."""
    from meshsmooth.metrics.quality import find_self_intersections
    from meshsmooth.multilabel.crossings import _crossings_at

    s = extract_multilabel_surface(LabelVolume(nested_balls(), np.eye(4)))
    x = smooth_multilabel(s, preserve_volume=False).vertices
    y = x.copy()
    centre = x.mean(axis=0)
    # Push a patch of the outer sphere through the inner one.
    r = np.linalg.norm(x - centre, axis=1)
    patch = (r > 6) & (x[:, 0] - centre[0] > 6.5)
    y[patch] = centre + (x[patch] - centre) * 0.45
    moved = patch[s.faces].any(axis=1)
    assert _crossings_at(x, s.faces, find_self_intersections) == []
    full = _crossings_at(y, s.faces, find_self_intersections)
    local = _crossings_at(y, s.faces, find_self_intersections, changed=moved)
    assert len(full) > 0
    assert sorted(full) == sorted(local)


def test_correct_volumes_moves_along_normals_not_about_the_origin():
    # A unit-voxel cube far from the origin, shrunk about its own centre.
    lab = np.zeros((3, 3, 3), np.int16)
    lab[1, 1, 1] = 1
    aff = np.eye(4)
    aff[:3, 3] = [100.0, -50.0, 20.0]
    s = extract_multilabel_surface(LabelVolume(lab, aff))
    comp = label_components(s.faces, s.face_labels, s.n_vertices)
    centre = s.vertices.mean(axis=0)
    shrunk = centre + 0.8 * (s.vertices - centre)
    x, info = correct_volumes(shrunk, s.faces, comp["face_component"], np.array([1.0]), steps=8)
    m = s.label_mesh(1)
    assert signed_volume(x[m.meta["multilabel_vertex_index"]], m.faces) == pytest.approx(1.0, rel=1e-10)
    # Every vertex moved outward from the cube's own centre (a rescaling about the
    # world origin, 100 mm away, would have dragged them all one way), ending near
    # the cube it came from; the input array is untouched.
    move = x - shrunk
    assert np.all(np.einsum("ij,ij->i", move, shrunk - centre) > 0)
    assert np.linalg.norm(x.mean(axis=0) - centre) < 0.05
    assert np.abs(x - s.vertices).max() < 0.1
    assert np.allclose(shrunk, centre + 0.8 * (s.vertices - centre))


def test_smoothing_improves_a_ball_like_taubin_does_on_marching_cubes(ball_labels):
    from meshsmooth.smoothing.methods import smooth_taubin
    from meshsmooth.surface.extract import extract_surface

    mask, radius = ball_labels
    lab = mask.astype(np.int16)
    vol = LabelVolume(lab, np.eye(4))
    s = extract_multilabel_surface(vol)
    sm = smooth_multilabel(s)
    m0, m1 = s.label_mesh(1), sm.label_mesh(1)
    mc = extract_surface(vol, [1])
    mc_v = smooth_taubin(mc.vertices, mc.faces, iterations=15)
    # Curvature spread: ours falls by a larger fraction than marching cubes + Taubin's
    # (measured: 0.67 -> 0.15 vs 0.40 -> 0.10 1/mm), though it ends higher: the
    # staircase's terraces are partly within Taubin's pass band.
    h_before = area_weighted_h_sigma(m0.vertices, m0.faces)
    h_ours = area_weighted_h_sigma(m1.vertices, m1.faces)
    h_mc0 = area_weighted_h_sigma(mc.vertices, mc.faces)
    h_mc = area_weighted_h_sigma(mc_v, mc.faces)
    assert h_ours / h_before <= h_mc / h_mc0
    assert h_ours < 2.0 * h_mc
    # Aspect ratio: the staircase starts at 1.207 (right isosceles triangles); it stays
    # within 10% of marching cubes + Taubin's result (measured 1.22 vs 1.17).
    ar_ours = compute_aspect_ratio(m1.vertices, m1.faces).mean()
    ar_mc = compute_aspect_ratio(mc_v, mc.faces).mean()
    assert ar_ours <= ar_mc * 1.10
    # Truth: the mean curvature of a ball of radius ~10 voxels is ~1/10.
    h = compute_curvature(m1.vertices, m1.faces).mean
    assert np.nanmedian(h) == pytest.approx(1.0 / radius, rel=0.15)
    # Close to the voxel boundary: within one voxel everywhere.
    assert compute_staircase_distance(sm, [1]).max() < 1.0
    assert compute_staircase_distance(s, [1]).max() == pytest.approx(0.0, abs=1e-12)


def test_more_iterations_remove_the_terraces_of_a_large_ball():
    """A large gently curved surface keeps voxel terraces after the default 15 iterations
    (rings in the shading); 40 remove most of them, the volume still exact, and more with
    the hold off. Truth: the sphere (its curvature spread is 0). Measured
    (bench_multilabel.py --balls, R = 20): spread x R 1.69 at 15 iterations, 1.11 at 40,
    0.90 at 40 with hold_voxels=0; marching cubes + Taubin 15 / 40: 1.89 / 1.06."""
    from meshsmooth.smoothing.methods import smooth_taubin
    from meshsmooth.surface.extract import extract_surface

    r, n = 20, 46
    centre = np.full(3, (n - 1) / 2 + 0.3)  # off the lattice
    g = np.mgrid[:n, :n, :n] - centre[:, None, None, None]
    lab = ((g**2).sum(0) < r * r).astype(np.int16)
    radius = (lab.sum() * 3 / (4 * np.pi)) ** (1 / 3)
    vol = LabelVolume(lab, np.eye(4))
    s = extract_multilabel_surface(vol)
    spread = {}
    for it, hold in ((15, 0.5), (40, 0.5), (40, 0.0)):
        sm = smooth_multilabel(s, iterations=it, hold_voxels=hold)
        m = sm.label_mesh(1)
        spread[it, hold] = area_weighted_h_sigma(m.vertices, m.faces) * radius
        assert abs(compute_signed_volume(m.vertices, m.faces) / lab.sum() - 1) < 1e-9
        assert compute_staircase_distance(sm, [1]).max() < 1.0
        cur = compute_curvature(m.vertices, m.faces)
        assert np.average(cur.mean, weights=cur.mixed_area) * radius == pytest.approx(1.0, rel=0.01)
    mc = extract_surface(vol, [1])
    mc_spread = {
        it: area_weighted_h_sigma(smooth_taubin(mc.vertices, mc.faces, iterations=it), mc.faces) * radius
        for it in (15, 40)
    }
    assert spread[15, 0.5] < mc_spread[15]
    assert spread[40, 0.5] < 0.7 * spread[15, 0.5]
    # For organ-sized labels the README says 40 iterations and the hold off: then ours
    # leaves less than marching cubes + Taubin 40.
    assert spread[40, 0.0] < mc_spread[40] and spread[40, 0.0] < spread[40, 0.5]


def test_flip_turns_a_bad_diagonal_of_one_quad():
    from meshsmooth.multilabel.flips import flip_interface_edges

    # A kite a(0,0) c(1,-.2) b(2,0) d(1,.2): the long diagonal a-b has opposite angles
    # of 2*atan(1/0.2) = 157 degrees each, so it is flipped to the short c-d.
    v = np.array([[0, 0, 0], [2, 0, 0], [1, -0.2, 0], [1, 0.2, 0]], float)
    f = np.array([[0, 2, 1], [0, 1, 3]])
    fl = np.array([[1, 2], [1, 2]])
    g, k = flip_interface_edges(v, f, fl)
    assert k == 1
    assert {frozenset(e) for t in g for e in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0]))} >= {frozenset((2, 3))}
    assert signed_area_z(v, g).tolist() == pytest.approx(signed_area_z(v, f).sum() / 2 * np.ones(2))
    # Different labels on the two faces: the edge is a junction and stays.
    g2, k2 = flip_interface_edges(v, f, np.array([[1, 2], [1, 3]]))
    assert k2 == 0 and np.array_equal(g2, f)


def signed_area_z(v, f):
    p = v[f]
    return 0.5 * np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])[:, 2]


def delaunay_violations(v, f, fl):
    """Dense reference: interface edges (two faces, same labels) whose opposite angles sum
    above pi, and whose flip would be allowed (new edge absent, normals kept)."""
    from collections import defaultdict

    edges = defaultdict(list)
    for i, t in enumerate(f):
        for k in range(3):
            edges[frozenset((t[k], t[(k + 1) % 3]))].append((i, t[(k + 2) % 3]))
    bad = 0
    for e, inc in edges.items():
        if len(inc) != 2 or tuple(fl[inc[0][0]]) != tuple(fl[inc[1][0]]):
            continue
        a, b = tuple(e)
        (_, c), (_, d) = inc
        if frozenset((c, d)) in edges:
            continue

        def ang(p, q, r):
            u, w = v[q] - v[p], v[r] - v[p]
            return np.arctan2(np.linalg.norm(np.cross(u, w)), u @ w)

        if ang(c, a, b) + ang(d, a, b) > np.pi + 1e-6:
            n_old = np.cross(v[b] - v[a], v[c] - v[a]) + np.cross(v[a] - v[b], v[d] - v[b])
            na, nb = np.cross(v[d] - v[a], v[c] - v[a]), np.cross(v[b] - v[d], v[c] - v[d])
            if na @ n_old > 0.2 * np.linalg.norm(na) * np.linalg.norm(n_old) and nb @ n_old > 0.2 * np.linalg.norm(
                nb
            ) * np.linalg.norm(n_old):
                bad += 1
    return bad


@pytest.mark.parametrize("case", ["nested_balls", "three_sectors", "random"])
def test_flips_leave_a_delaunay_watertight_conforming_surface(case):
    from meshsmooth.multilabel.flips import flip_interface_edges, orient_by_label

    lab = random_labels(2) if case == "random" else SYNTHETIC[case]()
    s = extract_multilabel_surface(LabelVolume(lab, np.eye(4)))
    sm = smooth_multilabel(s, flip_edges=False, preserve_volume=False)
    f, fl = orient_by_label(sm.faces, sm.face_labels)
    assert delaunay_violations(sm.vertices, f, fl) > 0
    g, k = flip_interface_edges(sm.vertices, f, fl, rounds=50)
    assert k > 0
    assert delaunay_violations(sm.vertices, g, fl) == 0
    flipped = sm.with_vertices(sm.vertices)
    from dataclasses import replace

    flipped = replace(sm, faces=g, face_labels=fl)
    for value in s.labels:
        m0, m1 = sm.label_mesh(value), flipped.label_mesh(value)
        assert topology_report(m1.faces)["watertight"], value
        assert len(m1.vertices) == len(m0.vertices)


def test_smoothed_surface_keeps_its_staircase_triangulation():
    lab = random_labels(5)
    vol = LabelVolume(lab, AFFINES["brats"])
    s = extract_multilabel_surface(vol)
    sm = smooth_multilabel(s)
    assert sm.meta["smoothing"]["edge_flips"] > 0
    assert not np.array_equal(sm.faces, s.faces)
    # The voxel boundary is still there: exact voxel volumes and zero staircase distance.
    stair = sm.with_vertices(sm.staircase_vertices)
    assert compute_staircase_distance(stair).max() == pytest.approx(0.0, abs=1e-9)
    for value in s.labels:
        m = sm.label_mesh(value, staircase=True)
        truth = float((lab == value).sum()) * vol.voxel_volume
        assert signed_volume(m.vertices, m.faces) == pytest.approx(truth, rel=1e-12)
    vols = compute_component_volumes(sm, staircase=True)["volume"]
    assert np.allclose(vols, compute_component_volumes(s, staircase=True)["volume"], rtol=1e-12)
    # Without flips the faces are the cuberille's own.
    assert np.array_equal(smooth_multilabel(s, flip_edges=False).faces, s.faces)


def test_crossing_counter_finds_a_real_crossing():
    v = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0], [0.5, 0.5, -1], [0.5, 0.5, 1], [3, 3, 0.2]], float)
    f = np.array([[0, 1, 2], [3, 4, 5]])
    assert count_crossings(v, f) == 1
    v[3:5, 2] += 2.0  # lifted clear of the first triangle
    assert count_crossings(v, f) == 0


@pytest.mark.parametrize("case", ["adjacent_boxes", "nested_balls", "three_sectors"])
def test_no_self_intersections_introduced(case):
    lab = SYNTHETIC[case]()
    s = extract_multilabel_surface(LabelVolume(lab, np.eye(4)))
    sm = smooth_multilabel(s)
    for value in s.labels:
        for surf in (s, sm):
            m = surf.label_mesh(value)
            assert count_crossings(m.vertices, m.faces) == 0, value
    # The whole conforming surface (all interfaces together) as well.
    assert count_crossings(sm.vertices, sm.faces) == 0


def speckled_blobs(seed, shape=(14, 14, 14), n_labels=3):
    """Smooth random blobs of three labels with 2 % of voxels set to a random label:
    one-voxel specks and holes next to other sheets, as in the BraTS maps."""
    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng(seed)
    f = [gaussian_filter(rng.normal(size=shape), 1.2) for _ in range(n_labels)]
    lab = (np.argmax(f, axis=0) + 1).astype(np.int16)
    lab[np.max(f, axis=0) < 0.05] = 0
    speck = rng.random(shape) < 0.02
    lab[speck] = rng.integers(0, n_labels + 1, size=int(speck.sum()))
    return lab


@pytest.mark.parametrize("seed", [2])
def test_volume_correction_that_pushes_a_speck_through_a_sheet_is_undone(seed):
    """The plain correction makes crossings here (specks re-inflated next to a sheet);
    the blend back toward the voxel boundary removes all of them, every volume stays
    exact, and the crossing count (brute force, written here) is 0 for every label."""
    from meshsmooth.metrics.quality import find_self_intersections
    from meshsmooth.multilabel.crossings import _crossings_at
    from meshsmooth.multilabel.topology import _topology
    from meshsmooth.multilabel.volume import _correct

    lab = speckled_blobs(seed)
    s = extract_multilabel_surface(LabelVolume(lab, np.eye(4)))
    loose = smooth_multilabel(s, preserve_volume=False)
    topo = _topology(s)
    comp = topo["components"]
    plain, _ = _correct(
        loose.vertices,
        loose.faces,
        comp["face_component"],
        topo["targets"],
        steps=6,
        movable=topo["movable"],
        rtol=1e-10,
        staircase=s.staircase_vertices,
    )
    assert _crossings_at(loose.vertices, loose.faces, find_self_intersections) == []
    assert len(_crossings_at(plain, loose.faces, find_self_intersections)) > 0
    sm = smooth_multilabel(s)
    vc = sm.meta["smoothing"]["volume_correction"]
    assert vc["attempt"] >= 1 and vc["reverted_vertices"] > 0 and vc["new_crossings"] == 0
    # Every crossing of a label's surface is one of the whole conforming surface.
    assert count_crossings(sm.vertices, sm.faces) == 0
    check_label_surfaces(sm, lab, 1.0)
    comp_vol = compute_component_volumes(sm)["volume"]
    truth = compute_component_volumes(s, staircase=True)["volume"]
    assert np.max(np.abs(comp_vol - truth) / np.abs(truth)) < 1e-9
    assert compute_staircase_distance(sm).max() < 1.0


@pytest.mark.parametrize("seed", [7, 15, 69, 93, 135])
def test_voxel_boundary_has_no_crossings_under_rotated_affines(seed):
    """Coplanar staircase faces and split contact vertices touch, which is not a crossing,
    even where a rotated affine's rounding tips their near-zero orientations (a test not
    robust to that counts 1-18 crossings on these seeds)."""
    from meshsmooth.metrics.quality import find_self_intersections

    lab, aff = noisy_labels(seed)
    s = extract_multilabel_surface(LabelVolume(lab, aff))
    for backend in ("numba", "numpy"):
        assert len(find_self_intersections(s.vertices, s.faces, backend=backend)) == 0


@pytest.mark.parametrize(
    "seed, options, path",
    [
        (66, {}, "flips_frozen"),  # flips fold the surface beyond blending back
        (135, {}, None),  # near the flips_frozen path (which path depends on the relaxation)
        (13, {}, "flips_dropped"),  # ... and freezing the flips near it is not enough
        (39, {}, "on_staircase"),  # repaired by putting the neighbourhood on the staircase
        (27, {}, None),  # near the on_staircase path (the hold keeps it from needing it)
        (153, {"preserve_volume": False}, None),  # near the on_staircase path (depends on the relaxation)
        (21, {"preserve_volume": False}, None),  # near the on_staircase path (the hold keeps it off)
        (15, {"preserve_volume": False}, "on_staircase"),
        (105, {}, None),
        (70, {"iterations": 30, "w_cross": 0.0}, "thorough_rescue"),  # collapsed specks in a label
        (217, {"iterations": 27, "w_cross": 0.0}, None),  # near thorough_rescue (the hold keeps it off)
        (253, {"iterations": 30, "w_cross": 0.0}, "thorough_rescue"),
        (438, {"iterations": 4, "w_cross": 0.5, "flip_edges": False}, None),
        (480, {"iterations": 2, "preserve_volume": False, "flip_edges": False}, "on_staircase"),
    ],
)
def test_noisy_label_maps_smooth_without_crossings_and_with_exact_volumes(seed, options, path):
    """Label maps from the fuzz campaign where smoothing without its repairs leaves 1-19
    crossing pairs or, with collapsed specks inside another label, volumes 12-21 % off:
    0 crossings, every label watertight and (volume preserved) at its voxel volume.

    The repair paths named are those taken without the curvature fairing (``fair_passes=0``),
    which is how they are checked; with it (the default) the same maps are checked for
    crossings and volumes only (seed 27, for one, then needs no repair)."""
    lab, aff = noisy_labels(seed)
    s = extract_multilabel_surface(LabelVolume(lab, aff))
    _check_noisy_result(smooth_multilabel(s, **options), s, lab, aff, seed, options, path=None)
    _check_noisy_result(smooth_multilabel(s, fair_passes=0, **options), s, lab, aff, seed, options, path)


def _check_noisy_result(sm, s, lab, aff, seed, options, path):
    from meshsmooth.metrics.quality import count_self_intersections

    info = sm.meta["smoothing"]
    fix = info["volume_correction" if options.get("preserve_volume", True) else "crossing_repair"]
    assert fix["new_crossings"] == 0
    assert count_self_intersections(sm.vertices, sm.faces)["pairs"] == 0
    if not seed % 2:  # the brute-force counter has no error bound: axis-aligned grids only
        assert count_crossings(sm.vertices, sm.faces) == 0
    vv = abs(np.linalg.det(aff[:3, :3]))
    if options.get("preserve_volume", True):
        check_label_surfaces(sm, lab, vv, rel=1e-8)
    else:
        for value in s.labels:
            assert topology_report(sm.label_mesh(value).faces)["watertight"]
    if path == "flips_dropped":
        # No flips in the smoothing; the sliver mending may flip the edges of near-flat faces.
        assert info["flips_dropped"]["crossings_with_flips"] > 0
        assert info["edge_flips"] == fix.get("sliver_flips", 0)
    elif path == "flips_frozen":
        assert info["flips_frozen"]["crossings_with_flips"] > 0 and info["edge_flips"] > 0
        assert "flips_dropped" not in info
    elif path == "on_staircase":
        assert fix["attempt"] > 3
    elif path == "thorough_rescue":
        assert fix["thorough_rescue"]


def test_a_flip_round_rewrites_each_face_once_when_two_scores_round_alike(monkeypatch):
    """Fuzz seed 7132 (10 iterations, ``w_cross`` 0, no volume correction, region [3]):
    in one flip round two candidates on one face have angle sums 1.7e-14 apart and their
    tie-broken scores round to the same number. Were both to win the face, it would be
    rewritten twice and labels 2 and 3 left with 4 open edges each: each face's winner is
    kept by index (compiled) or rank (NumPy). Checked on every flip call of that run, with
    both versions of the round, and on the result."""
    import meshsmooth.multilabel.flips as mf
    from meshsmooth.multilabel._kernels.flips import flip_round

    lab, aff = noisy_labels(7132)
    s = extract_multilabel_surface(LabelVolume(lab, aff))
    opts = {"iterations": 10, "w_cross": 0.0, "preserve_volume": False, "regions": [[3]], "fair_passes": 3}
    calls = []
    real = mf.flip_interface_edges

    def spy(x, faces, face_labels, **kw):
        calls.append((x.copy(), faces.copy(), face_labels.copy()))
        return real(x, faces, face_labels, **kw)

    # Every module that calls the flips holds its own reference to the function.
    for module in ("meshsmooth.multilabel.smooth", "meshsmooth.multilabel.slivers"):
        monkeypatch.setattr(importlib.import_module(module), "flip_interface_edges", spy)
    sm = smooth_multilabel(s, **opts)
    monkeypatch.undo()
    assert len(calls) >= 2

    def open_edges(faces, face_labels):
        out = 0
        for value in s.labels:
            sel = (face_labels == value).any(axis=1)
            f = faces[sel].copy()
            flip = face_labels[sel, 0] != value
            f[flip] = f[flip][:, ::-1]
            out += topology_report(f, s.n_vertices)["boundary_edges"]
        return out

    for x, faces, fl in calls:
        rounds = [mf._flip_once(x, faces, fl, len(x), 0.2)]
        compiled = flip_round(x, faces, fl, 0.2)
        if compiled is not None:
            rounds.append(compiled)
        for new, _ in rounds:
            assert open_edges(new, fl) == 0
        if compiled is not None:
            assert np.array_equal(rounds[0][0], rounds[1][0])
    for value in s.labels:
        assert topology_report(sm.label_mesh(value).faces)["watertight"], value


@pytest.mark.parametrize("seed, options", [(39, {}), (15, {"preserve_volume": False})])
def test_repair_on_the_staircase_keeps_touching_copies_apart_for_stl(seed, options):
    """Where the repair puts a neighbourhood on the voxel boundary, the copies of a split
    corner or edge (labels touching there) must not coincide again: an STL reader welds
    vertices by position and would join two edges into one with four faces."""
    import io

    import trimesh

    from meshsmooth.io.mesh_writers import mesh_to_bytes

    lab, aff = noisy_labels(seed)
    # Without the curvature fairing, as found (with it these maps need no staircase repair).
    sm = smooth_multilabel(extract_multilabel_surface(LabelVolume(lab, aff)), fair_passes=0, **options)
    fix = sm.meta["smoothing"]["volume_correction" if not options else "crossing_repair"]
    assert fix["attempt"] > 3  # the staircase tries ran
    assert len(np.unique(sm.vertices, axis=0)) == sm.n_vertices
    for value in sm.labels:
        m = sm.label_mesh(value)
        tm = trimesh.load(io.BytesIO(mesh_to_bytes(m, "stl")), file_type="stl")
        assert tm.is_watertight, value


def test_region_edge_split_after_flips_keeps_the_region_oriented():
    """Two labels of a region touching across an edge get that edge split for the region,
    pairing the faces around it by their angles on the voxel boundary; after edge flips a
    face there can have its third vertex across a step and the angles paired two faces of
    one direction (fuzz map 1345: its tumour core was not oriented). Such an edge pairs
    each label's own faces instead."""
    from meshsmooth.pipeline import run_pipeline

    lab, aff = noisy_labels(1345)
    r = run_pipeline(LabelVolume(lab, aff, name="fuzz"), multilabel=True, iterations=18)
    for name, item in r.items.items():
        m = item.smoothed
        assert topology_report(m.faces, m.n_vertices)["watertight"], name
    assert r.items["tumor_core"].smoothed.meta["region_split_edges"] > 0


def test_smoothing_is_deterministic_and_leaves_inputs_alone():
    lab = random_labels(4)
    keep = lab.copy()
    vol = LabelVolume(lab, np.eye(4))
    s1 = extract_multilabel_surface(vol)
    v_before = s1.vertices.copy()
    a = smooth_multilabel(s1)
    b = smooth_multilabel(extract_multilabel_surface(vol))
    assert np.array_equal(lab, keep)
    assert np.array_equal(s1.vertices, v_before)
    assert np.array_equal(a.vertices, b.vertices)
    assert np.array_equal(a.faces, b.faces)
    assert a is not s1 and isinstance(a, MultiLabelSurface)


# ---------------------------------------------------------------------------
# Re-voxelisation
# ---------------------------------------------------------------------------


def test_winding_grid_of_an_analytic_sphere():
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=4, radius=6.3)
    aff = np.diag([0.7, 0.9, 1.1, 1.0])
    aff[:3, 3] = [-10, -9, -8]
    shape = (30, 22, 18)
    w = compute_winding_grid(sphere.vertices, sphere.faces, shape, aff)
    ijk = np.indices(shape).reshape(3, -1).T
    r = np.linalg.norm(ijk @ aff[:3, :3].T + aff[:3, 3], axis=1).reshape(shape)
    clear = np.abs(r - 6.3) > 0.05  # the icosphere lies within 0.05 mm of the sphere
    assert np.array_equal(w[clear], (r < 6.3)[clear].astype(np.int32))
    # Reversed faces give -1 inside.
    w2 = compute_winding_grid(sphere.vertices, sphere.faces[:, ::-1], shape, aff)
    assert np.array_equal(w2, -w)


@pytest.mark.parametrize("aff", ["identity", "mirrored", "oblique"])
def test_revoxelised_staircase_is_the_mask_and_smoothed_is_close(aff):
    lab = nested_balls()
    vol = LabelVolume(lab, AFFINES[aff])
    s = extract_multilabel_surface(vol)
    sm = smooth_multilabel(s)
    for value in (1, 2):
        m0 = s.label_mesh(value)
        assert np.array_equal(voxelize_mesh(m0.vertices, m0.faces, vol.shape, vol.affine), lab == value)
        m1 = sm.label_mesh(value)
        dice = compute_dice(voxelize_mesh(m1.vertices, m1.faces, vol.shape, vol.affine), lab == value)
        assert dice > 0.95, (value, dice)


# ---------------------------------------------------------------------------
# Small components
# ---------------------------------------------------------------------------


def specks():
    g = _grid(16)
    lab = np.zeros(g.shape[1:], np.int16)
    lab[np.sqrt((g**2).sum(0)) <= 5] = 2
    lab[7, 7, 7] = 1  # a single voxel inside label 2
    lab[1, 1, 1] = 3  # a single voxel in the background
    lab[13, 2, 2:4] = 1  # two voxels of label 1
    return lab


def test_single_voxels_are_kept_by_default_with_exact_volume():
    lab = specks()
    s = extract_multilabel_surface(LabelVolume(lab, np.diag([1.0, 1.0, 1.5, 1.0])))
    assert s.meta["dropped_components"] == []
    sm = smooth_multilabel(s)
    check_label_surfaces(sm, lab, 1.5, rel=1e-8)
    comps = compute_component_volumes(sm)
    vol1 = sorted(comps["volume"][comps["component_label"] == 1])
    assert vol1 == pytest.approx([1.5, 3.0])


def test_min_component_voxels_drops_and_reports_small_components():
    lab = specks()
    s = extract_multilabel_surface(LabelVolume(lab, np.eye(4)), min_component_voxels=2)
    dropped = sorted(s.meta["dropped_components"], key=lambda d: d["label"])
    assert [(d["label"], d["voxels"], d["relabelled_to"]) for d in dropped] == [(1, 1, 2), (3, 1, 0)]
    assert {d["first_voxel_ijk"] for d in dropped} == {(7, 7, 7), (1, 1, 1)}
    assert s.voxel_counts == {1: 2, 2: int((lab == 2).sum()) + 1}
    clean, rep = drop_small_components(lab, 2)
    assert len(rep) == 2 and clean[7, 7, 7] == 2 and clean[1, 1, 1] == 0
    assert lab[7, 7, 7] == 1  # input untouched
    check_label_surfaces(smooth_multilabel(s), clean, 1.0, rel=1e-8)


def test_dropping_repeats_until_no_small_component_is_left():
    """A 26-voxel shell of label 3 around one voxel of label 2, inside label 2. Relabelled
    in one pass from the same labels, the shell would take 2 and its one-voxel hole 3,
    a new speck. The hole takes the shell's label first; the shell, next to it, waits for the next pass, where the whole
    27-voxel block takes its surroundings' label. And noisy maps end with none left."""
    from scipy import ndimage

    lab = np.zeros((9, 9, 9), np.int16)
    lab[1:8, 1:8, 1:8] = 2
    lab[3:6, 3:6, 3:6] = 3
    lab[4, 4, 4] = 2
    clean, rep = drop_small_components(lab, 30)
    assert np.all(clean[1:8, 1:8, 1:8] == 2) and np.all(clean[lab == 0] == 0)
    assert [(d["label"], d["voxels"], d["relabelled_to"]) for d in rep] == [(2, 1, 3), (3, 27, 2)]
    for value in np.unique(clean[clean > 0]):
        sizes = np.bincount(ndimage.label(clean == value)[0].ravel())[1:]
        assert sizes.min() >= 30
    # Voxel noise, where specks side by side relabelled at once could swap for ever
    # (54 of 3,000 such maps kept some after 8 simultaneous passes).
    for seed in (21, 68, 78, 158):
        rng = np.random.default_rng(seed)
        shape = tuple(rng.integers(4, 16, 3))
        noise = rng.integers(0, rng.integers(2, 7), size=shape).astype(np.int16)
        if rng.random() < 0.3:
            noise = ndimage.median_filter(noise, size=2)
        n_min = int(rng.integers(2, 30))
        clean, _ = drop_small_components(noise, n_min)
        for value in np.unique(clean[clean > 0]):
            assert np.bincount(ndimage.label(clean == value)[0].ravel())[1:].min() >= n_min, (seed, value)
    # The surface and its notes: nothing under the size is left to report.
    s = extract_multilabel_surface(LabelVolume(lab, np.eye(4)), min_component_voxels=30)
    assert s.labels == [2]


def test_specks_are_counted_and_pointed_at_in_the_notes():
    """Components under 5 voxels kept at their volume are counted (not a cavity's wall,
    whose target is negative), and the notes say how to drop them."""
    from scipy import ndimage

    from meshsmooth.multilabel.pipeline import _smoothing_notes

    lab = specks()
    s = extract_multilabel_surface(LabelVolume(lab, np.eye(4)))
    vc = smooth_multilabel(s).meta["smoothing"]["volume_correction"]
    sizes = [int(v) for value in s.labels for v in np.bincount(ndimage.label(lab == value)[0].ravel())[1:]]
    assert vc["speck_voxels"] == 5 and vc["specks"] == sum(1 for v in sizes if v < 5) > 0
    notes = _smoothing_notes({"volume_correction": vc})
    assert any(
        f"{vc['specks']} of these components have fewer than 5 voxels" in n and "--min-component-voxels" in n
        for n in notes
    ), notes
    cleaned = extract_multilabel_surface(LabelVolume(lab, np.eye(4)), min_component_voxels=5)
    assert smooth_multilabel(cleaned).meta["smoothing"]["volume_correction"]["specks"] == 0


# ---------------------------------------------------------------------------
# Errors and the pipeline entry point
# ---------------------------------------------------------------------------


def test_invalid_inputs_raise_with_the_wrong_value():
    lab = adjacent_boxes()
    vol = LabelVolume(lab, np.eye(4))
    s = extract_multilabel_surface(vol)
    with pytest.raises(EmptyLabelError, match=r"labels \[7\] are not in the volume"):
        extract_multilabel_surface(vol, labels=[1, 7])
    with pytest.raises(ParameterError, match="non-zero"):
        extract_multilabel_surface(vol, labels=[0, 1])
    with pytest.raises(ParameterError, match="min_component_voxels must be an integer >= 0, got -1"):
        extract_multilabel_surface(vol, min_component_voxels=-1)
    with pytest.raises(EmptyLabelError, match="no foreground"):
        extract_multilabel_surface(LabelVolume(np.zeros((3, 3, 3), np.int16), np.eye(4)))
    with pytest.raises(EmptyLabelError, match="smaller than min_component_voxels"):
        extract_multilabel_surface(vol, min_component_voxels=10**6)
    with pytest.raises(LabelMapError, match="labels must be >= 0.*got -3"):
        extract_multilabel_surface(LabelVolume(np.where(lab == 2, -3, lab), np.eye(4)))
    with pytest.raises(ParameterError, match="LabelVolume"):
        extract_multilabel_surface(lab)
    with pytest.raises(ParameterError, match=r"lam must be in \(0, 1\), got 1.5"):
        smooth_multilabel(s, lam=1.5)
    with pytest.raises(ParameterError, match=r"mu must be in \(-1, -lam\)"):
        smooth_multilabel(s, mu=-0.4)
    with pytest.raises(ParameterError, match=r"w_cross must be in \[0, 1\], got 2"):
        smooth_multilabel(s, w_cross=2)
    with pytest.raises(ParameterError, match="iterations must be an integer >= 0, got -1"):
        smooth_multilabel(s, iterations=-1)
    with pytest.raises(ParameterError, match="passes must be an integer >= 1, got 0"):
        smooth_multilabel(s, passes=0)
    with pytest.raises(ParameterError, match="relax_iterations must be an integer >= 0, got -2"):
        smooth_multilabel(s, relax_iterations=-2)
    with pytest.raises(ParameterError, match="flip_edges must be true or false, got 'no'"):
        smooth_multilabel(s, flip_edges="no")
    with pytest.raises(EmptyLabelError, match=r"labels \[5\] have no faces"):
        s.label_mesh(5)
    with pytest.raises(ParameterError, match="multi-label smoothing supports methods"):
        multilabel_pipeline(vol, method="bilateral")
    with pytest.raises(ParameterError, match="unknown multi-label smoothing parameters"):
        multilabel_pipeline(vol, params={"pass_band": 0.1})


def test_the_multilabel_package_exports_the_functions_of_its_modules():
    import meshsmooth.multilabel as ml
    import meshsmooth.multilabel.smooth
    import meshsmooth.multilabel.surface

    assert ml.smooth_multilabel is meshsmooth.multilabel.smooth.smooth_multilabel
    assert ml.extract_multilabel_surface is meshsmooth.multilabel.surface.extract_multilabel_surface


def test_pipeline_returns_label_and_region_mesh_pairs():
    lab = three_sectors()
    vol = LabelVolume(lab, AFFINES["brats"])
    pairs, notes = multilabel_pipeline(
        vol, {"a": [1], "b": [2], "c": [3], "ab": [1, 2]}, iterations=10, params={"w_cross": 0.5}
    )
    assert list(pairs) == ["a", "b", "c", "ab"]
    for _name, (orig, smoothed) in pairs.items():
        assert isinstance(orig, Mesh) and isinstance(smoothed, Mesh)
        # Same vertices (one to one); the faces differ only by flips inside interfaces.
        assert len(orig.vertices) == len(smoothed.vertices) and len(orig.faces) == len(smoothed.faces)
        assert topology_report(orig.faces)["watertight"]
        assert topology_report(smoothed.faces)["watertight"]
        truth = float(np.isin(lab, orig.meta["labels"]).sum()) * vol.voxel_volume
        assert orig.meta["voxel_count"] * orig.meta["voxel_volume_mm3"] == pytest.approx(truth)
        assert orig.meta["voxel_truth_mm3"] == pytest.approx(truth)
        assert signed_volume(smoothed.vertices, smoothed.faces) == pytest.approx(truth, rel=1e-8)
        assert smoothed.meta["smoothing"]["iterations"] == 10
    assert any("voxel volume" in n for n in notes)


# ---------------------------------------------------------------------------
# Real BraTS 2015 cases
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def brats_results():
    cache = {}

    def get(case, path):
        if case not in cache:
            from meshsmooth.io.nifti import load_labels

            vol = load_labels(path)
            s = extract_multilabel_surface(vol)
            cache[case] = (vol, s, smooth_multilabel(s))
        return cache[case]

    return get


REGIONS_2015 = {"whole_tumor": [1, 2, 3, 4], "tumor_core": [1, 3, 4], "enhancing_tumor": [4]}


def check_brats_items(sm, vol, case, *, rel, dice_above=None):
    """Every label and BraTS region of ``sm``: watertight, within ``rel`` of its voxel
    volume and (``dice_above``) re-voxelised with a Dice above it. Returns
    ``{name: (labels, mesh)}`` for further checks."""
    from meshsmooth.core.volume import crop_to_labels

    box = crop_to_labels(vol, margin=2)  # every voxel outside it is background
    out = {}
    for name, vals in {**{str(v): [v] for v in BRATS_VOXELS[case]}, **REGIONS_2015}.items():
        m = sm.region_mesh(vals)
        assert topology_report(m.faces)["watertight"], name
        truth = sum(BRATS_VOXELS[case][v] for v in vals) * vol.voxel_volume
        err = abs(signed_volume(m.vertices, m.faces) - truth) / truth
        assert err < rel, (name, err)
        if dice_above is not None:
            dice = compute_dice(voxelize_mesh(m.vertices, m.faces, box.shape, box.affine), np.isin(box.labels, vals))
            assert dice > dice_above, (name, dice)
        out[name] = (vals, m)
    return out


def test_brats_volume_topology_and_dice(brats_case, brats_results):
    case, path = brats_case
    vol, s, sm = brats_results(case, path)
    assert s.voxel_counts == BRATS_VOXELS[case]
    # The lowest Dice is pat0002's 163-voxel necrosis, 0.946: 18 voxel centres on the wrong
    # side; every other label and region is above 0.98.
    check_brats_items(sm, vol, case, rel=0.005, dice_above=0.94)
    # Interfaces are shared: every face of label 3 that borders label 2 is a face of both.
    both = np.all(np.sort(s.face_labels, axis=1) == [2, 3], axis=1)
    assert both.any()
    f2 = set(sm.label_mesh(2).meta["multilabel_face_index"].tolist())
    f3 = set(sm.label_mesh(3).meta["multilabel_face_index"].tolist())
    assert set(np.flatnonzero(both).tolist()) <= (f2 & f3)


def test_brats_fragmented_label_beats_marching_cubes_taubin(brats_case, brats_results):
    """On the fragmented non-enhancing label, ours keeps the volume where MC+Taubin loses it,
    with better triangles and a lower curvature spread."""
    from meshsmooth.smoothing.methods import smooth_taubin
    from meshsmooth.surface.extract import extract_surface

    case, path = brats_case
    vol, s, sm = brats_results(case, path)
    ours0, ours = s.label_mesh(3), sm.label_mesh(3)
    mc = extract_surface(vol, [3])
    mc_v = smooth_taubin(mc.vertices, mc.faces, iterations=15)
    truth = BRATS_VOXELS[case][3] * vol.voxel_volume
    assert abs(signed_volume(mc_v, mc.faces) - truth) / truth > 0.3  # the problem is real
    assert abs(signed_volume(ours.vertices, ours.faces) - truth) / truth < 1e-6
    assert compute_aspect_ratio(ours.vertices, ours.faces).mean() < compute_aspect_ratio(mc_v, mc.faces).mean()
    h0 = area_weighted_h_sigma(ours0.vertices, ours0.faces)
    h1 = area_weighted_h_sigma(ours.vertices, ours.faces)
    assert h1 < h0
    assert h1 < area_weighted_h_sigma(mc_v, mc.faces)
    # Every vertex within one voxel (1 mm) of the voxel boundary, 99% within half a voxel.
    d = compute_staircase_distance(sm)
    assert d.max() < 1.0 and np.percentile(d, 99) < 0.5


@pytest.fixture(scope="module")
def brats_mc_taubin():
    """Plain Taubin reference: skimage marching cubes per label/region + 15 Taubin iterations."""
    from meshsmooth.smoothing.methods import smooth_taubin
    from meshsmooth.surface.extract import extract_surface

    cache = {}

    def get(case, vol, vals):
        key = (case, tuple(vals))
        if key not in cache:
            mc = extract_surface(vol, list(vals))
            v = smooth_taubin(mc.vertices, mc.faces, iterations=15, lam=0.5, mu=-0.53)
            cache[key] = (compute_aspect_ratio(v, mc.faces).mean(), area_weighted_h_sigma(v, mc.faces))
        return cache[key]

    return get


def test_brats_aspect_ratio_at_least_as_good_as_plain_taubin(brats_case, brats_results, brats_mc_taubin):
    """Flips + relaxation toward the faces' area-weighted centroid: mean R/(2r) below the
    staircase's 1.207 and below marching cubes + Taubin on every label and region.

    Measured (ours without regions, with the curvature fairing and the hold, vs
    MC+Taubin): pat0001 1.089/1.219, 1.086/1.291, 1.176/2.378, 1.092/1.165, WT
    1.087/1.148, TC 1.106/1.146; pat0002 1.159/1.236, 1.095/1.167, 1.161/2.350,
    1.136/1.166, WT 1.081/1.164, TC 1.133/1.156.
    """
    case, path = brats_case
    vol, s, sm = brats_results(case, path)
    items = {**{str(v): [v] for v in BRATS_VOXELS[case]}, **REGIONS_2015}
    for name, vals in items.items():
        m = sm.region_mesh(vals)
        ours = compute_aspect_ratio(m.vertices, m.faces).mean()
        ref, _ = brats_mc_taubin(case, vol, vals)
        start = compute_aspect_ratio(*_vf(s.region_mesh(vals))).mean()
        assert ours < start, name  # 1.207 on the staircase
        assert ours < ref, (name, ours, ref)


def _vf(m):
    return m.vertices, m.faces


def test_brats_curvature_spread_falls_but_stays_above_plain_taubin_on_compact_labels(
    brats_case, brats_results, brats_mc_taubin
):
    """Not reached: the curvature target. 15 Taubin iterations leave the staircase's
    terraces in (their spacing is within Taubin's pass band); more iterations lower
    sigma a little (WT 0.40 -> 0.37 at 30) at the cost of Dice and self-intersections.
    Measured sigma (1/mm), ours (without regions, with the curvature fairing) vs
    MC+Taubin: pat0001 0.51/0.52, 0.42/0.47, 0.65/1.38, 0.46/0.39, WT 0.38/0.30, TC
    0.44/0.25; pat0002 0.50/0.78, 0.45/0.39, 0.64/1.10, 0.61/0.44, WT 0.39/0.38, TC
    0.58/0.35 (with the regions the pipeline uses, TC 0.37 / 0.49).
    """
    case, path = brats_case
    vol, s, sm = brats_results(case, path)
    items = {**{str(v): [v] for v in BRATS_VOXELS[case]}, **REGIONS_2015}
    for name, vals in items.items():
        h0 = area_weighted_h_sigma(*_vf(s.region_mesh(vals)))
        h1 = area_weighted_h_sigma(*_vf(sm.region_mesh(vals)))
        _, ref = brats_mc_taubin(case, vol, vals)
        assert h1 < 0.9 * h0, name
        assert h1 < 2.0 * ref, (name, h1, ref)
    # The fragmented non-enhancing label: well below plain Taubin's.
    assert area_weighted_h_sigma(*_vf(sm.label_mesh(3))) < 0.7 * brats_mc_taubin(case, vol, [3])[1]


def test_brats_self_intersections(brats_case, brats_results):
    """No crossing introduced, on the whole conforming surface and on every label's
    closed surface: the staircase has none, smoothing, relaxation and flips add none,
    and where the volume correction pushes a re-inflated speck through a nearby sheet
    (19 face pairs on pat0001, 9 on pat0002 left as they are) the neighbourhood is
    blended back toward the voxel boundary and corrected again."""
    from meshsmooth.metrics.quality import count_self_intersections

    case, path = brats_case
    vol, s, sm = brats_results(case, path)
    assert count_self_intersections(s.vertices, s.faces)["pairs"] == 0
    loose = smooth_multilabel(s, preserve_volume=False)
    assert count_self_intersections(loose.vertices, loose.faces)["pairs"] == 0
    whole = count_self_intersections(sm.vertices, sm.faces)["pairs"]
    assert whole == sm.meta["smoothing"]["volume_correction"]["new_crossings"] == 0
    for v in BRATS_VOXELS[case]:
        before = count_self_intersections(*_vf(s.label_mesh(v, staircase=True)))["pairs"]
        after = count_self_intersections(*_vf(sm.label_mesh(v)))["pairs"]
        assert after <= before, (v, before, after)
    for name, vals in REGIONS_2015.items():
        before = count_self_intersections(*_vf(s.region_mesh(vals, staircase=True)))["pairs"]
        m = sm.region_mesh(vals)
        after = _crossings_off_contacts(m)
        assert after <= before, (name, before, after)


def _crossings_off_contacts(m, *, apart_mm=0.01):
    """Crossing face pairs of a region mesh, less those at a contact: where two labels of
    the region touch diagonally across an edge, the region's two wedges get their own
    vertices 1/1000 of an edge apart, and the faces there can cross each other by that
    much (pat0002's tumour core: 2 such pairs, vertices 0.0023 mm apart). Any other pair
    has no two vertices within ``apart_mm``."""
    from meshsmooth.metrics.quality import find_self_intersections

    n = 0
    for a, b in find_self_intersections(m.vertices, m.faces):
        va, vb = m.vertices[m.faces[a]], m.vertices[m.faces[b]]
        if np.linalg.norm(va[:, None] - vb[None], axis=2).min() > apart_mm:
            n += 1
    return n


@pytest.fixture(scope="module")
def brats_region_aware():
    """The BraTS cases smoothed as the pipeline does it: the schema's regions, tumour core first."""
    from meshsmooth.core.labels import SCHEMAS
    from meshsmooth.multilabel.pipeline import smoothing_regions

    cache = {}

    def get(case, s):
        if case not in cache:
            cache[case] = smooth_multilabel(s, regions=smoothing_regions(SCHEMAS["brats2015"], s.labels))
        return cache[case]

    return get


def test_brats_region_aware_smoothing_smooths_the_tumour_core_and_keeps_every_volume(
    brats_case, brats_results, brats_region_aware, brats_mc_taubin
):
    """Tumour core first (the pipeline's default): measured curvature sigma of the tumour
    core 0.461 -> 0.394 (pat0001), 0.603 -> 0.527 (pat0002); the whole tumour within 1 %;
    the enhancing label 0.485 -> 0.482 and 0.634 -> 0.667. Every label and region still
    watertight at its voxel volume, Dice > 0.94 (pat0002's 163-voxel necrosis 0.946), no
    crossing, every vertex within a voxel of the voxel boundary (max 0.95 / 0.89 mm)."""
    from meshsmooth.metrics.quality import count_self_intersections

    case, path = brats_case
    vol, s, plain = brats_results(case, path)
    aware = brats_region_aware(case, s)
    assert aware.meta["smoothing"]["regions"] == [[1, 3, 4], [1, 2, 3, 4], [4]]
    sig = {
        name: (
            area_weighted_h_sigma(*_vf(plain.region_mesh(vals))),
            area_weighted_h_sigma(*_vf(aware.region_mesh(vals))),
        )
        for name, vals in REGIONS_2015.items()
    }
    assert sig["tumor_core"][1] < 0.9 * sig["tumor_core"][0], sig
    assert sig["whole_tumor"][1] < 1.02 * sig["whole_tumor"][0], sig
    assert sig["enhancing_tumor"][1] < 1.1 * sig["enhancing_tumor"][0], sig
    for name, (vals, m) in check_brats_items(aware, vol, case, rel=1e-6, dice_above=0.94).items():
        # Triangles: better than marching cubes + Taubin's on every label and region
        # (measured: the closest, pat0002's enhancing label 1.144 against 1.166 and its
        # tumour core 1.127 against 1.156; 1.192 and 1.163 with the umbrella relaxation).
        ours_ar = compute_aspect_ratio(m.vertices, m.faces).mean()
        assert ours_ar < brats_mc_taubin(case, vol, vals)[0], (name, ours_ar)
    assert count_self_intersections(aware.vertices, aware.faces)["pairs"] == 0
    assert aware.meta["smoothing"]["volume_correction"]["new_crossings"] == 0
    assert compute_staircase_distance(aware).max() < 1.0


def test_brats_smoother_than_plain_taubin_on_the_same_voxel_boundary_meshes(
    brats_case, brats_results, brats_region_aware
):
    """Against plain Taubin (15 iterations) on each label's and region's own
    voxel-boundary mesh, separate meshes from the very surface ours starts from (the
    "VB+Taubin" rows of bench_multilabel.py): with every volume kept and the labels
    conforming, ours leaves a lower mean aspect ratio on every label and region (plain
    Taubin raises it from the staircase's 1.207 to 1.25-1.52) and a lower curvature
    spread on every one but pat0002's enhancing label. Measured sigma (1/mm), ours vs
    plain Taubin: pat0001 necrosis 0.494/0.597, edema 0.397/0.506, non-enhancing
    0.597/1.237, enhancing 0.431/0.476, whole tumour 0.360/0.372, tumour core
    0.323/0.349; pat0002 0.463/0.929, 0.402/0.474, 0.579/1.011, enhancing 0.623/0.574,
    0.381/0.462, 0.453/0.500. The exception: pat0002's enhancing label carries the
    non-enhancing label's specks on its surface, each held at its voxel volume (two
    thirds of the label's spread lay within one ring of where they touch it), and
    meets the tumour core's smooth surface at creases (0.597 without the regions,
    0.543 without regions or volume correction; 0.651 with the split curves held
    still)."""
    from meshsmooth.smoothing.methods import smooth_taubin

    case, path = brats_case
    vol, s, _ = brats_results(case, path)
    aware = brats_region_aware(case, s)
    items = {**{str(v): [v] for v in BRATS_VOXELS[case]}, **REGIONS_2015}
    for name, vals in items.items():
        st = s.region_mesh(vals, staircase=True)
        ref_v = smooth_taubin(st.vertices, st.faces, iterations=15, lam=0.5, mu=-0.53)
        m = aware.region_mesh(vals)
        ar, ref_ar = (compute_aspect_ratio(m.vertices, m.faces).mean(), compute_aspect_ratio(ref_v, st.faces).mean())
        h, ref_h = area_weighted_h_sigma(m.vertices, m.faces), area_weighted_h_sigma(ref_v, st.faces)
        assert ar < ref_ar, (name, ar, ref_ar)
        if "pat0002" in case and vals == [4]:
            assert h < 1.12 * ref_h, (name, h, ref_h)  # measured 1.085x (1.13x before the slides)
        else:
            assert h < ref_h, (name, h, ref_h)


def test_brats_sliding_the_split_curves_lowers_the_core_and_its_labels_spread(
    brats_case, brats_results, brats_region_aware, monkeypatch
):
    """The curves the tumour core splits slide within its surface before the last
    relaxation (``_slide_split_curves``). Measured sigma (1/mm) without -> with, pat0001 /
    pat0002: tumour core 0.338 / 0.467 -> 0.323 / 0.453, enhancing 0.440 / 0.651 ->
    0.431 / 0.623, non-enhancing 0.620 / 0.600 -> 0.597 / 0.579, edema 0.404 / 0.406 ->
    0.397 / 0.402; the non-enhancing label's Dice 0.9843 / 0.9781 -> 0.9861 / 0.9864."""
    from meshsmooth.core.labels import SCHEMAS
    from meshsmooth.multilabel.pipeline import smoothing_regions

    case, path = brats_case
    vol, s, _ = brats_results(case, path)
    slid = brats_region_aware(case, s)
    monkeypatch.setattr(importlib.import_module("meshsmooth.multilabel.slides"), "_SLIDE_STEPS", 0)
    held = smooth_multilabel(s, regions=smoothing_regions(SCHEMAS["brats2015"], s.labels))
    monkeypatch.undo()
    for vals in ([1, 3, 4], [4], [3], [2]):
        h = [area_weighted_h_sigma(*_vf(m.region_mesh(vals))) for m in (held, slid)]
        # Lower on each; by 2.5 % and more on the core and pat0002's enhancing rim (measured 3-4.5 %).
        assert h[1] < (0.975 if vals == [1, 3, 4] or (vals == [4] and "0002" in case) else 0.995) * h[0], (vals, h)
    from meshsmooth.core.volume import crop_to_labels

    box = crop_to_labels(vol, margin=2)
    dice = [
        compute_dice(voxelize_mesh(*_vf(m.region_mesh([3])), box.shape, box.affine), box.labels == 3)
        for m in (held, slid)
    ]
    assert dice[1] > dice[0] - 0.001, dice


def test_brats_no_near_flat_triangle_at_20_iterations(brats_case, brats_results):
    """At 20 iterations (a slider step above the default) the volume correction folded
    triangles nearly flat: worst aspect ratio 172 on pat0001 (6 faces above 10) and 223
    on pat0002's necrosis, made from faces of 1.03. The sliver mending takes them to
    20.0 (one face above 10) and 7.1 (none); volumes, watertightness and crossings as
    at the default."""
    from meshsmooth.core.labels import SCHEMAS
    from meshsmooth.metrics.quality import count_self_intersections
    from meshsmooth.multilabel.pipeline import smoothing_regions

    case, path = brats_case
    vol, s, _ = brats_results(case, path)
    sm = smooth_multilabel(s, iterations=20, regions=smoothing_regions(SCHEMAS["brats2015"], s.labels))
    ar = compute_aspect_ratio(sm.vertices, sm.faces)
    assert ar.max() < 25 and int((ar > 10).sum()) <= 1, (ar.max(), int((ar > 10).sum()))
    assert sm.meta["smoothing"]["volume_correction"]["slivers_mended"] >= 1
    check_brats_items(sm, vol, case, rel=1e-6)
    assert count_self_intersections(sm.vertices, sm.faces)["pairs"] == 0


def test_brats_near_flat_triangles_mended_one_cluster_at_a_time(brats_case, brats_results, monkeypatch):
    """At 40 iterations without the hold (the setting the README gives for large labels)
    the mending cannot take all the near-flat faces together: one fold it cannot mend
    held back the others (pat0001 28 faces above 10, pat0002 6). Cluster by cluster,
    the worst first, measured 9 and 0; with no one-by-one tries 29 and 6."""
    from meshsmooth.core.labels import SCHEMAS
    from meshsmooth.metrics.quality import count_self_intersections
    from meshsmooth.multilabel.pipeline import smoothing_regions

    case, path = brats_case
    vol, s, _ = brats_results(case, path)
    reg = smoothing_regions(SCHEMAS["brats2015"], s.labels)
    sm = smooth_multilabel(s, iterations=40, hold_voxels=0, regions=reg)
    ar = compute_aspect_ratio(sm.vertices, sm.faces)
    above = int((ar > 10).sum())
    assert above <= (12 if "0001" in case else 0), (case, ar.max(), above)
    check_brats_items(sm, vol, case, rel=1e-6)
    assert count_self_intersections(sm.vertices, sm.faces)["pairs"] == 0
    monkeypatch.setattr(importlib.import_module("meshsmooth.multilabel.slivers"), "_MEND_TRIES", 0)
    plain = smooth_multilabel(s, iterations=40, hold_voxels=0, regions=reg)
    assert int((compute_aspect_ratio(plain.vertices, plain.faces) > 10).sum()) >= above + 5


def test_slivers_mended_where_the_flips_were_dropped(monkeypatch):
    """Where flips left crossings that freezing them near could not undo, the surface is
    smoothed again without flips; the sliver mending may still flip the edges of its
    near-flat faces there, each round checked for crossings. A fuzz map at the default
    15 iterations: worst aspect ratio 30 (10 faces above 8) without the mending, 7.5
    (none) with it; every label watertight at its volume, no crossing. (At 30 iterations
    the frozen flips undo the crossings on this map, after more tries.)"""
    from meshsmooth.metrics.quality import count_self_intersections

    lab, aff = noisy_labels(39)
    s = extract_multilabel_surface(LabelVolume(lab, aff))
    sm = smooth_multilabel(s)
    info = sm.meta["smoothing"]
    vc = info["volume_correction"]
    assert "flips_dropped" in info and vc["sliver_flips"] > 0 and info["edge_flips"] == vc["sliver_flips"]
    assert compute_aspect_ratio(sm.vertices, sm.faces).max() < 10
    check_label_surfaces(sm, lab, abs(np.linalg.det(aff[:3, :3])), rel=1e-8)
    assert count_self_intersections(sm.vertices, sm.faces)["pairs"] == 0
    monkeypatch.setattr(importlib.import_module("meshsmooth.multilabel.slivers"), "_SLIVER_ROUNDS", 0)
    plain = smooth_multilabel(s)
    assert compute_aspect_ratio(plain.vertices, plain.faces).max() > 20


def _ar_stats(surface):
    ar = compute_aspect_ratio(surface.vertices, surface.faces)
    return float(np.max(ar)), float(np.mean(ar[np.isfinite(ar)]))


def test_flips_frozen_again_around_the_crossings_a_try_leaves(monkeypatch):
    """Where freezing the flips near the crossings leaves others, the frozen set grows
    around those and the smoothing runs again (up to ``_FREEZE_TRIES``), before the
    flips are dropped everywhere. Fuzz seed 51: the second try undoes every crossing and
    keeps the flips elsewhere (mean aspect ratio 1.72; with one try the flips are
    dropped, 2.11); every label watertight at its voxel volume, no crossing."""
    import meshsmooth.multilabel.smooth as ms
    from meshsmooth.metrics.quality import count_self_intersections

    lab, aff = noisy_labels(51)
    s = extract_multilabel_surface(LabelVolume(lab, aff))
    sm = smooth_multilabel(s)
    info = sm.meta["smoothing"]
    assert info["flips_frozen"]["tries"] >= 2 and "flips_dropped" not in info
    check_label_surfaces(sm, lab, abs(np.linalg.det(aff[:3, :3])), rel=1e-8)
    assert count_self_intersections(sm.vertices, sm.faces)["pairs"] == 0
    monkeypatch.setattr(ms, "_FREEZE_TRIES", 1)
    once = smooth_multilabel(s)
    assert "flips_dropped" in once.meta["smoothing"]
    assert _ar_stats(sm)[1] < _ar_stats(once)[1] - 0.2


def test_of_the_crossing_free_results_the_one_without_flat_faces_is_kept(monkeypatch):
    """Fuzz seed 243: with the flips frozen near the crossings the result has none left
    but a face of aspect ratio 781 (the crossing repair put flipped faces back on the
    staircase, where one lies flat along a split edge); without flips it has none above
    8. Ranked by crossings, then faces above ``_SELECT_AR``, then mean aspect ratio, the
    second is kept; ranked by crossings alone, the first would be."""
    import meshsmooth.multilabel.smooth as ms

    lab, aff = noisy_labels(243)
    s = extract_multilabel_surface(LabelVolume(lab, aff))
    sm = smooth_multilabel(s)
    assert "flips_dropped" in sm.meta["smoothing"]
    assert _ar_stats(sm)[0] < 10
    check_label_surfaces(sm, lab, abs(np.linalg.det(aff[:3, :3])), rel=1e-8)
    monkeypatch.setattr(ms, "_result_key", lambda surface, pairs: (len(pairs),))
    by_crossings = smooth_multilabel(s)
    assert "flips_frozen" in by_crossings.meta["smoothing"] and _ar_stats(by_crossings)[0] > ms._SELECT_AR


def _arrays_of(value, prefix=""):
    """Every NumPy array and scalar in ``value`` (nested dicts, lists, tuples), by its path."""
    if isinstance(value, dict):
        return {k: v for key in value for k, v in _arrays_of(value[key], f"{prefix}/{key}").items()}
    if isinstance(value, (list, tuple)):
        return {k: v for i, item in enumerate(value) for k, v in _arrays_of(item, f"{prefix}/{i}").items()}
    if isinstance(value, np.ndarray):
        return {prefix: value.copy()}
    if isinstance(value, (bool, int, float, str, np.generic)) or value is None:
        return {prefix: value}
    return {}


def _assert_same_arrays(a, b):
    assert a.keys() == b.keys()
    for key in a:
        if isinstance(a[key], np.ndarray):
            assert a[key].dtype == b[key].dtype and np.array_equal(a[key], b[key], equal_nan=True), key
        else:
            assert type(a[key]) is type(b[key]) and (a[key] == b[key] or a[key] != a[key] and b[key] != b[key]), key


@pytest.mark.parametrize("seed, path", [(51, "flips_frozen"), (243, "flips_dropped")])
def test_retries_in_two_threads_give_the_results_of_the_retries_in_turn(monkeypatch, seed, path):
    """Where the first smoothing leaves crossings, the tries with flips frozen and the run
    without flips run side by side in two threads where two cores are free
    (``MESHSMOOTH_THREADS=2``) and in turn on one (``MESHSMOOTH_THREADS=1``): the same
    vertices, faces and ``meta`` bit for bit, and neither order writes to the input surface
    or its cached topology. Fuzz seeds 51 (the second frozen try kept) and 243 (the run
    without flips kept over a crossing-free frozen try)."""
    import os
    import threading

    import meshsmooth.multilabel.smooth as ms
    from meshsmooth.core.compiled import threadsafe_layer
    from meshsmooth.multilabel.topology import _topology

    if (os.cpu_count() or 1) < 2 or not threadsafe_layer():
        pytest.skip("two threads need two cores and a thread-safe numba threading layer")
    lab, aff = noisy_labels(seed)
    s = extract_multilabel_surface(LabelVolume(lab, aff))
    runs = []  # (thread, flips, frozen) of each smoothing run
    smooth_once = ms._smooth_once

    def recorded(surface, **kw):
        runs.append((threading.get_ident(), kw["flip_edges"], kw.get("frozen") is not None))
        return smooth_once(surface, **kw)

    monkeypatch.setattr(ms, "_smooth_once", recorded)
    results = {}
    for threads in ("1", "2"):
        monkeypatch.setenv("MESHSMOOTH_THREADS", threads)
        given = _arrays_of({"surface": vars(s)})
        topo = _arrays_of(_topology(s)) if threads == "2" else None
        runs.clear()
        results[threads] = smooth_multilabel(s)
        _assert_same_arrays(given, _arrays_of({"surface": vars(s)}))
        if topo is not None:
            _assert_same_arrays(topo, {k: v for k, v in _arrays_of(_topology(s)).items() if k in topo})
        first, frozen = runs[0], [r for r in runs if r[2]]
        (plain,) = [r for r in runs if not r[1]]  # in threads, it may start before a frozen try
        assert first[1:] == (True, False) and frozen and all(r[1] for r in frozen) and not plain[2]
        assert len(runs) == 2 + len(frozen)
        here = threading.get_ident()
        if threads == "1":
            assert {r[0] for r in runs} == {here}
        else:  # the run without flips beside the frozen tries, each in a thread of its own
            assert first[0] == here and plain[0] not in {here} | {r[0] for r in frozen}
    serial, threaded = results["1"], results["2"]
    assert path in serial.meta["smoothing"]
    assert np.array_equal(serial.vertices, threaded.vertices)
    assert np.array_equal(serial.faces, threaded.faces)
    _assert_same_arrays(_arrays_of(vars(serial)), _arrays_of(vars(threaded)))


def test_brats_hold_keeps_the_labels_on_their_voxels(brats_case, brats_results, brats_region_aware):
    """The hold (half a voxel, the pipeline's default) against none, both with the flips
    after five Taubin iterations: measured Dice of pat0002's necrosis 0.918 -> 0.946,
    non-enhancing 0.966 -> 0.978, every label and region higher; the curvature spread
    -1 to +6 % (tumour core 0.334 / 0.456 -> 0.338 / 0.467, pat0002's whole tumour
    0.360 -> 0.381)."""
    from meshsmooth.core.labels import SCHEMAS
    from meshsmooth.core.volume import crop_to_labels
    from meshsmooth.metrics.revoxelize import compute_dice, voxelize_mesh
    from meshsmooth.multilabel.pipeline import smoothing_regions

    case, path = brats_case
    vol, s, _ = brats_results(case, path)
    held = brats_region_aware(case, s)
    assert held.meta["smoothing"]["hold_voxels"] == 0.5
    free = smooth_multilabel(s, regions=smoothing_regions(SCHEMAS["brats2015"], s.labels), hold_voxels=0)
    box = crop_to_labels(vol, margin=2)
    gain = {}
    for name, vals in {**{str(v): [v] for v in s.labels}, **REGIONS_2015}.items():
        truth = np.isin(box.labels, vals)
        d = [
            compute_dice(voxelize_mesh(m.vertices, m.faces, box.shape, box.affine), truth)
            for m in (held.region_mesh(vals), free.region_mesh(vals))
        ]
        gain[name] = d[0] - d[1]
        assert d[0] > d[1] - 1e-3, (name, d)
        h = [area_weighted_h_sigma(*_vf(m.region_mesh(vals))) for m in (held, free)]
        assert h[0] < 1.08 * h[1], (name, h)
    if case == "brats_2013_pat0002_1":
        assert gain["1"] > 0.02 and gain["3"] > 0.005, gain


def test_brats_corners_free_on_the_tumour_core_smooth_it(brats_case, brats_results, brats_region_aware, monkeypatch):
    """Corners where the core's labels end on its surface move on that surface: measured,
    the core's curvature sigma 0.372 -> 0.357 (pat0001, 383 corners) and 0.494 -> 0.486
    (pat0002, 103), every other label and region within 1 %."""
    from meshsmooth.core.labels import SCHEMAS
    from meshsmooth.multilabel.pipeline import smoothing_regions

    case, path = brats_case
    vol, s, _ = brats_results(case, path)
    aware = brats_region_aware(case, s)
    assert aware.meta["smoothing"]["region_free_corners"] > 50
    monkeypatch.setattr(
        importlib.import_module("meshsmooth.multilabel.regions"),
        "_corner_regions",
        lambda *a: np.full(len(a[2]), -1, np.int64),
    )
    monkeypatch.setattr(importlib.import_module("meshsmooth.multilabel.topology"), "_TOPOLOGY_CACHE", {})
    held = smooth_multilabel(s, regions=smoothing_regions(SCHEMAS["brats2015"], s.labels))
    assert held.meta["smoothing"]["region_free_corners"] == 0
    for name, vals in REGIONS_2015.items():
        free = area_weighted_h_sigma(*_vf(aware.region_mesh(vals)))
        fixed = area_weighted_h_sigma(*_vf(held.region_mesh(vals)))
        if name == "tumor_core":
            assert free < 0.99 * fixed, (free, fixed)
        else:
            assert free < 1.01 * fixed, (name, free, fixed)


# ---------------------------------------------------------------------------
# Surface-nets vertex placement (placement="surface_nets")
# ---------------------------------------------------------------------------


def _to_ijk(surface, x):
    a_inv = np.linalg.inv(surface.meta["affine"])
    return x @ a_inv[:3, :3].T + a_inv[:3, 3]


@pytest.mark.parametrize("case", ["nested_balls", "three_sectors", "random0", "random2"])
@pytest.mark.parametrize("aff", ["identity", "oblique", "mirrored"])
def test_placement_stays_in_the_voxel_cube_of_its_corner(case, aff):
    from meshsmooth.multilabel.operator import place_vertices

    lab = SYNTHETIC[case]()
    s = extract_multilabel_surface(LabelVolume(lab, AFFINES[aff]))
    before = s.vertices.copy()
    x = place_vertices(s)
    assert np.array_equal(s.vertices, before)  # input untouched
    d = np.abs(_to_ijk(s, x) - _to_ijk(s, s.staircase_vertices))
    assert d.max() <= 0.5 + 1e-9
    assert d.max() > 0.1  # it does move
    kind = classify_vertices(s.faces, s.face_labels, s.n_vertices)["kind"]
    assert np.array_equal(x[kind == CORNER], s.vertices[kind == CORNER])
    # A tighter clamp is respected too; no iterations leave the staircase.
    d2 = np.abs(_to_ijk(s, place_vertices(s, half_width=0.2)) - _to_ijk(s, s.staircase_vertices))
    assert d2.max() <= 0.2 + 1e-9
    assert np.allclose(place_vertices(s, iterations=0), s.vertices)


def test_placement_moves_axis_curve_vertices_along_the_curve_only():
    from meshsmooth.multilabel.operator import place_vertices

    lab = three_sectors()
    s = extract_multilabel_surface(LabelVolume(lab, np.eye(4)))
    kind = classify_vertices(s.faces, s.face_labels, s.n_vertices)["kind"]
    c = (lab.shape[0] - 1) / 2
    on_axis = np.all(np.isclose(s.staircase_vertices[:, :2], [c, c]), axis=1) & (kind == CURVE)
    assert on_axis.sum() >= 4
    x = place_vertices(s)
    assert np.allclose(x[on_axis, :2], s.staircase_vertices[on_axis, :2])


def test_placement_brings_a_voxel_ball_closer_to_its_sphere():
    """Truth: the analytic sphere the ball was voxelised from. The staircase's corners lie
    up to ~0.87 voxel off it; the placed vertices must be closer on average and at worst.
    Measured: RMS 0.44 -> 0.25 voxel, max 0.81 -> 0.50, curvature sigma 0.59 -> 0.17 1/mm."""
    from meshsmooth.multilabel.operator import place_vertices

    n, radius = 24, 8.3
    g = _grid(n)
    lab = (np.sqrt((g**2).sum(0)) <= radius).astype(np.int16)
    s = extract_multilabel_surface(LabelVolume(lab, np.eye(4)))
    centre = np.full(3, (n - 1) / 2)  # world = voxel ijk of the input (identity affine)
    err0 = np.abs(np.linalg.norm(s.vertices - centre, axis=1) - radius)
    err1 = np.abs(np.linalg.norm(place_vertices(s) - centre, axis=1) - radius)
    assert np.sqrt(np.mean(err1**2)) < 0.7 * np.sqrt(np.mean(err0**2))
    assert err1.max() < err0.max()
    # And the curvature spread of the placed surface falls below the staircase's.
    x = place_vertices(s)
    assert area_weighted_h_sigma(x, s.faces) < 0.5 * area_weighted_h_sigma(s.vertices, s.faces)


@pytest.mark.parametrize("case", sorted(SYNTHETIC))
@pytest.mark.parametrize("aff", ["anisotropic", "oblique"])
def test_surface_nets_placement_keeps_watertight_exact_volumes(case, aff):
    lab = SYNTHETIC[case]()
    vol = LabelVolume(lab, AFFINES[aff])
    s = extract_multilabel_surface(vol)
    sm = smooth_multilabel(s, placement="surface_nets")
    assert sm.meta["smoothing"]["placement"] == "surface_nets"
    check_label_surfaces(sm, lab, vol.voxel_volume, rel=1e-7)
    # Conforming: the same labels on the same rows as the unsmoothed surface.
    assert np.array_equal(np.sort(sm.face_labels, axis=1), np.sort(s.face_labels, axis=1))


def test_surface_nets_placement_dice_on_nested_balls():
    lab = nested_balls()
    vol = LabelVolume(lab, AFFINES["oblique"])
    sm = smooth_multilabel(extract_multilabel_surface(vol), placement="surface_nets")
    for value in (1, 2):
        m = sm.label_mesh(value)
        dice = compute_dice(voxelize_mesh(m.vertices, m.faces, vol.shape, vol.affine), lab == value)
        assert dice > 0.95, (value, dice)


def test_placement_option_is_validated_and_reaches_the_pipeline():
    from meshsmooth.multilabel.operator import place_vertices

    lab = adjacent_boxes()
    vol = LabelVolume(lab, np.eye(4))
    s = extract_multilabel_surface(vol)
    with pytest.raises(ParameterError, match=r"placement must be one of \['corners', 'surface_nets'\], got 'dual'"):
        smooth_multilabel(s, placement="dual")
    with pytest.raises(ParameterError, match="placement step must be in \\(0, 1\\], got 0"):
        place_vertices(s, step=0)
    with pytest.raises(ParameterError, match="half_width must be >= 0 voxels, got -1"):
        place_vertices(s, half_width=-1)
    with pytest.raises(ParameterError, match="placement iterations must be an integer >= 0, got -1"):
        place_vertices(s, iterations=-1)
    from dataclasses import replace

    with pytest.raises(ParameterError, match="needs the grid affine"):
        place_vertices(replace(s, meta={}))
    assert smooth_multilabel(s).meta["smoothing"]["placement"] == "corners"
    pairs, _ = multilabel_pipeline(vol, params={"placement": "surface_nets"})
    default, _ = multilabel_pipeline(vol)
    for name, (orig, smoothed) in pairs.items():
        assert smoothed.meta["smoothing"]["placement"] == "surface_nets"
        assert not np.allclose(smoothed.vertices, default[name][1].vertices)
        truth = float(np.isin(lab, orig.meta["labels"]).sum())
        assert signed_volume(smoothed.vertices, smoothed.faces) == pytest.approx(truth, rel=1e-8)


def test_brats_surface_nets_placement(brats_case):
    """Opt-in placement on the real cases: watertight, exact volumes; Dice of the whole
    tumour >= 0.97 (measured 0.984 / 0.977); thin labels lose Dice (non-enhancing 0.87 / 0.81),
    which is why it is not the default (see benchmarks/bench_multilabel.py --compare-placement)."""
    from meshsmooth.core.volume import crop_to_labels
    from meshsmooth.io.nifti import load_labels

    case, path = brats_case
    vol = load_labels(path)
    sm = smooth_multilabel(extract_multilabel_surface(vol), placement="surface_nets")
    box = crop_to_labels(vol, margin=2)
    check_brats_items(sm, vol, case, rel=1e-5)
    m = sm.region_mesh(REGIONS_2015["whole_tumor"])
    dice = compute_dice(
        voxelize_mesh(m.vertices, m.faces, box.shape, box.affine), np.isin(box.labels, REGIONS_2015["whole_tumor"])
    )
    assert dice >= 0.97, dice


def test_bench_curvature_scales_against_a_loop_over_rings():
    """bench_multilabel.curvature_scales (its --curvature-breakdown): at 0 rings the
    bench's own sigma; at r rings the area-weighted neighbourhood average applied r
    times, checked against a plain loop; on a sphere with vertex-scale noise the
    averaged spread falls toward the sphere's (zero)."""
    import sys
    from pathlib import Path

    import trimesh

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    import bench_multilabel as bench

    sphere = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    v0, f = np.asarray(sphere.vertices), np.asarray(sphere.faces, np.int64)
    rng = np.random.default_rng(5)
    v = v0 * (1.0 + 0.01 * rng.standard_normal(len(v0)))[:, None]
    sig = bench.curvature_scales(v, f, rings=(0, 1, 3))
    assert sig[0] == pytest.approx(bench.quality(v, f)[1], rel=1e-12)
    cur = compute_curvature(v, f)
    h, w = cur.mean.copy(), cur.mixed_area
    nbrs = [set() for _ in range(len(v))]
    for a, b, c in f:
        nbrs[a] |= {a, b, c}
        nbrs[b] |= {a, b, c}
        nbrs[c] |= {a, b, c}
    for _ in range(3):
        h = np.array([sum(w[j] * h[j] for j in nb) / sum(w[j] for j in nb) for nb in nbrs])
    ref = np.sqrt(np.average((h - np.average(h, weights=w)) ** 2, weights=w))
    assert sig[2] == pytest.approx(ref, rel=1e-9)
    assert sig[0] > 2 * sig[1] > 2 * sig[2] > 0
    assert bench.curvature_scales(v0, f, rings=(0,))[0] < 0.1 * sig[0]


def test_no_numba_switch_reaches_the_multilabel_kernels(monkeypatch):
    """MESHSMOOTH_NO_NUMBA turns the compiled multi-label loops off too, and their NumPy
    paths give the compiled result."""
    mk = MULTILABEL_KERNELS

    if not mk._compiled():
        pytest.skip("numba is not installed or MESHSMOOTH_NO_NUMBA is set")
    s = extract_multilabel_surface(LabelVolume(SYNTHETIC["three_sectors"](), AFFINES["oblique"]))
    compiled = smooth_multilabel(s)
    monkeypatch.setenv("MESHSMOOTH_NO_NUMBA", "1")
    assert not mk._compiled() and mk.flip_round(s.vertices, s.faces, s.face_labels, 0.2) is None
    fallback = smooth_multilabel(s)
    assert np.array_equal(fallback.faces, compiled.faces)
    assert np.abs(fallback.vertices - compiled.vertices).max() < 1e-9


def _welded(mesh, tmp_path, name):
    """The mesh as an STL reader sees it: written, read back, vertices welded by position."""
    import trimesh

    from meshsmooth.io.mesh_writers import export

    path = tmp_path / f"{name}.stl"
    export(mesh, path)
    return trimesh.load(path)


def test_split_region_edges_stay_manifold_when_an_stl_reader_welds_vertices(tmp_path):
    # Labels 1 and 2 touch diagonally across edges whose other two voxels are label 3
    # and background: every label's own surface is manifold there, but the region
    # {1, 2} has edges with four faces, split in two pairs each.
    lab = np.zeros((5, 5, 4), np.uint8)
    lab[1, 1, 1:3] = 1
    lab[2, 2, 1:3] = 2
    lab[1, 2, 1:3] = 3
    s = extract_multilabel_surface(LabelVolume(lab, np.eye(4)))
    for which, surf in (("staircase", s), ("smoothed", smooth_multilabel(s))):
        m = surf.region_mesh([1, 2])
        assert m.meta["region_split_edges"] > 0
        assert topology_report(m.faces)["watertight"]
        assert abs(compute_signed_volume(m.vertices, m.faces) - 4.0) < 1e-9  # 4 voxels of 1 mm^3
        welded = _welded(m, tmp_path, which)
        assert welded.is_watertight, which
        assert len(welded.vertices) == len(np.unique(m.faces))  # no two vertices share a position


def test_brats_label_and_region_meshes_stay_watertight_through_stl(brats_case, brats_results, tmp_path):
    case, path = brats_case
    _, _, sm = brats_results(case, path)
    items = {**{str(v): [v] for v in BRATS_VOXELS[case]}, **REGIONS_2015}
    for name, labels in items.items():
        assert _welded(sm.region_mesh(labels), tmp_path, name).is_watertight, (case, name)


def _cuberille_both_ways(lab):
    """``_cuberille(lab)`` with the compiled corner/edge kernels and with their NumPy twins."""
    from meshsmooth.multilabel.surface import _cuberille

    mk = MULTILABEL_KERNELS

    compiled = _cuberille(lab)
    orig = mk._compiled
    mk._compiled = lambda: False
    try:
        twin = _cuberille(lab)
    finally:
        mk._compiled = orig
    return compiled, twin


def _assert_same_cuberille(a, b):
    for x, y in zip(a[:3], b[:3]):
        assert x.dtype == y.dtype and np.array_equal(x, y)
    assert a[3] == b[3]


def test_compiled_cuberille_matches_numpy_on_random_grids():
    """The compiled quad corners, edge keys, wedge splits and corner-vertex components
    give the very arrays of the NumPy/scipy twins (vertex numbering included), on grids
    dense with diagonal contacts, split edges and split corners."""
    mk = MULTILABEL_KERNELS

    if not mk._compiled():
        pytest.skip("numba is not installed or MESHSMOOTH_NO_NUMBA is set")
    rng = np.random.default_rng(7)
    splits = 0
    for i in range(40):
        lab = np.zeros((10, 9, 8), np.int32)
        inner = rng.integers(1, 2 + i % 4, (8, 7, 6)) * (rng.random((8, 7, 6)) < 0.3 + 0.015 * i)
        lab[1:-1, 1:-1, 1:-1] = inner
        if not lab.any():
            continue
        a, b = _cuberille_both_ways(lab)
        _assert_same_cuberille(a, b)
        splits += a[3]["split_edges"] + a[3]["split_corners"]
    assert splits > 100  # the wedge and fan rules were exercised


def test_compiled_cuberille_matches_numpy_on_brats(brats_case):
    from meshsmooth.core.volume import crop_to_labels
    from meshsmooth.io.nifti import load_labels

    mk = MULTILABEL_KERNELS

    if not mk._compiled():
        pytest.skip("numba is not installed or MESHSMOOTH_NO_NUMBA is set")
    _, path = brats_case
    lab = crop_to_labels(load_labels(path), None, margin=1).labels.astype(np.int32)
    a, b = _cuberille_both_ways(lab)
    _assert_same_cuberille(a, b)
    assert a[3]["split_edges"] > 0 and a[3]["split_corners"] > 0
