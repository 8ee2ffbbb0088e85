"""The Streamlit app, page by page, without a browser (``streamlit.testing.v1.AppTest``).

Each page runs on the built-in sample (or an injected upload) without an
exception; widgets exist with their defaults; the numbers shown agree with
independent counts; a parameter change changes the reported metrics; bad
uploads give an error message, never a traceback. Rendering, the camera and
download contents are covered by ``test_browser.py``.
"""

from __future__ import annotations

import io
import json
import os
import sys
import zipfile

import nibabel as nib
import numpy as np
import pytest
from conftest import BRATS_VOXELS, ROOT, brats_path
from streamlit.testing.v1 import AppTest

sys.path.insert(0, str(ROOT))  # the app's modules (app_state, app_services) live at the root

import app_state as S  # noqa: E402

APP = str(ROOT / "app.py")
TIMEOUT = 240


def _sample_counts() -> dict:
    from meshsmooth.sample import SAMPLE_PATH

    arr = np.asarray(nib.load(str(SAMPLE_PATH)).dataobj)
    values, counts = np.unique(np.rint(arr).astype(int), return_counts=True)
    return {int(v): int(c) for v, c in zip(values, counts) if v != 0}


def _new_app(**state) -> AppTest:
    at = AppTest.from_file(APP, default_timeout=TIMEOUT)
    for k, v in state.items():
        at.session_state[k] = v
    return at


def _run(at: AppTest, page: str | None = None) -> AppTest:
    if page is not None:
        at.switch_page(page)
    at.run()
    assert not at.exception, [e.value for e in at.exception]
    return at


def _table(at: AppTest, index: int = 0) -> dict:
    df = at.dataframe[index].value
    return {c: list(df[c]) for c in df.columns}


def _inject_upload(at: AppTest, name: str, data: bytes) -> None:
    """What the uploader's callback does (app_state.set_upload), done through session state."""
    import hashlib

    at.session_state[S.UPLOAD_NAME] = name
    at.session_state[S.UPLOAD_BYTES] = data
    at.session_state[S.UPLOAD_DIGEST] = hashlib.sha256(data).hexdigest()
    at.session_state[S.SOURCE] = S.UPLOAD


# --------------------------------------------------------------------------- Load
def test_load_page_shows_the_sample_with_true_counts():
    at = _run(_new_app())
    assert at.title[0].value == "Load a label map"
    metrics = {m.label: m.value for m in at.metric}
    assert metrics["Dimensions (voxels)"] == "240 x 240 x 155"
    assert metrics["Voxel spacing (mm)"] == "1 x 1 x 1"
    assert metrics["Orientation"] == "LPS"  # affine diag(-1, -1, 1)
    assert at.selectbox(key=S.SCHEMA_OVERRIDE).value == "auto"
    assert any("BraTS 2023" in c.value for c in at.caption)
    table = _table(at)
    truth = _sample_counts()
    by_name = dict(zip(table["name"], table["voxels"]))
    assert by_name["necrotic"] == truth[1]
    assert by_name["edema"] == truth[2]
    assert by_name["enhancing"] == truth[3]
    assert by_name["whole_tumor"] == sum(truth.values())
    assert by_name["tumor_core"] == truth[1] + truth[3]
    assert at.image, "the mid-slice preview is missing"


def test_schema_override_renames_labels():
    at = _run(_new_app())
    at.selectbox(key=S.SCHEMA_OVERRIDE).set_value("generic")
    _run(at)
    names = _table(at)["name"]
    assert "label_1" in names and "necrotic" not in names
    assert any("chosen by the user" in c.value for c in at.caption)


def test_uploaded_real_brats_case(brats_case):
    case, path = brats_case
    at = _run(_new_app())
    at.file_uploader(key=S.UPLOADER).upload(path.name, path.read_bytes(), "application/gzip")
    _run(at)
    assert at.session_state[S.SOURCE] == S.UPLOAD
    assert any("upload" in s.value for s in at.subheader)
    assert any("BraTS 2015" in c.value for c in at.caption)
    by_name = dict(zip(*[_table(at)[k] for k in ("name", "voxels")]))
    truth = BRATS_VOXELS[case]
    assert [by_name[n] for n in ("necrotic", "edema", "non_enhancing", "enhancing")] == [truth[v] for v in (1, 2, 3, 4)]
    assert by_name["whole_tumor"] == sum(truth.values())


