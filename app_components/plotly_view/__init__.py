"""A Plotly chart for Streamlit that updates in place and keeps the user's camera.

``st.plotly_chart`` rebuilds the chart on every data change and resets the
camera (Streamlit issue #8882). This components-v1 element loads plotly.js once
into its iframe and calls ``Plotly.react`` with each new figure; the figure's
``layout.uirevision`` stays the same while the user explores, so Plotly keeps
the camera, and the cameras of side-by-side scenes are linked.

plotly.js: the chart needs only Plotly's 3D traces, so it loads plotly.js's own
gl3d partial bundle (``frontend/plotly-gl3d.min.js``, npm package
``plotly.js-gl3d-dist-min``, MIT, see ``plotly-gl3d.LICENSE``), 1.8 MB
against the full bundle's 4.8 MB: headless Chromium without a GPU evaluates it
in about 0.55 s instead of 1.2 s, on every page that mounts the chart. It is used
only when it is the same plotly.js version as the one the installed ``plotly``
package ships (``plotly/package_data/plotly.min.js``), which plotly.py writes
its figures for; otherwise that full bundle is used, so the chart always runs
the plotly.js its figures were written for. ``python3 tools/vendor_plotly_gl3d.py``
replaces the gl3d bundle with the one of the installed plotly's plotly.js version
(from the npm registry; ``--check`` says whether they match). Nothing is fetched
from the network at run time. Streamlit serves a component's files only from inside its folder
(symlinks are resolved and refused), so the page and plotly.js are copied once
into a per-version folder under the system temporary directory. No user data
is written there.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from pathlib import Path

__all__ = ["plotly_view", "served_dir", "GL3D_BUNDLE", "bundle_version", "installed_plotly_js", "plotly_js"]

_FRONTEND = Path(__file__).resolve().parent / "frontend"
_served: Path | None = None

#: The vendored gl3d partial bundle of plotly.js (``tools/vendor_plotly_gl3d.py`` writes it).
GL3D_BUNDLE = _FRONTEND / "plotly-gl3d.min.js"


def bundle_version(path: Path) -> str | None:
    """The ``X.Y.Z`` of the ``plotly.js ... vX.Y.Z`` line in a plotly.js bundle's licence header, or None."""
    import re

    with open(path, "rb") as fh:
        head = fh.read(400).decode("latin-1")
    match = re.search(r"plotly\.js (?:\([^)]*\) )?v(\d+\.\d+\.\d+)", head)
    return match.group(1) if match else None


def installed_plotly_js() -> Path:
    """The full plotly.js bundle the installed ``plotly`` package ships (the version its figures are written for).

    Raises
    ------
    FileNotFoundError
        The plotly package has no ``package_data/plotly.min.js`` (a broken install).
    """
    import plotly

    full = Path(plotly.__file__).resolve().parent / "package_data" / "plotly.min.js"
    if not full.exists():
        raise FileNotFoundError(f"plotly.js not found at {full}; expected it in the plotly package: reinstall plotly")
    return full


def plotly_js() -> Path:
    """The plotly.js file to serve: :data:`GL3D_BUNDLE` where it is the installed plotly's plotly.js
    version, else that plotly's full bundle (:func:`installed_plotly_js`)."""
    full = installed_plotly_js()
    if GL3D_BUNDLE.exists() and bundle_version(GL3D_BUNDLE) == bundle_version(full):
        return GL3D_BUNDLE
    return full


def served_dir() -> Path:
    """Folder Streamlit serves the component from (index.html + plotly.min.js)."""
    global _served
    if _served is not None and (_served / "index.html").exists():
        return _served
    import plotly

    index = (_FRONTEND / "index.html").read_bytes()
    js = plotly_js()
    tag = hashlib.sha256(index + plotly.__version__.encode() + js.name.encode()).hexdigest()[:12]
    target = Path(tempfile.gettempdir()) / f"meshsmooth-plotly-view-{tag}"
    if not (target / "index.html").exists():
        staging = Path(tempfile.mkdtemp(prefix="meshsmooth-plotly-view-"))
        shutil.copyfile(js, staging / "plotly.min.js")
        (staging / "index.html").write_bytes(index)
        try:
            os.replace(staging, target)
        except OSError:
            # Another process made it first; use theirs.
            shutil.rmtree(staging, ignore_errors=True)
    _served = target
    return target


def _split_faces(spec: dict, known: set) -> tuple:
    """Replace each Mesh3d trace's faces by a key; return ``(spec, faces to send)``.

    Smoothing moves vertices and keeps faces, so a parameter change needs only
    new positions: the browser keeps the faces it has by key (in its parent
    window, so they survive page switches) and reports the keys it holds as
    this element's value; faces are sent again only when it lacks them.
    """
    send = {}
    for trace in spec.get("data", []):
        if trace.get("type") != "mesh3d" or not all(isinstance(trace.get(c), dict) for c in "ijk"):
            continue
        # Plotly >= 6 has already encoded the int32 arrays: {"dtype": "i4", "bdata": base64}.
        ijk = {c: trace.pop(c) for c in "ijk"}
        if any(a.get("dtype") != "i4" for a in ijk.values()):
            trace.update(ijk)
            continue
        digest = hashlib.sha1()
        for c in "ijk":
            digest.update(ijk[c]["bdata"].encode())
        fkey = digest.hexdigest()[:20]
        trace["meta"] = {"faces_ref": fkey}
        if fkey not in known:
            send[fkey] = ijk
    return spec, send


def plotly_view(figure, *, key: str, revision: str, height: int = 560, link_cameras: bool = True):
    """Show ``figure`` in the in-place chart.

    Parameters
    ----------
    figure : plotly.graph_objects.Figure
        Arrays inside should be float32 / int32 NumPy arrays (sent as base64 binary).
    key : str
        Streamlit element key; keep it the same across reruns so the iframe
        (and its WebGL context and camera) is reused.
    revision : str
        Identifies the figure's content; the browser skips drawing a revision it
        has already drawn, and the browser tests wait for it.
    height : int
        Chart height in CSS pixels.
    link_cameras : bool
        Copy camera changes in one scene to the other scenes.
    """
    import streamlit as st
    import streamlit.components.v1 as components
    from plotly.io.json import to_json_plotly

    state = st.session_state.get(key) or {}
    known = set(state.get("faces", [])) if isinstance(state, dict) else set()
    spec, faces = _split_faces(figure.to_plotly_json(), known)
    # Declared on each call: registration is per runtime (AppTest makes a new one).
    component = components.declare_component("plotly_view", path=str(served_dir()))
    return component(
        figure=to_json_plotly(spec),
        faces=to_json_plotly(faces),
        revision=str(revision),
        height=int(height),
        link_cameras=bool(link_cameras),
        key=key,
        default=None,
    )
