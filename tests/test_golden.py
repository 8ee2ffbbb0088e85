"""Outputs pinned by digest: every mesh's vertex and face arrays and every metric of
``run_pipeline`` on the sample, synthetic maps and the real maps in ``../shared/data/``.

A change that alters outputs on purpose regenerates ``tests/golden/digests.json`` with
``python3 tools/make_golden_digests.py`` in the same commit and says so in ``CHANGELOG.md``.
"""

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("make_golden_digests", ROOT / "tools" / "make_golden_digests.py")
golden = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(golden)

STORED = json.loads(golden.DIGESTS_PATH.read_text())
RECORDED_IN = STORED.pop(golden.ENVIRONMENT_KEY)
CASES = {entry[0]: entry for entry in golden.cases()}


def test_the_stored_cases_are_the_generated_cases():
    assert sorted(STORED) == sorted(CASES)


@pytest.mark.slow
@pytest.mark.parametrize("key", sorted(CASES))
def test_outputs_match_golden_digests(key):
    _, fn, *needs = CASES[key]
    here = golden.environment()
    if here != RECORDED_IN:
        changed = ", ".join(f"{k} {RECORDED_IN.get(k)} -> {v}" for k, v in here.items() if RECORDED_IN.get(k) != v)
        pytest.skip(
            f"digests were recorded with other numerical libraries or processor ({changed}); "
            "floating-point outputs may differ in the last bits"
        )
    if needs and not needs[0].exists():
        pytest.skip(f"input {needs[0]} is absent (the shared data folder is not beside the project)")
    got = fn()
    diff = golden.differences(STORED[key], got)
    assert not diff, "outputs changed:\n" + "\n".join(diff[:20])


def test_differences_name_the_changed_path():
    a = {"x": {"smoothed": {"vertices": "00"}}, "y": 1}
    b = {"x": {"smoothed": {"vertices": "11"}}, "y": 1}
    assert golden.differences(a, b) == ["x/smoothed/vertices: expected '00', got '11'"]
    assert golden.differences(a, a) == []


def test_the_digests_record_their_environment():
    assert set(RECORDED_IN) == set(golden.environment())
