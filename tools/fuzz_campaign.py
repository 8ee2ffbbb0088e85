"""Fuzz campaign: many small noisy label maps through the whole product, every failure listed.

Usage::

    python3 tools/fuzz_campaign.py [--maps 1000] [--start 0] [--checks multilabel,options,methods,regions,export]

The maps are ``noisy_labels`` of ``tests/helpers_labels.py`` (seed-reproducible: voxel noise,
blurred blobs with specks, overlapping boxes; 2-13 voxels a side, 1-5 labels; odd
seeds with a random rotation, scaling, mirroring and shift). Checks, per map:

- ``multilabel``: the conforming surface with the default smoothing and the BraTS
  2015 regions (as the pipeline smooths a BraTS map): every label watertight at its
  voxel volume (1e-8 relative), no crossing face pair;
- ``options``: the same with random options (iterations 0-30, ``w_cross`` 0-0.5,
  flips and volume correction on or off, half with up to three random regions,
  0-8 curvature-fairing passes);
- ``methods``: one smoothing method (in turn) through :func:`run_pipeline`: no
  exception other than a :class:`MeshsmoothError`, finite vertices and metrics,
  watertight meshes;
- ``regions``: up to six unions of labels cut from the smoothed conforming surface:
  watertight, at their voxel volume;
- ``export``: :func:`run_pipeline` (multi-label or not) written as STL, OBJ and PLY
  and read back by trimesh (which welds vertices by position): watertight, same volume.

A tool, not a unit test: the unit tests hold the maps it found failing as regression
cases (``tests/multilabel/test_multilabel.py``, ``tests/metrics/test_deviation.py``) and a few property
tests (``tests/test_fuzz.py``). Exit status 1 when anything failed.
"""

from __future__ import annotations

import argparse
import io
import itertools
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from meshsmooth.core.errors import MeshsmoothError  # noqa: E402
from meshsmooth.core.labels import SCHEMAS  # noqa: E402
from meshsmooth.core.mesh import topology_report  # noqa: E402
from meshsmooth.core.volume import LabelVolume  # noqa: E402
from meshsmooth.metrics.quality import compute_signed_volume, count_self_intersections  # noqa: E402
from meshsmooth.multilabel.pipeline import smoothing_regions  # noqa: E402
from meshsmooth.multilabel.smooth import smooth_multilabel  # noqa: E402
from meshsmooth.multilabel.surface import extract_multilabel_surface  # noqa: E402
from meshsmooth.pipeline import run_pipeline  # noqa: E402
from meshsmooth.smoothing.methods import SMOOTHING_METHODS  # noqa: E402
from tests.helpers_labels import noisy_labels  # noqa: E402

CHECKS = ("multilabel", "options", "methods", "regions", "export")


def _labels_exact(surface, lab, det, *, volumes=True):
    for value in surface.labels:
        m = surface.label_mesh(value)
        if not topology_report(m.faces, m.n_vertices)["watertight"]:
            return f"label {value} not watertight"
        truth = float((lab == value).sum()) * det
        if volumes and abs(compute_signed_volume(m.vertices, m.faces) - truth) > 1e-8 * truth:
            return f"label {value} volume {compute_signed_volume(m.vertices, m.faces):.6g} vs {truth:.6g}"
    return None


def _random_regions(labels, rng):
    """Up to three random label subsets (nested or not) as composite regions."""
    labels = list(labels)
    out = []
    for _ in range(int(rng.integers(1, 4))):
        k = int(rng.integers(1, len(labels) + 1))
        out.append(sorted(int(v) for v in rng.choice(labels, size=k, replace=False)))
    return out


def check_multilabel(lab, aff, rng, *, options=False):
    s = extract_multilabel_surface(LabelVolume(lab, aff))
    # The defaults as the pipeline runs them on a BraTS map: its regions, tumour core first.
    opts = {"regions": [list(r) for r in smoothing_regions(SCHEMAS["brats2015"], s.labels)]}
    if options:
        opts = dict(
            iterations=int(rng.integers(0, 31)),
            w_cross=float(rng.choice([0.0, 0.1, 0.3, 0.5])),
            preserve_volume=bool(rng.random() < 0.8),
            flip_edges=bool(rng.random() < 0.8),
            regions=_random_regions(s.labels, rng) if rng.random() < 0.5 and s.labels else None,
            fair_passes=int(rng.integers(0, 9)),
        )
    sm = smooth_multilabel(s, **opts)
    if not np.isfinite(sm.vertices).all():
        return f"{opts}: non-finite vertices"
    bad = _labels_exact(sm, lab, abs(np.linalg.det(aff[:3, :3])), volumes=opts.get("preserve_volume", True))
    if bad:
        return f"{opts}: {bad}"
    x = count_self_intersections(sm.vertices, sm.faces)["pairs"]
    return f"{opts}: {x} crossing pairs" if x else None


