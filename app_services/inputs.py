"""The label map the user chose (the built-in sample or an upload), and what the Load page says of it.

Reading goes through the caches of :mod:`app_services.cache`; here are the choices
around it: which file, which header transform, which label schema, which labels.
"""

from __future__ import annotations

from pathlib import Path

import app_state as S
import meshsmooth as ms
from app_services import cache
from meshsmooth import viz
from meshsmooth.core import SCHEMAS, sanitize_name
from meshsmooth.io import AFFINE_CHOICES
from meshsmooth.sample import SAMPLE_PATH

__all__ = [
    "AFFINE_CHOICES",
    "sample_path",
    "load_current",
    "upload_display_name",
    "affine_label",
    "placement_caption",
    "volume_digest",
    "schema_choices",
    "schema_choice_label",
    "detect",
    "schema_has_regions",
    "default_selection",
    "slice_edges",
]


def sample_path() -> Path | None:
    """The built-in sample label map (:data:`meshsmooth.sample.SAMPLE_PATH`), or None if absent."""
    return Path(SAMPLE_PATH) if Path(SAMPLE_PATH).exists() else None


def load_current(state) -> tuple:
    """The label map the user chose: ``(volume or None, error message or None)``.

    Errors of the package (:class:`meshsmooth.MeshsmoothError`) become a message;
    nothing else is swallowed.
    """
    affine = state.get(S.AFFINE) or "auto"
    threshold = float(state[S.THRESHOLD]) if state.get(S.USE_THRESHOLD) else None
    try:
        if state.get(S.SOURCE) == S.UPLOAD and state.get(S.UPLOAD_BYTES) is not None:
            vol = cache.load_upload(
                state[S.UPLOAD_DIGEST],
                state[S.UPLOAD_NAME] or "upload.nii.gz",
                state[S.UPLOAD_BYTES],
                affine,
                threshold,
            )
        else:
            path = sample_path()
            if path is None:
                return None, (
                    "the built-in sample is missing (sample_data/ has no .nii.gz); upload a label map instead"
                )
            vol = cache.load_sample(str(path), path.stat().st_mtime, affine)
    except ms.MeshsmoothError as exc:
        return None, str(exc)
    return vol, None


def upload_display_name(name: str | None) -> str:
    """The uploaded file's name as a page may show it: sanitised, since the raw name could
    hold paths or markdown ("the file" where nothing is left)."""
    return sanitize_name(name or "", default="the file")


def affine_label(volume, choice: str) -> str:
    """Menu text of a ``load_labels(affine=...)`` choice for ``volume``'s file."""
    meta = volume.meta
    if choice == "auto":
        return "auto: nibabel's rule (the sform, else the qform)"
    if choice == "itk":
        return "itk: as 3D Slicer and other ITK-based tools place it"
    code = meta.get(f"{choice}_code")
    return f"{choice} (code {code})" if code is not None else choice


def placement_caption(volume) -> str | None:
    """A line saying which header transform placed the voxels, where it agrees with 3D Slicer's
    (``load_labels`` warns wherever it does not, so then there is no such line)."""
    meta = volume.meta
    choice, source = meta.get("affine_choice", "auto"), meta.get("affine_source")
    if choice == "itk":
        return f"Voxels placed as 3D Slicer places them (by the file's {source})."
    if choice != "auto" or meta.get("warnings") or source not in ("sform", "qform"):
        return None
    return (
        f"Voxels placed by the file's {source} (code {meta.get(source + '_code')}); 3D Slicer places them the same way."
    )


def volume_digest(volume) -> str:
    """Cache key of a volume: the SHA-256 digest of its file, with the header transform
    and the probability threshold it was read with where those are not the defaults
    (one file read two ways gives two volumes)."""
    key = str(volume.meta.get("digest") or volume.name)
    choice = volume.meta.get("affine_choice", "auto")
    if choice != "auto":
        key = f"{key}:{choice}"
    threshold = volume.meta.get("threshold")
    return key if threshold is None else f"{key}:t{float(threshold)!r}"


def schema_choices() -> list:
    """The label schema menu: ``"auto"`` (detect), then every key of :data:`meshsmooth.core.SCHEMAS`."""
    return ["auto", *SCHEMAS]


def schema_choice_label(key: str) -> str:
    """Menu text of a :func:`schema_choices` entry."""
    return "detect automatically" if key == "auto" else SCHEMAS[key].title


def detect(volume, override: str):
    """Schema detection with the user's override (``"auto"`` for none)."""
    return ms.detect_schema(volume, override=None if override in (None, "auto") else override)


def schema_has_regions(schema_key: str) -> bool:
    """Whether the schema names composite regions (BraTS: whole tumour, tumour core...)."""
    return bool(SCHEMAS[schema_key].regions)


def default_selection(options: dict, volume) -> list:
    """Labels only (not composite regions): the per-label model clinicians look at."""
    n = len(volume.present_labels)
    return list(options)[:n]


def slice_edges(volume, axis: int) -> dict:
    """Patient directions (R/L/A/P/S/I) at the edges of :func:`app_services.slice_image`'s image."""
    return viz.slice_edges(volume.axcodes, axis)
