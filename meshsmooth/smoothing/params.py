"""Parameters of the smoothing methods: their specification, ranges and checks.

:class:`ParamSpec` describes one parameter (default, valid range, one-line help)
and :class:`MethodSpec` one method; the registry
:data:`meshsmooth.smoothing.methods.SMOOTHING_METHODS` is built from the
parameter specifications defined here, so the app can build sliders, the CLI can
validate, and each smoother checks its own arguments, from one table.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from meshsmooth.core.errors import ParameterError

__all__ = [
    "ParamSpec",
    "MethodSpec",
    "MAX_ITERATIONS",
    "WINDOW_FUNCTIONS",
    "LABEL_AWARE_MODES",
    "ITERATIONS",
    "LAM",
    "MU",
    "WEIGHTS",
    "W_CROSS",
    "MODE",
    "BILATERAL_ITERATIONS",
    "SIGMA_C",
    "SIGMA_S",
    "FEATURE_PERCENTILE",
    "STRENGTH",
    "ALPHA",
    "BETA",
    "PASS_BAND",
    "WINDOW",
    "NORMALIZE",
    "taubin_pair",
    "check_taubin_pair",
]

MAX_ITERATIONS = 10000
WINDOW_FUNCTIONS = ("nuttall", "hamming", "blackman", "hanning")
LABEL_AWARE_MODES = ("damped", "weighted")


# ============================================================================ specifications


@dataclass(frozen=True)
class ParamSpec:
    """One smoothing parameter: its default, valid range and a one-line help.

    ``kind`` is ``"int"``, ``"float"``, ``"choice"`` (one of ``choices``) or
    ``"bool"``. ``low``/``high`` bound numeric values; ``low_open``/``high_open``
    make a bound exclusive. A default of None means "derived from the mesh"
    (stated in ``help``).
    """

    name: str
    default: Any
    low: float | None
    high: float | None
    help: str
    kind: str = "float"
    choices: tuple = ()
    low_open: bool = False
    high_open: bool = False

    def range_text(self) -> str:
        if self.kind == "choice":
            return f"one of {list(self.choices)}"
        if self.kind == "bool":
            return "True or False"
        lo = "-inf" if self.low is None else f"{self.low:g}"
        hi = "inf" if self.high is None else f"{self.high:g}"
        lb = "(" if (self.low_open or self.low is None) else "["
        hb = ")" if (self.high_open or self.high is None) else "]"
        what = "an integer" if self.kind == "int" else "a number"
        return f"{what} in {lb}{lo}, {hi}{hb}"

    def validate(self, value, *, method: str = ""):
        """Return ``value`` converted to the parameter's type, or raise ParameterError."""
        where = f"{method}: " if method else ""
        if value is None and self.default is None:
            return None
        if self.kind == "choice":
            if value not in self.choices:
                raise ParameterError(f"{where}{self.name} must be {self.range_text()}, got {value!r}")
            return value
        if self.kind == "bool":
            if not isinstance(value, (bool, np.bool_)):
                raise ParameterError(f"{where}{self.name} must be True or False, got {value!r}")
            return bool(value)
        try:
            x = float(value)
        except (TypeError, ValueError):
            raise ParameterError(f"{where}{self.name} must be {self.range_text()}, got {value!r}") from None
        if not math.isfinite(x):
            raise ParameterError(f"{where}{self.name} must be {self.range_text()}, got {value!r}")
        if self.kind == "int":
            if isinstance(value, (bool, np.bool_)) or x != round(x):
                raise ParameterError(f"{where}{self.name} must be {self.range_text()}, got {value!r}")
            x = int(round(x))
        bad = False
        if self.low is not None:
            bad |= x <= self.low if self.low_open else x < self.low
        if self.high is not None:
            bad |= x >= self.high if self.high_open else x > self.high
        if bad:
            raise ParameterError(f"{where}{self.name} must be {self.range_text()}, got {value!r}")
        return x


