"""Fragmented stress maps (``benchmarks/stress_maps.py``) and the conforming surface's guarantees on them.

The generator: same seed, same map; components grow with the fragmentation level; islands of
1-50 voxels and 1-voxel-thick layers between labels are there; the equal-faces and size-sweep
variants reach their face counts; the real maps of ``../shared/data/more`` are listed with their
labels (tests skip, saying why, where the shared data is absent).

The multi-label pipeline on every kind of map (small settings): every label and every component
of its surface at its voxel volume, every label mesh watertight and consistently oriented, no two
faces of the conforming surface crossing, and shared interfaces identical in both labels' meshes.
Truth: voxel counts and the unsmoothed voxel-boundary meshes of the same run.
"""

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from test_multilabel import signed_volume

from meshsmooth.core.mesh import topology_report
from meshsmooth.metrics.quality import count_self_intersections
from meshsmooth.multilabel.pipeline import multilabel_pipeline

BENCH = Path(__file__).resolve().parents[2] / "benchmarks"
sys.path.insert(0, str(BENCH))

import stress_maps  # noqa: E402

SMALL = 0.3  # linear size of the test maps' bases (about 14K-22K faces; the benchmark's are 1.0)
BRATS = "brats_2013_pat0001_1"


def _brats_source(case=BRATS):
    path = stress_maps.BRATS_DIR / case / "OTMultiClass.nii.gz"
    if not path.exists():
        pytest.skip(f"real BraTS data not found at {path} (the shared data folder is absent)")
    return f"brats:{case}"


def _real_map(name):
    try:
        maps = {m.name: m for m in stress_maps.real_maps()}
    except stress_maps.DataUnavailable as exc:
        pytest.skip(str(exc))
    if name not in maps:
        pytest.skip(f"{name}.nii.gz not found in {stress_maps.MORE_DIR}")
    return maps[name]


# --------------------------------------------------------------------------- the generator


def test_same_seed_same_map_and_another_seed_another():
    a = stress_maps.stress_map(2, scale=SMALL, seed=3)
    b = stress_maps.stress_map(2, scale=SMALL, seed=3)
    c = stress_maps.stress_map(2, scale=SMALL, seed=4)
    assert np.array_equal(a.labels, b.labels) and np.array_equal(a.affine, b.affine)
    assert a.labels.shape == c.labels.shape and not np.array_equal(a.labels, c.labels)
    assert a.labels.dtype == np.uint8 and a.label_values == [1, 2, 3, 4]


def test_components_grow_with_the_level_and_reach_the_target():
    scale = 0.4
    counts = {level: stress_maps.stress_map(level, scale=scale).components() for level in stress_maps.LEVELS}
    for level, c in counts.items():
        target = stress_maps.components_per_label(level, scale)
        assert all(c[v] >= target for v in stress_maps.LABELS), (level, target, c)
    for v in stress_maps.LABELS:
        assert counts[1][v] < counts[2][v] < counts[4][v], (v, counts)
    assert sum(counts[4].values()) >= 3 * sum(counts[1].values())
    assert stress_maps.components_per_label(4) * 4 == pytest.approx(1700, rel=0.02)


def test_islands_of_1_to_50_voxels_and_1_voxel_layers_between_labels():
    m = stress_maps.stress_map(2, scale=0.4, seed=1)
    sizes = []
    for v in stress_maps.LABELS:
        lab, n = ndimage.label(m.labels == v)
        sizes.append(np.bincount(lab.ravel())[1:])
    sizes = np.concatenate(sizes)
    assert (sizes == 1).sum() >= 10 and ((sizes > 1) & (sizes <= 50)).sum() >= 100
    # A thin layer: a tumour voxel whose two neighbours along an axis are both of other tumour labels.
    lab = m.labels.astype(np.int16)
    thin = 0
    for axis in range(3):
        prev, mid, nxt = (np.take(lab, range(k, lab.shape[axis] - 2 + k), axis=axis) for k in range(3))
        thin += int(((mid > 0) & (prev > 0) & (nxt > 0) & (prev != mid) & (nxt != mid)).sum())
    assert thin >= 100


def test_shells_interleaving_and_islands_scale_with_the_level():
    a = stress_maps.stress_map(1, scale=0.5).meta
    b = stress_maps.stress_map(4, scale=0.5).meta
    assert b["shells"] > a["shells"] and b["interleaved"] > a["interleaved"] and b["islands"] > a["islands"]


@pytest.mark.slow
def test_the_largest_setting_has_about_1700_components_and_275k_faces():
    m = stress_maps.stress_map(4)
    assert sum(m.components().values()) == pytest.approx(1700, rel=0.05)
    assert 2 * stress_maps.boundary_quads(m.labels) <= m.n_faces() == pytest.approx(275_000, rel=0.05)


