"""Slider change to updated 3D chart, in a real (headless) Chromium, for the in-place chart and st.plotly_chart.

Usage::

    python3 benchmarks/bench_browser.py [--repeats 5] [--cases sample,brats_2013_pat0001_1]

For each case (the built-in sample; real BraTS cases from ../shared/data/brats2015
when present), with conforming multi-label surfaces (the app's default) and with
separate surfaces per label, and each chart (the in-place component, then plain
``st.plotly_chart`` as the reference, in the same run), the ``lam`` slider of the
Smooth page (``mu`` for the reference chart) is moved one step with the keyboard
``repeats`` times, each time to a value not used before in the run, so smoothing is
never served from the cache (it is shared by all sessions). The time is taken in
the page, from the key press to the animation frame after the chart shows the
new figure (the in-place chart's ``data-revision``; the reference chart's
``layout.meta``), taking the last redraw once the chart has been still for 2 s.
The camera is turned with the mouse first; the table says whether each chart
kept it. Medians (and min-max) are printed as a table, with
the ratio reference / in-place.

Chromium renders WebGL in software here (SwiftShader): absolute times are those of
a machine without a GPU; the ratio is what carries over.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from conftest import CHROMIUM, CHROMIUM_ARGS, free_port, stop_process, streamlit_app_command, wait_for_streamlit  # noqa: E402  (test-server helpers)

BRATS_DIR = ROOT.parent / "shared" / "data" / "brats2015"

# In-page probes: the drawn revision of each chart (null while none is drawn).
_INPLACE = """() => { const f = document.querySelector("iframe[title*='plotly_view']");
  const d = f && f.contentDocument; return d && d.body ? (d.body.dataset.revision || null) : null; }"""
_PLAIN = """() => { const el = document.querySelector("[data-testid='stPlotlyChart'] .js-plotly-plot");
  return el && el._fullLayout ? (el._fullLayout.meta || null) : null; }"""
_WAIT = """async ([probe, prev, t0]) => {
  const read = eval(probe);
  return await new Promise((resolve) => {
    const tick = () => {
      const r = read();
      if (r && r !== prev) { requestAnimationFrame(() => resolve([r, performance.now() - t0])); }
      else if (performance.now() - t0 > 120000) { resolve([null, NaN]); }
      else { requestAnimationFrame(tick); }
    };
    tick();
  });
}"""
# Records every change of the drawn revision with its time (page clock).
_WATCH = """(probe) => { if (window.__watch) return; const read = eval(probe); window.__changes = [];
  let last = read();
  const tick = () => { const r = read(); if (r !== last) { last = r;
      requestAnimationFrame(() => window.__changes.push([performance.now(), r])); }
    requestAnimationFrame(tick); };
  window.__watch = true; tick(); }"""
_CAMERA = {
    "in-place": """() => document.querySelector("iframe[title*='plotly_view']").contentDocument
        .getElementById('chart')._fullLayout.scene._scene.getCamera().eye""",
    "st.plotly_chart": """() => document.querySelector("[data-testid='stPlotlyChart'] .js-plotly-plot")
        ._fullLayout.scene._scene.getCamera().eye""",
}


def _start_app():
    port = free_port()
    proc = subprocess.Popen(
        streamlit_app_command(port),
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        wait_for_streamlit(proc, url, timeout_s=60)
    except RuntimeError:
        stop_process(proc)
        raise
    return proc, url


def _chart_box(page, renderer):
    sel = "iframe[title*='plotly_view']" if renderer == "in-place" else "[data-testid='stPlotlyChart']"
    return page.locator(sel).first.bounding_box()


def _drag(page, box):
    x, y = box["x"] + box["width"] * 0.6, box["y"] + box["height"] * 0.5
    page.mouse.move(x, y)
    page.mouse.down()
    for k in range(1, 11):
        page.mouse.move(x + 16 * k, y + 4 * k)
        time.sleep(0.02)
    page.mouse.up()
    time.sleep(0.5)


def _wait_drawn(page, probe, prev, t0=None):
    if t0 is None:
        t0 = page.evaluate("() => performance.now()")
    return page.evaluate(_WAIT, [probe, prev, t0])


def _settle(page, probe, quiet_s: float = 2.0, timeout_s: float = 180.0):
    """Wait until the chart has drawn something and not changed for ``quiet_s``; return its revision."""
    deadline = time.time() + timeout_s
    last, since = None, time.time()
    while time.time() < deadline:
        rev = page.evaluate(probe)
        if rev != last:
            last, since = rev, time.time()
        elif rev is not None and time.time() - since >= quiet_s:
            return rev
        time.sleep(0.1)
    raise RuntimeError("the chart did not settle")


def measure_case(browser, url, case, renderer, repeats, conforming=True, slider_name=None, key="ArrowLeft"):
    ctx = browser.new_context(viewport={"width": 1400, "height": 1000})
    page = ctx.new_page()
    try:
        page.goto(url + "/", timeout=60_000)
        page.wait_for_selector("text=Labels and composite regions", timeout=90_000)
        if case != "sample":
            page.set_input_files("input[type=file]", str(BRATS_DIR / case / "OTMultiClass.nii.gz"))
            page.wait_for_selector("text=· upload", timeout=60_000)
        if renderer != "in-place":
            page.get_by_role("link", name="View").click()
            page.locator("[data-testid='stSelectbox']").filter(has_text="Chart").click()
            page.get_by_role("option", name=renderer).click()
            time.sleep(1.0)
        probe = _INPLACE if renderer == "in-place" else _PLAIN
        t_click = time.perf_counter()
        page.get_by_role("link", name="Smooth").click()
        box = page.get_by_role("checkbox", name="Conforming multi-label surfaces")
        box.wait_for(timeout=60_000)
        first = None
        if box.is_checked() == conforming:
            # The first chart of a new file: extraction, smoothing, display decimation, the
            # chart's iframe with plotly.js and the first WebGL frame.
            while page.evaluate(probe) is None and time.perf_counter() - t_click < 180:
                time.sleep(0.02)
            first = time.perf_counter() - t_click
        else:
            page.locator("[data-testid='stCheckbox']").filter(has_text="Conforming").click()
            time.sleep(1.0)
        rev = _settle(page, probe)
        info = page.locator("[data-testid='stCaptionContainer']").filter(has_text="triangles shown").all_inner_texts()
        time.sleep(1.0)
        _drag(page, _chart_box(page, renderer))
        eye = page.evaluate(_CAMERA[renderer])
        times, kept = [], []
        # Each chart moves its own slider, so neither is served smoothing the other cached.
        slider = page.get_by_role("slider", name=slider_name or ("lam" if renderer == "in-place" else "mu"))
        page.evaluate(_WATCH, probe)
        redraws = []
        for _ in range(repeats):
            slider.focus()
            page.evaluate("() => { window.__changes = []; }")
            t0 = page.evaluate("() => performance.now()")
            slider.press(key)
            rev_new, _ = _wait_drawn(page, probe, rev, t0)
            if rev_new is None:
                raise RuntimeError(f"{case} / {renderer}: the chart did not update")
            rev = _settle(page, probe)
            # The time of the last redraw: the chart then shows the final figure.
            changes = page.evaluate("() => window.__changes")
            times.append((changes[-1][0] - t0) / 1000.0)
            redraws.append(len(changes))
            now = page.evaluate(_CAMERA[renderer])
            kept.append(all(abs(now[k] - eye[k]) < 1e-6 for k in "xyz"))
        extra = [f"redraws per change: {redraws}"] + (
            [f"first chart after opening Smooth: {first:.2f} s"] if first is not None else []
        )
        return times, all(kept), info + extra
    finally:
        ctx.close()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--cases", default="sample,brats_2013_pat0001_1")
    args = ap.parse_args(argv)
    from playwright.sync_api import sync_playwright

    cases = [c for c in args.cases.split(",") if c == "sample" or (BRATS_DIR / c).exists()]
    # Timings on a shared machine mean little without its load: printed at the start and the end.
    print(
        "# load average (1, 5, 15 min) at start: {:.2f} {:.2f} {:.2f} on {} cores".format(
            *os.getloadavg(), os.cpu_count() or 0
        ),
        flush=True,
    )
    proc, url = _start_app()
    rows = []
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            # Warm-up: compiles the smoothing kernels and fills the loading caches.
            measure_case(browser, url, "sample", "in-place", 1, slider_name="Iterations", key="ArrowRight")
            for case in cases:
                for conforming in (True, False):
                    res = {}
                    label = f"{case} ({'conforming' if conforming else 'separate'})"
                    for renderer in ("in-place", "st.plotly_chart"):
                        times, kept, info = measure_case(browser, url, case, renderer, args.repeats, conforming)
                        res[renderer] = (times, kept)
                        print(
                            f"# {label} {renderer}: {[f'{t:.2f}' for t in times]} s; camera kept: {kept}; "
                            f"{' '.join(info)}",
                            flush=True,
                        )
                    rows.append((label, res))
            browser.close()
    finally:
        stop_process(proc)
    print("# load average (1, 5, 15 min) at the end: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    print()
    print(f"{'case (surfaces)':38} {'chart':16} {'median s':>9} {'min-max s':>13} {'camera kept':>12} {'ratio':>7}")
    for case, res in rows:
        ref = statistics.median(res["st.plotly_chart"][0])
        for renderer, (times, kept) in res.items():
            med = statistics.median(times)
            print(
                f"{case:38} {renderer:16} {med:9.2f} {min(times):6.2f}-{max(times):5.2f} "
                f"{str(kept):>12} {ref / med:7.2f}"
            )


if __name__ == "__main__":
    main()
