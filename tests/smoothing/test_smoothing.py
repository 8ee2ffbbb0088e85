"""Tests of meshsmooth.smoothing.methods against truth: analytic spheres, dense reference
implementations written here, PyVista/VTK's windowed sinc, voxel geometry."""

import os
import subprocess
import sys

import numpy as np
import pytest
import trimesh
from skimage.measure import marching_cubes

from meshsmooth.core import compiled
from meshsmooth.core import kernels as _kernels
from meshsmooth.core.errors import MeshError, ParameterError
from meshsmooth.core.volume import LabelVolume
from meshsmooth.smoothing.methods import (
    SMOOTHING_METHODS,
    smooth,
    smooth_label_aware_taubin,
    smooth_taubin,
    smooth_windowed_sinc,
    validate_params,
)
from meshsmooth.smoothing.operators import build_operator
from meshsmooth.smoothing.params import ParamSpec
from meshsmooth.smoothing.sinc import windowed_sinc_coefficients
from meshsmooth.smoothing.vertex_labels import vertex_labels_from_volume

R = 10.0
CENTRE = np.array([5.0, -3.0, 2.0])
ALL_METHODS = sorted(SMOOTHING_METHODS)


@pytest.fixture(params=["numba-serial", "numba-parallel", "scipy"])
def kernel_path(request, monkeypatch):
    """Run a test with the serial and parallel numba kernels and with the scipy fallback."""
    use_numba = request.param.startswith("numba")
    monkeypatch.setenv("MESHSMOOTH_NO_NUMBA", "0" if use_numba else "1")
    monkeypatch.setenv("MESHSMOOTH_THREADS", "2" if request.param == "numba-parallel" else "1")
    if use_numba and not _kernels.numba_enabled():
        pytest.skip("numba is not importable here")
    return request.param


@pytest.fixture(scope="module")
def noisy_sphere():
    """Icosphere (2562 vertices) of radius 10 mm, radial noise sd 0.2 mm, off the origin."""
    m = trimesh.creation.icosphere(4, radius=R)
    rng = np.random.default_rng(0)
    v = m.vertices * (1 + 0.02 * rng.standard_normal(len(m.vertices)))[:, None] + CENTRE
    return v, np.asarray(m.faces)


def sphere_rms(v):
    """RMS distance (mm) of the vertices to the true sphere."""
    return float(np.sqrt(np.mean((np.linalg.norm(v - CENTRE, axis=1) - R) ** 2)))


def enclosed_volume(v, f):
    return trimesh.Trimesh(v, f, process=False).volume


def extra_kwargs(method, n):
    return {"vertex_labels": np.zeros(n, int)} if method == "label_aware_taubin" else {}


def grid_sheet(n=7):
    ii, jj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    v = np.stack([ii.ravel(), jj.ravel(), np.zeros(n * n)], axis=1).astype(float)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return v, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


# ----------------------------------------------------------------------------- noisy sphere


@pytest.mark.parametrize("method", ALL_METHODS)
def test_every_method_reduces_deviation_from_true_sphere(method, noisy_sphere):
    v, f = noisy_sphere
    before = sphere_rms(v)  # ~0.2 mm
    # Laplacian and bilateral shrink with every iteration: judged after a few.
    iterations = {"laplacian": 2, "bilateral": None}.get(method, 15)
    out = smooth(v, f, method, iterations, **extra_kwargs(method, len(v)))
    after = sphere_rms(out)
    assert np.all(np.isfinite(out))
    assert after < 0.6 * before, (method, before, after)


@pytest.mark.parametrize("method", ["taubin", "windowed_sinc"])
def test_taubin_and_windowed_sinc_keep_volume(method, noisy_sphere):
    """Neither shrinks the surface below the noisy input (0.42 % under the ball: facets and
    noise) nor inflates it past the ball. Measured: Taubin -0.05 % of the ball (it removes
    the noise's deficit), windowed sinc -0.42 % (gain 1 at zero frequency: the input's
    volume); Laplacian -6.6 %, and the Hamming window's gain of 1.0023 +0.004 %."""
    v, f = noisy_sphere
    truth = 4.0 / 3.0 * np.pi * R**3
    start = enclosed_volume(v, f) / truth - 1
    out = smooth(v, f, method, 15)
    assert start - 1e-3 < enclosed_volume(out, f) / truth - 1 < 1e-3