def check_methods(lab, aff, rng, seed):
    methods = list(SMOOTHING_METHODS)
    method = methods[seed % len(methods)]
    ml = method in ("taubin", "label_aware_taubin") and rng.random() < 0.5
    it = int(rng.integers(0, 25))
    try:
        r = run_pipeline(LabelVolume(lab, aff, name="fuzz"), method=method, iterations=it, multilabel=ml)
    except MeshsmoothError:
        return None
    for name, item in r.items.items():
        m = item.smoothed
        if not np.isfinite(m.vertices).all():
            return f"{method} {it}: {name} non-finite"
        if not topology_report(m.faces, m.n_vertices)["watertight"]:
            return f"{method} {it} multilabel={ml}: {name} not watertight"
        for key, value in item.metrics["after"].items():
            if isinstance(value, float) and not math.isfinite(value):
                return f"{method} {it}: {name} {key} = {value}"
    return None


def check_regions(lab, aff, rng):
    s = extract_multilabel_surface(LabelVolume(lab, aff))
    sm = smooth_multilabel(s, iterations=int(rng.integers(0, 30)))
    det = abs(np.linalg.det(aff[:3, :3]))
    subsets = [list(c) for r in range(2, len(s.labels) + 1) for c in itertools.combinations(s.labels, r)]
    for sub in subsets[:6]:
        m = sm.region_mesh(sub)
        truth = float(np.isin(lab, sub).sum()) * det
        if not topology_report(m.faces, m.n_vertices)["watertight"]:
            return f"region {sub} not watertight"
        if abs(compute_signed_volume(m.vertices, m.faces) - truth) > 1e-8 * truth:
            return f"region {sub} volume off"
    return None


def check_export(lab, aff, rng):
    import trimesh

    from meshsmooth.io.mesh_writers import mesh_to_bytes

    ml = bool(rng.random() < 0.7)
    try:
        r = run_pipeline(LabelVolume(lab, aff, name="fuzz"), multilabel=ml)
    except MeshsmoothError:
        return None
    for name, item in r.items.items():
        want = item.metrics["after"]["volume_mm3"]
        for fmt in ("stl", "obj", "ply"):
            tm = trimesh.load(io.BytesIO(mesh_to_bytes(item.smoothed, fmt)), file_type=fmt)
            if not tm.is_watertight:
                return f"multilabel={ml}: {name}.{fmt} not watertight as read back"
            if abs(tm.volume - want) > 1e-4 * max(1.0, abs(want)):
                return f"multilabel={ml}: {name}.{fmt} volume {tm.volume:.6g} vs {want:.6g}"
    return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maps", type=int, default=1000)
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--checks", default=",".join(CHECKS))
    args = ap.parse_args(argv)
    checks = [c for c in args.checks.split(",") if c]
    unknown = sorted(set(checks) - set(CHECKS))
    if unknown:
        ap.error(f"unknown checks {unknown}; expected some of {list(CHECKS)}")
    failures, maps, t0 = [], 0, time.perf_counter()
    for seed in range(args.start, args.start + args.maps):
        lab, aff = noisy_labels(seed)
        if not lab.any():
            continue
        maps += 1
        for check in checks:
            rng = np.random.default_rng([seed, CHECKS.index(check)])
            try:
                if check in ("multilabel", "options"):
                    msg = check_multilabel(lab, aff, rng, options=check == "options")
                elif check == "methods":
                    msg = check_methods(lab, aff, rng, seed)
                elif check == "regions":
                    msg = check_regions(lab, aff, rng)
                else:
                    msg = check_export(lab, aff, rng)
            except Exception as exc:  # a crash is a finding, not the end of the campaign
                msg = f"{type(exc).__name__}: {exc}"
            if msg:
                failures.append((seed, check, msg))
                print(f"FAIL seed {seed} {check}: {msg}", flush=True)
    print(
        f"{maps} maps x {len(checks)} checks ({', '.join(checks)}) in {time.perf_counter() - t0:.0f} s: "
        f"{len(failures)} failures"
    )
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
