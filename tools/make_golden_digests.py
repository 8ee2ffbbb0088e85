"""Record or check SHA-256 digests of meshsmooth's outputs on fixed inputs.

The digests pin behaviour: every mesh's vertex and face arrays and every metric of
``run_pipeline`` (single-label and multi-label) on the built-in sample, synthetic label
maps made here from fixed seeds, and the real maps in ``../shared/data/`` where present.
Only digests are stored (``tests/golden/digests.json``); the real data stays where it is.

Usage::

    python3 tools/make_golden_digests.py            # rewrite tests/golden/digests.json
    python3 tools/make_golden_digests.py --check    # compare, print the differences

Regenerate in the same commit as a change that alters outputs on purpose, and say so
in ``CHANGELOG.md``. ``tests/test_golden.py`` runs the check.

Floating-point results depend on the numerical libraries (NumPy, SciPy, numba, scikit-image)
and the processor, so the file also records the environment it was made in (key
``ENVIRONMENT_KEY``); the test compares digests only in that environment. To move the digests
to a new environment, regenerate them there from a commit whose outputs are known good, then
check the change against them.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import platform
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DIGESTS_PATH = ROOT / "tests" / "golden" / "digests.json"
SHARED_DATA = ROOT.parent / "shared" / "data"
ENVIRONMENT_KEY = "_environment"
_LIBRARIES = ("numpy", "scipy", "numba", "skimage", "trimesh", "nibabel")


def _cpu() -> str:
    """The processor as the compilers see it: numba compiles for the host CPU's features and NumPy
    dispatches its loops by them, so either can change the last bits of a result."""
    try:
        import llvmlite.binding as llvm

        features = llvm.get_host_cpu_features().flatten()
        return f"{llvm.get_host_cpu_name()} {hashlib.sha256(features.encode()).hexdigest()[:12]}"
    except Exception:  # pragma: no cover - llvmlite comes with numba
        return platform.processor() or "unknown"


def environment() -> dict:
    """What the digests depend on besides meshsmooth's code: library versions and processor."""
    import importlib

    env = {"python": platform.python_version(), "machine": platform.machine(), "cpu": _cpu()}
    for name in _LIBRARIES:
        try:
            env[name] = importlib.import_module(name).__version__
        except ImportError:
            env[name] = None
    return env


