"""The ``meshsmooth`` command line.

``meshsmooth run [INPUT]``  mesh, smooth, measure and export one label map
                            (the built-in sample when INPUT is omitted);
``meshsmooth compare INPUT`` every smoothing method on every chosen label, as a table;
``meshsmooth batch DIR``    the same pipeline over a cohort, locally or on Dask;
``meshsmooth app``          start the Streamlit app.

Heavy modules are imported inside the commands so ``--help`` answers at once.
Errors of the package (:class:`~meshsmooth.errors.MeshsmoothError`) print one
line naming the problem and exit with status 2; nothing is half-written.
"""

from __future__ import annotations

import argparse
import json
import sys

from .labels import SCHEMAS
from .nifti_transforms import AFFINE_CHOICES

__all__ = ["main", "build_parser"]

# Listed here (not imported) so that --help needs no numpy/scipy import; a test
# checks this list equals meshsmooth.smoothing.SMOOTHING_METHODS.
METHOD_CHOICES = (
    "laplacian",
    "taubin",
    "label_aware_taubin",
    "bilateral",
    "curvature_adaptive",
    "hc_laplacian",
    "windowed_sinc",
)


def _parse_param(text: str):
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"--param expects NAME=VALUE, got {text!r}")
    k, v = text.split("=", 1)
    try:
        val = json.loads(v)
    except json.JSONDecodeError:
        val = v
    return k.strip(), val


def add_pipeline_options(p: argparse.ArgumentParser) -> None:
    """Options shared by ``run``, ``compare`` and ``batch``."""
    p.add_argument("--labels", nargs="+", default=None, metavar="LABEL",
                   help="label values, label names (edema) or regions (whole_tumor, tumor_core, "
                        "enhancing_tumor); default: every label present and every region")
    p.add_argument("--schema", choices=tuple(SCHEMAS), default=None,
                   help="label convention; default: detected (a 4 present means pre-2023 BraTS, or BraTS 2024 "
                        "post-treatment in a file named BraTS-GLI-00001-000...)")
    p.add_argument("--method", choices=METHOD_CHOICES, default="taubin", help="smoothing method (default: taubin)")
    p.add_argument("--iterations", type=int, default=15,
                   help="smoothing iterations (Taubin: one = shrink + inflate); default 15")
    p.add_argument("--lam", type=float, default=None, help="shrink factor lambda > 0 (default 0.5)")
    p.add_argument("--mu", type=float, default=None, help="inflate factor mu < -lambda (Taubin; default -0.53)")
    p.add_argument("--param", type=_parse_param, action="append", default=[], metavar="NAME=VALUE",
                   help="any other method parameter, e.g. --param w_cross=0.3 --param pass_band=0.1")
    p.add_argument("--multilabel", action="store_true",
                   help="one conforming multi-label surface: shared interfaces, per-label voxel volume kept")
    p.add_argument("--min-component-voxels", type=int, default=0,
                   help="with --multilabel: drop components smaller than this many voxels (default 0: keep all)")
    p.add_argument("--coarsen", type=int, nargs="+", default=[1], metavar="F",
                   help="coarsen by an integer factor (one, or one per axis) with majority pooling")
    p.add_argument("--threshold", type=float, default=None,
                   help="read a probability map / soft mask: voxels >= THRESHOLD become label 1")
    p.add_argument("--affine", choices=AFFINE_CHOICES, default="auto",
                   help="which header transform places the voxels: auto (nibabel's: the sform, else the "
                        "qform), sform, qform, or itk (as 3D Slicer does); default auto")


def pipeline_kwargs(args) -> dict:
    """Keyword arguments of :func:`meshsmooth.pipeline.run_pipeline` from parsed options."""
    params = dict(args.param)
    if args.lam is not None:
        params["lam"] = args.lam
    if args.mu is not None:
        params["mu"] = args.mu
    coarsen = args.coarsen[0] if len(args.coarsen) == 1 else tuple(args.coarsen)
    return {
        "selection": args.labels,
        "method": args.method,
        "iterations": args.iterations,
        "params": params,
        "multilabel": args.multilabel,
        "coarsen_factor": coarsen,
        "schema": args.schema,
        "min_component_voxels": args.min_component_voxels,
    }


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="meshsmooth",
        description="Smooth, volume-faithful, watertight surface meshes from NIfTI label maps.",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="mesh, smooth, measure and export one label map",
                         description="Mesh every selected label/region, smooth, measure, and write one "
                                     "mesh per label plus metrics.json into --out.")
    run.add_argument("input", nargs="?", default=None,
                     help=".nii or .nii.gz label map (default: the built-in sample)")
    add_pipeline_options(run)
    run.add_argument("--format", choices=("stl", "obj", "ply"), default="stl", help="mesh format (default stl)")
    run.add_argument("--frame", choices=("RAS", "LPS"), default="RAS",
                     help="world frame of the written coordinates (default RAS; LPS for DICOM tools)")
    run.add_argument("--out", default="meshsmooth-out", help="output folder (default ./meshsmooth-out)")
    run.add_argument("--quiet", action="store_true", help="no progress or summary on the terminal")
    run.set_defaults(func=_cmd_run)

    try:
        from .compare import add_compare_parser
    except ImportError:  # pragma: no cover - compare is part of the package
        add_compare_parser = None
    if add_compare_parser is not None:
        add_compare_parser(sub)

    try:
        from .batch import add_batch_parser
    except ImportError:  # pragma: no cover
        add_batch_parser = None
    if add_batch_parser is not None:
        add_batch_parser(sub)

    app = sub.add_parser("app", help="start the Streamlit app (on 127.0.0.1)")
    app.add_argument("streamlit_args", nargs=argparse.REMAINDER, help="passed on to `streamlit run`")
    app.set_defaults(func=_cmd_app)
    return parser


