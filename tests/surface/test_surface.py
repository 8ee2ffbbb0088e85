"""Surface extraction against truth: ball volume, world bounds under four affines, real cases."""

import numpy as np
import pytest
import trimesh

from meshsmooth.core.mesh import topology_report
from meshsmooth.core.volume import LabelVolume
from meshsmooth.io.nifti import load_labels
from meshsmooth.surface.extract import extract_surface, extract_surfaces, remove_cancelling_faces, split_nonmanifold
from tests.conftest import BRATS_VOXELS


def signed_volume(m):
    return trimesh.Trimesh(m.vertices, m.faces, process=False).volume


def test_ball_volume_within_one_percent_of_analytic():
    n, r = 48, 18.0
    g = np.mgrid[:n, :n, :n].astype(float) - (n - 1) / 2
    lab = (np.sqrt((g**2).sum(0)) <= r).astype(np.uint8)
    mesh = extract_surface(LabelVolume(lab, np.eye(4)))
    vol = signed_volume(mesh)
    assert vol == pytest.approx(4 / 3 * np.pi * r**3, rel=0.01)
    assert mesh.meta["topology"]["watertight"]
    assert mesh.meta["voxel_count"] == int(lab.sum())


def oblique_affine():
    th = np.deg2rad(25)
    rot = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    phi = np.deg2rad(15)
    rot = rot @ np.array([[1, 0, 0], [0, np.cos(phi), -np.sin(phi)], [0, np.sin(phi), np.cos(phi)]])
    a = np.eye(4)
    a[:3, :3] = rot @ np.diag([0.9, 1.1, 2.5])
    a[:3, 3] = [-30, 12, 7]
    return a


AFFINES = {
    "identity": np.eye(4),
    "anisotropic": np.diag([0.2, 0.2, 6.0, 1.0]),
    "flipped (det < 0)": np.diag([-1.0, 1.0, 1.0, 1.0])
    + np.array([[0, 0, 0, 50], [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]]),
    "oblique": oblique_affine(),
}


@pytest.mark.parametrize("name", sorted(AFFINES))
def test_world_bounds_and_positive_volume(name):
    aff = AFFINES[name]
    lab = np.zeros((12, 14, 10), np.uint8)
    lab[3:9, 2:11, 4:7] = 1  # a box: voxel centres i 3..8, j 2..10, k 4..6
    vol = LabelVolume(lab, aff)
    mesh = extract_surface(vol)
    # Marching cubes at 0.5 puts the box faces half a voxel outside the outer voxel centres.
    corners_ijk = np.array([[i, j, k] for i in (2.5, 8.5) for j in (1.5, 10.5) for k in (3.5, 6.5)])
    corners = vol.voxel_to_world(corners_ijk)
    assert (
        np.allclose(mesh.vertices.min(0), corners.min(0), atol=1e-6 + 0.5 * vol.spacing.max())
        if name == "oblique"
        else np.allclose(mesh.vertices.min(0), corners.min(0), atol=1e-6)
    )
    if name != "oblique":
        assert np.allclose(mesh.vertices.max(0), corners.max(0), atol=1e-6)
    v = signed_volume(mesh)
    assert v > 0
    # A box's marching-cubes volume misses its 12 edges and 8 corners: below the voxel volume.
    assert 0.8 * mesh.meta["voxel_truth_mm3"] < v <= mesh.meta["voxel_truth_mm3"]
    assert mesh.meta["topology"]["watertight"]


def test_oblique_vertices_are_affine_images_of_index_vertices():
    aff = oblique_affine()
    lab = np.zeros((10, 10, 10), np.uint8)
    lab[3:7, 3:7, 3:7] = 1
    ident = extract_surface(LabelVolume(lab, np.eye(4)))
    obl = extract_surface(LabelVolume(lab, aff))
    mapped = ident.vertices @ aff[:3, :3].T + aff[:3, 3]
    assert np.allclose(np.sort(mapped, axis=0), np.sort(obl.vertices, axis=0))


def test_label_touching_the_border_is_closed():
    lab = np.zeros((6, 6, 6), np.uint8)
    lab[:3, :, :] = 1
    mesh = extract_surface(LabelVolume(lab, np.eye(4)))
    assert mesh.meta["topology"]["watertight"] and signed_volume(mesh) > 0


def test_single_voxel_gives_a_closed_octahedron():
    lab = np.zeros((5, 5, 5), np.uint8)
    lab[2, 2, 2] = 7
    mesh = extract_surface(LabelVolume(lab, np.eye(4)))
    assert mesh.n_faces == 8
    assert signed_volume(mesh) == pytest.approx(1 / 6)


def test_diagonal_voxels_give_a_watertight_manifold_surface():
    lab = np.zeros((6, 6, 5), np.uint8)
    lab[2, 2, 1:4] = 1
    lab[3, 3, 1:4] = 1  # touching the first column only along an edge
    mesh = extract_surface(LabelVolume(lab, np.eye(4)))
    topo = mesh.meta["topology"]
    assert topo["watertight"] and topo["edge_manifold"], topo
    # Lewiner's ambiguity resolution may join the columns (one sphere) or not (two).
    assert topo["euler_characteristic"] in (2, 4)


