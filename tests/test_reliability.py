"""Reliability: every bad input through the API, the CLI and the app; unusual but valid inputs
meshed correctly; uploaded meshes refused or repaired; parameter ranges; names; privacy;
bounded caches; server settings; atomic outputs under SIGKILL.

The bad-input cases live in ``tools/make_bad_inputs_doc.py``, which also writes
``docs/bad_inputs.md``; a test here checks that file is up to date.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import meshsmooth.core.errors as E
from meshsmooth.core.mesh import topology_report
from meshsmooth.io.nifti import load_labels
from tests.helpers_nifti import nifti_bytes
from tools import make_bad_inputs_doc as doc

ROOT = Path(__file__).resolve().parents[1]
CASE_KEYS = [c.key for c in doc.NIFTI_CASES]
CASES = {c.key: c for c in doc.NIFTI_CASES}


def signed_volume(v, f):
    a, b, c = (v[f[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


# ============================================================================= bad label maps
@pytest.mark.parametrize("key", CASE_KEYS)
def test_api_refuses_bad_input_with_its_error_class(key):
    case = CASES[key]
    cls, msg = doc.nifti_outcomes()[key]["api"]
    assert cls == case.error, f"{case.title}: expected {case.error}, got {cls or 'no error'} ({msg})"
    assert case.words.lower() in msg.lower()
    err = getattr(E, cls)
    assert issubclass(err, E.MeshsmoothError) and issubclass(err, (ValueError, MemoryError))


@pytest.mark.parametrize("key", CASE_KEYS)
def test_cli_prints_one_line_exits_2_and_writes_nothing(key):
    case = CASES[key]
    o = doc.nifti_outcomes()[key]
    cli = o["cli"]
    assert cli["rc"] == 2
    assert cli["stderr"] == [doc.expected_cli_line(case, o["api"][1])]
    assert "Traceback" not in cli["stdout"]
    assert cli["written"] == []


@pytest.mark.parametrize("key", CASE_KEYS)
def test_app_shows_the_message_without_a_traceback(key):
    if not doc.app_available():
        pytest.skip("the app (pages/load.py, app_state.py) is not in this tree")
    case = CASES[key]
    o = doc.nifti_outcomes()[key]
    assert o["app"] == [doc.expected_app_error(case, o["api"][1])]


def test_bad_inputs_doc_is_up_to_date():
    assert doc.DOC_PATH.exists(), "docs/bad_inputs.md is missing: run python3 tools/make_bad_inputs_doc.py"
    assert doc.DOC_PATH.read_text() == doc.render(), (
        "docs/bad_inputs.md is out of date: run python3 tools/make_bad_inputs_doc.py"
    )


def test_gzip_bomb_is_refused_before_the_cap_is_exceeded_in_memory():
    import tracemalloc

    data = doc._bomb()
    tracemalloc.start()
    with pytest.raises(E.ResourceLimitError, match="while decompressing"):
        load_labels(data, max_bytes=8 << 20)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    # 40 MiB would be allocated if it were decompressed fully; refused at the 8 MiB cap.
    assert peak < 24 << 20, f"peak {peak / 2**20:.1f} MiB while refusing a 40 MiB bomb at an 8 MiB cap"


def test_enormous_header_is_refused_without_allocating():
    import tracemalloc

    data = CASES["enormous"].make()
    tracemalloc.start()
    with pytest.raises(E.ResourceLimitError, match="61,035.2 MiB"):
        load_labels(data)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 8 << 20


def test_labels_outside_the_schema_fall_back_to_generic_and_say_so():
    from meshsmooth.core.volume import LabelVolume
    from meshsmooth.pipeline import run_pipeline

    lab = np.zeros((12, 12, 12), np.uint8)
    lab[2:5, 2:5, 2:5] = 1
    lab[6:9, 6:9, 6:9] = 5
    lab[2:5, 7:10, 7:10] = 7
    res = run_pipeline(LabelVolume(lab, np.eye(4), name="odd"), iterations=2)
    assert res.schema == "generic"
    assert any("outside the BraTS conventions" in n for n in res.notes)
    counts = {it.original.meta["voxel_count"] for it in res.items.values() if len(it.labels) == 1}
    assert counts == {27}


# ============================================================================= unusual but valid
def ellipsoid_mask(shape=(14, 12, 10), radii=(5.0, 4.0, 3.2)):
    g = np.indices(shape).astype(float)
    c = [(s - 1) / 2 for s in shape]
    r = sum(((g[i] - c[i]) / radii[i]) ** 2 for i in range(3))
    return (r <= 1.0).astype(np.uint8)


def rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def affine_of(m3, t=(0, 0, 0)):
    a = np.eye(4)
    a[:3, :3] = m3
    a[:3, 3] = t
    return a


def vtk_mc_volume(mask):
    """Volume (voxel units) of VTK's marching cubes at 0.5 on ``mask``: an independent implementation."""
    import pyvista as pv

    padded = np.pad(mask.astype(np.float32), 1)
    grid = pv.ImageData(dimensions=padded.shape)
    grid.point_data["m"] = padded.ravel(order="F")
    surf = grid.contour([0.5], scalars="m", method="marching_cubes")
    return abs(surf.volume)


