"""Reference handling: communication-failure (CF) detection and predictor selection (Section 4.3).

Pure module. The node (or the closed-loop runner) feeds every leader message in::

    tracker = ReferenceTracker(config)
    tracker.on_pose(t, xy)              # /leader/pose, stamp t [s], position (2,) [m]
    tracker.on_preview(times, xys)      # /leader/preview, future stamps (M,) and positions (M, 2)
    R, lam, info = tracker.horizon(t_now, times)    # reference at the horizon times (Np,)

CF is declared when the newest received reference is older than ``cf_timeout`` on the given clock
(``t_now - t_newest > cf_timeout``) and cleared only after ``cf_clear_count`` fresh messages have
arrived again (hysteresis). ``lambda`` of Eq. (22) is 0 without CF (the leader's preview, linearly
interpolated, is used; horizon times past its end are extrapolated by the predictor) and 1 during a
CF (the predictor's extrapolation of the last ``predictor_N`` received poses). Since lambda is 0 or
1, Eq. (22) reduces to selecting the reference of the cost. When the CF has lasted longer than
``max_prediction_horizon`` the info says ``degraded``: the controller stops following the
extrapolation and brings the arm to rest (``mode='brake'``), until the link returns.
"""
from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple

import numpy as np

from ffsm_nmpc_node.config import NmpcConfig
from ffsm_nmpc_node.predictor import PREDICTOR_CODES, predict

__all__ = ['ReferenceInfo', 'ReferenceTracker']


class ReferenceInfo(NamedTuple):
    cf: bool                 # communication failure declared
    lambda_cf: float         # lambda of Eq. (22): 0 leader reference, 1 predicted
    predictor: int           # PREDICTOR_CODES value of the source of R (0: leader preview)
    cond_number: float       # condition number of the predictor's fit (nan if none)
    age: float               # t_now - stamp of the newest reference [s] (inf if none yet)
    degraded: bool           # CF longer than max_prediction_horizon, or no reference yet: brake
    cf_events: int           # CF events declared so far


class ReferenceTracker:
    """CF state machine + reference buffer (see module docstring)."""

    def __init__(self, config: NmpcConfig, buffer_len: int | None = None) -> None:
        self.config = config
        size = max(config.predictor_N, buffer_len or 0, 4)
        self._t: deque[float] = deque(maxlen=size)
        self._r: deque[np.ndarray] = deque(maxlen=size)
        self._preview_t: np.ndarray | None = None
        self._preview_r: np.ndarray | None = None
        self.cf = False
        self.cf_events = 0
        self._fresh = 0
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
        elif self.cf and age <= c.cf_timeout + 1e-9 and self._fresh >= c.cf_clear_count:
            self.cf = False
        return age

    def _predict(self, times: np.ndarray, kind: str):
        t = np.fromiter(self._t, float)
        r = np.array(self._r)
        n = self.config.predictor_N
        return predict(kind, t[-n:], r[-n:], times, self.config.predictor_K)

    def horizon(self, t_now: float, times) -> tuple[np.ndarray, float, ReferenceInfo]:
        """Reference at ``times`` (M,) [s] -> ``(R (M, 2) [m], lambda, ReferenceInfo)``."""
        times = np.asarray(times, float).reshape(-1)
        age = self._update_state(t_now)
        c = self.config
        if not self._t:
            return (np.zeros((len(times), 2)), 1.0,
                    ReferenceInfo(True, 1.0, PREDICTOR_CODES['none'], math.nan, math.inf, True, self.cf_events))
        if self.cf:
            p = self._predict(times, c.predictor)
            degraded = age > c.max_prediction_horizon
            return p.xy, 1.0, ReferenceInfo(True, 1.0, p.code, p.cond, age, degraded, self.cf_events)
        # link up: the leader's preview (with the newest pose in front), interpolated
        if self._preview_t is not None and self._preview_t[-1] > self.newest_stamp:
            keep = self._preview_t > self.newest_stamp
            tp = np.concatenate([[self.newest_stamp], self._preview_t[keep]])
            rp = np.vstack([self._r[-1][None, :], self._preview_r[keep]])
            R = np.column_stack([np.interp(times, tp, rp[:, 0]), np.interp(times, tp, rp[:, 1])])
            beyond = times > tp[-1]
            if np.any(beyond):
                R[beyond] = self._predict(times[beyond], c.predictor).xy
            return R, 0.0, ReferenceInfo(False, 0.0, PREDICTOR_CODES['none'], math.nan, age, False,
                                         self.cf_events)
        p = self._predict(times, c.predictor)
        return p.xy, 0.0, ReferenceInfo(False, 0.0, p.code, p.cond, age, False, self.cf_events)
