"""The ``meshsmooth`` command line: one module per command.

``meshsmooth run``, ``compare``, ``batch`` and ``app``; :func:`main` is the console
script's entry point (also ``python -m meshsmooth``).
"""

from meshsmooth.cli.commands import build_parser, main

__all__ = ["main", "build_parser"]