@pytest.mark.parametrize(
    "name, data, reason",
    [
        ("garbage.nii.gz", os.urandom(3000), ""),
        ("empty.nii", b"", "empty"),
        ("truncated.nii.gz", None, ""),
    ],
)
def test_bad_upload_shows_an_error(name, data, reason):
    if data is None:
        data = brats_path("brats_2013_pat0001_1").read_bytes()[:5000]
    at = _new_app()
    _inject_upload(at, name, data)
    _run(at)
    assert at.error, "no error shown for a bad upload"
    msg = at.error[0].value
    assert msg.startswith(f"Could not load {name}")
    assert reason in msg
    # The other pages say so too, instead of failing.
    for page in ("pages/smooth.py", "pages/view.py", "pages/metrics.py", "pages/export.py"):
        _run(at, page)
        assert at.error, f"{page} shows no error for a bad upload"


def test_sample_button_replaces_an_upload():
    at = _new_app()
    _inject_upload(at, "garbage.nii", b"not a nifti at all" * 40)
    _run(at)
    assert at.error
    at.button[0].click()
    _run(at)
    assert not at.error
    assert at.session_state[S.SOURCE] == S.SAMPLE and at.session_state[S.UPLOAD_BYTES] is None


def test_a_probability_map_is_read_with_the_load_pages_threshold():
    from tests.helpers_nifti import nifti_bytes

    prob = np.zeros((14, 14, 14), np.float32)
    prob[3:10, 3:10, 3:10] = 0.4
    prob[4:9, 4:9, 4:9] = 0.9
    at = _new_app()
    _inject_upload(at, "prob.nii.gz", nifti_bytes(prob))
    _run(at)
    (err,) = at.error
    assert "probability map" in err.value and "'Read as a probability map' on the Load page" in err.value
    at.checkbox(key=S.USE_THRESHOLD).check()
    _run(at)
    assert not at.error
    assert at.number_input(key=S.THRESHOLD).value == 0.5
    assert dict(zip(*[_table(at)[k] for k in ("name", "voxels")]))["label_1"] == 5**3
    at.number_input(key=S.THRESHOLD).set_value(0.3)
    _run(at)
    assert dict(zip(*[_table(at)[k] for k in ("name", "voxels")]))["label_1"] == 7**3
    # A label map uploaded next is read as labels again, not thresholded into one label.
    at.file_uploader(key=S.UPLOADER).upload("labels.nii.gz", nifti_bytes(_labels_for_threshold()), "application/gzip")
    _run(at)
    assert at.session_state[S.USE_THRESHOLD] is False
    assert _table(at)["kind"].count("label") == 2


def _labels_for_threshold():
    lab = np.zeros((10, 10, 10), np.uint8)
    lab[2:5, 2:5, 2:5] = 1
    lab[5:8, 5:8, 5:8] = 2
    return lab


def _disagreeing_file() -> bytes:
    """A label map whose sform (code 2, aligned) is its qform (code 1) moved 2 mm along x."""
    from tests.helpers_nifti import sform_moved_from_qform

    lab = np.zeros((12, 12, 12), np.uint8)
    lab[3:8, 3:8, 3:8] = 1
    return sform_moved_from_qform(lab)


