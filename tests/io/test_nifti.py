"""Loading label maps: real files, every dtype, and every bad input with its message."""

import gzip

import numpy as np
import pytest

from meshsmooth.core.errors import (
    AffineError,
    EmptyLabelError,
    InputFileError,
    LabelMapError,
    MeshsmoothError,
    ResourceLimitError,
)
from meshsmooth.io.nifti import load_labels
from tests.conftest import BRATS_VOXELS, brats_path
from tests.helpers_nifti import nifti_bytes, set_header_field


def small_labels():
    lab = np.zeros((8, 9, 10), np.uint8)
    lab[2:5, 3:6, 4:8] = 1
    lab[5:7, 3:6, 4:8] = 2
    return lab


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.int8, np.uint8, np.int16, np.uint16, np.int32])
@pytest.mark.parametrize("gz", [True, False])
def test_every_dtype_loads_the_same_labels(dtype, gz):
    lab = small_labels()
    vol = load_labels(nifti_bytes(lab, gz=gz, dtype=dtype))
    assert np.array_equal(vol.labels, lab)
    assert np.issubdtype(vol.labels.dtype, np.integer)
    assert vol.meta["source_dtype"] == np.dtype(dtype).name


def test_float_mask_is_rounded_not_truncated():
    lab = small_labels().astype(np.float64) * 0.99999997
    vol = load_labels(nifti_bytes(lab, dtype=np.float64))
    assert np.array_equal(vol.labels, small_labels())


def test_path_and_bytes_give_the_same_volume(tmp_path):
    p = tmp_path / "case01_seg.nii.gz"
    p.write_bytes(nifti_bytes(small_labels()))
    a, b = load_labels(p), load_labels(p.read_bytes(), name="x")
    assert np.array_equal(a.labels, b.labels) and np.allclose(a.affine, b.affine)
    assert a.name == "case01_seg" and b.name == "x"


def test_singleton_fourth_dimension_is_squeezed():
    vol = load_labels(nifti_bytes(small_labels()[..., None]))
    assert vol.shape == (8, 9, 10)


def test_affine_spacing_and_axcodes_are_kept():
    aff = np.diag([-0.5, -0.5, 3.0, 1.0])
    aff[:3, 3] = [10, 20, -5]
    vol = load_labels(nifti_bytes(small_labels(), aff))
    assert np.allclose(vol.affine, aff)
    assert np.allclose(vol.spacing, [0.5, 0.5, 3.0])
    assert vol.axcodes == ("L", "P", "S")
    assert vol.voxel_volume == pytest.approx(0.75)


def test_real_brats_case(brats_case):
    case, path = brats_case
    vol = load_labels(path)
    assert vol.shape == (240, 240, 155)
    assert vol.name == case
    assert vol.label_counts == BRATS_VOXELS[case]
    assert vol.meta["source_dtype"] == "float32"
    assert np.allclose(np.diag(vol.affine)[:3], [-1, -1, 1])


def test_real_brainmask_rounds_to_one():
    vol = load_labels(brats_path("brats_2013_pat0001_1", "brainmask"))
    assert vol.present_labels == [1]
    assert vol.label_counts[1] > 1_000_000


