"""The fast paths of loading, masking, surface clean-up and label statistics against plain references.

Each fast path must give exactly what the straightforward code (written here)
gives: ``np.isin`` masks, a dictionary-based duplicate-face filter, a
union-find fan split, ``topology_report``, full-volume component counts,
rounding of float labels, and zlib's inflate.
"""

import gzip
import zlib

import numpy as np
import pytest
from scipy import ndimage
from skimage.measure import marching_cubes

from meshsmooth.core.compiled import numba_available
from meshsmooth.core.errors import LabelMapError
from meshsmooth.core.labels import label_table
from meshsmooth.core.mesh import _topology_report_rows, topology_report
from meshsmooth.core.volume import LabelVolume, crop_to_labels, select_labels
from meshsmooth.io import nifti as nifti
from meshsmooth.io.nifti import load_labels
from meshsmooth.surface.extract import mask_surface_ijk, remove_cancelling_faces, split_nonmanifold
from tests.helpers_nifti import nifti_bytes

RNG = np.random.default_rng(20231213)
BACKENDS = ("numba", "numpy") if numba_available() else ("numpy",)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.int16, np.int32, np.int64])
def test_select_labels_equals_isin(dtype):
    lab = RNG.integers(0, 9, (13, 14, 15)).astype(dtype)
    for values in ([1], [1, 2], (3, 4, 5, 6), {2, 7}, np.array([8, 1, 0, 2, 5, 6]), 4, [], [300], [0]):
        ref = np.isin(lab, list(np.atleast_1d(list(values) if isinstance(values, set) else values)))
        got = select_labels(lab, values)
        assert got.dtype == bool and np.array_equal(got, ref), values


def test_crop_bounds_equal_argwhere_bounds():
    for _ in range(20):
        lab = np.zeros((20, 21, 22), np.uint8)
        pts = RNG.integers(0, 20, (RNG.integers(1, 6), 3))
        lab[pts[:, 0], pts[:, 1], pts[:, 2]] = RNG.integers(1, 4, len(pts))
        vol = LabelVolume(lab, np.eye(4))
        for values in (None, [1], [1, 2, 3]):
            mask = lab != 0 if values is None else np.isin(lab, values)
            if not mask.any():
                continue
            nz = np.argwhere(mask)
            out = crop_to_labels(vol, values, margin=1)
            assert out.meta["crop_offset"] == tuple(int(x) for x in nz.min(0) - 1)
            assert out.shape == tuple(int(x) for x in nz.max(0) - nz.min(0) + 3)


def _reference_remove_cancelling(faces):
    """Group faces by vertex set; keep singles, and one face of the majority winding of each group."""
    faces = [tuple(int(x) for x in f) for f in faces if len(set(f)) == 3]
    groups = {}
    for i, f in enumerate(faces):
        groups.setdefault(tuple(sorted(f)), []).append(i)

    def even(f):
        a, b, c = f
        return (a < b) + (b < c) + (c < a) == 2

    keep = []
    for idx in groups.values():
        if len(idx) == 1:
            keep.append(idx[0])
            continue
        net = sum(1 if even(faces[i]) else -1 for i in idx)
        if net != 0:
            keep.append(next(i for i in idx if even(faces[i]) == (net > 0)))
    return np.array([faces[i] for i in sorted(keep)], dtype=np.int64).reshape(-1, 3)


def test_remove_cancelling_faces_equals_reference():
    for _ in range(150):
        n = int(RNG.integers(3, 25))
        f = RNG.integers(0, n, (int(RNG.integers(1, 50)), 3))
        dup = f[RNG.integers(0, len(f), int(RNG.integers(0, 15)))]
        dup = np.where((RNG.random(len(dup)) < 0.5)[:, None], dup[:, ::-1], dup[:, [1, 2, 0]])
        f = np.concatenate([f, dup])
        RNG.shuffle(f)
        ref = _reference_remove_cancelling(f)
        for backend in BACKENDS:
            assert np.array_equal(remove_cancelling_faces(f, backend=backend), ref), backend


