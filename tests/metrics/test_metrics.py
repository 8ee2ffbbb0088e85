"""measure(): every key against its definition, JSON-ready, voxel truth, references."""

import json
import math

import numpy as np
import pytest
import trimesh

from meshsmooth.core.errors import MeshError, ParameterError
from meshsmooth.core.mesh import Mesh
from meshsmooth.metrics import curvature as cv
from meshsmooth.metrics import quality as q
from meshsmooth.metrics.measurement import compare_metrics, measure, measure_pair


def sphere_mesh(sub=3, radius=5.0, sigma=0.0, seed=0, **meta):
    s = trimesh.creation.icosphere(sub, radius=radius)
    v = s.vertices + np.random.default_rng(seed).normal(0, sigma, s.vertices.shape)
    return Mesh(v, s.faces, name="ball", meta=meta)


def assert_json_plain(d):
    text = json.dumps(d, allow_nan=False)  # raises on NaN / inf
    assert json.loads(text) == d
    for k, x in d.items():
        assert x is None or isinstance(x, (bool, int, float, str)), (k, type(x))


def test_measure_sphere_against_definitions():
    m = sphere_mesh(sigma=0.05)
    d = measure(m)
    assert_json_plain(d)
    v, f = m.vertices, m.faces
    assert d["n_vertices"] == m.n_vertices and d["n_faces"] == m.n_faces
    tm = trimesh.Trimesh(v, f, process=False)
    assert d["volume_mm3"] == pytest.approx(tm.volume, rel=1e-12)
    assert d["volume_ml"] == pytest.approx(tm.volume / 1000, rel=1e-12)
    assert d["area_mm2"] == pytest.approx(tm.area, rel=1e-12)
    ar, ang = q.compute_triangle_quality(v, f)
    assert d["aspect_ratio_mean"] == pytest.approx(ar.mean())
    assert d["aspect_ratio_median"] == pytest.approx(np.median(ar))
    assert d["aspect_ratio_p95"] == pytest.approx(np.percentile(ar, 95))
    assert d["aspect_ratio_max"] == pytest.approx(ar.max())
    assert d["min_angle_mean"] == pytest.approx(ang.mean())
    assert d["min_angle_min"] == pytest.approx(ang.min())
    assert d["min_angle_p5"] == pytest.approx(np.percentile(ang, 5))
    c = cv.compute_curvature(v, f)
    assert d["mean_curvature_mean"] == pytest.approx(c.mean.mean())
    assert d["mean_curvature_std"] == pytest.approx(c.mean.std())
    assert d["gaussian_curvature_mean"] == pytest.approx(c.gaussian.mean())
    assert d["gaussian_curvature_std"] == pytest.approx(c.gaussian.std())
    assert d["mean_curvature_mean"] == pytest.approx(0.2, rel=0.05)  # 1 / R
    assert d["total_gaussian_curvature"] == pytest.approx(4 * np.pi, abs=1e-8)
    assert d["euler_characteristic"] == 2
    assert d["watertight"] and d["closed"] and d["edge_manifold"] and d["oriented"]
    assert d["boundary_edges"] == 0 and d["nonmanifold_edges"] == 0
    assert d["n_boundary_vertices"] == 0 and d["n_curvature_vertices"] == m.n_vertices
    assert d["n_degenerate_faces"] == 0
    # Not applicable without truth / reference / the option: None, not NaN.
    for k in ("voxel_truth_mm3", "volume_error_pct", "self_intersecting_pairs", "self_intersecting_faces"):
        assert d[k] is None
    assert "hausdorff_mm" not in d


def test_voxel_truth_from_arguments_and_meta():
    m = sphere_mesh(sub=4, radius=5.0)
    truth = 4 / 3 * np.pi * 125
    d = measure(m, voxel_count=1000, voxel_volume_mm3=truth / 1000)
    assert d["voxel_truth_mm3"] == pytest.approx(truth)
    assert d["volume_error_pct"] == pytest.approx(100 * (d["volume_mm3"] - truth) / truth)
    assert -0.5 < d["volume_error_pct"] < 0  # inscribed polyhedron: slightly below
    m2 = sphere_mesh(sub=4, radius=5.0, voxel_count=500, voxel_volume_mm3=1.0)
    assert measure(m2)["voxel_truth_mm3"] == 500.0
    m3 = sphere_mesh(sub=4, radius=5.0, voxel_truth_mm3=600.0)
    assert measure(m3)["voxel_truth_mm3"] == 600.0
    with pytest.raises(ParameterError, match="voxel_volume_mm3"):
        measure(m, voxel_count=10, voxel_volume_mm3=-1.0)
    with pytest.raises(ParameterError, match="voxel_count"):
        measure(m, voxel_count=float("nan"), voxel_volume_mm3=1.0)


