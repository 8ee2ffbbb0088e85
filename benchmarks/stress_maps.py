"""Fragmented BraTS-like label maps for stress tests and scaling benchmarks (seed-reproducible).

Labels follow BraTS 2015 ``OTMultiClass``: 1 necrosis, 2 edema, 3 non-enhancing, 4 enhancing
(:data:`LABELS`). A map starts from a base, either

- ``"synthetic"``: nested blobs with noisy boundaries (edema around an enhancing rim around a
  necrotic core, patches of non-enhancing tumour inside the rim), or
- ``"brats:<case>"``: a shared BraTS 2015 case (``../shared/data/brats2015/<case>/OTMultiClass.nii.gz``,
  read with nibabel, never copied), cropped to its tumour with a margin,

scaled by ``scale`` (linear size; nearest-neighbour zoom of the case, or the blobs' radius), and is
then fragmented at ``level`` (1, 2, 4: "1x, 2x, 4x"):

1. thin shells: patches where the voxels of one label that touch another become a third label,
   a 1-voxel-thick layer between the two;
2. interleaved labels: small boxes inside the tumour where two labels alternate in 1-voxel slabs;
3. islands of 1-50 voxels (log-uniform sizes, grown voxel by voxel through faces) of the labels
   still short of their target, placed in and around the tumour where they touch no voxel of
   their own label, until every label has ``components_per_label(level, scale)`` 6-connected
   components (:func:`scipy.ndimage.label`'s default structure).

The target grows with the fragmentation level and with the area of the base (``scale ** 2``), so a
map keeps its fragmentation (components per face) when it is scaled: :func:`size_sweep` scales one
level from 25K to 275K faces, :func:`equal_faces_maps` scales each level to the same number of
faces. The largest standard setting, ``stress_map(4)``, has about 1,700 components over the 4
labels and about 275K faces of the conforming surface
(:func:`meshsmooth.multilabel.extract_multilabel_surface`).

:func:`real_maps` lists the real label maps of ``../shared/data/more/`` (its README.md's table) and
:meth:`RealMap.load` reads one.

Import from a test or a script by path (this folder is not a package)::

    sys.path.insert(0, str(ROOT / "benchmarks"))
    import stress_maps
"""

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"
BRATS_DIR = SHARED_DATA / "brats2015"
MORE_DIR = SHARED_DATA / "more"
BRATS_CASES = ("brats_2013_pat0001_1", "brats_2013_pat0002_1")

#: BraTS 2015 OTMultiClass labels.
LABELS = {1: "necrosis", 2: "edema", 3: "non_enhancing", 4: "enhancing"}
LEVELS = (1, 2, 4)
#: 6-connected components per label at level 1 and scale 1 (4x: about 425 per label, 1,700 in all).
COMPONENTS_PER_LABEL_1X = 106
#: Thin-shell patches and interleaved boxes per level at scale 1.
SHELLS_1X = 8
INTERLEAVED_1X = 3
ISLAND_VOXELS = (1, 50)
#: Radius (voxels) of the synthetic base's edema at scale 1.
SYNTHETIC_RADIUS = 47.0
#: Margin (voxels) around the tumour where islands may be placed, and kept around the map.
MARGIN = 6

_STEPS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.int64)
_SELF_AND_STEPS = np.vstack([np.zeros((1, 3), np.int64), _STEPS])


class DataUnavailable(FileNotFoundError):
    """The shared data a map is derived from is absent; the message says where it was looked for."""


