"""The 3D figure of the current meshes and how a page draws it; the Metrics page's figures.

Meshes are decimated once for display (:func:`app_services.cache.display_mesh`);
the in-place chart (:mod:`app_components.plotly_view`) keeps the user's camera
while parameters change.
"""

from __future__ import annotations

import hashlib

import numpy as np
import streamlit as st

from app_components.plotly_view import plotly_view
from app_services import cache
from app_services.inputs import volume_digest
from app_services.smoothing import mesh_key
from meshsmooth import viz
from meshsmooth.core import SCHEMAS
from meshsmooth.viz import COLOR_MODES, DEFAULT_LIGHT_POSITION, DEFAULT_LIGHTING, LIGHTING_RANGES

__all__ = [
    "COLOR_MODES",
    "DEFAULT_LIGHTING",
    "DEFAULT_LIGHT_POSITION",
    "LIGHTING_RANGES",
    "view_figure",
    "show_figure",
    "distribution_figures",
    "convergence_figure",
]


def view_figure(
    volume,
    schema_key: str,
    pairs: dict,
    *,
    selection: tuple,
    multilabel: bool,
    color_mode: str = "label",
    show_before: bool = False,
    lighting: dict | None = None,
    light_position: dict | None = None,
    max_faces: int = 60_000,
    settings: tuple = (),
    height: int = 560,
    min_component_voxels: int = 0,
) -> tuple:
    """The 3D figure of the current meshes: ``(figure, revision, notes)``.

    Each mesh is decimated once for display (cached per mesh); smoothed positions
    and colours are sampled at the same display vertices. ``notes`` says which
    meshes are shown decimated. ``revision`` identifies the figure's content.
    """
    sch = SCHEMAS[schema_key]
    title, scale = viz.COLOR_MODES[color_mode]
    after_traces, before_traces, notes = [], [], []
    values = {}
    if color_mode != "label":
        for name, (orig, smoothed) in pairs.items():
            key = mesh_key(volume, schema_key, name, multilabel, selection, min_component_voxels)
            values[name] = cache.vertex_scalars(key, color_mode, settings, orig, smoothed)
            if show_before:
                values[name + "\0before"] = cache.vertex_scalars(key, color_mode, ("before",), orig, orig)
        allv = np.concatenate([v[np.isfinite(v)] for v in values.values()] or [np.zeros(1)])
        if color_mode == "mean_curvature":
            m = float(np.percentile(np.abs(allv), 98)) or 1.0
            cmin, cmax = -m, m
        else:
            cmin, cmax = float(np.percentile(allv, 1)), float(np.percentile(allv, 99))
            if cmax <= cmin:
                cmax = cmin + 1e-6
    for idx, (name, (orig, smoothed)) in enumerate(pairs.items()):
        key = mesh_key(volume, schema_key, name, multilabel, selection, min_component_voxels)
        disp = cache.display_mesh(key, int(max_faces), orig)
        if disp.decimated:
            notes.append(f"{name}: {disp.n_faces:,} of {disp.n_full_faces:,} triangles shown")
        color, opacity = viz.label_style(name, idx)
        color = sch.colors.get(name, color)
        for which, mesh, bucket in (("after", smoothed, after_traces), ("before", orig, before_traces)):
            if which == "before" and not show_before:
                continue
            common = dict(name=name, opacity=opacity, lighting=lighting, light_position=light_position)
            pos = viz.display_positions(disp, mesh.vertices)
            if color_mode == "label":
                tr = viz.build_mesh_trace(pos, disp.faces, color=color, **common)
            else:
                vals = values[name if which == "after" else name + "\0before"]
                tr = viz.build_mesh_trace(
                    pos,
                    disp.faces,
                    intensity=viz.display_values(disp, vals),
                    colorscale=scale,
                    cmin=cmin,
                    cmax=cmax,
                    colorbar_title=title,
                    showscale=(idx == 0 and which == "after"),
                    **common,
                )
            bucket.append(tr)
    revision = hashlib.sha1(
        repr(
            (
                volume_digest(volume),
                schema_key,
                tuple(selection),
                multilabel,
                color_mode,
                show_before,
                sorted((lighting or {}).items()),
                sorted((light_position or {}).items()),
                int(max_faces),
                settings,
            )
        ).encode()
    ).hexdigest()[:16]
    panels = [before_traces, after_traces] if show_before else [after_traces]
    before_title = "Before (voxel-boundary surface)" if multilabel else "Before (marching cubes)"
    titles = [before_title, "After smoothing"] if show_before else None
    # uirevision: constant for one case and selection, so the camera survives parameter changes.
    uirev = hashlib.sha1(repr((volume_digest(volume), tuple(selection), show_before)).encode()).hexdigest()[:12]
    fig = viz.build_mesh_figure(panels, titles=titles, height=height, uirevision=uirev, meta=revision)
    return fig, revision, notes


def show_figure(fig, revision: str, *, key: str, renderer: str = "in-place", height: int = 560) -> None:
    """Draw ``fig``: in the in-place chart (keeps the camera) or, as a reference, ``st.plotly_chart``."""
    if renderer == "st.plotly_chart":
        st.plotly_chart(fig, key=key + "_plain", config={"displaylogo": False})
        return
    plotly_view(fig, key=key, revision=revision, height=height, link_cameras=True)


def distribution_figures(dist: dict) -> tuple:
    """``(aspect ratio figure, mean curvature figure)``: histograms before and after smoothing of
    :func:`app_services.cache.distributions`'s values (aspect ratio 1 = equilateral; curvature 1/mm)."""
    ratios = (dist["before"]["aspect_ratio"], dist["after"]["aspect_ratio"])
    ar_fig = viz.build_histogram_figure(
        {"before": ratios[0], "after": ratios[1]},
        title="Triangle aspect ratio (1 = equilateral)",
        x_title="aspect ratio",
        range_=(1.0, float(np.nanpercentile(np.concatenate(ratios), 99.5))),
    )
    # Log density: a voxel-boundary surface has one aspect ratio (a single spike) that would flatten
    # the smoothed distribution on a linear axis.
    ar_fig.update_yaxes(type="log", title_text="density (log)")
    curvature_fig = viz.build_histogram_figure(
        {"before": dist["before"]["mean_curvature"], "after": dist["after"]["mean_curvature"]},
        title="Mean curvature",
        x_title="mean curvature (1/mm)",
    )
    return ar_fig, curvature_fig


def convergence_figure(curves: dict):
    """Volume change and mean aspect ratio against iterations (:func:`app_services.cache.convergence`'s curves)."""
    return viz.build_convergence_figure(curves)
