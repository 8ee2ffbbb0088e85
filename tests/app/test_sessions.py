"""Session isolation and server load in a real browser (Playwright + Chromium).

One ``streamlit run app.py`` on 127.0.0.1 (a free port, under ``timeout`` so it
stops by itself), several browser contexts (separate sessions, separate
cookies) uploading the two real BraTS cases under different names:

* two concurrent sessions each see only their own case, on the Load page and
  on the Metrics page (computed for their own meshes);
* four concurrent sessions each load a real case: all finish, no cross-talk,
  and the server's resident memory stays under a stated bound;
* 30 sequential uploads (distinct bytes each, so every one misses the caches)
  do not grow the server's memory without bound.

The label table is a canvas grid (``st.dataframe``) that a browser test cannot
read, so sessions are told apart by the case name the page prints.
``benchmarks/bench_load.py`` uses the same helpers to record the figures.
"""

from __future__ import annotations

import subprocess
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import pytest
from conftest import CHROMIUM, CHROMIUM_ARGS, free_port, stop_process, streamlit_app_command, wait_for_streamlit

ROOT = Path(__file__).resolve().parents[2]
BRATS = ROOT.parent / "shared" / "data" / "brats2015"
CASE_FILES = {
    "pat0001": BRATS / "brats_2013_pat0001_1" / "OTMultiClass.nii.gz",
    "pat0002": BRATS / "brats_2013_pat0002_1" / "OTMultiClass.nii.gz",
}
#: Server RSS bound with four sessions holding real cases (MiB). A BraTS map is 35 MB as float32,
#: 9 MB as uint8 labels; meshes and metrics of one case are tens of MB.
RSS_BOUND_MIB = 3000
#: Allowed RSS growth over uploads 11-30, after the caches have filled (MiB).
RSS_GROWTH_MIB = 300

pytestmark = [pytest.mark.browser]