@dataclass(frozen=True)
class StressMap:
    """A label map with its affine and how it was made.

    Parameters
    ----------
    name : str
        E.g. ``"synthetic-4x"``, ``"brats_2013_pat0001_1-2x-s1.41"``.
    labels : (i, j, k) ndarray of uint8 (int32 for real maps with labels above 255)
        Label per voxel, 0 background.
    affine : (4, 4) ndarray
        Voxel index (ijk) to world millimetres (RAS).
    source : str
        ``"synthetic"``, ``"brats:<case>"`` or ``"more:<file>"``.
    level : int or None
        Fragmentation level (None for a real map).
    scale : float
        Linear size of the base (1: standard).
    seed : int or None
    """

    name: str
    labels: np.ndarray
    affine: np.ndarray
    source: str
    level: int | None = None
    scale: float = 1.0
    seed: int | None = None
    meta: dict = field(default_factory=dict)

    @property
    def label_values(self) -> list:
        """Label values present (background excluded), ascending."""
        return [int(v) for v in np.unique(self.labels) if v != 0]

    def volume(self):
        """The map as a :class:`meshsmooth.core.volume.LabelVolume`."""
        from meshsmooth.core.volume import LabelVolume

        return LabelVolume(self.labels, self.affine, name=self.name)

    def components(self) -> dict:
        """``{label: number of 6-connected components}`` of every label present."""
        return count_components(self.labels)

    def n_faces(self) -> int:
        """Faces of the conforming multi-label surface of the map (extracted here)."""
        from meshsmooth.multilabel.surface import extract_multilabel_surface

        return int(len(extract_multilabel_surface(self.volume()).faces))

    def save_nifti(self, path) -> Path:
        """Write the map as a NIfTI-1 file (``.nii`` or ``.nii.gz``); returns the path."""
        import nibabel as nib

        path = Path(path)
        img = nib.Nifti1Image(np.asarray(self.labels), np.asarray(self.affine, dtype=np.float64))
        img.set_qform(img.affine, code=1)
        img.set_sform(img.affine, code=1)
        nib.save(img, str(path))
        return path


def count_components(labels: np.ndarray, values=None) -> dict:
    """``{label: 6-connected components}`` (:func:`scipy.ndimage.label`, face connectivity).

    Parameters
    ----------
    labels : (i, j, k) int ndarray
    values : iterable of int, optional
        Labels to count; default every non-zero label present.
    """
    from scipy import ndimage

    if values is None:
        values = [int(v) for v in np.unique(labels) if v != 0]
    out = {}
    for v in values:
        mask = labels == v
        out[int(v)] = int(ndimage.label(mask)[1]) if mask.any() else 0
    return out


def boundary_quads(labels: np.ndarray) -> int:
    """Voxel faces between different labels (background outside the grid included).

    Twice this is a quick estimate of the conforming surface's faces (it has a few percent more,
    where non-manifold edges and corners are split).
    """
    lab = np.pad(np.asarray(labels), 1)
    return int(sum(np.count_nonzero(np.diff(lab, axis=a)) for a in range(3)))


def components_per_label(level: float, scale: float = 1.0) -> int:
    """Target 6-connected components per label at fragmentation ``level`` and base ``scale``."""
    return max(int(round(COMPONENTS_PER_LABEL_1X * level * scale**2)), 1)


# --------------------------------------------------------------------------- bases


def _smooth_field(rng, shape, coarse: int = 8) -> np.ndarray:
    """A smooth random field of unit standard deviation on ``shape`` (linear zoom of blurred coarse noise)."""
    from scipy import ndimage

    small = ndimage.gaussian_filter(rng.normal(size=(coarse, coarse, coarse)), 1.0, mode="wrap")
    f = ndimage.zoom(small, [s / coarse for s in shape], order=1, mode="grid-wrap", grid_mode=True)
    f = f[: shape[0], : shape[1], : shape[2]]
    return (f - f.mean()) / max(float(f.std()), 1e-12)


