"""Loading NIfTI label maps from a path or from bytes (an upload), defensively.

Everything is done in memory: a ``.nii.gz`` is decompressed with a cap on the
decompressed size (a gzip bomb is refused while decompressing, not after), the
header is checked before the data array is touched (a header declaring an
enormous volume is refused before anything is allocated), and labels are read
from ``dataobj`` and rounded (never truncated: masks are stored as 0.99999997).

The common case, a one-member ``.nii.gz`` of float or 8-bit voxels that are all
exact integers in [0, 255], is inflated in pieces that are converted to uint8
while in cache, without the decompressed file in memory
(:func:`_inflate_small_labels`: BraTS pat0001 38-44 -> 16-17 ms); anything else
is read whole, as before.
"""

from __future__ import annotations

import hashlib
import os
import struct
import zlib
from pathlib import Path

import numpy as np

from meshsmooth.core.errors import (
    AffineError,
    EmptyLabelError,
    InputFileError,
    LabelMapError,
    ParameterError,
    ResourceLimitError,
)
from meshsmooth.core.kernels import exact_uint8, exact_uint8_into, numba_enabled
from meshsmooth.core.naming import case_name_from_filename, sanitize_name
from meshsmooth.core.volume import LabelVolume, validate_affine
from meshsmooth.io.nifti_transforms import AFFINE_CHOICES, check_affine_choice, transform_choices

__all__ = ["load_labels", "DEFAULT_MAX_BYTES", "LABEL_TOLERANCE"]

#: Memory budget of one image: the decompressed file and the data array it
#: declares must each stay under this many bytes (512 MiB: a 512^3 uint16 map,
#: or 14 BraTS volumes stored as float32). It bounds what a gzip bomb can cost.
DEFAULT_MAX_BYTES = 512 << 20
#: Labels further than this from an integer are refused (probability maps...).
LABEL_TOLERANCE = 1e-3

_GZIP_MAGIC = b"\x1f\x8b"

try:  # ISA-L inflates gzip about twice as fast as zlib (0.06 s vs 0.14 s on a BraTS label map)
    from isal import isal_zlib as _zlib

    _ZLIB_ERRORS = (_zlib.error, zlib.error)
except ImportError:  # pragma: no cover - optional speed-up
    _zlib = zlib
    _ZLIB_ERRORS = (zlib.error,)


def _mib(n: int) -> str:
    return f"{n / 2**20:,.1f} MiB"


def _read_source(source, max_bytes: int) -> tuple[bytes, str]:
    """Raw bytes of ``source`` (path or bytes-like) and a display name."""
    if isinstance(source, (bytes, bytearray, memoryview)):
        return bytes(source), "uploaded file"
    if hasattr(source, "read") and not isinstance(source, (str, os.PathLike)):
        data = source.read(max_bytes + 1)
        if len(data) > max_bytes:
            raise ResourceLimitError(f"file is larger than the {_mib(max_bytes)} limit")
        return bytes(data), getattr(source, "name", "uploaded file")
    path = Path(source)
    if not path.exists():
        raise InputFileError(f"no such file: {path}")
    if not path.is_file():
        raise InputFileError(f"not a file: {path} (expected a .nii or .nii.gz label map)")
    size = path.stat().st_size
    if size > max_bytes:
        raise ResourceLimitError(f"{path.name} is {_mib(size)} on disk, over the {_mib(max_bytes)} limit of one image")
    return path.read_bytes(), path.name