def test_load_page_warns_where_3d_slicer_places_the_file_elsewhere_and_offers_the_choice():
    at = _run(_new_app())
    assert not at.warning
    assert S.AFFINE not in [s.key for s in at.selectbox]  # the sample's transforms agree: no menu
    assert any("3D Slicer places them the same way" in c.value for c in at.caption)
    _inject_upload(at, "moved.nii", _disagreeing_file())
    _run(at)
    (warning,) = at.warning
    assert "3D Slicer" in warning.value and "use the qform for this file" in warning.value
    menu = at.selectbox(key=S.AFFINE)
    assert menu.value == "auto" and menu.options == [
        "auto: nibabel's rule (the sform, else the qform)",
        "sform (code 2)",
        "qform (code 1)",
        "itk: as 3D Slicer and other ITK-based tools place it",
    ]
    menu.set_value("itk")
    _run(at)
    assert at.session_state[S.AFFINE] == "itk"
    (note,) = at.warning
    assert "affine='itk' (its qform)" in note.value and "2 mm from where nibabel's default" in note.value
    assert any("placed as 3D Slicer places them (by the file's qform)" in c.value for c in at.caption)
    at.selectbox(key=S.AFFINE).set_value("sform")  # nibabel's choice, not Slicer's: no reassurance
    _run(at)
    assert not any("3D Slicer places them" in c.value for c in at.caption)
    (note,) = at.warning
    assert "3D Slicer and other ITK-based tools place the voxels up to 2 mm from there (by its qform" in note.value
    # An upload (through the uploader's callback, here the same file again) starts from the default.
    at.file_uploader(key=S.UPLOADER).upload("again.nii", _disagreeing_file(), "application/octet-stream")
    _run(at)
    assert at.session_state[S.AFFINE] == "auto" and "use the qform for this file" in at.warning[0].value


def test_a_file_only_itk_can_place_is_offered_the_choice_under_its_error():
    from tests.helpers_nifti import nifti_with_transforms

    lab = np.zeros((10, 10, 10), np.uint8)
    lab[2:7, 2:7, 2:7] = 1
    qform = np.diag([-1.0, -1.0, 1.0, 1.0])
    data = nifti_with_transforms(lab, None, 0, qform, 1, pixdim=[-1.0, 1.0, 1.0])  # nibabel refuses it
    at = _new_app()
    _inject_upload(at, "negative_pixdim.nii", data)
    _run(at)
    (err,) = at.error
    assert "affine='auto' is not available" in err.value and "'itk'" in err.value
    at.selectbox(key=S.AFFINE).set_value("itk")
    _run(at)
    assert not at.error
    assert dict(zip(*[_table(at)[k] for k in ("name", "voxels")]))["label_1"] == 125
    assert any("placed as 3D Slicer places them" in c.value for c in at.caption)


def test_export_page_repeats_the_placement_warning():
    at = _new_app()
    _inject_upload(at, "moved.nii", _disagreeing_file())
    _run(at, "pages/export.py")
    assert any("use the qform for this file" in w.value for w in at.warning)
    at.session_state[S.AFFINE] = "itk"
    _run(at)
    assert not any("use the qform for this file" in w.value for w in at.warning)


def test_the_same_file_placed_two_ways_is_cached_apart():
    import app_services as svc
    from meshsmooth.core.volume import LabelVolume

    lab = np.ones((2, 2, 2), np.uint8)
    auto = LabelVolume(lab, np.eye(4), name="x", meta={"digest": "abc", "affine_choice": "auto"})
    itk = LabelVolume(lab, np.eye(4), name="x", meta={"digest": "abc", "affine_choice": "itk"})
    assert svc.volume_digest(auto) == "abc" and svc.volume_digest(itk) == "abc:itk"


# --------------------------------------------------------------------------- Smooth
def _smooth_app(selection=("necrotic",)) -> AppTest:
    at = _new_app(**{S.SELECTION: list(selection)})
    return _run(at, "pages/smooth.py")


def _after_volumes(at: AppTest) -> dict:
    t = _table(at)
    return dict(zip(t["mesh"], t["after (mm³)"]))