def synthetic_base(scale: float = 1.0, seed: int = 0) -> tuple:
    """Nested blobs: edema (2) around an enhancing rim (4) around necrosis (1), with patches of
    non-enhancing tumour (3) inside the rim. Noisy boundaries, 1 mm voxels.

    Parameters
    ----------
    scale : float
        Linear size: the edema's radius is ``SYNTHETIC_RADIUS * scale`` voxels.
    seed : int

    Returns
    -------
    labels : (i, j, k) uint8 ndarray
    affine : (4, 4) ndarray
        diag(-1, -1, 1) as the BraTS 2015 cases (1 mm voxels, RAS).
    """
    if not scale > 0:
        raise ValueError(f"scale must be > 0, got {scale!r}")
    rng = np.random.default_rng([int(seed), 1])
    radius = SYNTHETIC_RADIUS * scale
    n = int(math.ceil(2 * radius * 1.3)) + 2 * MARGIN
    shape = (n, n, max(int(math.ceil(n * 0.85)), 8))
    g = np.stack(np.meshgrid(*[np.arange(s) - (s - 1) / 2 for s in shape], indexing="ij"))
    g[2] /= 0.85  # a slightly flattened tumour
    r = np.sqrt((g**2).sum(0)) / radius
    f1, f2, f3 = (_smooth_field(rng, shape) for _ in range(3))
    d_outer = r * (1 + 0.12 * f1)
    d_inner = r * (1 + 0.10 * f2)
    lab = np.zeros(shape, np.uint8)
    lab[d_outer <= 1.0] = 2
    lab[d_inner <= 0.55] = 4
    lab[(d_inner <= 0.5) & (f3 > 0.5)] = 3
    lab[d_inner <= 0.38] = 1
    affine = np.diag([-1.0, -1.0, 1.0, 1.0])
    affine[:3, 3] = [n - 1, n - 1, 0]
    return lab, affine


def brats_base(case: str, scale: float = 1.0, data_dir=None) -> tuple:
    """A shared BraTS 2015 case cropped to its tumour with a ``MARGIN``-voxel margin, zoomed by
    ``scale`` (nearest neighbour; voxels stay 1 mm, so the tumour grows ``scale`` times).

    Raises
    ------
    DataUnavailable
        Where the case's file is absent.
    """
    import nibabel as nib
    from scipy import ndimage

    if not scale > 0:
        raise ValueError(f"scale must be > 0, got {scale!r}")
    path = Path(data_dir or BRATS_DIR) / case / "OTMultiClass.nii.gz"
    if not path.exists():
        raise DataUnavailable(f"BraTS case {case!r} not found at {path} (the shared data folder is absent)")
    img = nib.load(str(path))
    lab = np.rint(np.asanyarray(img.dataobj)).astype(np.uint8)
    nz = np.argwhere(lab > 0)
    if not len(nz):
        raise ValueError(f"{path} has no tumour voxels (labels {sorted(np.unique(lab).tolist())})")
    lo, hi = nz.min(0), nz.max(0) + 1
    lab = lab[tuple(slice(a, b) for a, b in zip(lo, hi))]
    if scale != 1.0:
        lab = ndimage.zoom(lab, scale, order=0, grid_mode=True, mode="nearest")
    lab = np.pad(lab, MARGIN)
    direction = np.sign(np.diag(img.affine[:3, :3]))
    direction[direction == 0] = 1.0
    affine = np.diag([*direction, 1.0])
    affine[:3, 3] = img.affine[:3, :3] @ (lo - MARGIN) + img.affine[:3, 3]
    return lab, affine


def base_map(source: str, scale: float = 1.0, seed: int = 0) -> tuple:
    """``(labels, affine)`` of ``source``: ``"synthetic"`` or ``"brats:<case>"``."""
    if source == "synthetic":
        return synthetic_base(scale, seed)
    if source.startswith("brats:"):
        return brats_base(source.split(":", 1)[1], scale)
    raise ValueError(
        f"unknown source {source!r}; expected 'synthetic' or 'brats:<case>' (e.g. 'brats:{BRATS_CASES[0]}')"
    )


# --------------------------------------------------------------------------- fragmentation


def _grow_island(rng, size: int) -> np.ndarray:
    """Offsets (k, 3) of a face-connected island of ``size`` voxels grown at random from (0, 0, 0)."""
    pts = [(0, 0, 0)]
    seen = {(0, 0, 0)}
    while len(pts) < size:
        p = pts[int(rng.integers(len(pts)))]
        d = _STEPS[int(rng.integers(6))]
        q = (p[0] + int(d[0]), p[1] + int(d[1]), p[2] + int(d[2]))
        if q not in seen:
            seen.add(q)
            pts.append(q)
    return np.array(pts, dtype=np.int64)