def _gunzip_capped(data: bytes, max_bytes: int, display: str) -> bytes:
    """Decompress a gzip stream, refusing as soon as the output passes ``max_bytes``.

    Each member is inflated in one call capped at the remaining budget plus one
    byte (``max_length``), so a normal file costs one output buffer and no join
    copy, and a gzip bomb stops at the cap. Uses ISA-L (``isal``, about 2x
    faster) when installed, else :mod:`zlib`; both inflate the same bytes.
    """
    out = []
    total = 0
    pos = 0
    view = memoryview(data)
    # Concatenated gzip members are legal; loop over them.
    while pos < len(data):
        d = _zlib.decompressobj(16 + _zlib.MAX_WBITS)
        try:
            piece = d.decompress(view[pos:], max_bytes - total + 1)
        except _ZLIB_ERRORS:
            # The library's own wording differs between zlib and ISA-L; ours does not.
            raise InputFileError(
                f"{display} is not a valid gzip stream (its compressed data is corrupt); expected .nii.gz"
            ) from None
        total += len(piece)
        if total > max_bytes:
            raise ResourceLimitError(
                f"{display} decompresses to more than {_mib(max_bytes)} (the limit of one "
                "image); refused while decompressing (a label map this large, or a gzip bomb)"
            )
        out.append(piece)
        if not d.eof:
            raise InputFileError(
                f"{display} is a truncated gzip file (the compressed stream ends early); "
                "re-export or re-upload the complete file"
            )
        rest = d.unused_data
        pos = len(data) - len(rest)
        if not rest or not rest.startswith(_GZIP_MAGIC):
            break  # trailing padding after the last member is ignored, as gzip does
    return out[0] if len(out) == 1 else b"".join(out)


#: Output bytes inflated per step by :func:`_inflate_small_labels` (a multiple of 8),
#: small enough to stay in cache between inflating and converting, and compressed
#: bytes fed per call (each call copies what it leaves of them).
_STREAM_PIECE = 1 << 19
_STREAM_INPUT = 1 << 16


class _Inflater:
    """Exact-length reads from one gzip member of ``data``, fed in small pieces."""

    def __init__(self, data: bytes):
        self._d = _zlib.decompressobj(16 + _zlib.MAX_WBITS)
        self._view = memoryview(data)
        self._pos = 0
        self._tail = b""

    def read(self, k: int) -> bytes:
        """The next ``k`` bytes of the member's output; fewer only where it (or the input) ends."""
        parts, got = [], 0
        while got < k and not self._d.eof:
            if not self._tail:
                if self._pos >= len(self._view):
                    break
                self._tail = self._view[self._pos : self._pos + _STREAM_INPUT]
                self._pos += _STREAM_INPUT
            piece = self._d.decompress(self._tail, k - got)
            self._tail = self._d.unconsumed_tail
            if piece:
                parts.append(piece)
                got += len(piece)
        return parts[0] if len(parts) == 1 else b"".join(parts)

    @property
    def eof(self) -> bool:
        return self._d.eof

    def next_member_follows(self) -> bool:
        """After the end of the member: whether the bytes after it start another one."""
        after = self._d.unused_data + bytes(self._view[self._pos : self._pos + 2])
        return after.startswith(_GZIP_MAGIC)


def _header_size(head: bytes):
    """``(byte order, header size)`` of a NIfTI-1 (348) or NIfTI-2 (540) header from its
    first field, or None when the first four bytes are neither in either order."""
    if len(head) < 4:
        return None
    for endian in "<>":
        size = struct.unpack(endian + "i", head[:4])[0]
        if size in (348, 540):
            return endian, size
    return None


def _declared_offset(head: bytes):
    """``vox_offset`` (where the data starts) read straight from the first bytes of a
    NIfTI-1 or NIfTI-2 header, or None when they are not one."""
    kind = _header_size(head)
    if kind is None:
        return None
    endian, size = kind
    if size == 348 and len(head) >= 112:
        value = struct.unpack(endian + "f", head[108:112])[0]
        return int(value) if np.isfinite(value) and value >= 0 else None
    if size == 540 and len(head) >= 176:
        value = int(struct.unpack(endian + "q", head[168:176])[0])
        return value if value >= 0 else None
    return None


