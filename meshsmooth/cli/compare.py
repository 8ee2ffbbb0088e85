"""``meshsmooth compare``: every smoothing method on every chosen label, as a table."""

from __future__ import annotations

import csv
import io
import json
import sys
from pathlib import Path

import meshsmooth as ms
import meshsmooth.compare
from meshsmooth.cli.options import METHOD_CHOICES, add_input_options, load_input, print_warnings
from meshsmooth.core.labels import SCHEMAS
from meshsmooth.io.mesh_writers import write_atomic

__all__ = ["add_compare_parser"]


def add_compare_parser(sub) -> None:
    """Register ``meshsmooth compare`` on an argparse subparsers object."""
    p = sub.add_parser(
        "compare",
        help="every smoothing method on every chosen label, as a table",
        description="Table 3 of the reference paper, plus the volume error against voxel "
        "truth, for every method on every chosen label (or region).",
    )
    p.add_argument("input", nargs="?", default=None, help=".nii/.nii.gz label map (default: the built-in sample)")
    p.add_argument(
        "--labels",
        nargs="+",
        default=None,
        help="labels/regions (default: every label; add whole_tumor to see label-aware Taubin differ)",
    )
    p.add_argument("--methods", nargs="+", choices=METHOD_CHOICES, default=None, help="default: all")
    p.add_argument("--iterations", type=int, default=15)
    p.add_argument("--schema", choices=tuple(SCHEMAS), default=None)
    p.add_argument("--repeats", type=int, default=3, help="timing repeats (median reported)")
    add_input_options(p)
    p.add_argument("--out", default=None, help="folder for compare.csv, compare.json and compare.md")
    p.set_defaults(func=_cmd_compare)


def _cmd_compare(args) -> int:
    volume = load_input(args.input, threshold=args.threshold, affine=args.affine)
    print_warnings(volume)
    rows = ms.compare_methods(
        volume,
        selection=args.labels or "labels",
        methods=args.methods,
        iterations=args.iterations,
        schema=args.schema,
        repeats=args.repeats,
    )
    table = ms.compare.format_table(rows)
    print(f"case {volume.name}: {len(rows)} runs")
    print(table)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
        write_atomic(out / "compare.csv", buf.getvalue().encode())
        write_atomic(out / "compare.json", json.dumps(rows, indent=2).encode())
        write_atomic(out / "compare.md", (table + "\n").encode())
        print(f"wrote compare.csv, compare.json, compare.md to {out}/", file=sys.stderr)
    return 0
