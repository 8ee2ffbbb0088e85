"""Surface smoothing: one calling convention, seven methods, one parameter registry.

Every smoother takes ``vertices (n, 3) float`` (world mm) and ``faces (m, 3) int``
and returns a **new** ``(n, 3) float64`` array; the inputs are never modified.
:func:`smooth` dispatches by name through :data:`SMOOTHING_METHODS`, whose
:class:`~meshsmooth.smoothing.params.MethodSpec` entries list each parameter as a
:class:`~meshsmooth.smoothing.params.ParamSpec` (default, valid range, one-line
help; :mod:`meshsmooth.smoothing.params`) so the app can build sliders and the
CLI can validate from the same table.

Conventions shared by all methods
---------------------------------
- ``iterations`` is an integer in [0, 10000]; 0 returns a copy. For Taubin-type
  methods one iteration is one shrink step (``lam > 0``) plus one inflate step
  (``mu < -lam``). For windowed sinc it is the polynomial degree (the number of
  neighbour averages), as in VTK's ``NumberOfIterations``.
- ``operator``: a :class:`~meshsmooth.smoothing.operators.MeshOperator` built once by
  :func:`~meshsmooth.smoothing.operators.build_operator` and reused; built on the fly if
  omitted.
- ``pinned``: a boolean mask ``(n,)`` or an index array; those vertices never move.
- Open boundaries follow the operator's boundary policy (default ``"curve"``:
  boundary vertices slide along the boundary curve; corners and pinch points
  stay fixed). The bilateral filter moves vertices along their normal, which is
  undefined on a rim, so it keeps every open-boundary vertex fixed.
- Isolated vertices (in no face) never move; non-manifold vertices smooth with
  their unique neighbours. No method produces NaN on finite input.

References
----------
Taubin, G. (1995). A signal processing approach to fair surface design.
SIGGRAPH '95. https://doi.org/10.1145/218380.218473

Taubin, G., Zhang, T., Golub, G. (1996). Optimal surface smoothing as filter
design. ECCV '96 (IBM RC-20404). https://doi.org/10.1007/BFb0015544

Vollmer, J., Mencl, R., Mueller, H. (1999). Improved Laplacian smoothing of
noisy surface meshes. Computer Graphics Forum 18(3).
https://doi.org/10.1111/1467-8659.00334

Fleishman, S., Drori, I., Cohen-Or, D. (2003). Bilateral mesh denoising.
ACM TOG 22(3). https://doi.org/10.1145/882262.882368
"""

from __future__ import annotations

import numpy as np

from meshsmooth.core import kernels as _kernels
from meshsmooth.core.errors import MeshError, ParameterError
from meshsmooth.core.mesh import as_vertices
from meshsmooth.smoothing.operators import BOUNDARY_POLICIES, MeshOperator, build_operator, compute_cotangent_weights
from meshsmooth.smoothing.params import (
    ALPHA,
    BETA,
    BILATERAL_ITERATIONS,
    FEATURE_PERCENTILE,
    ITERATIONS,
    LAM,
    MODE,
    MU,
    NORMALIZE,
    PASS_BAND,
    SIGMA_C,
    SIGMA_S,
    STRENGTH,
    W_CROSS,
    WEIGHTS,
    WINDOW,
    MethodSpec,
    check_taubin_pair,
    taubin_pair,
)
from meshsmooth.smoothing.sinc import windowed_sinc_coefficients
from meshsmooth.smoothing.vertex_labels import label_aware_step_scale, label_aware_weights

__all__ = [
    "SMOOTHING_METHODS",
    "smooth",
    "smooth_laplacian",
    "smooth_taubin",
    "smooth_label_aware_taubin",
    "smooth_bilateral",
    "smooth_curvature_adaptive",
    "smooth_hc_laplacian",
    "smooth_windowed_sinc",
    "validate_params",
    "curvature_step_scale",
]


# ============================================================================ helpers