def test_equal_faces_maps_have_about_the_same_faces_and_more_components():
    maps = stress_maps.equal_faces_maps(20_000, levels=(1, 4))
    faces = [m.meta["faces"] for m in maps]
    assert all(abs(f - 20_000) <= 0.05 * 20_000 for f in faces), faces
    assert faces == [m.n_faces() for m in maps]
    totals = [sum(m.components().values()) for m in maps]
    assert totals[1] > 1.5 * totals[0], totals
    assert maps[0].scale > maps[1].scale


def test_size_sweep_reaches_each_face_count_at_one_level():
    maps = stress_maps.size_sweep((10_000, 30_000), level=2)
    assert [m.level for m in maps] == [2, 2]
    for m, want in zip(maps, (10_000, 30_000)):
        assert abs(m.meta["faces"] - want) <= 0.05 * want, (m.name, m.meta["faces"])


def test_a_map_derived_from_a_brats_case():
    source = _brats_source()
    m = stress_maps.stress_map(2, source, scale=0.5, seed=2)
    assert set(m.label_values) <= set(stress_maps.LABELS)
    target = stress_maps.components_per_label(2, 0.5)
    assert all(n >= target for n in m.components().values())
    assert np.array_equal(np.abs(np.diag(m.affine)), [1, 1, 1, 1])  # 1 mm voxels, as the case


def test_absent_data_is_reported_with_where_it_was_looked_for(tmp_path):
    with pytest.raises(stress_maps.DataUnavailable, match=str(tmp_path / "README.md")):
        stress_maps.real_maps(tmp_path)
    with pytest.raises(stress_maps.DataUnavailable, match="not found at"):
        stress_maps.brats_base(BRATS, data_dir=tmp_path)
    assert stress_maps.available_brats_cases(tmp_path) == []
    with pytest.raises(ValueError, match="unknown source 'nowhere'"):
        stress_maps.stress_map(1, "nowhere")


def test_real_maps_are_listed_with_their_labels():
    try:
        maps = stress_maps.real_maps()
    except stress_maps.DataUnavailable as exc:
        pytest.skip(str(exc))
    names = {m.name for m in maps}
    assert {"totalsegmentator_example_seg", "brats_tcga-du-7294_hnfnetv1-20"} <= names
    tcga = _real_map("brats_tcga-du-7294_hnfnetv1-20")
    assert tcga.labels == "1, 2, 4" and "Apache-2.0" in tcga.licence
    assert tcga.load().label_values == [1, 2, 4]
    total = _real_map("totalsegmentator_example_seg").load()
    assert total.labels.shape == (122, 101, 30) and len(total.label_values) == 41


# --------------------------------------------------------------------------- the guarantees


def _face_components(faces, n_vertices):
    """Component of each face: faces linked through shared vertices (as the surface defines them)."""
    if not len(faces):
        return np.zeros(0, np.int64), 0
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    adj = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n_vertices, n_vertices))
    n, vc = connected_components(adj, directed=False)
    return vc[faces[:, 0]], n


def _component_volumes(vertices, faces, comp, n):
    """Signed volume (mm^3) of each component, about its own first vertex (no cancellation)."""
    ref = np.zeros((n, 3))
    ref[comp[::-1]] = vertices[faces[::-1, 0]]
    p = vertices[faces] - ref[comp][:, None, :]
    six = np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2]))
    return np.bincount(comp, weights=six, minlength=n) / 6.0