def test_reference_keys():
    ref = sphere_mesh(sigma=0.15, seed=1)
    smooth = sphere_mesh()  # same vertices and faces, noise removed
    d = measure(smooth, reference=ref)
    assert_json_plain(d)
    r = measure(ref)
    assert d["volume_change_pct"] == pytest.approx(100 * (d["volume_mm3"] - r["volume_mm3"]) / r["volume_mm3"])
    assert d["aspect_ratio_improvement_pct"] == pytest.approx(
        100 * (r["aspect_ratio_mean"] - d["aspect_ratio_mean"]) / r["aspect_ratio_mean"]
    )
    assert d["aspect_ratio_excess_reduction_pct"] == pytest.approx(
        100 * (r["aspect_ratio_mean"] - d["aspect_ratio_mean"]) / (r["aspect_ratio_mean"] - 1)
    )
    assert d["aspect_ratio_improvement_pct"] > 0  # closer to 1
    assert d["curvature_sigma_reduction_vertex_pct"] == pytest.approx(
        100 * (r["mean_curvature_std"] - d["mean_curvature_std"]) / r["mean_curvature_std"]
    )
    assert d["curvature_sigma_reduction_pct"] == pytest.approx(
        100 * (r["mean_curvature_std_area"] - d["mean_curvature_std_area"]) / r["mean_curvature_std_area"]
    )
    assert d["curvature_sigma_reduction_pct"] > 50
    # Area-weighted sigma by hand: sum a (H - Hbar)^2 / sum a with the mixed areas.
    c = cv.compute_curvature(smooth.vertices, smooth.faces)
    hbar = np.sum(c.mixed_area * c.mean) / c.mixed_area.sum()
    assert d["mean_curvature_std_area"] == pytest.approx(
        np.sqrt(np.sum(c.mixed_area * (c.mean - hbar) ** 2) / c.mixed_area.sum())
    )
    h1 = cv.compute_mean_curvature(smooth.vertices, smooth.faces)
    h0 = cv.compute_mean_curvature(ref.vertices, ref.faces)
    assert d["mean_curvature_correlation"] == pytest.approx(np.corrcoef(h1, h0)[0, 1])
    assert d["mean_curvature_correlation_note"] is None
    # Deviation: noise of sigma 0.15 per axis; the mean distance is of that order.
    assert 0.05 < d["mean_deviation_mm"] < 0.4
    assert d["hausdorff_mm"] >= d["hd95_mm"] >= d["mean_deviation_mm"] > 0
    # The reverse comparison worsens the aspect ratio: negative improvement.
    assert measure(ref, reference=smooth)["aspect_ratio_improvement_pct"] < 0


def test_reference_identity_and_different_vertex_counts():
    m = sphere_mesh(sigma=0.05)
    d = measure(m, reference=m)
    assert d["volume_change_pct"] == 0.0
    assert d["aspect_ratio_improvement_pct"] == 0.0
    assert d["curvature_sigma_reduction_pct"] == 0.0
    assert d["mean_curvature_correlation"] == pytest.approx(1.0)
    assert d["hausdorff_mm"] == 0.0 and d["hd95_mm"] == 0.0 and d["mean_deviation_mm"] == 0.0
    other = sphere_mesh(sub=4)
    d = measure(other, reference=m)
    assert d["mean_curvature_correlation"] is None
    assert "vertex counts differ" in d["mean_curvature_correlation_note"]
    assert d["hausdorff_mm"] < 0.2  # two discretisations of the same sphere
    assert_json_plain(d)


def test_open_and_degenerate_mesh_give_no_nan():
    s = trimesh.creation.icosphere(3, radius=2.0)
    f = s.faces[s.triangles_center[:, 2] > 0]
    v = np.vstack([s.vertices, s.vertices[f[0, :2]].mean(0)])  # one extra vertex on an edge
    f = np.vstack([f, [[f[0, 0], f[0, 1], len(v) - 1]]])  # a zero-area face
    d = measure(Mesh(v, f), self_intersections=True)
    assert_json_plain(d)
    assert not d["closed"] and not d["watertight"] and d["boundary_edges"] > 0
    assert d["n_degenerate_faces"] == 1
    assert math.isfinite(d["aspect_ratio_max"])  # the zero-area face is counted, not averaged
    assert d["n_boundary_vertices"] > 0
    assert d["n_curvature_vertices"] + d["n_boundary_vertices"] <= len(v)
    assert isinstance(d["self_intersecting_pairs"], int)