def test_laplacian_shrinks_measurably(noisy_sphere):
    v, f = noisy_sphere
    truth = 4.0 / 3.0 * np.pi * R**3
    out = smooth(v, f, "laplacian", 15)
    assert enclosed_volume(out, f) / truth - 1 < -0.03  # measured -6.6 %
    # Shrinkage is a contraction about the centre: mean radius drops.
    assert np.linalg.norm(out - CENTRE, axis=1).mean() < R - 0.15


# ----------------------------------------------------------------------------- dense references


def dense_W(faces, n, vertex_labels=None, w_cross=1.0, normalise_weights=True):
    A = np.zeros((n, n))
    for tri in faces:
        for k in range(3):
            a, b = int(tri[k]), int(tri[(k + 1) % 3])
            A[a, b] = A[b, a] = 1.0
    if vertex_labels is not None and normalise_weights:
        same = vertex_labels[:, None] == vertex_labels[None, :]
        A = A * np.where(same, 1.0, w_cross)
    return A / A.sum(1, keepdims=True)


@pytest.fixture(scope="module")
def small_mesh():
    m = trimesh.creation.icosphere(2, radius=5.0)
    rng = np.random.default_rng(7)
    v = m.vertices + 0.1 * rng.standard_normal(m.vertices.shape)
    labels = (m.vertices[:, 0] > 0.8).astype(int) + 2 * (m.vertices[:, 2] > 2.0)
    return v, np.asarray(m.faces), labels


def test_laplacian_equals_dense_reference(small_mesh, kernel_path):
    v, f, _ = small_mesh
    W = dense_W(f, len(v))
    x = v.copy()
    for _ in range(7):
        x = x + 0.4 * (W @ x - x)
    np.testing.assert_allclose(smooth(v, f, "laplacian", 7, lam=0.4), x, rtol=0, atol=1e-10)


def test_cotangent_laplacian_equals_dense_reference(small_mesh, kernel_path):
    v, f, _ = small_mesh
    n = len(v)
    C = np.zeros((n, n))
    for tri in f:
        for c in range(3):
            i, j, k = tri[c], tri[(c + 1) % 3], tri[(c + 2) % 3]
            a, b = v[j] - v[i], v[k] - v[i]
            cot = np.clip(np.dot(a, b) / np.linalg.norm(np.cross(a, b)), 0, 57.28996163075943)
            C[j, k] += cot / 2
            C[k, j] += cot / 2
    W = C / C.sum(1, keepdims=True)
    x = v.copy()
    for _ in range(5):
        x = x + 0.5 * (W @ x - x)
    out = smooth(v, f, "laplacian", 5, weights="cotangent")
    np.testing.assert_allclose(out, x, rtol=0, atol=1e-10)


def test_taubin_equals_dense_reference(small_mesh, kernel_path):
    v, f, _ = small_mesh
    W = dense_W(f, len(v))
    x = v.copy()
    for _ in range(9):
        x = x + 0.5 * (W @ x - x)
        x = x - 0.53 * (W @ x - x)
    np.testing.assert_allclose(smooth(v, f, "taubin", 9), x, rtol=0, atol=1e-10)


@pytest.mark.parametrize("mode", ["damped", "weighted"])
def test_label_aware_taubin_equals_dense_reference(small_mesh, kernel_path, mode):
    v, f, lab = small_mesh
    n = len(v)
    if mode == "weighted":
        W = dense_W(f, n, lab, 0.3)
        s = np.ones((n, 1))
    else:
        W = dense_W(f, n)
        same = lab[:, None] == lab[None, :]
        s = (W * np.where(same, 1.0, 0.3)).sum(1, keepdims=True)
    x = v.copy()
    for _ in range(6):
        x = x + 0.5 * s * (W @ x - x)
        x = x - 0.53 * s * (W @ x - x)
    out = smooth(v, f, "label_aware_taubin", 6, vertex_labels=lab, w_cross=0.3, mode=mode)
    np.testing.assert_allclose(out, x, rtol=0, atol=1e-10)