def _canonical(obj):
    """JSON-ready, with floats written exactly (hex) and timing fields dropped."""
    if isinstance(obj, dict):
        return {
            str(k): _canonical(v)
            for k, v in sorted(obj.items(), key=lambda kv: str(kv[0]))
            if "time" not in str(k) and not str(k).endswith("_s")
        }
    if isinstance(obj, (list, tuple)):
        return [_canonical(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _canonical(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        return repr(x) if not math.isfinite(x) else x.hex()
    if obj is None or isinstance(obj, str):
        return obj
    return repr(obj)


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def mesh_digest(mesh) -> dict:
    v = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    f = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    return {
        "vertices": _sha(v.tobytes()),
        "faces": _sha(f.tobytes()),
        "n_vertices": int(len(v)),
        "n_faces": int(len(f)),
    }


def result_digest(result) -> dict:
    """Digests of one PipelineResult: each item's meshes and metrics, the label table, notes."""
    out = {
        "label_table": _sha(json.dumps(_canonical(result.label_table), sort_keys=True).encode()),
        "schema": result.schema,
        "items": {},
    }
    for name, item in result.items.items():
        out["items"][name] = {
            "original": mesh_digest(item.original),
            "smoothed": mesh_digest(item.smoothed),
            "metrics": _sha(json.dumps(_canonical(item.metrics), sort_keys=True).encode()),
        }
    return out


def synthetic_maps() -> dict:
    """Small label maps from fixed seeds: nested labels, fragments, touching labels."""
    g = np.mgrid[:40, :40, :40].astype(float)
    r = np.sqrt(((g - 19.5) ** 2).sum(0))
    nested = np.zeros((40, 40, 40), np.uint8)
    nested[r < 15] = 2
    nested[r < 9] = 1
    nested[(r < 5) & (g[0] > 19.5)] = 4
    rng = np.random.default_rng(7)
    frag = nested.copy()
    idx = rng.integers(2, 38, size=(120, 3))
    frag[idx[:, 0], idx[:, 1], idx[:, 2]] = rng.choice([1, 2, 4], size=120)
    many = np.zeros((36, 36, 36), np.int16)
    for k in range(1, 13):
        c = rng.uniform(6, 30, size=3)
        rad = rng.uniform(3, 7)
        many[np.sqrt(((g[:, :36, :36, :36] - c[:, None, None, None]) ** 2).sum(0)) < rad] = k * 7
    return {"nested": nested, "fragmented": frag, "many_labels": many}


def _volume(array, name, affine=None):
    import meshsmooth as ms

    aff = np.diag([1.0, 1.2, 0.8, 1.0]) if affine is None else affine
    return ms.LabelVolume(array, aff, name=name)


def cases():
    """(key, callable returning the digest dict) for every pinned run."""
    import meshsmooth as ms

    def pipeline(load, **kw):
        return lambda: result_digest(ms.run_pipeline(load(), **kw))

    yield "sample/taubin", pipeline(ms.load_sample)
    yield "sample/export", _export_digests
    yield "sample/multilabel", pipeline(ms.load_sample, multilabel=True)
    for name, arr in synthetic_maps().items():

        def load(a=arr, n=name):
            return _volume(a, n)

        for method in ms.SMOOTHING_METHODS:
            yield f"synthetic/{name}/{method}", pipeline(load, method=method, iterations=8)
        yield f"synthetic/{name}/multilabel", pipeline(load, multilabel=True)
        yield f"synthetic/{name}/multilabel_min3", pipeline(load, multilabel=True, min_component_voxels=3)
    for case in ("brats_2013_pat0001_1", "brats_2013_pat0002_1"):
        path = SHARED_DATA / "brats2015" / case / "OTMultiClass.nii.gz"

        def load(p=path):
            return ms.load_labels(p)

        yield f"brats2015/{case}/taubin", pipeline(load), path
        yield f"brats2015/{case}/multilabel", pipeline(load, multilabel=True), path
    tseg = SHARED_DATA / "more" / "totalsegmentator_example_seg.nii.gz"
    yield "more/totalsegmentator/taubin", pipeline(lambda: ms.load_labels(tseg)), tseg
    yield "more/totalsegmentator/multilabel", pipeline(lambda: ms.load_labels(tseg), multilabel=True), tseg


def _export_digests() -> dict:
    """Bytes of every mesh format in both frames, for the sample's smoothed whole tumour."""
    import meshsmooth as ms

    result = ms.run_pipeline(ms.load_sample(), selection=["whole_tumor"], iterations=5)
    mesh = result.items["whole_tumor"].smoothed
    from meshsmooth.io.mesh_writers import FORMATS, FRAMES, mesh_to_bytes

    return {f"{fmt}/{frame}": _sha(mesh_to_bytes(mesh, fmt, frame=frame)) for fmt in FORMATS for frame in FRAMES}


def compute(only=None) -> tuple[dict, list]:
    """Digests of every case whose input is present; and the keys skipped (input absent)."""
    digests, skipped = {}, []
    for entry in cases():
        key, fn, *needs = entry
        if only and not any(key.startswith(o) for o in only):
            continue
        if needs and not needs[0].exists():
            skipped.append(key)
            continue
        digests[key] = fn()
    return digests, skipped


def differences(expected: dict, got: dict, prefix="") -> list:
    """Paths where two digest trees differ."""
    out = []
    for k in sorted(set(expected) | set(got)):
        a, b = expected.get(k), got.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            out += differences(a, b, f"{prefix}{k}/")
        elif a != b:
            out.append(f"{prefix}{k}: expected {a!r}, got {b!r}")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare with the stored digests")
    ap.add_argument("--only", nargs="*", help="case keys (prefixes) to run")
    args = ap.parse_args(argv)
    got, skipped = compute(args.only)
    for key in skipped:
        print(f"skipped {key}: its input is absent", file=sys.stderr)
    if args.check:
        stored = json.loads(DIGESTS_PATH.read_text())
        recorded = stored.pop(ENVIRONMENT_KEY, None)
        if recorded != environment():
            print(f"note: digests recorded in {recorded}, this is {environment()}", file=sys.stderr)
        diff = differences({k: stored[k] for k in got}, got)
        print("\n".join(diff) or f"{len(got)} cases match")
        return 1 if diff else 0
    if skipped:
        print("refusing to write: every input must be present", file=sys.stderr)
        return 2
    DIGESTS_PATH.write_text(json.dumps({**got, ENVIRONMENT_KEY: environment()}, indent=1, sort_keys=True) + "\n")
    print(f"wrote {len(got)} cases to {DIGESTS_PATH.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
