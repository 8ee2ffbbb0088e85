"""Filter design of the windowed-sinc smoother (:func:`meshsmooth.smoothing.methods.smooth_windowed_sinc`).

The Chebyshev coefficients of a low-pass filter of the umbrella operator's
spectrum, windowed and offset as vtkWindowedSincPolyDataFilter computes them, so
that the filter's response matches what VTK and 3D Slicer run.
"""

from __future__ import annotations

import math

import numpy as np

from meshsmooth.core.errors import ParameterError
from meshsmooth.smoothing.params import WINDOW_FUNCTIONS

__all__ = ["windowed_sinc_coefficients"]


def windowed_sinc_coefficients(iterations: int, pass_band: float, window: str = "nuttall"):
    """Chebyshev coefficients of VTK's windowed-sinc low-pass filter.

    Follows vtkWindowedSincPolyDataFilter: window weights ``w_i`` (Nuttall
    ``0.355768 + 0.487396 cos(t) + 0.144232 cos(2 t) + 0.012604 cos(3 t)``,
    ``t = i pi / (N + 1)``, or Hamming / Blackman / Hanning),
    ``theta_pb = arccos(1 - k_pb / 2)``, coefficients
    ``c_0 = w_0 (theta + sigma) / pi``, ``c_i = 2 w_i sin(i (theta + sigma)) / (i pi)``,
    with the offset ``sigma`` found by Newton-Raphson so the filter is 1 at
    ``k_pb`` (tolerance 1e-3, at most 500 steps, as VTK).

    Returns
    -------
    (N + 1,) float64
    """
    N = int(iterations)
    i = np.arange(N + 1, dtype=np.float64)
    t = i * np.pi / (N + 1)
    if window == "hamming":
        w = 0.54 + 0.46 * np.cos(t)
    elif window == "hanning":
        w = 0.5 + 0.5 * np.cos(t)
    elif window == "blackman":
        w = 0.42 + 0.5 * np.cos(t) + 0.08 * np.cos(2 * t)
    elif window == "nuttall":
        w = 0.355768 + 0.487396 * np.cos(t) + 0.144232 * np.cos(2 * t) + 0.012604 * np.cos(3 * t)
    else:
        raise ParameterError(f"window must be one of {list(WINDOW_FUNCTIONS)}, got {window!r}")
    k_pb = float(pass_band)
    theta = math.acos(1.0 - 0.5 * k_pb)
    x_pb = 1.0 - 0.5 * k_pb
    cheb = np.cos(i * math.acos(x_pb))
    cheb[1:2] = x_pb
    sigma = 0.0
    c = np.zeros(N + 1)
    for _ in range(500):
        c[0] = w[0] * (theta + sigma) / np.pi
        c[1:] = 2.0 * w[1:] * np.sin(i[1:] * (theta + sigma)) / (i[1:] * np.pi)
        if N <= 1:
            break
        cp = np.zeros(N + 1)
        cp[N - 2] = 2.0 * (N - 1) * c[N - 1]
        for k in range(N - 3, -1, -1):
            cp[k] = cp[k + 2] + 2.0 * (k + 1) * c[k + 1]
        f_kpb = float(np.dot(c, cheb))
        fp_kpb = float(np.dot(cp, cheb))
        if abs(f_kpb - 1.0) < 1e-3:
            break
        sigma -= (f_kpb - 1.0) / fp_kpb
    return c
