"""The app's layers, read from its source with ``ast``: the pages import nothing from
``meshsmooth`` (every call goes through ``app_services``), and ``app_services`` uses only
meshsmooth's public API.

Public API: the names in ``__all__`` of ``meshsmooth`` itself (its lazy names included)
and of the modules directly inside it whose name has no leading underscore (the
subpackages ``meshsmooth.core``, ``meshsmooth.io``... and the top modules
``meshsmooth.viz``, ``meshsmooth.sample``...), plus those modules themselves. Modules
inside a subpackage (``meshsmooth.core.labels``) and underscore names are not public.
"""

from __future__ import annotations

import ast
import importlib
import pkgutil
import sys

import pytest
from conftest import ROOT

sys.path.insert(0, str(ROOT))  # the app's modules (app_state, app_services) live at the root

import meshsmooth  # noqa: E402

PAGE_FILES = sorted([ROOT / "app.py", ROOT / "app_state.py", *(ROOT / "pages").glob("*.py")], key=lambda p: p.name)
SERVICE_FILES = sorted((ROOT / "app_services").glob("*.py"))


def _public_modules() -> set:
    """``meshsmooth`` and the modules and subpackages directly inside it without a leading underscore."""
    return {"meshsmooth"} | {
        f"meshsmooth.{m.name}" for m in pkgutil.iter_modules(meshsmooth.__path__) if not m.name.startswith("_")
    }


def _exports(module: str) -> set:
    """The ``__all__`` of a public module, and for ``meshsmooth`` also its public modules' names."""
    mod = importlib.import_module(module)
    names = set(getattr(mod, "__all__", ()))
    if module == "meshsmooth":
        names |= {m.split(".", 1)[1] for m in _public_modules() if m != "meshsmooth"}
    return names


def meshsmooth_imports(tree: ast.AST) -> list:
    """``(line, text)`` of every import of ``meshsmooth`` or a module inside it, at any depth of ``tree``."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, f"import {a.name}") for a in node.names if a.name.split(".")[0] == "meshsmooth"]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").split(".")[0] == "meshsmooth":
            found.append((node.lineno, f"from {node.module} import {', '.join(a.name for a in node.names)}"))
    return found


def private_api_uses(tree: ast.AST) -> list:
    """``(line, what)`` of every use of meshsmooth beyond its public API in ``tree``.

    Checks the module of each import, each name imported from it, and each attribute
    read from a name bound to a meshsmooth module (``ms.smooth``, ``viz.COLOR_MODES``).
    """
    public = _public_modules()
    bad, aliases = [], {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] != "meshsmooth":
                    continue
                if a.name not in public:
                    bad.append((node.lineno, f"import {a.name}: not a public module"))
                elif a.asname or a.name == "meshsmooth":
                    aliases[a.asname or a.name] = a.name
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").split(".")[0] == "meshsmooth":
            if node.module not in public:
                bad.append((node.lineno, f"from {node.module} import ...: not a public module"))
                continue
            exports = _exports(node.module)
            for a in node.names:
                if a.name not in exports:
                    bad.append((node.lineno, f"from {node.module} import {a.name}: not in its __all__"))
                elif f"{node.module}.{a.name}" in public:
                    aliases[a.asname or a.name] = f"{node.module}.{a.name}"
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases:
            module = aliases[node.value.id]
            if node.attr not in _exports(module):
                bad.append((node.lineno, f"{node.value.id}.{node.attr}: not in {module}.__all__"))
    return bad


def _parse(path):
    return ast.parse(path.read_text(encoding="utf-8"), filename=str(path))


def test_the_app_files_are_found():
    names = {p.name for p in PAGE_FILES}
    assert {"app.py", "app_state.py", "load.py", "smooth.py", "view.py", "metrics.py", "export.py"} <= names
    assert {"__init__.py", "cache.py", "inputs.py", "smoothing.py"} <= {p.name for p in SERVICE_FILES}
    assert not (ROOT / "app_services.py").exists(), "app_services is a package: app_services.py would shadow nothing"


@pytest.mark.parametrize("path", PAGE_FILES, ids=lambda p: p.name)
def test_pages_import_nothing_from_meshsmooth(path):
    found = meshsmooth_imports(_parse(path))
    assert not found, f"{path.name} imports meshsmooth (call it through app_services instead): {found}"


@pytest.mark.parametrize("path", SERVICE_FILES, ids=lambda p: p.name)
def test_app_services_use_only_the_public_api(path):
    bad = private_api_uses(_parse(path))
    assert not bad, f"app_services/{path.name} uses meshsmooth beyond its public API: {bad}"


def test_every_name_a_page_takes_from_app_services_is_exported():
    import app_services

    for path in PAGE_FILES:
        tree = _parse(path)
        used = {
            n.attr
            for n in ast.walk(tree)
            if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id == "svc"
        }
        missing = sorted(used - set(app_services.__all__))
        assert not missing, f"{path.name} uses app_services names it does not export: {missing}"


@pytest.mark.parametrize("path", SERVICE_FILES, ids=lambda p: p.name)
def test_app_services_modules_are_short_and_say_what_they_do(path):
    tree = _parse(path)
    assert ast.get_docstring(tree), f"app_services/{path.name} has no module docstring"
    n_lines = len(path.read_text(encoding="utf-8").splitlines())
    assert n_lines <= 300, f"app_services/{path.name} has {n_lines} lines; expected at most 300 (split it by concern)"


def test_the_checks_find_what_they_are_written_for():
    page = ast.parse(
        "import streamlit\ndef f():\n    from meshsmooth.core.errors import MeshsmoothError\nimport meshsmooth"
    )
    assert sorted(line for line, _ in meshsmooth_imports(page)) == [3, 4]
    services = ast.parse(
        "import meshsmooth as ms\n"
        "from meshsmooth import viz\n"
        "from meshsmooth.core.labels import SCHEMAS\n"  # a module inside a subpackage
        "from meshsmooth.multilabel import _TAUBIN_METHODS\n"  # an underscore name
        "from meshsmooth.sample import make_phantom\n"  # public
        "import meshsmooth.core._voxel_kernels\n"  # a private module
        "x = ms.smooth, ms._LAZY, viz.COLOR_MODES, viz._PALETTE\n"
    )
    assert sorted(line for line, _ in private_api_uses(services)) == [3, 4, 6, 7, 7]
    assert sorted(what.split(":")[0] for line, what in private_api_uses(services) if line == 7) == [
        "ms._LAZY",
        "viz._PALETTE",
    ]
    assert (
        private_api_uses(ast.parse("from meshsmooth.core import SCHEMAS\nimport meshsmooth\nmeshsmooth.load_labels"))
        == []
    )
