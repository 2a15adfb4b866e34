"""Reference handling: communication-failure (CF) detection, prediction and rejoin (Section 4.3).

Pure module. The node (or the closed-loop runner) feeds every leader message in::

    tracker = ReferenceTracker(config)
    tracker.on_pose(t, xy)              # /leader/pose, stamp t [s], position (2,) [m]
    tracker.on_preview(times, xys)      # /leader/preview, future stamps (M,) and positions (M, 2)
    R, lam, info = tracker.horizon(t_now, times, ee=(p, v))   # reference at the horizon times (Np,)

CF is declared when the newest received reference is older than ``cf_timeout`` on the given clock
(``t_now - t_newest > cf_timeout``) and cleared only after ``cf_clear_count`` fresh messages have
arrived again (hysteresis). ``lambda`` of Eq. (22) is 0 without CF (the leader's preview, linearly
interpolated, is used; horizon times past its end are extrapolated by the predictor) and 1 during a
CF. Since lambda is 0 or 1, Eq. (22) reduces to selecting the reference of the cost.

During a CF the last received preview is used first (it covers its own span of the outage
exactly); beyond its end the predictor (``predictor``, fitted once per outage: no new data arrive)
extrapolates, shifted to meet the preview's last point continuously (the shift decays with a 0.5 s
time constant). ``auto`` fits the history of ``predictor_history`` seconds plus that preview and
reports a trust bound (``predictor.FittedModel.bound``); ``info.bound`` is its value at the last
horizon time (0 inside the preview, NaN for predictors without a bound). The info says
``degraded`` -- the controller stops following the extrapolation and brings the arm to rest
(``mode='brake'``) until the link returns -- when the bound exceeds ``prediction_trust_max``, or
the CF has lasted longer than ``max_prediction_horizon`` (predictors without a bound) /
``trusted_prediction_horizon`` (with one, ``auto``).

Rejoin: when a CF clears with the end effector (``ee``: position and velocity, see
:func:`end_effector_state`) farther than ``rejoin_threshold`` from the reference, the horizon
reference becomes, until the two meet, the cubic Hermite curve from the EE's position and velocity
to the reference's position and velocity at the earliest meeting time T for which the cubic's peak
acceleration stays within ``rejoin_accel`` (replanned every step from the measured EE state):
the arm meets the reference at a future point of the preview (or of the prediction beyond it)
with the reference's velocity, instead of chasing r(t) with an error the QP weights at 1e6 / m^2.
Without ``ee`` (or ``rejoin: false``) the reference is r(t) as before.
"""
from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple

import numpy as np

from ffsm_nmpc_node.config import NmpcConfig
from ffsm_nmpc_node.predictor import PREDICTOR_CODES, FittedModel, fit_model

__all__ = ['ReferenceInfo', 'ReferenceTracker', 'end_effector_state', 'hermite_rejoin']

_JOIN_TAU = 0.5           # [s] time constant of the shift that joins the prediction to the preview
_REJOIN_T_MAX = 6.0       # [s] longest rejoin considered
_REFIT_S = 1.0            # [s] link up: an auto fit is reused for this much new data


class ReferenceInfo(NamedTuple):
    cf: bool                 # communication failure declared
    lambda_cf: float         # lambda of Eq. (22): 0 leader reference, 1 predicted
    predictor: int           # PREDICTOR_CODES value of the source of R (0: leader preview)
    cond_number: float       # condition number of the predictor's fit (nan if none)
    age: float               # t_now - stamp of the newest reference [s] (inf if none yet)
    degraded: bool           # CF too long / prediction not trusted, or no reference yet: brake
    cf_events: int           # CF events declared so far
    bound: float = math.nan  # predictor's trust bound at the last horizon time [m] (nan: none)
    rejoin: bool = False     # R is the rejoin cubic (after a CF)


