"""Schemas, composite regions and label statistics against voxel counts."""

import numpy as np
import pytest

from meshsmooth.core.errors import EmptyLabelError, ParameterError
from meshsmooth.core.labels import detect_schema, label_table, resolve_selection
from meshsmooth.core.volume import LabelVolume
from meshsmooth.io.nifti import load_labels
from tests.conftest import BRATS_VOXELS


def vol_with(values, spacing=(1, 1, 1)):
    lab = np.zeros((20, 6, 6), np.uint8)
    for i, v in enumerate(values):
        lab[1 + 3 * i : 3 + 3 * i, 1:5, 1:5] = v
    return LabelVolume(lab, np.diag([*spacing, 1.0]))


@pytest.mark.parametrize(
    "values, key",
    [
        ([1, 2, 3, 4], "brats2015"),
        ([1, 2, 4], "brats2021"),
        ([2, 4], "brats2021"),
        ([1, 2, 3], "brats2023"),
        ([1, 7], "generic"),
        ([5], "generic"),
        ([1], "generic"),
    ],
)
def test_detection(values, key):
    assert detect_schema(vol_with(values)).schema.key == key


def test_outside_schema_says_why_and_override_wins():
    det = detect_schema(vol_with([1, 2, 9]))
    assert det.schema.key == "generic" and "outside" in det.reason
    over = detect_schema(vol_with([1, 2, 9]), override="brats2023")
    assert over.schema.key == "brats2023" and over.overridden and "[9]" in over.reason
    with pytest.raises(ParameterError, match="unknown label schema"):
        detect_schema(vol_with([1]), override="brats1999")


@pytest.mark.parametrize(
    "name, key",
    [
        ("BraTS-GLI-02073-100", "brats2024"),  # BraTS 2024 post-treatment naming
        ("BraTS-GLI-02073-100-seg.nii.gz", "brats2024"),
        ("BraTS2021_00001", "brats2015"),  # older naming: the older convention
        ("BraTS-PED-00001-000", "brats2015"),  # other cohorts have their own conventions
        ("OTMultiClass", "brats2015"),
        ("case7", "brats2015"),
    ],
)
def test_a_4_in_a_file_named_as_recent_brats_is_the_resection_cavity(name, key):
    v = vol_with([1, 2, 3, 4])
    v = LabelVolume(v.labels, v.affine, name=name.split(".")[0], meta={"filename": name})
    det = detect_schema(v)
    assert det.schema.key == key
    if key == "brats2015":  # the reason says how to get the other reading
        assert "BraTS 2024 post-treatment" in det.reason and "resection cavity" in det.reason


def test_regions_of_brats2024_leave_the_resection_cavity_out():
    v = vol_with([1, 2, 3, 4])
    sel = resolve_selection(v, schema=detect_schema(v, override="brats2024").schema)
    assert sel == {
        "non_enhancing_core": [1],
        "edema": [2],
        "enhancing": [3],
        "resection_cavity": [4],
        "whole_tumor": [1, 2, 3],
        "tumor_core": [1, 3],
        "enhancing_tumor": [3],
    }
    # Pre-2023 BraTS reads the same values as tumour: the cavity would be 'enhancing'.
    assert resolve_selection(v)["enhancing_tumor"] == [4]


def test_cli_schema_choices_are_the_schemas():
    from meshsmooth.cli.commands import build_parser
    from meshsmooth.core.labels import SCHEMAS

    for cmd in (["run"], ["compare"]):
        action = next(
            a for a in build_parser()._subparsers._group_actions[0].choices[cmd[0]]._actions if a.dest == "schema"
        )
        assert tuple(action.choices) == tuple(SCHEMAS)


def test_regions_of_brats2023():
    sel = resolve_selection(vol_with([1, 2, 3]))
    assert sel == {
        "necrotic": [1],
        "edema": [2],
        "enhancing": [3],
        "whole_tumor": [1, 2, 3],
        "tumor_core": [1, 3],
        "enhancing_tumor": [3],
    }