AFFINES = {
    "anisotropic 0.2 x 0.2 x 6 mm": affine_of(np.diag([0.2, 0.2, 6.0]), (-3, 5, 40)),
    "oblique (rotated 37 deg about (1,2,3), sheared)": affine_of(
        rotation((1, 2, 3), np.radians(37)) @ np.array([[1.1, 0.2, 0], [0, 0.9, 0.1], [0, 0, 1.4]]), (10, -20, 5)
    ),
    "negative determinant (LPS-like, x flipped)": affine_of(np.diag([-1.0, 0.8, 1.2]), (50, 0, 0)),
    "BraTS diag(-1, -1, 1)": affine_of(np.diag([-1.0, -1.0, 1.0])),
}


@pytest.mark.parametrize("name", sorted(AFFINES))
def test_unusual_affines_give_watertight_outward_volume_faithful_meshes(name):
    from meshsmooth.surface.extract import extract_surface

    aff = AFFINES[name]
    mask = ellipsoid_mask()
    vol = load_labels(nifti_bytes(mask, aff))
    assert np.allclose(vol.affine, aff, atol=1e-6)
    mesh = extract_surface(vol, [1])
    topo = topology_report(mesh.faces, mesh.n_vertices)
    assert topo["watertight"] and topo["euler_characteristic"] == 2
    det = abs(np.linalg.det(aff[:3, :3]))
    v = signed_volume(mesh.vertices, mesh.faces)
    assert v > 0
    # The same surface as VTK's marching cubes in voxel units, times the voxel volume.
    assert v == pytest.approx(vtk_mc_volume(mask) * det, rel=1e-6)
    # And within 8% of the voxel count (an ellipsoid of ~270 voxels: MC shaves edges and corners).
    truth = int(mask.sum()) * det
    assert abs(v - truth) / truth < 0.08
    assert mesh.meta["voxel_truth_mm3"] == pytest.approx(truth, rel=1e-6)


def test_single_voxel_is_an_octahedron_of_one_sixth_voxel():
    from meshsmooth.surface.extract import extract_surface

    lab = np.zeros((5, 5, 5), np.uint8)
    lab[2, 2, 2] = 1
    aff = affine_of(np.diag([0.5, 2.0, 3.0]))
    mesh = extract_surface(load_labels(nifti_bytes(lab, aff)), [1])
    assert mesh.n_vertices == 6 and mesh.n_faces == 8
    assert topology_report(mesh.faces)["watertight"]
    assert signed_volume(mesh.vertices, mesh.faces) == pytest.approx(3.0 / 6.0, rel=1e-9)
    assert np.allclose(mesh.vertices.mean(axis=0), [1.0, 4.0, 6.0])


def test_1x1x1_volume_with_one_foreground_voxel():
    from meshsmooth.surface.extract import extract_surface

    vol = load_labels(nifti_bytes(np.ones((1, 1, 1), np.uint8)))
    mesh = extract_surface(vol, [1])
    assert topology_report(mesh.faces)["watertight"]
    assert signed_volume(mesh.vertices, mesh.faces) == pytest.approx(1 / 6)


