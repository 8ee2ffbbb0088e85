"""The label-volume container, cropping and coarsening.

A :class:`LabelVolume` is an integer label map ``labels (i, j, k)`` with the
4 x 4 affine that maps voxel indices (ijk, voxel centres at integer indices) to
world millimetres (RAS, as NIfTI defines it).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from meshsmooth.core.errors import AffineError, EmptyLabelError, LabelMapError, ParameterError
from meshsmooth.core.kernels import call_or_fallback, numba_enabled

__all__ = ["LabelVolume", "crop_to_labels", "coarsen", "validate_affine", "select_labels"]


def validate_affine(affine: np.ndarray, *, name: str = "affine") -> np.ndarray:
    """Return ``affine`` as a float64 4 x 4 array, or raise :class:`AffineError`.

    The affine must be finite and its 3 x 3 part invertible (|det| well above
    zero relative to its scale).
    """
    a = np.asarray(affine, dtype=np.float64)
    if a.shape != (4, 4):
        raise AffineError(f"{name} must be a 4 x 4 matrix, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise AffineError(f"{name} contains NaN or infinite values: {a[:3].tolist()}")
    m = a[:3, :3]
    scale = float(np.max(np.abs(m))) if m.size else 0.0
    det = float(np.linalg.det(m))
    if scale == 0.0 or abs(det) <= 1e-12 * scale**3:
        raise AffineError(
            f"{name} is singular (det of its 3 x 3 part = {det:.3g}); expected an invertible "
            "voxel-to-world mapping with non-zero voxel sizes"
        )
    return a


@dataclass(frozen=True)
class LabelVolume:
    """An integer label map with its voxel-to-world affine.

    Parameters
    ----------
    labels : (i, j, k) int
        Label per voxel; 0 is background.
    affine : (4, 4) float
        Maps voxel indices (ijk) to world millimetres (RAS).
    name : str
        Case name (from the file name), used to name outputs.
    meta : dict
        Provenance: source dtype, header axis codes, crop offset...
    """

    labels: np.ndarray
    affine: np.ndarray
    name: str = "case"
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        lab = np.asarray(self.labels)
        if lab.ndim != 3:
            raise LabelMapError(f"labels must be a 3D array, got {lab.ndim}D of shape {lab.shape}")
        if not np.issubdtype(lab.dtype, np.integer):
            raise LabelMapError(f"labels must be integers, got dtype {lab.dtype}")
        object.__setattr__(self, "labels", lab)
        object.__setattr__(self, "affine", validate_affine(self.affine))

    @property
    def shape(self) -> tuple:
        return tuple(int(s) for s in self.labels.shape)

    @property
    def spacing(self) -> np.ndarray:
        """Voxel edge lengths in mm along i, j, k (norms of the affine's columns)."""
        return np.linalg.norm(self.affine[:3, :3], axis=0)

    @property
    def voxel_volume(self) -> float:
        """Volume of one voxel in mm^3 (|det| of the affine's 3 x 3 part)."""
        return float(abs(np.linalg.det(self.affine[:3, :3])))

    @property
    def axcodes(self) -> tuple:
        """Orientation codes of the voxel axes in world space, e.g. ``('L', 'P', 'S')``."""
        import nibabel as nib

        return tuple(nib.aff2axcodes(self.affine))

    @cached_property
    def _compiled_stats(self):
        """``(label_counts, label_bounds)`` from one compiled pass, or None where it does
        not apply (numba off, labels not uint8/uint16 or not contiguous)."""
        return _compiled_label_stats(self.labels)

    @cached_property
    def foreground_bounds(self):
        """Per axis ``(first, last + 1)`` voxel index of the non-zero labels, or None when
        there are none (computed once; the labels are not expected to change in place)."""
        stats = self._compiled_stats
        if stats is not None:
            return _union_bounds(stats[1].values())
        return _mask_bounds(self.labels != 0)

    @cached_property
    def label_counts(self) -> dict:
        """Voxel count of every non-zero label present, ``{label: count}`` (computed once)."""
        stats = self._compiled_stats
        if stats is not None:
            return stats[0]
        # Counted on the foreground's bounding box (same counts, a fraction of the voxels);
        # ravel(order="K") keeps a loaded (Fortran-ordered) array from being copied.
        lab, _ = self._foreground_view()
        if lab is None:
            return {}
        if lab.dtype.itemsize <= 2 and lab.dtype.kind == "u":
            counts = np.bincount(lab.ravel(order="K"))
            values = np.flatnonzero(counts)
            counts = counts[values]
        else:
            values, counts = np.unique(lab, return_counts=True)
        return {int(v): int(c) for v, c in zip(values, counts) if v != 0}

    def _foreground_view(self):
        """The labels within the foreground box (a view) and the box, or (None, None)."""
        bounds = self.foreground_bounds
        if bounds is None:
            return None, None
        return self.labels[tuple(slice(lo, hi) for lo, hi in bounds)], bounds

    @cached_property
    def label_bounds(self) -> dict:
        """Bounding box of every non-zero label present, ``{label: [(first, last + 1)] * 3}``
        (voxel indices per axis; computed once)."""
        stats = self._compiled_stats
        if stats is not None:
            return stats[1]
        lab, bounds = self._foreground_view()
        if lab is None:
            return {}
        return {
            v: [(a + lo, b + lo) for (a, b), (lo, _) in zip(_mask_bounds(lab == v), bounds)] for v in self.label_counts
        }

    @property
    def present_labels(self) -> list:
        """Sorted non-zero label values present in the map."""
        return sorted(self.label_counts)

    def voxel_to_world(self, ijk: np.ndarray) -> np.ndarray:
        """Map ``(n, 3)`` voxel coordinates (ijk, may be fractional) to world mm (RAS)."""
        ijk = np.asarray(ijk, dtype=np.float64)
        return ijk @ self.affine[:3, :3].T + self.affine[:3, 3]

    def with_labels(self, labels: np.ndarray, affine: np.ndarray | None = None, **meta) -> LabelVolume:
        return replace(
            self, labels=labels, affine=self.affine if affine is None else affine, meta={**self.meta, **meta}
        )


def require_label_volume(volume, name: str = "volume") -> LabelVolume:
    """``volume`` itself if it is a :class:`LabelVolume`; else a ParameterError that says
    how to make one (API functions that take a label map call this first)."""
    if isinstance(volume, LabelVolume):
        return volume
    got = type(volume).__name__
    hint = ""
    if isinstance(volume, (str, bytes)) or hasattr(volume, "__fspath__"):
        hint = " (a path or file contents: load it with meshsmooth.load_labels first)"
    elif isinstance(volume, np.ndarray):
        hint = " (an array: wrap it as meshsmooth.LabelVolume(labels, affine) with its voxel-to-world affine)"
    raise ParameterError(f"{name} must be a meshsmooth LabelVolume, got {got}{hint}")


def select_labels(labels: np.ndarray, values) -> np.ndarray:
    """Boolean mask of the voxels whose label is one of ``values``.

    Same result as ``np.isin(labels, values)``, several times faster on label
    maps: one comparison per value for a few values, a lookup table for small
    unsigned label types.

    Parameters
    ----------
    labels : (i, j, k) int
    values : int or sequence of int

    Returns
    -------
    (i, j, k) bool
    """
    lab = np.asarray(labels)
    vals = _label_values(values)
    if not vals:
        return np.zeros(lab.shape, dtype=bool)
    if len(vals) <= 4:
        mask = lab == vals[0]
        for v in vals[1:]:
            mask |= lab == v
        return mask
    if lab.dtype.kind == "u" and lab.dtype.itemsize <= 2:
        lut = np.zeros(np.iinfo(lab.dtype).max + 1, dtype=bool)
        inside = [v for v in vals if 0 <= v < len(lut)]
        lut[inside] = True
        return lut[lab]
    return np.isin(lab, vals)


def _mask_bounds(mask: np.ndarray):
    """Per axis ``(first, last + 1)`` voxel index of a 3D boolean mask, or None when empty."""
    ij = mask.any(axis=2)
    if not ij.any():
        return None
    out = []
    for proj in (ij.any(axis=1), ij.any(axis=0), mask.any(axis=(0, 1))):
        nz = np.flatnonzero(proj)
        out.append((int(nz[0]), int(nz[-1]) + 1))
    return out


def _union_bounds(boxes):
    """The per-axis ``(first, last + 1)`` box holding all ``boxes``, or None when there are none."""
    boxes = list(boxes)
    if not boxes:
        return None
    return [(min(b[ax][0] for b in boxes), max(b[ax][1] for b in boxes)) for ax in range(3)]


def _compiled_label_stats(labels: np.ndarray):
    """Label counts and boxes (see :attr:`LabelVolume.label_counts`,
    :attr:`LabelVolume.label_bounds`) from one compiled pass over the voxels, or None
    where numba is off or the array is not a contiguous uint8/uint16 map."""
    if not numba_enabled() or labels.dtype.kind != "u" or labels.dtype.itemsize > 2:
        return None
    if labels.flags.c_contiguous:
        flat, axes = labels.reshape(-1), (2, 1, 0)  # memory axes, fastest first
    elif labels.flags.f_contiguous:
        flat, axes = labels.reshape(-1, order="F"), (0, 1, 2)
    else:
        return None

    def run(_, flat):
        from meshsmooth.core._voxel_kernels import label_stats

        per_word = 8 // flat.itemsize
        words = flat[: len(flat) // per_word * per_word].view(np.uint64)
        shape = labels.shape
        return label_stats(flat, words, per_word, int(np.iinfo(flat.dtype).max) + 1, shape[axes[0]], shape[axes[1]])

    out = call_or_fallback("label_stats", run, lambda _: None, flat)
    if out is None:
        return None
    counts, lo, hi = out
    values = [int(v) for v in np.flatnonzero(counts)]
    bounds = {}
    for v in values:
        box = [None] * 3
        for m, ax in enumerate(axes):
            box[ax] = (int(lo[v, m]), int(hi[v, m]))
        bounds[v] = box
    return {v: int(counts[v]) for v in values}, bounds


def _label_values(labels) -> list:
    """``labels`` (an int or a sequence of ints) as a list of ints."""
    if np.ndim(labels) == 0 and not isinstance(labels, (set, frozenset, dict)):
        return [int(labels)]
    return [int(v) for v in labels]


def _selects_all_foreground(volume: LabelVolume, labels) -> bool:
    """Whether ``labels`` (two or more values, no 0) cover every label present: then
    their box is the foreground's (computed once per volume), not one mask per value."""
    vals = set(_label_values(labels))
    return len(vals) >= 2 and 0 not in vals and vals.issuperset(volume.present_labels)


def crop_to_labels(volume: LabelVolume, labels=None, *, margin: int = 1) -> LabelVolume:
    """Crop to the bounding box of ``labels`` plus ``margin`` voxels, affine kept right.

    The margin may reach outside the original array; such voxels are background
    (the crop is padded), so a label touching the border still gets a closed surface.

    Parameters
    ----------
    volume : LabelVolume
    labels : sequence of int, optional
        Label values whose union defines the box; default every non-zero label.
    margin : int, default: 1
        Voxels of background kept (or added) on every side.

    Returns
    -------
    LabelVolume
        The cropped volume; ``meta['crop_offset']`` holds the ijk index, in the
        input, of the new origin voxel.
    """
    volume = require_label_volume(volume)
    if margin < 0:
        raise ParameterError(f"margin must be >= 0 voxels, got {margin}")
    lab = volume.labels
    if labels is None or _selects_all_foreground(volume, labels):
        bounds = volume.foreground_bounds
    elif 0 in _label_values(labels):  # background selected too
        bounds = _mask_bounds(select_labels(lab, labels))
    else:  # the union of the selected labels' boxes is the box of their union
        boxes = volume.label_bounds
        bounds = _union_bounds([boxes[v] for v in _label_values(labels) if v in boxes])
    if bounds is None:
        raise EmptyLabelError(
            f"no voxels carry the selected labels {list(labels) if labels is not None else 'any'}; "
            f"labels present: {volume.present_labels}"
        )
    lo = [b[0] - margin for b in bounds]
    hi = [b[1] + margin for b in bounds]
    out_shape = tuple(h - low for low, h in zip(lo, hi))
    out = np.zeros(out_shape, dtype=lab.dtype)
    src = tuple(slice(max(low, 0), min(h, s)) for low, h, s in zip(lo, hi, lab.shape))
    dst = tuple(slice(max(low, 0) - low, max(low, 0) - low + (sl.stop - sl.start)) for low, sl in zip(lo, src))
    out[dst] = lab[src]
    aff = volume.affine.copy()
    aff[:3, 3] = volume.voxel_to_world(np.array([lo], dtype=np.float64))[0]
    prev = np.asarray(volume.meta.get("crop_offset", (0, 0, 0)))
    return volume.with_labels(out, aff, crop_offset=tuple(int(x) for x in prev + np.array(lo)))


def coarsen(volume: LabelVolume, factor) -> LabelVolume:
    """Coarsen by an integer factor per axis with label-preserving majority pooling.

    Each output voxel takes the most frequent label of its ``f_i x f_j x f_k``
    block; ties go to the larger non-zero label, so small tumour labels are not
    lost to background on ties. The array is zero-padded to a multiple of the
    factor. The affine is updated so the new voxel centre is the centre of its
    block in world space.

    Parameters
    ----------
    volume : LabelVolume
    factor : int or (3,) int
        Block size per axis, >= 1.
    """
    volume = require_label_volume(volume)
    raw = np.asarray(factor)
    if (
        raw.ndim > 1
        or raw.size not in (1, 3)
        or raw.dtype.kind not in "iuf"
        or np.any(raw < 1)
        or not np.all(raw == np.round(raw))
    ):
        raise ParameterError(
            f"coarsening factor must be an integer >= 1, one for all axes or one per axis (3 values), got {factor!r}"
        )
    f = np.broadcast_to(raw, (3,)).astype(np.int64)
    if np.all(f == 1):
        return volume
    lab = volume.labels
    pad = [(0, (-s) % fi) for s, fi in zip(lab.shape, f)]
    lab = np.pad(lab, pad)
    n = [s // fi for s, fi in zip(lab.shape, f)]
    blocks = lab.reshape(n[0], f[0], n[1], f[1], n[2], f[2]).transpose(0, 2, 4, 1, 3, 5)
    blocks = blocks.reshape(n[0], n[1], n[2], -1)
    values = np.unique(lab)
    best = np.zeros(n, dtype=lab.dtype)
    best_count = np.full(n, -1, dtype=np.int64)
    # Ascending order with >= lets larger labels win ties; background (0) goes first.
    for v in values:
        c = np.count_nonzero(blocks == v, axis=-1)
        take = c >= best_count if v != 0 else c > best_count
        best[take] = v
        best_count[take] = c[take]
    aff = volume.affine.copy()
    aff[:3, :3] = volume.affine[:3, :3] * f[None, :]
    # Centre of block 0 spans voxels 0..f-1, i.e. index (f - 1) / 2 in the input grid.
    aff[:3, 3] = volume.voxel_to_world(((f - 1) / 2.0)[None, :])[0]
    return volume.with_labels(best, aff, coarsen_factor=tuple(int(x) for x in f))