def _inflate_small_labels(data: bytes, max_bytes: int, display: str):
    """The common case of :func:`load_labels` without the decompressed file in memory:
    a one-member ``.nii.gz`` of unscaled native float or 8-bit integer voxels, all
    exact integers in [0, 255]. The data is inflated piece by piece and each piece
    converted to uint8 while it is in cache (inflating and converting BraTS pat0001:
    34 -> 13 ms, and no 36 MB buffer). Returns ``(klass, header, shape, img, labels)``, or None for anything
    else (another type or byte order, scaling, a non-integer, another member, a
    corrupt, truncated or over-budget stream): :func:`load_labels` then reads the
    file the general way, which gives every answer and message it always gave.
    """
    if not numba_enabled():
        return None
    try:
        src = _Inflater(data)
        head = src.read(544)
        declared = _declared_offset(head)
        if declared is None or declared > min(max_bytes, 1 << 26):
            return None
        if len(head) < declared:  # header extensions
            head += src.read(declared - len(head))
        klass, header = _parse_header(head, display)
        offset = int(header["vox_offset"])
        dtype = np.dtype(header.get_data_dtype())
        slope, inter = header.get_slope_inter()
        if (
            slope not in (None, 1.0)
            or inter not in (None, 0.0)
            or not dtype.isnative
            or not (dtype.kind == "f" or (dtype.kind in "iu" and dtype.itemsize == 1))
            or offset < klass.header_class.sizeof_hdr
        ):
            return None
        shape = _check_dims(header, display, max_bytes, 1 << 62)  # the data's length is checked below
        img = klass.from_bytes(head)
        size = dtype.itemsize
        n = int(np.prod(shape, dtype=np.int64))
        total = offset + n * size
        if total > max_bytes:
            return None
        if len(head) < offset:
            return None
        carry = head[offset:total]  # data inflated with the header
        extra = max(len(head) - total, 0)  # and anything after the data
        out = np.empty(n, np.uint8)
        done, step = 0, _STREAM_PIECE - _STREAM_PIECE % size
        while done < n:
            want = min(step, (n - done) * size - len(carry))
            piece = carry + src.read(want) if want > 0 else carry
            count = len(piece) // size
            if count == 0:
                return None  # the stream ended before the data did
            if not exact_uint8_into(np.frombuffer(piece, dtype, count), out[done : done + count]):
                return None
            carry = piece[count * size :]
            done += count
        # The rest of the member (normally nothing) must inflate, within the budget.
        total += extra
        while not src.eof:
            rest = src.read(_STREAM_PIECE)
            total += len(rest)
            if not rest or total > max_bytes:
                return None
        if src.next_member_follows():
            return None
    except Exception:  # noqa: BLE001 - whatever it is, the general path explains it
        return None
    return klass, header, shape, img, out.reshape(shape, order="F")


def _parse_header(raw: bytes, display: str):
    """Return (nibabel image class, header) after checking the magic, or raise."""
    import nibabel as nib

    if len(raw) < 348:
        raise InputFileError(f"{display} is too short to be NIfTI ({len(raw)} bytes; a NIfTI-1 header alone is 348)")
    kind = _header_size(raw)
    if kind is not None and kind[1] == 348:
        magic = raw[344:348]
        if magic not in (b"n+1\x00", b"ni1\x00"):
            raise InputFileError(
                f"{display} has a 348-byte header but no NIfTI-1 magic (found {magic!r}); "
                "ANALYZE 7.5 and other formats are not supported, expected NIfTI-1/2"
            )
        if magic == b"ni1\x00":
            raise InputFileError(f"{display} is a two-file NIfTI (.hdr/.img) header; upload a single .nii or .nii.gz")
        klass = nib.Nifti1Image
    elif kind is not None:
        if len(raw) < 540:
            raise InputFileError(f"{display} is a truncated NIfTI-2 header ({len(raw)} bytes)")
        klass = nib.Nifti2Image
    else:
        raise InputFileError(
            f"{display} is not a NIfTI file (its first 4 bytes {raw[:4]!r} are not a NIfTI header size); "
            "expected a .nii or .nii.gz label map"
        )
    try:
        # The whole buffer: header extensions (AFNI, dcm2niix's JSON) follow the header.
        header = klass.header_class.from_fileobj(_BytesReader(raw), check=False)
    except Exception as exc:  # nibabel raises many types on garbage headers
        raise InputFileError(f"{display} has an unreadable NIfTI header ({exc})") from None
    return klass, header