def _reference_split(vertices, faces):
    """Union-find over face corners joined across edges with exactly two opposite half-edges."""
    m = len(faces)
    parent = list(range(3 * m))

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    half = {}
    for f in range(m):
        for k in range(3):
            a, b = int(faces[f, k]), int(faces[f, (k + 1) % 3])
            half.setdefault((min(a, b), max(a, b)), []).append((3 * f + k, 3 * f + (k + 1) % 3, a, b))
    for hs in half.values():
        if len(hs) == 2 and hs[0][2] == hs[1][3] and hs[0][3] == hs[1][2]:
            (c0, c1, _, _), (d0, d1, _, _) = hs
            for x, y in ((c0, d1), (c1, d0)):
                rx, ry = find(x), find(y)
                if rx != ry:
                    parent[max(rx, ry)] = min(rx, ry)
    roots = [find(c) for c in range(3 * m)]
    # Components numbered by their smallest corner, as scipy's connected_components numbers them.
    number = {r: i for i, r in enumerate(sorted(set(roots)))}
    comp = np.array([number[r] for r in roots], dtype=np.int64)
    source = np.zeros(comp.max() + 1, np.int64)
    source[comp] = faces.ravel()
    return vertices[source], comp.reshape(m, 3), source


def _two_cubes_sharing_an_edge():
    mask = np.zeros((6, 6, 5), bool)
    mask[1:3, 1:3, 1:4] = True
    mask[3:5, 3:5, 1:4] = True  # touches the first block along one edge only
    return mask


def test_split_nonmanifold_equals_union_find_reference():
    mask = _two_cubes_sharing_an_edge()
    v, f, _, _ = marching_cubes(mask.astype(np.float32), 0.5, gradient_direction="ascent")
    f = remove_cancelling_faces(f)
    ref = _reference_split(v.astype(np.float64), f)
    for backend in BACKENDS:
        got = split_nonmanifold(v.astype(np.float64), f, backend=backend)
        for a, b in zip(got, ref):
            assert np.array_equal(a, b), backend
        assert topology_report(got[1], len(got[0]))["watertight"]
    # Face soups: edges with 1, 3, 4... faces, same-direction pairs, pinched vertices.
    n_nonmanifold = 0
    for _ in range(30):
        faces = RNG.integers(0, 12, (int(RNG.integers(1, 40)), 3))
        faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
        if len(faces) == 0:
            continue
        verts = RNG.random((12, 3))
        n_nonmanifold += topology_report(faces)["nonmanifold_edges"]
        ref = _reference_split(verts, faces)
        for backend in BACKENDS:
            for a, b in zip(split_nonmanifold(verts, faces, backend=backend), ref):
                assert np.array_equal(a, b), backend
    assert n_nonmanifold > 0
    # A face with a repeated vertex takes the scipy path on every backend.
    faces = np.array([[0, 1, 2], [0, 2, 1], [1, 1, 3]])
    verts = RNG.random((4, 3))
    for backend in BACKENDS:
        for a, b in zip(
            split_nonmanifold(verts, faces, backend=backend), split_nonmanifold(verts, faces, backend="numpy")
        ):
            assert np.array_equal(a, b)


def test_split_nonmanifold_backends_agree_on_real_labels(brats_case):
    _, path = brats_case
    vol = load_labels(path)
    for values in ([1], [2], [3], [4], [1, 2, 3, 4]):
        mask = select_labels(crop_to_labels(vol, values, margin=1).labels, values)
        v, f, _, _ = marching_cubes(mask.astype(np.float32), 0.5, gradient_direction="ascent")
        f = remove_cancelling_faces(f)
        out = [split_nonmanifold(v.astype(np.float64), f, backend=b) for b in BACKENDS]
        for a, b in zip(*out):
            assert np.array_equal(a, b), values


