"""Figure building for the browser: Plotly Mesh3d traces, lighting, colour maps, display decimation.

Everything here returns plain Plotly figures (``plotly.graph_objects.Figure``) or
NumPy arrays; nothing imports Streamlit. Geometry is computed elsewhere in
``meshsmooth``; this module only decides how it is shown.

Display decimation
------------------
A mesh with more triangles than a browser draws quickly is decimated once, for
display only, with ``fast_simplification`` (quadric edge collapse). The result is
kept as a :class:`DisplayMesh`: display faces plus, for each display vertex, the
index of the full-mesh vertex it stands for. Because every smoother keeps the
faces of a mesh, the *same* display faces and index map show any smoothed version
of that mesh (``display_positions(display, smoothed_vertices)``) without
decimating again, and per-vertex colours (curvature, displacement) are sampled
the same way. Exports and metrics always use the full mesh.

Arrays handed to Plotly are float32 / int32 NumPy arrays: Plotly >= 6 encodes
them as base64 binary, half the size of lists and 10-100x faster to serialise.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from meshsmooth.core.errors import MeshError, ParameterError
from meshsmooth.smoothing.methods import smooth_taubin

__all__ = [
    "DEFAULT_LIGHTING",
    "DEFAULT_LIGHT_POSITION",
    "LIGHTING_RANGES",
    "COLOR_MODES",
    "DisplayMesh",
    "decimate_for_display",
    "display_positions",
    "display_values",
    "label_style",
    "slice_edges",
    "vertex_displacement",
    "vertex_face_average",
    "build_mesh_trace",
    "build_mesh_figure",
    "build_histogram_figure",
    "build_convergence_figure",
    "label_slice_rgb",
]

#: Plotly Mesh3d lighting coefficients (each in [0, 1], specular in [0, 2], fresnel in [0, 5]).
#: Plotly's light is fixed in the scene, not at the camera: enough ambient light
#: that the side turned away from it still reads, a moderate specular highlight
#: that shows how smooth the surface is.
DEFAULT_LIGHTING = {
    "ambient": 0.55,
    "diffuse": 0.65,
    "specular": 0.3,
    "roughness": 0.5,
    "fresnel": 0.1,
}
#: Light position in Plotly's Mesh3d units (each coordinate in [-1e5, 1e5]). plotly.js
#: defines it loosely (plotly.js issue #2477: roughly x left-right, y bottom-top of the
#: screen); the coefficients above matter more.
DEFAULT_LIGHT_POSITION = {"x": 2.0e4, "y": 2.0e4, "z": 3.0e4}

LIGHTING_RANGES = {
    "ambient": (0.0, 1.0),
    "diffuse": (0.0, 1.0),
    "specular": (0.0, 2.0),
    "roughness": (0.0, 1.0),
    "fresnel": (0.0, 5.0),
}

#: Colour modes of :func:`build_mesh_trace`: name -> (colour bar title, Plotly colour scale).
COLOR_MODES = {
    "label": (None, None),
    "mean_curvature": ("mean curvature (1/mm)", "RdBu_r"),
    "aspect_ratio": ("aspect ratio", "Viridis"),
    "displacement": ("displacement (mm)", "Inferno"),
}

# One colour and opacity per label. Edema surrounds the core and is shown
# translucent so the necrotic and enhancing parts stay visible inside it.
_NAMED_STYLES = {
    "necrotic": ("#4a7bd0", 1.0),
    "necrosis": ("#4a7bd0", 1.0),
    "ncr": ("#4a7bd0", 1.0),
    "non_enhancing": ("#8e5fc2", 1.0),
    "edema": ("#f2c84b", 0.3),
    "ed": ("#f2c84b", 0.3),
    "enhancing": ("#e0413a", 1.0),
    "enhancing_tumor": ("#e0413a", 1.0),
    "et": ("#e0413a", 1.0),
    "whole_tumor": ("#f2a23c", 0.35),
    "tumor_core": ("#c2437d", 0.85),
}
_PALETTE = ("#4a7bd0", "#f2c84b", "#8e5fc2", "#e0413a", "#2ca58d", "#f28e2b", "#9c755f", "#76b7b2")


def label_style(name: str, index: int = 0) -> tuple[str, float]:
    """Colour (hex) and opacity in [0, 1] for a label or region name.

    Known BraTS names (``necrotic``, ``edema``, ``enhancing``, ``non_enhancing``,
    ``whole_tumor``, ``tumor_core``) get fixed colours, edema translucent; any
    other name gets palette colour ``index`` (cycled), opaque.
    """
    key = str(name).lower().strip().replace(" ", "_").replace("-", "_")
    for k in (key, key.split("(")[0].strip("_")):
        if k in _NAMED_STYLES:
            return _NAMED_STYLES[k]
    for k, style in _NAMED_STYLES.items():
        if len(k) > 3 and k in key:
            return style
    return _PALETTE[int(index) % len(_PALETTE)], 1.0


@dataclass(frozen=True)
class DisplayMesh:
    """How a full mesh is drawn in the browser.

    Attributes
    ----------
    faces : (d_f, 3) int32
        Display triangles, indexing display vertices.
    vertex_index : (d_v,) int64
        For each display vertex, the index of the full-mesh vertex it shows.
    n_full_vertices, n_full_faces : int
        Size of the full mesh.
    decimated : bool
        Whether the display mesh is smaller than the full one.
    """

    faces: np.ndarray
    vertex_index: np.ndarray
    n_full_vertices: int
    n_full_faces: int
    decimated: bool

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def n_vertices(self) -> int:
        return int(self.vertex_index.shape[0])


_SIMPLIFY_LOCK = threading.Lock()


def decimate_for_display(
    vertices: np.ndarray, faces: np.ndarray, *, max_faces: int = 60_000, guide_iterations: int = 5
) -> DisplayMesh:
    """Decimate a mesh for display only, keeping a map to the full mesh's vertices.

    The edge collapses are chosen on a copy smoothed by ``guide_iterations``
    Taubin iterations, not on the voxel staircase itself: quadric decimation of a
    staircase keeps its flat facets as long triangles, which show as dark streaks
    once smoothed positions are drawn on them. Measured on four BraTS labels
    (smoothed positions drawn), the mean angle between display-face normals and
    the full mesh's vertex normals fell from 28-32 to 23-25 degrees with 5
    iterations. The display vertices are still full-mesh vertices.

    Parameters
    ----------
    vertices : (n, 3) float
        Full-mesh vertex positions (any frame; world mm here).
    faces : (m, 3) int
        Full-mesh triangles.
    max_faces : int, default: 60000
        Most triangles to draw (>= 100). Meshes at or under it are drawn whole.
    guide_iterations : int, default: 5
        Taubin iterations of the copy the collapses are chosen on (>= 0; 0
        decimates ``vertices`` as they are).

    Returns
    -------
    DisplayMesh
        Display faces and, for each display vertex, the full-mesh vertex it is.
        Every display vertex is a full-mesh vertex (the survivor of its edge
        collapses), so any vertex array of the full mesh maps onto the display
        mesh by indexing: ``full[display.vertex_index]``.

    Raises
    ------
    ParameterError
        If ``max_faces`` is below 100.
    MeshError
        If the arrays are not an (n, 3) / (m, 3) triangle mesh.
    """
    if int(max_faces) < 100:
        raise ParameterError(f"max_faces must be >= 100 triangles, got {max_faces}")
    if int(guide_iterations) != guide_iterations or guide_iterations < 0:
        raise ParameterError(f"guide_iterations must be an integer >= 0, got {guide_iterations!r}")
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise MeshError(f"expected vertices (n, 3) and faces (m, 3), got {v.shape} and {f.shape}")
    if len(f) <= max_faces:
        used = np.unique(f)
        if len(used) == len(v):
            return DisplayMesh(f.astype(np.int32), np.arange(len(v), dtype=np.int64), len(v), len(f), False)
        remap = np.full(len(v), -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        return DisplayMesh(remap[f].astype(np.int32), used.astype(np.int64), len(v), len(f), False)

    import fast_simplification

    if guide_iterations:
        v = smooth_taubin(v, f, iterations=int(guide_iterations))
    # The C++ simplifier under fast_simplification keeps its mesh in global arrays:
    # two calls at once (two app sessions, each a thread of one server) corrupt the
    # heap and abort the process. One call at a time.
    with _SIMPLIFY_LOCK:
        dec_points, dec_faces, collapses = fast_simplification.simplify(
            v, f, target_count=int(max_faces), return_collapses=True
        )
        _, _, mapping = fast_simplification.replay_simplification(v, f, collapses)
    mapping = np.asarray(mapping, dtype=np.int64)
    # A vertex that was never collapsed into another survives as a display vertex.
    alive = np.ones(len(v), dtype=bool)
    if len(collapses):
        alive[np.asarray(collapses, dtype=np.int64)[:, 1]] = False
    alive &= mapping >= 0
    n_dec = int(dec_faces.max()) + 1 if len(dec_faces) else 0
    dec_points = np.asarray(dec_points, dtype=np.float64)

    def nearest_per_display_vertex(cand):
        # Where several full vertices map to one display vertex (a speck the simplifier
        # deleted whole keeps a survivor that maps onto a neighbour's index: on noisy maps
        # that drew 20-50 mm triangles across the holes), the one nearest the
        # simplifier's own point for it stands for it.
        k = mapping[cand]
        gap = np.linalg.norm(v[cand] - dec_points[np.minimum(k, len(dec_points) - 1)], axis=1)
        order = np.lexsort((gap, k))
        k, cand = k[order], cand[order]
        first = np.r_[True, k[1:] != k[:-1]]
        return k[first], cand[first]

    vertex_index = np.full(n_dec, -1, dtype=np.int64)
    survivors = np.flatnonzero(alive)
    survivors = survivors[mapping[survivors] < n_dec]
    k, s = nearest_per_display_vertex(survivors)
    vertex_index[k] = s
    missing = np.flatnonzero(vertex_index < 0)
    if len(missing):
        # Fallback: the full vertex mapped to the display vertex nearest its point stands for it.
        k, s = nearest_per_display_vertex(np.flatnonzero(np.isin(mapping, missing)))
        vertex_index[k] = s
    return DisplayMesh(np.asarray(dec_faces, dtype=np.int32), vertex_index, len(v), len(f), True)


def display_positions(display: DisplayMesh, vertices: np.ndarray) -> np.ndarray:
    """Positions of the display vertices, ``(d_v, 3) float32``, from full-mesh ``vertices (n, 3)``."""
    v = np.asarray(vertices)
    if v.shape[0] != display.n_full_vertices:
        raise MeshError(
            f"vertices has {v.shape[0]} rows but the display mesh was built for {display.n_full_vertices} vertices"
        )
    return np.ascontiguousarray(v[display.vertex_index], dtype=np.float32)


def display_values(display: DisplayMesh, values: np.ndarray) -> np.ndarray:
    """Per-display-vertex values, ``(d_v,) float32``, from per-full-vertex ``values (n,)``."""
    return display_positions(display, np.asarray(values).reshape(-1, 1)).reshape(-1)


def vertex_displacement(original: np.ndarray, smoothed: np.ndarray) -> np.ndarray:
    """Distance in mm each vertex moved, ``(n,) float``, from two ``(n, 3)`` arrays in mm."""
    a = np.asarray(original, dtype=np.float64)
    b = np.asarray(smoothed, dtype=np.float64)
    if a.shape != b.shape:
        raise MeshError(f"vertex arrays differ in shape: {a.shape} vs {b.shape}")
    return np.linalg.norm(b - a, axis=1)


def vertex_face_average(face_values: np.ndarray, faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """Mean of per-face values over the faces around each vertex, ``(n,) float``.

    Used to show a per-triangle quantity (aspect ratio) on a decimated display
    mesh: the per-vertex mean over the *full* mesh's triangles is sampled at the
    display vertices. Vertices on no face get NaN.
    """
    fv = np.asarray(face_values, dtype=np.float64).reshape(-1)
    f = np.asarray(faces, dtype=np.int64)
    if fv.shape[0] != f.shape[0]:
        raise MeshError(f"{fv.shape[0]} face values for {f.shape[0]} faces")
    total = np.bincount(f.reshape(-1), weights=np.repeat(fv, 3), minlength=n_vertices)
    count = np.bincount(f.reshape(-1), minlength=n_vertices)
    with np.errstate(invalid="ignore", divide="ignore"):
        return total / count


def _validated_lighting(lighting: dict | None) -> dict:
    out = dict(DEFAULT_LIGHTING)
    for key, value in (lighting or {}).items():
        if key not in LIGHTING_RANGES:
            raise ParameterError(f"unknown lighting coefficient {key!r}; expected one of {sorted(LIGHTING_RANGES)}")
        lo, hi = LIGHTING_RANGES[key]
        if not lo <= float(value) <= hi:
            raise ParameterError(f"lighting {key} must lie in [{lo}, {hi}], got {value}")
        out[key] = float(value)
    return out


def build_mesh_trace(
    positions: np.ndarray,
    faces: np.ndarray,
    *,
    name: str = "mesh",
    color: str = "#cccccc",
    opacity: float = 1.0,
    intensity: np.ndarray | None = None,
    colorscale: str | None = None,
    cmin: float | None = None,
    cmax: float | None = None,
    colorbar_title: str | None = None,
    showscale: bool = False,
    lighting: dict | None = None,
    light_position: dict | None = None,
    scene: str = "scene",
):
    """One lit ``go.Mesh3d`` trace.

    Parameters
    ----------
    positions : (d_v, 3) float
        Vertex positions in world mm (RAS); sent as float32.
    faces : (d_f, 3) int
        Triangles; sent as int32.
    intensity : (d_v,) float, optional
        Per-vertex scalar; when given the mesh is coloured by ``colorscale``
        between ``cmin`` and ``cmax`` instead of the flat ``color``.
    lighting : dict, optional
        Overrides of :data:`DEFAULT_LIGHTING` (ambient, diffuse, specular, roughness, fresnel).
    light_position : dict, optional
        ``{"x", "y", "z"}`` in Plotly's light units (each in [-1e5, 1e5]).
    scene : str
        Plotly scene id (``"scene"``, ``"scene2"``) for side-by-side views.
    """
    import plotly.graph_objects as go

    p = np.ascontiguousarray(positions, dtype=np.float32)
    f = np.ascontiguousarray(faces, dtype=np.int32)
    if not 0.0 <= float(opacity) <= 1.0:
        raise ParameterError(f"opacity must lie in [0, 1], got {opacity}")
    lp = dict(DEFAULT_LIGHT_POSITION)
    for key, value in (light_position or {}).items():
        if key not in lp or not -1e5 <= float(value) <= 1e5:
            raise ParameterError(f"light position {key}={value}: expected x, y or z in [-1e5, 1e5]")
        lp[key] = float(value)
    kwargs = dict(
        x=p[:, 0],
        y=p[:, 1],
        z=p[:, 2],
        i=f[:, 0],
        j=f[:, 1],
        k=f[:, 2],
        name=str(name),
        showlegend=True,
        opacity=float(opacity),
        flatshading=False,
        lighting=_validated_lighting(lighting),
        lightposition=lp,
        scene=scene,
        hoverinfo="name",
    )
    if intensity is not None:
        values = np.ascontiguousarray(intensity, dtype=np.float32).reshape(-1)
        if values.shape[0] != p.shape[0]:
            raise MeshError(f"intensity has {values.shape[0]} values for {p.shape[0]} vertices")
        kwargs.update(
            intensity=values,
            intensitymode="vertex",
            colorscale=colorscale or "Viridis",
            showscale=bool(showscale),
        )
        if cmin is not None and cmax is not None:
            kwargs.update(cmin=float(cmin), cmax=float(cmax))
        if colorbar_title:
            kwargs["colorbar"] = dict(title=dict(text=colorbar_title), len=0.75, thickness=14)
    else:
        kwargs["color"] = color
    return go.Mesh3d(**kwargs)


def _scene_layout() -> dict:
    axis = dict(
        showbackground=True, backgroundcolor="#f4f5f7", gridcolor="#d9dce1", zerolinecolor="#c0c4cc", showspikes=False
    )
    return dict(
        aspectmode="data",
        xaxis=dict(title=dict(text="x (R, mm)"), **axis),
        yaxis=dict(title=dict(text="y (A, mm)"), **axis),
        zaxis=dict(title=dict(text="z (S, mm)"), **axis),
    )


def build_mesh_figure(
    panels: list[list],
    *,
    titles: list[str] | None = None,
    height: int = 560,
    uirevision: str = "meshsmooth",
    camera: dict | None = None,
    meta: str | None = None,
):
    """A figure of one or more 3D scenes side by side.

    Parameters
    ----------
    panels : list of list of trace
        Traces of each scene, left to right (at most 3). Each trace's ``scene``
        is set to the panel's scene id.
    titles : list of str, optional
        One title per panel.
    uirevision : str
        Kept constant while the user explores: Plotly then keeps the camera the
        user set across data updates (``Plotly.react``).
    camera : dict, optional
        Initial camera of every scene (``eye``, ``up``, ``center``).
    meta : str, optional
        Stored as ``layout.meta``; the browser tests read it to know which
        parameters a drawn chart shows.
    """
    import plotly.graph_objects as go

    n = len(panels)
    if not 1 <= n <= 3:
        raise ParameterError(f"expected 1 to 3 panels, got {n}")
    data = []
    gap = 0.02
    width = (1.0 - gap * (n - 1)) / n
    layout = dict(
        height=int(height),
        margin=dict(l=0, r=0, t=30 if titles else 4, b=0),
        paper_bgcolor="white",
        uirevision=uirevision,
        legend=dict(orientation="h", yanchor="bottom", y=0.0, xanchor="left", x=0.0, bgcolor="rgba(255,255,255,0.7)"),
        annotations=[],
    )
    default_camera = camera or dict(
        eye=dict(x=1.6, y=1.6, z=0.9), up=dict(x=0, y=0, z=1), center=dict(x=0, y=0, z=-0.12)
    )
    for idx, traces in enumerate(panels):
        sid = "scene" if idx == 0 else f"scene{idx + 1}"
        x0 = idx * (width + gap)
        scene = _scene_layout()
        scene.update(domain=dict(x=[x0, x0 + width], y=[0.0, 1.0]), camera=default_camera, uirevision=uirevision)
        layout[sid] = scene
        for tr in traces:
            tr.scene = sid
            if idx > 0:
                tr.showlegend = False
            data.append(tr)
        if titles and idx < len(titles):
            layout["annotations"].append(
                dict(
                    text=f"<b>{titles[idx]}</b>",
                    x=x0 + width / 2,
                    y=1.0,
                    xref="paper",
                    yref="paper",
                    xanchor="center",
                    yanchor="bottom",
                    showarrow=False,
                    font=dict(size=14),
                )
            )
    if meta is not None:
        layout["meta"] = str(meta)
    # One construction: updating the layout of a figure that already holds the traces
    # costs Plotly several times more (about 20 ms here).
    fig = go.Figure(data=data, layout=layout)
    return fig


def build_histogram_figure(
    series: dict, *, title: str, x_title: str, bins: int = 60, range_: tuple | None = None, height: int = 300
):
    """Overlaid histograms (probability density) of several value arrays, e.g. before / after.

    Parameters
    ----------
    series : dict of str -> (k,) float
        Name and values of each histogram; NaNs are dropped.
    range_ : (float, float), optional
        Common x range; default the 0.5 and 99.5 percentiles of all values, so a
        few degenerate triangles do not squash the plot.
    """
    import plotly.graph_objects as go

    clean = {k: np.asarray(v, dtype=np.float64).reshape(-1) for k, v in series.items()}
    clean = {k: v[np.isfinite(v)] for k, v in clean.items()}
    allv = np.concatenate([v for v in clean.values() if v.size] or [np.zeros(1)])
    lo, hi = range_ if range_ is not None else (float(np.percentile(allv, 0.5)), float(np.percentile(allv, 99.5)))
    if hi <= lo:
        hi = lo + 1.0
    edges = np.linspace(lo, hi, int(bins) + 1)
    fig = go.Figure()
    for idx, (name, v) in enumerate(clean.items()):
        counts, _ = np.histogram(np.clip(v, lo, hi), bins=edges, density=True)
        fig.add_trace(
            go.Bar(
                x=((edges[:-1] + edges[1:]) / 2).astype(np.float32),
                y=counts.astype(np.float32),
                width=float(edges[1] - edges[0]),
                name=name,
                opacity=0.6,
                marker_color=_PALETTE[idx % len(_PALETTE)],
            )
        )
    fig.update_layout(
        barmode="overlay",
        title=dict(text=title),
        height=int(height),
        margin=dict(l=50, r=10, t=40, b=40),
        xaxis_title=x_title,
        yaxis_title="density",
        legend=dict(orientation="h", y=1.02, x=1, xanchor="right", yanchor="bottom"),
    )
    return fig


def build_convergence_figure(curves: dict, *, height: int = 340):
    """Volume change and mean aspect ratio against iterations, one line per method.

    Parameters
    ----------
    curves : dict of str -> dict
        Method name -> ``{"iterations": (k,) int, "volume_change_pct": (k,) float,
        "aspect_ratio": (k,) float}``.
    """
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    fig = make_subplots(
        rows=1, cols=2, subplot_titles=("Volume change (%)", "Mean aspect ratio"), horizontal_spacing=0.12
    )
    for idx, (name, c) in enumerate(curves.items()):
        color = _PALETTE[idx % len(_PALETTE)]
        it = np.asarray(c["iterations"], dtype=np.int32)
        fig.add_trace(
            go.Scatter(
                x=it,
                y=np.asarray(c["volume_change_pct"], dtype=np.float32),
                name=name,
                mode="lines+markers",
                line=dict(color=color),
            ),
            row=1,
            col=1,
        )
        fig.add_trace(
            go.Scatter(
                x=it,
                y=np.asarray(c["aspect_ratio"], dtype=np.float32),
                name=name,
                mode="lines+markers",
                line=dict(color=color),
                showlegend=False,
            ),
            row=1,
            col=2,
        )
    fig.update_xaxes(title_text="iterations")
    fig.update_layout(height=int(height), margin=dict(l=50, r=10, t=40, b=40), legend=dict(orientation="h", y=-0.25))
    return fig


_OPPOSITE = {"L": "R", "R": "L", "A": "P", "P": "A", "S": "I", "I": "S"}
_RANK = {"R": 0, "L": 0, "A": 1, "P": 1, "S": 2, "I": 2}


def _check_axcodes(axcodes, axis):
    codes = [str(c).upper() for c in axcodes]
    if len(codes) != 3 or any(c not in _OPPOSITE for c in codes):
        raise ParameterError(f"axcodes must be three of R/L/A/P/S/I, got {tuple(axcodes)!r}")
    if axis not in (0, 1, 2):
        raise ParameterError(f"axis must be 0, 1 or 2, got {axis}")
    return codes


def _radiological_layout(codes, axis):
    """``(flip horizontal, flip vertical, edges)`` that show a slice as radiologists do:
    right-left horizontal with the patient's right on the left (axial, coronal), else
    anterior on the left (sagittal); superior, else anterior, on top (``edges``: as
    :func:`slice_edges` returns them)."""
    a, b = (k for k in range(3) if k != axis)
    hor, ver = (b, a) if _RANK[codes[b]] < _RANK[codes[a]] else (a, b)
    ch, cv = codes[hor], codes[ver]
    left = "R" if ch in "RL" else "A"
    top = "S" if cv in "SI" else "A"
    # Index increasing along `hor` runs towards ch: left to right unless ch is the left edge.
    # Index increasing along `ver` runs bottom to top unless cv is the bottom edge.
    edges = {
        "left": left,
        "right": _OPPOSITE[left],
        "bottom": _OPPOSITE[top],
        "top": top,
        "horizontal": hor,
        "vertical": ver,
    }
    return ch == left, cv != top, edges


def slice_edges(axcodes, axis: int) -> dict:
    """The patient directions at the edges of :func:`label_slice_rgb`'s image when it is
    given ``axcodes`` (the radiological layout).

    Parameters
    ----------
    axcodes : sequence of 3 str
        Direction each voxel axis increases towards, e.g. ``("L", "P", "S")``
        (:attr:`meshsmooth.core.volume.LabelVolume.axcodes`).
    axis : {0, 1, 2}
        Voxel axis normal to the slice.

    Returns
    -------
    dict
        ``left``, ``right``, ``bottom``, ``top``: one of "R", "L", "A", "P", "S", "I".
        An axial slice: R left, A top; coronal: R left, S top; sagittal: A left, S top.
        ``horizontal``, ``vertical``: the voxel axes (0, 1, 2) shown across and up.
    """
    return _radiological_layout(_check_axcodes(axcodes, axis), axis)[2]


def label_slice_rgb(
    labels: np.ndarray, *, axis: int = 2, index: int | None = None, colors: dict | None = None, axcodes=None
) -> np.ndarray:
    """A colour image of one slice of a label map, ``(h, w, 3) uint8``.

    Parameters
    ----------
    labels : (i, j, k) int
        Label map (voxel axes).
    axis : {0, 1, 2}
        Voxel axis normal to the slice (2: a k-slice, axial for BraTS).
    index : int, optional
        Slice index; default the slice with the most labelled voxels.
    colors : dict of int -> hex str, optional
        Colour per label value; default the palette in label order.
    axcodes : sequence of 3 str, optional
        Patient direction of each voxel axis (``LabelVolume.axcodes``). Given, the
        slice is laid out as radiologists view it (:func:`slice_edges`: an axial
        slice with the patient's right on the left and anterior on top); else the
        first remaining voxel axis runs left to right and the second bottom to top.

    Returns
    -------
    (h, w, 3) uint8
        The slice; background dark grey.
    """
    lab = np.asarray(labels)
    if lab.ndim != 3:
        raise ParameterError(f"labels must be 3D, got shape {lab.shape}")
    if axis not in (0, 1, 2):
        raise ParameterError(f"axis must be 0, 1 or 2, got {axis}")
    if index is None:
        other = tuple(a for a in range(3) if a != axis)
        index = int(np.argmax(np.count_nonzero(lab, axis=other))) if lab.any() else lab.shape[axis] // 2
    if not 0 <= index < lab.shape[axis]:
        raise ParameterError(f"slice index must lie in [0, {lab.shape[axis] - 1}], got {index}")
    sl = np.take(lab, index, axis=axis)
    values = [int(x) for x in np.unique(sl) if x != 0] if colors is None else list(colors)
    img = np.full(sl.shape + (3,), 40, dtype=np.uint8)
    for n, value in enumerate(values):
        hexcol = (colors or {}).get(value, _PALETTE[n % len(_PALETTE)])
        rgb = [int(hexcol[i : i + 2], 16) for i in (1, 3, 5)]
        img[sl == value] = rgb
    if axcodes is None:
        # Array axis 0 -> horizontal, axis 1 -> vertical with the origin at the bottom.
        return np.ascontiguousarray(np.transpose(img, (1, 0, 2))[::-1])
    flip_h, flip_v, edges = _radiological_layout(_check_axcodes(axcodes, axis), axis)
    first = min(k for k in range(3) if k != axis)  # the slice array's axis 0
    # (horizontal, vertical, 3)
    rows_cols = img if edges["horizontal"] == first else np.transpose(img, (1, 0, 2))
    if flip_h:
        rows_cols = rows_cols[::-1]
    out = np.transpose(rows_cols, (1, 0, 2))  # image rows = vertical axis, row 0 at the top
    if not flip_v:
        out = out[::-1]  # index increasing upwards
    return np.ascontiguousarray(out)
