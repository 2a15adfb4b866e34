"""Reference trajectories of the virtual leader: pure functions of time with analytic derivatives.

Every trajectory has ``position(t)``, ``velocity(t)`` and ``acceleration(t)``; ``t`` is a scalar or an
array of any shape [s], the result has shape ``t.shape + (2,)`` [m, m/s, m/s^2] in ``world``.

Kinds (``type`` key of the dict given to :func:`trajectory_from_dict`):

- ``circle`` (default, the paper's reference of Section 5: x = cos t, y = sin t with the defaults)
  ``r(t) = c + R [cos(w t + phi), sin(w t + phi)]``; keys ``center, radius, omega, phase``.
- ``paper``: the circle with its defaults (no keys).
- ``ellipse``: ``r(t) = c + Rot(rotation) [a cos(w t + phi), b sin(w t + phi)]``;
  keys ``center, a, b, omega, phase, rotation``.
- ``lissajous``: ``x = cx + Ax sin(wx t + px)``, ``y = cy + Ay sin(wy t + py)``;
  keys ``center, amplitude, omega, phase`` (the last three are [x, y] pairs).
- ``figure_eight``: the 1:2 Lissajous ``x = cx + Ax sin(w t)``, ``y = cy + Ay sin(2 w t)``;
  keys ``center, amplitude, omega``.
- ``waypoints``: through ``points`` [[x, y], ...] at ``times`` [s] (strictly increasing), with
  ``interpolation`` ``linear`` (piecewise linear; velocity right-continuous at the knots,
  acceleration zero) or ``cubic`` (cubic spline, boundary condition ``bc`` = natural, clamped
  (zero end velocity), not-a-knot or periodic); ``repeat`` loops the path with period
  ``times[-1] - times[0]``, otherwise the end points are held (zero velocity) outside the time span.
- ``csv``: (t, x, y) samples from ``file`` (comma separated, ``#`` comments, optional header row),
  interpolated as for ``waypoints`` (``interpolation``, ``bc``, ``repeat``).
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Protocol, Sequence

import numpy as np
from scipy.interpolate import CubicSpline

from ffsm_model.paramspec import ParamSpec, validate_params
from ffsm_model.errors import ConfigError

__all__ = ['Trajectory', 'Harmonic', 'PiecewiseLinear', 'Spline', 'circle', 'ellipse', 'lissajous',
           'figure_eight', 'waypoints', 'load_csv', 'trajectory_from_dict', 'trajectory_to_dict',
           'TRAJECTORY_TYPES', 'TRAJECTORY_SPECS']


class Trajectory(Protocol):
    """A reference r(t) in the plane."""

    kind: str

    def position(self, t: Any) -> np.ndarray: ...      # t (...) [s] -> (..., 2) [m]
    def velocity(self, t: Any) -> np.ndarray: ...      # -> (..., 2) [m/s]
    def acceleration(self, t: Any) -> np.ndarray: ...  # -> (..., 2) [m/s^2]


def _time(t: Any) -> np.ndarray:
    return np.asarray(t, dtype=float)


# --------------------------------------------------------------------------------------------- harmonic
@dataclass(frozen=True, eq=False)
class Harmonic:
    """``r_j(t) = c_j + sum_m A_mj cos(w_m t + p_mj)`` for axes j = x, y: circles, ellipses, Lissajous.

    Attributes:
        kind: name of the kind it was built as (``circle``, ``ellipse``, ...).
        center: (2,) [m].
        amp: (m, 2) amplitude of term m on each axis [m].
        omega: (m,) angular rate of term m [rad/s].
        phase: (m, 2) phase of term m on each axis [rad].
    """
    kind: str
    center: np.ndarray
    amp: np.ndarray
    omega: np.ndarray
    phase: np.ndarray

    def _terms(self, t: np.ndarray, order: int) -> np.ndarray:
        arg = t[..., None, None] * self.omega[:, None] + self.phase            # (..., m, 2)
        w = self.omega[:, None] ** order
        if order == 0:
            val = np.cos(arg)
        elif order == 1:
            val = -np.sin(arg)
        else:
            val = -np.cos(arg)
        return (self.amp * w * val).sum(axis=-2)

    def position(self, t: Any) -> np.ndarray:
        return self.center + self._terms(_time(t), 0)

    def velocity(self, t: Any) -> np.ndarray:
        return self._terms(_time(t), 1)

    def acceleration(self, t: Any) -> np.ndarray:
        return self._terms(_time(t), 2)


def _harmonic(kind: str, center: Sequence[float], terms: Sequence[tuple[float, float, float, float, float]]
              ) -> Harmonic:
    """terms: (omega, amp_x, phase_x, amp_y, phase_y)."""
    arr = np.asarray(terms, dtype=float).reshape(-1, 5)
    return Harmonic(kind, np.asarray(center, dtype=float), arr[:, [1, 3]], arr[:, 0].copy(), arr[:, [2, 4]])


def circle(center: Sequence[float] = (0.0, 0.0), radius: float = 1.0, omega: float = 1.0,
           phase: float = 0.0) -> Harmonic:
    """``c + R [cos(w t + phi), sin(w t + phi)]``; the defaults give the paper's x = cos t, y = sin t."""
    return _harmonic('circle', center, [(omega, radius, phase, radius, phase - math.pi / 2)])


