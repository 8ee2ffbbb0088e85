"""Triangle quality, volume, area and self-intersections against hand values,
analytic bounds, trimesh, VTK and a brute-force intersection test."""

import numpy as np
import pytest
import trimesh

from meshsmooth.core.compiled import numba_available, numba_selected
from meshsmooth.core.errors import MeshError, ParameterError
from meshsmooth.metrics import quality as q

BACKENDS = ["numba", "numpy"]
EQUILATERAL = (np.array([[0.0, 0, 0], [1, 0, 0], [0.5, np.sqrt(3) / 2, 0]]), np.array([[0, 1, 2]]))
T345 = (np.array([[0.0, 0, 0], [3, 0, 0], [0, 4, 0]]), np.array([[0, 1, 2]]))
COLLINEAR = (np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]), np.array([[0, 1, 2]]))


def noisy_sphere(sub=3, radius=5.0, sigma=0.05, seed=0):
    s = trimesh.creation.icosphere(sub, radius=radius)
    rng = np.random.default_rng(seed)
    return s.vertices + rng.normal(0, sigma, s.vertices.shape), s.faces


@pytest.mark.parametrize("backend", BACKENDS)
def test_single_triangles_by_hand(backend):
    ar, ang = q.compute_triangle_quality(*EQUILATERAL, backend=backend)
    assert ar[0] == pytest.approx(1.0, abs=1e-12)
    assert ang[0] == pytest.approx(60.0, abs=1e-10)
    # 3-4-5: R = 5/2, r = (3 + 4 - 5)/2 = 1, R/(2r) = 1.25; smallest angle atan(3/4).
    ar, ang = q.compute_triangle_quality(*T345, backend=backend)
    assert ar[0] == pytest.approx(1.25, rel=1e-12)
    assert ang[0] == pytest.approx(np.degrees(np.arctan2(3, 4)), rel=1e-12)
    assert q.compute_area(*T345) == pytest.approx(6.0)
    # Zero area: aspect ratio inf, minimum angle 0.
    ar, ang = q.compute_triangle_quality(*COLLINEAR, backend=backend)
    assert np.isinf(ar[0]) and ang[0] == 0.0
    np.testing.assert_array_equal(q.compute_face_normals(*COLLINEAR), [[0.0, 0.0, 0.0]])
    np.testing.assert_allclose(q.compute_face_normals(*T345), [[0.0, 0.0, 1.0]])


