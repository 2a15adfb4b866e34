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

Fit ahead (``ReferenceTracker(config, background=True)``, the node's choice): ``auto``'s model
selection costs tens of ms (85-93 ms on 8 s of history), which inside one control step would hold
a realtime controller for several periods at each outage. Since the preview covers the first part
of the outage, the fit is started on a worker thread when the CF is declared and waited for only at
the first horizon that reaches past the preview; it is the same fit of the same data, so the
reference is identical with and without it (tests/test_predictor.py), in lockstep too.

Rejoin (``rejoin``, off by default: measured no better than the chase, docs/cf_measurement.md): when
a CF clears after a brake (or with the end effector, ``ee``: position and velocity, see
:func:`end_effector_state`, farther than ``rejoin_threshold`` from the reference), the reference is
re-timed along the leader's own path (:meth:`ReferenceTracker.path`: the received poses, the
reference the outage was bridged with inside its gap, the preview / prediction beyond): from the
path point nearest the arm (path time tau0, searched from ``_SEARCH_BACK`` before the outage to the
end of the preview) and the arm's path rate, the minimum-time time-scaling ``s(t)``
(:func:`catch_up`, ``|s''| <= rejoin_accel / max path speed``, ``0 <= s' <= rejoin_speed``) until
``s(t) = t``; R = path(s(times)), planned once, after it r(t) exactly. The re-timed reference stays
on the path; the controller (dampers included) is unchanged. Without ``ee`` (or ``rejoin: false``)
the reference is r(t).
"""
from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple

import numpy as np

from ffsm_nmpc_node.config import NmpcConfig
from ffsm_nmpc_node.predictor import FittedModel, fit_model
from ffsm_interfaces.step_info import PREDICTOR_CODES

__all__ = ['CatchUp', 'ReferenceInfo', 'ReferenceTracker', 'catch_up', 'end_effector_state']

_JOIN_TAU = 0.5           # [s] time constant of the shift that joins the prediction to the preview
_PATH_KEEP = 12.0         # [s] received reference kept for the rejoin's path
_SEARCH_BACK = 1.0        # [s] the arm's nearest path point is searched from this before the outage
_SEARCH_TIE = 0.01        # [m] local minima this close to the nearest: the one with the least lag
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
    rejoin: bool = False     # R is the re-timed path (rejoin after a CF)


def end_effector_state(model, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """EE position (2,) [m] and velocity (2,) [m/s] in ``world`` from q (3+n,), qd (3+n,)
    (velocity by a central difference of the forward kinematics along qd; any base motion). The
    three kinematics evaluations are one batched call: the same numbers as three single ones (the
    kinematics is elementwise along the batch), a third of the cost."""
    from ffsm_model.model import end_effector_position
    q = np.asarray(q, float)
    qd = np.asarray(qd, float)
    eps = 1e-6
    p, hi, lo = end_effector_position(model, np.stack([q, q + eps * qd, q - eps * qd]))
    return p, (hi - lo) / (2 * eps)


class CatchUp(NamedTuple):
    """Minimum-time time-scaling ``s(t)`` of a path (see :func:`catch_up`)."""
    t0: float        # start [s]
    sign: float      # +1: lag L = t - s decreases first (the arm is behind), -1: mirrored
    x0: float        # mirrored initial lag [s]
    v0: float        # mirrored initial lag rate
    a: float         # |L''| bound [1/s]
    vc: float        # mirrored cruise (or switching) lag rate (< 0)
    t1: float        # end of the first bang [s after t0]
    t2: float        # end of the cruise
    T: float         # catch-up time: s(t) = t for t >= t0 + T

    def lag(self, t) -> tuple[np.ndarray, np.ndarray]:
        """Lag ``L = t - s`` and its rate ``1 - s'`` at times ``t`` (M,)."""
        u = np.clip(np.asarray(t, float).reshape(-1) - self.t0, 0.0, None)
        a, v0, vc, t1, t2 = self.a, self.v0, self.vc, self.t1, self.t2
        x1 = self.x0 + v0 * t1 - 0.5 * a * t1 ** 2
        x2 = x1 + vc * (t2 - t1)
        u1, u2, u3 = np.minimum(u, t1), np.clip(u - t1, 0.0, t2 - t1), np.clip(u - t2, 0.0, self.T - t2)
        x = np.where(u < t1, self.x0 + v0 * u1 - 0.5 * a * u1 ** 2,
                     np.where(u < t2, x1 + vc * u2, x2 + vc * u3 + 0.5 * a * u3 ** 2))
        v = np.where(u < t1, v0 - a * u1, np.where(u < t2, vc, vc + a * u3))
        done = u >= self.T
        return self.sign * np.where(done, 0.0, x), self.sign * np.where(done, 0.0, v)

    def s(self, t) -> np.ndarray:
        """Path time ``s(t)`` [s] at times ``t`` (M,) (``= t`` once caught up)."""
        t = np.asarray(t, float).reshape(-1)
        return t - self.lag(t)[0]


def catch_up(t0: float, lag0: float, rate0: float, accel: float, rate_max: float) -> CatchUp:
    """Minimum-time re-timing ``s(t)`` of a path that starts at path time ``s(t0) = t0 - lag0`` with
    path rate ``s'(t0) = rate0`` and reaches ``s(t) = t`` (``s' = 1``) under ``|s''| <= accel``
    [1/s] and ``0 <= s' <= rate_max`` (``rate_max > 1``).

    The lag ``L = t - s`` is a double integrator (``L'' = -s''``) driven to ``(0, 0)`` in minimum
    time with ``L'`` in ``[1 - rate_max, 1]``: bang-bang with one switch, or with a cruise at the
    rate bound between the two bangs. Behind (``L`` above the switching curve ``L + L'|L'| / (2 a)
    = 0``): ``s''`` is ``+accel`` first; ahead: ``-accel`` (mirrored: ``L -> -L``).
    """
    if not (accel > 0 and rate_max > 1 and math.isfinite(lag0) and math.isfinite(rate0)):
        raise ValueError(f'catch_up: need accel > 0, rate_max > 1, finite lag / rate '
                         f'(accel {accel}, rate_max {rate_max}, lag {lag0}, rate {rate0})')
    v = 1.0 - min(max(rate0, 0.0), rate_max)
    x = float(lag0)
    sign = 1.0 if x + v * abs(v) / (2 * accel) >= 0.0 else -1.0
    x, v = sign * x, sign * v
    w = rate_max - 1.0 if sign > 0 else 1.0      # |bound| on the mirrored lag rate, on the negative side
    if x == 0.0 and v == 0.0:
        return CatchUp(t0, sign, 0.0, 0.0, accel, 0.0, 0.0, 0.0, 0.0)
    vs = -math.sqrt(max(accel * x + 0.5 * v * v, 0.0))
    if -vs <= w:
        t1 = (v - vs) / accel
        return CatchUp(t0, sign, x, v, accel, vs, t1, t1, t1 - vs / accel)
    t1 = (v + w) / accel
    cruise = (x + (v * v - 2.0 * w * w) / (2.0 * accel)) / w
    return CatchUp(t0, sign, x, v, accel, -w, t1, t1 + cruise, t1 + cruise + w / accel)


class ReferenceTracker:
    """CF state machine + reference buffer + prediction + rejoin (see module docstring)."""

    def __init__(self, config: NmpcConfig, buffer_len: int | None = None, background: bool = False) -> None:
        """``background``: an outage's predictor fit (``auto``: tens of ms) starts on a worker
        thread when the CF is declared, while the last preview still covers the horizon, and is
        waited for only when the horizon first reaches past it (module docstring, "Fit ahead").
        The fitted model is the same either way (same data, same code): only when it is computed
        differs, never what the controller is given."""
        self.config = config
        self._pool = None
        if background:
            from concurrent.futures import ThreadPoolExecutor
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix='predictor-fit')
        self._ahead: tuple[tuple, object] | None = None   # (key, Future) of the fit started ahead
        self.fits_ahead = 0                               # fits taken from the worker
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
        self._plan: CatchUp | None = None
        self._hist_t: deque[float] = deque(maxlen=int(math.ceil(_PATH_KEEP / config.h)) + 1)
        self._hist_r: deque[np.ndarray] = deque(maxlen=self._hist_t.maxlen)
        self._cf_t_last: float | None = None   # newest stamp when the last CF was declared
        self._gap = None                # (preview, fitted model) the CF's reference came from
        self._cf_degraded = False       # the last CF braked
        self.rejoins = 0
        self.last_plan: CatchUp | None = None
        self.rejected = {'non_finite': 0, 'out_of_order': 0}

    def reconfigure(self, config: NmpcConfig) -> None:
        """Use ``config`` from the next call on (live changes: the CF timeout, the predictor choice,
        trust and rejoin settings). The received history is kept; a switch to ``auto`` enlarges the
        buffer to its history window (older samples than the buffer held are not recovered)."""
        size = max(config.predictor_N, self._t.maxlen or 0, 4)
        if config.predictor == 'auto':
            size = max(size, int(math.ceil(config.predictor_history / config.h)) + 1)
        if size != self._t.maxlen:
            self._t, self._r = deque(self._t, maxlen=size), deque(self._r, maxlen=size)
        if config.predictor != self.config.predictor:
            self._model, self._model_key = None, None      # refit with the new model family
        self._ahead = None                                  # a fit started ahead used the old settings
        self.config = config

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
        self._hist_t.append(float(t))
        self._hist_r.append(xy)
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
            self._cf_t_last = self.newest_stamp
            self._gap = None
            self._cf_degraded = False
            self._rejoin, self._plan = False, None
        elif self.cf and age <= c.cf_timeout + 1e-9 and self._fresh >= c.cf_clear_count:
            self.cf = False
            self._rejoin, self._plan = c.rejoin, None
        return age

    def _preview(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The newest pose followed by the part of the last preview after it, or None."""
        if self._preview_t is None or not self._preview_t[-1] > self.newest_stamp:
            return None
        keep = self._preview_t > self.newest_stamp
        return (np.concatenate([[self.newest_stamp], self._preview_t[keep]]),
                np.vstack([self._r[-1][None, :], self._preview_r[keep]]))

    def _fit_key(self) -> tuple:
        pv = self._preview_t[-1] if self._preview_t is not None else math.nan
        return (self.newest_stamp, pv, len(self._t))

    def _fit_data(self) -> tuple[np.ndarray, np.ndarray]:
        """The samples a fit is made from: the received poses, and for ``auto`` the preview after
        them (received data too), the newest ``predictor_history`` seconds."""
        c = self.config
        t = np.fromiter(self._t, float)
        r = np.array(self._r)
        if c.predictor == 'auto':
            prev = self._preview()
            if prev is not None:             # the preview is received data: fit it too
                t = np.concatenate([t, prev[0][1:]])
                r = np.vstack([r, prev[1][1:]])
            keep = t >= t[-1] - c.predictor_history - 1e-9
            t, r = t[keep], r[keep]
        return t, r

    def _fit(self, t: np.ndarray, r: np.ndarray) -> FittedModel:
        c = self.config
        return fit_model(c.predictor, t, r, K=c.predictor_K, N=c.predictor_N, holdout=c.predictor_holdout)

    def _fit_ahead(self) -> None:
        """Start the fit of the current data on the worker (once per key)."""
        key = self._fit_key()
        if self._pool is None or (self._model is not None and key == self._model_key) or (
                self._ahead is not None and self._ahead[0] == key):
            return
        c = self.config                  # the settings of now (a live change meanwhile: a new fit)
        self._ahead = (key, self._pool.submit(fit_model, c.predictor, *self._fit_data(), K=c.predictor_K,
                                              N=c.predictor_N, holdout=c.predictor_holdout))

    def _fitted(self) -> FittedModel:
        """The predictor fitted to the received data. During a CF it is fitted once (no new data
        arrive); with the link up (extrapolation past the preview's end, rejoin) a fit is reused
        until it is ``_REFIT_S`` seconds of data old (``auto`` costs tens of ms). A fit started
        ahead on the same data is waited for instead of computed again."""
        c = self.config
        key = self._fit_key()
        stale = self._model is None or key != self._model_key
        if stale and not self.cf and self._model_key is not None and c.predictor == 'auto':
            stale = not (0.0 <= self.newest_stamp - self._model_key[0] < _REFIT_S)
        if stale:
            ahead, self._ahead = self._ahead, None
            if ahead is not None and ahead[0] == key:
                self._model = ahead[1].result()
                self.fits_ahead += 1
            else:
                self._model = self._fit(*self._fit_data())
            self._model_key = key
        return self._model

    def _gap_model(self):
        """A function returning the model fitted to the data as they are now: at once, or (fit
        ahead) the worker's result, waited for at the first call."""
        if self._ahead is None:
            m = self._fitted()
            return lambda: m
        key, fut = self._ahead
        box: list[FittedModel] = []

        def model() -> FittedModel:
            if not box:
                box.append(self._fitted() if self._fit_key() == key else fut.result())
            return box[0]
        return model

    def close(self) -> None:
        """Stop the worker thread (``background``); a pending fit is finished first."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def _reference(self, times: np.ndarray, source=None) -> tuple[np.ndarray, int, float, float]:
        """Best reference at ``times`` from the received data: the preview where it reaches, the
        predictor beyond (joined continuously). Returns (R, code, cond, bound at times[-1]).
        ``source``: (preview, fitted model) to use instead of the current ones."""
        if source is None:
            prev, fitted = self._preview(), self._fitted
        else:
            prev, fitted = source[0], source[1]
        if prev is None:
            m = fitted()
            b = m.bound(times[-1:])[0] if len(times) else math.nan
            return m.xy(times), m.code, m.cond, float(b)
        tp, rp = prev
        R = np.column_stack([np.interp(times, tp, rp[:, 0]), np.interp(times, tp, rp[:, 1])])
        beyond = times > tp[-1]
        if not np.any(beyond):
            return R, PREDICTOR_CODES['preview'], math.nan, 0.0
        m = fitted()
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
        if not self._t:
            # nothing received yet (start, restart): hold the arm (degraded: brake) without entering
            # the CF state, whose hysteresis would delay tracking by cf_clear_count messages once
            # the leader is heard. lambda stays 0: no outage was detected and nothing is predicted
            # (a 1 here made the evaluation count a 0 s "CF" at the start of realtime runs, whose
            # first state comes before the leader's first pose)
            return (np.zeros((len(times), 2)), 0.0,
                    ReferenceInfo(False, 0.0, PREDICTOR_CODES['none'], math.nan, math.inf, True, self.cf_events))
        age = self._update_state(t_now)
        c = self.config
        if self.cf:
            if self._gap is None and self._cf_t_last == self.newest_stamp:
                # what the outage is bridged with: its preview and the fit of the data at its
                # start (fitted now, or on the worker and resolved at its first use)
                self._fit_ahead()
                self._gap = (self._preview(), self._gap_model())
            R, code, cond, bound = self._reference(times)
            trusted = c.predictor == 'auto' and math.isfinite(bound)
            if trusted and bound > c.prediction_trust_max:
                self._trust_lost = True          # latched until the link returns
            limit = c.trusted_prediction_horizon if trusted else c.max_prediction_horizon
            degraded = self._trust_lost or age > limit
            self._cf_degraded |= degraded
            return R, 1.0, ReferenceInfo(True, 1.0, code, cond, age, degraded, self.cf_events, bound)
        R, code, cond, _ = self._reference(times)
        if code == PREDICTOR_CODES['preview']:
            code, cond = PREDICTOR_CODES['none'], math.nan
        rejoin = False
        if self._rejoin and ee is not None and len(times):
            R, rejoin = self._rejoin_shape(t_now, times, R, ee)
        return R, 0.0, ReferenceInfo(False, 0.0, code, cond, age, False, self.cf_events, math.nan,
                                     rejoin)

    def path(self, tau) -> np.ndarray:
        """The leader's path at path times ``tau`` (M,) -> (M, 2) [m], for the rejoin: the received
        poses (linearly interpolated, the last ``_PATH_KEEP`` s), the reference beyond the newest
        (preview, then prediction), and inside the last outage's gap the reference the outage was
        bridged with (its preview and prediction), shifted by a smoothstep from zero at the gap's
        start to the first pose received after it (continuous at both ends)."""
        tau = np.asarray(tau, float).reshape(-1)
        out = np.empty((len(tau), 2))
        if not self._hist_t:
            out[:] = np.nan
            return out
        t = np.fromiter(self._hist_t, float)
        r = np.array(self._hist_r)
        hi = tau > t[-1]
        if np.any(hi):
            out[hi] = self._reference(tau[hi])[0]
        lo = ~hi
        out[lo] = np.column_stack([np.interp(tau[lo], t, r[:, 0]), np.interp(tau[lo], t, r[:, 1])])
        tb = self._cf_t_last
        if self._gap is not None and tb is not None:
            i = int(np.searchsorted(t, tb, side='right'))
            if i < len(t):
                ta, ra = t[i], r[i]
                g = (tau > tb) & (tau < ta)
                if np.any(g):
                    G = self._reference(np.append(tau[g], ta), self._gap)[0]
                    w = np.clip((tau[g] - tb) / (ta - tb), 0.0, 1.0)
                    w = w * w * (3.0 - 2.0 * w)
                    out[g] = G[:-1] + w[:, None] * (ra - G[-1])
        return out

    def _plan_rejoin(self, t_now: float, p0: np.ndarray, v0: np.ndarray) -> CatchUp | None:
        """Where on the path the arm is and the minimum-time re-timing from there (module
        docstring); None when the arm is on the reference already."""
        c = self.config
        err = float(np.linalg.norm(p0 - self._reference(np.array([t_now]))[0][0]))
        if not (self._cf_degraded or err > c.rejoin_threshold):
            return None
        start = (self._cf_t_last if self._cf_t_last is not None else t_now) - _SEARCH_BACK
        dt = 0.25 * c.h
        grid = np.arange(start, t_now + c.Np * c.h + 0.5 * dt, dt)
        P = self.path(grid)
        d = np.linalg.norm(P - p0, axis=1)
        if not np.all(np.isfinite(d)):
            return None
        dd = np.concatenate([[np.inf], d, [np.inf]])
        minima = np.flatnonzero((dd[1:-1] <= dd[:-2]) & (dd[1:-1] <= dd[2:]))
        minima = minima[d[minima] <= d.min() + _SEARCH_TIE]
        k = int(minima[np.argmin(np.abs(t_now - grid[minima]))])
        dP = np.gradient(P, dt, axis=0)                     # path velocity d rho / d tau [m/s]
        speed = np.linalg.norm(dP, axis=1)
        sp0 = max(float(speed[k]), 1e-9)
        rate0 = float(np.dot(v0, dP[k])) / sp0 ** 2
        alpha = c.rejoin_accel / max(float(speed[k:].max()), 1e-9)
        plan = catch_up(t_now, t_now - float(grid[k]), rate0, alpha, c.rejoin_speed)
        return plan if plan.T > c.h else None

    def _rejoin_shape(self, t_now: float, times: np.ndarray, R: np.ndarray, ee) -> tuple[np.ndarray, bool]:
        p0 = np.asarray(ee[0], float).reshape(2)
        v0 = np.asarray(ee[1], float).reshape(2)
        if self._plan is None:
            if not (np.all(np.isfinite(p0)) and np.all(np.isfinite(v0))):
                return R, False
            self._plan = self._plan_rejoin(t_now, p0, v0)
            if self._plan is None:
                self._rejoin = False
                return R, False
            self.rejoins += 1
            self.last_plan = self._plan
        if t_now >= self._plan.t0 + self._plan.T - 1e-9:      # caught up: s(t) = t from here
            self._rejoin, self._plan = False, None
            return R, False
        s = self._plan.s(times)
        return self.path(s), True