@pytest.mark.parametrize("mode", ["damped", "weighted"])
def test_label_aware_reduces_exactly_to_taubin(small_mesh, mode):
    v, f, lab = small_mesh
    ref = smooth_taubin(v, f, iterations=12)
    same = smooth_label_aware_taubin(v, f, vertex_labels=np.full(len(v), 4), iterations=12, mode=mode)
    np.testing.assert_allclose(same, ref, rtol=0, atol=1e-12)
    one = smooth_label_aware_taubin(v, f, vertex_labels=lab, w_cross=1.0, iterations=12, mode=mode)
    np.testing.assert_allclose(one, ref, rtol=0, atol=1e-12)


def test_numba_and_scipy_paths_agree_for_every_method(noisy_sphere, monkeypatch):
    if not _kernels.numba_enabled():
        pytest.skip("numba is not importable here")
    v, f = noisy_sphere
    for method in ALL_METHODS:
        kw = extra_kwargs(method, len(v))
        monkeypatch.setenv("MESHSMOOTH_NO_NUMBA", "0")
        a = smooth(v, f, method, 10, **kw)
        monkeypatch.setenv("MESHSMOOTH_NO_NUMBA", "1")
        b = smooth(v, f, method, 10, **kw)
        scale = np.abs(v).max()
        assert np.abs(a - b).max() <= 1e-10 * scale, method


def test_env_var_forces_fallback_and_numba_is_imported_lazily():
    code = (
        "import sys, numpy as np, trimesh\n"
        "import meshsmooth.smoothing.methods as S, meshsmooth.core.kernels as K\n"
        "assert 'numba' not in sys.modules, 'numba imported at import time'\n"
        "m = trimesh.creation.icosphere(2)\n"
        "S.smooth(m.vertices, m.faces, 'taubin', 3)\n"
        "assert not K.numba_enabled()\n"
        "assert 'numba' not in sys.modules, 'numba imported despite MESHSMOOTH_NO_NUMBA=1'\n"
    )
    env = {**os.environ, "MESHSMOOTH_NO_NUMBA": "1"}
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr


def test_serial_and_parallel_kernels_are_cached_apart():
    # numba's disk cache keys on qualified name and source line, not on ``parallel``;
    # with shared names the parallel build loaded the serial code and never threaded.
    k = _kernels._kernels()
    if k is None:
        pytest.skip("numba is not importable here")
    for name in (
        "index_range",
        "exact_uint8",
        "directed_edges",
        "sort_rows_count_repeats",
        "count_missing_twins",
        "dedupe_rows",
        "compact",
        "laplacian_step",
        "average",
    ):
        ser = getattr(k.serial, name)
        par = getattr(k.parallel, name)
        assert not ser.targetoptions.get("parallel") and par.targetoptions.get("parallel")
        assert ser.py_func.__qualname__ != par.py_func.__qualname__, name


def test_thread_count_backs_off_beside_a_busy_process(monkeypatch):
    monkeypatch.delenv("MESHSMOOTH_THREADS", raising=False)
    cores = os.cpu_count() or 1
    monkeypatch.setattr(compiled, "_busy_elsewhere", lambda: 0)
    assert compiled.thread_count() == (cores if cores >= 2 else 1)
    monkeypatch.setattr(compiled, "_busy_elsewhere", lambda: cores - 1)
    assert compiled.thread_count() == 1


def test_busy_elsewhere_reads_this_machine():
    busy = compiled._busy_elsewhere()
    if not os.path.exists("/proc/loadavg"):
        assert busy is None
    else:
        assert isinstance(busy, int) and busy >= 0


def test_thread_count_honours_env(monkeypatch):
    monkeypatch.setenv("MESHSMOOTH_THREADS", "1")
    assert compiled.thread_count() == 1
    monkeypatch.setenv("MESHSMOOTH_THREADS", "64")
    assert compiled.thread_count() == (os.cpu_count() or 1)


