"""Options and input handling shared by the ``run``, ``compare`` and ``batch`` commands."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import meshsmooth as ms
from meshsmooth.core.errors import ParameterError
from meshsmooth.core.labels import SCHEMAS
from meshsmooth.io.nifti_transforms import AFFINE_CHOICES

__all__ = [
    "METHOD_CHOICES",
    "add_input_options",
    "add_pipeline_options",
    "pipeline_kwargs",
    "load_input",
    "check_output_folder",
    "print_warnings",
]


# Listed here (not imported) so that --help needs no numpy/scipy import; a test
# checks this list equals meshsmooth.SMOOTHING_METHODS.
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


def add_input_options(p: argparse.ArgumentParser) -> None:
    """``--threshold`` and ``--affine``: how the input label map is read (every command)."""
    p.add_argument(
        "--threshold",
        type=float,
        default=None,
        help="read a probability map / soft mask: voxels >= THRESHOLD become label 1",
    )
    p.add_argument(
        "--affine",
        choices=AFFINE_CHOICES,
        default="auto",
        help="which header transform places the voxels: auto (nibabel's: the sform, else the "
        "qform), sform, qform, or itk (as 3D Slicer does); default auto",
    )


def add_pipeline_options(p: argparse.ArgumentParser) -> None:
    """Options shared by ``run``, ``compare`` and ``batch``."""
    p.add_argument(
        "--labels",
        nargs="+",
        default=None,
        metavar="LABEL",
        help="label values, label names (edema) or regions (whole_tumor, tumor_core, "
        "enhancing_tumor); default: every label present and every region",
    )
    p.add_argument(
        "--schema",
        choices=tuple(SCHEMAS),
        default=None,
        help="label convention; default: detected (a 4 present means pre-2023 BraTS, or BraTS 2024 "
        "post-treatment in a file named BraTS-GLI-00001-000...)",
    )
    p.add_argument("--method", choices=METHOD_CHOICES, default="taubin", help="smoothing method (default: taubin)")
    p.add_argument(
        "--iterations", type=int, default=15, help="smoothing iterations (Taubin: one = shrink + inflate); default 15"
    )
    p.add_argument("--lam", type=float, default=None, help="shrink factor lambda > 0 (default 0.5)")
    p.add_argument("--mu", type=float, default=None, help="inflate factor mu < -lambda (Taubin; default -0.53)")
    p.add_argument(
        "--param",
        type=_parse_param,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="any other method parameter, e.g. --param w_cross=0.3 --param pass_band=0.1",
    )
    p.add_argument(
        "--multilabel",
        action="store_true",
        help="one conforming multi-label surface: shared interfaces, per-label voxel volume kept",
    )
    p.add_argument(
        "--min-component-voxels",
        type=int,
        default=0,
        help="with --multilabel: drop components smaller than this many voxels (default 0: keep all)",
    )
    p.add_argument(
        "--coarsen",
        type=int,
        nargs="+",
        default=[1],
        metavar="F",
        help="coarsen by an integer factor (one, or one per axis) with majority pooling",
    )
    add_input_options(p)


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


def load_input(path, *, threshold=None, affine="auto"):
    """The label volume of ``path`` (or the built-in sample when ``None``)."""
    if path is None:
        if threshold is not None:
            raise SystemExit("--threshold needs an INPUT file (the sample is an integer label map)")
        return ms.load_sample(affine=affine)
    return ms.load_labels(path, threshold=threshold, affine=affine)


def check_output_folder(out) -> None:
    """Refuse, before any work, an output path that exists and is not a folder."""
    p = Path(out)
    if p.exists() and not p.is_dir():
        raise ParameterError(f"--out {out} exists and is not a folder; expected a folder (it is created if absent)")


def print_warnings(volume) -> list:
    """Print the loader's warnings (where 3D Slicer places the voxels elsewhere...) on stderr,
    before the work and even with ``--quiet``; returns them."""
    warnings = list(volume.meta.get("warnings", ()))
    for w in warnings:
        print(f"meshsmooth: warning: {w}", file=sys.stderr)
    return warnings
