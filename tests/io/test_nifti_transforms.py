"""Which header transform places the voxels: nibabel's rule, ITK's rule (3D Slicer), and the choice.

The reference for ITK's rule is ITK itself, through SimpleITK (a test dependency):
every header below is written to a file and read by ``SimpleITK.ReadImage``.
"""

import gzip
import io
import json
import os
import subprocess
import sys

import nibabel as nib
import numpy as np
import pytest
from conftest import ROOT, brats_path
from scipy.spatial.transform import Rotation

from meshsmooth.core.errors import AffineError, ParameterError
from meshsmooth.io.nifti import load_labels
from meshsmooth.io.nifti_transforms import AFFINE_CHOICES, DISAGREE_MM, max_apart
from tests.helpers_nifti import nifti_with_transforms

sitk = pytest.importorskip("SimpleITK", reason="SimpleITK (the reference for ITK's rule) is not installed")

SHAPE = (6, 7, 8)
BASE = np.array([[-1.0, 0, 0, 10], [0, -1, 0, 239], [0, 0, 1, -5], [0, 0, 0, 1]])


def _rotated(deg, axis="z", base=BASE):
    out = base.copy()
    out[:3, :3] = Rotation.from_euler(axis, deg, degrees=True).as_matrix() @ base[:3, :3]
    return out


def _shifted(dx, base=BASE):
    out = base.copy()
    out[:3, 3] += dx
    return out


def _sheared(base=BASE):
    out = base.copy()
    out[0, 1] = 0.2
    return out


def _scaled(f, base=BASE):
    out = base.copy()
    out[:3, :3] *= f
    return out


def _labels():
    arr = np.zeros(SHAPE, np.uint8)
    arr[1:4, 1:5, 2:6] = 1
    arr[3:5, 2:6, 1:4] = 2
    return arr


def _file(tmp_path, sform, s_code, qform, q_code, pixdim=None, name="case.nii"):
    """A label map whose header holds exactly these transforms, codes and voxel sizes."""
    path = tmp_path / name
    path.write_bytes(nifti_with_transforms(_labels(), sform, s_code, qform, q_code, pixdim))
    return path


def _sitk_affine(path):
    """Voxel index -> RAS mm as ITK reads the file (its LPS geometry, x and y negated)."""
    img = sitk.ReadImage(str(path))
    direction = np.array(img.GetDirection()).reshape(3, 3)
    lps = np.eye(4)
    lps[:3, :3] = direction * np.array(img.GetSpacing())
    lps[:3, 3] = img.GetOrigin()
    return np.diag([-1.0, -1.0, 1.0, 1.0]) @ lps


# name: (sform, sform code, qform, qform code, pixdim, which one ITK uses, warned)
CASES = {
    "same sform and qform": (BASE, 1, BASE, 1, None, "sform", False),
    "aligned sform rotated from the qform": (_rotated(10), 2, BASE, 1, None, "qform", True),
    "scanner sform rotated from the qform": (_rotated(10), 1, BASE, 1, None, "sform", True),
    "aligned sform shifted 2 mm": (_shifted([2, 0, 0]), 2, BASE, 1, None, "qform", True),
    "MNI sform, scanner qform": (_rotated(5, "x"), 4, BASE, 1, None, "qform", True),
    "aligned sform only": (_rotated(10), 2, None, 0, None, "sform", False),
    "qform only": (None, 0, _rotated(20, "y"), 1, None, "qform", False),
    "no transform": (None, 0, None, 0, [1.0, 1.5, 2.0], "none", True),
    "sheared sform, scanner qform": (_sheared(), 2, BASE, 1, None, "qform", True),
    "sform voxel sizes unlike pixdim": (_scaled(1.5), 1, None, 0, [1.0, 1.0, 1.0], "sform", True),
    "anisotropic, the sform 0.05 um from the qform": (  # ITK's second test: similar, so the sform
        _shifted([5e-5, 0, 0], BASE @ np.diag([1.2, 1.0, 2.5, 1.0])),
        2,
        BASE @ np.diag([1.2, 1.0, 2.5, 1.0]),
        1,
        None,
        "sform",
        False,
    ),
    "the sform 0.2 um from the qform": (  # not similar by either test: the qform
        _shifted([2e-4, 0, 0]),
        2,
        BASE,
        1,
        None,
        "qform",
        False,
    ),
    # ITK reads |pixdim| as the voxel sizes and reverses the axes whose pixdim is negative.
    "aligned sform, a negative pixdim": (BASE, 2, None, 0, [-1.0, 1.0, 1.0], "sform", True),
    "scanner sform and qform, a negative pixdim": (BASE, 1, _rotated(20), 1, [1.0, -2.0, 1.0], "sform", True),
    "aligned sform, rotated qform, a negative pixdim": (BASE, 2, _rotated(20), 1, [1.0, -2.0, 1.0], "qform", True),
}