def test_labels_touching_every_border_give_closed_surfaces():
    from meshsmooth.surface.extract import extract_surface

    lab = np.zeros((9, 8, 7), np.uint8)
    lab[:4, :, :3] = 1  # touches 5 of the 6 faces of the volume
    lab[5:, 3:, 4:] = 2
    inner = np.zeros((13, 12, 11), np.uint8)
    inner[2:-2, 2:-2, 2:-2] = lab
    vol, vol_inner = load_labels(nifti_bytes(lab)), load_labels(nifti_bytes(inner))
    for label in (1, 2):
        m, mi = extract_surface(vol, [label]), extract_surface(vol_inner, [label])
        assert topology_report(m.faces)["watertight"]
        assert signed_volume(m.vertices, m.faces) == pytest.approx(signed_volume(mi.vertices, mi.faces), rel=1e-12)
        # Translation by the 2-voxel margin is the only difference.
        assert np.allclose(np.sort(m.vertices, axis=0) + 2, np.sort(mi.vertices, axis=0))


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.int8, np.uint16, np.int32, np.uint8, np.int16])
def test_label_dtypes_give_identical_meshes(dtype):
    from meshsmooth.surface.extract import extract_surface

    lab = ellipsoid_mask() * 3
    lab[7:, :, :] *= 0
    lab[lab == 0] = 0
    lab2 = lab.copy()
    lab2[2:5, 2:5, 7:9] = 2
    ref = extract_surface(load_labels(nifti_bytes(lab2, dtype=np.uint8)), [2, 3])
    got_vol = load_labels(nifti_bytes(lab2, dtype=dtype))
    assert got_vol.meta["source_dtype"] == np.dtype(dtype).name
    got = extract_surface(got_vol, [2, 3])
    assert np.array_equal(got.faces, ref.faces) and np.array_equal(got.vertices, ref.vertices)


def test_uint16_labels_above_255_are_kept():
    lab = np.zeros((6, 6, 6), np.uint16)
    lab[1:3, 1:3, 1:3] = 1000
    lab[3:5, 3:5, 3:5] = 65535
    vol = load_labels(nifti_bytes(lab))
    assert vol.label_counts == {1000: 8, 65535: 8}


# ============================================================================= uploaded meshes
REFUSED = {
    "mesh_empty": E.MeshError,
    "mesh_no_faces": E.MeshError,
    "mesh_bad_index": E.MeshError,
    "mesh_nan": E.MeshError,
    "mesh_garbage_stl": E.InputFileError,
}


@pytest.mark.parametrize("key", sorted(REFUSED))
def test_broken_meshes_are_refused(key):
    from meshsmooth.io.mesh_readers import load_mesh

    title, data, fmt = doc.mesh_cases()[key]
    with pytest.raises(REFUSED[key]):
        load_mesh(data, fmt=fmt)
    assert doc.mesh_outcomes()[key][1] == "refused"


def test_refusal_messages_name_the_problem():
    out = doc.mesh_outcomes()
    assert "valid [0, 161]" in out["mesh_bad_index"][2] and "[0, 998]" in out["mesh_bad_index"][2]
    assert "1 of 162 vertices" in out["mesh_nan"][2]
    assert "no triangles" in out["mesh_no_faces"][2]


def _sphere_mesh():
    v, f = doc._sphere()
    return v, f, signed_volume(v, f)


@pytest.mark.parametrize(
    "key", ["mesh_degenerate", "mesh_duplicate", "mesh_two_sided", "mesh_inward", "mesh_mixed_winding"]
)
def test_repaired_meshes_equal_the_clean_sphere(key):
    from meshsmooth.io.mesh_readers import load_mesh

    v, f, vol = _sphere_mesh()
    title, data, fmt = doc.mesh_cases()[key]
    m = load_mesh(data, fmt=fmt)
    rep = m.meta["repair"]
    assert rep["actions"], f"{title}: repaired without saying so"
    assert rep["topology"]["watertight"] and not rep["warnings"]
    assert m.n_vertices == len(v) and m.n_faces == len(f)
    assert signed_volume(m.vertices, m.faces) == pytest.approx(vol, rel=1e-6)

    # Same triangles as the clean sphere (as vertex sets), each wound outward.
    def tri_set(vv, ff):
        return {tuple(sorted(map(tuple, np.round(vv[t], 3) + 0.0))) for t in ff}

    assert tri_set(m.vertices, m.faces) == tri_set(v, f)


