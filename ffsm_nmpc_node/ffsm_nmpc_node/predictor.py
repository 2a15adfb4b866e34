"""Reference predictors used during a communication failure (Section 4.3), pure numpy.

- ``hold``: the last received sample, held (the baseline).
- ``poly``: the paper's predictor. Per axis, a degree-K polynomial (Eq. 23) on the last N samples
  from the normal equations (Eq. 24, right-hand side ``sum r_i tau_i^j``, NOTES.md) solved by
  Cramer's rule (Eq. 25). Time is shifted and scaled to the fit window, ``tau = (t - t_1) /
  (t_N - t_1)`` in [0, 1]: with raw seconds the normal matrix is numerically singular for K >= 3.
  The condition number of the normal matrix is computed and reported.
- ``circle``: a model-based fit (constant turn rate about a fixed centre), our addition. An
  algebraic (Kasa) least-squares circle through the samples gives centre and radius; the unwrapped
  polar angle about that centre is fitted by a straight line (constant angular rate). The
  prediction is exact for a reference moving uniformly on a circle and stays bounded for any
  horizon (a polynomial diverges like ``t^K``). When the samples are nearly collinear (radius over
  ``max_radius`` or an ill-conditioned fit) it falls back to a straight line (poly, K = 1).
- ``cv`` / ``ca``: constant velocity / constant acceleration (a degree 1 / 2 polynomial by least
  squares on the newest ``short_window`` seconds).
- ``conic``: the direct least-squares ellipse (Fitzgibbon's fit in the stable form of Halir and
  Flusser) and a constant rate of the eccentric anomaly: exact on ``c + Rot [a cos(w t + p), b
  sin(w t + p)]`` (circles included).
- ``harmonic``: ``c + a cos(w t) + b sin(w t)`` with one rate for both axes (7 parameters): exact
  on any ellipse traversed harmonically in time (circles included); steadier than ``conic`` and
  the per-axis Fourier fit on a short noisy arc.
- ``lissajous``: ``x`` at rate ``p w0``, ``y`` at ``q w0`` (coprime p, q <= 4, not both 1), each
  ``c + a cos + b sin``, one fundamental w0 (7 parameters): exact on closed Lissajous curves and
  figure-eights (1 : 2); the fast axis fixes the rate of the slow one, which on a short history
  covers a fraction of its period (the per-axis ``fourier`` fit is loose there under noise).
- ``fourier``: a truncated Fourier series in time per axis, each axis with its own fundamental
  (grid search and golden-section refinement of the frequency, the coefficients by least squares),
  one or two harmonics: exact on circles, ellipses, Lissajous curves and figure-eights.
- ``auto``: model selection (:func:`select_model`) among all of the above: each candidate is fitted
  on the older part of the history and scored on the newest ``holdout`` seconds (the out-of-sample
  residual, extrapolated to a 2 s lead with each model's error-growth order); the simplest
  candidate within 15 % of the best wins and is refitted on all samples. Every fit is a Huber-weighted least-squares fit (one reweighting pass: pose noise and
  glitches), and ``auto`` also reports a *trust bound* growing with the extrapolation time (the
  noise level plus the held-out residual grown quadratically, see :class:`FittedModel`).

Every predictor returns ``Prediction(xy (M, 2), cond, code, bound (M,))``; ``bound`` [m] is NaN for
the kinds that give none (all but ``auto``).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ffsm_interfaces.step_info import PREDICTOR_CODES  # the predictor column of /nmpc/step_info

__all__ = ['Prediction', 'FittedModel', 'normal_equations', 'cramer_solve', 'fit_polynomial',
           'predict', 'predict_hold', 'predict_poly', 'predict_circle', 'fit_model', 'select_model',
           'PREDICTOR_CODES', 'PREDICTOR_KINDS', 'AUTO_CANDIDATES', 'error_growth']

PREDICTOR_KINDS = ('auto', 'poly', 'circle', 'conic', 'harmonic', 'lissajous', 'fourier', 'cv', 'ca', 'hold')

_MAX_POLY_COND = 1e14     # normal matrix beyond this: the fit is rounding noise, use a lower degree


class Prediction(NamedTuple):
    xy: np.ndarray        # (M, 2) predicted reference [m]
    cond: float           # condition number of the fit (nan for hold)
    code: int             # PREDICTOR_CODES value
    bound: np.ndarray | None = None   # (M,) trust bound [m] (``auto`` only; None otherwise)


def normal_equations(tau: np.ndarray, r: np.ndarray, K: int) -> tuple[np.ndarray, np.ndarray]:
    """Normal equations of Eq. (24) for a degree-K fit.

    Parameters
    ----------
    tau : (N,) sample times (scaled); r : (N, d) samples (one column per axis).

    Returns
    -------
    M : (K+1, K+1) with ``M[i, j] = sum tau^(i+j)``; b : (K+1, d) with ``b[j] = sum r tau^j``.
    """
    V = tau[:, None] ** np.arange(K + 1)[None, :]              # Vandermonde (N, K+1)
    return V.T @ V, V.T @ r


def cramer_solve(M: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cramer's rule (Eq. 25): ``a_i = det(M_i) / det(M)``, M_i = M with column i replaced by b.

    M : (m, m); b : (m, d). Returns (m, d). All determinants in one batched call.
    """
    m = M.shape[0]
    d = b.shape[1]
    Mi = np.broadcast_to(M, (d, m, m, m)).copy()               # [axis, i, row, col]
    idx = np.arange(m)
    Mi[:, idx, :, idx] = b.T[None, :, :]                        # [i, axis, row]: column i <- b
    return (np.linalg.det(Mi) / np.linalg.det(M)).T


