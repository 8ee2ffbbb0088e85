"""The ``meshsmooth`` command line.

``meshsmooth run [INPUT]``  mesh, smooth, measure and export one label map
                            (the built-in sample when INPUT is omitted);
``meshsmooth compare INPUT`` every smoothing method on every chosen label, as a table;
``meshsmooth batch DIR``    the same pipeline over a cohort, locally or on Dask;
``meshsmooth app``          start the Streamlit app.

The library is reached through its lazily loaded public API, so ``--help`` answers at once.
Errors of the package (:class:`~meshsmooth.core.errors.MeshsmoothError`) print one
line naming the problem and exit with status 2; nothing is half-written.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from meshsmooth.cli.batch import add_batch_parser
from meshsmooth.cli.compare import add_compare_parser
from meshsmooth.cli.run import add_run_parser
from meshsmooth.core.errors import MeshsmoothError
from meshsmooth.warmup import warm_up_on_first_compile

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="meshsmooth",
        description="Smooth, volume-faithful, watertight surface meshes from NIfTI label maps.",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    add_run_parser(sub)
    add_compare_parser(sub)
    add_batch_parser(sub)

    app = sub.add_parser(
        "app",
        help="start the Streamlit app (on 127.0.0.1)",
        description="Start the Streamlit app. Every argument after `app` is an option of `streamlit run`, "
        "e.g. `meshsmooth app --server.port 8502`.",
    )
    app.add_argument("streamlit_args", nargs="*", metavar="STREAMLIT_OPTION", help="passed on to `streamlit run`")
    app.set_defaults(func=_cmd_app)
    return parser


def _cmd_app(args) -> int:
    import subprocess

    app = Path(__file__).resolve().parents[2] / "app.py"
    if not app.exists():
        print(
            f"meshsmooth: error: the app is not installed next to the package ({app} is missing); "
            "run it from a source checkout",
            file=sys.stderr,
        )
        return 2
    # Streamlit reads its own options before the script's path; what follows the path goes to the script.
    return subprocess.call([sys.executable, "-m", "streamlit", "run", *args.streamlit_args, str(app)])


def _compile_in_background(*, quiet: bool) -> None:
    """On a fresh install, say why the first run waits, and compile the rest alongside it
    (:func:`meshsmooth.warmup.warm_up_on_first_compile`)."""

    def notify(child_started):
        if quiet:
            return
        helper = "; a background process compiles the rest meanwhile" if child_started else ""
        text = (
            "meshsmooth: compiling the numba kernels on their first use: this run takes up to a "
            f"minute, later runs seconds{helper} (`python3 -m meshsmooth.warmup` compiles them ahead)"
        )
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
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["app"] and not {"-h", "--help"} & set(argv[1:2]):
        # Streamlit's options (`--server.port 8502`) look like ours to argparse: pass them on as they are.
        rest = argv[1:]
        return _cmd_app(argparse.Namespace(streamlit_args=rest[1:] if rest[:1] == ["--"] else rest))
    args = parser.parse_args(argv)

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