def test_repair_report_diagnoses_without_changing_anything():
    from meshsmooth.io.mesh_readers import repair_report

    v, f, _ = _sphere_mesh()
    bad_f = np.r_[f, f[:5], [[0, 0, 1]]]
    before = bad_f.copy()
    rep = repair_report(np.r_[v, v[:3]], bad_f)
    assert np.array_equal(bad_f, before)
    assert rep["coincident_vertices"] == 3 and rep["duplicate_faces"] == 5 and rep["degenerate_faces"] == 1
    assert rep["unused_vertices"] == 3
    assert repair_report(v, np.r_[f, [[0, 1, 999]]])["out_of_range_faces"] == 1


def test_nonmanifold_edge_is_split_into_two_closed_spheres():
    from meshsmooth.io.mesh_readers import load_mesh

    title, data, fmt = doc.mesh_cases()["mesh_nonmanifold"]
    m = load_mesh(data, fmt=fmt)
    rep = m.meta["repair"]
    assert rep["nonmanifold_edges_split"] == 1
    topo = topology_report(m.faces, m.n_vertices)
    assert topo["watertight"] and topo["nonmanifold_edges"] == 0
    assert topo["euler_characteristic"] == 4 and rep["parts"] == 2


def test_open_mesh_is_kept_with_a_warning_or_refused_on_request():
    from meshsmooth.io.mesh_readers import load_mesh

    title, data, fmt = doc.mesh_cases()["mesh_open"]
    m = load_mesh(data, fmt=fmt)
    assert not m.meta["repair"]["topology"]["watertight"]
    assert any("open surface" in w for w in m.meta["repair"]["warnings"])
    with pytest.raises(E.MeshError, match="not watertight"):
        load_mesh(data, fmt=fmt, require_watertight=True)


@pytest.mark.parametrize("fmt", ["stl", "obj", "ply"])
def test_exported_meshes_load_back_exactly(fmt, tmp_path):
    from meshsmooth.io.mesh_readers import load_mesh
    from meshsmooth.io.mesh_writers import export
    from meshsmooth.surface.extract import extract_surface

    mesh = extract_surface(
        load_labels(nifti_bytes(ellipsoid_mask(), AFFINES["oblique (rotated 37 deg about (1,2,3), sheared)"])), [1]
    )
    path = export(mesh, tmp_path / f"../{tmp_path.name}/case 1.{fmt}")
    back = load_mesh(path)
    assert back.name == "case_1" and back.meta["source_format"] == fmt
    assert back.n_faces == mesh.n_faces and back.n_vertices == mesh.n_vertices
    tol = 1e-4 if fmt == "stl" else 1e-6  # binary STL stores float32
    assert signed_volume(back.vertices, back.faces) == pytest.approx(signed_volume(mesh.vertices, mesh.faces), rel=tol)
    assert back.meta["repair"]["topology"]["watertight"]
    lps = load_mesh(export(mesh, fmt, frame="LPS"), fmt=fmt, frame="LPS")
    assert np.allclose(np.sort(lps.vertices, axis=0), np.sort(back.vertices, axis=0), atol=1e-3)


def test_uploaded_mesh_goes_through_smoothing():
    from meshsmooth.io.mesh_readers import load_mesh
    from meshsmooth.smoothing.methods import smooth

    title, data, fmt = doc.mesh_cases()["mesh_stl_soup"]
    m = load_mesh(data, fmt=fmt)
    out = smooth(m.vertices, m.faces, "taubin", 5)
    assert np.isfinite(out).all() and out.shape == m.vertices.shape


def test_mesh_size_limits():
    from meshsmooth.io.mesh_readers import load_mesh

    data = doc.mesh_cases()["mesh_stl_soup"][1]
    with pytest.raises(E.ResourceLimitError, match="limit"):
        load_mesh(data, fmt="stl", max_bytes=1000)
    with pytest.raises(E.ResourceLimitError, match="triangles"):
        load_mesh(data, fmt="stl", max_faces=100)


# ============================================================================= smoothing parameters
RANGE_WORDS = {
    "iterations -1": "[0, 10000]",
    "iterations 10^6": "[0, 10000]",
    "iterations 2.5": "integer",
    "lam 0": "(0, 1]",
    "lam -0.2": "(0, 1]",
    "lam NaN": "(0, 1]",
    "mu -0.4 with lam 0.5 (mu >= -lam)": "mu < -lam",
    "mu = -lam": "mu < -lam",
    "mu positive": "[-1.5, 0)",
    "w_cross 1.5": "[0, 1]",
    "w_cross -0.1": "[0, 1]",
    "pass_band 0": "(0, 2]",
    "unknown method": "expected one of",
    "unknown parameter": "valid:",
}