def fit_polynomial(t: np.ndarray, r: np.ndarray, K: int) -> tuple[np.ndarray, float, float, float]:
    """Fit per axis; returns (coefficients (K+1, d) in scaled time, t0, scale, cond(M))."""
    t = np.asarray(t, float)
    t0 = float(t[0])
    span = float(t[-1] - t[0])
    scale = span if span > 0 else 1.0
    tau = (t - t0) / scale
    M, b = normal_equations(tau, np.asarray(r, float), K)
    cond = float(np.linalg.cond(M))
    # Cramer's rule on the Jacobi-equilibrated system (D M D)(D^-1 a) = D b, D = diag(M)^-1/2:
    # the same solution, about half the rounding error
    d = 1.0 / np.sqrt(np.diag(M))
    return cramer_solve(M * d[:, None] * d[None, :], b * d[:, None]) * d[:, None], t0, scale, cond


def predict_hold(t: np.ndarray, r: np.ndarray, t_query: np.ndarray) -> Prediction:
    return Prediction(np.broadcast_to(np.asarray(r, float)[-1], (len(t_query), 2)).copy(),
                      float('nan'), PREDICTOR_CODES['hold'])


def predict_poly(t: np.ndarray, r: np.ndarray, t_query: np.ndarray, K: int) -> Prediction:
    """The paper's polynomial predictor (degree reduced to ``len(t) - 1`` if fewer samples)."""
    K = int(min(K, len(t) - 1))
    while K >= 1 and t[-1] > t[0]:
        with np.errstate(all='ignore'):
            coef, t0, scale, cond = fit_polynomial(t, r, K)
            tq = (np.asarray(t_query, float) - t0) / scale
            xy = (tq[:, None] ** np.arange(K + 1)[None, :]) @ coef
        # samples clustered at fewer than K + 1 distinct times make M (numerically) singular:
        # Cramer's rule then gives NaN/Inf; lower the degree instead (down to hold)
        if np.isfinite(cond) and cond < _MAX_POLY_COND and np.all(np.isfinite(xy)):
            return Prediction(xy, cond, PREDICTOR_CODES['poly'])
        K -= 1
    return predict_hold(t, r, t_query)


def predict_circle(t: np.ndarray, r: np.ndarray, t_query: np.ndarray,
                   max_radius: float = 100.0, max_cond: float = 1e12) -> Prediction:
    """Constant-turn-rate prediction from a least-squares circle and a linear angle fit."""
    t = np.asarray(t, float)
    r = np.asarray(r, float)
    if len(t) < 4 or t[-1] <= t[0]:
        return predict_poly(t, r, t_query, 1)
    # centre the data for conditioning
    mu = r.mean(axis=0)
    x, y = (r - mu).T
    span = max(float(np.ptp(r, axis=0).max()), 1e-12)
    xs, ys = x / span, y / span
    # Kasa fit: xs^2 + ys^2 + D xs + E ys + F = 0
    A = np.column_stack([xs, ys, np.ones_like(xs)])
    rhs = -(xs * xs + ys * ys)
    AtA = A.T @ A
    cond = float(np.linalg.cond(AtA))
    if not np.isfinite(cond) or cond > max_cond:
        p = predict_poly(t, r, t_query, 1)
        return Prediction(p.xy, cond, PREDICTOR_CODES['circle_line_fallback'])
    D, E, F = np.linalg.solve(AtA, A.T @ rhs)
    cx, cy = -D / 2, -E / 2
    rad2 = cx * cx + cy * cy - F
    rad = float(np.sqrt(max(rad2, 0.0))) * span
    if not np.isfinite(rad) or rad > max_radius or rad2 <= 0:
        p = predict_poly(t, r, t_query, 1)
        return Prediction(p.xy, cond, PREDICTOR_CODES['circle_line_fallback'])
    centre = mu + span * np.array([cx, cy])
    ang = np.unwrap(np.arctan2(r[:, 1] - centre[1], r[:, 0] - centre[0]))
    tau = (t - t[-1]) / (t[-1] - t[0])
    w, phi_end = np.polyfit(tau, ang, 1)                       # angle at t[-1] and rate (scaled)
    radius_fit = np.linalg.norm(r - centre, axis=1).mean()
    tq = (np.asarray(t_query, float) - t[-1]) / (t[-1] - t[0])
    phi = phi_end + w * tq
    xy = centre + radius_fit * np.column_stack([np.cos(phi), np.sin(phi)])
    return Prediction(xy, cond, PREDICTOR_CODES['circle'])



