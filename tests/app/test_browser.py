"""End-to-end test of the app in a real Chromium (Playwright): upload, smooth, view, download.

Starts ``streamlit run app.py`` on a free port, uploads the real BraTS case
pat0001, checks that the 3D chart is drawn (coloured pixels on the WebGL
canvas), that a parameter change redraws it *keeping the camera the user set*,
that a garbage upload shows an error, and that the downloaded STL is a closed
mesh whose volume matches the label's voxel count. Screenshots go to
``test-output/``.
"""

from __future__ import annotations

import io
import os
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import (
    BRATS_VOXELS,
    CHROMIUM,
    CHROMIUM_ARGS,
    ROOT,
    brats_path,
    free_port,
    stop_process,
    streamlit_app_command,
    wait_for_streamlit,
)

pytestmark = [pytest.mark.browser, pytest.mark.slow]

VIEW_IFRAME = "iframe[title*='plotly_view']"


@pytest.fixture(scope="module")
def app_url(tmp_path_factory):
    if not Path(CHROMIUM).exists():
        pytest.skip(f"Chromium not found at {CHROMIUM}")
    pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    port = free_port()
    log = tmp_path_factory.mktemp("streamlit") / "streamlit.log"
    cmd = streamlit_app_command(port)
    with open(log, "w") as fh:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=fh, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        wait_for_streamlit(proc, url, timeout_s=60, log=log)
        yield url
    finally:
        stop_process(proc, timeout_s=10)


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


def _open(browser, url, tmp_path):
    ctx = browser.new_context(viewport={"width": 1400, "height": 1000}, accept_downloads=True)
    page = ctx.new_page()
    page.goto(url + "/", timeout=60_000)
    page.wait_for_selector("text=Labels and composite regions", timeout=90_000)
    return ctx, page


def _wait_load_page(page) -> None:
    """Wait until the load page shows its label table and slice (for the screenshot)."""
    page.wait_for_selector("text=Slice normal to voxel axis", timeout=90_000)
    page.locator("[data-testid='stDataFrame']").first.wait_for(timeout=60_000)
    page.locator("[data-testid='stImage'] img").first.wait_for(timeout=60_000)
    time.sleep(0.5)  # the data grid draws its canvas after it appears