_CONCURRENT_SMOOTHING = """
import os, threading, numpy as np, trimesh
from meshsmooth.smoothing.methods import smooth_taubin
from meshsmooth.core import compiled
m = trimesh.creation.icosphere(subdivisions=6, radius=10.0)
v = np.asarray(m.vertices) + np.random.default_rng(0).normal(0, 0.05, (len(m.vertices), 3))
f = np.asarray(m.faces)
ref = smooth_taubin(v, f, iterations=10)
out, errors = [None] * 4, []
def run(i):
    try:
        for _ in range(3):
            out[i] = smooth_taubin(v, f, iterations=10)
    except Exception as exc:
        errors.append(repr(exc))
threads = [threading.Thread(target=run, args=(i,)) for i in range(4)]
[t.start() for t in threads]
[t.join() for t in threads]
assert not errors, errors
assert all(np.allclose(o, ref, rtol=0, atol=1e-12) for o in out)
print(compiled.thread_count())
"""


@pytest.mark.skipif(not _kernels.numba_enabled(), reason="numba is not installed or is disabled")
@pytest.mark.parametrize("layer, parallel", [(None, True), ("workqueue", False)])
def test_parallel_kernels_from_several_threads_at_once(layer, parallel):
    """App sessions are threads of one server. numba's workqueue layer aborts the process
    when two parallel kernels launch at once: the kernels then stay serial. Run in a
    child process (MESHSMOOTH_THREADS=2 asks for the parallel kernels) so an abort fails
    the test instead of ending the run."""
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_THREADING_LAYER"}
    env["MESHSMOOTH_THREADS"] = "2"
    if layer:
        env["NUMBA_THREADING_LAYER"] = layer
    res = subprocess.run(
        [sys.executable, "-c", _CONCURRENT_SMOOTHING], capture_output=True, text=True, env=env, timeout=600
    )
    assert res.returncode == 0, (res.returncode, res.stderr[-2000:])
    threads = int(res.stdout.split()[-1])
    if parallel and (os.cpu_count() or 1) >= 2:
        assert threads == 2  # omp or tbb loaded here: the parallel kernels ran concurrently
    if not parallel:
        assert threads == 1


# ----------------------------------------------------------------------------- windowed sinc vs VTK


@pytest.mark.parametrize("window", ["hamming", "nuttall"])
@pytest.mark.parametrize("normalize", [True, False])
@pytest.mark.parametrize("pass_band", [0.1, 0.01])
def test_windowed_sinc_matches_vtk(noisy_sphere, window, normalize, pass_band):
    pv = pytest.importorskip("pyvista")
    v, f = noisy_sphere
    pd = pv.PolyData(v, np.hstack([np.full((len(f), 1), 3), f]).ravel())
    ref = np.asarray(
        pd.smooth_taubin(n_iter=15, pass_band=pass_band, window_function=window, normalize_coordinates=normalize).points
    )
    out = smooth_windowed_sinc(v, f, iterations=15, pass_band=pass_band, window=window, normalize=normalize)
    diag = np.linalg.norm(v.max(0) - v.min(0))
    # Measured 3e-16 of the diagonal: the same recurrence and coefficients as VTK.
    assert np.abs(out - ref).max() < 1e-9 * diag


@pytest.mark.parametrize(
    "method, params, reference",
    [
        (
            "laplacian",
            {"lam": 0.5},
            lambda tm: trimesh.smoothing.filter_laplacian(tm, lamb=0.5, iterations=15, volume_constraint=False),
        ),
        # trimesh counts single steps: our 15 iterations (shrink + inflate each) are its 30.
        (
            "taubin",
            {"lam": 0.5, "mu": -0.53},
            lambda tm: trimesh.smoothing.filter_taubin(tm, lamb=0.5, nu=0.53, iterations=30),
        ),
        (
            "hc_laplacian",
            {"alpha": 0.1, "beta": 0.5},
            lambda tm: trimesh.smoothing.filter_humphrey(tm, alpha=0.1, beta=0.5, iterations=15),
        ),
    ],
)
def test_umbrella_smoothers_match_trimesh(noisy_sphere, method, params, reference):
    """An independent implementation of the same filters (uniform umbrella operator).
    Measured: 1e-14 mm apart."""
    v, f = noisy_sphere
    ref = np.asarray(reference(trimesh.Trimesh(v.copy(), f, process=False)).vertices)
    out = smooth(v, f, method, 15, **params)
    assert np.abs(out - ref).max() < 1e-9 * np.linalg.norm(v.max(0) - v.min(0))


