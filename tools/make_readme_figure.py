"""Render the README's before/after figure of the built-in sample.

Left: the voxel surface that the multi-label pipeline starts from (the staircase).
Right: the same surfaces after ``meshsmooth``'s default multi-label smoothing, every
label at its voxel volume. Both halves show the same three nested surfaces (whole
tumour, tumour core, necrotic core), cut open by one plane so the nesting shows,
from the same camera, with the same lights.

Only the public API is used (``load_sample``, ``run_pipeline``), so the script
follows the package wherever its modules live. Rendering is off-screen (PyVista/VTK);
no display is needed.

Usage, from the repository root::

    python3 tools/make_readme_figure.py                # writes docs/images/before_after.png
    python3 tools/make_readme_figure.py --out fig.png --width 1600
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import meshsmooth as ms

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "docs" / "images" / "before_after.png"

# (item of run_pipeline, legend text, colour): the app's colours of the labels whose
# outer surface each item is (edema bounds the whole tumour, the enhancing rim the core).
SURFACES = (
    ("whole_tumor", "whole tumour (edema)", "#2ca02c"),
    ("tumor_core", "tumour core (enhancing rim)", "#ffb000"),
    ("necrotic", "necrotic core", "#d62728"),
)
TITLES = ("voxel surface", "meshsmooth")
# Camera direction (from the focal point toward the eye) in world mm, RAS: from the
# front, above and to the right of the cut, so the cut face and the outer surface show.
VIEW_DIRECTION = np.array([-0.55, 1.0, 0.75])


def _polydata(mesh):
    """A PyVista surface of ``mesh`` (vertices (n, 3) float, faces (m, 3) int)."""
    import pyvista as pv

    faces = np.asarray(mesh.faces, dtype=np.int64)
    cells = np.hstack([np.full((len(faces), 1), 3, dtype=np.int64), faces]).ravel()
    return pv.PolyData(np.asarray(mesh.vertices, dtype=np.float64), cells)


def _cut(poly, origin, normal):
    """Keep the part of ``poly`` on the far side of the plane (an open surface)."""
    return poly.clip(normal=normal, origin=origin, invert=False)


def render(out: Path, *, width: int = 1400, height: int = 620) -> Path:
    """Render the figure to ``out`` (PNG) and return its path."""
    import pyvista as pv

    pv.OFF_SCREEN = True
    volume = ms.load_sample()
    result = ms.run_pipeline(volume, multilabel=True)

    whole = result.items["whole_tumor"].smoothed.vertices
    centre = 0.5 * (whole.min(axis=0) + whole.max(axis=0))
    # Cut along the anterior-posterior and superior axes: the plane faces the viewer.
    normal = np.array([0.0, -1.0, -0.35])

    plotter = pv.Plotter(shape=(1, 2), off_screen=True, window_size=(width, height), border=False)
    plotter.set_background("white")
    for column, (title, attribute) in enumerate(zip(TITLES, ("original", "smoothed"))):
        plotter.subplot(0, column)
        for name, _legend, colour in SURFACES:
            mesh = getattr(result.items[name], attribute)
            part = _cut(_polydata(mesh), centre, normal)
            plotter.add_mesh(
                part,
                color=colour,
                smooth_shading=True,
                split_sharp_edges=True,
                feature_angle=40.0,
                specular=0.25,
                specular_power=20.0,
                ambient=0.12,
                diffuse=0.85,
            )
        plotter.add_text(title, position="upper_edge", font_size=16, color="black")
        if column == 0:
            # A legend of coloured words: VTK's legend box clips its text at this size.
            for row, (_, legend, colour) in enumerate(reversed(SURFACES)):
                plotter.add_text(legend, position=(16, 14 + 28 * row), font_size=12, color=colour)
        distance = 1.35 * float(np.linalg.norm(whole.max(axis=0) - whole.min(axis=0)))
        direction = VIEW_DIRECTION / np.linalg.norm(VIEW_DIRECTION)
        plotter.camera.focal_point = tuple(centre)
        plotter.camera.position = tuple(centre + distance * direction)
        plotter.camera.up = (0.0, 0.0, 1.0)
        plotter.camera.view_angle = 28.0
    plotter.link_views()

    out.parent.mkdir(parents=True, exist_ok=True)
    image = plotter.screenshot(return_img=True)
    plotter.close()
    _write_png(image, out)
    return out


def _write_png(image: np.ndarray, out: Path) -> None:
    """Write an (h, w, 3) uint8 image as a palette PNG (a fraction of the RGB file's size)."""
    from PIL import Image

    Image.fromarray(image).quantize(colors=192, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE).save(
        out, optimize=True
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out",
        type=Path,
        default=DEFAULT_OUT,
        help=f"PNG to write (default {DEFAULT_OUT})",
    )
    parser.add_argument("--width", type=int, default=1400, help="image width in pixels (default 1400)")
    parser.add_argument("--height", type=int, default=620, help="image height in pixels (default 620)")
    args = parser.parse_args(argv)
    path = render(args.out, width=args.width, height=args.height)
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