def ellipse(center: Sequence[float] = (0.0, 0.0), a: float = 1.0, b: float = 0.5, omega: float = 1.0,
            phase: float = 0.0, rotation: float = 0.0) -> Harmonic:
    """``c + Rot(rotation) [a cos(w t + phi), b sin(w t + phi)]`` (semi-axes a, b [m])."""
    cr, sr = math.cos(rotation), math.sin(rotation)
    # x = cr a cos(th) - sr b sin(th);  y = sr a cos(th) + cr b sin(th);  sin(th) = cos(th - pi/2)
    return _harmonic('ellipse', center, [(omega, cr * a, phase, sr * a, phase),
                                         (omega, -sr * b, phase - math.pi / 2, cr * b, phase - math.pi / 2)])


def lissajous(center: Sequence[float] = (0.0, 0.0), amplitude: Sequence[float] = (1.0, 1.0),
              omega: Sequence[float] = (1.0, 2.0), phase: Sequence[float] = (0.0, 0.0)) -> Harmonic:
    """``x = cx + Ax sin(wx t + px)``, ``y = cy + Ay sin(wy t + py)``."""
    h = math.pi / 2
    return _harmonic('lissajous', center, [(omega[0], amplitude[0], phase[0] - h, 0.0, 0.0),
                                           (omega[1], 0.0, 0.0, amplitude[1], phase[1] - h)])


def figure_eight(center: Sequence[float] = (0.0, 0.0), amplitude: Sequence[float] = (1.0, 0.5),
                 omega: float = 0.5) -> Harmonic:
    """``x = cx + Ax sin(w t)``, ``y = cy + Ay sin(2 w t)`` (passes through the centre at t = 0)."""
    h = lissajous(center, amplitude, (omega, 2 * omega), (0.0, 0.0))
    return Harmonic('figure_eight', h.center, h.amp, h.omega, h.phase)


# ------------------------------------------------------------------------------------ through waypoints
def _wrap(t: np.ndarray, t0: float, t1: float, repeat: bool) -> tuple[np.ndarray, np.ndarray]:
    """Map t into [t0, t1]; returns (mapped time, mask of times where the path is moving)."""
    if repeat:
        tm = t0 + np.mod(t - t0, t1 - t0)
        return tm, np.ones(t.shape, dtype=bool)
    return np.clip(t, t0, t1), (t >= t0) & (t <= t1)