def end_effector_state(model, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """EE position (2,) [m] and velocity (2,) [m/s] in ``world`` from q (3+n,), qd (3+n,)
    (velocity by a central difference of the forward kinematics along qd; any base motion)."""
    from ffsm_model.model import end_effector_position
    q = np.asarray(q, float)
    qd = np.asarray(qd, float)
    eps = 1e-6
    p = end_effector_position(model, q)
    v = (end_effector_position(model, q + eps * qd) - end_effector_position(model, q - eps * qd)) / (2 * eps)
    return p, v


def hermite_rejoin(p0, v0, target, t0: float, h: float, a_max: float,
                   t_max: float = _REJOIN_T_MAX) -> tuple[float, np.ndarray]:
    """Earliest meeting time of a cubic Hermite rejoin with peak acceleration <= ``a_max``.

    The cubic goes from (p0, v0) at t0 to (target(t0 + T), target'(t0 + T)); its acceleration is
    linear in time, so its peak is at an end: ``a(0) = (6 dp - T (4 v0 + 2 v1)) / T^2``, ``a(T) =
    (-6 dp + T (2 v0 + 4 v1)) / T^2``. T is searched on the grid h, 2h, .. t_max; if no T meets
    ``a_max``, the one with the smallest peak. ``target`` : times (K,) -> (K, 2) [m].

    Returns (T [s], coefficients (4, 2): c0 + c1 s + c2 s^2 + c3 s^3, s = t - t0 in [0, T]).
    """
    p0 = np.asarray(p0, float)
    v0 = np.asarray(v0, float)
    T = h * np.arange(1, int(t_max / h) + 1)
    dt = 0.5 * h
    pm, p1, pp = target(t0 + T - dt), target(t0 + T), target(t0 + T + dt)
    v1 = (pp - pm) / (2 * dt)
    dp = p1 - p0
    Tc = T[:, None]
    a0 = (6 * dp - Tc * (4 * v0 + 2 * v1)) / Tc ** 2
    a1 = (-6 * dp + Tc * (2 * v0 + 4 * v1)) / Tc ** 2
    peak = np.maximum(np.linalg.norm(a0, axis=1), np.linalg.norm(a1, axis=1))
    ok = np.flatnonzero(peak <= a_max)
    k = int(ok[0]) if ok.size else int(np.argmin(peak))
    Tk = float(T[k])
    c2 = (3 * dp[k] - Tk * (2 * v0 + v1[k])) / Tk ** 2
    c3 = (-2 * dp[k] + Tk * (v0 + v1[k])) / Tk ** 3
    return Tk, np.stack([p0, v0, c2, c3])


class ReferenceTracker:
    """CF state machine + reference buffer + prediction + rejoin (see module docstring)."""

    def __init__(self, config: NmpcConfig, buffer_len: int | None = None) -> None:
        self.config = config
        size = max(config.predictor_N, buffer_len or 0, 4)
        if config.predictor == 'auto':
            size = max(size, int(math.ceil(config.predictor_history / config.h)) + 1)
        self._t: deque[float] = deque(maxlen=size)
        self._r: deque[np.ndarray] = deque(maxlen=size)
        self._preview_t: np.ndarray | None = None
        self._preview_r: np.ndarray | None = None
        self.cf = False
        self.cf_events = 0
        self._fresh = 0
        self._model: FittedModel | None = None
        self._model_key: tuple | None = None
        self._trust_lost = False
        self._rejoin = False           # a CF has cleared: rejoin pending or active
        self._rejoin_active = False
        self.rejoins = 0
        self.rejected = {'non_finite': 0, 'out_of_order': 0}

    @property
    def newest_stamp(self) -> float:
        return self._t[-1] if self._t else -math.inf

    def on_pose(self, t: float, xy) -> bool:
        """Add a received reference sample; returns False (and counts) if rejected."""
        xy = np.asarray(xy, float).reshape(2)
        if not (math.isfinite(t) and np.all(np.isfinite(xy))):
            self.rejected['non_finite'] += 1
            return False
        if self._t and t <= self._t[-1]:
            self.rejected['out_of_order'] += 1
            return False
        self._t.append(float(t))
        self._r.append(xy)
        if self.cf:
            self._fresh += 1
        return True

    def on_preview(self, times, xys) -> bool:
        times = np.asarray(times, float).reshape(-1)
        xys = np.asarray(xys, float).reshape(-1, 2)
        if len(times) != len(xys) or len(times) == 0 or not (np.all(np.isfinite(times))
                                                             and np.all(np.isfinite(xys))):
            self.rejected['non_finite'] += 1
            return False
        if np.any(np.diff(times) <= 0):
            self.rejected['out_of_order'] += 1
            return False
        self._preview_t, self._preview_r = times, xys
        return True

    def _update_state(self, t_now: float) -> float:
        age = t_now - self.newest_stamp
        c = self.config
        if not self.cf and age > c.cf_timeout + 1e-9:        # (tolerance: stamps are sums of periods)
            self.cf = True
            self.cf_events += 1
            self._fresh = 0
            self._trust_lost = False
        elif self.cf and age <= c.cf_timeout + 1e-9 and self._fresh >= c.cf_clear_count:
            self.cf = False
            self._rejoin = c.rejoin
        return age

    def _preview(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The newest pose followed by the part of the last preview after it, or None."""
        if self._preview_t is None or not self._preview_t[-1] > self.newest_stamp:
            return None
        keep = self._preview_t > self.newest_stamp
        return (np.concatenate([[self.newest_stamp], self._preview_t[keep]]),
                np.vstack([self._r[-1][None, :], self._preview_r[keep]]))

    def _fitted(self) -> FittedModel:
        """The predictor fitted to the received data. During a CF it is fitted once (no new data
        arrive); with the link up (extrapolation past the preview's end, rejoin) a fit is reused
        until it is ``_REFIT_S`` seconds of data old (``auto`` costs tens of ms)."""
        c = self.config
        pv = self._preview_t[-1] if self._preview_t is not None else math.nan
        key = (self.newest_stamp, pv, len(self._t))
        stale = self._model is None or key != self._model_key
        if stale and not self.cf and self._model_key is not None and c.predictor == 'auto':
            stale = not (0.0 <= self.newest_stamp - self._model_key[0] < _REFIT_S)
        if stale:
            t = np.fromiter(self._t, float)
            r = np.array(self._r)
            if c.predictor == 'auto':
                prev = self._preview()
                if prev is not None:             # the preview is received data: fit it too
                    t = np.concatenate([t, prev[0][1:]])
                    r = np.vstack([r, prev[1][1:]])
                keep = t >= t[-1] - c.predictor_history - 1e-9
                t, r = t[keep], r[keep]
            self._model = fit_model(c.predictor, t, r, K=c.predictor_K, N=c.predictor_N,
                                    holdout=c.predictor_holdout)
            self._model_key = key
        return self._model

    def _reference(self, times: np.ndarray) -> tuple[np.ndarray, int, float, float]:
        """Best reference at ``times`` from the received data: the preview where it reaches, the
        predictor beyond (joined continuously). Returns (R, code, cond, bound at times[-1])."""
        prev = self._preview()
        if prev is None:
            m = self._fitted()
            b = m.bound(times[-1:])[0] if len(times) else math.nan
            return m.xy(times), m.code, m.cond, float(b)
        tp, rp = prev
        R = np.column_stack([np.interp(times, tp, rp[:, 0]), np.interp(times, tp, rp[:, 1])])
        beyond = times > tp[-1]
        if not np.any(beyond):
            return R, PREDICTOR_CODES['preview'], math.nan, 0.0
        m = self._fitted()
        shift = rp[-1] - m.xy(tp[-1:])[0]
        if not np.all(np.isfinite(shift)):
            shift = np.zeros(2)
        tb = times[beyond]
        R[beyond] = m.xy(tb) + shift * np.exp(-(tb - tp[-1]) / _JOIN_TAU)[:, None]
        return R, m.code, m.cond, float(m.bound(times[-1:])[0])

    def horizon(self, t_now: float, times, ee=None) -> tuple[np.ndarray, float, ReferenceInfo]:
        """Reference at ``times`` (M,) [s] -> ``(R (M, 2) [m], lambda, ReferenceInfo)``.

        ``ee`` : optional (position (2,) [m], velocity (2,) [m/s]) of the end effector, for the
        rejoin after a CF (module docstring); without it the reference is never rejoin-shaped.
        """
        times = np.asarray(times, float).reshape(-1)
        age = self._update_state(t_now)
        c = self.config
        if not self._t:
            return (np.zeros((len(times), 2)), 1.0,
                    ReferenceInfo(True, 1.0, PREDICTOR_CODES['none'], math.nan, math.inf, True, self.cf_events))
        if self.cf:
            self._rejoin = self._rejoin_active = False
            R, code, cond, bound = self._reference(times)
            trusted = c.predictor == 'auto' and math.isfinite(bound)
            if trusted and bound > c.prediction_trust_max:
                self._trust_lost = True          # latched until the link returns
            limit = c.trusted_prediction_horizon if trusted else c.max_prediction_horizon
            degraded = self._trust_lost or age > limit
            return R, 1.0, ReferenceInfo(True, 1.0, code, cond, age, degraded, self.cf_events, bound)
        R, code, cond, _ = self._reference(times)
        if code == PREDICTOR_CODES['preview']:
            code, cond = PREDICTOR_CODES['none'], math.nan
        rejoin = False
        if self._rejoin and ee is not None and len(times):
            R, rejoin = self._rejoin_shape(t_now, times, R, ee)
        return R, 0.0, ReferenceInfo(False, 0.0, code, cond, age, False, self.cf_events, math.nan,
                                     rejoin)

    def _rejoin_shape(self, t_now: float, times: np.ndarray, R: np.ndarray, ee) -> tuple[np.ndarray, bool]:
        c = self.config
        p0 = np.asarray(ee[0], float).reshape(2)
        v0 = np.asarray(ee[1], float).reshape(2)
        if not (np.all(np.isfinite(p0)) and np.all(np.isfinite(v0))):
            return R, False

        def target(s: np.ndarray) -> np.ndarray:
            return self._reference(np.asarray(s, float))[0]
        if not self._rejoin_active:
            if np.linalg.norm(p0 - target(np.array([t_now]))[0]) <= c.rejoin_threshold:
                self._rejoin = False             # close enough: no rejoin
                return R, False
            self._rejoin_active = True
            self.rejoins += 1
        T, coef = hermite_rejoin(p0, v0, target, t_now, c.h, c.rejoin_accel)
        if T <= c.h + 1e-9:                      # met
            self._rejoin = self._rejoin_active = False
            return R, False
        s = times - t_now
        inside = s < T
        sp = s[inside][:, None]
        R = R.copy()
        R[inside] = coef[0] + coef[1] * sp + coef[2] * sp ** 2 + coef[3] * sp ** 3
        return R, True
