"""Shared fixtures: analytic shapes, and the real BraTS cases beside the project.

The BraTS files live in ``../shared/data/brats2015/`` beside the project root.
They are never copied into the project; tests that need them skip, saying why,
where that folder is absent.
"""

import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
BRATS_DIR = ROOT.parent / "shared" / "data" / "brats2015"
BRATS_CASES = ("brats_2013_pat0001_1", "brats_2013_pat0002_1")
# Voxel counts stated in the data folder's README (label: voxels).
BRATS_VOXELS = {
    "brats_2013_pat0001_1": {1: 26371, 2: 53050, 3: 818, 4: 31485},
    "brats_2013_pat0002_1": {1: 163, 2: 53736, 3: 943, 4: 8219},
}


def brats_path(case: str, kind: str = "OTMultiClass") -> Path:
    """Path of a BraTS file, or skip the test (saying why) if it is absent."""
    p = BRATS_DIR / case / f"{kind}.nii.gz"
    if not p.exists():
        pytest.skip(f"real BraTS data not found at {p} (the shared data folder is absent)")
    return p


@pytest.fixture(autouse=True)
def _keep_main_module():
    """Put ``sys.modules['__main__']`` back after each test. Streamlit's AppTest leaves the
    page it ran there, and a ``spawn`` process pool started later in the session (the
    batch runner's) makes each worker import that page as its main module: after an
    AppTest of the batch page, every worker died (BrokenProcessPool), depending on
    test order only."""
    main = sys.modules.get("__main__")
    yield
    if main is not None:
        sys.modules["__main__"] = main


@pytest.fixture(params=BRATS_CASES)
def brats_case(request):
    """(case name, path of its OTMultiClass.nii.gz) for each real case."""
    return request.param, brats_path(request.param)


@pytest.fixture
def ball_labels():
    """A voxelised ball of radius 10 voxels in a 32^3 volume (label 1)."""
    n, r = 32, 10.0
    g = np.mgrid[:n, :n, :n].astype(float) - (n - 1) / 2
    return (np.sqrt((g**2).sum(0)) <= r).astype(np.uint8), r


@pytest.fixture(scope="session")
def output_dir():
    """Folder for test artefacts a person may look at (screenshots, meshes)."""
    d = ROOT / "test-output"
    d.mkdir(exist_ok=True)
    return d


# Debian's Chromium, headless in a container (as root, software WebGL), for the real-browser tests.
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--enable-unsafe-swiftshader",
]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now (for a test server)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def streamlit_app_command(port: int) -> list:
    """The command that serves the app headless on 127.0.0.1:``port`` (run it from ``ROOT``)."""
    return [
        sys.executable,
        "-m",
        "streamlit",
        "run",
        "app.py",
        "--server.port",
        str(port),
        "--server.address",
        "127.0.0.1",
        "--server.headless",
        "true",
    ]


def wait_for_streamlit(proc, url: str, *, timeout_s: float, log=None) -> None:
    """Poll ``url``'s health endpoint until it answers 200; raise if ``proc`` dies or time runs out."""
    deadline = time.time() + timeout_s
    while True:
        try:
            with urllib.request.urlopen(url + "/_stcore/health", timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            pass
        if proc.poll() is not None or time.time() > deadline:
            detail = f"; log:\n{Path(log).read_text()}" if log is not None else ""
            raise RuntimeError(f"streamlit did not start{detail}")
        time.sleep(0.3)


def stop_process(proc, *, timeout_s: float = 10.0) -> None:
    """Terminate ``proc`` (a test server), killing it if it has not exited after ``timeout_s``."""
    proc.terminate()
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
