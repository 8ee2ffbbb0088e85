"""The built-in sample: a deterministic, BraTS-like tumour phantom.

A 240 x 240 x 155 volume at 1 mm (the BraTS grid, affine ``diag(-1, -1, 1)`` as
in the BraTS files) holding an irregular tumour in the right frontal region of
a brain-sized head: a necrotic core (label 1) inside an enhancing rim (label 3)
inside peritumoral edema (label 2), with the BraTS 2023 labels. The shapes are
level sets of smooth random fields with a fixed seed, so the file is the same
on every machine (``sample_data/make_sample.py`` regenerates it).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from meshsmooth.io.nifti import load_labels

__all__ = ["SAMPLE_PATH", "SAMPLE_SHAPE", "make_phantom", "write_sample", "load_sample"]

SAMPLE_SHAPE = (240, 240, 155)
SAMPLE_PATH = Path(__file__).resolve().parents[1] / "sample_data" / "sample_tumor_brats2023.nii.gz"
_AFFINE = np.array([[-1.0, 0, 0, 0], [0, -1.0, 0, 239.0], [0, 0, 1.0, 0], [0, 0, 0, 1]])


def _smooth_field(rng, shape, sigma):
    from scipy.ndimage import gaussian_filter

    f = gaussian_filter(rng.standard_normal(shape), sigma, mode="wrap")
    return f / (np.abs(f).max() + 1e-12)


def make_phantom(seed: int = 2023) -> np.ndarray:
    """Return the phantom's labels ``(240, 240, 155) uint8`` (0, 1 necrotic, 2 edema, 3 enhancing).

    The tumour is centred about 45 mm from the midline; its boundaries are
    perturbed spheres (radius in mm, perturbation a low-pass random field), so
    they are irregular but each label is one solid, nested piece, as in a typical
    glioblastoma; a few edema finger-like extensions come from a second field.
    """
    rng = np.random.default_rng(seed)
    # Work on a 96^3 box around the tumour; the rest of the head is background.
    n = 96
    g = np.mgrid[:n, :n, :n].astype(np.float64) - (n - 1) / 2.0
    r = np.sqrt((g**2).sum(axis=0))
    field_a = _smooth_field(rng, (n, n, n), 6.0)
    field_b = _smooth_field(rng, (n, n, n), 3.0)
    # Anisotropic stretch gives an ovoid tumour, like most gliomas.
    stretch = np.sqrt((g[0] / 1.15) ** 2 + (g[1] / 0.95) ** 2 + (g[2] / 0.9) ** 2)
    core_r = stretch + 6.0 * field_a
    edema = (stretch + 14.0 * field_a + 7.0 * field_b) < 36.0
    enhancing = core_r < 20.0
    necrotic = (core_r + 4.0 * field_b) < 13.0
    box = np.zeros((n, n, n), dtype=np.uint8)
    box[edema] = 2
    box[enhancing] = 3
    box[necrotic] = 1
    del r
    labels = np.zeros(SAMPLE_SHAPE, dtype=np.uint8)
    # Voxel index of the box centre; with x = -i (mm) this sits at x = -75 mm... offset
    # from the midline (i = 120) by 45 voxels, in the anterior half (y = 239 - j).
    c = np.array([75, 80, 85])
    lo = c - n // 2
    labels[lo[0] : lo[0] + n, lo[1] : lo[1] + n, lo[2] : lo[2] + n] = box
    return labels


def write_sample(path=SAMPLE_PATH, *, seed: int = 2023) -> Path:
    """Write the phantom as a gzipped NIfTI-1 label map (uint8) and return its path."""
    import gzip

    import nibabel as nib

    img = nib.Nifti1Image(make_phantom(seed), _AFFINE)
    img.header.set_xyzt_units("mm")
    img.set_sform(_AFFINE, code=1)
    img.set_qform(_AFFINE, code=1)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # mtime=0 in the gzip header keeps the file byte-identical across runs.
    with open(path, "wb") as raw, gzip.GzipFile(fileobj=raw, mode="wb", mtime=0, filename="") as gz:
        gz.write(img.to_bytes())
    return path


def load_sample(affine: str = "auto"):
    """The built-in sample as a :class:`~meshsmooth.core.volume.LabelVolume` (regenerated if missing).

    ``affine``: as :func:`meshsmooth.io.nifti.load_labels` (the sample's sform and qform agree)."""
    if not SAMPLE_PATH.exists():
        write_sample()
    return load_labels(SAMPLE_PATH, name="sample_tumor", affine=affine)
