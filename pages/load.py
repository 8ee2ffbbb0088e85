"""Load page: choose the built-in sample or upload a NIfTI label map; see what it holds."""

import streamlit as st

import app_services as svc
import app_state as S

S.init_state()


def _on_upload():
    f = st.session_state.get(S.UPLOADER)
    if f is None:
        return
    S.set_upload(f.name, f.getvalue())


st.title("Load a label map")
left, right = st.columns([3, 2])
with left:
    st.file_uploader(
        "Upload a NIfTI label map (.nii or .nii.gz)",
        type=["nii", "gz"],
        key=S.UPLOADER,
        on_change=_on_upload,
        help="BraTS segmentations (labels 1, 2, 3/4) or any integer label map. "
        "The file stays in this session's memory; nothing is written to disk.",
    )
with right:
    st.write("")
    st.button(
        "Use the built-in sample",
        on_click=S.use_sample,
        disabled=st.session_state[S.SOURCE] == S.SAMPLE,
        help="A deterministic BraTS-like phantom, 240 x 240 x 155 voxels, BraTS 2023 labels.",
    )


def _threshold_options():
    """Reading an upload as a probability map / soft mask (``load_labels``'s threshold)."""
    left, right = st.columns(2, vertical_alignment="center")
    left.checkbox(
        "Read as a probability map",
        key=S.USE_THRESHOLD,
        persist_state=S.PERSIST,
        help="For a probability map or soft mask: voxels at or above the threshold become label 1, "
        "the rest background.",
    )
    if st.session_state[S.USE_THRESHOLD]:
        right.number_input(
            "Threshold",
            step=0.05,
            format="%.3g",
            key=S.THRESHOLD,
            persist_state=S.PERSIST,
            help="Voxels >= this value become label 1 (0.5 for probabilities in [0, 1]).",
        )


def _affine_menu(choices, format_func=str):
    """Which header transform places the voxels (``load_labels``'s affine)."""
    st.selectbox(
        "Voxel placement (affine)",
        list(choices),
        key=S.AFFINE,
        persist_state=S.PERSIST,
        format_func=format_func,
        help="Which of the file's voxel-to-world transforms places the voxels, and so the meshes. "
        "Choose the one 3D Slicer uses to overlay the meshes on the image there.",
    )


volume, error = svc.load_current(st.session_state)
uploaded = st.session_state[S.SOURCE] == S.UPLOAD
if error:
    st.session_state[S.UPLOAD_ERROR] = error
    # The raw upload name could hold paths or markdown: show only its sanitised form.
    which = svc.upload_display_name(st.session_state.get(S.UPLOAD_NAME))
    st.error(f"Could not load {which}: {error}")
    if uploaded and ("not an integer label map" in error or st.session_state[S.USE_THRESHOLD]):
        _threshold_options()
    if uploaded and ("affine=" in error or st.session_state[S.AFFINE] != "auto"):
        # The message names the transforms this file offers.
        _affine_menu(svc.AFFINE_CHOICES)
    st.stop()

source = "upload" if uploaded else "built-in sample"
st.subheader(f"{volume.name}  ·  {source}")
if uploaded and st.session_state[S.USE_THRESHOLD]:
    _threshold_options()

shape = volume.shape
spacing = volume.spacing
c1, c2, c3, c4 = st.columns(4)
c1.metric("Dimensions (voxels)", " x ".join(str(s) for s in shape))
c2.metric("Voxel spacing (mm)", " x ".join(f"{s:.3g}" for s in spacing))
c3.metric("Orientation", "".join(volume.axcodes))
c4.metric("Voxel volume (mm³)", f"{volume.voxel_volume:.3g}")

# Where tools place this file's voxels differently (sform against qform, no transform...).
for warning in volume.meta.get("warnings", ()):
    st.warning(warning)
if (placement := svc.placement_caption(volume)) is not None:
    st.caption(placement)
if volume.meta.get("warnings") or st.session_state[S.AFFINE] != "auto":
    _affine_menu(volume.meta.get("affine_choices", ["auto"]), lambda c: svc.affine_label(volume, c))

st.selectbox(
    "Label schema",
    svc.schema_choices(),
    key=S.SCHEMA_OVERRIDE,
    persist_state=S.PERSIST,
    format_func=svc.schema_choice_label,
    help="How label values are named, and which composite regions exist.",
)
detection = svc.detect(volume, st.session_state[S.SCHEMA_OVERRIDE])
st.caption(f"Schema: **{detection.schema.title}** ({detection.reason}).")

digest = svc.volume_digest(volume)
rows = svc.label_rows(digest, detection.schema.key, volume)
table = svc.label_table_columns(rows)
tcol, icol = st.columns([3, 2])
with tcol:
    st.markdown("**Labels and composite regions**")
    st.dataframe(table, hide_index=True, width="stretch")
with icol:
    st.radio(
        "Slice normal to voxel axis",
        [0, 1, 2],
        key=S.SLICE_AXIS,
        persist_state=S.PERSIST,
        horizontal=True,
        format_func=lambda a: "ijk"[a],
    )
    axis = int(st.session_state[S.SLICE_AXIS])
    img = svc.slice_image(digest, axis, detection.schema.key, volume)
    edge = svc.slice_edges(volume, axis)
    st.image(
        img,
        caption=f"Slice with most labelled voxels, normal to voxel axis {'ijk'[axis]} "
        f"(horizontal: {'ijk'[edge['horizontal']]}, vertical: {'ijk'[edge['vertical']]}). "
        "Patient directions: "
        f"{edge['left']} left, {edge['right']} right, {edge['bottom']} bottom, {edge['top']} top",
        width="stretch",
        clamp=True,
    )