@pytest.mark.parametrize("case", list(CASES))
def test_itk_choice_places_voxels_where_simpleitk_does(tmp_path, case):
    sform, s_code, qform, q_code, pixdim, itk_uses, _ = CASES[case]
    path = _file(tmp_path, sform, s_code, qform, q_code, pixdim)
    vol = load_labels(path, affine="itk")
    assert vol.meta["affine_source"] == itk_uses
    np.testing.assert_allclose(vol.affine, _sitk_affine(path), atol=1e-4)
    # Voxel centres, through ITK's own index-to-point mapping.
    img = sitk.ReadImage(str(path))
    for ijk in [(0, 0, 0), (5, 6, 7), (2, 3, 1)]:
        lps = np.array(img.TransformIndexToPhysicalPoint(tuple(int(x) for x in ijk)))
        np.testing.assert_allclose(vol.voxel_to_world(np.array([ijk], float))[0], lps * [-1, -1, 1], atol=1e-4)


@pytest.mark.parametrize("case", list(CASES))
def test_default_is_nibabels_affine_and_warns_only_where_tools_disagree(tmp_path, case):
    sform, s_code, qform, q_code, pixdim, itk_uses, warned = CASES[case]
    path = _file(tmp_path, sform, s_code, qform, q_code, pixdim)
    vol = load_labels(path)
    np.testing.assert_array_equal(vol.affine, nib.load(str(path)).affine)
    assert vol.meta["affine_choice"] == "auto"
    assert bool(vol.meta["warnings"]) == warned, vol.meta["warnings"]
    apart = max_apart(vol.affine, _sitk_affine(path), SHAPE)
    if apart > DISAGREE_MM:  # where the mesh would not overlay the image in 3D Slicer, say so
        assert any("ITK" in w and "3D Slicer" in w for w in vol.meta["warnings"])
    if warned and itk_uses == "qform":
        (w,) = vol.meta["warnings"]
        assert "use the qform for this file" in w and "'qform'" in w
        assert f"{max_apart(vol.affine, nib.load(str(path)).get_qform(), SHAPE):.3g} mm" in w


def test_a_sheared_sform_without_qform_is_read_and_itk_is_refused(tmp_path):
    path = _file(tmp_path, _sheared(), 1, None, 0)
    with pytest.raises(RuntimeError):
        sitk.ReadImage(str(path))  # ITK refuses the file...
    vol = load_labels(path)  # ...nibabel's rule reads it, and says ITK will not
    assert vol.meta["affine_choices"] == ["auto", "sform"]
    assert any("cannot read this file" in w and "shear" in w for w in vol.meta["warnings"])
    with pytest.raises(AffineError, match=r"affine='itk' is not available.*shear.*expected one of 'auto', 'sform'"):
        load_labels(path, affine="itk")


def test_a_qform_with_a_negative_voxel_size_is_read_as_itk_reads_it(tmp_path):
    path = _file(tmp_path, None, 0, _rotated(20), 1, pixdim=[-1.0, 1.0, 1.0])
    with pytest.raises(
        AffineError,
        match=r"affine='auto' is not available, nibabel cannot build it "
        r"\(pixdims\[1,2,3\] should be positive\); expected one of 'qform', 'itk'",
    ):
        load_labels(path)
    vol = load_labels(path, affine="itk")
    np.testing.assert_allclose(vol.affine, _sitk_affine(path), atol=1e-4)
    assert vol.meta["affine_choices"] == ["qform", "itk"]
    assert any("nibabel's default cannot place them" in w for w in vol.meta["warnings"])


