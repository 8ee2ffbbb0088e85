"""Metrics page: before / after table per mesh, quality histograms, convergence of the smoothers."""

import numpy as np
import streamlit as st

import app_services as svc
import app_state as S
from meshsmooth import viz
from meshsmooth.errors import MeshsmoothError

S.init_state()
st.title("Metrics")

try:
    volume, schema_key, selection, pairs, notes, settings = svc.current_pairs(st.session_state)
    multilabel = settings[3]
    with st.status("Measuring meshes...", expanded=False) as status:
        all_metrics = {}
        for i, (name, (orig, smoothed)) in enumerate(pairs.items()):
            status.update(label=f"Measuring {name} ({i + 1}/{len(pairs)})...")
            key = svc.mesh_key(volume, schema_key, name, multilabel, selection)
            all_metrics[name] = svc.metrics(key, settings, orig, smoothed)
        status.update(label="Metrics ready", state="complete")
except MeshsmoothError as exc:
    st.error(str(exc))
    st.stop()

method, iterations, params, multilabel = settings
st.caption(f"{volume.name} · {method}, {iterations} iterations"
           + (", " + ", ".join(f"{k}={v}" for k, v in params) if params else "")
           + ". Volumes in mm³, areas in mm², distances in mm; errors against the voxel count.")
st.dataframe(svc.metrics_table(all_metrics), hide_index=True, width="stretch")

st.subheader("Distributions")
if st.session_state.get(S.METRICS_MESH) not in pairs:
    st.session_state[S.METRICS_MESH] = next(iter(pairs))
name = st.selectbox("Mesh", list(pairs), key=S.METRICS_MESH, persist_state=S.PERSIST)
orig, smoothed = pairs[name]
dist = svc.distributions(svc.mesh_key(volume, schema_key, name, multilabel, selection), settings, orig, smoothed)
c1, c2 = st.columns(2)
with c1:
    st.plotly_chart(viz.build_histogram_figure(
        {"before": dist["before"]["aspect_ratio"], "after": dist["after"]["aspect_ratio"]},
        title="Triangle aspect ratio (1 = equilateral)", x_title="aspect ratio",
        range_=(1.0, float(np.nanpercentile(np.concatenate([dist["before"]["aspect_ratio"],
                                                            dist["after"]["aspect_ratio"]]), 99.5)))),
        key="hist_ar")
with c2:
    st.plotly_chart(viz.build_histogram_figure(
        {"before": dist["before"]["mean_curvature"], "after": dist["after"]["mean_curvature"]},
        title="Mean curvature", x_title="mean curvature (1/mm)"), key="hist_h")

st.subheader("Convergence: Laplacian vs Taubin")
specs = svc.method_specs()
methods = tuple(m for m in ("laplacian", "taubin") if m in specs)
if st.toggle("Compute convergence curves (default parameters)", key=S.CONVERGENCE, persist_state=S.PERSIST):
    with st.spinner("Smoothing step by step..."):
        curves = svc.convergence(svc.mesh_key(volume, schema_key, name, multilabel, selection), methods,
                                 60, 5, orig)
    st.plotly_chart(viz.build_convergence_figure(curves), key="convergence")
    st.caption("Laplacian smoothing shrinks the surface at every step; Taubin's inflating step keeps its volume.")
