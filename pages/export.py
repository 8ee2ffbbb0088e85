"""Export page: download the smoothed meshes (OBJ / STL / PLY, RAS or LPS), one by one or as a zip."""

import streamlit as st

import app_services as svc
import app_state as S

S.init_state()
st.title("Export")

try:
    volume, schema_key, selection, pairs, notes, settings = svc.current_pairs(st.session_state)
except svc.MeshsmoothError as exc:
    st.error(str(exc))
    st.stop()

c1, c2 = st.columns(2)
c1.radio(
    "Format",
    ["stl", "obj", "ply"],
    key=S.EXPORT_FORMAT,
    persist_state=S.PERSIST,
    horizontal=True,
    format_func=str.upper,
    help="STL binary, OBJ text, PLY binary.",
)
c2.radio(
    "Coordinate frame",
    ["RAS", "LPS"],
    key=S.EXPORT_FRAME,
    persist_state=S.PERSIST,
    horizontal=True,
    help="RAS: NIfTI world mm. LPS: DICOM / 3D Slicer's default (x and y negated). Either way the file "
    "names its frame (SPACE=RAS or SPACE=LPS), so 3D Slicer opens it in place, over the image "
    "unless the Load page warns that Slicer places this file's voxels elsewhere.",
)
fmt = st.session_state[S.EXPORT_FORMAT]
frame = st.session_state[S.EXPORT_FRAME]
mime = svc.MIME_TYPES[fmt]

method, iterations, params, multilabel, min_voxels = settings
st.caption(f"Full-resolution smoothed meshes of {volume.name} ({method}, {iterations} iterations), world mm, {frame}.")
# Where 3D Slicer would place the voxels elsewhere, the meshes will not overlay its image.
for warning in volume.meta.get("warnings", ()):
    st.warning(warning)
try:
    for name, (_orig, smoothed) in pairs.items():
        fname = svc.output_filename(volume.name, name, fmt)
        cols = st.columns([2, 1, 1])
        cols[0].markdown(f"**{name}** · {smoothed.n_vertices:,} vertices, {smoothed.n_faces:,} triangles")
        cols[1].download_button(
            f"Download {fmt.upper()}",
            data=svc.mesh_bytes(smoothed, fmt, frame),
            file_name=fname,
            mime=mime,
            key=S.download_key(name),
            on_click="ignore",
            help=fname,
        )
    # Which header transform placed the voxels, as in the CLI's metrics.json.
    record = svc.export_record(volume, schema_key, settings, notes)
    if st.toggle(
        "Include metrics.json in the zip (measures every mesh)", key=S.EXPORT_METRICS, persist_state=S.PERSIST
    ):
        multilabel = settings[3]
        for name, (orig, smoothed) in pairs.items():
            key = svc.mesh_key(volume, schema_key, name, multilabel, selection, min_voxels)
            record["meshes"][name] = svc.metrics(key, settings, orig, smoothed)
    st.download_button(
        "Download all as zip",
        type="primary",
        data=svc.zip_bytes(volume.name, {n: p[1] for n, p in pairs.items()}, fmt, frame, record),
        file_name=svc.output_filename(volume.name, "meshes", "zip"),
        mime="application/zip",
        key=S.download_key("zip"),
        on_click="ignore",
    )
except svc.MeshsmoothError as exc:
    st.error(str(exc))
