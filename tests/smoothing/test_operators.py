"""Tests of meshsmooth.smoothing.operators and the adjacency kernels, against references written here."""

import numpy as np
import pytest
import trimesh

from meshsmooth.core import kernels as _kernels
from meshsmooth.core.errors import MeshError, ParameterError
from meshsmooth.core.mesh import edge_face_counts
from meshsmooth.smoothing.operators import (
    COT_MAX,
    adjacency_matrix,
    build_operator,
    compute_cotangent_weights,
    digest_faces,
    find_boundary_vertices,
    laplacian_matrix,
    unique_edges,
)


@pytest.fixture(params=["numba-serial", "numba-parallel", "scipy"])
def kernel_path(request, monkeypatch):
    """Run a test with the serial and parallel numba kernels and with the scipy fallback."""
    use_numba = request.param.startswith("numba")
    monkeypatch.setenv("MESHSMOOTH_NO_NUMBA", "0" if use_numba else "1")
    monkeypatch.setenv("MESHSMOOTH_THREADS", "2" if request.param == "numba-parallel" else "1")
    if use_numba and not _kernels.numba_enabled():
        pytest.skip("numba is not importable here")
    return request.param


def grid_sheet(n=6):
    """An open n x n vertex planar grid in z = 0, two triangles per square."""
    ii, jj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    v = np.stack([ii.ravel(), jj.ravel(), np.zeros(n * n)], axis=1).astype(float)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return v, f


def dense_adjacency(faces, n):
    """Reference adjacency by explicit loops over faces."""
    A = np.zeros((n, n))
    for tri in faces:
        for k in range(3):
            a, b = int(tri[k]), int(tri[(k + 1) % 3])
            if a != b:
                A[a, b] = A[b, a] = 1.0
    return A


def test_adjacency_equals_dense_reference(kernel_path):
    m = trimesh.creation.icosphere(2)
    # Duplicate faces and an opposite-wound copy must not double-count degree.
    f = np.concatenate([m.faces, m.faces[:10], m.faces[:5, ::-1]])
    n = len(m.vertices)
    op = build_operator(m.vertices, f)
    A = dense_adjacency(f, n)
    np.testing.assert_array_equal(adjacency_matrix(op).toarray(), A)
    np.testing.assert_array_equal(op.degree, A.sum(1))
    np.testing.assert_allclose(laplacian_matrix(op).toarray(), A / A.sum(1, keepdims=True), rtol=0, atol=1e-15)


def test_numba_and_numpy_adjacency_identical(monkeypatch):
    if not _kernels.numba_enabled():
        pytest.skip("numba is not importable here")
    m = trimesh.creation.icosphere(3)
    rng = np.random.default_rng(1)
    f = rng.permutation(np.concatenate([m.faces, m.faces[:50]]))
    a = _kernels.build_adjacency(f, len(m.vertices) + 3)  # 3 isolated vertices
    monkeypatch.setenv("MESHSMOOTH_NO_NUMBA", "1")
    b = _kernels.build_adjacency(f, len(m.vertices) + 3)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert a[0][-1] == a[0][-4]  # the isolated vertices have empty rows


def test_isolated_vertex_gets_zero_row_not_nan(kernel_path):
    v, f = grid_sheet(4)
    v = np.vstack([v, [[10.0, 10.0, 10.0]]])
    op = build_operator(v, f)
    assert op.degree[-1] == 0
    W = laplacian_matrix(op).toarray()
    assert np.all(np.isfinite(W)) and W[-1].sum() == 0.0


def test_boundary_vertices_match_edge_face_counts(kernel_path):
    v, f = grid_sheet(6)
    edges, counts = edge_face_counts(f)  # independent implementation in meshsmooth.core.mesh
    ref = np.zeros(len(v), bool)
    ref[edges[counts == 1].ravel()] = True
    np.testing.assert_array_equal(find_boundary_vertices(f, len(v)), ref)
    op = build_operator(v, f)
    np.testing.assert_array_equal(op.boundary, ref)
    # The perimeter of a 6 x 6 grid has 20 vertices; a closed sphere has none.
    assert ref.sum() == 20
    s = trimesh.creation.icosphere(2)
    assert not build_operator(s.vertices, s.faces).boundary.any()


