"""Every benchmark script imports as a module (no work runs at import).

The benchmarks are not run by the suite (they measure speed, never asserted
here), but a script that cannot even import is a broken tool, which only
``run_all.py`` would otherwise notice (``bench_load.py``, for one, imports its
helpers from the tests). Each import runs in a fresh interpreter, as
``python3 benchmarks/X.py`` would, so one script's ``sys.path`` edits cannot hide
another's fault.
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


def test_profiled_stages_name_functions_defined_in_their_files():
    """``bench_pipeline.py`` finds its profile rows by file and function name: a row
    whose function has moved would silently vanish from the table."""
    import ast
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "bench_pipeline_under_test", ROOT / "benchmarks" / "bench_pipeline.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    for file_end, func, _label in mod._PROFILED:
        if not file_end.startswith("meshsmooth/"):
            continue  # third-party rows (skimage) are looked for, not guaranteed
        path = ROOT / file_end
        assert path.is_file(), f"profile row {func!r}: {file_end} does not exist"
        defined = {
            n.name for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, (ast.FunctionDef, ast.ClassDef))
        }
        assert func in defined, f"profile row {func!r}: not defined in {file_end}"