def test_geometry_backends_agree():
    v, f = noisy_sphere()
    a = q.compute_face_geometry(v, f, backend="numba")
    b = q.compute_face_geometry(v, f, backend="numpy")
    for name in ("edge_lengths", "double_areas", "normals", "corner_dots", "cotangents", "angles"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(a.angles.sum(axis=1), np.pi, rtol=1e-12)
    for be in BACKENDS:
        ar, ang = q.compute_triangle_quality(v, f, backend=be)
        ar_g, ang_g = q.compute_triangle_quality(v, f, geometry=b)
        np.testing.assert_allclose(ar, ar_g, rtol=1e-12)
        np.testing.assert_allclose(ang, ang_g, rtol=1e-12)
        np.testing.assert_array_equal(q.compute_aspect_ratio(v, f, backend=be), ar)
        np.testing.assert_array_equal(q.compute_min_angle(v, f, backend=be), ang)


def test_against_vtk_cell_quality():
    pv = pytest.importorskip("pyvista")
    v, f = noisy_sphere(sigma=0.3)
    poly = pv.PolyData(v, np.hstack([np.full((len(f), 1), 3), f]).ravel())
    out = poly.cell_quality(["radius_ratio", "min_angle", "aspect_ratio", "area"])
    ar, ang = q.compute_triangle_quality(v, f)
    # Our aspect ratio R / (2 r) is VTK's (Verdict's) triangle *radius ratio* ...
    np.testing.assert_allclose(ar, out.cell_data["radius_ratio"], rtol=1e-10)
    np.testing.assert_allclose(ang, out.cell_data["min_angle"], rtol=1e-10)
    np.testing.assert_allclose(q.compute_face_areas(v, f), out.cell_data["area"], rtol=1e-10)
    # ... while VTK's "aspect_ratio" is l_max (a + b + c) / (4 sqrt(3) A).
    g = q.compute_face_geometry(v, f)
    lengths = g.edge_lengths
    vtk_def = lengths.max(axis=1) * lengths.sum(axis=1) / (4 * np.sqrt(3) * g.areas)
    np.testing.assert_allclose(out.cell_data["aspect_ratio"], vtk_def, rtol=1e-10)
    t = pv.PolyData(T345[0], np.array([3, 0, 1, 2])).cell_quality(["aspect_ratio", "radius_ratio"])
    assert t.cell_data["aspect_ratio"][0] == pytest.approx(5 * 12 / (4 * np.sqrt(3) * 6))
    assert t.cell_data["radius_ratio"][0] == pytest.approx(1.25)


@pytest.mark.parametrize("radius", [0.5, 1.0, 7.3, 40.0])
@pytest.mark.parametrize("sub", [3, 4, 5])
def test_icosphere_volume_and_area_within_discretisation_bounds(radius, sub):
    s = trimesh.creation.icosphere(sub, radius=radius)
    vol = q.compute_signed_volume(s.vertices, s.faces)
    area = q.compute_area(s.vertices, s.faces)
    # The polyhedron lies inside the sphere and contains the ball of its smallest
    # face-plane distance r_in: rigorous bounds on both.
    c = s.triangles_center
    n = q.compute_face_normals(s.vertices, s.faces)
    r_in = np.min(np.einsum("ij,ij->i", c, n))
    assert 4 / 3 * np.pi * r_in**3 <= vol <= 4 / 3 * np.pi * radius**3
    assert 4 * np.pi * r_in**2 <= area <= 4 * np.pi * radius**2
    assert vol == pytest.approx(s.volume, rel=1e-12)
    assert area == pytest.approx(s.area, rel=1e-12)
    # Discretisation error shrinks 4x per subdivision: 0.6 % at 3, 0.04 % at 5.
    assert abs(vol / (4 / 3 * np.pi * radius**3) - 1) < 1e-2 / 4 ** (sub - 3)


def test_volume_sign_translation_and_trimesh():
    v, f = noisy_sphere()
    vol = q.compute_signed_volume(v, f)
    assert vol > 0
    assert q.compute_signed_volume(v, f[:, ::-1]) == pytest.approx(-vol, rel=1e-12)
    assert q.compute_signed_volume(v + [1e4, -3e3, 500], f) == pytest.approx(vol, rel=1e-9)
    tm = trimesh.Trimesh(v, f, process=False)
    assert vol == pytest.approx(tm.volume, rel=1e-12)
    assert q.compute_area(v, f) == pytest.approx(tm.area, rel=1e-12)
    np.testing.assert_allclose(q.compute_face_areas(v, f), tm.area_faces, rtol=1e-12)
    np.testing.assert_allclose(q.compute_face_normals(v, f), tm.face_normals, atol=1e-12)


def test_volume_and_area_of_brats_surfaces_match_trimesh(brats_case):
    from meshsmooth.io.nifti import load_labels
    from meshsmooth.surface.extract import extract_surface

    case, path = brats_case
    m = extract_surface(load_labels(path), None)
    vol = q.compute_signed_volume(m.vertices, m.faces)
    tm = trimesh.Trimesh(m.vertices, m.faces, process=False)
    assert vol == pytest.approx(tm.volume, rel=1e-10)
    assert q.compute_area(m.vertices, m.faces) == pytest.approx(tm.area, rel=1e-10)


def test_summary_and_histogram():
    x = np.array([1.0, 2.0, 3.0, 4.0, np.inf, np.nan])
    s = q.summarize_values(x)
    assert s["count"] == 4 and s["n_nonfinite"] == 2
    assert s["mean"] == 2.5 and s["max"] == 4.0 and s["min"] == 1.0
    assert s["median"] == 2.5 and s["p95"] == pytest.approx(np.percentile([1, 2, 3, 4], 95))
    assert s["std"] == pytest.approx(np.std([1, 2, 3, 4]))
    assert q.summarize_values([np.inf])["mean"] is None
    h = q.histogram_values(x, bins=3)
    assert h["counts"] == [1, 1, 2] and h["n_nonfinite"] == 2
    assert h["edges"] == pytest.approx([1.0, 2.0, 3.0, 4.0])
    h = q.histogram_values(x, bins=2, value_range=(1.5, 3.5))
    assert h["counts"] == [1, 1] and h["below"] == 1 and h["above"] == 1
    with pytest.raises(ParameterError, match="bins"):
        q.histogram_values(x, bins=0)
    with pytest.raises(ParameterError, match="value_range"):
        q.histogram_values(x, value_range=(2, 1))


# --- self-intersections ------------------------------------------------------


def _moller_trumbore_hits(p, q_, tri, eps=1e-12):
    """Segments p-q (k, 3) against triangles (k, 3, 3) by the Moller-Trumbore ray
    test (independent of the orientation predicates used by the package)."""
    d = q_ - p
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    h = np.cross(d, e2)
    a = np.einsum("ij,ij->i", e1, h)
    ok = np.abs(a) > eps
    a = np.where(ok, a, 1.0)
    s = p - tri[:, 0]
    u = np.einsum("ij,ij->i", s, h) / a
    qv = np.cross(s, e1)
    w = np.einsum("ij,ij->i", d, qv) / a
    t = np.einsum("ij,ij->i", e2, qv) / a
    return ok & (u > 0) & (w > 0) & (u + w < 1) & (t > 0) & (t < 1)


def brute_force_intersections(v, f):
    """Every pair of vertex-disjoint faces, tested edge by edge."""
    a, b = np.triu_indices(len(f), k=1)
    disjoint = ~(f[a][:, :, None] == f[b][:, None, :]).any(axis=(1, 2))
    a, b = a[disjoint], b[disjoint]
    ta, tb = v[f[a]], v[f[b]]
    hit = np.zeros(len(a), bool)
    for x, y in ((ta, tb), (tb, ta)):
        for i in range(3):
            hit |= _moller_trumbore_hits(x[:, i], x[:, (i + 1) % 3], y)
    return np.stack([a[hit], b[hit]], axis=1).astype(np.int64)


def two_overlapping_spheres(sub=1, shift=0.9):
    a = trimesh.creation.icosphere(sub)
    v = np.vstack([a.vertices, a.vertices + [shift, 0.1, 0.05]])
    f = np.vstack([a.faces, a.faces + len(a.vertices)])
    return v, f


@pytest.mark.parametrize("backend", BACKENDS)
def test_self_intersections_against_brute_force(backend):
    v, f = two_overlapping_spheres(sub=2)
    expect = brute_force_intersections(v, f)
    got = q.find_self_intersections(v, f, backend=backend)
    assert len(expect) > 10
    np.testing.assert_array_equal(got, expect)
    c = q.count_self_intersections(v, f, backend=backend)
    assert c == {"pairs": len(expect), "faces": len(np.unique(expect))}


@pytest.mark.parametrize("backend", BACKENDS)
def test_self_intersections_known_crossing_and_clean_sphere(backend):
    # Two vertex-disjoint triangles piercing each other, one touching pair sharing a vertex.
    v = np.array(
        [
            [0, 0, 0],
            [2, 0, 0],
            [0, 2, 0],
            [0.5, 0.5, -1],
            [0.5, 0.5, 1],
            [1.5, 1.5, 0.5],
            [2, 0, 0],
            [3, 0, 0],
            [2, 1, 0.0],
        ],
        dtype=float,
    )
    f = np.array([[0, 1, 2], [3, 4, 5], [1, 7, 8]])
    np.testing.assert_array_equal(q.find_self_intersections(v, f, backend=backend), [[0, 1]])
    for sub in (2, 4):
        s = trimesh.creation.icosphere(sub)
        assert q.count_self_intersections(s.vertices, s.faces, backend=backend) == {"pairs": 0, "faces": 0}


def test_self_intersections_backends_agree_on_folded_surface():
    v, f = two_overlapping_spheres(sub=3, shift=0.7)
    rng = np.random.default_rng(3)
    v = v + rng.normal(0, 0.02, v.shape)
    a = q.find_self_intersections(v, f, backend="numba")
    b = q.find_self_intersections(v, f, backend="numpy")
    assert len(a) > 100
    np.testing.assert_array_equal(a, b)


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.diag(r))