@dataclass(frozen=True, eq=False)
class PiecewiseLinear:
    """Straight segments between ``points`` (n, 2) [m] reached at ``times`` (n,) [s].

    Velocity is the slope of the segment that starts at or before t (right-continuous at the knots),
    zero outside [times[0], times[-1]] unless ``repeat``; acceleration is zero (the impulses at the
    knots are not represented).
    """
    times: np.ndarray
    points: np.ndarray
    repeat: bool = False
    kind: str = 'waypoints'

    def position(self, t: Any) -> np.ndarray:
        t = _time(t)
        tm, _ = _wrap(t, self.times[0], self.times[-1], self.repeat)
        return np.stack([np.interp(tm, self.times, self.points[:, j]) for j in range(2)], axis=-1)

    def velocity(self, t: Any) -> np.ndarray:
        t = _time(t)
        tm, _ = _wrap(t, self.times[0], self.times[-1], self.repeat)
        slopes = np.diff(self.points, axis=0) / np.diff(self.times)[:, None]     # (n-1, 2)
        i = np.searchsorted(self.times, tm, side='right') - 1
        inside = (i >= 0) & (i < len(self.times) - 1)
        if not self.repeat:
            inside &= (t >= self.times[0]) & (t < self.times[-1])
        return np.where(inside[..., None], slopes[np.clip(i, 0, len(slopes) - 1)], 0.0)

    def acceleration(self, t: Any) -> np.ndarray:
        return np.zeros(_time(t).shape + (2,))


@dataclass(frozen=True, eq=False)
class Spline:
    """Cubic spline through ``points`` (n, 2) [m] at ``times`` (n,) [s] (scipy ``CubicSpline``).

    ``bc`` is scipy's ``bc_type`` (natural, clamped, not-a-knot, periodic). Outside the time span the
    end points are held with zero velocity and acceleration, unless ``repeat``.
    """
    times: np.ndarray
    points: np.ndarray
    bc: str = 'natural'
    repeat: bool = False
    kind: str = 'waypoints'
    _cs: CubicSpline = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, '_cs', CubicSpline(self.times, self.points, axis=0, bc_type=self.bc))

    def _eval(self, t: Any, order: int) -> np.ndarray:
        t = _time(t)
        tm, moving = _wrap(t, self.times[0], self.times[-1], self.repeat)
        val = self._cs(tm, order)
        if order == 0:
            return val
        return np.where(moving[..., None], val, 0.0)

    def position(self, t: Any) -> np.ndarray:
        return self._eval(t, 0)

    def velocity(self, t: Any) -> np.ndarray:
        return self._eval(t, 1)

    def acceleration(self, t: Any) -> np.ndarray:
        return self._eval(t, 2)


def waypoints(times: Sequence[float], points: Sequence[Sequence[float]], interpolation: str = 'linear',
              bc: str = 'natural', repeat: bool = False, kind: str = 'waypoints',
              where: str = 'trajectory') -> PiecewiseLinear | Spline:
    """A path through ``points`` (n, 2) [m] at ``times`` (n,) [s]; errors name ``<where>.<key>``."""
    tt = np.asarray(times, dtype=float)
    pp = np.asarray(points, dtype=float)
    if tt.ndim != 1 or len(tt) < 2:
        raise ConfigError(f'{where}.times', 'needs at least 2 times', list(times))
    if pp.shape != (len(tt), 2):
        raise ConfigError(f'{where}.points', f'needs {len(tt)} [x, y] pairs (one per time)', points)
    if not (np.all(np.isfinite(tt)) and np.all(np.isfinite(pp))):
        raise ConfigError(f'{where}.points', 'times and points must be finite')
    bad = np.nonzero(np.diff(tt) <= 0)[0]
    if len(bad):
        raise ConfigError(f'{where}.times', f'must be strictly increasing (entry {bad[0] + 1} is '
                          f'{tt[bad[0] + 1]} after {tt[bad[0]]})')
    if interpolation == 'linear':
        return PiecewiseLinear(tt, pp, repeat, kind)
    if interpolation == 'cubic':
        if bc == 'periodic' and not np.allclose(pp[0], pp[-1]):
            raise ConfigError(f'{where}.bc', 'periodic needs the first and last point equal', bc)
        return Spline(tt, pp, bc, repeat, kind)
    raise ConfigError(f'{where}.interpolation', 'must be one of linear, cubic', interpolation)


