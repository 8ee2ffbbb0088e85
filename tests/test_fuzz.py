"""Property-based tests (hypothesis): random label maps and affines through the whole pipeline,
random and mutated bytes into the loaders.

Stated bounds, checked on every example:

* Raw marching cubes (level 0.5) against the voxel count ``N``:
  ``|V_mc - N v| <= F v / 6``, where ``v`` is the voxel volume (mm^3) and ``F``
  the number of exposed voxel faces (the voxel surface area in face units). In
  relative terms the error is at most ``(F / N) / 6``: a sixth of the
  surface-to-volume ratio in voxel units. The worst case seen is a lone voxel
  (an octahedron of 1/6 voxel: ``|dV| = 5/6``, ``F = 6``, ratio 5/36 = 0.139);
  a compact ball of radius 10 voxels has ``F / N ~ 0.3``, so at most 5%.
* The mesh volume is affine-covariant: ``V_mc(A) = |det A| V_mc(I)`` to 1e-9.
* Taubin smoothing (default lam 0.5, mu -0.53, 15 iterations) keeps the volume
  positive and at most 10% above the raw marching-cubes volume; it may shrink
  tiny parts almost to nothing (a lone voxel's octahedron keeps 0.765^45 of its
  volume), so no lower bound other than > 0 is claimed for them.
"""

from __future__ import annotations

import gzip
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from meshsmooth.core.errors import MeshsmoothError
from meshsmooth.core.mesh import topology_report
from meshsmooth.core.volume import LabelVolume
from tests.helpers_nifti import nifti_bytes

FUZZ = settings(
    deadline=None, max_examples=12, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large]
)
MC_FACE_BOUND = 1.0 / 6.0
TAUBIN_MAX_GROWTH = 1.10


def exposed_faces(mask: np.ndarray) -> int:
    p = np.pad(mask, 1).astype(np.int8)
    return int(sum(np.abs(np.diff(p, axis=a)).sum() for a in range(3)))