def test_explicit_choices_pick_that_transform_and_say_so(tmp_path):
    path = _file(tmp_path, _rotated(10), 2, BASE, 1)
    hdr = nib.load(str(path)).header
    q = load_labels(path, affine="qform")
    np.testing.assert_allclose(q.affine, hdr.get_qform(), atol=1e-12)
    assert q.meta["affine_source"] == "qform"
    (note,) = q.meta["warnings"]
    assert "affine='qform'" in note and "nibabel's default (its sform)" in note
    s = load_labels(path, affine="sform")
    np.testing.assert_allclose(s.affine, hdr.get_sform(), atol=1e-12)
    (note,) = s.meta["warnings"]  # the default's transform, but not where 3D Slicer puts the voxels
    assert "3D Slicer and other ITK-based tools place the voxels" in note and "by its qform" in note
    np.testing.assert_array_equal(q.labels, s.labels)  # the voxels are the same, only placed elsewhere


def test_choices_the_header_lacks_are_refused_by_name(tmp_path):
    only_q = _file(tmp_path, None, 0, BASE, 1, name="q.nii")
    with pytest.raises(AffineError, match=r"affine='sform' is not available, it has no sform \(sform_code 0\)"):
        load_labels(only_q, affine="sform")
    only_s = _file(tmp_path, BASE, 2, None, 0, name="s.nii")
    with pytest.raises(AffineError, match=r"no qform \(qform_code 0\).*expected one of 'auto', 'sform', 'itk'"):
        load_labels(only_s, affine="qform")
    with pytest.raises(ParameterError, match="affine must be one of auto, sform, qform, itk; got 'ras'"):
        load_labels(only_s, affine="ras")
    with pytest.raises(ParameterError, match="affine must be one of"):
        load_labels(tmp_path / "not-read.nii", affine="RAS")  # refused before the file is touched


def test_itk_choice_refuses_zero_voxel_sizes(tmp_path):
    path = _file(tmp_path, BASE, 2, None, 0, pixdim=[1.0, 0.0, 1.0])
    assert load_labels(path).affine[1, 1] == -1.0  # the sform has the sizes
    with pytest.raises(AffineError, match=r"pixdim\) 1 x 0 x 1 mm and affine='itk' builds its affine from them"):
        load_labels(path, affine="itk")