@contextmanager
def app_server(max_seconds: int = 900, *, home: Path | None = None):
    """``(url, pid)`` of a Streamlit server of ``app.py`` bound to 127.0.0.1, stopped on exit.

    It runs under ``timeout``, so it stops after ``max_seconds`` even if this process dies.
    With ``home``, HOME, TMPDIR and XDG_CACHE_HOME point into that folder (to check
    what the server writes).
    """
    import os

    env = dict(os.environ)
    if home is not None:
        for d in ("home", "tmp"):
            (home / d).mkdir(parents=True, exist_ok=True)
        env.update(HOME=str(home / "home"), TMPDIR=str(home / "tmp"), XDG_CACHE_HOME=str(home / "home" / ".cache"))
    port = free_port()
    cmd = ["timeout", "-s", "TERM", str(max_seconds), *streamlit_app_command(port)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    url = f"http://127.0.0.1:{port}"
    try:
        wait_for_streamlit(proc, url, timeout_s=90)
        yield url, server_pid(proc.pid)
    finally:
        stop_process(proc, timeout_s=15)


def server_pid(timeout_pid: int) -> int:
    """The Python process under ``timeout``."""
    import psutil

    kids = psutil.Process(timeout_pid).children()
    return kids[0].pid if kids else timeout_pid


def rss_mib(pid: int) -> float:
    import psutil

    p = psutil.Process(pid)
    return (p.memory_info().rss + sum(c.memory_info().rss for c in p.children(recursive=True))) / 2**20


class RssSampler:
    """Peak RSS of ``pid`` sampled every 0.2 s in a thread."""

    def __init__(self, pid: int):
        self.pid, self.peak, self._stop = pid, 0.0, threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        while not self._stop.is_set():
            try:
                self.peak = max(self.peak, rss_mib(self.pid))
            except Exception:
                return
            self._stop.wait(0.2)

    def __enter__(self):
        self._t.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._t.join(5)


@contextmanager
def chromium():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


def open_session(browser, url):
    ctx = browser.new_context(viewport={"width": 1300, "height": 900})
    page = ctx.new_page()
    page.goto(url + "/", timeout=90_000)
    page.wait_for_selector("text=Load a label map", timeout=90_000)
    return ctx, page


def case_bytes(case: str, variant: int = 0) -> bytes:
    """The real file's bytes; ``variant > 0`` appends zero padding (ignored after the gzip
    stream) so the digest, hence every cache key, differs while the content is the same."""
    data = CASE_FILES[case].read_bytes()
    return data + b"\0" * variant


def start_upload(page, name: str, data: bytes) -> None:
    page.set_input_files(
        "input[type=file]", files=[{"name": f"{name}.nii.gz", "mimeType": "application/gzip", "buffer": data}]
    )


def wait_loaded(page, name: str, timeout_s: float = 180) -> float:
    t = time.time()
    page.wait_for_selector(f"text={name} · upload", timeout=timeout_s * 1000)
    page.wait_for_selector("text=Labels and composite regions", timeout=timeout_s * 1000)
    return time.time() - t


def open_metrics(page):
    page.get_by_role("link", name="Metrics").click()


def wait_metrics(page, name: str, timeout_s: float = 240) -> float:
    t = time.time()
    page.wait_for_selector("text=Metrics ready", timeout=timeout_s * 1000)
    page.wait_for_selector(f"text={name} · ", timeout=timeout_s * 1000)
    return time.time() - t


def page_text(page) -> str:
    return page.inner_text("body")


def require_browser():
    if not Path(CHROMIUM).exists():
        pytest.skip(f"Chromium not found at {CHROMIUM}")
    pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    pytest.importorskip("psutil", reason="psutil is not installed")
    if not (ROOT / "app.py").exists() or not (ROOT / "pages" / "load.py").exists():
        pytest.skip("the app (app.py, pages/load.py) is not in this tree")
    for p in CASE_FILES.values():
        if not p.exists():
            pytest.skip(f"real BraTS data not found at {p}")


@pytest.fixture(scope="module")
def server_home(tmp_path_factory):
    return tmp_path_factory.mktemp("server_home")


@pytest.fixture(scope="module")
def server(server_home):
    require_browser()
    with app_server(max_seconds=600, home=server_home) as (url, pid):
        yield url, pid


@pytest.fixture(scope="module")
def browser():
    require_browser()
    with chromium() as b:
        yield b


def test_two_concurrent_sessions_see_only_their_own_case(server, browser):
    url, pid = server
    names = {"pat0001": "alpha_pat0001", "pat0002": "beta_pat0002"}
    sessions = {case: open_session(browser, url) for case in names}
    try:
        for case, (_ctx, page) in sessions.items():
            start_upload(page, names[case], case_bytes(case))
        for case, (_ctx, page) in sessions.items():
            wait_loaded(page, names[case])
        for case, (_ctx, page) in sessions.items():
            other = names["pat0002" if case == "pat0001" else "pat0001"]
            text = page_text(page)
            assert f"{names[case]} · upload" in text and other not in text
        # Both compute their meshes and metrics at once; each sees its own.
        for _ctx, page in sessions.values():
            open_metrics(page)
        for case, (_ctx, page) in sessions.items():
            wait_metrics(page, names[case])
            other = names["pat0002" if case == "pat0001" else "pat0001"]
            text = page_text(page)
            assert f"{names[case]} · taubin" in text and other not in text
        assert rss_mib(pid) < RSS_BOUND_MIB
    finally:
        for ctx, _ in sessions.values():
            ctx.close()


def test_four_concurrent_sessions_all_finish_with_bounded_memory(server, browser):
    url, pid = server
    jobs = [(f"s{i}_{case}", case, i + 1) for i, case in enumerate(["pat0001", "pat0002", "pat0001", "pat0002"])]
    sessions = [open_session(browser, url) for _ in jobs]
    try:
        with RssSampler(pid) as rss:
            for (name, case, variant), (_ctx, page) in zip(jobs, sessions):
                start_upload(page, name, case_bytes(case, variant))
            for (name, _case, _variant), (_ctx, page) in zip(jobs, sessions):
                wait_loaded(page, name)
        for (name, _, _), (_ctx, page) in zip(jobs, sessions):
            text = page_text(page)
            assert f"{name} · upload" in text
            assert not [o for o, _, _ in jobs if o != name and o in text]
        assert rss.peak < RSS_BOUND_MIB, f"server RSS peaked at {rss.peak:.0f} MiB"
    finally:
        for ctx, _ in sessions:
            ctx.close()


def test_thirty_sequential_uploads_do_not_grow_memory_without_bound(server, browser):
    url, pid = server
    ctx, page = open_session(browser, url)
    series = []
    try:
        for i in range(30):
            case = "pat0001" if i % 2 == 0 else "pat0002"
            name = f"seq{i:02d}_{case}"
            start_upload(page, name, case_bytes(case, 100 + i))
            wait_loaded(page, name)
            series.append(rss_mib(pid))
    finally:
        ctx.close()
    settled = max(series[:10])
    assert max(series[10:]) < settled + RSS_GROWTH_MIB, [round(x) for x in series]


def test_server_wrote_nothing_to_home_or_tmp(server, server_home):
    """After every session above (uploads of real cases), nothing of them is on disk."""
    files = sorted(p.relative_to(server_home).as_posix() for p in server_home.rglob("*") if p.is_file())
    assert files == [], files
