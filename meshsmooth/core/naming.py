"""Safe names for cases, labels and output files.

Upload names come from users' machines: they are reduced to a plain base name
of letters, digits, ``-``, ``_`` and ``.`` before they name anything, so no
path traversal and no odd characters reach the file system or a zip entry.
"""

from __future__ import annotations

import re
import unicodedata

__all__ = ["sanitize_name", "case_name_from_filename", "output_filename"]

_NIFTI_SUFFIXES = (".nii.gz", ".nii", ".gz")


def sanitize_name(name: str, *, default: str = "case", max_length: int = 80) -> str:
    """Reduce ``name`` to ``[A-Za-z0-9._-]+``, no leading dots, at most ``max_length`` chars.

    Directory parts (``/`` or ``\\``) are dropped first, accents are folded to ASCII,
    any other run of characters becomes ``_``. An empty result gives ``default``.

    Examples
    --------
    >>> sanitize_name("../../etc/passwd")
    'passwd'
    >>> sanitize_name("Patient 12 (T1).nii.gz")
    'Patient_12_T1_.nii.gz'
    """
    name = str(name).replace("\\", "/").split("/")[-1]
    name = unicodedata.normalize("NFKD", name).encode("ascii", "ignore").decode("ascii")
    name = re.sub(r"[^A-Za-z0-9._-]+", "_", name)
    name = re.sub(r"_+", "_", name).lstrip(".").strip()
    name = name[:max_length].rstrip(".") if max_length else name
    return name or default


def case_name_from_filename(filename: str) -> str:
    """Case name of a NIfTI file name: base name without ``.nii``/``.nii.gz``, sanitised.

    A BraTS-style ``OTMultiClass.nii.gz`` or ``*_seg.nii.gz`` inside a case folder
    is named by the caller (see :mod:`meshsmooth.batch.runner`); this only strips suffixes.
    """
    base = str(filename).replace("\\", "/").split("/")[-1]
    low = base.lower()
    for suf in _NIFTI_SUFFIXES:
        if low.endswith(suf):
            base = base[: -len(suf)]
            break
    return sanitize_name(base)


def output_filename(case: str, label: str, fmt: str) -> str:
    """File name of an exported mesh: ``<case>_<label>.<fmt>``, every part sanitised."""
    return f"{sanitize_name(case)}_{sanitize_name(label, default='mesh')}.{sanitize_name(fmt, default='stl').lower()}"
