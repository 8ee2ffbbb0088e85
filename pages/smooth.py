"""Smooth page: labels, algorithm and its parameters, with a live 3D preview."""

import streamlit as st

import app_services as svc
import app_state as S

S.init_state()
st.title("Smooth")

volume, error = svc.load_current(st.session_state)
if error:
    st.error(f"No label map loaded: {error}")
    st.stop()
detection = svc.detect(volume, st.session_state[S.SCHEMA_OVERRIDE])
schema_key = detection.schema.key
digest = svc.volume_digest(volume)
options = svc.selection_options(digest, schema_key, volume)

# A selection made for another file or schema is replaced by the default.
chosen = [n for n in (st.session_state.get(S.SELECTION) or []) if n in options]
if not chosen:
    chosen = svc.default_selection(options, volume)
st.session_state[S.SELECTION] = chosen

specs = svc.method_specs()
if st.session_state[S.METHOD] not in specs:
    st.session_state[S.METHOD] = "taubin" if "taubin" in specs else next(iter(specs))

controls, preview = st.columns([1, 2.4], gap="medium")
with controls:
    # wrap=True: inside columns Streamlit keeps the chips on one scrolling row, cutting names off.
    st.multiselect(
        "Labels and regions",
        list(options),
        key=S.SELECTION,
        persist_state=S.PERSIST,
        wrap=True,
        format_func=lambda n: f"{n} ({', '.join(str(v) for v in options[n])})",
        help="Each is meshed and smoothed on its own; regions are unions of labels.",
    )
    ml_ok = svc.multilabel_available()
    # Conforming surfaces are the default for multi-label input.
    svc.ensure_multilabel_default(st.session_state, volume)
    st.checkbox(
        "Conforming multi-label surfaces",
        key=S.MULTILABEL,
        persist_state=S.PERSIST,
        disabled=not ml_ok,
        help="One surface for all selected labels: shared interfaces move together, no gaps or overlaps between labels."
        if ml_ok
        else "Conforming multi-label surfaces are not available.",
    )
    if st.session_state[S.MULTILABEL] and ml_ok:
        st.number_input(
            "Drop components under (voxels)",
            min_value=0,
            step=1,
            key=S.MIN_COMPONENT_VOXELS,
            persist_state=S.PERSIST,
            help="Conforming surfaces: remove connected components of a label smaller than this "
            "many voxels before meshing (specks, for printing). 0 keeps every component; "
            "the notes say what was dropped.",
        )
        if svc.schema_has_regions(schema_key):
            st.checkbox(
                "Keep composite regions smooth",
                key=S.REGION_AWARE,
                persist_state=S.PERSIST,
                help="Where labels meet inside a region (the tumour core first, then the whole tumour "
                "and the enhancing tumour), smooth the region's surface across them; the labels "
                "inside it take the creases. Off: every junction curve is treated alike.",
            )
        st.number_input(
            "Curvature fairing passes",
            min_value=0,
            max_value=20,
            step=1,
            key=S.FAIR_PASSES,
            persist_state=S.PERSIST,
            help="After the Taubin steps, even out the curvature at the scale of single vertices "
            "(each pass moves a vertex at most 0.03 voxel along its normal). 0 turns it off.",
        )
        st.number_input(
            "Hold vertices within (voxels)",
            min_value=0.0,
            max_value=10.0,
            step=0.1,
            format="%.2f",
            key=S.HOLD_VOXELS,
            persist_state=S.PERSIST,
            help="During the Taubin steps every vertex stays within this many voxels of its voxel "
            "corner, along each voxel axis: 0.5 keeps small labels on their voxels. For large, "
            "gently curved surfaces smoothed for about 40 iterations, 0 (off) removes more of "
            "the voxel terraces.",
        )
    st.selectbox(
        "Algorithm",
        list(specs),
        key=S.METHOD,
        persist_state=S.PERSIST,
        help=svc.method_help(st.session_state[S.METHOD]),
    )
    method = st.session_state[S.METHOD]
    st.caption(svc.method_help(method))
    st.slider(
        "Iterations",
        0,
        200,
        key=S.ITERATIONS,
        persist_state=S.PERSIST,
        step=1,
        help="For Taubin one iteration is a shrink step (lam) and an inflate step (mu). Large, gently "
        "curved surfaces (a whole brain, an organ) keep faint voxel terraces at 15; about 40 "
        "removes most of them (with conforming surfaces, also set 'Hold vertices within' to 0).",
    )
    params = {}
    for spec in specs[method]:
        key = S.param_key(method, spec.name)
        S.ensure_default(key, spec.default)
        hint = f"{spec.help}; {spec.range_text()}"
        if spec.kind == "choice":
            st.selectbox(spec.name, list(spec.choices), key=key, persist_state=S.PERSIST, help=hint)
        elif spec.kind == "bool":
            st.checkbox(spec.name, key=key, persist_state=S.PERSIST, help=hint)
        elif spec.low is not None and spec.high is not None:
            lo, hi = float(spec.low), float(spec.high)
            if spec.kind == "int":
                st.slider(spec.name, int(lo), int(hi), key=key, persist_state=S.PERSIST, step=1, help=hint)
            else:
                st.slider(spec.name, lo, hi, key=key, persist_state=S.PERSIST, step=0.01, help=hint)
        else:
            st.number_input(
                f"{spec.name} (empty: automatic)",
                key=key,
                persist_state=S.PERSIST,
                help=hint,
                min_value=None if spec.low is None else float(spec.low),
                format="%.4g",
            )
        if st.session_state[key] is not None:
            params[spec.name] = st.session_state[key]

