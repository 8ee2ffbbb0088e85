"""Figure building and display decimation (meshsmooth.viz), against truth."""

import base64
import json

import numpy as np
import pytest
import trimesh

from meshsmooth import viz
from meshsmooth.core.errors import MeshError, ParameterError


@pytest.fixture(scope="module")
def sphere():
    m = trimesh.creation.icosphere(subdivisions=5, radius=10.0)
    return np.asarray(m.vertices), np.asarray(m.faces)


def test_small_mesh_is_drawn_whole(sphere):
    v, f = sphere
    d = viz.decimate_for_display(v, f, max_faces=len(f))
    assert not d.decimated
    assert np.array_equal(d.vertex_index, np.arange(len(v)))
    assert np.array_equal(d.faces, f)


def test_unused_vertices_are_left_out_of_the_display():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5], [0, 0, 1]], float)
    f = np.array([[0, 1, 2], [0, 2, 4], [0, 4, 1], [1, 4, 2]])
    d = viz.decimate_for_display(v, f, max_faces=100)
    assert 3 not in d.vertex_index
    # Display faces index display vertices that are the same points.
    assert np.allclose(viz.display_positions(d, v)[d.faces], v[f])


def test_decimation_maps_display_vertices_onto_the_full_mesh(sphere):
    v, f = sphere
    d = viz.decimate_for_display(v, f, max_faces=2000)
    assert d.decimated and d.n_faces <= 2000 and d.n_full_faces == len(f)
    assert len(np.unique(d.vertex_index)) == d.n_vertices  # one full vertex per display vertex
    assert d.faces.max() == d.n_vertices - 1
    pos = viz.display_positions(d, v)
    assert pos.dtype == np.float32
    # Every display vertex is a full-mesh vertex: on the sphere of radius 10.
    assert np.allclose(np.linalg.norm(pos, axis=1), 10.0, atol=1e-4)
    # The display mesh is a closed surface close to the sphere: its volume within 2 %.
    dm = trimesh.Trimesh(pos.astype(float), d.faces, process=False)
    assert dm.is_watertight
    assert dm.volume == pytest.approx(4 / 3 * np.pi * 1000, rel=0.02)


def test_the_same_index_map_shows_moved_vertices(sphere):
    v, f = sphere
    d = viz.decimate_for_display(v, f, max_faces=2000)
    moved = v * 1.5 + np.array([3.0, -2.0, 1.0])
    assert np.allclose(viz.display_positions(d, moved), (viz.display_positions(d, v) * 1.5 + [3, -2, 1]), atol=1e-4)
    vals = np.arange(len(v), dtype=float)
    assert np.array_equal(viz.display_values(d, vals), d.vertex_index.astype(np.float32))
    with pytest.raises(MeshError, match="built for"):
        viz.display_positions(d, v[:-1])


def test_vertex_face_average_against_a_loop():
    rng = np.random.default_rng(0)
    f = rng.integers(0, 30, size=(80, 3))
    vals = rng.random(80)
    got = viz.vertex_face_average(vals, f, 32)
    for i in range(32):
        around = [vals[k] for k in range(80) if i in f[k]]
        if around:
            # A face with a repeated index counts once per corner, as bincount does.
            w = [list(f[k]).count(i) for k in range(80) if i in f[k]]
            assert got[i] == pytest.approx(np.average(around, weights=w))
        else:
            assert np.isnan(got[i])


def test_vertex_displacement():
    a = np.zeros((3, 3))
    b = np.array([[3.0, 4.0, 0.0], [0, 0, 0], [1, 2, 2]])
    assert np.allclose(viz.vertex_displacement(a, b), [5.0, 0.0, 3.0])


