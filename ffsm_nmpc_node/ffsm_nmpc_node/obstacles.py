"""Obstacle tracking for the controller (pure numpy).

The controller receives obstacles as rows ``[x, y, vx, vy, radius]`` in ``world`` [m, m/s]. The
tracker keeps the last known state of each obstacle (rows matched by index, as published) and,
at any time, returns them extrapolated at constant velocity to ``t_now``. If updates stop, the
obstacle is still avoided: once its state is older than ``obstacle_timeout`` its radius grows by
``obstacle_margin_rate * (age - obstacle_timeout)`` (the uncertainty of an unknown acceleration
grows; a linear margin is a simple, documented bound), so a silent obstacle is treated as an
ever larger disc instead of being forgotten.
"""
from __future__ import annotations

import math

import numpy as np

from ffsm_nmpc_node.config import NmpcConfig

__all__ = ['ObstacleTracker']


class ObstacleTracker:
    def __init__(self, config: NmpcConfig) -> None:
        self.config = config
        self._state = np.zeros((0, 5))
        self._stamp = -math.inf
        self.rejected = {'bad_shape': 0, 'non_finite': 0}

    def update(self, t: float, obstacles) -> bool:
        """New obstacle states (m, 5) stamped ``t`` [s]; rejected (counted) if malformed."""
        arr = np.asarray(obstacles, float)
        if arr.size == 0:
            arr = np.zeros((0, 5))
        if arr.ndim != 2 or arr.shape[1] != 5:
            self.rejected['bad_shape'] += 1
            return False
        if not (math.isfinite(t) and np.all(np.isfinite(arr)) and np.all(arr[:, 4] >= 0)):
            self.rejected['non_finite'] += 1
            return False
        self._state = arr.copy()
        self._stamp = float(t)
        return True

    def age(self, t_now: float) -> float:
        return t_now - self._stamp

    def current(self, t_now: float) -> np.ndarray:
        """Obstacles extrapolated to ``t_now``: (m, 5) with inflated radii if stale."""
        if self._state.shape[0] == 0:
            return self._state.copy()
        dt = max(0.0, t_now - self._stamp)
        out = self._state.copy()
        out[:, 0:2] += dt * out[:, 2:4]
        excess = dt - self.config.obstacle_timeout
        if excess > 0:
            out[:, 4] += self.config.obstacle_margin_rate * excess
        return out