def _unset_offset_fixed(raw: bytes, klass, header, display: str) -> bytes:
    """``raw`` with a usable ``vox_offset``: a single-file header leaving it 0 (unset,
    as some writers do) gets the first byte after the header, where the data must
    start (352 for NIfTI-1, 544 for NIfTI-2; ``header`` and the bytes nibabel reads
    are both updated); any other offset inside the header is refused."""
    start = klass.header_class.sizeof_hdr + 4
    offset = float(header["vox_offset"])
    if offset >= start:
        return raw
    if offset != 0:
        raise InputFileError(
            f"{display} declares its voxel data at byte {offset:g} (vox_offset), inside its "
            f"{start}-byte header; expected {start} or more"
        )
    header["vox_offset"] = start
    size = klass.header_class.sizeof_hdr
    return header.binaryblock[:size] + raw[size:]


class _BytesReader:
    """Minimal file-like for nibabel header parsing."""

    def __init__(self, b):
        import io

        self._b = io.BytesIO(b)

    def read(self, n=-1):
        return self._b.read(n)

    def seek(self, *a):
        return self._b.seek(*a)

    def tell(self):
        return self._b.tell()


def _check_dims(header, display: str, max_bytes: int, raw_len: int) -> tuple:
    dim = [int(x) for x in header["dim"]]
    ndim = dim[0]
    if ndim < 1 or ndim > 7:
        raise InputFileError(f"{display} header declares {ndim} dimensions; expected 3 (or 4 with one volume)")
    shape = tuple(dim[1 : 1 + ndim])
    if any(s < 1 for s in shape):
        raise InputFileError(f"{display} header declares a non-positive size {shape}")
    if ndim < 3:
        raise LabelMapError(f"{display} is a {ndim}D image of shape {shape}; expected a 3D label map (i, j, k)")
    extra = shape[3:]
    if any(s != 1 for s in extra):
        raise LabelMapError(
            f"{display} is a {ndim}D image of shape {shape} with {int(np.prod(extra))} volumes; "
            "expected a 3D label map (a 4th dimension of size 1 is accepted)"
        )
    try:
        itemsize = np.dtype(header.get_data_dtype()).itemsize
    except Exception as exc:
        raise InputFileError(f"{display} declares an unsupported data type ({exc})") from None
    n_vox = int(np.prod(shape[:3], dtype=np.float64))
    declared = n_vox * itemsize
    # Budget for the data array plus the float64/int copies made while reading.
    if declared > max_bytes or n_vox * 8 > 4 * max_bytes:
        raise ResourceLimitError(
            f"{display} declares a {shape[0]} x {shape[1]} x {shape[2]} volume of "
            f"{np.dtype(header.get_data_dtype()).name} ({_mib(declared)}), over the limit of "
            f"{_mib(max_bytes)} for one image; refused before reading the data"
        )
    offset = int(header["vox_offset"])
    if raw_len < offset + declared:
        raise InputFileError(
            f"{display} is truncated: its header declares {declared:,} bytes of data from byte {offset}, "
            f"but the file holds only {max(raw_len - offset, 0):,}"
        )
    return shape[:3]