def test_packed_topology_report_equals_the_row_wise_one():
    v, f = mask_surface_ijk(np.pad(_two_cubes_sharing_an_edge(), 1))
    cases = [(f, len(v)), (f[:-3], len(v)), (f, len(v) + 5), (np.concatenate([f, f[:4]]), len(v))]
    for _ in range(40):
        faces = RNG.integers(0, 15, (int(RNG.integers(1, 40)), 3))
        cases.append((faces, 18))
    for _ in range(60):  # soups without repeated vertices: the compiled path
        faces = RNG.integers(0, 12, (int(RNG.integers(1, 50)), 3))
        faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
        if len(faces):
            cases.append((np.concatenate([faces, faces[:3, ::-1], faces[:2]]), 14))
    for faces, nv in cases:
        ref = _topology_report_rows(np.asarray(faces, np.int64), nv)
        for backend in BACKENDS:
            assert topology_report(faces, nv, backend=backend) == ref, backend


def test_label_table_components_equal_full_volume_count():
    lab = ((RNG.random((24, 25, 26)) < 0.08) * RNG.integers(1, 5, (24, 25, 26))).astype(np.uint8)
    vol = LabelVolume(lab, np.diag([2.0, 1.0, 0.5, 1.0]))
    for conn in (1, 2, 3):
        structure = ndimage.generate_binary_structure(3, conn)
        for row in label_table(vol, connectivity=conn):
            mask = np.isin(lab, row["labels"])
            assert row["components"] == ndimage.label(mask, structure=structure)[1], row["name"]
            assert row["voxels"] == int(mask.sum())
            assert row["volume_mm3"] == pytest.approx(mask.sum() * 1.0)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_float_labels_fast_path_equals_rounding(dtype, monkeypatch):
    lab = RNG.integers(0, 256, (7, 8, 9)).astype(np.uint8)
    lab[0, 0, 0] = 0
    vol = nifti.load_labels(nifti_bytes(lab, dtype=dtype))
    assert vol.labels.dtype == np.uint8 and np.array_equal(vol.labels, lab)
    # Not exact (0.99999997) or out of uint8 range: the general path, same rounding as np.rint.
    soft = lab.astype(dtype) * dtype(0.99999997)
    assert np.array_equal(nifti.load_labels(nifti_bytes(soft, dtype=dtype)).labels, lab)
    big = lab.astype(dtype) + dtype(200)
    out = nifti.load_labels(nifti_bytes(big, dtype=dtype)).labels
    assert out.dtype == np.uint16 and np.array_equal(out, np.rint(big).astype(np.uint16))
    assert nifti._exact_small_labels(np.array([0.0, 1.0, np.nan], dtype)) is None
    for bad in ([1.0, np.inf], [1.0, -np.inf], [1.0, 256.0], [-1.0, 2.0], [2.5, 1.0], [1e10]):
        assert nifti._exact_small_labels(np.array(bad, dtype)) is None, bad
    got = nifti._exact_small_labels(np.array([-0.0, 255.0], dtype))
    assert got.dtype == np.uint8 and got.tolist() == [0, 255]
    # Any memory layout; slabs smaller than the array.
    big_f = np.asfortranarray(RNG.integers(0, 5, (70, 80, 300)).astype(dtype))
    for arr in (big_f, np.ascontiguousarray(big_f), big_f[:, ::3], big_f[::2, :, 1:]):
        out = nifti._exact_small_labels(arr)
        assert out.dtype == np.uint8 and np.array_equal(out, arr)
    wrong = big_f.copy()
    wrong[-1, -1, -1] = 0.5
    assert nifti._exact_small_labels(wrong) is None
    # Without numba, the NumPy slabs decide the same on every layout.
    monkeypatch.setenv("MESHSMOOTH_NO_NUMBA", "1")
    for arr in (big_f, np.ascontiguousarray(big_f), big_f[:, ::3]):
        assert np.array_equal(nifti._exact_small_labels(arr), arr)
    assert nifti._exact_small_labels(wrong) is None
    assert nifti._exact_small_labels(np.array([0.0, 1.0, np.nan], dtype)) is None
    monkeypatch.delenv("MESHSMOOTH_NO_NUMBA")
    with pytest.raises(LabelMapError, match="NaN"):
        bad = lab.astype(dtype)
        bad[1, 1, 1] = np.nan
        nifti.load_labels(nifti_bytes(bad, dtype=dtype))