def test_mesh_trace_sends_binary_arrays_with_lighting(sphere):
    v, f = sphere
    tr = viz.build_mesh_trace(
        v, f, name="edema", color="#f2c84b", opacity=0.3, lighting={"ambient": 0.7}, light_position={"x": -100.0}
    )
    fig = viz.build_mesh_figure([[tr]], meta="rev1")
    spec = json.loads(fig.to_json())
    t = spec["data"][0]
    assert t["x"]["dtype"] == "f4" and t["i"]["dtype"] == "i4"
    x = np.frombuffer(base64.b64decode(t["x"]["bdata"]), "<f4")
    assert np.allclose(x, v[:, 0], atol=1e-5)
    assert t["lighting"]["ambient"] == 0.7 and t["lighting"]["diffuse"] == viz.DEFAULT_LIGHTING["diffuse"]
    assert t["lightposition"]["x"] == -100.0
    assert t["opacity"] == 0.3
    assert spec["layout"]["meta"] == "rev1"
    assert spec["layout"]["scene"]["aspectmode"] == "data"


def test_intensity_trace_and_side_by_side_scenes(sphere):
    v, f = sphere
    a = viz.build_mesh_trace(
        v, f, intensity=v[:, 2], colorscale="Viridis", cmin=-10, cmax=10, colorbar_title="z (mm)", showscale=True
    )
    b = viz.build_mesh_trace(v, f, color="#ff0000")
    fig = viz.build_mesh_figure([[a], [b]], titles=["before", "after"], uirevision="case1")
    spec = json.loads(fig.to_json())
    assert [t["scene"] for t in spec["data"]] == ["scene", "scene2"]
    assert spec["layout"]["scene"]["domain"]["x"][1] < spec["layout"]["scene2"]["domain"]["x"][0]
    assert spec["layout"]["uirevision"] == "case1" and spec["layout"]["scene2"]["uirevision"] == "case1"
    assert spec["data"][0]["intensity"]["dtype"] == "f4"
    assert spec["data"][0]["colorbar"]["title"]["text"] == "z (mm)"


def test_invalid_options_are_refused(sphere):
    v, f = sphere
    with pytest.raises(ParameterError, match="max_faces"):
        viz.decimate_for_display(v, f, max_faces=10)
    with pytest.raises(ParameterError, match=r"ambient must lie in \[0.0, 1.0\]"):
        viz.build_mesh_trace(v, f, lighting={"ambient": 2.0})
    with pytest.raises(ParameterError, match="unknown lighting"):
        viz.build_mesh_trace(v, f, lighting={"glow": 1.0})
    with pytest.raises(ParameterError, match="opacity"):
        viz.build_mesh_trace(v, f, opacity=1.5)
    with pytest.raises(MeshError, match="intensity"):
        viz.build_mesh_trace(v, f, intensity=np.zeros(3))
    with pytest.raises(ParameterError, match="1 to 3 panels"):
        viz.build_mesh_figure([])


def test_label_styles():
    assert viz.label_style("edema")[1] < 0.5  # translucent
    assert viz.label_style("necrotic")[1] == 1.0
    assert viz.label_style("label_7", 0) != viz.label_style("label_8", 1)


def test_label_slice_rgb_orientation():
    lab = np.zeros((4, 3, 2), np.uint8)
    lab[3, 0, 1] = 1  # i = 3 (right end), j = 0 (bottom row)
    img = viz.label_slice_rgb(lab, axis=2, colors={1: "#ff0000"})
    assert img.shape == (3, 4, 3)
    assert tuple(img[2, 3]) == (255, 0, 0)  # bottom-right pixel
    assert np.count_nonzero((img == [255, 0, 0]).all(axis=2)) == 1
    with pytest.raises(ParameterError, match="slice index"):
        viz.label_slice_rgb(lab, axis=2, index=5)


def test_histogram_and_convergence_figures():
    fig = viz.build_histogram_figure(
        {"before": np.array([1.0, 1.2, np.nan, 3.0]), "after": np.ones(4)},
        title="t",
        x_title="x",
        bins=10,
        range_=(1.0, 3.0),
    )
    spec = json.loads(fig.to_json())
    assert [t["name"] for t in spec["data"]] == ["before", "after"]
    fig = viz.build_convergence_figure(
        {"taubin": {"iterations": [0, 5], "volume_change_pct": [0, -0.1], "aspect_ratio": [1.5, 1.3]}}
    )
    assert len(fig.data) == 2