# ----------------------------------------------------------------------------- model-selecting predictor
#
# Every model below is fitted by weighted least squares to samples t (n,) [s], r (n, 2) [m] with
# weights w (n,) and returns a function ``tq (M,) [s] -> (M, 2) [m]``, or None when the samples do
# not determine it. ``_robust`` adds one Huber reweighting pass.

_HUBER_K = 2.0             # Huber threshold in units of the robust residual scale (1.4826 x MAD)
_MIN_SPAN = 1e-6           # [s] samples spanning less than this determine no rate
_MAX_FIT_POINTS = 240      # long-window fits use at most this many samples (evenly thinned)
_SELECT_TOL = 0.15         # the simplest candidate within 15 % of the best held-out residual wins
_SELECT_ATOL = 1e-6       # [m] ... and within 1 um (noise-free data: rounding differences)
_OMEGA_GRID = np.geomspace(0.05, 8.0, 120)    # [rad/s] candidate fundamentals of the Fourier fit
_MIN_ARC = math.pi / 2     # [rad] a per-axis Fourier fit: the slowest rate has a quarter period over the span
_MIN_ARC_SHARED = math.pi / 4   # [rad] ``harmonic`` (one rate from both axes of a 2-D arc): an eighth
_SELECT_LEAD = 2.0         # [s] candidates are ranked by their error extrapolated to this lead
AUTO_CANDIDATES = ('cv', 'ca', 'circle', 'harmonic', 'conic', 'lissajous', 'fourier1', 'fourier2', 'poly')
"""Candidates of ``auto`` in order of complexity (``fourierM``: M harmonics)."""


def error_growth(name: str, K: int = 5) -> int:
    """Order ``p`` of the growth of a candidate's extrapolation error with the lead ``d``, ``e ~ d^p``.

    A degree-k polynomial in time (cv: 1, ca: 2, the paper's poly: K) leaves out the term of degree
    k + 1 of the reference's Taylor series: its error grows like ``d^(k+1)``. The constant-rate
    periodic models (circle, conic, Fourier) are bounded; a rate error ``dw`` shifts the phase by
    ``dw d``: their error grows linearly (until it saturates at the path's size)."""
    if name in ('cv', 'ca'):
        return 2 if name == 'cv' else 3
    if name == 'poly':
        return int(K) + 1
    return 1


def _wlstsq(A: np.ndarray, b: np.ndarray, w: np.ndarray | None) -> np.ndarray:
    """Weighted least squares ``min sum_i w_i |A_i x - b_i|^2`` (columns scaled for conditioning)."""
    if w is not None:
        s = np.sqrt(w)
        A = A * s[:, None]
        b = b * (s[:, None] if b.ndim == 2 else s)
    cs = np.linalg.norm(A, axis=0)
    cs[~(cs > 0)] = 1.0
    x = np.linalg.lstsq(A / cs, b, rcond=None)[0]
    return x / (cs[:, None] if x.ndim == 2 else cs)


def _huber_weights(res: np.ndarray) -> np.ndarray:
    """Huber weights (n,) from the residual norms (n,) [m]."""
    scale = 1.4826 * float(np.median(np.abs(res - np.median(res))))
    scale = max(scale, 1e-9 * (1.0 + float(np.max(np.abs(res)))), 1e-12)
    a = np.abs(res) / (_HUBER_K * scale)
    return np.where(a <= 1.0, 1.0, 1.0 / np.maximum(a, 1.0))


def _line_model(t, r, w, K):
    """Per-axis degree-K polynomial in shifted, scaled time by weighted least squares."""
    K = int(min(K, len(t) - 1))
    if K < 0 or (K > 0 and not t[-1] - t[0] > _MIN_SPAN):
        return None
    t_end, scale = float(t[-1]), max(float(t[-1] - t[0]), _MIN_SPAN)
    coef = _wlstsq(((t - t_end) / scale)[:, None] ** np.arange(K + 1), r, w)
    return lambda tq: (((np.asarray(tq, float) - t_end) / scale)[:, None] ** np.arange(K + 1)) @ coef


def _angle_model(t, r, w, centre, V, axes):
    """Points on the ellipse ``centre + V diag(axes) [cos E, sin E]``: E(t) fitted by a line."""
    u = ((r - centre) @ V) / axes
    ang = np.unwrap(np.arctan2(u[:, 1], u[:, 0]))
    t_end, scale = float(t[-1]), max(float(t[-1] - t[0]), _MIN_SPAN)
    c0, c1 = _wlstsq(np.column_stack([np.ones_like(t), (t - t_end) / scale]), ang, w)

    def f(tq):
        phi = c0 + c1 * (np.asarray(tq, float) - t_end) / scale
        return centre + (np.column_stack([np.cos(phi), np.sin(phi)]) * axes) @ V.T
    return f


def _normalised(r, w):
    mu = np.average(r, axis=0, weights=w)
    span = float(np.ptp(r, axis=0).max())
    return mu, span