def test_boundary_policy_curve_keeps_only_boundary_neighbours():
    v, f = grid_sheet(5)
    op = build_operator(v, f, boundary="curve")
    idx = np.arange(25).reshape(5, 5)
    side = idx[0, 2]  # middle of the x = 0 side: neighbours along the side only
    nb = op.indices[op.indptr[side] : op.indptr[side + 1]]
    assert sorted(nb.tolist()) == sorted([idx[0, 1], idx[0, 3]])
    corner = idx[0, 0]  # the boundary turns by 90 degrees: fixed
    assert op.fixed[corner] and op.degree[corner] == 0
    interior = idx[2, 2]
    assert op.degree[interior] == 6 and not op.boundary[interior]
    fixed = build_operator(v, f, boundary="fixed")
    assert np.all(fixed.degree[fixed.boundary] == 0)
    free = build_operator(v, f, boundary="free")
    assert free.degree[side] == 4 and not free.fixed.any()


def test_nonmanifold_vertices_flagged_and_finite(kernel_path):
    # Three triangles sharing edge (0, 1): a non-manifold edge.
    v = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0], [0.5, 0, 1]], float)
    f = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    op = build_operator(v, f)
    assert op.nonmanifold[[0, 1]].all() and not op.nonmanifold[[2, 3, 4]].any()
    assert np.all(np.isfinite(laplacian_matrix(op).toarray()))


def test_cotangent_weights_single_right_triangle():
    # Angles: 90 deg at v0 (cot 0), 45 deg at v1 and v2 (cot 1).
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    f = np.array([[0, 1, 2]])
    indptr, indices, _ = _kernels.build_adjacency(f, 3)
    w = compute_cotangent_weights(v, f, indptr, indices)
    got = {
        (i, int(j)): w[p]
        for i in range(3)
        for p, j in zip(range(indptr[i], indptr[i + 1]), indices[indptr[i] : indptr[i + 1]])
    }
    assert got[(0, 1)] == pytest.approx(0.5)  # opposite v2
    assert got[(0, 2)] == pytest.approx(0.5)  # opposite v1
    assert got[(1, 2)] == pytest.approx(0.0, abs=1e-15)  # opposite the right angle


def test_cotangent_weights_clamp_obtuse_angles():
    # Angle at v2 is 2 * atan(5) = 157 deg: its cotangent (-0.42) is clamped to 0.
    v = np.array([[-1, 0, 0], [1, 0, 0], [0, 0.2, 0]], float)
    f = np.array([[0, 1, 2]])
    indptr, indices, _ = _kernels.build_adjacency(f, 3)
    w = compute_cotangent_weights(v, f, indptr, indices)
    assert np.all(w >= 0)
    e01 = w[indptr[0] : indptr[1]][list(indices[indptr[0] : indptr[1]]).index(1)]
    assert e01 == 0.0
    # The two small angles (11.3 deg, cot 5) are kept.
    assert np.sort(w)[-1] == pytest.approx(2.5)
    # A sliver (angle -> 0) is capped at COT_MAX / 2 per side.
    vs = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1e-9, 0]], float)
    w2 = compute_cotangent_weights(vs, f, indptr, indices)
    assert np.all(np.isfinite(w2)) and w2.max() <= COT_MAX / 2 + 1e-12


def test_cotangent_weights_equal_dense_loop_reference():
    m = trimesh.creation.icosphere(2)
    rng = np.random.default_rng(3)
    v = m.vertices + 0.02 * rng.standard_normal(m.vertices.shape)
    n = len(v)
    C = np.zeros((n, n))
    for tri in m.faces:
        for c in range(3):
            i, j, k = tri[c], tri[(c + 1) % 3], tri[(c + 2) % 3]
            a, b = v[j] - v[i], v[k] - v[i]
            cot = np.dot(a, b) / np.linalg.norm(np.cross(a, b))
            cot = min(max(cot, 0.0), COT_MAX)
            C[j, k] += cot / 2
            C[k, j] += cot / 2
    op = build_operator(v, m.faces, weights="cotangent")
    W = laplacian_matrix(op).toarray()
    np.testing.assert_allclose(W, C / C.sum(1, keepdims=True), rtol=0, atol=1e-13)