_CONCURRENT_DECIMATION = """
import threading, numpy as np, trimesh
from meshsmooth import viz
meshes = [trimesh.creation.icosphere(subdivisions=s, radius=5.0 + s) for s in (5, 6, 5, 6)]
args = [(np.asarray(m.vertices), np.asarray(m.faces)) for m in meshes]
serial = [viz.decimate_for_display(v, f, max_faces=3000) for v, f in args]
for _ in range(3):
    out = [None] * len(args)
    def run(i):
        out[i] = viz.decimate_for_display(*args[i], max_faces=3000)
    threads = [threading.Thread(target=run, args=(i,)) for i in range(len(args))]
    [t.start() for t in threads]
    [t.join() for t in threads]
    for a, b in zip(serial, out):
        assert np.array_equal(a.faces, b.faces) and np.array_equal(a.vertex_index, b.vertex_index)
print("ok")
"""


def test_decimation_from_several_threads_at_once():
    """The app's sessions are threads of one server: decimations may run at the same time.
    fast_simplification's C++ core keeps global state and aborted the process (heap
    corruption) on the first concurrent call before the lock; run in a child process so
    that a crash fails this test instead of ending the run."""
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-c", _CONCURRENT_DECIMATION], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0 and res.stdout.strip() == "ok", (res.returncode, res.stderr[-2000:])


def _display_normal_error(full_v, full_f, d):
    """Area-weighted mean angle (degrees) between each display face's normal and the
    full mesh's vertex normals at its three corners (all full-mesh vertices)."""
    fn = np.cross(full_v[full_f[:, 1]] - full_v[full_f[:, 0]], full_v[full_f[:, 2]] - full_v[full_f[:, 0]])
    vn = np.zeros_like(full_v)
    for k in range(3):
        np.add.at(vn, full_f[:, k], fn)
    vn /= np.linalg.norm(vn, axis=1, keepdims=True)
    p, f = viz.display_positions(d, full_v), d.faces
    dn = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])
    area = np.linalg.norm(dn, axis=1)
    dn /= area[:, None]
    cos = np.einsum("fj,fkj->fk", dn, vn[d.vertex_index[f]])
    return float(np.average(np.degrees(np.arccos(np.clip(cos, -1, 1))).mean(axis=1), weights=area))