selection = tuple(st.session_state[S.SELECTION])
multilabel = svc.use_multilabel(st.session_state[S.MULTILABEL], method, selection, options)
if st.session_state[S.MULTILABEL] and not multilabel:
    with controls:
        st.caption(
            f"Separate surfaces: conforming multi-label surfaces need two or more labels and "
            f"one of {list(svc.multilabel_methods())}."
        )
if not selection:
    with preview:
        st.info("Choose at least one label or region.")
    st.stop()

if svc.kernels_warming():
    with preview:
        st.caption(
            "Compiling meshsmooth's fast kernels in the background (once after installing): "
            "this first run can take up to half a minute; later ones take about a second."
        )
try:
    # The spinner covers the surface extraction (once per file and selection); a parameter
    # change only smooths again, under the dimmed preview: an animated spinner there would
    # cost a browser without a GPU as much CPU as the smoothing it waits for.
    min_voxels = svc.min_component_voxels(st.session_state, multilabel)
    params.update(svc.multilabel_params(st.session_state, multilabel))
    with st.spinner("Meshing..."):
        svc.prepare_surfaces(volume, schema_key, selection, multilabel=multilabel, min_component_voxels=min_voxels)
    pairs, notes = svc.smoothed_pairs(
        volume,
        schema_key,
        selection,
        method,
        int(st.session_state[S.ITERATIONS]),
        params,
        multilabel=multilabel,
        min_component_voxels=min_voxels,
    )
except svc.MeshsmoothError as exc:
    with preview:
        st.error(str(exc))
    st.stop()

settings = (method, int(st.session_state[S.ITERATIONS]), tuple(sorted(params.items())), multilabel, min_voxels)
with preview:
    summary = svc.quick_summary(pairs)
    st.dataframe(summary, hide_index=True, width="stretch")
    for note in notes:
        st.caption(note)
    fig, revision, dnotes = svc.view_figure(
        volume,
        schema_key,
        pairs,
        selection=selection,
        multilabel=multilabel,
        max_faces=int(st.session_state[S.MAX_DISPLAY_FACES]),
        settings=settings,
        height=520,
        min_component_voxels=min_voxels,
    )
    svc.show_figure(fig, revision, key="smooth_view", renderer=st.session_state[S.RENDERER], height=520)
    if dnotes:
        st.caption("Shown decimated for display only (exports and metrics use the full mesh): " + "; ".join(dnotes))