def load_csv(path: str | Path, where: str = 'trajectory.file') -> tuple[np.ndarray, np.ndarray]:
    """Read (t, x, y) rows of a CSV file: returns times (n,) [s] and points (n, 2) [m].

    Blank lines and lines starting with ``#`` are skipped; the first other line may be a header
    (non-numeric). Raises ConfigError naming ``where``, the file and the line number for a missing
    file, a row that is not three finite numbers, fewer than two samples or times not strictly
    increasing.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(where, f'cannot read {path}: {exc.strerror or exc}', str(path)) from exc
    rows: list[tuple[float, float, float]] = []
    lines: list[int] = []
    first = True
    for lineno, row in enumerate(csv.reader(text.splitlines()), start=1):
        cells = [c.strip() for c in row]
        if not cells or all(c == '' for c in cells) or cells[0].startswith('#'):
            continue
        try:
            vals = [float(c) for c in cells]
        except ValueError:
            if first:               # header
                first = False
                continue
            raise ConfigError(where, f'{path} line {lineno}: expected three numbers t, x, y', row) from None
        first = False
        if len(vals) != 3:
            raise ConfigError(where, f'{path} line {lineno}: expected 3 columns t, x, y, got {len(vals)}', row)
        if not all(math.isfinite(v) for v in vals):
            raise ConfigError(where, f'{path} line {lineno}: values must be finite', row)
        if rows and vals[0] <= rows[-1][0]:
            raise ConfigError(where, f'{path} line {lineno}: time {vals[0]} is not after {rows[-1][0]} '
                              f'(line {lines[-1]}); times must be strictly increasing', row)
        rows.append((vals[0], vals[1], vals[2]))
        lines.append(lineno)
    if len(rows) < 2:
        raise ConfigError(where, f'{path}: needs at least 2 samples, found {len(rows)}', str(path))
    arr = np.asarray(rows)
    return arr[:, 0].copy(), arr[:, 1:].copy()


# -------------------------------------------------------------------------------------------- from dict
_F = 'float'
_FL = 'float_list'
_INTERP = (ParamSpec('interpolation', 'str', 'linear', 'linear or cubic between samples',
                     choices=('linear', 'cubic')),
           ParamSpec('bc', 'str', 'natural', 'cubic spline end condition',
                     choices=('natural', 'clamped', 'not-a-knot', 'periodic')),
           ParamSpec('repeat', 'bool', False, 'loop the path with period times[-1] - times[0]'))
_PAIR = dict(min_len=2, max_len=2)

TRAJECTORY_SPECS: dict[str, tuple[ParamSpec, ...]] = {
    'paper': (),
    'circle': (ParamSpec('center', _FL, [0.0, 0.0], 'circle centre [m]', **_PAIR),
               ParamSpec('radius', _F, 1.0, 'radius [m]', min=0.0, exclusive_min=True),
               ParamSpec('omega', _F, 1.0, 'angular rate, negative = clockwise [rad/s]'),
               ParamSpec('phase', _F, 0.0, 'angle at t = 0 [rad]')),
    'ellipse': (ParamSpec('center', _FL, [0.0, 0.0], 'ellipse centre [m]', **_PAIR),
                ParamSpec('a', _F, 1.0, 'semi-axis along the rotated x axis [m]', min=0.0, exclusive_min=True),
                ParamSpec('b', _F, 0.5, 'semi-axis along the rotated y axis [m]', min=0.0, exclusive_min=True),
                ParamSpec('omega', _F, 1.0, 'angular rate of the parameter [rad/s]'),
                ParamSpec('phase', _F, 0.0, 'parameter at t = 0 [rad]'),
                ParamSpec('rotation', _F, 0.0, 'rotation of the axes [rad]')),
    'lissajous': (ParamSpec('center', _FL, [0.0, 0.0], 'centre [m]', **_PAIR),
                  ParamSpec('amplitude', _FL, [1.0, 1.0], 'amplitudes [Ax, Ay] [m]', min=0.0, **_PAIR),
                  ParamSpec('omega', _FL, [1.0, 2.0], 'angular rates [wx, wy] [rad/s]', **_PAIR),
                  ParamSpec('phase', _FL, [0.0, 0.0], 'phases [px, py] [rad]', **_PAIR)),
    'figure_eight': (ParamSpec('center', _FL, [0.0, 0.0], 'centre [m]', **_PAIR),
                     ParamSpec('amplitude', _FL, [1.0, 0.5], 'half width and half height [m]', min=0.0, **_PAIR),
                     ParamSpec('omega', _F, 0.5, 'angular rate of the x motion [rad/s]')),
    'waypoints': (ParamSpec('times', _FL, None, 'time of each point, strictly increasing [s]', min_len=2),
                  ) + _INTERP,     # plus 'points': [[x, y], ...] [m], one per time (validated by _points)
    'csv': (ParamSpec('file', 'str', None, 'CSV file of t, x, y rows [s, m, m]'),) + _INTERP,
}
TRAJECTORY_TYPES = tuple(TRAJECTORY_SPECS)


def _points(value: Any, where: str) -> list[list[float]]:
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence) or len(value) == 0:
        raise ConfigError(where, 'expected a non-empty list of [x, y] pairs', value)
    out = []
    for i, p in enumerate(value):
        if isinstance(p, (str, bytes)) or not isinstance(p, Sequence) or len(p) != 2:
            raise ConfigError(f'{where}[{i}]', 'expected an [x, y] pair', p)
        try:
            xy = [float(v) for v in p]
        except (TypeError, ValueError):
            raise ConfigError(f'{where}[{i}]', 'expected numbers', p) from None
        if any(isinstance(v, bool) for v in p) or not all(math.isfinite(v) for v in xy):
            raise ConfigError(f'{where}[{i}]', 'expected finite numbers', p)
        out.append(xy)
    return out


def trajectory_from_dict(d: Mapping[str, Any] | None, where: str = 'trajectory',
                         base_dir: str | Path | None = None) -> Trajectory:
    """Build a trajectory from its scenario dict (``{'type': 'circle', 'radius': 1.0, ...}``).

    ``None`` or ``{}`` gives the paper's circle. Unknown types, unknown keys and invalid values raise
    ConfigError named ``<where>.<key>``. A relative CSV ``file`` is resolved against ``base_dir``
    (default: the working directory).
    """
    if d is None:
        d = {}
    if not isinstance(d, Mapping):
        raise ConfigError(where, 'expected a mapping with a type key', d)
    d = dict(d)
    kind = d.pop('type', 'circle')
    if kind not in TRAJECTORY_SPECS:
        raise ConfigError(f'{where}.type', 'unknown trajectory type; known: ' + ', '.join(TRAJECTORY_TYPES), kind)
    specs = TRAJECTORY_SPECS[kind]
    pts = None
    if kind == 'waypoints':
        pts = _points(d.pop('points', None), f'{where}.points')
    v = validate_params(specs, d, prefix=where + '.')
    if kind in ('paper', 'circle'):
        return circle(**v) if kind == 'circle' else circle()
    if kind == 'ellipse':
        return ellipse(**v)
    if kind == 'lissajous':
        return lissajous(**v)
    if kind == 'figure_eight':
        return figure_eight(**v)
    if kind == 'waypoints':
        return waypoints(v['times'], pts, v['interpolation'], v['bc'], v['repeat'], where=where)
    path = Path(v['file'])
    if not path.is_absolute() and base_dir is not None:
        path = Path(base_dir) / path
    tt, pp = load_csv(path, where=f'{where}.file')
    return waypoints(tt, pp, v['interpolation'], v['bc'], v['repeat'], kind='csv', where=where)


def trajectory_to_dict(d: Mapping[str, Any] | None, where: str = 'trajectory') -> dict[str, Any]:
    """The validated, canonical form of a trajectory dict: ``type`` explicit, defaults filled in."""
    trajectory_from_dict(d, where)          # validates (and reads a CSV file)
    d = dict(d or {})
    kind = d.pop('type', 'circle')
    out: dict[str, Any] = {'type': kind}
    pts = d.pop('points', None) if kind == 'waypoints' else None
    out.update(validate_params(TRAJECTORY_SPECS[kind], d, prefix=where + '.'))
    if pts is not None:
        out['points'] = _points(pts, f'{where}.points')
    return out