def _circle_model(t, r, w):
    """Weighted Kasa circle + constant turn rate; None if (nearly) collinear."""
    if len(t) < 4 or not t[-1] - t[0] > _MIN_SPAN:
        return None
    mu, span = _normalised(r, w)
    if not span > 0:
        return None
    xs, ys = ((r - mu) / span).T
    D, E, F = _wlstsq(np.column_stack([xs, ys, np.ones_like(xs)]), -(xs * xs + ys * ys), w)
    rad2 = D * D / 4 + E * E / 4 - F
    if not (np.isfinite(rad2) and 0 < rad2 < 1e4):          # radius > 100 x the data span: a line
        return None
    centre = mu + span * np.array([-D / 2, -E / 2])
    rad = float(np.sqrt(np.average(np.sum((r - centre) ** 2, axis=1), weights=w)))
    return _angle_model(t, r, w, centre, np.eye(2), np.array([rad, rad]))


def _conic_model(t, r, w):
    """Direct least-squares ellipse + constant rate of the eccentric anomaly; None if the best
    conic is no (reasonable) ellipse."""
    if len(t) < 6 or not t[-1] - t[0] > _MIN_SPAN:
        return None
    mu, span = _normalised(r, w)
    if not span > 0:
        return None
    x, y = ((r - mu) / span).T
    s = np.sqrt(w)[:, None]
    D1 = np.column_stack([x * x, x * y, y * y]) * s
    D2 = np.column_stack([x, y, np.ones_like(x)]) * s
    S1, S2, S3 = D1.T @ D1, D1.T @ D2, D2.T @ D2
    if not np.linalg.cond(S3) < 1e12:
        return None
    T = -np.linalg.solve(S3, S2.T)
    M = S1 + S2 @ T
    M = np.array([M[2] / 2, -M[1], M[0] / 2])                 # C1^-1 M (ellipse constraint matrix)
    _, vec = np.linalg.eig(M)
    vec = np.real(vec)
    ok = 4 * vec[0] * vec[2] - vec[1] ** 2 > 0
    if np.sum(ok) != 1:
        return None
    A, B, C = vec[:, ok][:, 0]
    Dd, Ee, Ff = T @ vec[:, ok][:, 0]
    Qm = np.array([[A, B / 2], [B / 2, C]])
    c0 = np.linalg.solve(2 * Qm, [-Dd, -Ee])
    F0 = Ff + 0.5 * (Dd * c0[0] + Ee * c0[1])
    lam, V = np.linalg.eigh(Qm)
    ax2 = -F0 / lam
    if not (np.all(np.isfinite(ax2)) and np.all(ax2 > 0)) or ax2.max() > 400 * ax2.min() \
            or ax2.max() > 1e4:
        return None                                           # hyperbola / very thin / huge
    return _angle_model(t, r, w, mu + span * c0, V, span * np.sqrt(ax2))


def _fourier_design(om: float, s: np.ndarray, harmonics: int) -> np.ndarray:
    cols = [np.ones_like(s)]
    for m in range(1, harmonics + 1):
        cols += [np.cos(m * om * s), np.sin(m * om * s)]
    return np.column_stack(cols)


def _fourier_axis(s, x, w, harmonics, span):
    return _fourier_fit(s, x[:, None], w, harmonics, span)


