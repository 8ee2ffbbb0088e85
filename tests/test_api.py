"""The public API: documented names exist, the CLI's method list matches the registry,
wrong kinds of argument are refused with a message naming what was expected."""

import importlib
import subprocess
import sys

import numpy as np
import pytest

import meshsmooth
from meshsmooth.cli.options import METHOD_CHOICES


def test_public_names_resolve():
    for name in meshsmooth.__all__:
        assert getattr(meshsmooth, name) is not None, name


def test_cli_method_choices_equal_the_registry():
    from meshsmooth.smoothing.methods import SMOOTHING_METHODS

    assert tuple(METHOD_CHOICES) == tuple(SMOOTHING_METHODS)


def test_help_lists_every_method_and_does_not_import_the_stack():
    code = (
        "import sys; from meshsmooth.cli.commands import build_parser; "
        "p = build_parser(); print('skimage' in sys.modules, 'numba' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]
    helptext = subprocess.run(
        [sys.executable, "-m", "meshsmooth", "run", "--help"], capture_output=True, text=True, check=True
    ).stdout
    for m in METHOD_CHOICES:
        assert m in helptext


# Wrong kinds of argument get a ParameterError/MeshError that names what was expected,
# never an AttributeError from deep inside (a path where a LabelVolume belongs is the usual slip).
_ARRAY = np.zeros((4, 4, 4), np.uint8)
_WRONG_ARGUMENTS = [
    ("run_pipeline", ("case.nii.gz",), "load it with meshsmooth.load_labels"),
    ("run_pipeline", (_ARRAY,), "meshsmooth.LabelVolume(labels, affine)"),
    ("extract_surfaces", (_ARRAY,), "must be a meshsmooth LabelVolume"),
    ("extract_surface", (_ARRAY,), "must be a meshsmooth LabelVolume"),
    ("extract_multilabel_surface", ("case.nii.gz",), "must be a meshsmooth LabelVolume"),
    ("multilabel_pipeline", ("case.nii.gz",), "must be a meshsmooth LabelVolume"),
    ("label_table", ("case.nii.gz",), "must be a meshsmooth LabelVolume"),
    ("detect_schema", (_ARRAY,), "must be a meshsmooth LabelVolume"),
    ("compare_methods", ("case.nii.gz",), "must be a meshsmooth LabelVolume"),
    ("crop_to_labels", (_ARRAY,), "must be a meshsmooth LabelVolume"),
    ("coarsen", (_ARRAY, 2), "must be a meshsmooth LabelVolume"),
    ("write_outputs", ("case.nii.gz", "out"), "must be the PipelineResult of run_pipeline"),
    ("compute_dice", ("a", "b"), "must be a boolean or numeric array"),
    ("smooth", ("vertices", "faces"), "vertices must be an (n, 3) array"),
]


@pytest.mark.parametrize(
    "name, args, expected", _WRONG_ARGUMENTS, ids=[f"{n}-{type(a[0]).__name__}" for n, a, _ in _WRONG_ARGUMENTS]
)
def test_wrong_argument_types_say_what_was_expected(name, args, expected):
    from meshsmooth.core.errors import MeshsmoothError

    with pytest.raises(MeshsmoothError) as info:
        getattr(meshsmooth, name)(*args)
    assert expected in str(info.value)


def test_smooth_multilabel_refuses_a_label_volume():
    from meshsmooth.core.errors import ParameterError

    with pytest.raises(ParameterError, match="must be a MultiLabelSurface"):
        meshsmooth.smooth_multilabel(meshsmooth.load_sample())


def test_no_public_name_is_also_a_submodule_name():
    # A submodule imported later would replace a function of the same name on its package.
    import pkgutil

    assert not {m.name for m in pkgutil.iter_modules(meshsmooth.__path__)} & set(meshsmooth.__all__)
    for pkg in ("core", "io", "smoothing", "metrics", "surface", "multilabel", "batch"):
        sub = importlib.import_module(f"meshsmooth.{pkg}")
        assert not {m.name for m in pkgutil.iter_modules(sub.__path__)} & set(sub.__all__), pkg


def test_public_functions_stay_functions_after_every_submodule_is_imported():
    code = (
        "import pkgutil, importlib, meshsmooth; "
        "[importlib.import_module(m.name) for m in pkgutil.walk_packages(meshsmooth.__path__, 'meshsmooth.') "
        "if m.name != 'meshsmooth.__main__']; "
        "print(all(callable(getattr(meshsmooth, n)) for n in ('export', 'multilabel_pipeline', 'measure', 'smooth')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["True"]


def test_python_dash_m_runs_the_command_line():
    proc = subprocess.run([sys.executable, "-m", "meshsmooth", "--help"], capture_output=True, text=True)
    assert proc.returncode == 0 and "usage: meshsmooth" in proc.stdout