def _placement(header, shape, affine: str, display: str):
    """``(choices, affine, source, warnings)`` of ``header`` for the ``affine`` choice:
    every transform the header defines (:func:`meshsmooth.io.nifti_transforms.transform_choices`),
    the chosen voxel-to-world affine (validated), the header field it comes from and
    the warnings about where tools place the voxels.

    Raises
    ------
    AffineError
        The affine cannot be built, is not finite or invertible, or would be built
        from voxel sizes (pixdim) that are zero or not finite.
    """
    try:
        choices = transform_choices(header, shape, display)
        chosen, affine_source = choices.pick(affine, display)
    except (AffineError, ParameterError):
        raise
    except Exception as exc:  # nibabel may fail to build a qform from a broken quaternion
        raise AffineError(f"{display}: could not build the voxel-to-world affine ({exc})") from None
    if affine_source != "sform" or affine == "itk":
        # Without an sform the affine is built from the voxel sizes (ITK's rule takes them
        # from pixdim always), which nibabel and ITK silently set to 1 mm where they are 0
        # (and to their absolute value where negative, which keeps volumes right): every
        # volume would be off by the missing size.
        sizes = np.asarray(header["pixdim"][1:4], dtype=np.float64)
        if not (np.all(np.isfinite(sizes)) and np.all(sizes != 0)):
            raise AffineError(
                f"{display} declares voxel sizes (pixdim) {' x '.join(f'{x:g}' for x in sizes)} mm and "
                + (
                    "no sform, so its affine would be built from them"
                    if affine == "auto"
                    else f"affine={affine!r} builds its affine from them"
                )
                + "; expected three non-zero sizes in mm"
            )
    chosen = validate_affine(chosen, name=f"{display} affine")
    warnings = choices.warnings_for(affine, shape, display)
    return choices, chosen, affine_source, warnings


def load_labels(
    source,
    *,
    name: str | None = None,
    max_bytes: int = DEFAULT_MAX_BYTES,
    threshold: float | None = None,
    affine: str = "auto",
) -> LabelVolume:
    """Load a NIfTI label map (``.nii`` or ``.nii.gz``) from a path or from bytes.

    Parameters
    ----------
    source : str, os.PathLike, bytes or binary file-like
        The file, or its content (an upload). Gzip is recognised by its magic bytes.
    name : str, optional
        Case name; default the file name without ``.nii``/``.nii.gz``. Always sanitised.
    max_bytes : int, default: :data:`DEFAULT_MAX_BYTES` (512 MiB)
        Memory budget: the decompressed file and the declared data array must each fit.
    threshold : float, optional
        For probability maps / soft masks: voxels ``>= threshold`` become label 1,
        the rest 0. Default ``None`` reads integer labels (values within 1e-3 of an
        integer are rounded; anything else is refused).
    affine : {"auto", "sform", "qform", "itk"}, default: "auto"
        Which of the header's voxel-to-world transforms places the voxels (see
        :mod:`meshsmooth.io.nifti_transforms`): ``"auto"`` as nibabel does (the sform
        if its code is > 0, else the qform, else a centred grid of the voxel
        sizes); ``"itk"`` as 3D Slicer and other ITK-based tools
        do, so that meshes overlay the image there where the two rules disagree.

    Returns
    -------
    LabelVolume
        ``labels`` as the smallest unsigned integer type that holds them; the affine
        maps voxel indices to world mm (RAS), chosen by ``affine``.
        ``meta`` holds ``source_dtype``, ``sform_code``, ``qform_code``, ``zooms``,
        ``digest`` (SHA-256 of the file bytes), ``filename``, ``affine_choice``,
        ``affine_source`` (the header field used), ``affine_choices`` (the choices
        this file offers) and ``warnings`` (where tools place this file's voxels
        differently; empty for a file whose transforms agree).

    Raises
    ------
    InputFileError
        Not NIfTI, empty, truncated, broken gzip, missing file.
    ResourceLimitError
        Over ``max_bytes`` (checked from the header before reading data, and while decompressing).
    LabelMapError
        Not 3D; more than one volume; NaN/inf; non-integer or negative labels.
    AffineError
        NaN, infinite or singular affine; an ``affine`` choice the header does not define.
    ParameterError
        ``affine`` not one of the four choices.
    EmptyLabelError
        No foreground (every voxel is 0).
    """
    check_affine_choice(affine)
    data, display = _read_source(source, max_bytes)
    if name is None:
        name = _default_case_name(source, display)
    name = sanitize_name(name)
    if len(data) == 0:
        raise InputFileError(f"{display} is empty (0 bytes); expected a .nii or .nii.gz label map")
    digest = hashlib.sha256(data).hexdigest()
    streamed = (
        _inflate_small_labels(data, max_bytes, display) if data[:2] == _GZIP_MAGIC and threshold is None else None
    )
    if streamed is not None:
        klass, header, shape, img, labels = streamed
        del data
    else:
        raw = _gunzip_capped(data, max_bytes, display) if data[:2] == _GZIP_MAGIC else data
        del data
        klass, header = _parse_header(raw, display)
        raw = _unset_offset_fixed(raw, klass, header, display)
        shape = _check_dims(header, display, max_bytes, len(raw))
        try:
            img = klass.from_bytes(raw)
            arr = _unscaled_view(raw, header, shape)
            if arr is None:
                arr = np.asanyarray(img.dataobj)
        except Exception as exc:
            raise InputFileError(f"{display}: nibabel could not read the image data ({exc})") from None
        arr = arr.reshape(shape)
        labels = _to_integer_labels(arr, display, threshold)
        del arr, raw
    source_dtype = str(header.get_data_dtype())

    sform_code = int(header["sform_code"])
    qform_code = int(header["qform_code"])
    choices, chosen, affine_source, warnings = _placement(header, shape, affine, display)

    if not labels.any():
        raise EmptyLabelError(
            f"{display} has no foreground: every voxel is 0 (shape {shape}); expected a label map "
            "with at least one labelled voxel"
        )
    zooms = tuple(float(z) for z in header.get_zooms()[:3])
    return LabelVolume(
        labels,
        chosen,
        name=name,
        meta={
            "filename": sanitize_name(display, default="upload.nii.gz"),
            "source_dtype": source_dtype,
            "sform_code": sform_code,
            "qform_code": qform_code,
            "affine_choice": affine,
            "affine_source": affine_source,
            "affine_choices": [c for c in AFFINE_CHOICES if c in choices.affines],
            "warnings": warnings,
            "zooms": zooms,
            "digest": digest,
            "threshold": threshold,
        },
    )


