"""Builders of NIfTI bytes for tests (valid, odd and broken)."""

import gzip

import nibabel as nib
import numpy as np


def nifti_bytes(data, affine=None, *, gz=True, dtype=None):
    """Bytes of a single-file NIfTI-1 image holding ``data``."""
    data = np.asarray(data)
    if dtype is not None:
        data = data.astype(dtype)
    img = nib.Nifti1Image(data, np.eye(4) if affine is None else affine)
    img.set_sform(img.affine, code=1)
    raw = img.to_bytes()
    return gzip.compress(raw, mtime=0) if gz else raw


def set_header_field(raw_nii: bytes, field: str, value) -> bytes:
    """Uncompressed NIfTI bytes with one header field changed (data kept)."""
    hdr = nib.Nifti1Header.from_fileobj(__import__("io").BytesIO(raw_nii[:352]), check=False)
    hdr[field] = value
    return hdr.binaryblock + raw_nii[348:]