def _coloured_pixels(png: bytes) -> int:
    """Pixels that are clearly coloured (the meshes; the scene background and grid are grey)."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    sat = img.max(axis=2) - img.min(axis=2)
    return int(np.count_nonzero(sat > 60))


def _wait_revision(page, previous: str | None, timeout_s: float = 120.0) -> str:
    """Wait until the in-place chart has drawn a revision other than ``previous``; return it."""
    body = page.frame_locator(VIEW_IFRAME).locator("body")
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        try:
            rev = body.get_attribute("data-revision", timeout=2000)
        except Exception:
            rev = None
        if rev and rev != previous:
            return rev
        time.sleep(0.05)
    raise AssertionError(f"the chart did not redraw within {timeout_s} s (still {previous!r})")


def _drag(page, frame, dx: float, dy: float) -> None:
    box = frame.bounding_box()
    x, y = box["x"] + box["width"] * 0.6, box["y"] + box["height"] * 0.5
    page.mouse.move(x, y)
    page.mouse.down()
    for k in range(1, 11):
        page.mouse.move(x + dx * k / 10, y + dy * k / 10)
        time.sleep(0.02)
    page.mouse.up()
    time.sleep(0.3)


def _camera_eye(page) -> dict:
    return (
        page.frame_locator(VIEW_IFRAME).locator("#chart").evaluate("el => el._fullLayout.scene._scene.getCamera().eye")
    )


def test_upload_smooth_view_download(browser, app_url, output_dir, tmp_path):
    case = "brats_2013_pat0001_1"
    path = brats_path(case)
    ctx, page = _open(browser, app_url, tmp_path)
    try:
        _wait_load_page(page)
        page.screenshot(path=str(output_dir / "browser_01_load_sample.png"))
        page.set_input_files("input[type=file]", str(path))
        page.wait_for_selector("text=OTMultiClass · upload", timeout=60_000)
        page.wait_for_selector("text=BraTS 2015", timeout=30_000)
        _wait_load_page(page)
        page.screenshot(path=str(output_dir / "browser_02_load_brats.png"))

        page.get_by_role("link", name="Smooth").click()
        rev1 = _wait_revision(page, None, timeout_s=150)
        # A multi-label map gets conforming multi-label surfaces by default: that path is tested here.
        assert page.get_by_role("checkbox", name="Conforming multi-label surfaces").is_checked()
        page.get_by_text("held at their voxel volume").wait_for(timeout=30_000)
        time.sleep(0.5)
        frame = page.locator(VIEW_IFRAME)
        shot = frame.screenshot()
        (output_dir / "browser_03_chart.png").write_bytes(shot)
        assert _coloured_pixels(shot) > 5000, "the 3D chart shows no coloured mesh pixels"
        page.screenshot(path=str(output_dir / "browser_03_smooth.png"))

        # The user turns the model with the mouse; a parameter change must keep that camera.
        start = _camera_eye(page)
        _drag(page, frame, 160, 40)
        eye = _camera_eye(page)
        assert eye != pytest.approx(start, abs=1e-3), "dragging did not turn the camera"
        lam = page.get_by_role("slider", name="lam")
        lam.focus()
        lam.press("ArrowLeft")
        # While the server smooths, Streamlit marks what it has not redrawn as stale; the app
        # dims it in one step (app.py) instead of Streamlit's animated fade. This fails if
        # Streamlit renames the attributes the rule selects on.
        stale = page.wait_for_function(
            """() => { const el = document.querySelector("[data-testid='stElementContainer'][data-stale='true']");
                       if (!el) return null; const cs = getComputedStyle(el);
                       return [cs.transitionDuration, cs.transitionDelay]; }""",
            polling="raf",
            timeout=20_000,
        )
        assert stale.json_value() == ["0s", "0.5s"], stale.json_value()
        rev2 = _wait_revision(page, rev1, timeout_s=60)
        assert rev2 != rev1
        eye2 = _camera_eye(page)
        assert eye2 == pytest.approx(eye, abs=1e-9), "the camera was reset by the parameter change"
        page.screenshot(path=str(output_dir / "browser_04_smooth_rotated.png"))

        page.get_by_role("link", name="View").click()
        page.get_by_text("Before / after side by side").wait_for(timeout=30_000)
        _wait_revision(page, None, timeout_s=60)
        time.sleep(0.5)
        page.screenshot(path=str(output_dir / "browser_05_view.png"))

        page.get_by_role("link", name="Metrics").click()
        page.get_by_text("Every metric (one row per mesh and stage)").wait_for(timeout=120_000)
        page.locator("[data-testid='stPlotlyChart'] .main-svg").nth(1).wait_for(timeout=60_000)
        time.sleep(1.0)
        assert page.locator("[data-testid='stException']").count() == 0
        assert page.locator("[data-testid='stPlotlyChart']").count() == 2  # the two histograms
        page.screenshot(path=str(output_dir / "browser_05b_metrics.png"), full_page=True)

        page.get_by_role("link", name="Export").click()
        page.get_by_text("Download all as zip").wait_for(timeout=60_000)
        row = page.locator("[data-testid=stHorizontalBlock]").filter(has_text="edema")
        with page.expect_download(timeout=60_000) as dl:
            row.get_by_role("button", name="Download STL").click()
        download = dl.value
        assert download.suggested_filename == "OTMultiClass_edema.stl"
        target = tmp_path / download.suggested_filename
        download.save_as(str(target))
        page.screenshot(path=str(output_dir / "browser_06_export.png"))
        assert page.locator("[data-testid='stException']").count() == 0
    finally:
        ctx.close()

    import trimesh

    mesh = trimesh.load(str(target), file_type="stl", process=True)
    assert mesh.is_watertight, "the downloaded STL is not a closed mesh"
    truth = BRATS_VOXELS[case][2] * 1.0  # 1 mm voxels
    assert abs(mesh.volume - truth) / truth < 0.03, (mesh.volume, truth)
    shutil.copyfile(target, output_dir / target.name)


def test_garbage_upload_shows_error(browser, app_url, output_dir, tmp_path):
    bad = tmp_path / "not_a_label_map.nii.gz"
    bad.write_bytes(os.urandom(4096))
    ctx, page = _open(browser, app_url, tmp_path)
    try:
        page.set_input_files("input[type=file]", str(bad))
        alert = page.locator("[data-testid=stAlertContentError]")
        alert.wait_for(timeout=60_000)
        text = alert.inner_text()
        assert "Could not load not_a_label_map.nii.gz" in text
        assert "Traceback" not in page.content()
        page.screenshot(path=str(output_dir / "browser_07_bad_upload.png"))
    finally:
        ctx.close()


def test_file_placed_elsewhere_by_3d_slicer_warns_and_offers_itk(browser, app_url, output_dir, tmp_path):
    """An sform (code 2) that is the qform (code 1) moved 2 mm: 3D Slicer uses the qform."""
    import gzip

    from tests.helpers_nifti import sform_moved_from_qform

    lab = np.zeros((40, 40, 30), np.uint8)
    lab[10:30, 12:28, 8:22] = 1
    path = tmp_path / "registered_mask.nii.gz"
    path.write_bytes(gzip.compress(sform_moved_from_qform(lab)))
    ctx, page = _open(browser, app_url, tmp_path)
    try:
        page.set_input_files("input[type=file]", str(path))
        page.wait_for_selector("text=registered_mask · upload", timeout=60_000)
        alert = page.locator("[data-testid=stAlertContentWarning]")
        alert.wait_for(timeout=60_000)
        assert "use the qform for this file" in alert.inner_text()
        _wait_load_page(page)
        page.screenshot(path=str(output_dir / "browser_08_affine_warning.png"), full_page=True)
        page.get_by_role("combobox", name="Voxel placement (affine)").click()
        page.get_by_role("option", name="itk: as 3D Slicer and other ITK-based tools place it").click()
        page.wait_for_selector("text=affine='itk' (its qform)", timeout=60_000)
        assert "use the qform for this file" not in page.locator("[data-testid=stAlertContentWarning]").inner_text()
        _wait_load_page(page)
        page.screenshot(path=str(output_dir / "browser_09_affine_itk.png"), full_page=True)
    finally:
        ctx.close()