_GENERIC_STEMS = {"otmulticlass", "seg", "segmentation", "labels", "label", "mask", "aseg"}


def _default_case_name(source, display: str) -> str:
    """File stem, or the parent folder's name for generic stems (BraTS ``<case>/OTMultiClass.nii.gz``)."""
    if display == "uploaded file":
        return "case"
    stem = case_name_from_filename(display)
    if stem.lower() in _GENERIC_STEMS and isinstance(source, (str, os.PathLike)):
        parent = Path(source).resolve().parent.name
        if parent:
            return sanitize_name(parent)
    return stem


def _unscaled_view(raw: bytes, header, shape: tuple):
    """The data array as a read-only view of ``raw`` when no intensity scaling applies, else None.

    nibabel's ``dataobj`` copies the data out of the file buffer; the labels are
    converted (copied) right after, so the view saves one pass over the volume.
    Scaled data (slope not 1 or intercept not 0) goes through nibabel.
    """
    slope, inter = header.get_slope_inter()
    if slope not in (None, 1.0) or inter not in (None, 0.0):
        return None
    dtype = np.dtype(header.get_data_dtype())
    if dtype.kind not in "biuf" or dtype.fields is not None:
        return None
    count = int(np.prod(shape, dtype=np.int64))
    offset = int(header["vox_offset"])
    arr = np.frombuffer(raw, dtype=dtype, count=count, offset=offset)
    return arr.reshape(shape, order="F")