def _grid_residuals(A: np.ndarray, w: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Weighted least squares of x (n, d) on each design A[g] (G, n, p) of a rate grid, through
    the normal equations: the weighted residual sum of squares (G, d). Batched matmuls (BLAS): a
    fifth of the cost of the einsum contractions they replaced (the rate grid was most of the
    ``auto`` selection's time); only the grid's argmin, the bracket of the golden-section search,
    comes from here."""
    AwT = (A * w[None, :, None]).transpose(0, 2, 1)                             # (G, p, n)
    c = np.linalg.solve(AwT @ A + 1e-12 * np.eye(A.shape[2]), AwT @ x)           # (G, p, d)
    return (((A @ c) - x[None]) ** 2).transpose(0, 2, 1) @ w                    # (G, d)


def _fourier_fit(s, x, w, harmonics, span, min_arc=_MIN_ARC):
    """``x(s) = c + sum_m a_m cos(m w s) + b_m sin(m w s)``, x (n, d) (every column with the same
    fundamental w): w by a grid search and a golden-section refinement of the least-squares
    residual. Returns (coefficients (p, d), w) or None."""
    def cost(om):
        A = _fourier_design(om, s, harmonics)
        c = _wlstsq(A, x, w)
        return float(np.sum(w[:, None] * (A @ c - x) ** 2)), c
    # the data must cover at least a quarter of the slowest period (else: a polynomial trend)
    grid = _OMEGA_GRID[_OMEGA_GRID * span >= min_arc]
    if grid.size < 3:
        return None
    # the grid in one batch: residual of each normal-equation solve (G, p, p)
    m = np.arange(1, harmonics + 1)
    arg = grid[:, None, None] * m[None, None, :] * s[None, :, None]          # (G, n, H)
    A = np.concatenate([np.ones(arg.shape[:2] + (1,)), np.cos(arg), np.sin(arg)], axis=2)
    k = int(np.argmin(_grid_residuals(A, w, x).sum(axis=1)))
    # golden section on the grid's bracket: bracket / 1.6e4, relative accuracy of w ~ 3e-6
    om = _golden(lambda o: cost(o)[0], grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)])
    return cost(om)[1], om


def _fourier_model(t, r, w, harmonics, span=None):
    """Truncated Fourier series in time, each axis with its own fundamental. ``span`` [s]: the
    lowest fundamental searched covers a quarter period over this (default: the samples' span)."""
    if len(t) < 4 * harmonics + 4 or not t[-1] - t[0] > _MIN_SPAN:
        return None
    t_end = float(t[-1])
    span = float(t[-1] - t[0]) if span is None else float(span)
    fits = [_fourier_axis(t - t_end, r[:, j], w, harmonics, span) for j in range(2)]
    if fits[0] is None or fits[1] is None:
        return None

    def f(tq):
        s = np.asarray(tq, float) - t_end
        return np.column_stack([_fourier_design(om, s, harmonics) @ c[:, 0] for c, om in fits])
    return f


_RATIO_MAX = 4             # ``lissajous``: axis rates n_x w0, n_y w0 with coprime 1 <= n_x, n_y <= 4
_RATIOS = tuple((p, q) for p in range(1, _RATIO_MAX + 1) for q in range(1, _RATIO_MAX + 1)
                if math.gcd(p, q) == 1 and (p, q) != (1, 1))      # (1, 1) is ``harmonic``
_RATIO_TOL = 0.15          # per-axis rate ratio within 15 % of p / q: the pair is tried
_RATIO_BRACKET = 0.05      # the shared rate is searched within 5 % around the per-axis estimates


def _golden(fun, lo: float, hi: float, iters: int = 20) -> float:
    """Golden-section minimum of ``fun`` on [lo, hi] (bracket / 1.6e4 after 20 steps)."""
    g = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = hi - g * (hi - lo), lo + g * (hi - lo)
    fa, fb = fun(a), fun(b)
    for _ in range(iters):
        if fa < fb:
            hi, b, fb = b, a, fa
            a = hi - g * (hi - lo)
            fa = fun(a)
        else:
            lo, a, fa = a, b, fb
            b = lo + g * (hi - lo)
            fb = fun(b)
    return 0.5 * (lo + hi)


def _sine_fit(om: float, s: np.ndarray, x: np.ndarray, w: np.ndarray) -> tuple[float, np.ndarray]:
    """``x ~ c + a cos(om s) + b sin(om s)`` by weighted least squares (3 x 3 normal equations):
    (weighted residual sum of squares, coefficients (3,))."""
    A = _fourier_design(om, s, 1)
    Aw = A * w[:, None]
    c = np.linalg.solve(Aw.T @ A + 1e-12 * np.eye(3), Aw.T @ x)
    return float(np.sum(w * (A @ c - x) ** 2)), c


def _axis_rates(s, x, w, span):
    """The rate of each column of x (n, 2) fitted alone (as ``fourier1``: grid and golden section),
    one batch for both columns (the grid's normal matrices depend on the weights only). None for a
    column whose best rate is the slowest one searched (it covers too little of its period)."""
    grid = _OMEGA_GRID[_OMEGA_GRID * span >= _MIN_ARC]
    if grid.size < 3:
        return [None, None]
    arg = grid[:, None] * s[None, :]                                             # (G, n)
    A = np.stack([np.ones_like(arg), np.cos(arg), np.sin(arg)], axis=2)          # (G, n, 3)
    res = _grid_residuals(A, w, x)
    out = []
    for j in range(2):
        k = int(np.argmin(res[:, j]))
        lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
        om = _golden(lambda o: _sine_fit(o, s, x[:, j], w)[0], lo, hi)
        out.append(None if om <= grid[0] * (1.0 + 1e-4) else om)
    return out


def _lissajous_model(t, r, w, span=None, hint=None):
    """``x = cx + ax cos(p w0 t) + bx sin(p w0 t)``, ``y = cy + ay cos(q w0 t) + by sin(q w0 t)``
    with coprime integers p, q <= ``_RATIO_MAX`` (not both 1: that is ``harmonic``) and ONE
    fundamental w0 for both axes, 7 parameters: any closed Lissajous curve (figure-eights: 1 : 2).
    The per-axis Fourier fit (``fourier1``, a rate per axis) determines the rate of an axis only
    from that axis: on a short history the slow axis covers a fraction of its period and its rate
    (hence its prediction) is loose under noise; here the fast axis fixes it. The ratio: the pairs
    p / q within ``_RATIO_TOL`` of the ratio of the per-axis rates (an axis whose rate the samples
    do not determine: every pair that makes it the slower one), w0 by a golden-section search of
    the summed residual around the per-axis estimates; the pair with the least residual.
    ``hint``: ((p, q), w0) of a previous fit to the same samples (the Huber refit): only that pair,
    w0 searched around it. The returned function carries its ``hint``."""
    if len(t) < 8 or not t[-1] - t[0] > _MIN_SPAN:
        return None
    t_end = float(t[-1])
    s = t - t_end
    span = float(t[-1] - t[0]) if span is None else float(span)

    def cost(om0, n):
        fits = [_sine_fit(n[j] * om0, s, r[:, j], w) for j in range(2)]
        return fits[0][0] + fits[1][0], [fits[0][1], fits[1][1]]

    tries = []
    if hint is not None:
        n, om0 = hint
        tries.append((n, om0 * (1.0 - _RATIO_BRACKET), om0 * (1.0 + _RATIO_BRACKET)))
    else:
        oms = _axis_rates(s, r, w, span)
        if oms[0] is None and oms[1] is None:
            return None
        for n in _RATIOS:
            seeds = [oms[j] / n[j] for j in range(2) if oms[j] is not None]
            if len(seeds) == 2:
                if abs(seeds[1] / seeds[0] - 1.0) > _RATIO_TOL:
                    continue
            elif n[0 if oms[0] is not None else 1] <= n[1 if oms[0] is not None else 0]:
                continue                 # the undetermined axis must be the slower one
            tries.append((n, min(seeds) * (1.0 - _RATIO_BRACKET), max(seeds) * (1.0 + _RATIO_BRACKET)))
    best = None
    for n, lo, hi in tries:
        om0 = _golden(lambda o: cost(o, n)[0], lo, hi)
        f0, cs = cost(om0, n)
        if best is None or f0 < best[0]:
            best = (f0, om0, n, cs)
    if best is None:
        return None
    _, om0, n, cs = best

    def f(tq):
        sq = np.asarray(tq, float) - t_end
        return np.column_stack([_fourier_design(n[j] * om0, sq, 1) @ cs[j] for j in range(2)])
    f.hint = (n, om0)
    return f


def _harmonic_model(t, r, w, span=None):
    """``c + a cos(w t) + b sin(w t)`` with vectors c, a, b (2,) and one rate w for both axes: any
    ellipse (circles included, any orientation) traversed by a harmonic motion in time, 7
    parameters (the per-axis Fourier fit has a rate per axis, 8, and is looser under noise on a
    short arc). Both axes of the arc determine the one rate: it is searched down to rates whose
    period the samples cover an eighth of (``_MIN_ARC_SHARED``; a quarter for the per-axis fits) --
    a slow ellipse early in a run (2.6 s of history at 0.32 rad/s: 0.82 rad) is then still found."""
    if len(t) < 8 or not t[-1] - t[0] > _MIN_SPAN:
        return None
    t_end = float(t[-1])
    span = float(t[-1] - t[0]) if span is None else float(span)
    fit = _fourier_fit(t - t_end, r, w, 1, span, _MIN_ARC_SHARED)
    if fit is None:
        return None
    c, om = fit
    return lambda tq: _fourier_design(om, np.asarray(tq, float) - t_end, 1) @ c


def _fit(name: str, t: np.ndarray, r: np.ndarray, w: np.ndarray, K: int, span=None):
    if name == 'cv':
        return _line_model(t, r, w, 1)
    if name == 'ca':
        return _line_model(t, r, w, 2)
    if name == 'circle':
        return _circle_model(t, r, w)
    if name == 'conic':
        return _conic_model(t, r, w)
    if name == 'harmonic':
        return _harmonic_model(t, r, w, span)
    if name == 'lissajous':
        return _lissajous_model(t, r, w, span)
    if name.startswith('fourier'):
        return _fourier_model(t, r, w, int(name[7:] or 1), span)
    if name == 'poly':       # the paper's Cramer fit (unweighted, as in the paper)
        return lambda tq: predict_poly(t, r, np.asarray(tq, float), K).xy
    raise ValueError(f'unknown model {name!r}')


def _robust(name: str, t: np.ndarray, r: np.ndarray, K: int, span=None):
    """Fit, then refit once with Huber weights from the residuals (``poly``: the plain fit).
    ``span``: the Fourier fits' frequency range as for samples spanning this long (see
    :func:`_fourier_model`)."""
    ones = np.ones(len(t))
    try:
        with np.errstate(all='ignore'):
            f = _fit(name, t, r, ones, K, span)
            if f is None or name == 'poly':
                return f
            res = np.linalg.norm(f(t) - r, axis=1)
            if not np.all(np.isfinite(res)):
                return None
            if name == 'lissajous':     # the Huber refit: the same ratio, w0 near the first fit's
                f2 = _lissajous_model(t, r, _huber_weights(res), span, f.hint)
            else:
                f2 = _fit(name, t, r, _huber_weights(res), K, span)
    except (np.linalg.LinAlgError, ValueError, FloatingPointError):
        return None
    return f2 if f2 is not None else f


def _window(name: str, t: np.ndarray, N: int, short_window: float) -> slice:
    """The samples each model is fitted to: the paper's last N for ``poly``, the newest
    ``short_window`` / 2.5 ``short_window`` seconds for ``cv`` / ``ca``, all for the others."""
    n = len(t)
    if name == 'poly':
        return slice(max(n - N, 0), n)
    if name in ('cv', 'ca'):
        span = short_window * (1.0 if name == 'cv' else 2.5)
        i = int(np.searchsorted(t, t[-1] - span - 1e-9))
        return slice(min(i, max(n - (2 if name == 'cv' else 3), 0)), n)
    return slice(0, n)


def _thin(t: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """At most _MAX_FIT_POINTS samples, evenly strided, the newest always kept."""
    stride = -(-len(t) // _MAX_FIT_POINTS)
    if stride <= 1:
        return t, r
    idx = np.arange(len(t) - 1, -1, -stride)[::-1]
    return t[idx], r[idx]


class FittedModel:
    """A fitted predictor: ``xy(tq)`` (M, 2) [m] and the trust bound ``bound(tq)`` (M,) [m].

    ``bound(tq) = 2 sigma + e_out ((tq - t_end) / holdout)^p`` for tq after the last sample
    ``t_end`` (``2 sigma`` before): sigma is the RMS residual of the final fit (the noise level),
    e_out the out-of-sample error beyond noise (``sqrt(max(e^2 - sigma^2, 0))``, e the RMS error of
    the holdout fit over the newest third of the holdout), grown with the extrapolation time with
    the model's own order ``p = growth`` (:func:`error_growth`: 1 for the periodic models, whose
    error is a phase drift, k + 1 for a degree-k polynomial). The holdout fit had ``holdout``
    seconds less data than the final one, so its error over-states the final fit's. NaN when no
    holdout was scored (every kind except ``auto``).
    """

    def __init__(self, name: str, code: int, f, cond: float, t_end: float, sigma: float = math.nan,
                 e_out: float = math.nan, holdout: float = math.nan,
                 scores: dict[str, float] | None = None, growth: int = 2,
                 lead_scores: dict[str, float] | None = None) -> None:
        self.name, self.code, self._f, self.cond, self.t_end = name, code, f, cond, t_end
        self.sigma, self.e_out, self.holdout, self.growth = sigma, e_out, holdout, growth
        self.scores = scores or {}
        self.lead_scores = lead_scores or {}

    def xy(self, tq) -> np.ndarray:
        tq = np.asarray(tq, float).reshape(-1)
        with np.errstate(all='ignore'):
            out = np.asarray(self._f(tq), float).reshape(len(tq), 2)
        return out

    def bound(self, tq) -> np.ndarray:
        tq = np.asarray(tq, float).reshape(-1)
        if not (math.isfinite(self.sigma) and math.isfinite(self.e_out) and self.holdout > 0):
            return np.full(len(tq), math.nan)
        d = np.maximum(tq - self.t_end, 0.0) / self.holdout
        return 2.0 * self.sigma + self.e_out * d ** self.growth

    def prediction(self, tq) -> Prediction:
        return Prediction(self.xy(tq), self.cond, self.code, self.bound(tq))


def _hold_model(t: np.ndarray, r: np.ndarray) -> FittedModel:
    last = np.asarray(r, float)[-1].copy()
    return FittedModel('hold', PREDICTOR_CODES['hold'],
                       lambda tq: np.broadcast_to(last, (len(tq), 2)).copy(), math.nan, float(t[-1]))


def fit_model(kind: str, t: np.ndarray, r: np.ndarray, K: int = 5, N: int = 40,
              short_window: float = 0.2, holdout: float = 1.0) -> FittedModel:
    """Fit predictor ``kind`` (``PREDICTOR_KINDS``) to the samples t (n,) [s], r (n, 2) [m].

    ``poly`` / ``circle`` / ``hold`` are exactly :func:`predict_poly` / :func:`predict_circle` /
    :func:`predict_hold` on the last N samples; ``auto`` is :func:`select_model`. A model that the
    samples do not determine falls back to hold (its code says so).
    """
    t = np.asarray(t, float).reshape(-1)
    r = np.asarray(r, float).reshape(-1, 2)
    if len(t) == 0:
        raise ValueError('no samples to predict from')
    if kind == 'auto':
        return select_model(t, r, K=K, N=N, short_window=short_window, holdout=holdout)
    if kind in ('poly', 'circle', 'hold'):
        tn, rn = t[-N:], r[-N:]
        fn = {'poly': lambda tq: predict_poly(tn, rn, tq, K),
              'circle': lambda tq: predict_circle(tn, rn, tq),
              'hold': lambda tq: predict_hold(tn, rn, tq)}[kind]
        p0 = fn(np.array([t[-1]]))
        return FittedModel(kind, p0.code, lambda tq: fn(tq).xy, p0.cond, float(t[-1]))
    name = 'fourier2' if kind == 'fourier' else kind
    if name not in AUTO_CANDIDATES:
        raise ValueError(f'unknown predictor {kind!r}')
    sl = _window(name, t, N, short_window)
    tt, rr = _thin(t[sl], r[sl])
    f = _robust(name, tt, rr, K)
    if f is None or not np.all(np.isfinite(f(np.array([t[-1]])))):
        return _hold_model(t, r)
    return FittedModel(name, PREDICTOR_CODES[name.rstrip('12')], f, math.nan, float(t[-1]))


def select_model(t: np.ndarray, r: np.ndarray, K: int = 5, N: int = 40, short_window: float = 0.2,
                 holdout: float = 1.0, candidates: tuple[str, ...] = AUTO_CANDIDATES) -> FittedModel:
    """Model selection by out-of-sample residual (the ``auto`` predictor).

    The newest ``V = min(holdout, span / 4)`` seconds of the samples are held out; every candidate
    is fitted (Huber-weighted least squares, its own window, see ``_window``) on the samples before
    them and its prediction compared with the held-out samples: ``scores`` (RMS over the holdout)
    and the RMS ``e`` over its newest third (lead about V). A CF lasts seconds, far longer than V
    (0.5 s with 2 s of history): the candidates are ranked by that error extrapolated to the lead
    ``L = max(_SELECT_LEAD, V)`` with each model's own growth order p (:func:`error_growth`),
    ``lead_scores = e (L / V)^p`` -- a polynomial that matches the held-out half second (and would
    diverge like ``d^3`` for ``ca``) loses to a periodic model that is a little worse there. The
    simplest candidate (order of ``candidates``) whose lead score is within ``_SELECT_TOL`` of the
    best is refitted on all samples. Fewer than 8 samples before the holdout: constant velocity, no
    bound.
    """
    t = np.asarray(t, float).reshape(-1)
    r = np.asarray(r, float).reshape(-1, 2)
    span = float(t[-1] - t[0]) if len(t) else 0.0
    V = min(holdout, 0.25 * span)
    split = int(np.searchsorted(t, t[-1] - V + 1e-9)) if V > 0 else len(t)
    if split < 8 or len(t) - split < 2:
        m = fit_model('cv', t, r, K, N, short_window)
        return m if m.name == 'cv' else _hold_model(t, r)
    t_old, r_old = t[:split], r[:split]
    t_new, r_new = t[split:], r[split:]
    third = t_new >= t_new[-1] - V / 3 - 1e-9
    scores: dict[str, float] = {}
    tail: dict[str, float] = {}
    for name in candidates:
        sl = _window(name, t_old, N, short_window)
        tt, rr = _thin(t_old[sl], r_old[sl])
        # the same model family as the final fit: the Fourier frequencies of the full span
        f = _robust(name, tt, rr, K, span)
        e = np.linalg.norm(f(t_new) - r_new, axis=1) if f is not None else np.array([np.inf])
        ok = np.all(np.isfinite(e))
        scores[name] = float(np.sqrt(np.mean(e ** 2))) if ok else math.inf
        tail[name] = float(np.sqrt(np.mean(e[third] ** 2))) if ok else math.inf
    lead = max(_SELECT_LEAD, V)
    lead_scores = {c: tail[c] * (lead / V) ** error_growth(c, K) for c in candidates}
    best = min(lead_scores.values())
    order = [c for c in candidates if lead_scores[c] <= (1.0 + _SELECT_TOL) * best + _SELECT_ATOL]
    for name in order:
        sl = _window(name, t, N, short_window)
        tt, rr = _thin(t[sl], r[sl])
        f = _robust(name, tt, rr, K)
        if f is None:
            continue
        with np.errstate(all='ignore'):
            res = np.linalg.norm(f(tt) - rr, axis=1)
        if not np.all(np.isfinite(res)) or not np.all(np.isfinite(f(np.array([t[-1]])))):
            continue
        sigma = float(np.sqrt(np.mean(res ** 2)))
        e_out = math.sqrt(max(tail[name] ** 2 - sigma ** 2, 0.0))
        cond = math.nan
        if name == 'poly':
            cond = predict_poly(t[sl], r[sl], np.array([t[-1]]), K).cond
        return FittedModel(name, PREDICTOR_CODES[name.rstrip('12')], f, cond, float(t[-1]),
                           sigma, e_out, V, scores, error_growth(name, K), lead_scores)
    return _hold_model(t, r)


def predict(kind: str, t: np.ndarray, r: np.ndarray, t_query: np.ndarray, K: int = 5) -> Prediction:
    """Predict at ``t_query`` (M,) [s] with predictor ``kind`` (``PREDICTOR_KINDS``) from all the
    samples t (n,) [s], r (n, 2) [m] (``poly`` / ``circle`` / ``hold`` / ``auto`` see the module
    docstring; ``N`` is the number of samples given)."""
    if len(t) == 0:
        raise ValueError('no samples to predict from')
    t_query = np.asarray(t_query, float)
    if kind == 'hold':
        return predict_hold(t, r, t_query)
    if kind == 'poly':
        return predict_poly(t, r, t_query, K)
    if kind == 'circle':
        return predict_circle(t, r, t_query)
    if kind in PREDICTOR_KINDS:
        return fit_model(kind, t, r, K, N=len(t)).prediction(t_query)
    raise ValueError(f'unknown predictor {kind!r}')