def _resolve_operator(vertices, faces, operator, *, weights="uniform", boundary="curve", method="") -> MeshOperator:
    if operator is None:
        if boundary not in BOUNDARY_POLICIES:
            raise ParameterError(f"{method}: boundary must be one of {BOUNDARY_POLICIES}, got {boundary!r}")
        return build_operator(vertices, faces, weights=weights, boundary=boundary)
    if not isinstance(operator, MeshOperator):
        raise ParameterError(
            f"{method}: operator must be a MeshOperator from build_operator(), got {type(operator).__name__}"
        )
    if operator.n_vertices != len(vertices):
        raise MeshError(f"{method}: operator was built for {operator.n_vertices} vertices, got {len(vertices)}")
    return operator


def _pinned_mask(pinned, n: int, method: str = "") -> np.ndarray:
    mask = np.zeros(n, bool)
    if pinned is None:
        return mask
    p = np.asarray(pinned)
    if p.dtype == bool:
        if p.shape != (n,):
            raise ParameterError(f"{method}: a boolean pinned mask must have shape ({n},), got {p.shape}")
        return p.copy()
    if p.size == 0:
        return mask
    if not np.issubdtype(p.dtype, np.integer):
        raise ParameterError(f"{method}: pinned must be a boolean mask or integer indices, got dtype {p.dtype}")
    p = p.ravel()
    if p.min() < 0 or p.max() >= n:
        raise ParameterError(f"{method}: pinned indices must lie in [0, {n - 1}], got range [{p.min()}, {p.max()}]")
    mask[p] = True
    return mask


def _frozen(op: MeshOperator, pinned_mask: np.ndarray) -> np.ndarray:
    """Vertices that must end where they started: pinned, fixed by policy, or without neighbours."""
    return pinned_mask | op.fixed | (op.degree == 0)


def _prepare(vertices, faces, iterations, operator, pinned, method, *, weights="uniform", boundary="curve"):
    v = as_vertices(vertices)
    it = ITERATIONS.validate(iterations, method=method)
    f = np.asarray(faces)
    op = _resolve_operator(v, f, operator, weights=weights, boundary=boundary, method=method)
    pm = _pinned_mask(pinned, len(v), method)
    return v, it, op, pm


def _taubin_factors(lam: float, mu: float, iterations: int) -> np.ndarray:
    return np.tile(np.array([lam, mu], dtype=np.float64), iterations)


# ============================================================================ methods


def smooth_laplacian(
    vertices, faces, *, iterations=15, lam=0.5, weights="uniform", operator=None, pinned=None, boundary="curve"
) -> np.ndarray:
    """Laplacian smoothing ``x <- x + lam (W x - x)``.

    Parameters
    ----------
    vertices : (n, 3) float
        Positions in world mm (RAS).
    faces : (m, 3) int
    iterations : int, default: 15
        In [0, 10000].
    lam : float, default: 0.5
        Step factor in (0, 1].
    weights : {"uniform", "cotangent"}, default: "uniform"
        Neighbour weights of ``W`` (cotangent clamped, see :mod:`meshsmooth.smoothing.operators`).
    operator : MeshOperator, optional
        Its weight scheme must equal ``weights``.
    pinned : (n,) bool or (k,) int, optional
        Vertices that never move.
    boundary : {"curve", "fixed", "free"}, default: "curve"
        Open-boundary policy when the operator is built here.

    Returns
    -------
    (n, 3) float64
        New positions in world mm. Laplacian smoothing shrinks the surface.
    """
    name = "laplacian"
    lam = LAM.validate(lam, method=name)
    if weights not in ("uniform", "cotangent"):
        raise ParameterError(f"{name}: weights must be one of ['uniform', 'cotangent'], got {weights!r}")
    v, it, op, pm = _prepare(vertices, faces, iterations, operator, pinned, name, weights=weights, boundary=boundary)
    if operator is not None and op.scheme != weights:
        raise ParameterError(f"{name}: weights={weights!r} but the operator was built with weights={op.scheme!r}")
    scale = (~pm).astype(np.float64)
    return _kernels.run_laplacian_steps(v, op.indptr, op.indices, op.weights, scale, np.full(it, lam))