def test_smooth_page_widgets_and_defaults():
    from meshsmooth.smoothing.methods import SMOOTHING_METHODS

    at = _smooth_app()
    algo = at.selectbox(key=S.METHOD)
    assert algo.value == "taubin"
    assert list(algo.options) == list(SMOOTHING_METHODS)
    assert at.slider(key=S.ITERATIONS).value == 15
    assert at.slider(key=S.param_key("taubin", "lam")).value == pytest.approx(0.5)
    assert at.slider(key=S.param_key("taubin", "mu")).value == pytest.approx(-0.53)
    assert at.multiselect(key=S.SELECTION).value == ["necrotic"]
    # The in-place 3D chart: a components-v1 element; its figure holds binary arrays
    # whose vertices are vertices of the full necrotic mesh (display = subset).
    comps = at.get("component_instance")
    assert len(comps) == 1 and comps[0].proto.component_name.endswith("plotly_view")
    args = json.loads(comps[0].proto.json_args)
    assert args["revision"] and args["height"] > 0
    fig = json.loads(args["figure"])
    assert [t["type"] for t in fig["data"]] == ["mesh3d"]
    tr = fig["data"][0]
    # Faces travel separately, by key, until the browser says it holds them.
    faces = json.loads(args["faces"])
    assert list(faces) == [tr["meta"]["faces_ref"]] and "i" not in tr
    xyz = np.stack([np.frombuffer(__import__("base64").b64decode(tr[c]["bdata"]), "<f4") for c in "xyz"], 1)
    from meshsmooth.io.nifti import load_labels
    from meshsmooth.sample import SAMPLE_PATH
    from meshsmooth.smoothing.methods import smooth
    from meshsmooth.surface.extract import extract_surface

    mesh = extract_surface(load_labels(SAMPLE_PATH), [1], name="necrotic")
    full = smooth(mesh.vertices, mesh.faces, "taubin", 15, lam=0.5, mu=-0.53).astype(np.float32)
    assert len(xyz) <= len(full)
    found = {tuple(r) for r in full}
    assert all(tuple(r) in found for r in xyz)


def test_chart_serves_the_plotly_js_version_the_installed_plotly_writes_figures_for(tmp_path, monkeypatch):
    """The in-place chart serves plotly.js's gl3d partial bundle where it is the version the
    installed plotly ships its figures for, and that full bundle otherwise: whichever plotly
    is installed, the served plotly.js is its version."""
    from app_components import plotly_view as pv

    full = pv.installed_plotly_js()
    version = pv.bundle_version(full)
    assert version is not None
    expected = pv.GL3D_BUNDLE if pv.bundle_version(pv.GL3D_BUNDLE) == version else full
    assert pv.plotly_js() == expected
    served = pv.served_dir() / "plotly.min.js"
    assert pv.bundle_version(served) == version
    assert served.stat().st_size == expected.stat().st_size
    assert served.read_bytes()[-4096:] == expected.read_bytes()[-4096:]
    # A gl3d bundle of the installed version is chosen, one of another version is not.
    for fake, chosen in ((version, "gl3d"), ("0.0.1", "full")):
        bundle = tmp_path / fake / "plotly-gl3d.min.js"
        bundle.parent.mkdir()
        bundle.write_text(f"/**\n* plotly.js (gl3d - minified) v{fake}\n*/\n")
        monkeypatch.setattr(pv, "GL3D_BUNDLE", bundle)
        assert pv.plotly_js() == (bundle if chosen == "gl3d" else full)


def test_vendor_script_checks_the_gl3d_bundle_against_the_installed_plotly_js():
    """``tools/vendor_plotly_gl3d.py --check`` exits 0 exactly where the vendored bundle is the
    installed plotly's plotly.js version, and names both versions."""
    import subprocess

    from app_components import plotly_view as pv

    installed = pv.bundle_version(pv.installed_plotly_js())
    vendored = pv.bundle_version(pv.GL3D_BUNDLE)
    proc = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "vendor_plotly_gl3d.py"), "--check"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == (0 if vendored == installed else 1), proc.stdout + proc.stderr
    assert installed in proc.stdout and vendored in proc.stdout


def test_smooth_default_selection_is_every_label():
    at = _run(_new_app(), "pages/smooth.py")
    assert at.multiselect(key=S.SELECTION).value == ["necrotic", "edema", "enhancing"]
    assert set(_after_volumes(at)) == {"necrotic", "edema", "enhancing"}