@pytest.mark.parametrize("title", [t for t, _, _ in doc.PARAM_CASES])
def test_out_of_range_smoothing_parameters_name_the_valid_range(title):
    cls, msg = doc.param_outcomes()[title]
    assert cls == "ParameterError", f"{title}: accepted ({msg})"
    assert RANGE_WORDS[title] in msg


def test_boundary_parameter_values_are_accepted_and_inputs_untouched():
    from meshsmooth.smoothing.methods import smooth

    v, f = doc._sphere()
    v0, f0 = v.copy(), f.copy()
    assert np.array_equal(smooth(v, f, "taubin", 0), v)
    smooth(v, f, "taubin", 3, lam=1.0, mu=-1.01)
    for w in (0.0, 1.0):
        smooth(v, f, "label_aware_taubin", 2, w_cross=w, vertex_labels=np.ones(len(v), np.int64))
    assert np.array_equal(v, v0) and np.array_equal(f, f0)


# ============================================================================= names
SAFE = re.compile(r"^[A-Za-z0-9_-][A-Za-z0-9._-]*$")


def test_upload_names_are_sanitised_before_naming_anything():
    for raw, case, fname in doc.name_outcomes():
        for s in (case, fname):
            assert SAFE.match(s) and ".." not in s.replace("_.", "") and len(s) <= 200, (raw, s)


def test_cli_output_files_stay_inside_out(tmp_path):
    from meshsmooth.cli.commands import main

    lab = np.zeros((8, 8, 8), np.uint8)
    lab[2:6, 2:6, 2:6] = 1
    src = tmp_path / "in" / "..%2F..%2Fevil name;rm -rf.nii.gz"
    src.parent.mkdir()
    src.write_bytes(nifti_bytes(lab))
    out = tmp_path / "out"
    assert main(["run", str(src), "--out", str(out), "--quiet", "--iterations", "2"]) == 0
    files = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*") if p.is_file())
    assert files[0].startswith("in/")
    written = [p for p in files if not p.startswith("in/")]
    assert all(p.startswith("out/") and SAFE.match(p[4:]) for p in written), written
    assert "out/metrics.json" in written


def test_app_zip_entries_are_sanitised():
    if not doc.app_available():
        pytest.skip("the app is not in this tree")
    import io
    import zipfile

    import app_services
    from meshsmooth.surface.extract import extract_surface

    mesh = extract_surface(load_labels(nifti_bytes(ellipsoid_mask())), [1])
    data = app_services.zip_bytes("../../x/evil case", {"whole tumor/../../y": mesh, "a\\b:c": mesh}, "stl", "RAS", {})
    names = zipfile.ZipFile(io.BytesIO(data)).namelist()
    assert all(SAFE.match(n) for n in names), names
    assert "metrics.json" in names and len(names) == 3


# ============================================================================= privacy
def _files_under(root: Path) -> set:
    return {p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()}


def test_cli_writes_nothing_outside_out_and_logs_no_names(tmp_path):
    lab = np.zeros((10, 10, 10), np.uint8)
    lab[2:7, 2:7, 2:7] = 1
    lab[4:6, 4:6, 4:6] = 2
    secret = "John Doe (DOB 1970-01-01)"
    case_dir = tmp_path / "data" / "PatientSecretFolder"
    case_dir.mkdir(parents=True)
    src = case_dir / f"{secret}.nii.gz"
    src.write_bytes(nifti_bytes(lab))
    home, tmp, cwd, out = (tmp_path / d for d in ("home", "tmp", "cwd", "out"))
    for d in (home, tmp, cwd):
        d.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith(("XDG_", "TMP", "TEMP"))}
    env.update(
        HOME=str(home),
        TMPDIR=str(tmp),
        XDG_CACHE_HOME=str(home / ".cache"),
        PYTHONPATH=str(ROOT),
        MPLCONFIGDIR=str(home / ".mpl"),
    )
    code = textwrap.dedent(f"""
        import logging, sys
        logging.basicConfig(level=logging.DEBUG, stream=sys.stderr)
        from meshsmooth.cli.commands import main
        sys.exit(main(["run", {str(src)!r}, "--out", {str(out)!r}, "--iterations", "3"]))
    """)
    proc = subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert _files_under(home) == set() and _files_under(tmp) == set() and _files_under(cwd) == set()
    assert _files_under(case_dir) == {src.name}
    written = _files_under(out)
    assert "metrics.json" in written and all(SAFE.match(n) for n in written)
    text = (
        proc.stdout
        + proc.stderr
        + "".join((out / n).read_text(errors="ignore") for n in written if n.endswith(".json"))
    )
    for leak in (secret, "PatientSecretFolder", str(case_dir)):
        assert leak not in text, f"{leak!r} appears in the output or logs"
    assert "John_Doe_DOB_1970-01-01_" in text  # the sanitised case name is what names things