def smooth_taubin(
    vertices, faces, *, iterations=15, lam=0.5, mu=-0.53, operator=None, pinned=None, boundary="curve"
) -> np.ndarray:
    """Taubin lambda|mu smoothing (Taubin 1995): low-pass without shrinkage.

    One iteration is a shrink step ``x <- x + lam (W x - x)`` followed by an
    inflate step with ``mu`` (negative, ``|mu| > lam``). Pass band
    ``k_pb = 1/lam + 1/mu`` (0.113 for the defaults).

    Parameters
    ----------
    vertices : (n, 3) float
        World mm.
    faces : (m, 3) int
    iterations : int, default: 15
        Number of lam/mu pairs, in [0, 10000].
    lam : float, default: 0.5
        In (0, 1].
    mu : float, default: -0.53
        In [-1.5, -lam).
    operator, pinned, boundary
        See :func:`smooth_laplacian`; the operator's weights are used as built.

    Returns
    -------
    (n, 3) float64
    """
    name = "taubin"
    lam, mu = taubin_pair(lam, mu, name)
    v, it, op, pm = _prepare(vertices, faces, iterations, operator, pinned, name, boundary=boundary)
    scale = (~pm).astype(np.float64)
    return _kernels.run_laplacian_steps(v, op.indptr, op.indices, op.weights, scale, _taubin_factors(lam, mu, it))


def smooth_label_aware_taubin(
    vertices,
    faces,
    *,
    vertex_labels,
    iterations=15,
    lam=0.5,
    mu=-0.53,
    w_cross=0.3,
    mode="damped",
    operator=None,
    pinned=None,
    boundary="curve",
) -> np.ndarray:
    """Taubin smoothing that respects sub-region labels drawn on one surface.

    Neighbours with the same label weigh 1, neighbours across a label border
    weigh ``w_cross``. Two ways to apply the weights:

    - ``mode="damped"`` (default): each vertex moves towards its ordinary
      (operator-weighted) neighbour average, with its step multiplied by the
      mean weight of its neighbours (:func:`label_aware_step_scale`). Border
      vertices move less; nothing pulls them sideways, so a label border drawn
      on the surface stays where the voxels put it.
    - ``mode="weighted"``: the weights enter the average itself (rows
      normalised, :func:`label_aware_weights`). A border vertex then averages
      mostly over neighbours on its own side, and the rows of vertices on
      either side of a border are pulled apart, into their own regions (on a
      two-label box, border vertices move about 4x more than with plain
      Taubin: ``tests/smoothing/test_smoothing.py`` measures it). Kept for comparison.

    With all labels equal (or ``w_cross = 1``) both are exactly
    :func:`smooth_taubin`.

    Parameters
    ----------
    vertices : (n, 3) float
        World mm.
    faces : (m, 3) int
    vertex_labels : (n,) int
        Label of every vertex, e.g. from :func:`~meshsmooth.smoothing.vertex_labels.vertex_labels_from_volume`.
    iterations, lam, mu, operator, pinned, boundary
        As in :func:`smooth_taubin`.
    w_cross : float, default: 0.3
        Weight of a neighbour with another label, in [0, 1].
    mode : {"damped", "weighted"}, default: "damped"

    Returns
    -------
    (n, 3) float64
    """
    name = "label_aware_taubin"
    lam, mu = taubin_pair(lam, mu, name)
    w_cross = W_CROSS.validate(w_cross, method=name)
    mode = MODE.validate(mode, method=name)
    v, it, op, pm = _prepare(vertices, faces, iterations, operator, pinned, name, boundary=boundary)
    if vertex_labels is None:
        raise ParameterError(f"{name}: vertex_labels (an ({len(v)},) integer array) is required")
    lab = np.asarray(vertex_labels)
    if lab.shape != (len(v),):
        raise ParameterError(f"{name}: vertex_labels must have shape ({len(v)},), got {lab.shape}")
    scale = (~pm).astype(np.float64)
    if mode == "weighted":
        w = label_aware_weights(op, lab, w_cross)
    else:
        w = op.weights
        scale *= label_aware_step_scale(op, lab, w_cross)
    return _kernels.run_laplacian_steps(v, op.indptr, op.indices, w, scale, _taubin_factors(lam, mu, it))


