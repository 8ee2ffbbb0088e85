"""Every benchmark script imports as a module (no work runs at import).

The benchmarks are not run by the suite (they measure speed, never asserted
here), but a script that cannot even import is a broken tool: ``bench_load.py``
once failed that way after a test-helper refactor, and only ``run_all.py``
noticed. Each import runs in a fresh interpreter, as ``python3 benchmarks/X.py``
would, so one script's ``sys.path`` edits cannot hide another's fault.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = sorted(p.name for p in (ROOT / "benchmarks").glob("*.py") if not p.name.startswith("_"))

_IMPORT = """
import importlib.util, sys
path = sys.argv[1]
spec = importlib.util.spec_from_file_location("bench_under_test", path)
mod = importlib.util.module_from_spec(spec)
spec.loader.exec_module(mod)
assert callable(getattr(mod, "main", None)), f"{path} has no main()"
"""


def test_every_script_is_listed():
    assert "run_all.py" in SCRIPTS and "bench_load.py" in SCRIPTS


@pytest.mark.parametrize("script", SCRIPTS)
def test_benchmark_script_imports(script):
    r = subprocess.run(
        [sys.executable, "-c", _IMPORT, str(ROOT / "benchmarks" / script)],
        cwd=str(ROOT),
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert r.returncode == 0, f"{script} does not import:\n{r.stderr[-3000:]}"
