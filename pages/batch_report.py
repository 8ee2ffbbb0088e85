"""Batch report page: a ``meshsmooth batch`` output folder -> verdicts, mean +- std, plots.

A thin view over :mod:`app_services.reports` (the same tables and figures as the
folder's ``report.html``); it reads ``results.csv`` and does no geometry.
"""

from pathlib import Path

import streamlit as st

import app_services as svc

# Widget key of this page (kept here: no other page shares it).
FOLDER_KEY = "batch_report_folder"

st.title("Batch report")
st.caption(
    "Results of `meshsmooth batch INPUT_DIR --out OUT_DIR`: enter OUT_DIR (the folder that holds "
    f"`{svc.RESULTS_FILE}`). Criteria per label: "
    + "; ".join(f"**{c.key}**: {c.description}" for c in svc.CRITERIA)
    + "."
)
folder = st.text_input("Batch output folder", key=FOLDER_KEY, placeholder="/path/to/batch-out")
if not folder.strip():
    st.info(f"Enter the output folder of a batch run to see its `{svc.RESULTS_FILE}`.")
    st.stop()

out = Path(folder.strip()).expanduser()
csv_path = out / svc.RESULTS_FILE
if not csv_path.is_file():
    st.error(
        f"No {svc.RESULTS_FILE} in {out}: expected the --out folder of `meshsmooth batch` "
        "(it is written when the batch ends)."
    )
    st.stop()
try:
    rows = svc.batch_results(out)
except svc.MeshsmoothError as exc:
    st.error(str(exc))
    st.stop()

cases = svc.evaluate_cases(rows)
n_err = sum(1 for c in cases if c["status"] != "ok")
c1, c2, c3, c4 = st.columns(4)
c1.metric("Cases", len(cases))
c2.metric("Processed", len(cases) - n_err)
c3.metric("Failed with an error", n_err)
c4.metric("Pass every criterion", sum(1 for c in cases if c["pass"]))

st.subheader("Cases")
st.dataframe(
    [
        {
            "case": c["case"],
            "status": c["status"],
            "labels": c["labels"],
            **svc.criterion_cells(c),
            "verdict": "pass" if c["pass"] else "FAIL",
            "failed (label: criterion)": ", ".join(c["failed_labels"]),
            "error": c["error"],
        }
        for c in cases
    ],
    hide_index=True,
    width="stretch",
)

noted = svc.case_notes(rows)
if noted:
    st.subheader("Notes")
    st.caption(
        "What the runs of these cases say (where 3D Slicer would place the voxels elsewhere, dropped components...)."
    )
    st.dataframe(
        [{"case": c["case"], "notes": " / ".join(c["notes"])} for c in noted], hide_index=True, width="stretch"
    )

key = svc.summarize_key_metrics(rows)
if key:
    st.subheader("Key metrics (mean ± std)")
    st.dataframe(
        [
            {
                "metric": k["metric"] + (f" ({k['unit']})" if k["unit"] else ""),
                "label": k["label"],
                "n": k["n"],
                "mean ± std": f"{k['mean']:.4g} ± {k['std']:.3g}",
                "min": svc.format_value(k["min"], "{:.4g}"),
                "max": svc.format_value(k["max"], "{:.4g}"),
            }
            for k in key
        ],
        hide_index=True,
        width="stretch",
    )
with st.expander("Every metric, all labels (mean ± std)"):
    st.dataframe(svc.summarize_metrics(rows), hide_index=True, width="stretch")

figures = svc.build_figures(rows)
if figures:
    st.subheader("Figures")
    left, right = st.columns(2)
    dists = [f for f in figures if f[0].startswith("distribution")]
    bars = [f for f in figures if not f[0].startswith("distribution")]
    for col, group in ((left, dists), (right, bars)):
        with col:
            for name, fig in group:
                # Plotly's SI prefixes read 4e-11 % as "40p": write exponents instead.
                fig.update_yaxes(exponentformat="e")
                st.plotly_chart(fig, width="stretch", key=f"batch_fig_{name}")

report_path = out / svc.REPORT_FILE
if report_path.is_file():
    st.download_button(
        f"Download {svc.REPORT_FILE} (self-contained, opens offline)",
        report_path.read_bytes(),
        file_name=f"{out.name}_{svc.REPORT_FILE}",
        mime="text/html",
    )
