"""Scripted obstacle motions (pure): spheres in the plane of motion, each with a radius and a path.

Every motion has ``position(t)`` and ``velocity(t)`` (``t`` scalar or array [s] -> ``t.shape + (2,)``
[m, m/s] in ``world``), and ``acceleration(t)``. Motion kinds (``type`` key):

- ``constant_velocity``: ``p(t) = start + velocity (t - t0)``.
- ``circular``: ``p(t) = center + R [cos(w t + phi), sin(w t + phi)]``; keys ``center, radius, omega,
  phase``.
- ``waypoints``: piecewise linear through ``points`` at ``times`` (velocity right-continuous at the
  knots, zero outside the time span: the end points are held).
- ``paper``: the default of the paper's Section 5 (numbers from docs/controller.md), one obstacle on
  a circular orbit that meets the reference circle (radius 1 m about the origin) once per
  revolution (the centre's orbit touches it from outside; the 0.1 m disc enters and leaves it): centre 1.4 (cos 3, sin 3) m, orbit radius 0.4 m, clockwise at 1 rad/s (0.4 m/s), phase
  chosen so that at ``T1 = 3 + 2 pi`` s (and again at ``T2 = T1 + 2 pi``) it sits on the reference
  point r(T1) = (cos 3, sin 3), moving along with the end effector: the EE has to step aside twice.
  (A straight line such as y = 0.5 m also crosses the circle twice but passes over the base, which
  the arm cannot move out of the way.) Keys as ``circular``, with these defaults.

An obstacle is ``{'id': int, 'radius': float > 0 [m], 'motion': {...}}``; ``id`` defaults to the
position in the list, ``radius`` to 0.1 m.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Protocol, Sequence

import numpy as np

from ffsm_model.paramspec import ParamSpec, validate_params
from ffsm_model.errors import ConfigError, closest_key

__all__ = ['Motion', 'ConstantVelocity', 'Circular', 'Waypoints', 'Obstacle', 'MOTION_TYPES', 'MOTION_SPECS',
           'PAPER_DEFAULTS', 'PAPER_T1', 'DEFAULT_RADIUS', 'motion_from_dict', 'obstacle_from_dict', 'obstacles_from_list',
           'obstacles_to_list', 'obstacle_states', 'circle_crossings']

DEFAULT_RADIUS = 0.1
PAPER_T1 = 3.0 + 2.0 * math.pi
PAPER_DEFAULTS = {'center': [1.4 * math.cos(3.0), 1.4 * math.sin(3.0)], 'radius': 0.4, 'omega': -1.0,
                  'phase': (3.0 + math.pi + PAPER_T1) % (2.0 * math.pi)}


class Motion(Protocol):
    kind: str

    def position(self, t: Any) -> np.ndarray: ...      # (...) [s] -> (..., 2) [m]
    def velocity(self, t: Any) -> np.ndarray: ...      # -> (..., 2) [m/s]
    def acceleration(self, t: Any) -> np.ndarray: ...  # -> (..., 2) [m/s^2]


def _time(t: Any) -> np.ndarray:
    return np.asarray(t, dtype=float)


@dataclass(frozen=True, eq=False)
class ConstantVelocity:
    """``p(t) = start + velocity (t - t0)``: start (2,) [m], velocity (2,) [m/s], t0 [s]."""
    start: np.ndarray
    velocity_: np.ndarray
    t0: float = 0.0
    kind: str = 'constant_velocity'

    def position(self, t: Any) -> np.ndarray:
        return self.start + (_time(t) - self.t0)[..., None] * self.velocity_

    def velocity(self, t: Any) -> np.ndarray:
        return np.broadcast_to(self.velocity_, _time(t).shape + (2,)).copy()

    def acceleration(self, t: Any) -> np.ndarray:
        return np.zeros(_time(t).shape + (2,))


@dataclass(frozen=True, eq=False)
class Circular:
    """``p(t) = center + R [cos(w t + phi), sin(w t + phi)]``: center (2,) [m], R [m], w [rad/s], phi [rad]."""
    center: np.ndarray
    radius: float
    omega: float
    phase: float = 0.0
    kind: str = 'circular'

    def _arg(self, t: Any) -> np.ndarray:
        return self.omega * _time(t) + self.phase

    def position(self, t: Any) -> np.ndarray:
        a = self._arg(t)
        return self.center + self.radius * np.stack([np.cos(a), np.sin(a)], axis=-1)

    def velocity(self, t: Any) -> np.ndarray:
        a = self._arg(t)
        return self.radius * self.omega * np.stack([-np.sin(a), np.cos(a)], axis=-1)

    def acceleration(self, t: Any) -> np.ndarray:
        a = self._arg(t)
        return -self.radius * self.omega ** 2 * np.stack([np.cos(a), np.sin(a)], axis=-1)


@dataclass(frozen=True, eq=False)
class Waypoints:
    """Piecewise linear through ``points`` (n, 2) [m] at ``times`` (n,) [s]; ends held outside the span."""
    times: np.ndarray
    points: np.ndarray
    kind: str = 'waypoints'

    def position(self, t: Any) -> np.ndarray:
        t = _time(t)
        return np.stack([np.interp(t, self.times, self.points[:, j]) for j in range(2)], axis=-1)

    def velocity(self, t: Any) -> np.ndarray:
        t = _time(t)
        if len(self.times) == 1:
            return np.zeros(t.shape + (2,))
        slopes = np.diff(self.points, axis=0) / np.diff(self.times)[:, None]
        i = np.searchsorted(self.times, t, side='right') - 1
        inside = (i >= 0) & (i < len(self.times) - 1)
        return np.where(inside[..., None], slopes[np.clip(i, 0, len(slopes) - 1)], 0.0)

    def acceleration(self, t: Any) -> np.ndarray:
        return np.zeros(_time(t).shape + (2,))


@dataclass(frozen=True, eq=False)
class Obstacle:
    """A sphere (circle in the plane): ``id``, ``radius`` [m], ``motion``."""
    id: int
    radius: float
    motion: Motion


# ------------------------------------------------------------------------------------------ from dict
_PAIR = dict(min_len=2, max_len=2)
MOTION_SPECS: dict[str, tuple[ParamSpec, ...]] = {
    'constant_velocity': (ParamSpec('start', 'float_list', None, 'position at t0 [m]', **_PAIR),
                          ParamSpec('velocity', 'float_list', [0.0, 0.0], 'velocity [m/s]', **_PAIR),
                          ParamSpec('t0', 'float', 0.0, 'time at which it is at start [s]')),
    'paper': (ParamSpec('center', 'float_list', PAPER_DEFAULTS['center'], 'centre of the orbit [m]', **_PAIR),
              ParamSpec('radius', 'float', PAPER_DEFAULTS['radius'], 'radius of the orbit [m]', min=0.0),
              ParamSpec('omega', 'float', PAPER_DEFAULTS['omega'], 'angular rate, negative = clockwise [rad/s]'),
              ParamSpec('phase', 'float', PAPER_DEFAULTS['phase'], 'angle at t = 0 [rad]')),
    'circular': (ParamSpec('center', 'float_list', [0.0, 0.0], 'centre of the orbit [m]', **_PAIR),
                 ParamSpec('radius', 'float', None, 'radius of the orbit [m]', min=0.0),
                 ParamSpec('omega', 'float', None, 'angular rate, negative = clockwise [rad/s]'),
                 ParamSpec('phase', 'float', 0.0, 'angle at t = 0 [rad]')),
    'waypoints': (ParamSpec('times', 'float_list', None, 'time of each point, strictly increasing [s]', min_len=1),),
}
MOTION_TYPES = tuple(MOTION_SPECS)
OBSTACLE_SPECS = (ParamSpec('id', 'int', None, 'obstacle id (unique)', min=0, max=2 ** 53),
                  ParamSpec('radius', 'float', DEFAULT_RADIUS, 'sphere radius [m]', min=0.0, exclusive_min=True))


def _points(value: Any, n: int, where: str) -> np.ndarray:
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence) or len(value) == 0:
        raise ConfigError(where, 'expected a non-empty list of [x, y] pairs', value)
    out = []
    for i, p in enumerate(value):
        if (isinstance(p, (str, bytes)) or not isinstance(p, Sequence) or len(p) != 2
                or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in p)):
            raise ConfigError(f'{where}[{i}]', 'expected an [x, y] pair of finite numbers', p)
        out.append([float(p[0]), float(p[1])])
    if len(out) != n:
        raise ConfigError(where, f'needs {n} points (one per time), got {len(out)}', value)
    return np.asarray(out)


def _canonical_motion(d: Any, where: str) -> dict[str, Any]:
    if d is None:
        d = {'type': 'paper'}
    if not isinstance(d, Mapping):
        raise ConfigError(where, 'expected a mapping with a type key', d)
    d = dict(d)
    kind = d.pop('type', None)
    if kind not in MOTION_SPECS:
        raise ConfigError(f'{where}.type', 'unknown motion type; known: ' + ', '.join(MOTION_TYPES), kind)
    pts = None
    if kind == 'waypoints':
        if 'points' not in d or d['points'] is None or (isinstance(d['points'], Sequence) and len(d['points']) == 0):
            raise ConfigError(f'{where}.points', 'empty waypoint list: give at least one [x, y] point',
                              d.get('points'))
        pts = d.pop('points')
        if d.get('times') is not None and isinstance(d['times'], Sequence) and len(d['times']) == 0:
            raise ConfigError(f'{where}.times', 'empty waypoint list: give one time per point', d['times'])
    out: dict[str, Any] = {'type': kind}
    out.update(validate_params(MOTION_SPECS[kind], d, prefix=where + '.'))
    if kind == 'waypoints':
        p = _points(pts, len(out['times']), f'{where}.points')
        tt = np.asarray(out['times'])
        bad = np.nonzero(np.diff(tt) <= 0)[0]
        if len(bad):
            raise ConfigError(f'{where}.times', f'must be strictly increasing (entry {bad[0] + 1} is '
                              f'{tt[bad[0] + 1]} after {tt[bad[0]]})')
        out['points'] = p.tolist()
    return out


def motion_from_dict(d: Mapping[str, Any] | None, where: str = 'motion') -> Motion:
    """Build a motion from its dict (``None`` = the paper preset); errors name ``<where>.<key>``."""
    c = _canonical_motion(d, where)
    kind = c['type']
    if kind == 'constant_velocity':
        return ConstantVelocity(np.asarray(c['start']), np.asarray(c['velocity']), c['t0'], kind)
    if kind in ('circular', 'paper'):
        return Circular(np.asarray(c['center']), c['radius'], c['omega'], c['phase'], kind)
    return Waypoints(np.asarray(c['times']), np.asarray(c['points']))


def _canonical_obstacle(d: Any, index: int, where: str) -> dict[str, Any]:
    if not isinstance(d, Mapping):
        raise ConfigError(where, 'expected a mapping with radius and motion', d)
    d = dict(d)
    known = [s.name for s in OBSTACLE_SPECS] + ['motion']
    for key in d:
        if key not in known:
            raise ConfigError(f'{where}.{key}', f'unknown parameter{closest_key(key, known)}; known: ' + ', '.join(known),
                              d[key])
    motion = _canonical_motion(d.pop('motion', None), f'{where}.motion')
    d.setdefault('id', index)
    out = validate_params(OBSTACLE_SPECS, d, prefix=where + '.')
    out['motion'] = motion
    return out


def obstacle_from_dict(d: Mapping[str, Any], index: int = 0, where: str = 'obstacles[0]') -> Obstacle:
    c = _canonical_obstacle(d, index, where)
    return Obstacle(c['id'], c['radius'], motion_from_dict(c['motion'], f'{where}.motion'))


def obstacles_to_list(lst: Any, where: str = 'obstacles') -> list[dict[str, Any]]:
    """Validated canonical list of obstacle dicts (``None`` = the paper's single obstacle)."""
    if lst is None:
        lst = [{'motion': {'type': 'paper'}}]
    if isinstance(lst, (str, bytes, Mapping)) or not isinstance(lst, Sequence):
        raise ConfigError(where, 'expected a list of obstacles', lst)
    out = [_canonical_obstacle(d, i, f'{where}[{i}]') for i, d in enumerate(lst)]
    seen: dict[int, int] = {}
    for i, o in enumerate(out):
        if o['id'] in seen:
            raise ConfigError(f'{where}[{i}].id', f'duplicate id (also obstacles[{seen[o["id"]]}])', o['id'])
        seen[o['id']] = i
    return out


def obstacles_from_list(lst: Any, where: str = 'obstacles') -> list[Obstacle]:
    """Build the obstacles of a scenario (``None`` = the paper's single obstacle)."""
    return [Obstacle(c['id'], c['radius'], motion_from_dict(c['motion'], f'{where}[{i}].motion'))
            for i, c in enumerate(obstacles_to_list(lst, where))]


def obstacle_states(obstacles: Sequence[Obstacle], t: float) -> tuple[np.ndarray, np.ndarray]:
    """States at time t [s]: (m, 5) ``[x, y, vx, vy, radius]`` [m, m/s, m] and ids (m,) int."""
    rows = [np.concatenate([o.motion.position(t), o.motion.velocity(t), [o.radius]]) for o in obstacles]
    states = np.asarray(rows, dtype=float).reshape(-1, 5)
    return states, np.asarray([o.id for o in obstacles], dtype=np.int64)


def circle_crossings(start: Sequence[float], velocity: Sequence[float], radius: float = 1.0,
                     t0: float = 0.0) -> tuple[float, ...]:
    """Times [s] at which the line ``start + velocity (t - t0)`` crosses the circle |p| = radius."""
    p = np.asarray(start, dtype=float)
    v = np.asarray(velocity, dtype=float)
    a = float(v @ v)
    b = 2.0 * float(p @ v)
    c = float(p @ p) - radius ** 2
    disc = b * b - 4 * a * c
    if a == 0.0 or disc <= 0.0:
        return ()
    r = math.sqrt(disc)
    return (t0 + (-b - r) / (2 * a), t0 + (-b + r) / (2 * a))