def test_windowed_sinc_defaults_are_vtks_filter_defaults(noisy_sphere):
    """With no window given, the same filter as vtkWindowedSincPolyDataFilter with none set
    (Nuttall since VTK 9.1), set up as 3D Slicer does (normalised coordinates)."""
    vtk = pytest.importorskip("vtk")
    pv = pytest.importorskip("pyvista")
    v, f = noisy_sphere
    flt = vtk.vtkWindowedSincPolyDataFilter()
    flt.SetInputData(pv.PolyData(v, np.hstack([np.full((len(f), 1), 3), f]).ravel()))
    flt.SetNumberOfIterations(15)
    flt.NormalizeCoordinatesOn()
    flt.Update()
    ref = np.asarray(pv.wrap(flt.GetOutput()).points)
    out = smooth(v, f, method="windowed_sinc", iterations=15)
    assert np.abs(out - ref).max() < 1e-9 * np.linalg.norm(v.max(0) - v.min(0))


def test_default_windowed_sinc_does_not_scale_the_surface():
    """Gain 1 at zero frequency (Hamming's is 1.0023 at 15 iterations: the surface grows)."""
    for n in (10, 15, 20, 40):
        c = windowed_sinc_coefficients(n, 0.1)
        assert abs(np.polynomial.chebyshev.chebval(1.0, c) - 1.0) < 2e-4, n
    assert np.polynomial.chebyshev.chebval(1.0, windowed_sinc_coefficients(15, 0.1, "hamming")) > 1.002


def test_windowed_sinc_coefficients_pass_band_gain_is_one():
    for n in (5, 15, 40):
        c = windowed_sinc_coefficients(n, 0.1, "hamming")
        x = 1 - 0.5 * 0.1
        gain = np.polynomial.chebyshev.chebval(x, c)
        assert abs(gain - 1) < 1e-3


# ----------------------------------------------------------------------------- label-aware on a box


@pytest.fixture(scope="module")
def two_label_box():
    """Whole-tumour surface of a box whose halves carry labels 1 and 2 (LPS-flipped affine)."""
    lab = np.zeros((30, 20, 20), np.int16)
    lab[4:15, 4:16, 4:16] = 1
    lab[15:26, 4:16, 4:16] = 2
    aff = np.diag([-1.0, -1.0, 1.0, 1.0])
    aff[:3, 3] = [10.0, 20.0, -5.0]
    vol = LabelVolume(lab, aff)
    mask = np.pad(lab != 0, 1).astype(np.float32)
    vi, fi, _, _ = marching_cubes(mask, 0.5, gradient_direction="ascent")
    vi = vi - 1.0
    return vol, vi, vol.voxel_to_world(vi), np.asarray(fi, np.int64)


def test_vertex_labels_from_volume_match_voxel_geometry(two_label_box):
    vol, vi, vw, _ = two_label_box
    got = vertex_labels_from_volume(vw, vol)
    # Truth: every marching-cubes vertex sits half-way between one foreground and one
    # background voxel along one axis; the foreground one gives its label.
    frac = np.abs(vi - np.round(vi)) > 0.25
    assert np.all(frac.sum(1) == 1)
    lo = np.floor(vi).astype(int)
    hi = np.ceil(vi).astype(int)
    lab = vol.labels
    a = lab[lo[:, 0], lo[:, 1], lo[:, 2]]
    b = lab[hi[:, 0], hi[:, 1], hi[:, 2]]
    truth = np.where(a != 0, a, b)
    np.testing.assert_array_equal(got, truth)
    assert set(np.unique(got)) == {1, 2}
    # Restricting the labels: every vertex takes label 2 (nearest label-2 voxel).
    only2 = vertex_labels_from_volume(vw, vol, labels=[2])
    assert np.all(only2 == 2)
    # A vertex far outside the surface still gets the nearest foreground label.
    far = vol.voxel_to_world(np.array([[28.0, 10.0, 10.0], [1.0, 10.0, 10.0]]))
    np.testing.assert_array_equal(vertex_labels_from_volume(far, vol), [2, 1])