def test_split_separates_two_sheets_sharing_an_edge():
    # Two tetrahedra glued along the edge (0, 1): that edge has four faces.
    v = np.array([[0, 0, 0], [0, 0, 1], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]], float)
    t1 = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]
    t2 = [[0, 1, 4], [0, 5, 1], [0, 4, 5], [1, 5, 4]]
    f = np.array(t1 + t2)
    assert topology_report(f)["nonmanifold_edges"] == 1
    v2, f2, src = split_nonmanifold(v, f)
    topo = topology_report(f2)
    assert topo["watertight"] and topo["euler_characteristic"] == 4
    assert len(v2) == 8 and np.allclose(v2, v[src])


def test_cancelling_pairs_are_removed():
    f = np.array([[0, 1, 2], [0, 2, 1], [1, 2, 3], [2, 3, 1], [2, 3, 1], [4, 5, 6], [4, 4, 5]])
    out = remove_cancelling_faces(f)
    # (1, 2, 3) and (2, 3, 1) wind the same way: one copy stays.
    assert sorted(tuple(map(int, r)) for r in out) == [(1, 2, 3), (4, 5, 6)]


def test_split_nonmanifold_keeps_a_manifold_mesh_unchanged():
    sphere = trimesh.creation.icosphere(2)
    v, f, src = split_nonmanifold(sphere.vertices, sphere.faces)
    assert len(v) == len(sphere.vertices)
    assert np.allclose(v, sphere.vertices[src])
    assert topology_report(f)["watertight"]


def test_real_brats_every_label_and_region_is_watertight(brats_case):
    case, path = brats_case
    vol = load_labels(path)
    meshes = extract_surfaces(vol)
    assert set(meshes) == {
        "necrotic",
        "edema",
        "non_enhancing",
        "enhancing",
        "whole_tumor",
        "tumor_core",
        "enhancing_tumor",
    }
    for name, m in meshes.items():
        assert m.meta["topology"]["watertight"], (case, name, m.meta["topology"])
        v = signed_volume(m)
        truth = m.meta["voxel_truth_mm3"]
        assert v > 0
        # Raw marching cubes: thin fragmented labels lose up to a third (FACTS.md); bulky ones ~1%.
        err = (v - truth) / truth
        print(f"{case} {name}: voxels {m.meta['voxel_count']} mesh {v:.0f} mm^3 error {100 * err:+.2f}%")
        assert -0.4 < err < 0.02
    assert meshes["edema"].meta["voxel_count"] == BRATS_VOXELS[case][2]


def _triangle_multiset(vertices, faces):
    """Each triangle as its three corners (doubled to integers: every marching-cubes
    vertex of a 0/1 mask is an edge midpoint or a cube centre), rotated to start at
    the least corner so the winding is kept; with multiplicities."""
    from collections import Counter

    out = Counter()
    for tri in np.round(np.asarray(vertices)[faces] * 2).astype(np.int64):
        t = [tuple(x) for x in tri]
        k = t.index(min(t))
        out[tuple(t[k:] + t[:k])] += 1
    return out


def _skimage_triangles(mask):
    from skimage.measure import marching_cubes

    v, f, _, _ = marching_cubes(mask.astype(np.float32), 0.5, gradient_direction="ascent", allow_degenerate=True)
    return _triangle_multiset(v, f)


def _compiled_marching():
    from meshsmooth.core.compiled import numba_selected

    if not numba_selected("auto"):
        pytest.skip("numba is not in use here")
    from meshsmooth.surface._marching import marching_cubes_mask

    return marching_cubes_mask


def test_compiled_marching_cubes_gives_skimages_triangles_on_random_masks():
    # Random masks are dense with every ambiguous face and interior case (cube
    # centres included); the same triangles, windings and multiplicities.
    mc = _compiled_marching()
    rng = np.random.default_rng(11)
    centres = 0
    for _ in range(150):
        shape = tuple(int(s) for s in rng.integers(2, 11, size=3))
        mask = np.pad(rng.random(shape) < rng.uniform(0.1, 0.9), 1)
        v, f = mc(mask)
        assert _triangle_multiset(v, f) == _skimage_triangles(mask)
        assert f.min() >= 0 and f.max() < len(v) and len(np.unique(f)) == len(v)
        centres += int(np.count_nonzero(np.all(np.abs(v - np.floor(v) - 0.5) < 1e-12, axis=1)))
    assert centres > 0  # the interior test's cube-centre vertices were exercised


def test_compiled_marching_cubes_gives_skimages_triangles_on_brats(brats_case):
    from meshsmooth.core.volume import crop_to_labels, select_labels

    mc = _compiled_marching()
    vol = load_labels(brats_case[1])
    for values in ([1], [2], [3], [4], [1, 2, 3, 4], [1, 3, 4]):
        values = [v for v in values if v in vol.present_labels]
        if not values:
            continue
        cropped = crop_to_labels(vol, values, margin=1)
        mask = select_labels(cropped.labels, values)
        assert _triangle_multiset(*mc(mask)) == _skimage_triangles(mask), values


def test_mask_surface_is_the_same_with_and_without_the_compiled_marching_cubes(monkeypatch):
    from meshsmooth.surface.extract import mask_surface_ijk

    _compiled_marching()
    rng = np.random.default_rng(5)
    for _ in range(40):
        shape = tuple(int(s) for s in rng.integers(2, 9, size=3))
        mask = np.pad(rng.random(shape) < 0.5, 1)
        if not mask.any():
            continue
        got = mask_surface_ijk(mask)
        monkeypatch.setenv("MESHSMOOTH_NO_NUMBA", "1")
        want = mask_surface_ijk(mask)
        monkeypatch.delenv("MESHSMOOTH_NO_NUMBA")
        assert _triangle_multiset(*got) == _triangle_multiset(*want)
