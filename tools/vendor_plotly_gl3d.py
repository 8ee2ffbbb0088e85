"""Vendor plotly.js's gl3d partial bundle for the in-place 3D chart, at the installed plotly's plotly.js version.

The chart (``app_components/plotly_view``) serves ``frontend/plotly-gl3d.min.js``
only where it is the plotly.js version the installed ``plotly`` package ships,
else that package's full bundle (about 2.7 times larger, slower to evaluate in a
browser without a GPU). After plotly is upgraded, this script replaces the gl3d
bundle and its licence with those of npm package ``plotly.js-gl3d-dist-min`` at
the matching version, unchanged (``npm pack``; needs ``npm`` and the npm registry).

Usage::

    python3 tools/vendor_plotly_gl3d.py            # vendor the bundle of the installed plotly.js version
    python3 tools/vendor_plotly_gl3d.py --check    # exit 1 where the vendored bundle is another version
    python3 tools/vendor_plotly_gl3d.py --version 4.1.1 --out DIR   # a given version, into DIR
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app_components import plotly_view as pv  # noqa: E402

PACKAGE = "plotly.js-gl3d-dist-min"
#: Files of the npm package's tarball -> names under the chart's frontend folder.
FILES = {"package/plotly-gl3d.min.js": pv.GL3D_BUNDLE.name, "package/LICENSE": "plotly-gl3d.LICENSE"}


def _npm_error(stderr: str) -> str:
    """npm's reason in its output (the first ``npm error`` line past the error code), else the end of it."""
    for line in stderr.splitlines():
        if line.startswith("npm error") and not line.startswith("npm error code") and "log of this run" not in line:
            return line
    return stderr.strip()[-300:]


def fetch(version: str, out: Path) -> Path:
    """Write the bundle and licence of ``plotly.js-gl3d-dist-min@version`` into folder ``out``.

    Raises
    ------
    RuntimeError
        ``npm pack`` failed (no npm, no registry, or no such version), or the tarball
        lacks a file or holds another plotly.js version.
    """
    npm = shutil.which("npm")
    if npm is None:
        raise RuntimeError("npm not found: install Node.js's npm to fetch the gl3d bundle")
    with tempfile.TemporaryDirectory(prefix="plotly-gl3d-") as tmp:
        proc = subprocess.run(
            [npm, "pack", f"{PACKAGE}@{version}", "--pack-destination", tmp],
            capture_output=True,
            text=True,
        )
        tarballs = sorted(Path(tmp).glob("*.tgz"))
        if proc.returncode != 0 or not tarballs:
            raise RuntimeError(
                f"npm pack {PACKAGE}@{version} failed (exit {proc.returncode}): {_npm_error(proc.stderr)}; "
                "expected that version in the npm registry"
            )
        with tarfile.open(tarballs[0]) as tar:
            names = set(tar.getnames())
            missing = sorted(set(FILES) - names)
            if missing:
                raise RuntimeError(f"{tarballs[0].name} has no {', '.join(missing)}; expected {', '.join(FILES)}")
            staged = Path(tmp) / "staged"
            staged.mkdir()
            for member, name in FILES.items():
                with tar.extractfile(member) as src:
                    (staged / name).write_bytes(src.read())
        got = pv.bundle_version(staged / pv.GL3D_BUNDLE.name)
        if got != version:
            raise RuntimeError(f"{PACKAGE}@{version} holds plotly.js {got}, expected {version}")
        out.mkdir(parents=True, exist_ok=True)
        for name in FILES.values():
            shutil.copyfile(staged / name, out / name)
    return out / pv.GL3D_BUNDLE.name


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only say whether the vendored bundle matches")
    parser.add_argument("--version", help="plotly.js version to fetch (default: the installed plotly's)")
    parser.add_argument("--out", type=Path, default=pv.GL3D_BUNDLE.parent, help="folder to write into")
    args = parser.parse_args(argv)
    installed = pv.bundle_version(pv.installed_plotly_js())
    vendored = pv.bundle_version(pv.GL3D_BUNDLE) if pv.GL3D_BUNDLE.exists() else None
    if args.check:
        if vendored == installed:
            print(f"gl3d bundle {vendored} matches the installed plotly's plotly.js {installed}")
            return 0
        print(
            f"gl3d bundle {vendored} is not the installed plotly's plotly.js {installed}: the chart serves "
            "the full bundle; run python3 tools/vendor_plotly_gl3d.py to vendor the matching one"
        )
        return 1
    version = args.version or installed
    try:
        path = fetch(version, args.out)
    except RuntimeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {path} (plotly.js {version}, {path.stat().st_size:,} bytes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