def load_input(path, *, threshold=None, affine="auto"):
    """The label volume of ``path`` (or the built-in sample when ``None``)."""
    from .nifti import load_labels
    from .sample import load_sample

    if path is None:
        if threshold is not None:
            raise SystemExit("--threshold needs an INPUT file (the sample is an integer label map)")
        return load_sample(affine=affine)
    return load_labels(path, threshold=threshold, affine=affine)


def check_output_folder(out) -> None:
    """Refuse, before any work, an output path that exists and is not a folder."""
    from pathlib import Path

    from .errors import ParameterError

    p = Path(out)
    if p.exists() and not p.is_dir():
        raise ParameterError(f"--out {out} exists and is not a folder; expected a folder (it is created if absent)")


def _progress_printer(quiet: bool):
    """The pipeline's progress as a bar on stderr, where stderr is a terminal; None
    elsewhere (a log file or a pipe would collect every redraw of the bar)."""
    from .batch import is_terminal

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
    from .pipeline import run_pipeline, write_outputs

    check_output_folder(args.out)
    volume = load_input(args.input, threshold=args.threshold, affine=args.affine)
    warnings = print_warnings(volume)
    result = run_pipeline(volume, progress=_progress_printer(args.quiet), **pipeline_kwargs(args))
    files = write_outputs(result, args.out, fmt=args.format, frame=args.frame)
    if not args.quiet:
        print(format_summary(result))
        for note in result.notes:
            if note not in warnings:  # those are on stderr already
                print(f"note: {note}")
        print(f"wrote {len(files)} files to {args.out}/ (metrics.json last)")
    return 0


def print_warnings(volume) -> list:
    """Print the loader's warnings (where 3D Slicer places the voxels elsewhere...) on stderr,
    before the work and even with ``--quiet``; returns them."""
    warnings = list(volume.meta.get("warnings", ()))
    for w in warnings:
        print(f"meshsmooth: warning: {w}", file=sys.stderr)
    return warnings


def format_summary(result) -> str:
    """A plain-text table: per label/region volume vs voxel truth and quality change."""
    head = f"{'label/region':<18}{'verts':>8}{'voxel mL':>10}{'mesh mL':>10}{'err %':>8}{'dV %':>8}{'AR':>12}{'H':>6}"
    lines = [f"case {result.case} ({result.schema}), {result.settings['method']} x{result.settings['iterations']}",
             head, "-" * len(head)]
    for name, it in result.items.items():
        a, b = it.metrics["after"], it.metrics["before"]
        truth = it.original.meta.get("voxel_truth_mm3", float("nan")) / 1000.0
        err = a.get("volume_error_pct")
        dv = a.get("volume_change_pct")
        ar = f"{b.get('aspect_ratio_mean', float('nan')):.3f}>{a.get('aspect_ratio_mean', float('nan')):.3f}"
        wt = "ok" if a.get("watertight") else "OPEN"
        lines.append(f"{name:<18}{it.smoothed.n_vertices:>8}{truth:>10.3f}{a.get('volume_ml', float('nan')):>10.3f}"
                     f"{_fmt(err):>8}{_fmt(dv):>8}{ar:>12}{wt:>6}")
    return "\n".join(lines)


def _fmt(x):
    return "n/a" if x is None else f"{x:+.2f}"


def _cmd_app(args) -> int:
    import subprocess
    from pathlib import Path

    app = Path(__file__).resolve().parents[1] / "app.py"
    if not app.exists():
        print(f"meshsmooth: error: the app is not installed next to the package ({app} is missing); "
              "run it from a source checkout", file=sys.stderr)
        return 2
    return subprocess.call([sys.executable, "-m", "streamlit", "run", str(app), *args.streamlit_args])


def _compile_in_background(*, quiet: bool) -> None:
    """On a fresh install, say why the first run waits, and compile the rest alongside it
    (:func:`meshsmooth.warmup.warm_up_on_first_compile`)."""
    from .warmup import warm_up_on_first_compile

    def notify(child_started):
        if quiet:
            return
        helper = "; a background process compiles the rest meanwhile" if child_started else ""
        text = ("meshsmooth: compiling the numba kernels on their first use: this run takes up to a "
                f"minute, later runs seconds{helper} (`python3 -m meshsmooth.warmup` compiles them ahead)")
        try:
            from tqdm import tqdm
        except ImportError:  # pragma: no cover
            print(text, file=sys.stderr, flush=True)
        else:  # above the progress bar, if one is drawn
            tqdm.write(text, file=sys.stderr)

    warm_up_on_first_compile(notify)


def main(argv=None) -> int:
    """Entry point of the ``meshsmooth`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    from .errors import MeshsmoothError

    if args.command != "app":
        _compile_in_background(quiet=getattr(args, "quiet", False))
    try:
        return int(args.func(args) or 0)
    except MeshsmoothError as exc:
        print(f"meshsmooth: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("meshsmooth: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