def test_unique_edges_and_digest():
    m = trimesh.creation.icosphere(1)
    e = unique_edges(np.concatenate([m.faces, m.faces[:, ::-1]]), len(m.vertices))
    assert len(e) == len(m.edges_unique) and np.all(e[:, 0] < e[:, 1])
    d1 = digest_faces(m.faces, len(m.vertices))
    assert d1 == digest_faces(m.faces.copy(), len(m.vertices))
    f2 = m.faces.copy()
    f2[0] = f2[0, ::-1]
    assert d1 != digest_faces(f2, len(m.vertices))
    op = build_operator(m.vertices, m.faces)
    assert op.digest == d1 and op.matches(m.vertices, m.faces) and not op.matches(m.vertices, f2)


def test_build_operator_rejects_bad_input():
    v, f = grid_sheet(3)
    with pytest.raises(ParameterError, match=r"weights must be one of"):
        build_operator(v, f, weights="cot")
    with pytest.raises(ParameterError, match=r"boundary must be one of"):
        build_operator(v, f, boundary="slide")
    with pytest.raises(ParameterError, match=r"\[0, 180\]"):
        build_operator(v, f, corner_angle=-1)
    with pytest.raises(MeshError, match=r"\[0, 8\]"):
        build_operator(v, f + 100)
    bad = v.copy()
    bad[0, 0] = np.nan
    with pytest.raises(MeshError, match="NaN"):
        build_operator(bad, f)


def test_build_operator_does_not_modify_inputs():
    v, f = grid_sheet(5)
    v0, f0 = v.copy(), f.copy()
    build_operator(v, f, weights="cotangent")
    np.testing.assert_array_equal(v, v0)
    np.testing.assert_array_equal(f, f0)


def _closed_meshes():
    """Closed, consistently oriented meshes: an icosphere, a torus, a two-triangle
    pillow and a marching-cubes surface of two balls (two components)."""
    from meshsmooth.surface.extract import mask_surface_ijk

    yield np.asarray(trimesh.creation.icosphere(3).faces, np.int64)
    yield np.asarray(trimesh.creation.torus(1.0, 0.4).faces, np.int64)
    yield np.array([[0, 1, 2], [0, 2, 1]], np.int64)
    z, y, x = np.mgrid[:24, :24, :40]
    mask = ((x - 10) ** 2 + (y - 12) ** 2 + (z - 12) ** 2 < 40) | ((x - 29) ** 2 + (y - 12) ** 2 + (z - 12) ** 2 < 30)
    yield np.asarray(mask_surface_ijk(mask)[1], np.int64)


@pytest.mark.parametrize("threads", ["1", "2"])
def test_adjacency_half_edge_path_equals_the_full_build(monkeypatch, threads):
    """The half-edge fast path (closed, consistently oriented, edge-manifold meshes)
    must be taken on such meshes and give the full build's arrays; every way a mesh
    can fail its conditions (a hole, a flipped face, a repeated face, a third face
    on an edge, a degenerate face, an open sheet) must be detected and give the
    full build too."""
    monkeypatch.setenv("MESHSMOOTH_NO_NUMBA", "0")
    monkeypatch.setenv("MESHSMOOTH_THREADS", threads)
    if not _kernels.numba_enabled():
        pytest.skip("numba is not importable here")
    k = _kernels._kernels()
    kv = _kernels._variant(k)
    chunks = int(threads)
    rng = np.random.default_rng(3)

    def conditions(f, n):
        counts, raw = kv.directed_edges(f.reshape(-1).view(np.uint64), n, chunks, False, np.zeros(0, np.int32))
        return kv.sort_rows_count_repeats(counts, raw, n), kv.count_missing_twins(counts, raw, n)

    def same_as_numpy(f, n):
        for a, b in zip(_kernels._adjacency_numba(k, f, n), _kernels._adjacency_numpy(f, n)):
            assert a.dtype == b.dtype
            np.testing.assert_array_equal(a, b)

    for f in _closed_meshes():
        n = int(f.max()) + 1
        perm = rng.permutation(n)  # renumbered vertices, shuffled faces, rotated corners
        g = np.roll(perm[f], int(rng.integers(3)), axis=1)[rng.permutation(len(f))]
        for faces in (f, g):
            assert conditions(faces, n + 2) == (0, 0)  # two isolated vertices
            same_as_numpy(faces, n + 2)
            assert _kernels.build_adjacency(faces, n + 2, closed_counts=False)[2] is None
        if len(f) < 4:
            continue
        a, b = f[0, 0], f[0, 1]
        other = f[(np.isin(f, [a]).any(1)) & ~(f == b).any(1)][0]
        c = [x for x in other if x != a][0]
        variants = {
            "hole": f[1:],
            "flipped face": np.vstack([f[:1, ::-1], f[1:]]),
            "repeated face": np.vstack([f, f[:1]]),
            "third face on an edge": np.vstack([f, [[a, b, n]]]),
            "third face, reversed": np.vstack([f, [[b, a, n]]]),
            "degenerate face": np.vstack([f, [[a, a, c]]]),
            "sheet of two faces": np.array([[2, 1, 4], [1, 2, 3]]),
        }
        for name, faces in variants.items():
            rep, missing = conditions(faces, n + 1)
            assert rep or missing, name
            same_as_numpy(faces, n + 1)
            np.testing.assert_array_equal(
                _kernels.build_adjacency(faces, n + 1, closed_counts=False)[2],
                _kernels._adjacency_numpy(faces, n + 1)[2],
            )