def test_label_aware_damped_border_vertices_move_less_than_taubin(two_label_box):
    vol, _, vw, f = two_label_box
    vl = vertex_labels_from_volume(vw, vol)
    op = build_operator(vw, f)
    border = np.zeros(len(vw), bool)
    border[op.rows[vl[op.rows] != vl[op.indices]]] = True
    assert 50 < border.sum() < 200
    taubin = smooth_taubin(vw, f, iterations=15, operator=op)
    damped = smooth_label_aware_taubin(vw, f, vertex_labels=vl, iterations=15, operator=op)
    weighted = smooth_label_aware_taubin(vw, f, vertex_labels=vl, iterations=15, operator=op, mode="weighted")

    def moved(x):
        return np.linalg.norm(x - vw, axis=1)

    # Measured: Taubin 0.074 mm, damped 0.059 mm, weighted 0.289 mm (mean over border vertices).
    assert moved(damped)[border].mean() < 0.9 * moved(taubin)[border].mean()
    assert moved(weighted)[border].mean() > 2.0 * moved(taubin)[border].mean()
    # Away from the border the damped mode is plain Taubin.
    far = ~border
    far[op.rows[border[op.indices]]] = False
    np.testing.assert_allclose(moved(damped)[far].mean(), moved(taubin)[far].mean(), rtol=0.2)


# ----------------------------------------------------------------------------- pinned, boundaries, robustness


@pytest.mark.parametrize("method", ALL_METHODS)
def test_pinned_vertices_do_not_move(method, noisy_sphere):
    v, f = noisy_sphere
    idx = np.arange(0, len(v), 7)
    out = smooth(v, f, method, 5, pinned=idx, **extra_kwargs(method, len(v)))
    np.testing.assert_array_equal(out[idx], v[idx])
    mask = np.zeros(len(v), bool)
    mask[idx] = True
    out2 = smooth(v, f, method, 5, pinned=mask, **extra_kwargs(method, len(v)))
    np.testing.assert_array_equal(out2, out)
    assert np.abs(out[~mask] - v[~mask]).max() > 1e-3  # the others did move


def degenerate_mesh():
    """An open sheet, plus an isolated vertex, plus a fin on a non-manifold edge, plus a dup face."""
    v, f = grid_sheet(6)
    rng = np.random.default_rng(5)
    v = v + np.c_[np.zeros((len(v), 2)), 0.1 * rng.standard_normal(len(v))]
    n = len(v)
    fin = np.array([[14.0, 14.0, 2.0], [2.0, 2.0, 2.0]])
    v = np.vstack([v, fin, [[50.0, 50.0, 50.0]]])  # last vertex: isolated
    # Edge (7, 14) already has two faces; a third through vertex n makes it non-manifold.
    f = np.vstack([f, [[7, 14, n], [7, n, n + 1]], f[:2]])
    return v, f


@pytest.mark.parametrize("method", ALL_METHODS)
def test_no_nan_with_boundary_isolated_and_nonmanifold_vertices(method, kernel_path):
    v, f = degenerate_mesh()
    out = smooth(v, f, method, 10, **extra_kwargs(method, len(v)))
    assert np.all(np.isfinite(out))
    np.testing.assert_array_equal(out[-1], v[-1])  # isolated vertex stays