def _closure(offsets: np.ndarray) -> np.ndarray:
    """The island's voxels and their 6-neighbours (unique offsets)."""
    return np.unique((offsets[:, None, :] + _SELF_AND_STEPS[None]).reshape(-1, 3), axis=0)


def _island_size(rng) -> int:
    lo, hi = ISLAND_VOXELS
    return int(min(max(round(math.exp(rng.uniform(math.log(lo), math.log(hi + 0.5)))), lo), hi))


def _candidate_centres(labels: np.ndarray) -> np.ndarray:
    """Voxels in the tumour or within ``MARGIN - 1`` voxels of it, away from the grid's edge."""
    from scipy import ndimage

    tumour = labels > 0
    near = ndimage.binary_dilation(tumour, iterations=max(MARGIN - 2, 1))
    inner = np.zeros_like(near)
    inner[2:-2, 2:-2, 2:-2] = True
    return np.argwhere(near & inner)


def _add_shells(labels: np.ndarray, rng, n: int) -> int:
    """``n`` patches where the voxels of label a touching label b become label c: 1-voxel layers."""
    from scipy import ndimage

    placed = 0
    values = [v for v in LABELS if (labels == v).any()] or list(LABELS)
    for _ in range(n * 4):
        if placed >= n:
            break
        a, b = (int(x) for x in rng.choice([0, *values], 2, replace=False))
        if a == 0:
            a, b = b, a  # the layer replaces tumour voxels, never background
        c = int(rng.choice([v for v in LABELS if v not in (a, b)]))
        touch = (labels == a) & ndimage.binary_dilation(labels == b)
        where = np.argwhere(touch)
        if not len(where):
            continue
        centre = where[int(rng.integers(len(where)))]
        rad = int(rng.integers(3, 7))
        sl = tuple(slice(max(int(x) - rad, 0), int(x) + rad + 1) for x in centre)
        axes = [np.arange(s.start, min(s.stop, n_)) for s, n_ in zip(sl, labels.shape)]
        g = np.stack(np.meshgrid(*axes, indexing="ij"))
        ball = ((g - centre[:, None, None, None]) ** 2).sum(0) <= rad * rad
        sub = labels[sl]
        sub[touch[sl] & ball] = c
        placed += 1
    return placed


def _add_interleaved(labels: np.ndarray, rng, n: int) -> int:
    """``n`` boxes (4-8 voxels a side) inside the tumour where two labels alternate in 1-voxel slabs."""
    inside = np.argwhere(labels[2:-2, 2:-2, 2:-2] > 0) + 2
    if not len(inside):
        return 0
    for _ in range(n):
        centre = inside[int(rng.integers(len(inside)))]
        half = int(rng.integers(2, 5))
        sl = tuple(slice(max(int(x) - half, 1), min(int(x) + half, s - 1)) for x, s in zip(centre, labels.shape))
        a, b = (int(x) for x in rng.choice(list(LABELS), 2, replace=False))
        axis = int(rng.integers(3))
        sub = labels[sl]
        idx = np.indices(sub.shape)[axis]
        sub[...] = np.where(idx % 2 == 0, a, b)
    return n


