"""Every ``st.session_state`` key of the app, its default, and the upload handler.

Pages read and write shared values only through the names defined here, so a
value set on one page survives switching to another. Every keyed widget is
created with ``persist_state=PERSIST`` ("session"), so its value is kept while
its page is not shown.

Uploads are held in memory only (``st.session_state``), never written to disk
or logged.
"""

from __future__ import annotations

import hashlib

import streamlit as st

# --- Source of the label map -------------------------------------------------
SOURCE = "source"  # "sample" or "upload"
UPLOAD_NAME = "upload_name"  # original file name (sanitised before use)
UPLOAD_BYTES = "upload_bytes"  # file content, in memory only
UPLOAD_DIGEST = "upload_digest"  # SHA-256 of UPLOAD_BYTES: the cache key
UPLOAD_ERROR = "upload_error"  # message of the last failed load, or None
UPLOADER = "w_uploader"  # the st.file_uploader widget

# --- Load page ---------------------------------------------------------------
SCHEMA_OVERRIDE = "w_schema"  # "auto" or a key of meshsmooth.core.labels.SCHEMAS
AFFINE = "w_affine"  # which header transform places the voxels (nifti_transforms)
USE_THRESHOLD = "w_use_threshold"  # read the upload as a probability map / soft mask
THRESHOLD = "w_threshold"  # voxels >= this become label 1 (with USE_THRESHOLD)
SLICE_AXIS = "w_slice_axis"  # voxel axis normal to the preview slice

# --- Smooth page -------------------------------------------------------------
SELECTION = "w_selection"  # list of label / region names
METHOD = "w_method"  # key of SMOOTHING_METHODS
ITERATIONS = "w_iterations"  # int
MULTILABEL = "w_multilabel"  # conforming multi-label surfaces (default: on for multi-label maps)
MIN_COMPONENT_VOXELS = "w_min_component_voxels"  # conforming surfaces: drop components under this (0: keep)
REGION_AWARE = "w_region_aware"  # conforming surfaces: keep the schema's composite regions smooth
FAIR_PASSES = "w_fair_passes"  # conforming surfaces: curvature-fairing passes (0: off)
HOLD_VOXELS = "w_hold_voxels"  # conforming surfaces: hold each vertex within this many voxels (0: off)
PARAM_PREFIX = "w_param:"  # w_param:<method>:<name> -> float

# --- View page ---------------------------------------------------------------
COLOR_MODE = "w_color_mode"  # key of meshsmooth.viz.COLOR_MODES
SHOW_BEFORE = "w_show_before"  # before/after side by side
LIGHT_PREFIX = "w_light:"  # w_light:<coefficient> -> float
LIGHT_POS_PREFIX = "w_lightpos:"  # w_lightpos:<x|y|z> -> float
MAX_DISPLAY_FACES = "w_max_faces"  # display decimation budget, triangles per mesh
RENDERER = "w_renderer"  # "in-place" or "st.plotly_chart" (reference)

# --- Metrics page ------------------------------------------------------------
METRICS_MESH = "w_metrics_mesh"  # mesh whose distributions are plotted
CONVERGENCE = "w_convergence"  # compute the convergence curves

# --- Export page -------------------------------------------------------------
EXPORT_FORMAT = "w_export_format"  # "stl", "obj" or "ply"
EXPORT_FRAME = "w_export_frame"  # "RAS" or "LPS"
EXPORT_METRICS = "w_export_metrics"  # put metrics.json in the zip
DOWNLOAD_PREFIX = "dl_"  # dl_<mesh name>, dl_zip: download buttons

#: Widget values live for the whole session (kept across page switches).
PERSIST = "session"

SAMPLE = "sample"
UPLOAD = "upload"
RENDERERS = ("in-place", "st.plotly_chart")

DEFAULTS = {
    SOURCE: SAMPLE,
    UPLOAD_NAME: None,
    UPLOAD_BYTES: None,
    UPLOAD_DIGEST: None,
    UPLOAD_ERROR: None,
    SCHEMA_OVERRIDE: "auto",
    AFFINE: "auto",
    USE_THRESHOLD: False,
    THRESHOLD: 0.5,
    SLICE_AXIS: 2,
    METHOD: "taubin",
    ITERATIONS: 15,
    MIN_COMPONENT_VOXELS: 0,
    REGION_AWARE: True,
    FAIR_PASSES: 3,
    HOLD_VOXELS: 0.5,
    COLOR_MODE: "label",
    SHOW_BEFORE: True,
    MAX_DISPLAY_FACES: 20_000,
    RENDERER: RENDERERS[0],
    CONVERGENCE: False,
    EXPORT_FORMAT: "stl",
    EXPORT_FRAME: "RAS",
    EXPORT_METRICS: True,
}


def init_state() -> None:
    """Set every key that is missing to its default (safe to call on every run)."""
    for key, value in DEFAULTS.items():
        if key not in st.session_state:
            st.session_state[key] = value


def param_key(method: str, name: str) -> str:
    """State key of smoothing parameter ``name`` of ``method``."""
    return f"{PARAM_PREFIX}{method}:{name}"


def light_key(name: str) -> str:
    """State key of lighting coefficient ``name`` (ambient, diffuse...)."""
    return f"{LIGHT_PREFIX}{name}"


def light_pos_key(axis: str) -> str:
    """State key of the light position coordinate ``axis`` (x, y or z)."""
    return f"{LIGHT_POS_PREFIX}{axis}"


def download_key(name: str) -> str:
    """Element key of the download button of mesh ``name`` (``"zip"`` for the archive)."""
    return f"{DOWNLOAD_PREFIX}{name}"


def ensure_default(key: str, value) -> None:
    """Give ``key`` a value if it has none (for widgets created from specs at run time)."""
    if key not in st.session_state:
        st.session_state[key] = value


def set_upload(name: str, data: bytes) -> str:
    """Make uploaded bytes the current source; return their SHA-256 digest.

    Only the bytes, their name and digest are stored (in memory). Whether they
    are a readable label map is decided when the Load page reads them, so a test
    can inject bytes here without a browser.
    """
    data = bytes(data)
    digest = hashlib.sha256(data).hexdigest()
    st.session_state[UPLOAD_NAME] = str(name)
    st.session_state[UPLOAD_BYTES] = data
    st.session_state[UPLOAD_DIGEST] = digest
    st.session_state[UPLOAD_ERROR] = None
    st.session_state[SOURCE] = UPLOAD
    # A transform chosen for the previous file may not exist in this one, and a label
    # map read with the previous file's threshold would become one label.
    st.session_state[AFFINE] = "auto"
    st.session_state[USE_THRESHOLD] = False
    return digest


def use_sample() -> None:
    """Make the built-in sample the current source and forget any upload."""
    st.session_state[SOURCE] = SAMPLE
    st.session_state[UPLOAD_NAME] = None
    st.session_state[UPLOAD_BYTES] = None
    st.session_state[UPLOAD_DIGEST] = None
    st.session_state[UPLOAD_ERROR] = None
    st.session_state[AFFINE] = "auto"
    st.session_state[USE_THRESHOLD] = False