@pytest.mark.parametrize(
    "method", ["laplacian", "taubin", "hc_laplacian", "windowed_sinc", "curvature_adaptive", "label_aware_taubin"]
)
def test_boundary_curve_policy_keeps_rim_on_its_lines(method):
    v, f = grid_sheet(7)
    rng = np.random.default_rng(2)
    v = v.copy()
    v[:, 2] = 0.2 * rng.standard_normal(len(v))
    edge = (v[:, 0] == 0) | (v[:, 0] == 6) | (v[:, 1] == 0) | (v[:, 1] == 6)
    corner = np.isin(v[:, 0], [0, 6]) & np.isin(v[:, 1], [0, 6])
    out = smooth(v, f, method, 10, **extra_kwargs(method, len(v)))
    # Rim vertices slide along the rim: their x (or y) on the x (y) = 0 / 6 sides is kept.
    # Windowed sinc's gain at zero frequency is 1 only to ~1e-4 (VTK's filter design), so
    # a straight rim off the bounding-box centre moves by that much (measured 1.1e-4 mm).
    tol = 1e-3 if method == "windowed_sinc" else 1e-12
    for axis in (0, 1):
        on = np.isin(v[:, axis], [0, 6])
        np.testing.assert_allclose(out[on, axis], v[on, axis], atol=tol)
    # Corners (the rim turns by 90 degrees > 15) stay fixed.
    np.testing.assert_array_equal(out[corner], v[corner])
    assert np.abs(out[~edge] - v[~edge]).max() > 1e-2
    fixed = smooth(v, f, method, 10, boundary="fixed", **extra_kwargs(method, len(v)))
    np.testing.assert_array_equal(fixed[edge], v[edge])
    free = smooth(v, f, method, 10, boundary="free", **extra_kwargs(method, len(v)))
    assert np.abs(free[edge, :2] - v[edge, :2]).max() > 1e-2


def test_bilateral_keeps_open_boundary_fixed():
    v, f = grid_sheet(7)
    v = v.copy()
    v[:, 2] = 0.1 * np.random.default_rng(3).standard_normal(len(v))
    edge = (v[:, 0] == 0) | (v[:, 0] == 6) | (v[:, 1] == 0) | (v[:, 1] == 6)
    out = smooth(v, f, "bilateral", 3)
    np.testing.assert_array_equal(out[edge], v[edge])
    assert np.abs(out[~edge, 2]).std() < np.abs(v[~edge, 2]).std()


@pytest.mark.parametrize("method", ALL_METHODS)
def test_inputs_unchanged_and_operator_reuse_gives_same_result(method, noisy_sphere):
    v, f = noisy_sphere
    v0, f0 = v.copy(), f.copy()
    kw = extra_kwargs(method, len(v))
    a = smooth(v, f, method, 4, **kw)
    op = build_operator(v, f)
    ind0 = op.indices.copy()
    b = smooth(v, f, method, 4, operator=op, **kw)
    np.testing.assert_array_equal(v, v0)
    np.testing.assert_array_equal(f, f0)
    np.testing.assert_array_equal(op.indices, ind0)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    assert a is not v and not np.shares_memory(a, v)
    np.testing.assert_array_equal(smooth(v, f, method, 0, **kw), v)


def test_curvature_adaptive_spares_a_sharp_feature():
    # A cube (sharp edges, high |H|) with noise: the adaptive smoother rounds its
    # edges less than plain Taubin, and with strength 0 it is plain Taubin.
    box = trimesh.creation.box(extents=(20, 20, 20)).subdivide().subdivide().subdivide()
    v, f = np.asarray(box.vertices), np.asarray(box.faces)
    rng = np.random.default_rng(4)
    v = v + 0.05 * rng.standard_normal(v.shape)
    t = smooth(v, f, "taubin", 15)
    # 92 of the 386 vertices (24 %) lie on the cube's edges: features above the 70th percentile.
    ca = smooth(v, f, "curvature_adaptive", 15, feature_percentile=70.0, strength=2.0)
    np.testing.assert_allclose(smooth(v, f, "curvature_adaptive", 15, strength=0.0), t, rtol=0, atol=1e-12)
    edges = np.sum(np.abs(v) > 9.0, axis=1) >= 2
    shrink_t = np.abs(np.abs(t[edges]).max(1) - np.abs(v[edges]).max(1)).mean()
    shrink_ca = np.abs(np.abs(ca[edges]).max(1) - np.abs(v[edges]).max(1)).mean()
    assert shrink_ca < 0.2 * shrink_t  # measured 0.018 mm vs 0.467 mm