def test_multilabel_is_the_default_for_several_labels():
    at = _run(_new_app(), "pages/smooth.py")
    box = at.checkbox(key=S.MULTILABEL)
    assert box.value is True
    assert any("held at their voxel volume" in c.value for c in at.caption)
    t = _table(at)
    truth = _sample_counts()
    # Conforming surfaces hold every label at its voxel volume after smoothing.
    for name, value in zip(t["mesh"], t["after (mm³)"]):
        label = {"necrotic": 1, "edema": 2, "enhancing": 3}[name]
        assert value == pytest.approx(truth[label], rel=1e-4), name
    box.uncheck()
    _run(at)
    assert not any("held at their voxel volume" in c.value for c in at.caption)


def test_multilabel_parameter_change_reuses_the_extraction():
    """A slider change smooths again but does not extract again: the unsmoothed meshes are the same objects."""
    import app_services as svc
    from meshsmooth.core.labels import detect_schema
    from meshsmooth.io.nifti import load_labels
    from meshsmooth.multilabel.pipeline import multilabel_pipeline
    from meshsmooth.sample import SAMPLE_PATH

    vol = load_labels(SAMPLE_PATH)
    schema = detect_schema(vol).schema
    sel = ("necrotic", "edema", "enhancing")
    a, _ = svc.smoothed_pairs(vol, schema.key, sel, "taubin", 15, {"lam": 0.5, "mu": -0.53}, multilabel=True)
    b, notes = svc.smoothed_pairs(vol, schema.key, sel, "taubin", 15, {"lam": 0.47, "mu": -0.53}, multilabel=True)
    assert list(a) == list(b) == list(sel)
    for name in sel:
        assert b[name][0] is a[name][0]  # stage 1 served from its cache
        assert not np.array_equal(b[name][1].vertices, a[name][1].vertices)  # stage 2 redone
    # What the app shows is what the one-call pipeline gives.
    ref, ref_notes = multilabel_pipeline(
        vol, list(sel), iterations=15, params={"lam": 0.47, "mu": -0.53}, schema=schema
    )
    for name in sel:
        assert np.array_equal(b[name][1].vertices, ref[name][1].vertices)
        assert np.array_equal(b[name][1].faces, ref[name][1].faces)
    assert notes == ref_notes


def test_parameter_change_changes_reported_volume():
    at = _smooth_app()
    v0 = _after_volumes(at)["necrotic"]
    at.slider(key=S.ITERATIONS).set_value(60)
    _run(at)
    v1 = _after_volumes(at)["necrotic"]
    at.selectbox(key=S.METHOD).set_value("laplacian")
    _run(at)
    v2 = _after_volumes(at)["necrotic"]
    # Taubin keeps the volume; 60 Laplacian steps shrink the necrotic core visibly.
    truth = _sample_counts()[1]
    assert abs(v0 - truth) / truth < 0.02
    assert v1 != v0
    assert v2 < 0.97 * v1


def test_every_method_runs_or_explains():
    from meshsmooth.smoothing.methods import SMOOTHING_METHODS

    at = _smooth_app()
    for method in SMOOTHING_METHODS:
        at.selectbox(key=S.METHOD).set_value(method)
        _run(at)
        assert not at.error, f"{method}: {[e.value for e in at.error]}"
        assert "necrotic" in _after_volumes(at), method


def test_invalid_taubin_pair_shows_the_reason():
    at = _smooth_app()
    at.slider(key=S.param_key("taubin", "mu")).set_value(-0.2)  # mu must be < -lam
    _run(at)
    assert at.error and "mu" in at.error[0].value


def test_widget_values_survive_page_switches():
    at = _smooth_app()
    at.slider(key=S.ITERATIONS).set_value(33)
    _run(at)
    _run(at, "pages/view.py")
    _run(at, "pages/load.py")
    _run(at, "pages/smooth.py")
    assert at.slider(key=S.ITERATIONS).value == 33
    assert at.multiselect(key=S.SELECTION).value == ["necrotic"]


# --------------------------------------------------------------------------- View
def _figure_spec(at: AppTest) -> dict:
    charts = at.get("plotly_chart")
    assert charts, "no st.plotly_chart element"
    return json.loads(charts[0].proto.spec)


