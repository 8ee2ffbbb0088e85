"""``meshsmooth run``: mesh, smooth, measure and export one label map."""

from __future__ import annotations

import sys

import meshsmooth as ms
from meshsmooth.batch.runner import is_terminal
from meshsmooth.cli.options import (
    add_pipeline_options,
    check_output_folder,
    load_input,
    pipeline_kwargs,
    print_warnings,
)

__all__ = ["add_run_parser", "format_summary"]


def add_run_parser(sub) -> None:
    """Register ``meshsmooth run`` on an argparse subparsers object."""
    run = sub.add_parser(
        "run",
        help="mesh, smooth, measure and export one label map",
        description="Mesh every selected label/region, smooth, measure, and write one "
        "mesh per label plus metrics.json into --out.",
    )
    run.add_argument("input", nargs="?", default=None, help=".nii or .nii.gz label map (default: the built-in sample)")
    add_pipeline_options(run)
    run.add_argument("--format", choices=("stl", "obj", "ply"), default="stl", help="mesh format (default stl)")
    run.add_argument(
        "--frame",
        choices=("RAS", "LPS"),
        default="RAS",
        help="world frame of the written coordinates (default RAS; LPS for DICOM tools)",
    )
    run.add_argument("--out", default="meshsmooth-out", help="output folder (default ./meshsmooth-out)")
    run.add_argument("--quiet", action="store_true", help="no progress or summary on the terminal")
    run.add_argument(
        "--no-metrics",
        dest="metrics",
        action="store_false",
        help="skip measuring the meshes (curvature, aspect ratio, topology, deviation): the same meshes, "
        'and metrics.json and the summary keep only counts and volumes ("metrics": "off" in its settings)',
    )
    run.set_defaults(func=_cmd_run)


def _progress_printer(quiet: bool):
    """The pipeline's progress as a bar on stderr, where stderr is a terminal; None
    elsewhere (a log file or a pipe would collect every redraw of the bar)."""
    if quiet or not is_terminal(sys.stderr):
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return lambda f, m: print(f"[{f:4.0%}] {m}", file=sys.stderr)
    bar = tqdm(total=100, file=sys.stderr, bar_format="{l_bar}{bar}| {elapsed}", leave=False)

    def report(fraction, message):
        bar.set_description_str(message[:48].ljust(48))
        bar.n = int(round(100 * fraction))
        bar.refresh()
        if fraction >= 1.0:
            bar.close()

    return report


def _cmd_run(args) -> int:
    check_output_folder(args.out)
    volume = load_input(args.input, threshold=args.threshold, affine=args.affine)
    warnings = print_warnings(volume)
    result = ms.run_pipeline(
        volume, metrics=args.metrics, progress=_progress_printer(args.quiet), **pipeline_kwargs(args)
    )
    files = ms.write_outputs(result, args.out, fmt=args.format, frame=args.frame)
    if not args.quiet:
        print(format_summary(result))
        for note in result.notes:
            if note not in warnings:  # those are on stderr already
                print(f"note: {note}")
        print(f"wrote {len(files)} files to {args.out}/ (metrics.json last)")
    return 0


def format_summary(result) -> str:
    """A plain-text table: per label/region volume vs voxel truth and quality change.

    Items of ``run_pipeline(metrics=False)`` have no aspect ratio or topology: ``-`` there."""
    head = f"{'label/region':<18}{'verts':>8}{'voxel mL':>10}{'mesh mL':>10}{'err %':>8}{'dV %':>8}{'AR':>12}{'H':>6}"
    off = ", metrics off" if result.settings.get("metrics") == "off" else ""
    lines = [
        f"case {result.case} ({result.schema}), {result.settings['method']} x{result.settings['iterations']}{off}",
        head,
        "-" * len(head),
    ]
    for name, it in result.items.items():
        a, b = it.metrics["after"], it.metrics["before"]
        truth = it.original.meta.get("voxel_truth_mm3", float("nan")) / 1000.0
        err = a.get("volume_error_pct")
        dv = a.get("volume_change_pct")
        if "aspect_ratio_mean" in a:
            ar = f"{b.get('aspect_ratio_mean', float('nan')):.3f}>{a.get('aspect_ratio_mean', float('nan')):.3f}"
        else:
            ar = "-"
        wt = ("ok" if a["watertight"] else "OPEN") if "watertight" in a else "-"
        lines.append(
            f"{name:<18}{it.smoothed.n_vertices:>8}{truth:>10.3f}{a.get('volume_ml', float('nan')):>10.3f}"
            f"{_fmt(err):>8}{_fmt(dv):>8}{ar:>12}{wt:>6}"
        )
    return "\n".join(lines)


def _fmt(x):
    return "n/a" if x is None else f"{x:+.2f}"