def bad_inputs():
    lab = small_labels()
    raw = nifti_bytes(lab, gz=False)
    good_gz = nifti_bytes(lab)
    nan = lab.astype(np.float32)
    nan[0, 0, 0] = np.nan
    inf = lab.astype(np.float32)
    inf[1, 1, 1] = np.inf
    prob = np.linspace(0, 1, lab.size).reshape(lab.shape).astype(np.float32)
    big = set_header_field(raw, "dim", [3, 4000, 4000, 4000, 1, 1, 1, 1])
    # nibabel refuses to save such affines, but such files exist: edit the header.
    singular = gzip.compress(set_header_field(set_header_field(raw, "srow_z", [0, 0, 0, 0]), "qform_code", 0))
    nan_aff = gzip.compress(set_header_field(set_header_field(raw, "srow_x", [1, 0, 0, np.nan]), "qform_code", 0))
    bomb = gzip.compress(raw[:352] + b"\0" * (40 << 20), mtime=0)
    return {
        "empty": (b"", InputFileError, "empty"),
        "random bytes": (np.random.default_rng(0).bytes(5000), InputFileError, "not a NIfTI"),
        "random gzip-named bytes": (b"\x1f\x8b" + np.random.default_rng(1).bytes(3000), InputFileError, "gzip"),
        "truncated gzip": (good_gz[: len(good_gz) // 2], InputFileError, "truncated"),
        "truncated nii": (raw[: len(raw) - 100], InputFileError, "truncated"),
        "gzip of text": (gzip.compress(b"hello world " * 100), InputFileError, "not a NIfTI"),
        "enormous header": (big, ResourceLimitError, "4000 x 4000 x 4000"),
        "2D image": (nifti_bytes(lab[:, :, 0]), LabelMapError, "2D"),
        "4D with 3 volumes": (nifti_bytes(np.stack([lab] * 3, -1)), LabelMapError, "3 volumes"),
        "NaN labels": (nifti_bytes(nan), LabelMapError, "NaN"),
        "infinite labels": (nifti_bytes(inf), LabelMapError, "infinite"),
        "probability map": (nifti_bytes(prob), LabelMapError, "threshold"),
        "negative labels": (nifti_bytes(lab.astype(np.int16) - 1), LabelMapError, "negative"),
        "all background": (nifti_bytes(np.zeros_like(lab)), EmptyLabelError, "no foreground"),
        "singular affine": (singular, AffineError, "singular"),
        "NaN affine": (nan_aff, AffineError, "NaN"),
        "gzip bomb": (bomb, ResourceLimitError, "while decompressing"),
    }


BAD = bad_inputs()


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_gives_a_clear_error(case):
    data, exc, words = BAD[case]
    kwargs = {"max_bytes": 16 << 20} if case == "gzip bomb" else {}
    with pytest.raises(exc, match=words) as info:
        load_labels(data, **kwargs)
    assert isinstance(info.value, MeshsmoothError)
    assert isinstance(info.value, (ValueError, MemoryError))


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(InputFileError, match="no such file"):
        load_labels(tmp_path / "absent.nii.gz")
    with pytest.raises(InputFileError, match="not a file"):
        load_labels(tmp_path)


def test_threshold_turns_a_probability_map_into_a_mask():
    prob = np.zeros((10, 10, 10), np.float32)
    prob[3:7, 3:7, 3:7] = 0.8
    prob[0, 0, 0] = 0.3
    vol = load_labels(nifti_bytes(prob), threshold=0.5)
    assert vol.label_counts == {1: 64}


def _with_extension(lab, dtype=np.float32):
    import nibabel as nib

    img = nib.Nifti1Image(lab.astype(dtype), np.diag([1.5, 1.0, 2.0, 1.0]))
    img.set_sform(img.affine, code=1)
    img.header.extensions.append(nib.nifti1.Nifti1Extension(6, b"written by a tool that comments"))
    return img.to_bytes()


@pytest.mark.parametrize("no_numba", ["", "1"])
def test_header_extensions_are_read(monkeypatch, no_numba):
    # AFNI and others write header extensions between the header and the data
    # (vox_offset > 352); such files were refused as "unreadable" before.
    monkeypatch.setenv("MESHSMOOTH_NO_NUMBA", no_numba)
    lab = small_labels()
    raw = _with_extension(lab)
    for data in (raw, gzip.compress(raw)):
        vol = load_labels(data)
        assert np.array_equal(vol.labels, lab)
        assert np.allclose(np.diag(vol.affine)[:3], [1.5, 1.0, 2.0])


def _streaming_corpus():
    """.nii.gz inputs for the streamed load and its fallbacks, with names."""
    import nibabel as nib

    lab = small_labels()
    raw = nifti_bytes(lab, gz=False, dtype=np.float32)
    corpus = {
        f"{np.dtype(t).name}": nifti_bytes(lab, dtype=t)
        for t in (np.float32, np.float64, np.int8, np.uint8, np.int16, np.uint16)
    }
    big_endian = nib.Nifti1Image(lab.astype(np.float32), np.eye(4), nib.Nifti1Header(endianness=">"))
    corpus["big-endian float32"] = gzip.compress(big_endian.to_bytes())
    corpus["nifti-2"] = gzip.compress(nib.Nifti2Image(lab.astype(np.float32), np.eye(4)).to_bytes())
    corpus["extension"] = gzip.compress(_with_extension(lab))
    corpus["scaled"] = gzip.compress(set_header_field(set_header_field(raw, "scl_slope", 2.0), "scl_inter", 0.0))
    almost = lab.astype(np.float32)
    almost[almost == 1] = np.float32(0.99999997)
    corpus["0.99999997"] = nifti_bytes(almost)
    corpus["label 300"] = nifti_bytes(np.where(lab == 2, 300, lab.astype(np.int32)).astype(np.float32))
    corpus["label 300 int16"] = nifti_bytes(np.where(lab == 2, 300, lab.astype(np.int32)).astype(np.int16))
    corpus["two members"] = gzip.compress(raw[:500]) + gzip.compress(raw[500:])
    corpus["padding after the member"] = gzip.compress(raw) + b"\0" * 64
    corpus["a second member"] = gzip.compress(raw) + gzip.compress(b"more")
    corpus["a corrupt second member"] = gzip.compress(raw) + b"\x1f\x8b" + bytes(range(40))
    corpus["bytes after the data"] = gzip.compress(raw + b"trailing bytes")
    corpus["data short by one voxel"] = gzip.compress(raw[:-4])
    corpus["data short by one byte"] = gzip.compress(raw[:-1])
    good = gzip.compress(raw)
    corpus["truncated stream"] = good[: len(good) - 12]
    corrupt = bytearray(good)
    corrupt[len(good) // 2] ^= 0xFF
    corpus["corrupt stream"] = bytes(corrupt)
    corpus.update({f"bad: {k}": v[0] for k, v in BAD.items() if v[0][:2] == b"\x1f\x8b"})
    return corpus


STREAMING = _streaming_corpus()


def _outcome(data, **kwargs):
    try:
        vol = load_labels(data, **kwargs)
    except MeshsmoothError as exc:
        return type(exc).__name__, str(exc)
    return (
        vol.labels.tobytes(order="A"),
        vol.labels.dtype.str,
        vol.labels.shape,
        vol.labels.flags.f_contiguous,
        vol.affine.tobytes(),
        repr(sorted(vol.meta.items())),
    )


@pytest.mark.parametrize("piece, feed", [(1 << 19, 1 << 16), (24, 7), (8, 1)])
@pytest.mark.parametrize("name", sorted(STREAMING))
def test_streamed_load_equals_the_general_path(monkeypatch, name, piece, feed):
    # The streamed load (numba in use) against the general one (numba off): the same
    # labels, layout, affine and metadata, or the same error and message; tiny
    # pieces put voxel and header boundaries across pieces.
    import meshsmooth.io.nifti as nifti

    data = STREAMING[name]
    kwargs = {"max_bytes": 16 << 20} if "bomb" in name else {}
    monkeypatch.setattr(nifti, "_STREAM_PIECE", piece)
    monkeypatch.setattr(nifti, "_STREAM_INPUT", feed)
    monkeypatch.setenv("MESHSMOOTH_NO_NUMBA", "")
    streamed = _outcome(data, **kwargs)
    monkeypatch.setenv("MESHSMOOTH_NO_NUMBA", "1")
    assert streamed == _outcome(data, **kwargs)


def test_the_common_case_is_streamed():
    import meshsmooth.io.nifti as nifti

    def streamed(name):
        return nifti._inflate_small_labels(STREAMING[name], 1 << 29, "x") is not None

    for name in (
        "float32",
        "float64",
        "uint8",
        "int8",
        "nifti-2",
        "extension",
        "padding after the member",
        "bytes after the data",
    ):
        assert streamed(name), name
    for name in (
        "int16",
        "uint16",
        "big-endian float32",
        "scaled",
        "0.99999997",
        "label 300",
        "two members",
        "a second member",
        "data short by one voxel",
        "truncated stream",
        "corrupt stream",
    ):
        assert not streamed(name), name
    path = brats_path("brats_2013_pat0001_1")
    if path is not None:
        assert nifti._inflate_small_labels(path.read_bytes(), 1 << 29, "x") is not None


@pytest.mark.parametrize("no_numba", ["", "1"])
def test_an_unset_data_offset_reads_the_data_after_the_header(monkeypatch, no_numba):
    # Some writers leave vox_offset 0 in a single-file .nii: the data then starts right
    # after the header (352), and was read from byte 0 (the header as voxels) before.
    import nibabel as nib

    monkeypatch.setenv("MESHSMOOTH_NO_NUMBA", no_numba)
    lab = small_labels()
    for dtype in (np.uint8, np.float32):
        raw = set_header_field(nifti_bytes(lab, gz=False, dtype=dtype), "vox_offset", 0)
        for data in (raw, gzip.compress(raw)):
            assert np.array_equal(load_labels(data).labels, lab)
    scaled = set_header_field(
        set_header_field(nifti_bytes(lab, gz=False, dtype=np.uint8), "vox_offset", 0), "scl_slope", 2.0
    )  # read through nibabel's scaling
    assert np.array_equal(load_labels(scaled).labels, 2 * lab)
    two = nib.Nifti2Image(lab, np.eye(4)).to_bytes()
    hdr = nib.Nifti2Header.from_fileobj(__import__("io").BytesIO(two), check=False)
    hdr["vox_offset"] = 0
    assert np.array_equal(load_labels(hdr.binaryblock + two[540:]).labels, lab)
