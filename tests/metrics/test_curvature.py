"""Curvature against analytic shapes, Gauss-Bonnet, trimesh and VTK."""

import numpy as np
import pytest
import trimesh

from meshsmooth.metrics import curvature as cv
from meshsmooth.metrics.quality import compute_face_geometry

BACKENDS = ["numba", "numpy"]
RADII = [0.5, 1.0, 7.3, 40.0]


def make_torus(R, r, nu, nv):
    """Parametric torus (major radius R, minor r), outward faces; returns v, f and
    the minor angle of each vertex."""
    u = np.arange(nu) * 2 * np.pi / nu
    w = np.arange(nv) * 2 * np.pi / nv
    U, W = np.meshgrid(u, w, indexing="ij")
    x = (R + r * np.cos(W)) * np.cos(U)
    y = (R + r * np.cos(W)) * np.sin(U)
    z = r * np.sin(W)
    V = np.stack([x, y, z], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    a = i * nv + j
    b = ((i + 1) % nu) * nv + j
    c = ((i + 1) % nu) * nv + (j + 1) % nv
    d = i * nv + (j + 1) % nv
    F = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return V, F, W.ravel()


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("subdivisions", [3, 4, 5])
@pytest.mark.parametrize("radius", RADII)
def test_icosphere_curvature_matches_radius(radius, subdivisions, backend):
    s = trimesh.creation.icosphere(subdivisions, radius=radius)
    c = cv.compute_curvature(s.vertices, s.faces, backend=backend)
    assert not c.boundary.any()
    np.testing.assert_allclose(c.mean, 1.0 / radius, rtol=0.02)
    np.testing.assert_allclose(c.gaussian, 1.0 / radius**2, rtol=0.02)
    # Mixed areas tile the surface.
    assert c.mixed_area.sum() == pytest.approx(s.area, rel=1e-12)
    total = cv.compute_total_gaussian_curvature(s.vertices, s.faces)
    assert abs(total - 4 * np.pi) < 1e-8


@pytest.mark.parametrize("radius", RADII)
@pytest.mark.parametrize("count", [20, 40, 80])
def test_uv_sphere_curvature_including_poles(radius, count):
    # trimesh's UV sphere is closed: each pole is one vertex with a fan of `count`
    # thin triangles. H and K hold there too (checked, not excluded).
    s = trimesh.creation.uv_sphere(radius=radius, count=[count, count])
    assert s.is_watertight
    c = cv.compute_curvature(s.vertices, s.faces)
    np.testing.assert_allclose(c.mean * radius, 1.0, rtol=0.02)
    np.testing.assert_allclose(c.gaussian * radius**2, 1.0, rtol=0.02)
    assert abs(cv.compute_total_gaussian_curvature(s.vertices, s.faces) - 4 * np.pi) < 1e-8


@pytest.mark.parametrize("backend", BACKENDS)
def test_torus_against_analytic_formulas(backend):
    R, r = 3.0, 1.0
    V, F, W = make_torus(R, r, 240, 80)
    assert trimesh.Trimesh(V, F, process=False).is_watertight
    c = cv.compute_curvature(V, F, backend=backend)
    K = np.cos(W) / (r * (R + r * np.cos(W)))
    H = (R + 2 * r * np.cos(W)) / (2 * r * (R + r * np.cos(W)))
    # Measured discretisation error here: 1.8e-4 (H) and 2.4e-4 (K) absolute;
    # the tolerance is 0.1 % of the largest |value| (0.75 for H, 0.25 for K).
    assert np.max(np.abs(c.mean - H)) < 1e-3 * np.abs(H).max()
    assert np.max(np.abs(c.gaussian - K)) < 2e-3 * np.abs(K).max()
    # Saddle region: K < 0 on the inner equator (cos v = -1).
    inner = np.isclose(np.cos(W), -1.0)
    assert np.all(c.gaussian[inner] < 0)
    assert abs(cv.compute_total_gaussian_curvature(V, F)) < 1e-8


def test_reversed_winding_flips_mean_curvature_only():
    s = trimesh.creation.icosphere(3, radius=2.0)
    a = cv.compute_curvature(s.vertices, s.faces)
    b = cv.compute_curvature(s.vertices, s.faces[:, ::-1])
    np.testing.assert_allclose(b.mean, -a.mean, rtol=1e-12)
    np.testing.assert_allclose(b.gaussian, a.gaussian, rtol=1e-12)


def test_angle_defects_match_trimesh():
    rng = np.random.default_rng(1)
    s = trimesh.creation.icosphere(3, radius=5.0)
    v = s.vertices + rng.normal(0, 0.05, s.vertices.shape)
    tm = trimesh.Trimesh(v, s.faces, process=False)
    ours = cv.compute_angle_defects(v, s.faces)
    np.testing.assert_allclose(ours, trimesh.curvature.vertex_defects(tm), atol=1e-12)
    # trimesh's measure in a ball too small to hold a neighbour is the vertex's own defect.
    gm = trimesh.curvature.discrete_gaussian_curvature_measure(tm, v[:50], 1e-6)
    np.testing.assert_allclose(ours[:50], gm, atol=1e-12)


def test_against_vtk_curvatures():
    pv = pytest.importorskip("pyvista")
    R, r = 3.0, 1.0
    V, F, W = make_torus(R, r, 120, 40)
    poly = pv.PolyData(V, np.hstack([np.full((len(F), 1), 3), F]).ravel())
    c = cv.compute_curvature(V, F)
    # vtkCurvatures' Gaussian curvature is the same angle defect over a third of
    # the incident face areas (barycentric area): identical up to that area.
    k_vtk = np.asarray(poly.curvature("gaussian"))
    bary = (
        np.bincount(F.ravel(), weights=np.repeat(trimesh.Trimesh(V, F, process=False).area_faces, 3), minlength=len(V))
        / 3.0
    )
    np.testing.assert_allclose(k_vtk * bary, c.angle_defect, atol=1e-10)
    # Its mean curvature (dihedral-angle formula) is another discretisation of the
    # same quantity, with the same sign convention.
    h_vtk = np.asarray(poly.curvature("mean"))
    assert np.corrcoef(h_vtk, c.mean)[0, 1] > 0.9999
    assert np.max(np.abs(h_vtk - c.mean)) < 5e-3


def test_boundary_vertices_are_flagged_and_nan():
    s = trimesh.creation.icosphere(3, radius=1.0)
    keep = s.triangles_center[:, 2] > 0.2  # a cap: an open mesh
    f = s.faces[keep]
    c = cv.compute_curvature(s.vertices, f)
    e, counts = np.unique(
        np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1), axis=0, return_counts=True
    )
    rim = np.zeros(len(s.vertices), bool)
    rim[e[counts == 1].ravel()] = True
    np.testing.assert_array_equal(c.boundary, rim)
    assert np.all(np.isnan(c.mean[rim])) and np.all(np.isnan(c.gaussian[rim]))
    unused = np.setdiff1d(np.arange(len(s.vertices)), f)
    assert np.all(np.isnan(c.mean[unused]))
    inner = np.isfinite(c.mean)
    assert inner.sum() > 50
    np.testing.assert_allclose(c.mean[inner], 1.0, rtol=0.02)
    np.testing.assert_array_equal(c.valid, inner)


