"""The public API: documented names exist, the CLI's method list matches the registry."""

import subprocess
import sys

import meshsmooth
from meshsmooth.cli import METHOD_CHOICES


def test_public_names_resolve():
    for name in meshsmooth.__all__:
        assert getattr(meshsmooth, name) is not None, name


def test_cli_method_choices_equal_the_registry():
    from meshsmooth.smoothing import SMOOTHING_METHODS

    assert tuple(METHOD_CHOICES) == tuple(SMOOTHING_METHODS)


def test_help_lists_every_method_and_does_not_import_the_stack():
    code = ("import sys; from meshsmooth.cli import build_parser; "
            "p = build_parser(); print('skimage' in sys.modules, 'numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]
    helptext = subprocess.run([sys.executable, "-m", "meshsmooth.cli", "run", "--help"],
                              capture_output=True, text=True, check=True).stdout
    for m in METHOD_CHOICES:
        assert m in helptext
