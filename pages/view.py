"""View page: lit 3D surfaces before / after, coloured by label, curvature, quality or displacement."""

import streamlit as st

import app_services as svc
import app_state as S

S.init_state()
st.title("View")

try:
    volume, schema_key, selection, pairs, notes, settings = svc.current_pairs(st.session_state)
except svc.MeshsmoothError as exc:
    st.error(str(exc))
    st.stop()
multilabel = settings[3]

mode_names = {
    "label": "label",
    "mean_curvature": "mean curvature",
    "aspect_ratio": "aspect ratio",
    "displacement": "displacement from the unsmoothed surface",
}
top = st.columns([2, 1, 1])
top[0].radio(
    "Colour by",
    list(svc.COLOR_MODES),
    key=S.COLOR_MODE,
    persist_state=S.PERSIST,
    horizontal=True,
    format_func=lambda m: mode_names.get(m, m),
)
top[1].toggle(
    "Before / after side by side",
    key=S.SHOW_BEFORE,
    persist_state=S.PERSIST,
    help="Both views share one camera: rotate either.",
)
top[2].selectbox(
    "Chart",
    S.RENDERERS,
    key=S.RENDERER,
    persist_state=S.PERSIST,
    help="in-place keeps your camera and updates fast; st.plotly_chart is the plain "
    "Streamlit chart, kept as a reference.",
)

with st.expander("Lighting and display"):
    cols = st.columns(5)
    lighting = {}
    for col, (name, value) in zip(cols, svc.DEFAULT_LIGHTING.items()):
        key = S.light_key(name)
        S.ensure_default(key, float(value))
        lo, hi = svc.LIGHTING_RANGES[name]
        col.slider(name, float(lo), float(hi), key=key, persist_state=S.PERSIST, step=0.05)
        lighting[name] = float(st.session_state[key])
    pcols = st.columns(4)
    light_position = {}
    for col, (axis, value) in zip(pcols, svc.DEFAULT_LIGHT_POSITION.items()):
        key = S.light_pos_key(axis)
        S.ensure_default(key, float(value))
        col.slider(
            f"light {axis}",
            -1e5,
            1e5,
            key=key,
            persist_state=S.PERSIST,
            step=1000.0,
            help="Plotly's light position; plotly.js defines it loosely (its issue #2477), so its effect is small.",
        )
        light_position[axis] = float(st.session_state[key])
    pcols[3].number_input(
        "Most triangles drawn per mesh",
        2_000,
        500_000,
        key=S.MAX_DISPLAY_FACES,
        persist_state=S.PERSIST,
        step=10_000,
        help="Larger meshes are decimated for display only.",
    )

mode = st.session_state[S.COLOR_MODE]
try:
    fig, revision, dnotes = svc.view_figure(
        volume,
        schema_key,
        pairs,
        selection=selection,
        multilabel=multilabel,
        color_mode=mode,
        show_before=bool(st.session_state[S.SHOW_BEFORE]),
        lighting=lighting,
        light_position=light_position,
        max_faces=int(st.session_state[S.MAX_DISPLAY_FACES]),
        settings=settings,
        height=600,
        min_component_voxels=settings[4],
    )
except svc.MeshsmoothError as exc:
    st.error(str(exc))
    st.stop()
svc.show_figure(fig, revision, key="view_view", renderer=st.session_state[S.RENDERER], height=600)
method, iterations, params, _, _ = settings
st.caption(
    f"{volume.name} · {method}, {iterations} iterations"
    + (", " + ", ".join(f"{k}={v}" for k, v in params) if params else "")
    + " · world mm, RAS (+x right, +y anterior, +z superior)"
)
if dnotes:
    st.caption("Shown decimated for display only (exports and metrics use the full mesh): " + "; ".join(dnotes))
for note in notes:
    st.caption(note)
