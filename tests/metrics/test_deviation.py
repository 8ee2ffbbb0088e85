"""Point-to-surface distances against brute force, concentric spheres and VTK."""

import numpy as np
import pytest
import trimesh

from meshsmooth.core.errors import MeshError, ParameterError
from meshsmooth.metrics import deviation as dv

BACKENDS = ["numba", "numpy"]


def closest_point_ericson(p, a, b, c):
    """Closest point on triangle abc to p by Voronoi regions (Ericson, Real-Time
    Collision Detection, 5.1.5): an algorithm independent of the package's."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = ab @ ap, ac @ ap
    if d1 <= 0 and d2 <= 0:
        return a
    bp = p - b
    d3, d4 = ab @ bp, ac @ bp
    if d3 >= 0 and d4 <= d3:
        return b
    vc = d1 * d4 - d3 * d2
    if vc <= 0 and d1 >= 0 and d3 <= 0:
        return a + d1 / (d1 - d3) * ab
    cp = p - c
    d5, d6 = ab @ cp, ac @ cp
    if d6 >= 0 and d5 <= d6:
        return c
    vb = d5 * d2 - d1 * d6
    if vb <= 0 and d2 >= 0 and d6 <= 0:
        return a + d2 / (d2 - d6) * ac
    va = d3 * d6 - d5 * d4
    if va <= 0 and (d4 - d3) >= 0 and (d5 - d6) >= 0:
        return b + (d4 - d3) / ((d4 - d3) + (d5 - d6)) * (c - b)
    denom = 1.0 / (va + vb + vc)
    return a + ab * vb * denom + ac * vc * denom


def brute_force_distances(points, v, f):
    tris = v[f]
    return np.array([min(np.linalg.norm(p - closest_point_ericson(p, *t)) for t in tris) for p in points])


@pytest.fixture(scope="module")
def small_case():
    rng = np.random.default_rng(0)
    s = trimesh.creation.icosphere(1, radius=2.0)
    v = s.vertices + rng.normal(0, 0.1, s.vertices.shape)
    # Points near the surface, inside, outside and far away (outside the grid).
    pts = np.vstack([v + rng.normal(0, 0.2, v.shape), rng.normal(0, 1.0, (50, 3)), rng.normal(0, 1.0, (20, 3)) * 40])
    return pts, v, s.faces, brute_force_distances(pts, v, s.faces)


@pytest.mark.parametrize("backend", BACKENDS)
def test_against_brute_force(small_case, backend):
    pts, v, f, expect = small_case
    got, face = dv.compute_point_to_surface_distances(pts, v, f, backend=backend, return_faces=True)
    np.testing.assert_allclose(got, expect, rtol=1e-12, atol=1e-12)
    # The reported face is one at that distance.
    np.testing.assert_allclose(dv.compute_point_triangle_distances(pts, v[f[face]]), expect, atol=1e-12)


def test_point_triangle_regions_by_hand():
    tri = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]] * 5)
    pts = np.array(
        [
            [0.2, 0.2, 3.0],  # above the face: plane distance
            [-1.0, -1.0, 0.0],  # vertex region of a
            [0.5, -2.0, 0.0],  # edge ab
            [1.0, 1.0, 1.0],  # edge bc, off the plane
            [0.1, 0.1, 0.0],
        ]
    )  # on the face
    expect = [3.0, np.sqrt(2), 2.0, np.sqrt(0.5 + 1.0), 0.0]
    np.testing.assert_allclose(dv.compute_point_triangle_distances(pts, tri), expect, atol=1e-15)
    # A degenerate triangle is its segment.
    seg = np.array([[[0.0, 0, 0], [2, 0, 0], [1, 0, 0]]])
    np.testing.assert_allclose(dv.compute_point_triangle_distances([[1.0, 1.0, 0]], seg), [1.0])


@pytest.mark.parametrize("backend", BACKENDS)
def test_concentric_spheres(backend):
    r_a, r_b = 10.0, 10.5
    a = trimesh.creation.icosphere(4, radius=r_a)
    b = trimesh.creation.icosphere(5, radius=r_b)
    dev = dv.compute_deviation(a.vertices, a.faces, b.vertices, b.faces, backend=backend)

    def sagitta(m, r):  # largest gap between the sphere and its inscribed polyhedron
        return r - np.min(np.einsum("ij,ij->i", m.triangles_center, m.face_normals))

    gap = r_b - r_a
    # Vertices of A lie on its sphere; B's polyhedron lies between r_b - sag_b and r_b.
    assert np.all(dev.a_to_b <= gap + 1e-12) and np.all(dev.a_to_b >= gap - sagitta(b, r_b) - 1e-12)
    assert np.all(dev.b_to_a >= gap - 1e-12) and np.all(dev.b_to_a <= gap + sagitta(a, r_a) + 1e-12)
    s = dev.summary()
    pooled = np.concatenate([dev.a_to_b, dev.b_to_a])
    assert s["hausdorff_mm"] == pooled.max()
    assert s["hd95_mm"] == pytest.approx(np.percentile(pooled, 95))
    assert s["mean_mm"] == pytest.approx(pooled.mean())
    assert s["hd95_directed_max_mm"] == pytest.approx(max(np.percentile(dev.a_to_b, 95), np.percentile(dev.b_to_a, 95)))
    assert s["hausdorff_mm"] == pytest.approx(gap, abs=sagitta(a, r_a))


def test_plane_and_self_distance():
    # A flat square grid at z = 0 (a grid of one cell thickness) and points above it.
    n = 30
    x, y = np.meshgrid(np.linspace(0, 10, n), np.linspace(0, 10, n), indexing="ij")
    v = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], 1)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    f = np.concatenate([np.stack([a, a + n, a + n + 1], 1), np.stack([a, a + n + 1, a + 1], 1)])
    rng = np.random.default_rng(2)
    pts = np.column_stack([rng.uniform(0, 10, 200), rng.uniform(0, 10, 200), rng.uniform(-5, 5, 200)])
    for be in BACKENDS:
        np.testing.assert_allclose(
            dv.compute_point_to_surface_distances(pts, v, f, backend=be), np.abs(pts[:, 2]), atol=1e-12
        )
        d = dv.compute_deviation(v, f, v, f, backend=be).summary()
        assert d["hausdorff_mm"] == 0.0 and d["mean_mm"] == 0.0


def test_backends_agree_and_match_vtk_on_brats_surface():
    pv = pytest.importorskip("pyvista")
    from conftest import brats_path

    from meshsmooth.io.nifti import load_labels
    from meshsmooth.surface.extract import extract_surface

    m = extract_surface(load_labels(brats_path("brats_2013_pat0002_1")), [1])
    rng = np.random.default_rng(5)
    pts = m.vertices + rng.normal(0, 0.4, m.vertices.shape)
    a = dv.compute_point_to_surface_distances(pts, m.vertices, m.faces, backend="numba")
    b = dv.compute_point_to_surface_distances(pts, m.vertices, m.faces, backend="numpy")
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    poly = pv.PolyData(m.vertices, np.hstack([np.full((m.n_faces, 1), 3), m.faces]).ravel())
    ref = np.abs(pv.PolyData(pts).compute_implicit_distance(poly).point_data["implicit_distance"])
    np.testing.assert_allclose(a, ref, atol=1e-9)


def test_invalid_inputs():
    s = trimesh.creation.icosphere(1)
    with pytest.raises(MeshError, match="no faces"):
        dv.compute_point_to_surface_distances(s.vertices, s.vertices, np.zeros((0, 3), int))
    with pytest.raises(MeshError, match=r"\(p, 3\)"):
        dv.compute_point_to_surface_distances(s.vertices[:, :2], s.vertices, s.faces)
    with pytest.raises(MeshError, match="NaN"):
        dv.compute_point_to_surface_distances([[np.nan, 0, 0]], s.vertices, s.faces)
    with pytest.raises(ParameterError, match="k must be"):
        dv.compute_point_to_surface_distances(s.vertices, s.vertices, s.faces, k=0)
    with pytest.raises(ParameterError, match="backend"):
        dv.compute_deviation(s.vertices, s.faces, s.vertices, s.faces, backend="fast")
    with pytest.raises(MeshError, match="mesh B"):
        dv.compute_deviation(s.vertices, s.faces, s.vertices, np.zeros((0, 3), int))
    with pytest.raises(MeshError, match=r"\(k, 3\)"):
        dv.compute_point_triangle_distances(np.zeros((2, 3)), np.zeros((3, 3, 3)))


def test_serial_and_parallel_grid_searches_agree_and_are_cached_apart(small_case):
    if not dv.numba_selected("auto"):
        pytest.skip("numba is disabled (MESHSMOOTH_NO_NUMBA) or not importable")
    from meshsmooth.metrics import distance_kernels as mk

    # numba's disk cache keys on the qualified name and line, not on ``parallel``.
    assert mk.grid_nearest_serial.py_func.__qualname__ != mk.grid_nearest_parallel.py_func.__qualname__
    assert not mk.grid_nearest_serial.targetoptions.get("parallel")
    assert mk.grid_nearest_parallel.targetoptions.get("parallel")
    pts, v, f, expect = small_case
    out = [
        dv._nearest_grid(np.ascontiguousarray(pts), v, np.asarray(f, np.int64), kernel=k)
        for k in (mk.grid_nearest_serial, mk.grid_nearest_parallel)
    ]
    np.testing.assert_array_equal(out[0][0], out[1][0])
    np.testing.assert_array_equal(out[0][1], out[1][1])
    np.testing.assert_allclose(np.sqrt(out[0][0]), expect, rtol=1e-12, atol=1e-12)


def test_point_on_a_corner_is_at_distance_zero():
    rng = np.random.default_rng(3)
    tris = rng.normal(0, 10, (200, 3, 3)) + 100.0
    for backend in BACKENDS:
        for k in range(3):
            d = dv.compute_point_to_surface_distances(
                tris[:, k], tris.reshape(-1, 3), np.arange(600).reshape(200, 3), backend=backend
            )
            assert np.all(d == 0.0), (backend, k)


def test_triangles_with_a_zero_length_edge_are_measured_as_their_edges():
    """Smoothers can make two corners of a face coincide (bilateral on a few-voxel
    blob did). The compiled search divided 0 by 0 there and raised ZeroDivisionError;
    both backends must give the distance to the closed (degenerate) triangle."""
    rng = np.random.default_rng(5)
    a, b = np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])
    tris = np.array([[a, a, b], [a, b, a], [b, a, a], [a, b, b], [a, a, a]])
    v = tris.reshape(-1, 3)
    f = np.arange(len(v)).reshape(-1, 3)
    pts = np.vstack([rng.normal(scale=1.5, size=(300, 3)), [[0.5, 0.0, 0.0], [0.0, 0.0, 0.0], [2.0, 0.0, 0.0]]])
    # The truth: distance to the segment ab (every triangle is a, b or the segment).
    t = np.clip(pts[:, 0], 0.0, 1.0)
    truth = np.linalg.norm(pts - np.stack([t, 0 * t, 0 * t], axis=1), axis=1)
    for backend in BACKENDS:
        got = dv.compute_point_to_surface_distances(pts, v, f, backend=backend)
        np.testing.assert_allclose(got, truth, rtol=1e-12, atol=1e-12)
    for k in range(len(tris)):  # each degenerate face alone, point by point
        for p in pts[:40]:
            d = [
                dv.compute_point_to_surface_distances(p[None], tris[k], np.array([[0, 1, 2]]), backend=be)[0]
                for be in BACKENDS
            ]
            assert d[0] == pytest.approx(d[1], abs=1e-12)


def test_bilateral_pipeline_on_a_few_voxel_blob_measures_without_error():
    """The fuzz map where bilateral smoothing made coincident corners (see above)."""
    from helpers_labels import noisy_labels

    from meshsmooth.core.volume import LabelVolume
    from meshsmooth.pipeline import run_pipeline

    lab, aff = noisy_labels(3)
    r = run_pipeline(LabelVolume(lab, aff, name="blob"), method="bilateral", iterations=11)
    for item in r.items.values():
        assert np.isfinite(item.metrics["after"]["hausdorff_mm"])


def test_grid_of_a_collapsed_surface_stays_coarse_along_its_long_axis():
    """Laplacian smoothing of a few-voxel bar collapsed it to two specks 2 mm apart
    (triangles of 1e-7 mm): the grid had 8 million cells along the bar and the search
    from the unsmoothed vertices, 0.5 mm off it, did not finish in minutes. The cells
    per axis are capped; distances still match the NumPy search."""
    ext = np.full(16, 1.2e-7)
    lo, hi = np.zeros(3), np.array([2.4e-7, 2.0, 2.4e-7])
    h = dv._grid_cell_size(ext, lo, hi)
    assert np.all(np.floor((hi - lo) / h) + 1 <= dv._MAX_AXIS_CELLS + 1)
    speck = np.array([[0, 0, 0], [1e-7, 0, 0], [0, 1e-7, 0]])
    v = np.vstack([speck, speck + [0, 2.0, 0]])
    f = np.array([[0, 1, 2], [3, 4, 5]])
    pts = np.random.default_rng(2).uniform(-0.5, 2.5, size=(50, 3))
    a = dv.compute_point_to_surface_distances(pts, v, f, backend="numba")
    b = dv.compute_point_to_surface_distances(pts, v, f, backend="numpy")
    np.testing.assert_allclose(a, b, rtol=1e-12)