def fragment(
    labels: np.ndarray,
    level: float,
    *,
    seed: int = 0,
    scale: float = 1.0,
    target: int | None = None,
    max_rounds: int = 12,
) -> tuple:
    """Fragment a BraTS-like map: thin shells, interleaved boxes, then islands until every label
    has ``target`` 6-connected components.

    Parameters
    ----------
    labels : (i, j, k) int ndarray
        Not modified.
    level : float
        Fragmentation level (1, 2, 4: "1x, 2x, 4x").
    seed : int
    scale : float
        Linear size of the base: shells, boxes and the target scale with its area, ``scale ** 2``.
    target : int, optional
        Components per label; default :func:`components_per_label` ``(level, scale)``.
    max_rounds : int
        Rounds of island placement (each recounts the components).

    Returns
    -------
    labels : (i, j, k) uint8 ndarray
    info : dict
        ``target``, ``shells``, ``interleaved``, ``islands`` placed and ``rounds``.
    """
    if not level > 0:
        raise ValueError(f"level must be > 0, got {level!r}")
    rng = np.random.default_rng([int(seed), 2, int(round(level * 1000))])
    lab = np.array(labels, dtype=np.uint8, copy=True)
    area = scale**2
    target = components_per_label(level, scale) if target is None else int(target)
    shells = _add_shells(lab, rng, max(int(round(SHELLS_1X * level * area)), 1))
    interleaved = _add_interleaved(lab, rng, max(int(round(INTERLEAVED_1X * level * area)), 1))
    centres = _candidate_centres(lab)
    lo_ok, hi_ok = np.array([1, 1, 1]), np.array(lab.shape) - 2
    islands, rounds = 0, 0
    counts = count_components(lab, LABELS)
    while rounds < max_rounds and any(counts[v] < target for v in LABELS):
        rounds += 1
        for v in LABELS:
            short = target - counts[v]
            tries = 0
            while short > 0 and tries < 4 * (target - counts[v]) + 20:
                tries += 1
                offsets = _grow_island(rng, _island_size(rng))
                centre = centres[int(rng.integers(len(centres)))]
                vox = offsets + centre
                ring = _closure(offsets) + centre
                if (vox.min(0) < lo_ok).any() or (vox.max(0) > hi_ok).any():
                    continue
                if (ring.min(0) < 0).any() or (ring.max(0) >= np.array(lab.shape)).any():
                    continue
                if (lab[ring[:, 0], ring[:, 1], ring[:, 2]] == v).any():
                    continue  # it would join a component of its own label
                lab[vox[:, 0], vox[:, 1], vox[:, 2]] = v
                islands += 1
                short -= 1
        counts = count_components(lab, LABELS)
    info = {"target": target, "shells": shells, "interleaved": interleaved, "islands": islands, "rounds": rounds}
    return lab, info


# --------------------------------------------------------------------------- maps


def _source_tag(source: str) -> str:
    return source.split(":", 1)[1] if source.startswith("brats:") else source


def stress_map(level: float = 4, source: str = "synthetic", *, scale: float = 1.0, seed: int = 0) -> StressMap:
    """A fragmented BraTS-like map (see the module docstring).

    Parameters
    ----------
    level : float
        Fragmentation level: 1, 2 or 4 ("1x, 2x, 4x"; any positive number works).
    source : str
        ``"synthetic"`` or ``"brats:<case>"`` (e.g. ``"brats:brats_2013_pat0001_1"``).
    scale : float
        Linear size of the base (faces grow about as ``scale ** 2``).
    seed : int
        Same seed, same arguments: the same map, voxel for voxel.

    Raises
    ------
    DataUnavailable
        A BraTS source whose file is absent.
    """
    base, affine = base_map(source, scale, seed)
    lab, info = fragment(base, level, seed=seed, scale=scale)
    name = f"{_source_tag(source)}-{level:g}x" + (f"-s{scale:.2f}" if scale != 1.0 else "")
    return StressMap(name, lab, affine, source, level=level, scale=float(scale), seed=int(seed), meta=info)


#: Faces of the conforming surface at scale 1 about ``a + b * level``: ``{source: (a, b)}``, the
#: first guess of :func:`map_with_faces` (which then measures).
BASE_FACES = {"synthetic": (122_000, 37_000)}


def map_with_faces(
    level: float, faces: int, source: str = "synthetic", *, seed: int = 0, tolerance: float = 0.05, max_tries: int = 5
) -> StressMap:
    """:func:`stress_map` at ``level`` scaled until its conforming surface has ``faces`` faces
    (within ``tolerance``, relative; the closest of ``max_tries`` otherwise). The fragmentation
    (components per unit of base area) stays that of ``level``.

    ``meta['faces']`` holds the faces measured.
    """
    if faces <= 0:
        raise ValueError(f"faces must be > 0, got {faces!r}")
    base = BASE_FACES.get(source, BASE_FACES["synthetic"])
    scale, best = math.sqrt(faces / (base[0] + base[1] * level)), None
    for _ in range(max_tries):
        m = stress_map(level, source, scale=scale, seed=seed)
        got = m.n_faces()
        if best is None or abs(got - faces) < abs(best[1] - faces):
            best = (m, got)
        if abs(got - faces) <= tolerance * faces:
            break
        scale *= math.sqrt(faces / got)
    m, got = best
    m.meta["faces"] = got
    return m


