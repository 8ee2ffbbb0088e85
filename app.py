"""meshsmooth app: entry point and navigation (``streamlit run app.py``).

Pages are thin views in ``pages/``; shared values live in ``st.session_state``
under the keys of :mod:`app_state`; everything computed comes from
:mod:`app_services` (cached calls into the ``meshsmooth`` package).
"""

from pathlib import Path

import streamlit as st

import app_services as svc
import app_state as S

ROOT = Path(__file__).resolve().parent

st.set_page_config(page_title="meshsmooth", page_icon=":material/deployed_code:", layout="wide")
S.init_state()
# numba compiles each kernel on its first call; after an install a child process compiles
# them all at low priority while the first pages are read (meshsmooth.warmup).
svc.kernel_warm_up()
# While a rerun computes, Streamlit fades the elements it has not redrawn yet (a 1 s
# opacity animation after 0.5 s). Without a GPU every frame of that fade recomposites
# the WebGL chart: measured in headless Chromium on a slider change of a BraTS case,
# the browser then took about a core of this 2-core machine from the server that is
# smoothing. The same dimming, applied in one step after the same 0.5 s, costs one frame.
st.html(
    "<style>div[data-testid='stElementContainer'][data-stale='true'] "
    "{ transition: opacity 0s linear 0.5s !important; }</style>"
)

pages = [
    st.Page("pages/load.py", title="Load", icon=":material/upload_file:", default=True),
    st.Page("pages/smooth.py", title="Smooth", icon=":material/tune:"),
    st.Page("pages/view.py", title="View", icon=":material/view_in_ar:"),
    st.Page("pages/metrics.py", title="Metrics", icon=":material/analytics:"),
    st.Page("pages/export.py", title="Export", icon=":material/download:"),
]
if (ROOT / "pages" / "batch_report.py").exists():
    pages.append(st.Page("pages/batch_report.py", title="Batch report", icon=":material/table_view:"))

nav = st.navigation(pages)
with st.sidebar:
    st.caption("Label map to smooth, watertight surface meshes. Uploads stay in memory only.")
nav.run()