def test_app_load_keeps_uploads_in_memory_and_out_of_logs(tmp_path, monkeypatch):
    if not doc.app_available():
        pytest.skip("the app is not in this tree")
    import hashlib
    import logging

    from streamlit.testing.v1 import AppTest

    import app_state as S

    lab = np.zeros((10, 10, 10), np.uint8)
    lab[2:7, 2:7, 2:7] = 1
    data = nifti_bytes(lab)
    secret = "Jane Roe MRN 12345.nii.gz"
    monkeypatch.setenv("TMPDIR", str(tmp_path / "tmp"))
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    (tmp_path / "tmp").mkdir()
    (tmp_path / "home").mkdir()
    monkeypatch.chdir(tmp_path)
    records = []
    handler = logging.Handler(level=logging.DEBUG)
    handler.emit = lambda r: records.append(r.getMessage())
    # Streamlit's loggers do not propagate to the root logger: listen on both.
    loggers = [logging.getLogger(), logging.getLogger("streamlit"), logging.getLogger("meshsmooth")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.addHandler(handler)
        lg.setLevel(logging.DEBUG)
    try:
        at = AppTest.from_file(str(ROOT / "pages" / "load.py"), default_timeout=60)
        at.session_state[S.SOURCE] = S.UPLOAD
        at.session_state[S.UPLOAD_NAME] = secret
        at.session_state[S.UPLOAD_BYTES] = data
        at.session_state[S.UPLOAD_DIGEST] = hashlib.sha256(data).hexdigest()
        at.run()
    finally:
        for lg, lv in zip(loggers, levels):
            lg.removeHandler(handler)
            lg.setLevel(lv)
    assert not at.exception and not at.error
    assert records, "no log records were seen at DEBUG: the check would be vacuous"
    assert "Jane_Roe_MRN_12345" in at.subheader[0].value
    assert not any("Jane Roe" in r or "12345" in r for r in records)
    assert _files_under(tmp_path) == set()


def test_app_error_shows_the_sanitised_upload_name():
    if not doc.app_available():
        pytest.skip("the app is not in this tree")
    import hashlib

    from streamlit.testing.v1 import AppTest

    import app_state as S

    at = AppTest.from_file(str(ROOT / "pages" / "load.py"), default_timeout=60)
    at.session_state[S.SOURCE] = S.UPLOAD
    at.session_state[S.UPLOAD_NAME] = "../../[click](http://x.example)/scan.nii.gz"
    at.session_state[S.UPLOAD_BYTES] = b"not nifti"
    at.session_state[S.UPLOAD_DIGEST] = hashlib.sha256(b"not nifti").hexdigest()
    at.run()
    assert at.error and "](" not in at.error[0].value and "../" not in at.error[0].value


# ============================================================================= app caches and config
APP_FILES = (
    [
        "app.py",
        *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "app_services").glob("*.py")),
        "app_state.py",
        *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "pages").glob("*.py")),
    ]
    if (ROOT / "pages").exists()
    else []
)