def test_view_page_colour_modes_and_reference_chart():
    from meshsmooth import viz

    at = _new_app(**{S.SELECTION: ["necrotic", "enhancing"], S.RENDERER: "st.plotly_chart"})
    _run(at, "pages/view.py")
    assert at.radio(key=S.COLOR_MODE).value == "label"
    assert at.toggle(key=S.SHOW_BEFORE).value is True
    for mode in viz.COLOR_MODES:
        at.radio(key=S.COLOR_MODE).set_value(mode)
        _run(at)
        spec = _figure_spec(at)
        meshes = [t for t in spec["data"] if t["type"] == "mesh3d"]
        assert len(meshes) == 4, mode  # 2 labels x before / after
        # Binary arrays, not lists (Plotly >= 6 with float32 / int32 input).
        assert meshes[0]["x"]["dtype"] == "f4" and meshes[0]["i"]["dtype"] == "i4"
        assert "lighting" in meshes[0] and "lightposition" in meshes[0]
        if mode == "label":
            assert "color" in meshes[0] and "intensity" not in meshes[0]
        else:
            assert meshes[0]["intensity"]["dtype"] == "f4"
            assert any(m.get("showscale") for m in meshes), "no colour bar"
        assert "scene2" in spec["layout"]


def test_view_lighting_slider_reaches_the_figure():
    at = _new_app(**{S.SELECTION: ["necrotic"], S.RENDERER: "st.plotly_chart"})
    _run(at, "pages/view.py")
    at.slider(key=S.light_key("ambient")).set_value(0.9)
    _run(at)
    spec = _figure_spec(at)
    assert spec["data"][0]["lighting"]["ambient"] == pytest.approx(0.9)


# --------------------------------------------------------------------------- Metrics
def _metric_rows(at: AppTest) -> dict:
    """The full table (in the expander): one row per mesh and stage."""
    t = _table(at, 1)
    return {(m, s): {k: t[k][i] for k in t} for i, (m, s) in enumerate(zip(t["mesh"], t["stage"]))}


def _key_metrics(at: AppTest) -> dict:
    """The key table: ``{mesh: {metric label: (before text or None, after text)}}``."""
    import app_services as svc

    t = _table(at, 0)
    out = {}
    for c in t:
        if c == "metric":
            continue
        cells = [tuple(v.split(svc.ARROW)) if svc.ARROW in v else (None, v) for v in t[c]]
        out[c] = dict(zip(t["metric"], cells))
    return out


def _number(text: str) -> float:
    return float(text.replace(",", ""))


def test_metrics_page_before_after_and_change_with_parameters():
    at = _new_app(**{S.SELECTION: ["necrotic"]})
    _run(at, "pages/metrics.py")
    rows = _metric_rows(at)
    before, after = rows[("necrotic", "before")], rows[("necrotic", "after")]
    assert before["voxel_truth_mm3"] == pytest.approx(_sample_counts()[1])
    assert before["watertight"] is True or before["watertight"] == 1
    assert after["volume_mm3"] != before["volume_mm3"]
    assert len(at.get("plotly_chart")) == 2  # aspect ratio and curvature histograms
    at.session_state[S.ITERATIONS] = 50
    at.session_state[S.METHOD] = "laplacian"
    _run(at)
    after2 = _metric_rows(at)[("necrotic", "after")]
    assert after2["volume_mm3"] < after["volume_mm3"]


