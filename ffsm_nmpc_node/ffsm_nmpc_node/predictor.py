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

Every predictor returns ``Prediction(xy (M, 2), cond, code)``.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ['Prediction', 'normal_equations', 'cramer_solve', 'fit_polynomial', 'predict',
           'predict_hold', 'predict_poly', 'predict_circle', 'PREDICTOR_CODES']

PREDICTOR_CODES = {'none': 0, 'hold': 1, 'poly': 2, 'circle': 3, 'circle_line_fallback': 4}
"""``predictor`` column of /nmpc/step_info: 0 = leader reference in use (no CF)."""

_MAX_POLY_COND = 1e14     # normal matrix beyond this: the fit is rounding noise, use a lower degree


class Prediction(NamedTuple):
    xy: np.ndarray        # (M, 2) predicted reference [m]
    cond: float           # condition number of the fit (nan for hold)
    code: int             # PREDICTOR_CODES value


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


def predict(kind: str, t: np.ndarray, r: np.ndarray, t_query: np.ndarray, K: int = 5) -> Prediction:
    """Dispatch on ``kind`` in ``('poly', 'circle', 'hold')``."""
    if len(t) == 0:
        raise ValueError('no samples to predict from')
    if kind == 'hold':
        return predict_hold(t, r, t_query)
    if kind == 'poly':
        return predict_poly(t, r, t_query, K)
    if kind == 'circle':
        return predict_circle(t, r, t_query)
    raise ValueError(f'unknown predictor {kind!r}')