def test_nonmanifold_and_flipped_edges_are_flagged():
    s = trimesh.creation.icosphere(2)
    f = s.faces.copy()
    f[0] = f[0, ::-1]  # one face with the wrong orientation
    c = cv.compute_curvature(s.vertices, f)
    assert set(np.flatnonzero(c.boundary)) == set(f[0])
    # A fin: a third face on one edge.
    v2 = np.vstack([s.vertices, [[0, 0, 3.0]]])
    a, b = s.faces[5, 0], s.faces[5, 1]
    f2 = np.vstack([s.faces, [[a, b, len(v2) - 1]]])
    c2 = cv.compute_curvature(v2, f2)
    assert c2.boundary[a] and c2.boundary[b] and c2.boundary[-1]


@pytest.mark.parametrize("open_mesh", [False, True])
def test_numba_and_numpy_agree_on_brats_like_surface(open_mesh):
    from skimage.measure import marching_cubes

    rng = np.random.default_rng(0)
    vol = np.zeros((30, 30, 30), np.float32)
    vol[5:25, 8:22, 6:20] = 1
    vol[rng.random(vol.shape) < 0.05] = 1  # speckle: many small, odd components
    v, f, _, _ = marching_cubes(np.pad(vol, 1), 0.5, gradient_direction="ascent")
    if open_mesh:
        f = f[::2]
    a = cv.compute_curvature(v, f, backend="numba")
    b = cv.compute_curvature(v, f, backend="numpy")
    np.testing.assert_array_equal(a.boundary, b.boundary)
    for name in ("mean", "gaussian", "mixed_area", "angle_defect", "normals"):
        x, y = getattr(a, name), getattr(b, name)
        np.testing.assert_array_equal(np.isnan(x), np.isnan(y))
        np.testing.assert_allclose(x[np.isfinite(x)], y[np.isfinite(y)], rtol=1e-9, atol=1e-12)