# ----------------------------------------------------------------------------- parameters


def test_parameter_errors_name_the_valid_range(noisy_sphere):
    v, f = noisy_sphere
    cases = [
        (dict(method="taubin", iterations=-1), r"iterations must be an integer in \[0, 10000\]"),
        (dict(method="taubin", iterations=10001), r"\[0, 10000\]"),
        (dict(method="taubin", iterations=2.5), r"an integer in \[0, 10000\]"),
        (dict(method="taubin", lam=0.0), r"lam must be a number in \(0, 1\]"),
        (dict(method="taubin", lam=1.2), r"lam must be a number in \(0, 1\]"),
        (dict(method="taubin", mu=-0.4), r"mu must satisfy -1.5 <= mu < -lam"),
        (dict(method="taubin", mu=-2.0), r"mu must be a number in \[-1.5, 0\)"),
        (dict(method="taubin", mu=float("nan")), r"mu must be a number"),
        (
            dict(method="label_aware_taubin", w_cross=1.5, vertex_labels=np.zeros(len(v), int)),
            r"w_cross must be a number in \[0, 1\]",
        ),
        (
            dict(method="label_aware_taubin", mode="soft", vertex_labels=np.zeros(len(v), int)),
            r"mode must be one of \['damped', 'weighted'\]",
        ),
        (dict(method="label_aware_taubin"), r"vertex_labels"),
        (dict(method="bilateral", sigma_c=0.0), r"sigma_c must be a number in \(0, inf\)"),
        (dict(method="hc_laplacian", alpha=-0.1), r"alpha must be a number in \[0, 1\]"),
        (dict(method="hc_laplacian", beta=2), r"beta must be a number in \[0, 1\]"),
        (dict(method="windowed_sinc", pass_band=0.0), r"pass_band must be a number in \(0, 2\]"),
        (dict(method="windowed_sinc", window="kaiser"), r"window must be one of"),
        (dict(method="curvature_adaptive", feature_percentile=20), r"\[50, 100\]"),
        (dict(method="laplacian", weights="cot"), r"weights must be one of"),
        (dict(method="taubin", gamma=1), r"unknown parameter\(s\) \['gamma'\]"),
        (dict(method="spline"), r"unknown smoothing method 'spline'"),
        (dict(method="taubin", pinned=np.array([len(v)])), r"pinned indices must lie in"),
        (dict(method="taubin", boundary="slide"), r"boundary must be one of"),
    ]
    for kwargs, match in cases:
        kw = dict(kwargs)
        method = kw.pop("method")
        it = kw.pop("iterations", 3)
        with pytest.raises(ParameterError, match=match):
            smooth(v, f, method, it, **kw)
    with pytest.raises(MeshError, match="operator was built for"):
        smooth(v, f, "taubin", 3, operator=build_operator(v[:-3], f[:10]))
    with pytest.raises(ParameterError, match="operator was built with weights='uniform'"):
        smooth(v, f, "laplacian", 3, weights="cotangent", operator=build_operator(v, f))


def test_registry_is_complete_and_defaults_validate():
    for name, spec in SMOOTHING_METHODS.items():
        assert spec.name == name and callable(spec.function)
        assert spec.function.__name__ == f"smooth_{name}"
        names = [p.name for p in spec.params]
        assert names[0] == "iterations" and len(set(names)) == len(names)
        for p in spec.params:
            assert isinstance(p, ParamSpec) and p.help and "\n" not in p.help
        checked = validate_params(name, {})
        assert set(checked) == set(names)
    assert SMOOTHING_METHODS["taubin"].defaults == {"iterations": 15, "lam": 0.5, "mu": -0.53}
    assert SMOOTHING_METHODS["windowed_sinc"].param("pass_band").default == 0.1