def equal_faces_maps(faces: int = 275_000, levels=LEVELS, source: str = "synthetic", *, seed: int = 0) -> list:
    """One map per fragmentation level, each scaled to about ``faces`` faces (time vs fragmentation
    at equal faces)."""
    return [map_with_faces(level, faces, source, seed=seed) for level in levels]


SWEEP_FACES = (25_000, 50_000, 100_000, 175_000, 275_000)


def size_sweep(faces=SWEEP_FACES, level: float = 4, source: str = "synthetic", *, seed: int = 0) -> list:
    """Maps of one fragmentation level scaled to each face count (time vs faces)."""
    return [map_with_faces(level, int(n), source, seed=seed) for n in faces]


def standard_maps(levels=LEVELS, *, seed: int = 0, sources=None) -> list:
    """The stress set at scale 1: the synthetic base and every shared BraTS case present, at each level.

    A BraTS case whose file is absent is left out (see :func:`available_brats_cases`).
    """
    sources = sources or ["synthetic"] + [f"brats:{c}" for c in available_brats_cases()]
    return [stress_map(level, s, seed=seed) for s in sources for level in levels]


def available_brats_cases(data_dir=None) -> list:
    """The shared BraTS 2015 cases whose ``OTMultiClass.nii.gz`` exists."""
    d = Path(data_dir or BRATS_DIR)
    return [c for c in BRATS_CASES if (d / c / "OTMultiClass.nii.gz").exists()]


# --------------------------------------------------------------------------- real maps


@dataclass(frozen=True)
class RealMap:
    """A real label map of ``../shared/data/more/`` as its README.md describes it."""

    name: str  # file name without .nii.gz
    path: Path
    what: str
    grid: str
    labels: str  # the README's "labels" column, e.g. "53 (2-530), up to 2,251 components per label"
    source: str
    licence: str

    def load(self) -> StressMap:
        """Read the map with nibabel (labels rounded to integers; values as published)."""
        import nibabel as nib

        img = nib.load(str(self.path))
        data = np.rint(np.asanyarray(img.dataobj))
        dtype = np.uint8 if data.min() >= 0 and data.max() <= 255 else np.int32
        return StressMap(self.name, data.astype(dtype), np.asarray(img.affine, float), f"more:{self.path.name}")


def real_maps(data_dir=None) -> list:
    """The real maps listed in ``data_dir/README.md`` (default ``../shared/data/more``) whose files exist.

    Raises
    ------
    DataUnavailable
        Where the folder or its README.md is absent.
    """
    d = Path(data_dir or MORE_DIR)
    readme = d / "README.md"
    if not readme.exists():
        raise DataUnavailable(f"real label maps not found: {readme} is absent (the shared data folder is absent)")
    out = []
    for line in readme.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 6 or not re.fullmatch(r"[\w.\-]+\.nii(\.gz)?", cells[0]):
            continue
        path = d / cells[0]
        if path.exists():
            name = re.sub(r"\.nii(\.gz)?$", "", cells[0])
            out.append(RealMap(name, path, cells[1], cells[2], cells[3], cells[4], cells[5]))
    return out


def main(argv=None) -> int:
    """Print the stress set's components and faces (``python3 benchmarks/stress_maps.py``)."""
    import argparse
    import sys
    import time

    sys.path.insert(0, str(ROOT))
    ap = argparse.ArgumentParser(description="components and faces of the stress maps")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--levels", type=float, nargs="+", default=list(LEVELS))
    args = ap.parse_args(argv)
    for m in standard_maps(args.levels, seed=args.seed):
        t = time.perf_counter()
        faces = m.n_faces()
        comps = m.components()
        print(
            f"{m.name:32s} shape {m.labels.shape} components {comps} total {sum(comps.values()):5d} "
            f"faces {faces:7d} (2 x quads {2 * boundary_quads(m.labels):7d}) {m.meta} {time.perf_counter() - t:.1f} s"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