def signed_volume(v, f) -> float:
    # Centred first: at ~100 mm from the origin the uncentred triple products of a
    # 0.015 mm^3 octahedron cancel to ~1e-9 relative, above the tolerances below.
    v = v - v.mean(axis=0)
    a, b, c = (v[f[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def rotation_from(q) -> np.ndarray:
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


@st.composite
def label_volumes(draw):
    shape = tuple(draw(st.integers(1, 12)) for _ in range(3))
    n_labels = draw(st.integers(1, 3))
    labels = draw(arrays(np.uint8, shape, elements=st.integers(0, n_labels)))
    # Blocky shapes too: random boxes of each label on top of the noise.
    for _ in range(draw(st.integers(0, 3))):
        lo = [draw(st.integers(0, s - 1)) for s in shape]
        hi = [draw(st.integers(low + 1, s)) for low, s in zip(lo, shape)]
        labels[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] = draw(st.integers(0, n_labels))
    assume(labels.any())
    return labels


@st.composite
def affines(draw):
    scales = [draw(st.floats(0.3, 3.0)) for _ in range(3)]
    flips = [draw(st.sampled_from([-1.0, 1.0])) for _ in range(3)]
    q = [draw(st.floats(-1, 1)) for _ in range(4)]
    assume(np.linalg.norm(q) > 0.1)
    m = rotation_from(q) @ np.diag(np.multiply(scales, flips))
    a = np.eye(4)
    a[:3, :3] = m
    a[:3, 3] = [draw(st.floats(-200, 200)) for _ in range(3)]
    return a


@FUZZ
@given(labels=label_volumes(), affine=affines(), iterations=st.integers(0, 20))
def test_pipeline_on_random_volumes_gives_finite_watertight_outward_meshes(labels, affine, iterations):
    from meshsmooth.metrics.measurement import measure
    from meshsmooth.smoothing.methods import smooth
    from meshsmooth.surface.extract import extract_surface

    vol = LabelVolume(labels, affine, name="fuzz")
    ident = LabelVolume(labels, np.eye(4), name="fuzz")
    det = abs(np.linalg.det(affine[:3, :3]))
    for value in np.unique(labels[labels > 0]):
        mask = labels == value
        mesh = extract_surface(vol, [int(value)])
        ref = extract_surface(ident, [int(value)])
        topo = topology_report(mesh.faces, mesh.n_vertices)
        assert topo["watertight"], topo
        assert np.isfinite(mesh.vertices).all()
        v_mc = signed_volume(mesh.vertices, mesh.faces)
        assert v_mc > 0
        assert v_mc == pytest.approx(det * signed_volume(ref.vertices, ref.faces), rel=1e-9)
        n, f_exp = int(mask.sum()), exposed_faces(mask)
        assert mesh.meta["voxel_count"] == n
        assert abs(v_mc - n * det) <= MC_FACE_BOUND * f_exp * det * (1 + 1e-9)

        out = smooth(mesh.vertices, mesh.faces, "taubin", iterations)
        assert out.shape == mesh.vertices.shape and np.isfinite(out).all()
        smoothed = mesh.with_vertices(out)
        v_s = signed_volume(out, mesh.faces)
        assert 0 < v_s <= TAUBIN_MAX_GROWTH * v_mc
        m = measure(smoothed, reference=mesh)
        assert m["watertight"] is True and m["volume_mm3"] > 0
        assert m["voxel_truth_mm3"] == pytest.approx(n * det, rel=1e-9)
        for k, x in m.items():
            if isinstance(x, float):
                assert math.isfinite(x), k


@FUZZ
@given(
    labels=label_volumes(),
    affine=affines(),
    iterations=st.integers(0, 25),
    method=st.sampled_from(
        [
            "laplacian",
            "taubin",
            "label_aware_taubin",
            "bilateral",
            "curvature_adaptive",
            "hc_laplacian",
            "windowed_sinc",
        ]
    ),
)
def test_every_method_through_the_pipeline_gives_finite_metrics(labels, affine, iterations, method):
    """Any smoother on any small label map, measured as the app and the CLI do: no
    exception, finite vertices, watertight meshes, every float metric finite
    (bilateral smoothing of a few-voxel blob can make coincident corners, on which
    the compiled distance search must not divide 0 by 0)."""
    from meshsmooth.pipeline import run_pipeline

    r = run_pipeline(LabelVolume(labels, affine, name="fuzz"), method=method, iterations=iterations)
    for item in r.items.values():
        m = item.smoothed
        assert np.isfinite(m.vertices).all()
        assert topology_report(m.faces, m.n_vertices)["watertight"]
        for key, value in item.metrics["after"].items():
            if isinstance(value, float):
                assert math.isfinite(value), key


@FUZZ
@given(
    labels=label_volumes(),
    affine=affines(),
    w_cross=st.sampled_from([0.0, 0.3]),
    flips=st.booleans(),
    regions=st.booleans(),
)
def test_multilabel_smoothing_on_random_volumes_is_watertight_exact_and_crossing_free(
    labels, affine, w_cross, flips, regions
):
    """The conforming multi-label surface of a random label map (voxel noise with
    boxes: contacts at split edges and corners everywhere), smoothed: every label
    watertight and outward at its voxel volume to 1e-8, no crossing face pair (a
    3,000-map campaign of the same kind, default and random options, found none)."""
    from meshsmooth.metrics.quality import count_self_intersections
    from meshsmooth.multilabel.smooth import smooth_multilabel
    from meshsmooth.multilabel.surface import extract_multilabel_surface

    vol = LabelVolume(labels, affine, name="fuzz")
    s = extract_multilabel_surface(vol)
    # regions: the BraTS 2015 regions, tumour core first, as the pipeline smooths them.
    from meshsmooth.core.labels import SCHEMAS
    from meshsmooth.multilabel.pipeline import smoothing_regions

    sm = smooth_multilabel(
        s,
        w_cross=w_cross,
        flip_edges=flips,
        regions=smoothing_regions(SCHEMAS["brats2015"], s.labels) if regions else None,
    )
    assert np.isfinite(sm.vertices).all()
    assert count_self_intersections(s.vertices, s.faces)["pairs"] == 0
    assert count_self_intersections(sm.vertices, sm.faces)["pairs"] == 0
    det = abs(np.linalg.det(affine[:3, :3]))
    for value in s.labels:
        m = sm.label_mesh(value)
        assert topology_report(m.faces, m.n_vertices)["watertight"]
        truth = float((labels == value).sum()) * det
        assert signed_volume(m.vertices, m.faces) == pytest.approx(truth, rel=1e-8)


@settings(deadline=None, max_examples=60)
@given(st.binary(max_size=2048), st.sampled_from([b"", b"\x1f\x8b", b"\x5c\x01\x00\x00"]))
def test_loader_on_random_bytes_raises_only_meshsmooth_errors(data, prefix):
    from meshsmooth.io.nifti import load_labels

    try:
        load_labels(prefix + data, max_bytes=1 << 20)
    except MeshsmoothError:
        pass


def _small_nifti() -> bytes:
    lab = np.zeros((6, 7, 8), np.uint8)
    lab[1:4, 2:5, 3:7] = 1
    lab[4:6, 2:5, 3:7] = 4
    return nifti_bytes(lab, gz=False, dtype=np.float32)


SMALL = _small_nifti()


def _check_loaded(vol):
    assert np.issubdtype(vol.labels.dtype, np.integer) and vol.labels.ndim == 3
    assert np.isfinite(vol.affine).all() and abs(np.linalg.det(vol.affine[:3, :3])) > 0
    assert vol.labels.any()


@settings(deadline=None, max_examples=150)
@given(st.lists(st.tuples(st.integers(0, 351), st.integers(1, 255)), min_size=1, max_size=6), st.booleans())
def test_loader_on_mutated_headers_raises_only_meshsmooth_errors(flips, gz):
    from meshsmooth.io.nifti import load_labels

    raw = bytearray(SMALL)
    for pos, xor in flips:
        raw[pos] ^= xor
    data = gzip.compress(bytes(raw), mtime=0) if gz else bytes(raw)
    try:
        vol = load_labels(data, max_bytes=1 << 24)
    except MeshsmoothError:
        return
    _check_loaded(vol)


@pytest.fixture(scope="module")
def real_raw():
    from tests.conftest import brats_path

    return gzip.decompress(brats_path("brats_2013_pat0002_1").read_bytes())


@settings(deadline=None, max_examples=20, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(flips=st.lists(st.tuples(st.integers(0, 351), st.integers(1, 255)), min_size=1, max_size=4))
def test_loader_on_mutated_real_brats_header(real_raw, flips):
    from meshsmooth.io.nifti import load_labels

    raw = bytearray(real_raw)
    for pos, xor in flips:
        raw[pos] ^= xor
    try:
        vol = load_labels(bytes(raw), max_bytes=1 << 28)
    except MeshsmoothError:
        return
    _check_loaded(vol)


@settings(deadline=None, max_examples=80)
@given(st.binary(max_size=4096), st.sampled_from(["stl", "obj", "ply", None]))
def test_mesh_loader_on_random_bytes_raises_only_meshsmooth_errors(data, fmt):
    from meshsmooth.io.mesh_readers import load_mesh

    for prefix in (b"", b"ply\nformat ascii 1.0\n", b"solid x\n"):
        try:
            load_mesh(prefix + data, fmt=fmt)
        except MeshsmoothError:
            pass


@settings(deadline=None, max_examples=80)
@given(
    n=st.integers(3, 12),
    faces=st.lists(st.tuples(st.integers(0, 13), st.integers(0, 13), st.integers(0, 13)), min_size=1, max_size=30),
    seed=st.integers(0, 2**16),
)
def test_mesh_repair_on_random_triangle_sets(n, faces, seed):
    """Random triangles on a few random vertices: refused, or repaired into an edge-manifold,
    consistently wound mesh whose closed parts face outward; inputs untouched."""
    from meshsmooth.io.mesh_readers import repair_mesh

    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    f = np.asarray(faces, dtype=np.int64)
    v0, f0 = v.copy(), f.copy()
    try:
        rv, rf, rep = repair_mesh(v, f)
    except MeshsmoothError:
        return
    finally:
        assert np.array_equal(v, v0) and np.array_equal(f, f0)
    topo = topology_report(rf, len(rv))
    assert topo["nonmanifold_edges"] == 0 and topo["unused_vertices"] == 0
    assert rep["topology"] == topo
    if topo["closed"] and topo["oriented"]:
        assert signed_volume(rv, rf) >= -1e-12
    # Every output triangle is an input triangle (same positions), nothing invented.
    src = {tuple(sorted(map(tuple, np.round(v[t], 9)))) for t in f if len(set(t)) == 3 and t.max() < n}
    out = {tuple(sorted(map(tuple, np.round(rv[t], 9)))) for t in rf}
    assert out <= src


@settings(deadline=None, max_examples=150)
@given(st.text(max_size=300))
def test_sanitised_names_are_safe_and_idempotent(name):
    import re

    from meshsmooth.core.naming import case_name_from_filename, output_filename, sanitize_name

    s = sanitize_name(name)
    assert re.fullmatch(r"[A-Za-z0-9_-][A-Za-z0-9._-]{0,79}", s), s
    assert sanitize_name(s) == s
    out = output_filename(case_name_from_filename(name), name, "stl")
    assert "/" not in out and "\\" not in out and not out.startswith(".")
    assert re.fullmatch(r"[A-Za-z0-9._-]+", out)
