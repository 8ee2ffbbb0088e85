"""Which files of a folder are label maps, and the case name of each.

:func:`find_label_maps` walks a folder for NIfTI files, keeps the segmentations
where a folder holds image modalities beside them (BraTS naming understood) and
names each case from its file or folder; :func:`hash_file` gives the SHA-256 of a
label map's bytes, which decides with the settings whether a case is finished.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from pathlib import Path

from meshsmooth.core.errors import InputFileError
from meshsmooth.core.naming import case_name_from_filename, sanitize_name

__all__ = ["BatchCase", "find_label_maps", "hash_file"]

_NIFTI_RE = re.compile(r"\.nii(\.gz)?$", re.IGNORECASE)
# Last token of a file stem (after '-', '_' or '.') or the whole stem.
_SEG_TOKENS = {"seg", "segmentation", "otmulticlass", "labels", "label", "aseg", "gt", "ot"}
_IMAGE_TOKENS = {
    "t1",
    "t1ce",
    "t1c",
    "t1n",
    "t1gd",
    "t1w",
    "t2",
    "t2w",
    "t2f",
    "flair",
    "pd",
    "dwi",
    "adc",
    "bold",
    "brainmask",
    "mask",
    "brain",
}


@dataclass(frozen=True)
class BatchCase:
    """One label map of a batch.

    Parameters
    ----------
    name : str
        Case name (sanitised; unique within the batch); names the output folder.
    path : str
        Absolute path of the label map.
    relpath : str
        Path relative to the input folder (``/``-separated), shown in the results.
    """

    name: str
    path: str
    relpath: str


def _stem_tokens(filename: str) -> tuple[str, list[str]]:
    stem = _NIFTI_RE.sub("", filename)
    return stem, [t for t in re.split(r"[-_.]", stem.lower()) if t]


def _kind_of(filename: str) -> str:
    """'seg', 'image' or 'other' from a NIfTI file name (BraTS naming understood)."""
    stem, tokens = _stem_tokens(filename)
    if stem.lower() in _SEG_TOKENS or (tokens and tokens[-1] in _SEG_TOKENS):
        return "seg"
    if stem.lower() in _IMAGE_TOKENS or (tokens and tokens[-1] in _IMAGE_TOKENS):
        return "image"
    return "other"


def _case_name_of(path: Path, kind: str) -> str:
    stem, tokens = _stem_tokens(path.name)
    if kind == "seg":
        if stem.lower() in _SEG_TOKENS:
            # <case>/OTMultiClass.nii.gz, <case>/seg.nii.gz: the folder names the case.
            return sanitize_name(path.parent.name, default="case")
        # BraTS2021_00000_seg, BraTS-GLI-00000-000-seg: drop the trailing token.
        return sanitize_name(re.sub(r"[-_.][^-_.]+$", "", stem), default="case")
    return case_name_from_filename(path.name)


def find_label_maps(input_dir) -> list[BatchCase]:
    """Find every label map under ``input_dir`` (recursively), one :class:`BatchCase` each.

    Files ending ``.nii`` or ``.nii.gz`` are considered. In a folder that holds a
    segmentation (``*-seg.nii.gz``, ``*_seg.nii.gz``, ``OTMultiClass.nii.gz``,
    ``seg.nii.gz``...), only the segmentations are taken; image modalities and
    masks (``t1``, ``t1ce``, ``t2``, ``flair``, ``t1n``, ``t2w``, ``brainmask``...)
    are never taken. Any other NIfTI file is taken as a label map.

    Case names come from the file (``BraTS2021_00000_seg.nii.gz`` ->
    ``BraTS2021_00000``) or, for a generic name such as ``OTMultiClass.nii.gz``,
    from its folder. Names that would collide are made unique by prefixing their
    relative folder path (joined with ``__``).

    Parameters
    ----------
    input_dir : str or os.PathLike
        Folder to search.

    Returns
    -------
    list of BatchCase
        Sorted by case name.

    Raises
    ------
    InputFileError
        ``input_dir`` is not a folder, or it holds no label map.
    """
    root = Path(input_dir)
    if not root.is_dir():
        raise InputFileError(f"batch input {root} is not a folder; expected a folder of .nii/.nii.gz label maps")
    root = root.resolve()
    by_folder: dict[Path, list[Path]] = {}
    for p in root.rglob("*"):
        if _NIFTI_RE.search(p.name) and p.is_file() and not p.name.startswith("."):
            by_folder.setdefault(p.parent, []).append(p)
    picked: list[tuple[Path, str]] = []
    for folder in sorted(by_folder):
        files = sorted(by_folder[folder])
        kinds = {f: _kind_of(f.name) for f in files}
        segs = [f for f in files if kinds[f] == "seg"]
        chosen = segs if segs else [f for f in files if kinds[f] == "other"]
        picked.extend((f, kinds[f]) for f in chosen)
    if not picked:
        raise InputFileError(
            f"no label maps found under {root}: expected *.nii or *.nii.gz segmentations "
            "(image modalities such as t1/t2/flair are not label maps)"
        )
    names = [_case_name_of(p, k) for p, k in picked]
    counts: dict[str, int] = {}
    for n in names:
        counts[n] = counts.get(n, 0) + 1
    cases = []
    for (p, _), n in zip(picked, names):
        rel = p.relative_to(root).as_posix()
        if counts[n] > 1:
            parts = [sanitize_name(x) for x in Path(rel).parent.parts]
            n = "__".join(parts + [case_name_from_filename(p.name)]) if parts else case_name_from_filename(p.name)
        cases.append(BatchCase(name=n, path=str(p), relpath=rel))
    seen = set()
    for c in cases:
        if c.name in seen:  # still colliding (e.g. a.nii and a.nii.gz side by side)
            raise InputFileError(f"two label maps under {root} give the same case name {c.name!r}; rename one")
        seen.add(c.name)
    return sorted(cases, key=lambda c: c.name)


def hash_file(path, *, chunk: int = 1 << 20) -> str:
    """SHA-256 hex digest of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while True:
            b = fh.read(chunk)
            if not b:
                break
            h.update(b)
    return h.hexdigest()
