"""``meshsmooth batch``: the pipeline over every label map of a folder, locally or on Dask."""

from __future__ import annotations

import sys

from meshsmooth.batch.runner import MESH_FORMATS, BatchSettings, default_workers, run_batch
from meshsmooth.cli.options import add_pipeline_options, pipeline_kwargs
from meshsmooth.core.errors import MeshsmoothError

__all__ = ["add_batch_parser", "settings_from_args", "run_batch_command"]


def add_batch_parser(subparsers):
    """Add the ``batch`` subcommand to an ``argparse`` subparsers object; returns its parser.

    The pipeline options are those of ``meshsmooth run``
    (:func:`meshsmooth.cli.options.add_pipeline_options`), plus ``--format`` and ``--frame``.
    """
    p = subparsers.add_parser(
        "batch",
        help="smooth every label map of a folder; results.csv + report.html",
        description=(
            "Run the meshsmooth pipeline on every label map under INPUT_DIR (*.nii, *.nii.gz, "
            "recursively; BraTS *-seg / *_seg / OTMultiClass understood, image modalities skipped). "
            "Writes OUT_DIR/<case>/ (meshes, metrics.json), OUT_DIR/results.csv and OUT_DIR/report.html. "
            "Restartable: finished cases (same settings, same input bytes) are skipped."
        ),
    )
    p.add_argument("input_dir", metavar="INPUT_DIR", help="folder of label maps (searched recursively)")
    p.add_argument("--out", "-o", required=True, metavar="OUT_DIR", help="output folder")
    p.add_argument(
        "--workers",
        "-j",
        type=int,
        default=None,
        help=f"local worker processes (default min(2, cores) = {default_workers()}; 0 = in this process)",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="address of a running Dask scheduler (e.g. tcp://host:8786); its workers must see "
        "INPUT_DIR and OUT_DIR at the same paths. Default: the local pool",
    )
    add_pipeline_options(p)
    p.add_argument("--format", choices=MESH_FORMATS, default="stl", help="mesh format (default stl)")
    p.add_argument(
        "--frame",
        choices=("RAS", "LPS"),
        default="RAS",
        help="world frame of the written coordinates (default RAS; LPS for DICOM tools)",
    )
    p.add_argument("--no-report", action="store_true", help="write results.csv only, no report.html")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run_batch_command)
    return p


def settings_from_args(args) -> BatchSettings:
    """:class:`BatchSettings` from parsed ``batch`` arguments (the options of ``meshsmooth run``)."""
    kw = pipeline_kwargs(args)
    return BatchSettings(
        selection=tuple(kw["selection"]) if kw["selection"] else None,
        method=kw["method"],
        iterations=kw["iterations"],
        params=kw["params"],
        multilabel=kw["multilabel"],
        coarsen_factor=kw["coarsen_factor"],
        schema=kw["schema"],
        min_component_voxels=kw["min_component_voxels"],
        threshold=getattr(args, "threshold", None),
        affine=getattr(args, "affine", "auto"),
        fmt=args.format,
        frame=args.frame,
    )


def run_batch_command(args) -> int:
    """Run ``meshsmooth batch`` from parsed arguments; returns the exit status.

    0 when every case finished, 1 when some failed (each is listed on stderr and
    in ``results.csv``), 2 on a usage error (bad folder or option).
    """
    try:
        settings = settings_from_args(args)
        summary = run_batch(
            args.input_dir,
            args.out,
            settings=settings,
            workers=args.workers,
            scheduler=args.scheduler,
            progress=not args.quiet,
            report=not args.no_report,
        )
    except MeshsmoothError as exc:
        print(f"meshsmooth batch: error: {exc}", file=sys.stderr)
        return 2
    failed = [r for r in summary.records if r.get("status") != "ok"]
    print(
        f"{summary.n_cases} cases: {summary.n_cases - len(failed)} done "
        f"({summary.processed - summary.failed} now, {summary.skipped} skipped as finished), "
        f"{len(failed)} failed; {summary.wall_s:.1f} s\n"
        f"results: {summary.results_csv}" + (f"\nreport:  {summary.report_html}" if summary.report_html else ""),
        file=sys.stdout,
    )
    for r in failed:
        print(
            f"  failed {r['case']} ({r.get('input')}): {r.get('error_type')}: {r.get('error_message')}", file=sys.stderr
        )
    return 1 if failed else 0