@pytest.mark.parametrize("backend", BACKENDS)
def test_coplanar_and_touching_triangles_do_not_cross_after_any_rigid_motion(backend):
    """Exactly coplanar or touching faces (a voxel staircase, split contact vertices)
    must not count as crossing once rounding of rotated coordinates tips the sign of
    a near-zero orientation; the orientations within Shewchuk's error bound count as
    zero. A real crossing moved the same way is still found."""
    # In the z = 0 plane: a pair with overlapping boxes and no common point, and a
    # pair touching at one point held by two distinct vertices (a split corner).
    flat = np.array(
        [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0.6, 1, 0], [1, 0.6, 0], [0, 0, 0], [-1, 0, 0], [0, -1, 0]], float
    )
    flat_f = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8]])
    cross = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0], [0.5, 0.5, -1], [0.5, 0.5, 1], [1.5, 1.5, 0.5]])
    cross_f = np.array([[0, 1, 2], [3, 4, 5]])
    rng = np.random.default_rng(7)
    for _ in range(300):
        rot, shift, scale = random_rotation(rng), rng.uniform(-200, 200, 3), rng.uniform(0.3, 3.0)
        v = flat * scale @ rot.T + shift
        assert len(q.find_self_intersections(v, flat_f, backend=backend)) == 0
        w = cross * scale @ rot.T + shift
        np.testing.assert_array_equal(q.find_self_intersections(w, cross_f, backend=backend), [[0, 1]])