def test_capped_inflate_equals_zlib_on_every_member():
    raw = RNG.integers(0, 4, 300_000, dtype=np.uint8).tobytes()
    one = gzip.compress(raw, compresslevel=1)
    multi = gzip.compress(raw[:1000], compresslevel=1) + gzip.compress(raw[1000:], compresslevel=1) + b"\0" * 8
    assert nifti._gunzip_capped(multi, len(raw), "x") == raw
    assert nifti._gunzip_capped(one, len(raw), "x") == zlib.decompress(one, 31) == raw
    from meshsmooth.core.errors import ResourceLimitError

    with pytest.raises(ResourceLimitError, match="decompresses to more than"):
        nifti._gunzip_capped(one, len(raw) - 1, "x")


def test_self_intersections_backends_agree_on_smoothed_brats(brats_case):
    """The compiled crossing search (an x-sweep per grid cell) finds exactly the pairs
    of the NumPy search on a real smoothed multi-label surface, clean and jittered
    (thousands of crossings)."""
    from meshsmooth.metrics.quality import find_self_intersections
    from meshsmooth.multilabel.smooth import smooth_multilabel
    from meshsmooth.multilabel.surface import extract_multilabel_surface

    if not numba_available():
        pytest.skip("numba is not installed")
    _, path = brats_case
    sm = smooth_multilabel(extract_multilabel_surface(load_labels(path)))
    rng = np.random.default_rng(5)
    counts = []
    for v in (sm.vertices, sm.vertices + rng.normal(scale=0.25, size=sm.vertices.shape)):
        a = find_self_intersections(v, sm.faces, backend="numba")
        b = find_self_intersections(v, sm.faces, backend="numpy")
        assert np.array_equal(a, b)
        counts.append(len(a))
        _check_boxes_and_grid(v, sm.faces)
    assert counts[0] == 0 and counts[1] > 1000


def _check_boxes_and_grid(v, f):
    """The crossing search's compiled boxes, box grid and both builds of its cell
    kernel against ``_face_boxes``, ``build_triangle_grid`` and each other."""
    from meshsmooth.metrics import kernels as mk
    from meshsmooth.metrics.distance_kernels import build_triangle_grid
    from meshsmooth.metrics.quality import _face_boxes

    v, f = np.ascontiguousarray(v, np.float64), np.ascontiguousarray(f, np.int64)
    bmin, bmax = mk.face_boxes(v, f)
    rmin, rmax = _face_boxes(v, f)
    assert np.array_equal(bmin, rmin) and np.array_equal(bmax, rmax)
    origin = bmin.min(axis=0)
    h = 2.0 * float(np.median((bmax - bmin).max(axis=1)))
    dims = np.floor((bmax.max(axis=0) - origin) / h).astype(np.int64) + 1
    got = mk.box_grid(bmin, bmax, origin, h, dims)
    ref = build_triangle_grid(np.ascontiguousarray(v[f]), origin, h, dims)
    assert all(np.array_equal(a, b) for a, b in zip(got, ref))
    indptr, items, lo = got
    it_s, it_p = items.copy(), items.copy()
    serial = mk.self_intersection_count_serial(v, f, bmin, bmax, lo, indptr, it_s, dims)
    parallel = mk.self_intersection_count_parallel(v, f, bmin, bmax, lo, indptr, it_p, dims)
    assert np.array_equal(serial[0], parallel[0]) and np.array_equal(it_s, it_p)
    # Per-entry data is written for cells of two or more faces (the only ones searched).
    sizes = np.diff(indptr)
    used = np.repeat(sizes >= 2, sizes)
    assert all(np.array_equal(a[used], b[used]) for a, b in zip(serial[1:], parallel[1:]))
    assert np.array_equal(serial[3][used], f[it_s[used]])


def test_crossing_search_kernels_on_synthetic_meshes():
    """Boxes, grid and both kernel builds on a jittered sphere and a folded sheet."""
    import trimesh

    if not numba_available():
        pytest.skip("numba is not installed")
    s = trimesh.creation.icosphere(subdivisions=4)
    rng = np.random.default_rng(9)
    for v in (s.vertices, s.vertices + rng.normal(scale=0.05, size=s.vertices.shape)):
        _check_boxes_and_grid(v, s.faces)
