"""Loading, surfaces and label table: this checkout against an earlier git revision, same outputs.

Run from the project root::

    python3 benchmarks/compare_revisions.py            # against e19832e (before the speed-ups)
    python3 benchmarks/compare_revisions.py --rev HEAD~3

The earlier ``nifti``, ``surface``, ``labels`` and ``volume`` modules are taken
with ``git show REV:meshsmooth/<module>.py`` into a temporary folder (their
relative imports pointed at the installed package, their own ``crop_to_labels``
kept), outputs are asserted identical (labels, every mesh's vertices, faces and
meta, the label table), and both are timed interleaved: median of ``--runs``
after one warm-up, wall clock and process CPU time. Not part of ``run_all.py``
(it needs the git history).
"""

from __future__ import annotations

import argparse
import importlib.util
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
from _common import describe_machine, print_table, time_interleaved  # noqa: E402

CASES = ("brats_2013_pat0001_1", "brats_2013_pat0002_1")
BRATS_DIR = ROOT.parent / "shared" / "data" / "brats2015"


def _old_module(rev: str, name: str, folder: Path):
    src = subprocess.run(
        ["git", "show", f"{rev}:meshsmooth/{name}.py"], cwd=ROOT, check=True, capture_output=True, text=True
    ).stdout
    src = re.sub(r"^(\s*)from \.(\w+) import", r"\1from meshsmooth.\2 import", src, flags=re.M)
    path = folder / f"old_{name}.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location(f"old_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", default="e19832e", help="earlier revision (default e19832e)")
    ap.add_argument("--runs", type=int, default=7)
    args = ap.parse_args(argv)
    from meshsmooth.core import labels as labels
    from meshsmooth.io import nifti as nifti
    from meshsmooth.surface.extract import extract as surface

    with tempfile.TemporaryDirectory() as tmp:
        old = {n: _old_module(args.rev, n, Path(tmp)) for n in ("volume", "nifti", "surface", "labels")}
        old["surface"].crop_to_labels = old["volume"].crop_to_labels
        rows = []
        for case in CASES:
            p = BRATS_DIR / case / "OTMultiClass.nii.gz"
            if not p.exists():
                print(f"SKIPPED {case}: {p} not found")
                continue
            vol, vol_old = nifti.load_labels(p), old["nifti"].load_labels(p)
            assert np.array_equal(vol.labels, vol_old.labels) and vol.labels.dtype == vol_old.labels.dtype
            a, b = old["surface"].extract_surfaces(vol_old), surface.extract_surfaces(vol)
            assert list(a) == list(b)
            for k in a:
                assert np.array_equal(a[k].vertices, b[k].vertices) and np.array_equal(a[k].faces, b[k].faces)
                assert a[k].meta == b[k].meta, k
            assert old["labels"].label_table(vol_old) == labels.label_table(vol)
            t = time_interleaved(
                {
                    "load old": lambda: old["nifti"].load_labels(p),
                    "load new": lambda: nifti.load_labels(p),
                    "surf old": lambda: old["surface"].extract_surfaces(vol_old),
                    "surf new": lambda: surface.extract_surfaces(vol),
                    "table old": lambda: old["labels"].label_table(vol_old),
                    "table new": lambda: labels.label_table(vol),
                },
                runs=args.runs,
            )
            for key, label in (
                ("load", "load_labels"),
                ("surf", "extract_surfaces (7 meshes)"),
                ("table", "label_table"),
            ):
                o, n = t[f"{key} old"], t[f"{key} new"]
                rows.append(
                    {
                        "case": case,
                        "function": label,
                        "before_s": o.median_s,
                        "after_s": n.median_s,
                        "speedup": f"{o.median_s / n.median_s:.1f}x",
                        "before_cpu": o.cpu_median_s,
                        "after_cpu": n.cpu_median_s,
                        "cpu_speedup": f"{o.cpu_median_s / n.cpu_median_s:.1f}x",
                    }
                )
    print(f"Machine: {describe_machine()}\n")
    print_table(
        rows,
        [
            "case",
            "function",
            ("before_s", f"{args.rev} (s)", ".3f"),
            ("after_s", "now (s)", ".3f"),
            "speedup",
            ("before_cpu", f"CPU {args.rev} (s)", ".3f"),
            ("after_cpu", "CPU now (s)", ".3f"),
            ("cpu_speedup", "CPU speedup"),
        ],
        title=f"{args.rev} vs this checkout, identical outputs asserted; median of {args.runs} interleaved runs",
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