def test_every_app_cache_has_max_entries_and_ttl():
    if not doc.app_available():
        pytest.skip("the app is not in this tree")
    from streamlit.runtime.caching.cache_utils import CachedFunc

    from app_services import cache

    cached = {n: f for n, f in vars(cache).items() if isinstance(f, CachedFunc)}
    assert len(cached) >= 5
    for name, f in cached.items():
        assert f._info.max_entries is not None and f._info.max_entries <= 64, name
        assert (
            f._info.ttl is not None
            and 0 < float(getattr(f._info.ttl, "total_seconds", lambda: f._info.ttl)()) <= 24 * 3600  # noqa: B023 (called at once)
        ), name
    # Backstop: every cache decorator in every app file names both bounds.
    for rel in APP_FILES:
        src = (ROOT / rel).read_text()
        for m in re.finditer(r"^\s*@st\.cache_(data|resource)\b(\([^)]*\))?", src, flags=re.M):
            args = m.group(2) or ""
            assert "max_entries=" in args and "ttl=" in args, f"{rel}: unbounded cache {m.group(0)!r}"


def test_streamlit_config_serves_locally_with_xsrf_and_a_bounded_upload():
    path = ROOT / ".streamlit" / "config.toml"
    if not path.exists():
        pytest.skip(".streamlit/config.toml is not in this tree")
    try:
        import tomllib
    except ImportError:  # Python 3.10
        tomllib = pytest.importorskip("tomli", reason="reading TOML on Python 3.10 needs tomli")
    from meshsmooth.io.nifti import DEFAULT_MAX_BYTES

    cfg = tomllib.loads(path.read_text())
    server = cfg["server"]
    assert server["address"] == "127.0.0.1"
    assert server["enableXsrfProtection"] is True
    assert server.get("headless") is True
    # Uploads: big enough for an uncompressed BraTS volume (35 MB), at most the loader's own cap.
    assert 64 <= server["maxUploadSize"] <= DEFAULT_MAX_BYTES / 2**20
    assert cfg["browser"]["gatherUsageStats"] is False
    assert cfg["client"]["showErrorDetails"] in ("none", False)
    assert server.get("fileWatcherType") == "none"


# ============================================================================= atomic outputs
KILLABLE = textwrap.dedent("""
    import os, sys, time
    import importlib
    ex = importlib.import_module("meshsmooth.io.mesh_writers")
    real_fsync = os.fsync
    count = [0]
    def slow_fsync(fd):
        count[0] += 1
        # Tell the test where we are, then stall with the data in a .part file, not renamed yet.
        print(f"WRITE {count[0]}", flush=True)
        if count[0] >= 2:
            time.sleep(120)
        real_fsync(fd)
    ex.os.fsync = slow_fsync
    from meshsmooth.cli.commands import main
    sys.exit(main(sys.argv[1:]))
""")