def test_metrics_key_table_has_one_column_per_mesh():
    import app_services as svc

    at = _new_app(**{S.SELECTION: ["necrotic", "enhancing"]})
    _run(at, "pages/metrics.py")
    key = _key_metrics(at)
    assert list(key) == ["necrotic", "enhancing"]
    assert list(key["necrotic"]) == [label for _, label, _ in svc.KEY_METRICS]
    counts = _sample_counts()
    full = _metric_rows(at)
    for name, label in (("necrotic", 1), ("enhancing", 3)):
        k = key[name]
        assert _number(k["voxel volume (mm³)"][0]) == pytest.approx(counts[label])
        # The key table shows the numbers of the full one, rounded.
        assert _number(k["volume (mm³)"][1]) == pytest.approx(full[(name, "after")]["volume_mm3"], abs=0.05)
        assert _number(k["area (mm²)"][0]) == pytest.approx(full[(name, "before")]["area_mm2"], abs=0.05)
        # Distances to the unsmoothed surface exist only after smoothing.
        assert k["HD95 (mm)"][0] is None
        assert _number(k["HD95 (mm)"][1]) == pytest.approx(full[(name, "after")]["hd95_mm"], abs=5e-4)
        assert k["watertight"] == ("yes", "yes")
        assert not k["volume vs voxels (%)"][1].startswith("-0.000")
    # The aspect-ratio histogram has a log density axis (the voxel surface is one spike).
    spec = json.loads(at.get("plotly_chart")[0].proto.spec)
    assert spec["layout"]["yaxis"]["type"] == "log"
    at.session_state[S.ITERATIONS] = 40
    _run(at)
    assert _key_metrics(at)["necrotic"]["area (mm²)"][1] != key["necrotic"]["area (mm²)"][1]


def test_metrics_convergence_plot():
    at = _new_app(**{S.SELECTION: ["necrotic"], S.CONVERGENCE: True})
    _run(at, "pages/metrics.py")
    spec = json.loads(at.get("plotly_chart")[-1].proto.spec)
    names = {t["name"] for t in spec["data"]}
    assert names == {"laplacian", "taubin"}


def test_smooth_page_drops_small_components_of_conforming_surfaces_when_asked():
    from tests.helpers_nifti import nifti_bytes

    lab = np.zeros((20, 20, 20), np.uint8)
    lab[3:12, 3:12, 3:12] = 1
    lab[8:16, 8:16, 8:16] = 2
    lab[17, 17, 17] = 1  # a one-voxel speck of label 1
    at = _new_app()
    _inject_upload(at, "specks.nii.gz", nifti_bytes(lab))
    _run(at, "pages/smooth.py")
    assert at.checkbox(key=S.MULTILABEL).value is True
    menu = at.number_input(key=S.MIN_COMPONENT_VOXELS)
    assert menu.value == 0 and not any("dropped" in c.value for c in at.caption)
    menu.set_value(5)
    _run(at)
    assert any("dropped 1 components under 5" in c.value for c in at.caption), [c.value for c in at.caption]
    import app_services as svc

    _, _, _, pairs, notes, settings = svc.current_pairs(at.session_state)
    assert settings[4] == 5 and any("dropped 1 components" in n for n in notes)
    (name_1,) = [n for n in pairs if n in ("necrotic", "label_1")]
    volume_1 = pairs[name_1][1].meta.get("voxel_truth_mm3")
    assert volume_1 == (lab == 1).sum() - 1  # the speck is gone from the truth the volume is held to
    # The other pages show the same meshes (their caches are keyed by the dropped components too).
    for page in ("pages/view.py", "pages/metrics.py", "pages/export.py"):
        _run(at, page)
        assert not at.error, page
    _run(at, "pages/smooth.py")
    # Separate surfaces have no such option (it acts on the conforming surface).
    at.checkbox(key=S.MULTILABEL).uncheck()
    _run(at)
    assert S.MIN_COMPONENT_VOXELS not in [n.key for n in at.number_input]