def test_a_zero_voxel_axis_in_both_transforms_is_refused_without_numpy_warnings(tmp_path):
    """sform and qform with a zero column (pixdim 0): every choice is refused by name, and
    working out ITK's transform and the distances between them warns of nothing (no numpy
    'invalid value' warning on such a fuzzed header)."""
    import warnings

    flat = np.diag([1.0, 1.0, 0.0, 1.0])
    path = _file(tmp_path, flat, 1, np.eye(4), 1, pixdim=[1.0, 1.0, 0.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        with pytest.raises(AffineError, match="affine is singular"):
            load_labels(path)
        with pytest.raises(AffineError, match=r"pixdim\) 1 x 1 x 0 mm and affine='itk' builds its affine"):
            load_labels(path, affine="itk")


def test_a_broken_quaternion_is_ignored_where_the_sform_places_the_voxels(tmp_path):
    img = nib.Nifti1Image(_labels(), BASE)
    img.set_sform(BASE, code=2)
    img.set_qform(BASE, code=1)
    raw = bytearray(img.to_bytes())
    hdr = nib.Nifti1Header.from_fileobj(io.BytesIO(bytes(raw[:348])))
    hdr["quatern_b"], hdr["quatern_c"], hdr["quatern_d"] = 0.9, 0.9, 0.9  # |(b, c, d)| > 1
    path = tmp_path / "broken_q.nii.gz"
    path.write_bytes(gzip.compress(hdr.binaryblock + bytes(raw[348:])))
    vol = load_labels(path)
    np.testing.assert_allclose(vol.affine, BASE)
    assert any("qform cannot be read" in w for w in vol.meta["warnings"])


@pytest.mark.parametrize("case", ["brats_2013_pat0001_1", "brats_2013_pat0002_1"])
def test_real_brats_and_the_sample_have_nothing_to_warn(case):
    path = brats_path(case)
    vol = load_labels(path)
    assert vol.meta["warnings"] == []
    np.testing.assert_allclose(load_labels(path, affine="itk").affine, vol.affine, atol=1e-6)
    np.testing.assert_allclose(_sitk_affine(path), vol.affine, atol=1e-6)
    from meshsmooth.sample import SAMPLE_PATH, load_sample

    assert load_sample().meta["warnings"] == []
    np.testing.assert_allclose(_sitk_affine(SAMPLE_PATH), load_sample().affine, atol=1e-6)


def test_choices_match_the_cli():
    from meshsmooth.cli.commands import build_parser

    args = build_parser().parse_args(["run", "--affine", "itk"])
    assert args.affine == "itk" and AFFINE_CHOICES == ("auto", "sform", "qform", "itk")


def test_pipeline_notes_carry_the_warning(tmp_path):
    from meshsmooth.pipeline import run_pipeline

    path = _file(tmp_path, _shifted([2, 0, 0]), 2, BASE, 1)
    result = run_pipeline(load_labels(path), selection=["1"], iterations=2)
    assert any("use the qform for this file" in n for n in result.notes)
    record = result.metrics_record()
    assert any("use the qform for this file" in n for n in record["notes"])
    assert record["volume"]["affine_choice"] == "auto" and record["volume"]["affine_source"] == "sform"
    np.testing.assert_allclose(record["volume"]["affine_ras"], nib.load(str(path)).get_sform())


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "meshsmooth", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )


def test_cli_affine_option_moves_the_mesh_onto_slicers_image(tmp_path):
    path = _file(tmp_path, _shifted([2, 0, 0]), 2, BASE, 1)
    bounds = {}
    for choice in ("auto", "itk"):
        out = tmp_path / choice
        proc = _cli(
            "run", path, "--labels", "1", "--iterations", "0", "--format", "obj", "--out", out, "--affine", choice
        )
        assert proc.returncode == 0, proc.stderr
        rec = json.loads((out / "metrics.json").read_text())
        warned = any("use the qform for this file" in n for n in rec["notes"])
        assert warned == (choice == "auto")
        if choice == "auto":  # on stderr, before the work, and not again among the notes
            (line,) = [ln for ln in proc.stderr.splitlines() if "use the qform for this file" in ln]
            assert line.startswith("meshsmooth: warning: ")
            assert "use the qform for this file" not in proc.stdout
        (mesh_file,) = [out / f for f in rec["files"].values()]
        assert rec["volume"]["affine_choice"] == choice
        v = np.array(
            [[float(x) for x in ln.split()[1:4]] for ln in mesh_file.read_text().splitlines() if ln.startswith("v ")]
        )
        bounds[choice] = v.min(axis=0)
    # The sform is the qform moved 2 mm along x: the ITK-placed mesh is 2 mm back.
    np.testing.assert_allclose(bounds["auto"] - bounds["itk"], [2.0, 0.0, 0.0], atol=1e-6)


def test_cli_warns_even_when_quiet(tmp_path):
    path = _file(tmp_path, _shifted([2, 0, 0]), 2, BASE, 1)
    proc = _cli("run", path, "--labels", "1", "--iterations", "0", "--out", tmp_path / "o", "--quiet")
    assert proc.returncode == 0 and proc.stdout == ""
    assert [ln for ln in proc.stderr.splitlines() if ln.startswith("meshsmooth: warning: ")]


def test_cli_refuses_an_unavailable_choice_cleanly(tmp_path):
    path = _file(tmp_path, BASE, 2, None, 0)
    out = tmp_path / "out"
    proc = _cli("run", path, "--affine", "qform", "--out", out)
    assert proc.returncode == 2, proc.stderr
    (line,) = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert line.startswith("meshsmooth: error: ") and "affine='qform' is not available" in line
    assert not out.exists() or not any(out.iterdir())


def test_batch_settings_check_and_record_the_choice(tmp_path):
    from meshsmooth.batch.runner import BatchSettings
    from meshsmooth.cli.batch import settings_from_args
    from meshsmooth.cli.commands import build_parser

    args = build_parser().parse_args(["batch", str(tmp_path), "--out", str(tmp_path / "o"), "--affine", "itk"])
    assert settings_from_args(args).affine == "itk"

    assert BatchSettings(affine="itk").to_dict()["affine"] == "itk"
    assert BatchSettings(affine="itk").digest() != BatchSettings().digest()
    with pytest.raises(ParameterError, match="affine must be one of auto, sform, qform, itk, got 'x'"):
        BatchSettings(affine="x")


def test_batch_rows_carry_the_warning_and_the_transform_used(tmp_path):
    from meshsmooth.batch.results import read_results
    from meshsmooth.batch.runner import BatchSettings, run_batch

    root = tmp_path / "in"
    root.mkdir()
    _file(root, _shifted([2, 0, 0]), 2, BASE, 1, name="moved.nii")
    _file(root, BASE, 1, BASE, 1, name="plain.nii")
    for choice in ("auto", "itk"):
        out = tmp_path / choice
        run_batch(
            root,
            out,
            settings=BatchSettings(selection=("1",), iterations=2, affine=choice),
            workers=0,
            progress=False,
            report=False,
        )
        rows = {r["case"]: r for r in read_results(out / "results.csv")}
        assert json.loads(rows["plain"]["case.notes"]) == [] and rows["plain"]["case.affine_source"] == "sform"
        moved = json.loads(rows["moved"]["case.notes"])  # a JSON list in one cell
        if choice == "auto":
            assert rows["moved"]["case.affine_source"] == "sform"
            assert any("use the qform for this file" in n for n in moved)
            _report_lists_the_note(out)
        else:
            assert rows["moved"]["case.affine_source"] == "qform"
            assert any("affine='itk' (its qform)" in n for n in moved)


def _random_affine(rng):
    out = np.eye(4)
    if rng.random() < 0.5:
        rot = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
    else:
        rot = np.diag(rng.choice([-1.0, 1.0], 3))
    out[:3, :3] = rot * rng.choice([0.5, 1.0, 1.2, 2.0, 3.3], 3)
    if rng.random() < 0.15:
        out[0, 1] += rng.uniform(-0.3, 0.3)  # shear: ITK ignores such an sform
    out[:3, 3] = rng.uniform(-200, 200, 3)
    return out


def test_itk_choice_agrees_with_simpleitk_on_random_headers(tmp_path):
    """120 random headers: transforms present or not, every code, rotations, flips, shear,
    an sform 0 to 0.5 mm from the qform, unusual (and negative) pixdim. Wherever ITK reads
    the file, affine='itk' places every voxel where it does; where ITK refuses, so do we.
    (The same generator over 1,200 headers, seeds 0-3, found no disagreement.)"""
    sitk.ProcessObject_SetGlobalWarningDisplay(False)
    rng = np.random.default_rng(20261214)
    refused = 0
    for i in range(120):
        s = _random_affine(rng) if rng.random() < 0.8 else None
        q = None
        if rng.random() < 0.8:
            q = _random_affine(rng) if (rng.random() < 0.5 or s is None) else s.copy()
            if s is not None and rng.random() < 0.3:
                q = s.copy()
                q[:3, 3] += rng.choice([0.0, 1e-6, 5e-5, 2e-4, 0.5])
        s_code = int(rng.choice([1, 2, 3, 4])) if s is not None else 0
        q_code = int(rng.choice([1, 2])) if q is not None else 0
        pixdim = list(rng.choice([0.5, 1.0, 2.0, -1.0], 3)) if rng.random() < 0.3 else None
        path = _file(tmp_path, s, s_code, q, q_code, pixdim, name=f"random{i}.nii")
        try:
            ref = _sitk_affine(path)
        except RuntimeError:
            ref = None
        try:
            ours = load_labels(path, affine="itk").affine
        except AffineError:
            ours = None
        assert (ref is None) == (ours is None), (i, s_code, q_code, pixdim)
        if ref is None:
            refused += 1
        else:
            np.testing.assert_allclose(ours, ref, atol=2e-4, err_msg=f"header {i}")
    assert 0 < refused < 30  # the generator does reach ITK's refusals, and mostly readable files


def _report_lists_the_note(out):
    """The batch report (HTML) and the app's batch page list the case and its warning."""
    from streamlit.testing.v1 import AppTest

    from meshsmooth.batch.report import case_notes, render_report
    from meshsmooth.batch.results import read_results

    rows = read_results(out / "results.csv", parse=False)
    (noted,) = case_notes(rows)
    assert noted["case"] == "moved" and any("use the qform for this file" in n for n in noted["notes"])
    page = render_report(rows)
    assert "<h2>Notes</h2>" in page and "use the qform for this file" in page
    at = AppTest.from_file(str(ROOT / "pages" / "batch_report.py"), default_timeout=60).run()
    at.text_input(key="batch_report_folder").input(str(out)).run()
    assert not at.exception
    assert "Notes" in [h.value for h in at.subheader]
    table = next(d.value for d in at.dataframe if list(d.value.columns) == ["case", "notes"])
    assert list(table["case"]) == ["moved"] and "use the qform for this file" in table["notes"][0]