def test_decimation_guided_by_the_smooth_shape_shows_smoothed_positions_better():
    """A staircase (marching cubes of a voxel ellipsoid) drawn at its smoothed positions:
    collapses chosen on a lightly smoothed copy give display faces whose normals follow the
    smoothed surface more closely than collapses chosen on the staircase."""
    from skimage.measure import marching_cubes

    from meshsmooth.smoothing.methods import smooth_taubin

    r, n = 20, 46
    z, y, x = np.mgrid[:n, :n, :n] - n / 2 + 0.5
    ball = (x**2 + 1.3 * y**2 + 0.8 * z**2 <= r * r).astype(float)
    v, f, _, _ = marching_cubes(ball, 0.5)
    f = f[:, ::-1].astype(np.int64)
    smoothed = smooth_taubin(v, f, iterations=15)
    staircase = viz.decimate_for_display(v, f, max_faces=len(f) // 4, guide_iterations=0)
    guided = viz.decimate_for_display(v, f, max_faces=len(f) // 4)
    assert guided.decimated and guided.n_faces <= len(f) // 4
    e0, e1 = _display_normal_error(smoothed, f, staircase), _display_normal_error(smoothed, f, guided)
    assert e1 < 0.8 * e0, (e0, e1)  # measured 12.6 -> 8.3 degrees
    with pytest.raises(ParameterError, match="guide_iterations"):
        viz.decimate_for_display(v, f, max_faces=100, guide_iterations=-1)


def test_display_decimation_never_joins_separate_components():
    """BraTS pat0001 with 3 % of its tumour voxels set to random labels (a noisy
    segmentation: 1,171 components in the edema mesh), decimated for display: a speck
    the simplifier deletes whole keeps a survivor that mapped onto another display
    vertex's index, and taking it drew 20-50 mm triangles across the holes (250 edges
    over 8 mm). Every display edge must join two vertices of one full-mesh component."""
    from conftest import brats_path
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from meshsmooth.core.volume import LabelVolume, crop_to_labels
    from meshsmooth.io.nifti import load_labels
    from meshsmooth.pipeline import run_pipeline

    crop = crop_to_labels(load_labels(brats_path("brats_2013_pat0001_1")), margin=2)
    rng = np.random.default_rng(1)
    lab = crop.labels.astype(np.int16).copy()
    fg = np.flatnonzero(lab.ravel() > 0)
    pick = rng.choice(fg, int(0.03 * len(fg)), replace=False)
    lab.ravel()[pick] = rng.integers(0, 5, len(pick))
    r = run_pipeline(LabelVolume(lab, crop.affine, name="noisy"), selection=["edema"], multilabel=True)
    m = r.items["edema"].smoothed
    d = viz.decimate_for_display(m.vertices, m.faces, max_faces=20_000)
    assert d.decimated
    n, f = m.n_vertices, m.faces
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]]])
    n_comp, comp = connected_components(coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)))
    assert n_comp > 500
    de = np.concatenate([d.faces[:, [0, 1]], d.faces[:, [1, 2]], d.faces[:, [2, 0]]])
    vi = d.vertex_index
    assert np.all(comp[vi[de[:, 0]]] == comp[vi[de[:, 1]]])


@pytest.mark.parametrize(
    "axcodes", [("L", "P", "S"), ("R", "A", "S"), ("L", "A", "I"), ("A", "S", "R"), ("S", "R", "P"), ("P", "I", "L")]
)
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_label_slice_is_shown_as_radiologists_view_it(axcodes, axis):
    """With the volume's orientation, a voxel at the far end of each in-plane axis (the side
    that axis points to) lands at the image edge slice_edges names for that direction, and
    axial slices get the patient's right on the left, anterior on top."""
    from meshsmooth.viz import label_slice_rgb, slice_edges

    shape = (9, 11, 13)
    lab = np.zeros(shape, np.uint8)
    a, b = (k for k in range(3) if k != axis)
    mid = [s // 2 for s in shape]
    for value, k in ((1, a), (2, b)):
        idx = list(mid)
        idx[k] = shape[k] - 1  # the end axis k increases towards: direction axcodes[k]
        lab[tuple(idx)] = value
    cols = {1: "#ff0000", 2: "#00ff00"}
    img = label_slice_rgb(lab, axis=axis, index=mid[axis], colors=cols, axcodes=axcodes)
    edges = slice_edges(axcodes, axis)
    h, w = img.shape[:2]
    for value, k, rgb in ((1, a, [255, 0, 0]), (2, b, [0, 255, 0])):
        row, col = np.argwhere((img == rgb).all(-1))[0]
        where = {"left": col == 0, "right": col == w - 1, "top": row == 0, "bottom": row == h - 1}
        side = next(e for e, d in edges.items() if d == axcodes[k])
        assert where[side], (axcodes, axis, value, side, row, col, img.shape)
    if {axcodes[a], axcodes[b]} <= {"R", "L", "A", "P"}:  # an axial slice
        assert (edges["left"], edges["top"]) == ("R", "A")
    # The voxel axes named as horizontal and vertical are the ones laid out so.
    for _value, k, rgb in ((1, a, [255, 0, 0]), (2, b, [0, 255, 0])):
        row, col = np.argwhere((img == rgb).all(-1))[0]
        assert (col in (0, w - 1)) == (k == edges["horizontal"]), (axcodes, axis, k)
        assert (row in (0, h - 1)) == (k == edges["vertical"]), (axcodes, axis, k)