@pytest.mark.parametrize("backend", BACKENDS)
def test_crossing_verdict_does_not_depend_on_vertex_order(backend):
    """Two faces through one point (split copies of a vertex where labels touch) that
    barely cross near it: the orientations are within the rounding bound in some
    argument orders and not in others, so a mesh and its reoriented label mesh could
    disagree on such pairs (5 of them on a fuzz map). The points are put in a fixed
    order before the determinant, so every winding and order gives one answer.
    One mesh holds 400 such pairs, each face in its 6 vertex orders (the orders of one
    face share its vertices, so only the 36 order pairs of the two faces are tested)."""
    rng = np.random.default_rng(11)
    perms = np.array([(0, 1, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0), (1, 0, 2), (0, 2, 1)])
    verts, faces, owner = [], [], []
    for i in range(400):
        p = np.array([20.0 * (i % 20), 20.0 * (i // 20), 0.0]) + rng.uniform(-1, 1, 3)
        ta = np.array([p, p + rng.normal(size=3), p + rng.normal(size=3)])
        n = np.cross(ta[1] - p, ta[2] - p)
        # The second face: through p, nearly in the first face's plane (a sliver of
        # crossing, or none), its other corners tilted out of it by ~1e-15 mm.
        tb = np.array([p, p + rng.normal(size=3), p + rng.normal(size=3)])
        tb[1:] -= np.outer((tb[1:] - p) @ n / (n @ n), n)
        tb[1:] += np.outer(rng.normal(size=2) * 1e-15, n / np.linalg.norm(n))
        base = 6 * i
        verts += [ta, tb]
        faces += [base + perms, base + 3 + perms]
        owner += [i] * 12
    v, f, owner = np.vstack(verts), np.vstack(faces), np.array(owner)
    hits = np.bincount(owner[q.find_self_intersections(v, f, backend=backend)[:, 0]], minlength=400)
    assert set(hits.tolist()) <= {0, 36}, sorted(set(hits.tolist()))


def test_invalid_inputs():
    v, f = EQUILATERAL
    with pytest.raises(MeshError, match=r"\(n, 3\)"):
        q.compute_area(v[:, :2], f)
    with pytest.raises(MeshError, match=r"\(m, 3\)"):
        q.compute_area(v, f[:, :2])
    with pytest.raises(MeshError, match="face indices"):
        q.compute_signed_volume(v, f + 3)
    with pytest.raises(ParameterError, match="backend"):
        q.find_self_intersections(v, f, backend="gpu")
    with pytest.raises(ParameterError, match="backend"):
        q.compute_face_geometry(v, f, backend="")


def test_area_and_volume_backends_agree_and_env_selects_numpy(monkeypatch):
    m = trimesh.creation.icosphere(3)
    v = np.asarray(m.vertices) * 7.0 + [100.0, -50.0, 20.0]
    f = np.asarray(m.faces)
    backends = ("numba", "numpy") if numba_available() else ("numpy",)
    for backend in backends:
        assert q.compute_area(v, f, backend=backend) == pytest.approx(m.area * 49.0, rel=1e-12)
        assert q.compute_signed_volume(v, f, backend=backend) == pytest.approx(m.volume * 343.0, rel=1e-12)
    monkeypatch.setenv("MESHSMOOTH_NO_NUMBA", "1")
    assert not numba_selected("auto")
    monkeypatch.setenv("MESHSMOOTH_NO_NUMBA", "0")
    assert numba_selected("auto") == numba_available()