def check_conforming_pairs(pairs, volume):
    """The guarantees on ``{name: (original, smoothed)}`` of the multi-label pipeline.

    Every name's smoothed mesh is watertight, consistently oriented and encloses its voxels
    (rel 1e-8); every component of every single label's surface keeps the volume it has on the
    voxel-boundary surface, which is its voxels' (rel 1e-8); faces shared by two labels have the
    same vertices at bit-identical positions, wound opposite; the whole conforming surface (every
    label's faces, once) has no crossing face pair. Returns the number of components checked.
    """
    lab = np.asarray(volume.labels)
    vv = volume.voxel_volume
    present = {int(v) for v in np.unique(lab) if v}
    single = {}
    for name, (orig, sm) in pairs.items():
        rep = topology_report(sm.faces, len(sm.vertices))
        assert rep["watertight"] and rep["oriented"], (name, rep)
        truth = float(np.isin(lab, sm.meta["labels"]).sum()) * vv
        assert signed_volume(sm.vertices, sm.faces) == pytest.approx(truth, rel=1e-8), name
        assert signed_volume(orig.vertices, orig.faces) == pytest.approx(truth, rel=1e-9), name
        if len(sm.meta["labels"]) == 1:
            single[int(sm.meta["labels"][0])] = (orig, sm)
    assert set(single) == present, (sorted(single), sorted(present))
    n_components = 0
    positions, face_rows = {}, {}
    for value, (orig, sm) in single.items():
        gv0, gv1 = orig.meta["multilabel_vertex_index"], sm.meta["multilabel_vertex_index"]
        assert np.array_equal(gv0, gv1), value  # flips within interfaces keep each label's vertices
        comp0, n = _face_components(orig.faces, len(orig.vertices))
        vert_comp = np.full(len(orig.vertices), -1)
        vert_comp[orig.faces.ravel()] = np.repeat(comp0, 3)
        comp1 = vert_comp[sm.faces[:, 0]]
        assert (comp1 >= 0).all(), value
        before = _component_volumes(orig.vertices, orig.faces, comp0, n)
        after = _component_volumes(sm.vertices, sm.faces, comp1, n)
        # The voxel-boundary components enclose whole voxels: their volumes are voxel counts.
        assert np.allclose(before / vv, np.round(before / vv), atol=1e-6), value
        assert np.round(before / vv).sum() == (lab == value).sum(), value
        assert np.allclose(after, before, rtol=1e-8, atol=1e-9), (value, np.abs(after - before).max())
        n_components += n
        for gv, gf in zip(gv1, sm.vertices):
            positions.setdefault(int(gv), []).append(gf)
        face_rows[value] = dict(zip(sm.meta["multilabel_face_index"].tolist(), gv1[sm.faces]))
    # Shared interfaces: one vertex, one position, in every label mesh that has it.
    for gv, ps in positions.items():
        assert all(np.array_equal(ps[0], p) for p in ps[1:]), gv
    values = sorted(face_rows)
    shared_faces = 0
    for i, a in enumerate(values):
        for b in values[i + 1 :]:
            for fi in face_rows[a].keys() & face_rows[b].keys():
                fa, fb = face_rows[a][fi], face_rows[b][fi]
                assert any(np.array_equal(fa, np.roll(fb[::-1], k)) for k in range(3)), (a, b, fi)
                shared_faces += 1
    if len(values) > 1:
        assert shared_faces > 0
    # The whole conforming surface: every face once, at the shared positions.
    gidx = np.array(sorted(positions))
    pos = np.array([positions[g][0] for g in gidx])
    rows = {}
    for value in values:
        for fi, tri in face_rows[value].items():
            rows.setdefault(fi, tri)
    faces = np.searchsorted(gidx, np.array(list(rows.values())))
    assert count_self_intersections(pos, faces)["pairs"] == 0
    return n_components


def _guarantees(m, pipeline="multilabel"):
    vol = m.volume()
    if pipeline == "run_pipeline":
        from meshsmooth import run_pipeline

        res = run_pipeline(vol, multilabel=True)
        pairs = {name: (it.original, it.smoothed) for name, it in res.items.items()}
    else:
        pairs, _ = multilabel_pipeline(vol, None)
    n = check_conforming_pairs(pairs, vol)
    assert n >= sum(m.components().values()) // 2
    return pairs


@pytest.mark.parametrize("level", stress_maps.LEVELS)
def test_synthetic_stress_maps_keep_every_guarantee(level):
    _guarantees(stress_maps.stress_map(level, scale=SMALL, seed=level))


def test_run_pipeline_on_a_stress_map_keeps_every_guarantee():
    _guarantees(stress_maps.stress_map(4, scale=SMALL, seed=7), pipeline="run_pipeline")


def test_equal_faces_stress_map_keeps_every_guarantee():
    (m,) = stress_maps.equal_faces_maps(20_000, levels=(1,), seed=5)
    _guarantees(m)


@pytest.mark.parametrize("case", stress_maps.BRATS_CASES)
def test_brats_derived_stress_maps_keep_every_guarantee(case):
    _guarantees(stress_maps.stress_map(4, _brats_source(case), scale=SMALL, seed=1))


@pytest.mark.slow
def test_a_brats_derived_stress_map_at_full_size_keeps_every_guarantee():
    _guarantees(stress_maps.stress_map(4, _brats_source("brats_2013_pat0002_1")))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["totalsegmentator_example_seg", "brats_tcga-du-7294_hnfnetv1-20"])
def test_real_maps_keep_every_guarantee(name):
    m = _real_map(name).load()
    pairs, _ = multilabel_pipeline(m.volume(), None)
    check_conforming_pairs(pairs, m.volume())