def test_self_intersections_option():
    a = trimesh.creation.icosphere(2)
    # Shifted off the x axis: shifted along it, the two icospheres are mirror images in
    # the plane x = 0.4 and meet only edge on edge there, a degenerate contact that the
    # robust crossing test does not count (a proper crossing needs certain signs).
    v = np.vstack([a.vertices, a.vertices + [0.8, 0.07, 0.03]])
    f = np.vstack([a.faces, a.faces + len(a.vertices)])
    d = measure(Mesh(v, f), self_intersections=True)
    c = q.count_self_intersections(v, f)
    assert d["self_intersecting_pairs"] == c["pairs"] > 0
    assert d["self_intersecting_faces"] == c["faces"]
    assert measure(sphere_mesh(), self_intersections=True)["self_intersecting_pairs"] == 0


def test_brats_surfaces_volume_against_voxel_truth(brats_case):
    from conftest import BRATS_VOXELS

    from meshsmooth.io.nifti import load_labels
    from meshsmooth.surface.extract import extract_surface

    case, path = brats_case
    vol = load_labels(path)
    m = extract_surface(vol, None)
    d = measure(m)
    assert_json_plain(d)
    truth = sum(BRATS_VOXELS[case].values()) * 1.0  # 1 mm voxels
    assert d["voxel_truth_mm3"] == truth
    # Raw marching cubes of the whole tumour is within 1 % of the voxel count here.
    assert abs(d["volume_error_pct"]) < 1.0
    assert d["watertight"] and d["volume_mm3"] > 0
    assert d["total_gaussian_curvature"] == pytest.approx(2 * np.pi * d["euler_characteristic"], abs=1e-7)


def test_compare_metrics():
    b = measure(sphere_mesh(sigma=0.1))
    a = measure(sphere_mesh())
    c = compare_metrics(b, a)
    assert c["aspect_ratio_mean"]["delta"] == pytest.approx(a["aspect_ratio_mean"] - b["aspect_ratio_mean"])
    assert c["aspect_ratio_mean"]["delta"] < 0
    assert c["n_faces"]["delta"] == 0 and c["n_faces"]["delta_pct"] == 0
    assert "watertight" not in c and "voxel_truth_mm3" not in c
    assert c["volume_mm3"]["delta_pct"] == pytest.approx(100 * (a["volume_mm3"] - b["volume_mm3"]) / b["volume_mm3"])
    json.dumps(c, allow_nan=False)


def test_invalid_inputs_and_inputs_untouched():
    with pytest.raises(MeshError, match="vertices and .faces"):
        measure(np.zeros((3, 3)))
    with pytest.raises(MeshError, match="at least one face"):
        measure(Mesh(np.zeros((3, 3)), np.zeros((0, 3), int)))
    m = sphere_mesh(sigma=0.1)
    v0, f0 = m.vertices.copy(), m.faces.copy()
    measure(m, reference=sphere_mesh(), self_intersections=True)
    np.testing.assert_array_equal(m.vertices, v0)
    np.testing.assert_array_equal(m.faces, f0)


def test_without_numba_results_match(monkeypatch):
    """With numba absent, every metric falls back to NumPy and agrees to 1e-5 relative."""
    import meshsmooth.core.compiled as compiled
    import meshsmooth.metrics.quality as quality

    ref = sphere_mesh(sub=3, sigma=0.1, seed=4)
    m = sphere_mesh(sub=3, sigma=0.03, seed=5)
    with_numba = measure(m, reference=ref, self_intersections=True)
    monkeypatch.setattr(compiled, "numba_available", lambda: False)
    with pytest.raises(ParameterError, match="numba is not installed"):
        quality.compute_face_geometry(m.vertices, m.faces, backend="numba")
    without = measure(m, reference=ref, self_intersections=True)
    assert without.keys() == with_numba.keys()
    for k, a in with_numba.items():
        b = without[k]
        if isinstance(a, float):
            assert b == pytest.approx(a, rel=1e-5, abs=1e-12), k
        else:
            assert a == b, k


def test_measure_pair_equals_the_two_calls():
    from meshsmooth.core.mesh import topology_report

    ref = sphere_mesh(sigma=0.15, seed=3)
    smooth = sphere_mesh()
    before, after = measure_pair(ref, smooth)
    assert before == measure(ref)
    assert after == measure(smooth, reference=ref)
    # A topology the caller already has is used as is: the same dicts.
    topo = topology_report(ref.faces, ref.n_vertices)
    assert measure_pair(ref, smooth, original_topology=topo) == (before, after)
    # Open meshes (not watertight): the open fans are found, with or without it.
    cut = type(ref)(ref.vertices, ref.faces[:-7])
    cut_s = type(smooth)(smooth.vertices, smooth.faces[:-7])
    pair = measure_pair(cut, cut_s)
    assert pair == (measure(cut), measure(cut_s, reference=cut))
    assert measure_pair(cut, cut_s, original_topology=topology_report(cut.faces, cut.n_vertices)) == pair