@pytest.mark.parametrize("threads", ["1", "2"])
def test_compiled_kernels_equal_the_numpy_twins_on_random_degenerate_meshes(monkeypatch, threads):
    """The kernels index through unsigned views with hand-written loops: on random face
    lists (repeated and degenerate faces, isolated vertices, empty rows), random scales
    (zeros included), uniform and weighted rows and 1-4 value columns, the compiled
    adjacency, Laplacian steps and neighbour averages equal the NumPy/scipy twins."""
    monkeypatch.setenv("MESHSMOOTH_NO_NUMBA", "0")
    monkeypatch.setenv("MESHSMOOTH_THREADS", threads)
    if not _kernels.numba_enabled():
        pytest.skip("numba is not importable here")
    k = _kernels._kernels()
    rng = np.random.default_rng(7)
    for _ in range(300):
        n = int(rng.integers(1, 40))
        f = rng.integers(0, n, size=(int(rng.integers(1, 60)), 3)).astype(np.int64)
        got, want = _kernels._adjacency_numba(k, f, n), _kernels._adjacency_numpy(f, n)
        for a, b in zip(got, want):
            np.testing.assert_array_equal(a, b)
        kv = _kernels._variant(k)
        assert tuple(kv.index_range(f.reshape(-1) - n // 2)) == (f.min() - n // 2, f.max() - n // 2)
        for both in (False, True):  # int64 row cursors (meshes of 2**30 faces or more) as int32
            narrow, wide = (
                kv.directed_edges(f.reshape(-1).view(np.uint64), n, int(threads), both, np.zeros(0, t))
                for t in (np.int32, np.int64)
            )
            for a, b in zip(narrow, wide):
                np.testing.assert_array_equal(a, b)
        indptr, indices, _ = got
        weights = None
        if rng.random() < 0.5 and len(indices):
            rows = np.repeat(np.arange(n), np.diff(indptr))
            w = rng.random(len(indices))
            total = np.bincount(rows, weights=w, minlength=n)
            weights = w / total[rows]
        v = rng.normal(size=(n, 3))
        scale = rng.choice([0.0, 0.5, 1.0], size=n)
        factors = rng.normal(size=int(rng.integers(1, 6)))
        np.testing.assert_allclose(
            _kernels._steps_numba(k, v, indptr, indices, weights, scale, factors),
            _kernels._steps_numpy(v, indptr, indices, weights, scale, factors),
            rtol=1e-12,
            atol=1e-12,
        )
        q = rng.normal(size=(n, int(rng.integers(1, 5))))
        np.testing.assert_allclose(
            _kernels._average_numba(k, q, indptr, indices, weights),
            _kernels._average_numpy(q, indptr, indices, weights),
            rtol=1e-12,
            atol=1e-12,
        )
