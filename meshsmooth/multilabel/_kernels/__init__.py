"""Compiled loops (numba) of the multi-label surface, one module per stage, with NumPy twins.

Import a kernel from its module (``operator``, ``volume``, ``steps``, ``flips``, ``surface``): each loads
only the compiled functions of its stage."""