@dataclass(frozen=True)
class MethodSpec:
    """A smoothing method: its function, parameters, and what else it needs.

    ``requires`` names keyword data arguments that have no default (for
    example ``vertex_labels`` of the label-aware smoother).
    """

    name: str
    function: Callable
    params: tuple
    help: str
    reference: str = ""
    requires: tuple = ()

    def param(self, name: str) -> ParamSpec:
        for p in self.params:
            if p.name == name:
                return p
        raise KeyError(name)

    @property
    def defaults(self) -> dict:
        return {p.name: p.default for p in self.params}


# ============================================================================ parameters

ITERATIONS = ParamSpec(
    "iterations", 15, 0, MAX_ITERATIONS, "number of iterations (Taubin-type: shrink + inflate pairs)", kind="int"
)
LAM = ParamSpec("lam", 0.5, 0.0, 1.0, "shrink step factor (0 < lam <= 1)", low_open=True)
MU = ParamSpec("mu", -0.53, -1.5, 0.0, "inflate step factor (-1.5 <= mu < -lam)", high_open=True)
WEIGHTS = ParamSpec(
    "weights",
    "uniform",
    None,
    None,
    "neighbour weights of the Laplacian",
    kind="choice",
    choices=("uniform", "cotangent"),
)
W_CROSS = ParamSpec("w_cross", 0.3, 0.0, 1.0, "weight of a neighbour across a label border")
MODE = ParamSpec(
    "mode",
    "damped",
    None,
    None,
    "damped: border vertices take shorter steps; weighted: weights in the average",
    kind="choice",
    choices=LABEL_AWARE_MODES,
)
BILATERAL_ITERATIONS = ParamSpec(
    "iterations", 3, 0, MAX_ITERATIONS, "number of iterations (few: each also shrinks by ~edge^2 / (2 R))", kind="int"
)
SIGMA_C = ParamSpec("sigma_c", None, 0.0, None, "spatial scale in mm (default: mean edge length)", low_open=True)
SIGMA_S = ParamSpec("sigma_s", None, 0.0, None, "range scale in mm (default: std of neighbour heights)", low_open=True)
FEATURE_PERCENTILE = ParamSpec(
    "feature_percentile", 90.0, 50.0, 100.0, "percentile of |mean curvature| above which a vertex is a feature"
)
STRENGTH = ParamSpec("strength", 2.0, 0.0, 10.0, "how much less feature vertices move (0: Taubin)")
ALPHA = ParamSpec("alpha", 0.1, 0.0, 1.0, "pull towards the original positions")
BETA = ParamSpec("beta", 0.5, 0.0, 1.0, "own vs neighbours' correction")
PASS_BAND = ParamSpec("pass_band", 0.1, 0.0, 2.0, "pass band (smaller: smoother)", low_open=True)
WINDOW = ParamSpec(
    "window",
    "nuttall",
    None,
    None,
    "window function of the sinc (VTK's default: nuttall)",
    kind="choice",
    choices=WINDOW_FUNCTIONS,
)
NORMALIZE = ParamSpec(
    "normalize", True, None, None, "filter in the unit bounding-box frame (as VTK NormalizeCoordinates)", kind="bool"
)


def taubin_pair(lam, mu, method: str) -> tuple:
    """``(lam, mu)`` validated against their ranges and the Taubin condition ``mu < -lam``."""
    lam = LAM.validate(lam, method=method)
    mu = MU.validate(mu, method=method)
    check_taubin_pair(lam, mu, method)
    return lam, mu


def check_taubin_pair(lam: float, mu: float, method: str) -> None:
    if not mu < -lam:
        raise ParameterError(
            f"{method}: mu must satisfy -1.5 <= mu < -lam = {-lam:g} (so the filter does not "
            f"shrink), got mu = {mu:g} with lam = {lam:g}"
        )