def test_selection_by_value_name_and_region():
    v = vol_with([1, 2, 4])
    assert resolve_selection(v, ["2", "enhancing", "tumor_core"]) == {
        "edema": [2],
        "enhancing": [4],
        "tumor_core": [1, 4],
    }
    with pytest.raises(EmptyLabelError, match="label 3 is not in the volume"):
        resolve_selection(v, [3])
    with pytest.raises(ParameterError, match="unknown label or region 'tumour'"):
        resolve_selection(v, ["tumour"])


def test_table_counts_volumes_and_components():
    v = vol_with([1, 2, 1], spacing=(0.5, 1.0, 2.0))
    rows = {r["name"]: r for r in label_table(v)}
    assert rows["necrotic"]["voxels"] == 64 and rows["necrotic"]["components"] == 2
    assert rows["edema"]["volume_mm3"] == pytest.approx(32 * 1.0)
    # Labels {1, 2} read as BraTS 2023; the three blocks are a voxel apart.
    assert rows["whole_tumor"]["voxels"] == 96 and rows["whole_tumor"]["components"] == 3
    assert rows["tumor_core"]["labels"] == [1]
    assert rows["necrotic"]["volume_ml"] == pytest.approx(0.064)


def test_real_brats_table(brats_case):
    case, path = brats_case
    rows = {r["name"]: r for r in label_table(load_labels(path))}
    counts = BRATS_VOXELS[case]
    assert rows["necrotic"]["voxels"] == counts[1]
    assert rows["whole_tumor"]["voxels"] == sum(counts.values())
    assert rows["tumor_core"]["voxels"] == counts[1] + counts[3] + counts[4]
    assert rows["non_enhancing"]["components"] > 10  # fragmented, as real data is


@pytest.mark.parametrize("no_numba", ["", "1"])
@pytest.mark.parametrize("connectivity", [1, 2, 3])
def test_table_components_match_scipy_on_every_label_and_region(monkeypatch, no_numba, connectivity):
    # Compiled: each label's components and their contacts in one pass, regions joined
    # at the contacts; NumPy: scipy per item. Both against ndimage.label of each mask.
    from scipy import ndimage

    monkeypatch.setenv("MESHSMOOTH_NO_NUMBA", no_numba)
    rng = np.random.default_rng(connectivity)
    structure = ndimage.generate_binary_structure(3, connectivity)
    for trial in range(25):
        shape = tuple(int(s) for s in rng.integers(2, 16, 3))
        lab = ((rng.random(shape) < 0.2 + 0.5 * rng.random()) * rng.choice([1, 2, 3, 4], shape)).astype(
            [np.uint8, np.uint16][trial % 2]
        )
        lab[0, 0, 0] = 4  # at least one label
        v = LabelVolume(lab if trial % 3 else np.asfortranarray(lab), np.eye(4))
        for row in label_table(v, connectivity=connectivity):
            want = ndimage.label(np.isin(lab, row["labels"]), structure=structure)[1]
            assert row["components"] == want, (trial, row["name"])


def test_table_refuses_an_unknown_connectivity():
    with pytest.raises(ParameterError, match="connectivity must be 1, 2 or 3"):
        label_table(vol_with([1]), connectivity=4)


def test_component_kernel_gives_the_same_with_either_work_array():
    # int32 work space below 2**31 voxels, int64 above: both builds agree.
    pytest.importorskip("numba")
    from meshsmooth.core._voxel_kernels import label_components
    from meshsmooth.core.labels import _back_offsets

    rng = np.random.default_rng(3)
    lab = ((rng.random((9, 11, 7)) < 0.4) * rng.integers(1, 4, (9, 11, 7))).astype(np.uint8)
    got = [label_components(lab, _back_offsets(1), np.empty(lab.size, t)) for t in (np.int32, np.int64)]
    assert np.array_equal(got[0][0], got[1][0]) and np.array_equal(got[0][1], got[1][1])
    assert len(got[0][0]) > 5 and len(got[0][1]) > 5