def test_smooth_page_region_and_fairing_options_of_conforming_surfaces():
    """A BraTS 2015 map: 'Keep composite regions smooth' (on) and 'Curvature fairing passes' (3)
    reach the smoothing, its notes and every page; a generic map has no region option."""
    import app_services as svc
    from tests.helpers_nifti import nifti_bytes
    from tests.multilabel.test_multilabel_regions import brats_like

    at = _new_app()
    _inject_upload(at, "brats_like.nii.gz", nifti_bytes(brats_like().astype(np.uint8)))
    _run(at, "pages/smooth.py")
    assert at.checkbox(key=S.MULTILABEL).value is True
    assert at.checkbox(key=S.REGION_AWARE).value is True
    assert at.number_input(key=S.FAIR_PASSES).value == 3
    assert at.number_input(key=S.HOLD_VOXELS).value == 0.5
    assert any("kept smooth" in c.value for c in at.caption), [c.value for c in at.caption]
    _, _, selection, pairs, notes, settings = svc.current_pairs(at.session_state)
    name = selection[0]  # the default selection: the labels
    info = pairs[name][1].meta["smoothing"]
    assert info["regions"] == [[1, 3, 4], [1, 2, 3, 4], [4]] and info["fair_passes"] == 3
    assert info["hold_voxels"] == 0.5
    assert dict(settings[2])["region_aware"] is True and dict(settings[2])["fair_passes"] == 3
    at.checkbox(key=S.REGION_AWARE).uncheck()
    at.number_input(key=S.FAIR_PASSES).set_value(0)
    at.number_input(key=S.HOLD_VOXELS).set_value(0.0)
    _run(at)
    assert not any("kept smooth" in c.value for c in at.caption)
    _, _, _, pairs, _, settings = svc.current_pairs(at.session_state)
    info = pairs[name][1].meta["smoothing"]
    assert "regions" not in info and info["fair_passes"] == 0 and info["hold_voxels"] == 0.0
    assert dict(settings[2])["hold_voxels"] == 0.0
    for page in ("pages/view.py", "pages/metrics.py", "pages/export.py"):
        _run(at, page)
        assert not at.error, page
    # Generic labels: no composite regions, so no such option; the fairing stays.
    at = _new_app()
    lab = np.zeros((14, 14, 14), np.uint8)
    lab[2:9, 2:9, 2:9] = 5
    lab[6:12, 6:12, 6:12] = 6
    _inject_upload(at, "generic.nii.gz", nifti_bytes(lab))
    _run(at, "pages/smooth.py")
    assert S.REGION_AWARE not in [c.key for c in at.checkbox]
    assert at.number_input(key=S.FAIR_PASSES).value == 3
    # Separate surfaces have neither option.
    at.checkbox(key=S.MULTILABEL).uncheck()
    _run(at)
    assert S.FAIR_PASSES not in [n.key for n in at.number_input]
    assert S.HOLD_VOXELS not in [n.key for n in at.number_input]


# --------------------------------------------------------------------------- Export
def test_export_page_offers_every_mesh_and_a_zip():
    at = _new_app(**{S.SELECTION: ["necrotic", "enhancing"]})
    _run(at, "pages/export.py")
    assert at.radio(key=S.EXPORT_FORMAT).value == "stl"
    assert at.radio(key=S.EXPORT_FRAME).value == "RAS"
    buttons = at.get("download_button")
    assert len(buttons) == 3  # two meshes and the zip


def test_zip_holds_meshes_and_metrics(tmp_path):
    import trimesh

    import app_services as svc
    from meshsmooth.io.nifti import load_labels
    from meshsmooth.sample import SAMPLE_PATH
    from meshsmooth.smoothing.methods import smooth
    from meshsmooth.surface.extract import extract_surface

    vol = load_labels(SAMPLE_PATH)
    mesh = extract_surface(vol, [1], name="necrotic")
    sm = mesh.with_vertices(smooth(mesh.vertices, mesh.faces))
    data = svc.zip_bytes("case 1/../x", {"necrotic": sm}, "stl", "LPS", {"case": "x"})
    zf = zipfile.ZipFile(io.BytesIO(data))
    names = zf.namelist()
    assert names == ["x_necrotic.stl", "metrics.json"]
    record = json.loads(zf.read("metrics.json"))
    assert record["frame"] == "LPS" and record["files"] == {"necrotic": "x_necrotic.stl"}
    tm = trimesh.load(io.BytesIO(zf.read("x_necrotic.stl")), file_type="stl")
    assert tm.is_watertight
    # LPS: x and y negated.
    assert np.allclose(np.sort(tm.vertices[:, 0]), np.sort(-sm.vertices[:, 0]), atol=1e-4)
