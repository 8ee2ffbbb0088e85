"""Metrics page: before / after table per mesh, quality histograms, convergence of the smoothers."""

import streamlit as st

import app_services as svc
import app_state as S

S.init_state()
st.title("Metrics")

try:
    volume, schema_key, selection, pairs, notes, settings = svc.current_pairs(st.session_state)
    multilabel = settings[3]
    with st.status("Measuring meshes...", expanded=False) as status:
        all_metrics = {}
        for i, (name, (orig, smoothed)) in enumerate(pairs.items()):
            status.update(label=f"Measuring {name} ({i + 1}/{len(pairs)})...")
            key = svc.mesh_key(volume, schema_key, name, multilabel, selection, settings[4])
            all_metrics[name] = svc.metrics(key, settings, orig, smoothed)
        status.update(label="Metrics ready", state="complete")
except svc.MeshsmoothError as exc:
    st.error(str(exc))
    st.stop()

method, iterations, params, multilabel, _ = settings
st.caption(
    f"{volume.name} · {method}, {iterations} iterations"
    + (", " + ", ".join(f"{k}={v}" for k, v in params) if params else "")
    + ". Each cell: before → after smoothing. Volume errors are against the voxel count; "
    "distances (Hausdorff, HD95, mean deviation) between the smoothed and the unsmoothed surface, "
    "vertex to surface both ways."
)
# Metrics as rows, meshes as columns: fits the page without sideways scrolling.
key_table = svc.key_metrics_table(all_metrics)
st.dataframe(key_table, hide_index=True, width="stretch", height=38 + 35 * len(key_table["metric"]))
with st.expander("Every metric (one row per mesh and stage)"):
    st.dataframe(svc.metrics_table(all_metrics), hide_index=True, width="stretch")

st.subheader("Distributions")
if st.session_state.get(S.METRICS_MESH) not in pairs:
    st.session_state[S.METRICS_MESH] = next(iter(pairs))
name = st.selectbox("Mesh", list(pairs), key=S.METRICS_MESH, persist_state=S.PERSIST)
orig, smoothed = pairs[name]
dist = svc.distributions(
    svc.mesh_key(volume, schema_key, name, multilabel, selection, settings[4]), settings, orig, smoothed
)
ar_fig, curvature_fig = svc.distribution_figures(dist)
c1, c2 = st.columns(2)
with c1:
    st.plotly_chart(ar_fig, key="hist_ar")
with c2:
    st.plotly_chart(curvature_fig, key="hist_h")

st.subheader("Convergence: Laplacian vs Taubin")
specs = svc.method_specs()
methods = tuple(m for m in ("laplacian", "taubin") if m in specs)
if st.toggle("Compute convergence curves (default parameters)", key=S.CONVERGENCE, persist_state=S.PERSIST):
    with st.spinner("Smoothing step by step..."):
        curves = svc.convergence(
            svc.mesh_key(volume, schema_key, name, multilabel, selection, settings[4]), methods, 60, 5, orig
        )
    st.plotly_chart(svc.convergence_figure(curves), key="convergence")
    surface = "voxel-boundary (conforming) surface" if multilabel else "marching-cubes surface"
    st.caption(
        f"{name}: each method on its own from the unsmoothed {surface}, default parameters. "
        "Laplacian smoothing shrinks the surface at every step; Taubin's inflating step keeps "
        "its volume."
    )