def _to_integer_labels(arr: np.ndarray, display: str, threshold: float | None) -> np.ndarray:
    if threshold is not None:
        if not np.isfinite(threshold):
            raise LabelMapError(f"threshold must be a finite number, got {threshold}")
        if np.issubdtype(arr.dtype, np.floating):
            bad = ~np.isfinite(arr)
            if bad.any():
                raise LabelMapError(
                    f"{display} holds {int(bad.sum()):,} NaN or infinite voxels; expected finite values"
                )
        return (arr >= threshold).astype(np.uint8)
    if np.issubdtype(arr.dtype, np.complexfloating) or arr.dtype.kind not in "biuf":
        raise LabelMapError(f"{display} stores {arr.dtype} data; expected integer or float labels")
    if arr.dtype.kind == "f":
        exact = _exact_small_labels(arr)
        if exact is not None:
            return exact
        finite = np.isfinite(arr)
        if not finite.all():
            n_nan = int(np.isnan(arr).sum())
            n_inf = int((~finite).sum()) - n_nan
            raise LabelMapError(
                f"{display} holds {n_nan:,} NaN and {n_inf:,} infinite voxels; expected finite integer labels"
            )
        rounded = np.rint(arr)
        dev = np.abs(arr - rounded)
        worst = float(dev.max()) if dev.size else 0.0
        if worst > LABEL_TOLERANCE:
            n_bad = int((dev > LABEL_TOLERANCE).sum())
            lo, hi = float(arr.min()), float(arr.max())
            hint = (
                " It looks like a probability map or soft mask (values in [0, 1]): "
                "load it with a threshold (API `threshold=0.5`, CLI `--threshold 0.5`, app: "
                "'Read as a probability map' on the Load page)."
                if lo >= 0.0 and hi <= 1.0
                else ""
            )
            raise LabelMapError(
                f"{display} is not an integer label map: {n_bad:,} voxels are further than "
                f"{LABEL_TOLERANCE} from an integer (worst {worst:.3g}, values in [{lo:.4g}, {hi:.4g}])." + hint
            )
        arr = rounded
    lo = arr.min()
    if lo < 0:
        raise LabelMapError(
            f"{display} holds negative labels (minimum {int(lo)}); expected labels >= 0 (0 = background)"
        )
    hi = int(arr.max())
    if hi > np.iinfo(np.int32).max:
        raise LabelMapError(f"{display} holds labels up to {hi}; expected labels below 2^31")
    dtype = np.uint8 if hi <= 255 else (np.uint16 if hi <= 65535 else np.int32)
    return arr.astype(dtype, copy=False)


def _exact_small_labels(arr: np.ndarray):
    """``arr`` as uint8 when every value is an exact integer in [0, 255], else None.

    The common case (float32 label maps written by BraTS tools): a value equal
    to its uint8 cast is an integer in [0, 255] (NaN, infinities and values out
    of range never are), so one cast and one comparison decide: in one compiled
    pass where numba is in use and the array is contiguous, else slab by slab
    (no volume-sized temporaries). Anything else returns None and takes the
    general path, which rounds (0.99999997 -> 1) and explains refusals.
    """
    if arr.size == 0:
        return None

    if numba_enabled() and (arr.flags.c_contiguous or arr.flags.f_contiguous):
        return exact_uint8(arr)  # the same test in one compiled pass (pat0001: 8.4 -> 5.7 ms)
    out = np.empty(arr.shape, np.uint8, order="F" if arr.flags.f_contiguous else "C")
    # Slabs along the slowest axis of the memory layout (contiguous in both arrays).
    axis = arr.ndim - 1 if arr.flags.f_contiguous else 0
    step = max(1, (1 << 20) // max(1, arr.size // max(arr.shape[axis], 1)))
    with np.errstate(invalid="ignore", over="ignore"):
        for start in range(0, arr.shape[axis], step):
            sl = (slice(None),) * axis + (slice(start, start + step),)
            src = arr[sl]
            dst = out[sl]
            dst[...] = src
            if not np.array_equal(dst, src):
                return None
    return out