def _vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(n, 3) area-weighted unit vertex normals (zero for vertices in no face)."""
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # 2 * area * unit normal
    n = len(v)
    vn = np.zeros((n, 3))
    for c in range(3):
        for k in range(3):
            vn[:, k] += np.bincount(f[:, c], weights=fn[:, k], minlength=n)
    norm = np.linalg.norm(vn, axis=1)
    good = norm > 0
    vn[good] /= norm[good, None]
    vn[~good] = 0.0
    return vn


def _mean_edge_length(v: np.ndarray, op: MeshOperator) -> float:
    rows = np.repeat(np.arange(op.n_vertices), np.diff(op.full_indptr))
    if len(rows) == 0:
        return 1.0
    d = np.linalg.norm(v[op.full_indices] - v[rows], axis=1)
    m = float(d.mean())
    return m if m > 0 else 1.0


def smooth_bilateral(
    vertices, faces, *, iterations=3, sigma_c=None, sigma_s=None, operator=None, pinned=None, boundary="curve"
) -> np.ndarray:
    """Bilateral mesh denoising (Fleishman, Drori & Cohen-Or 2003).

    Each iteration moves every vertex along its area-weighted normal ``n_i`` by
    ``d_i = sum_j Wc Ws h_j / sum_j Wc Ws`` over its 1-ring neighbours ``j``,
    where ``t = |x_j - x_i|``, ``h = n_i . (x_j - x_i)``,
    ``Wc = exp(-t^2 / (2 sigma_c^2))`` and ``Ws = exp(-h^2 / (2 sigma_s^2))``.
    The paper gathers neighbours within ``2 sigma_c``; the 1-ring used here is
    the usual mesh approximation (with the default ``sigma_c`` they coincide
    on a regular mesh). Normals are recomputed every iteration. Open-boundary
    vertices stay fixed (a rim has no normal to move along).

    Parameters
    ----------
    vertices : (n, 3) float
        World mm.
    faces : (m, 3) int
    iterations : int, default: 3
        In [0, 10000]. The filter is a normal-direction Laplacian: on a sphere
        of radius R each iteration also moves vertices in by about
        ``edge^2 / (2 R)``, so the paper uses few iterations.
    sigma_c : float, optional
        Spatial scale in mm, > 0; default the mean edge length.
    sigma_s : float, optional
        Range (height) scale in mm, > 0; default the standard deviation of the
        neighbour heights ``h`` on the input (the paper's choice, taken globally).
    operator, pinned, boundary
        As in :func:`smooth_laplacian` (the full 1-ring of the operator is used).

    Returns
    -------
    (n, 3) float64
    """
    name = "bilateral"
    sigma_c = SIGMA_C.validate(sigma_c, method=name)
    sigma_s = SIGMA_S.validate(sigma_s, method=name)
    v, it, op, pm = _prepare(vertices, faces, iterations, operator, pinned, name, boundary=boundary)
    f = np.asarray(faces, dtype=np.int64)
    x = v.copy()
    if it == 0 or len(f) == 0:
        return x
    indptr, indices = op.full_indptr, op.full_indices
    deg = np.diff(indptr)
    rows = np.repeat(np.arange(len(v)), deg)
    frozen = pm | op.boundary | (deg == 0)
    if sigma_c is None:
        sigma_c = _mean_edge_length(v, op)
    if sigma_s is None:
        nrm = _vertex_normals(v, f)
        h0 = np.einsum("ij,ij->i", nrm[rows], v[indices] - v[rows])
        s = float(np.std(h0)) if len(h0) else 0.0
        sigma_s = s if s > 0 else sigma_c
    inv_c = 1.0 / (2.0 * sigma_c**2)
    inv_s = 1.0 / (2.0 * sigma_s**2)
    move = ~frozen
    for _ in range(it):
        nrm = _vertex_normals(x, f)
        d = x[indices] - x[rows]
        t2 = np.einsum("ij,ij->i", d, d)
        h = np.einsum("ij,ij->i", nrm[rows], d)
        w = np.exp(-t2 * inv_c - h * h * inv_s)
        num = np.bincount(rows, weights=w * h, minlength=len(x))
        den = np.bincount(rows, weights=w, minlength=len(x))
        off = np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)
        off[~move] = 0.0
        x = x + nrm * off[:, None]
    return x


def _abs_mean_curvature(v: np.ndarray, f: np.ndarray, op: MeshOperator) -> np.ndarray:
    """|H| per vertex in 1/mm from the clamped cotangent Laplacian and barycentric areas.

    ``sum_j (cot a + cot b)/2 (x_j - x_i) = -2 H A_i n_i`` (A_i: a third of the
    incident face areas). Vertices with no area get 0.
    """
    indptr, indices = op.full_indptr, op.full_indices
    n = len(v)
    w = compute_cotangent_weights(v, f, indptr, indices)
    rows = np.repeat(np.arange(n), np.diff(indptr))
    lap = np.zeros((n, 3))
    d = v[indices] - v[rows]
    for k in range(3):
        lap[:, k] = np.bincount(rows, weights=w * d[:, k], minlength=n)
    area = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1) / 2
    a = np.zeros(n)
    for c in range(3):
        a += np.bincount(f[:, c], weights=area / 3.0, minlength=n)
    with np.errstate(divide="ignore", invalid="ignore"):
        h = np.linalg.norm(lap, axis=1) / (2.0 * a)
    h[~np.isfinite(h)] = 0.0
    return h


def curvature_step_scale(vertices, faces, *, operator=None, feature_percentile=90.0, strength=2.0) -> np.ndarray:
    """Per-vertex step multiplier in [0, 1] of :func:`smooth_curvature_adaptive`.

    |H| is estimated on a copy lightly pre-smoothed (2 Taubin iterations) so
    that noise does not count as a feature; ``H_ref`` is its
    ``feature_percentile``-th percentile; the multiplier is 1 where
    ``|H| <= H_ref`` and ``(H_ref / |H|) ** strength`` above.
    """
    v = as_vertices(vertices)
    f = np.asarray(faces, dtype=np.int64)
    op = _resolve_operator(v, f, operator, method="curvature_adaptive")
    pre = _kernels.run_laplacian_steps(
        v, op.indptr, op.indices, op.weights, np.ones(len(v)), _taubin_factors(0.5, -0.53, 2)
    )
    h = _abs_mean_curvature(pre, f, op)
    if not np.any(h > 0):
        return np.ones(len(v))
    href = float(np.percentile(h[h > 0], feature_percentile))
    with np.errstate(divide="ignore"):
        s = np.where(h > href, (href / np.where(h > 0, h, 1.0)) ** strength, 1.0)
    return np.clip(s, 0.0, 1.0)


def smooth_curvature_adaptive(
    vertices,
    faces,
    *,
    iterations=15,
    lam=0.5,
    mu=-0.53,
    feature_percentile=90.0,
    strength=2.0,
    operator=None,
    pinned=None,
    boundary="curve",
) -> np.ndarray:
    """Taubin smoothing that smooths less where |mean curvature| marks a real feature.

    The per-vertex step is scaled by :func:`curvature_step_scale`: vertices in
    the top ``100 - feature_percentile`` percent of |H| (estimated once, on a
    lightly pre-smoothed copy) move with a step reduced by
    ``(H_ref / |H|) ** strength``. ``strength = 0`` is plain Taubin.

    Parameters
    ----------
    vertices : (n, 3) float
        World mm.
    faces : (m, 3) int
    iterations, lam, mu, operator, pinned, boundary
        As in :func:`smooth_taubin`.
    feature_percentile : float, default: 90
        Percentile of |H| above which a vertex is a feature, in [50, 100]:
        100 minus the share of vertices expected on features (on a coarse
        cube, 24 % of vertices lie on edges and 70 spares them; with the
        default 90 they are barely spared).
    strength : float, default: 2
        Exponent of the step reduction, in [0, 10].

    Returns
    -------
    (n, 3) float64
    """
    name = "curvature_adaptive"
    lam, mu = taubin_pair(lam, mu, name)
    feature_percentile = FEATURE_PERCENTILE.validate(feature_percentile, method=name)
    strength = STRENGTH.validate(strength, method=name)
    v, it, op, pm = _prepare(vertices, faces, iterations, operator, pinned, name, boundary=boundary)
    if it == 0:
        return v.copy()
    scale = curvature_step_scale(v, faces, operator=op, feature_percentile=feature_percentile, strength=strength)
    scale[pm] = 0.0
    return _kernels.run_laplacian_steps(v, op.indptr, op.indices, op.weights, scale, _taubin_factors(lam, mu, it))


def smooth_hc_laplacian(
    vertices, faces, *, iterations=15, alpha=0.1, beta=0.5, operator=None, pinned=None, boundary="curve"
) -> np.ndarray:
    """HC-Laplacian smoothing (Vollmer, Mencl & Mueller 1999).

    Each iteration: ``p = W q`` (Laplacian step from the previous positions
    ``q``), ``b = p - (alpha o + (1 - alpha) q)`` (``o``: original positions),
    then ``p <- p - (beta b + (1 - beta) W b)``: the push back towards the
    original and previous positions that stops Laplacian shrinkage.

    Parameters
    ----------
    vertices : (n, 3) float
        World mm.
    faces : (m, 3) int
    iterations : int, default: 15
        In [0, 10000].
    alpha : float, default: 0.1
        Weight of the original positions, in [0, 1].
    beta : float, default: 0.5
        Weight of a vertex's own correction against its neighbours', in [0, 1].
    operator, pinned, boundary
        As in :func:`smooth_laplacian`.

    Returns
    -------
    (n, 3) float64
    """
    name = "hc_laplacian"
    alpha = ALPHA.validate(alpha, method=name)
    beta = BETA.validate(beta, method=name)
    v, it, op, pm = _prepare(vertices, faces, iterations, operator, pinned, name, boundary=boundary)
    frozen = _frozen(op, pm)
    o = v
    p = v.copy()
    for _ in range(it):
        q = p
        p = _kernels.average_neighbours(q, op.indptr, op.indices, op.weights)
        b = p - (alpha * o + (1.0 - alpha) * q)
        wb = _kernels.average_neighbours(b, op.indptr, op.indices, op.weights)
        p = p - (beta * b + (1.0 - beta) * wb)
        p[frozen] = v[frozen]
    return p


def smooth_windowed_sinc(
    vertices,
    faces,
    *,
    iterations=15,
    pass_band=0.1,
    window="nuttall",
    normalize=True,
    operator=None,
    pinned=None,
    boundary="curve",
) -> np.ndarray:
    """Windowed-sinc low-pass filter (Taubin, Zhang & Golub 1996), as VTK computes it.

    ``x_out = sum_i c_i T_i(I - K/2) x`` with ``K = I - W`` the umbrella
    operator, ``T_i`` Chebyshev polynomials evaluated by their recurrence and
    ``c_i`` from :func:`meshsmooth.smoothing.sinc.windowed_sinc_coefficients`. With ``normalize=True``
    (as VTK's ``NormalizeCoordinatesOn``) coordinates are first mapped to
    ``(x - centre) / diagonal`` of the bounding box: the filter's gain at zero
    frequency is not exactly 1, so the frame fixes what it scales about.
    Vertices that are pinned, fixed by the boundary policy or isolated keep
    their input position exactly (VTK lets its "fixed" points drift by that gain).

    Parameters
    ----------
    vertices : (n, 3) float
        World mm.
    faces : (m, 3) int
    iterations : int, default: 15
        Polynomial degree (neighbour averages), in [0, 10000].
    pass_band : float, default: 0.1
        In (0, 2]; smaller removes more. 3D Slicer's smoothing factor f maps to 10^(-4 f).
    window : {"nuttall", "hamming", "blackman", "hanning"}, default: "nuttall"
        Window of the sinc. Nuttall is vtkWindowedSincPolyDataFilter's default
        since VTK 9.1 (so what 3D Slicer runs, and PyVista's ``smooth_taubin``);
        VTK replaced Hamming, the filter's only window before, because it scales
        the output: at 15 iterations and pass band 0.1 Hamming's gain at zero
        frequency is 1.0023 (Nuttall's 1.0000), so the surface grows by 0.23 %
        about the bounding-box centre. Measured on the BraTS 2015 whole-tumour
        surfaces, Hamming against Nuttall: volume change +0.62 / +0.63 % against
        -0.01 / +0.00 %, Hausdorff distance to the input 0.80 / 0.76 mm against
        0.40 / 0.38 mm. Nuttall's transition band is wider (gain up to 0.82 above
        k = 0.5, Hamming's 0.29), so it removes less: curvature spread -26.3 /
        -20.5 % against -43.5 / -39.2 %.
    normalize : bool, default: True
        Filter in the normalised bounding-box frame (see above).
    operator, pinned, boundary
        As in :func:`smooth_laplacian`.

    Returns
    -------
    (n, 3) float64
    """
    name = "windowed_sinc"
    pass_band = PASS_BAND.validate(pass_band, method=name)
    window = WINDOW.validate(window, method=name)
    normalize = NORMALIZE.validate(normalize, method=name)
    v, it, op, pm = _prepare(vertices, faces, iterations, operator, pinned, name, boundary=boundary)
    if it == 0 or len(v) == 0:
        return v.copy()
    frozen = _frozen(op, pm)
    if normalize:
        lo, hi = v.min(axis=0), v.max(axis=0)
        center = (lo + hi) / 2.0
        length = float(np.linalg.norm(hi - lo)) or 1.0
    else:
        center, length = np.zeros(3), 1.0
    c = windowed_sinc_coefficients(it, pass_band, window)

    def avg(x):
        return _kernels.average_neighbours(x, op.indptr, op.indices, op.weights)

    x0 = (v - center) / length
    x1 = x0 + 0.5 * (avg(x0) - x0)
    out = c[0] * x0 + c[1] * x1
    for j in range(2, it + 1):
        # Chebyshev recurrence T_j = 2 (I - K/2) T_{j-1} - T_{j-2} with K x = x - W x.
        x2 = x1 + avg(x1) - x0
        out += c[j] * x2
        x0, x1 = x1, x2
    res = out * length + center
    res[frozen] = v[frozen]
    return res


# ============================================================================ dispatcher

SMOOTHING_METHODS: dict = {
    "laplacian": MethodSpec(
        "laplacian",
        smooth_laplacian,
        (ITERATIONS, LAM, WEIGHTS),
        "Laplacian smoothing (shrinks the surface)",
        "Laplacian umbrella operator",
    ),
    "taubin": MethodSpec(
        "taubin",
        smooth_taubin,
        (ITERATIONS, LAM, MU),
        "Taubin lambda|mu smoothing: low-pass without shrinkage",
        "Taubin 1995",
    ),
    "label_aware_taubin": MethodSpec(
        "label_aware_taubin",
        smooth_label_aware_taubin,
        (ITERATIONS, LAM, MU, W_CROSS, MODE),
        "Taubin smoothing that smooths along label borders, not across them",
        "semantic (label-aware) Taubin",
        requires=("vertex_labels",),
    ),
    "bilateral": MethodSpec(
        "bilateral",
        smooth_bilateral,
        (BILATERAL_ITERATIONS, SIGMA_C, SIGMA_S),
        "bilateral denoising along vertex normals (feature preserving)",
        "Fleishman, Drori & Cohen-Or 2003",
    ),
    "curvature_adaptive": MethodSpec(
        "curvature_adaptive",
        smooth_curvature_adaptive,
        (ITERATIONS, LAM, MU, FEATURE_PERCENTILE, STRENGTH),
        "Taubin smoothing that spares high-curvature features",
        "curvature-weighted Taubin",
    ),
    "hc_laplacian": MethodSpec(
        "hc_laplacian",
        smooth_hc_laplacian,
        (ITERATIONS, ALPHA, BETA),
        "HC-Laplacian: Laplacian with a push back that stops shrinkage",
        "Vollmer, Mencl & Mueller 1999",
    ),
    "windowed_sinc": MethodSpec(
        "windowed_sinc",
        smooth_windowed_sinc,
        (ITERATIONS, PASS_BAND, WINDOW, NORMALIZE),
        "windowed-sinc low-pass filter (VTK / 3D Slicer)",
        "Taubin, Zhang & Golub 1996",
    ),
}


def validate_params(method: str, params: dict | None = None, *, iterations=None) -> dict:
    """Check a method's parameters against its registry entry.

    Parameters
    ----------
    method : str
        A key of :data:`SMOOTHING_METHODS`.
    params : dict, optional
        Parameter values; missing ones take their defaults.
    iterations : int, optional
        Overrides ``params['iterations']``.

    Returns
    -------
    dict
        Every registered parameter, converted and range-checked.

    Raises
    ------
    ParameterError
        Unknown method or parameter name, or a value outside its range
        (the message names the valid range).
    """
    if method not in SMOOTHING_METHODS:
        raise ParameterError(f"unknown smoothing method {method!r}; expected one of {sorted(SMOOTHING_METHODS)}")
    spec = SMOOTHING_METHODS[method]
    params = dict(params or {})
    if iterations is not None:
        params["iterations"] = iterations
    names = {p.name for p in spec.params}
    unknown = sorted(set(params) - names - set(spec.requires))
    if unknown:
        raise ParameterError(f"{method}: unknown parameter(s) {unknown}; valid: {sorted(names)}")
    out = {}
    for p in spec.params:
        out[p.name] = p.validate(params.get(p.name, p.default), method=method)
    if "lam" in out and "mu" in out:
        check_taubin_pair(out["lam"], out["mu"], method)
    for r in spec.requires:
        if r in params:
            out[r] = params[r]
    return out


def smooth(
    vertices,
    faces,
    method: str = "taubin",
    iterations: int | None = 15,
    *,
    operator=None,
    pinned=None,
    boundary: str = "curve",
    **params,
) -> np.ndarray:
    """Smooth a surface with any method of :data:`SMOOTHING_METHODS`.

    Parameters
    ----------
    vertices : (n, 3) float
        Vertex positions in world mm (RAS); not modified.
    faces : (m, 3) int
    method : str, default: "taubin"
        A key of :data:`SMOOTHING_METHODS`.
    iterations : int or None, default: 15
        In [0, 10000]; see the module notes for what one iteration is. None
        takes the method's registered default (3 for ``bilateral``, whose
        every iteration also shrinks like a Laplacian step along the normal).
    operator : MeshOperator, optional
        Reused adjacency; see :func:`meshsmooth.smoothing.operators.build_operator`.
    pinned : (n,) bool or (k,) int, optional
        Vertices that never move.
    boundary : {"curve", "fixed", "free"}, default: "curve"
        Open-boundary policy when the operator is built here.
    **params
        The method's parameters (see its :class:`MethodSpec`), e.g. ``lam``,
        ``mu``, ``w_cross`` and ``vertex_labels`` for ``label_aware_taubin``.

    Returns
    -------
    (n, 3) float64
        New vertex positions.

    Raises
    ------
    ParameterError
        Unknown method or parameter, or a value out of range.

    Examples
    --------
    >>> import trimesh
    >>> m = trimesh.creation.icosphere(3)
    >>> out = smooth(m.vertices, m.faces, "taubin", 10, lam=0.5, mu=-0.53)
    >>> out.shape
    (642, 3)
    """
    checked = validate_params(method, params, iterations=iterations)
    spec = SMOOTHING_METHODS[method]
    for r in spec.requires:
        if r not in checked:
            raise ParameterError(f"{method}: the keyword argument {r!r} is required")
    return spec.function(vertices, faces, operator=operator, pinned=pinned, boundary=boundary, **checked)