def test_geometry_reuse_and_inputs_untouched():
    s = trimesh.creation.icosphere(3, radius=2.0)
    v = s.vertices.copy()
    f = s.faces.copy()
    g = compute_face_geometry(v, f)
    a = cv.compute_curvature(v, f, geometry=g)  # sums over the stored geometry
    b = cv.compute_curvature(v, f)  # compiled single pass (with numba)
    np.testing.assert_allclose(a.mean, b.mean, rtol=1e-10)
    np.testing.assert_allclose(a.gaussian, b.gaussian, rtol=1e-10)
    np.testing.assert_array_equal(a.boundary, b.boundary)
    np.testing.assert_array_equal(v, s.vertices)
    np.testing.assert_array_equal(f, s.faces)
    np.testing.assert_array_equal(cv.compute_mean_curvature(v, f), b.mean)
    np.testing.assert_array_equal(cv.compute_gaussian_curvature(v, f), b.gaussian)
    # Area-weighted normals lean up to 0.6 deg off radial on this coarse sphere.
    np.testing.assert_allclose(cv.compute_vertex_normals(v, f), v / 2.0, atol=0.02)


def test_mixed_area_of_obtuse_triangle():
    # One obtuse triangle (angle at vertex 0 > 90 deg): half its area to vertex 0.
    v = np.array([[0.0, 0, 0], [2, 0, 0], [-1, 1, 0]])
    f = np.array([[0, 1, 2]])
    area = cv.compute_mixed_areas(v, f)
    np.testing.assert_allclose(area, [0.5, 0.25, 0.25])
    # An acute triangle: the Voronoi areas (1/8 sum |e|^2 cot), checked by hand on
    # the equilateral triangle of side 1: each corner gets a third of sqrt(3)/4.
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0.5, np.sqrt(3) / 2, 0]])
    np.testing.assert_allclose(cv.compute_mixed_areas(v, f), np.sqrt(3) / 12)


def test_invalid_inputs():
    from meshsmooth.core.errors import MeshError, ParameterError

    s = trimesh.creation.icosphere(1)
    with pytest.raises(MeshError, match="shape"):
        cv.compute_curvature(s.vertices[:, :2], s.faces)
    with pytest.raises(MeshError, match="face indices"):
        cv.compute_curvature(s.vertices, s.faces + 1000)
    with pytest.raises(ParameterError, match="backend"):
        cv.compute_curvature(s.vertices, s.faces, backend="cuda")
    g = compute_face_geometry(s.vertices, s.faces[:10])
    with pytest.raises(ValueError, match="geometry"):
        cv.compute_curvature(s.vertices, s.faces, geometry=g)


def test_given_boundary_flags_equal_computed_ones():
    m = trimesh.creation.icosphere(2)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    open_f = f[:-5]
    for faces in (f, open_f):
        flags = cv.find_boundary_vertices(faces, len(v))
        for backend in ("auto", "numpy"):
            ref = cv.compute_curvature(v, faces, backend=backend)
            got = cv.compute_curvature(v, faces, boundary=flags, backend=backend)
            np.testing.assert_array_equal(got.boundary, ref.boundary)
            np.testing.assert_array_equal(got.mean, ref.mean)
            np.testing.assert_array_equal(got.gaussian, ref.gaussian)
    with pytest.raises(ValueError, match="one flag per vertex"):
        cv.compute_curvature(v, f, boundary=np.zeros(3, bool))


def test_curvature_and_quality_in_one_pass_equal_the_separate_calls():
    from meshsmooth.metrics.quality import compute_triangle_quality

    rng = np.random.default_rng(7)
    m = trimesh.creation.icosphere(3)
    v = np.asarray(m.vertices) * 5.0 + rng.normal(0, 0.05, m.vertices.shape)
    f = np.asarray(m.faces)
    v[f[0, 1]] = v[f[0, 0]]  # one degenerate face
    for backend in ("auto", "numpy"):
        curv, ar, ang = cv.compute_curvature_and_quality(v, f, backend=backend)
        ref = cv.compute_curvature(v, f, backend=backend)
        ref_ar, ref_ang = compute_triangle_quality(v, f, backend=backend)
        np.testing.assert_array_equal(ar, ref_ar)
        np.testing.assert_array_equal(ang, ref_ang)
        assert np.isinf(ar[0]) and ang[0] == 0.0
        for name in ("mean", "gaussian", "mixed_area", "angle_defect", "normals", "boundary"):
            np.testing.assert_array_equal(getattr(curv, name), getattr(ref, name), err_msg=name)