def test_sigkill_mid_write_leaves_no_trusted_half_output_and_a_rerun_completes(tmp_path):
    lab = np.zeros((12, 12, 12), np.uint8)
    lab[2:8, 2:8, 2:8] = 1
    lab[5:10, 5:10, 5:10] = 2
    src = tmp_path / "case.nii.gz"
    src.write_bytes(nifti_bytes(lab))
    out = tmp_path / "out"
    args = ["run", str(src), "--out", str(out), "--quiet", "--iterations", "2", "--labels", "1", "2", "--format", "ply"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", KILLABLE, *args], stdout=subprocess.PIPE, text=True, env=env)
    try:
        deadline = time.monotonic() + 240
        seen = []
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            seen.append(line.strip())
            if line.startswith("WRITE 2"):
                break
        assert seen and seen[-1] == "WRITE 2", seen
        time.sleep(0.2)
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    names = sorted(p.name for p in out.iterdir())
    assert "metrics.json" not in names
    finals = [n for n in names if not n.endswith(".part")]
    parts = [n for n in names if n.endswith(".part")]
    assert len(finals) == 1 and len(parts) == 1, names
    from meshsmooth.io.mesh_readers import load_mesh

    first = load_mesh(out / finals[0])
    assert first.meta["repair"]["topology"]["watertight"] and not first.meta["repair"]["actions"]

    from meshsmooth.cli.commands import main

    assert main(args) == 0
    rec = json.loads((out / "metrics.json").read_text())
    for fname in rec["files"].values():
        m = load_mesh(out / fname)
        assert m.meta["repair"]["topology"]["watertight"]
    # A reader that trusts only files named in metrics.json never sees the stale .part file.
    assert not set(rec["files"].values()) & set(parts)


def _small_two_labels():
    lab = np.zeros((6, 7, 8), np.int16)
    lab[1:3, 1:3, 1:3] = 1
    lab[3:5, 3:5, 3:6] = 2
    return lab


def test_nifti2_big_endian_and_scaled_files_load_their_true_labels():
    import nibabel as nib

    lab = _small_two_labels()
    n2 = nib.Nifti2Image(lab, np.diag([2.0, 2.0, 2.0, 1.0]))
    vol = load_labels(n2.to_bytes())
    assert vol.label_counts == {1: 8, 2: 12} and np.allclose(np.diag(vol.affine)[:3], 2.0)
    hdr = nib.Nifti1Header(endianness=">")
    hdr.set_data_dtype(">i2")
    be = nib.Nifti1Image(lab, np.eye(4), header=hdr).to_bytes()
    assert be[:4] == (348).to_bytes(4, "big")
    assert np.array_equal(load_labels(be).labels, lab)
    scaled = nib.Nifti1Image(lab, np.eye(4))
    scaled.header.set_slope_inter(2.0, 0.0)
    assert load_labels(scaled.to_bytes()).label_counts == {2: 8, 4: 12}


def test_labels_beyond_int32_are_refused():
    import nibabel as nib

    lab = _small_two_labels().astype(np.int64) * (2**40)
    img = nib.Nifti1Image(lab, np.eye(4), dtype=np.int64)
    with pytest.raises(E.LabelMapError, match="below 2\\^31"):
        load_labels(img.to_bytes())


def test_write_atomic_leaves_the_process_umask_alone(tmp_path, monkeypatch):
    """``os.umask`` is process-wide: setting and restoring it from one thread gives files that
    other threads create meanwhile (the app server's, a thread-pool batch) mode 0666."""
    from meshsmooth.io.mesh_writers import write_atomic

    real = os.umask
    current = real(0o022)
    real(current)
    calls = []
    monkeypatch.setattr(os, "umask", lambda m: calls.append(m) or real(m))
    path = write_atomic(tmp_path / "case_edema.stl", b"solid x\nendsolid x\n")
    assert calls == []
    assert path.read_bytes() == b"solid x\nendsolid x\n"
    assert path.stat().st_mode & 0o777 == 0o666 & ~current
    assert sorted(p.name for p in tmp_path.iterdir()) == ["case_edema.stl"]


def test_app_says_when_it_falls_back_to_generic_labels():
    if not doc.app_available():
        pytest.skip("the app is not in this tree")
    import hashlib

    from streamlit.testing.v1 import AppTest

    import app_state as S

    lab = np.zeros((12, 12, 12), np.uint8)
    lab[2:5, 2:5, 2:5] = 1
    lab[6:9, 6:9, 6:9] = 5
    lab[2:5, 7:10, 7:10] = 7
    data = nifti_bytes(lab)
    at = AppTest.from_file(str(ROOT / "pages" / "load.py"), default_timeout=60)
    at.session_state[S.SOURCE] = S.UPLOAD
    at.session_state[S.UPLOAD_NAME] = "odd_labels.nii.gz"
    at.session_state[S.UPLOAD_BYTES] = data
    at.session_state[S.UPLOAD_DIGEST] = hashlib.sha256(data).hexdigest()
    at.run()
    assert not at.exception and not at.error
    captions = " ".join(c.value for c in at.caption)
    assert doc.schema_fallback_note() in captions


def test_upload_cache_evicts_beyond_max_entries():
    """Behavioural: after more distinct uploads than ``max_entries``, the loader cache holds only that many."""
    if not doc.app_available():
        pytest.skip("the app is not in this tree")
    import hashlib

    from app_services import cache

    f = cache.load_upload
    f.clear()
    n_max = f._info.max_entries
    for i in range(n_max + 3):
        lab = np.zeros((6, 6, 8), np.uint8)
        lab[1:3, 1:3, 1 : 2 + i] = 1
        data = nifti_bytes(lab)
        vol = f(hashlib.sha256(data).hexdigest(), f"u{i}.nii.gz", data)
        assert vol.label_counts == {1: 4 * (1 + i)}
    cache = f._info.get_function_cache(f._function_key)
    entries = getattr(cache, "_mem_cache", None)
    if entries is None:
        pytest.skip("this Streamlit version keeps its cache entries elsewhere")
    assert len(entries) == n_max
    f.clear()
