"""issue 16: a realtime and a lockstep run of one scenario on one time axis (ffsm_eval.alignment)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from ffsm_eval.alignment import alignment, obstacle_time_shift

T = 0.01


def _track(t: np.ndarray, shift: float = 0.0) -> dict[str, np.ndarray]:
    """An obstacle on a circle of 0.5 m at 0.4 rad/s, as recorded at ``t``, running ``shift`` s late."""
    a = 0.4 * (t - shift)
    return {'t': t, 'x': 0.5 * np.cos(a), 'y': 0.5 * np.sin(a), 'vx': -0.2 * np.sin(a), 'vy': 0.2 * np.cos(a),
            'radius': np.full(t.size, 0.1)}


def test_obstacle_time_shift_finds_a_known_shift():
    t = np.arange(0.0, 10.0, T)
    ref = _track(t)
    for shift in (0.0, 0.004, -0.013):
        late = _track(t + 0.005, shift)          # other sample instants, as the realtime phase gives
        tau = obstacle_time_shift(t, np.column_stack([ref['x'], ref['y']]), np.column_stack([ref['vx'], ref['vy']]),
                                  t + 0.005, np.column_stack([late['x'], late['y']]))
        assert tau == pytest.approx(shift, abs=2e-5)
    still = np.zeros((t.size, 2))
    assert obstacle_time_shift(t, still, still, t, still) is None       # a static obstacle: no shift to find


def _metrics(t0: float, cf: list[tuple[float, float, float | None]], avoid: list[float], end: float) -> dict:
    return {'t_start_s': t0, 't_end_s': t0 + end,
            'cf_events': [{'start_s': t0 + a, 'end_s': t0 + b, 'detected_s': None if d is None else t0 + d}
                          for a, b, d in cf],
            'avoidance_events': [{'start_s': t0 + s} for s in avoid]}


def test_runs_that_line_up_and_runs_that_do_not():
    t = np.arange(0.0, 13.0, T)
    S = 1.8e9                                   # a wall-clock origin
    lock = _metrics(0.0, [(5.0, 7.0, 5.05)], [1.2, 2.22], 13.0)
    lock_run = SimpleNamespace(obstacles={0: _track(t)})
    real = _metrics(S, [(5.006, 7.006, 5.0502), (20.0, 21.0, 20.05)], [1.19, 2.25, 30.0], 60.0)
    rec = _track(t + 0.005, 0.002)              # half a period of phase, and 0.2 periods late
    rec['t'] = rec['t'] + S
    real_run = SimpleNamespace(obstacles={0: rec})
    a = alignment(lock, real, lock_run, real_run, T, origin_s=S)
    assert a['cf_windows'] == {'lockstep': 1, 'realtime': 1}            # the later outage is past the span
    assert a['cf'][0]['start_periods'] == pytest.approx(0.6, abs=1e-4)     # wall seconds: ~2e-7 s resolution
    assert a['obstacle_shift_periods']['0'] == pytest.approx(0.2, abs=0.01)
    assert a['avoidance_start_periods'] == pytest.approx([-1.0, 3.0], abs=1e-4)   # reported, not judged
    assert a['within_one_period'] and a['max_abs_periods'] == pytest.approx(0.6, abs=1e-3)

    late = _metrics(S, [(5.03, 7.03, 5.08)], [], 60.0)                # the outage 3 periods late
    assert not alignment(lock, late, lock_run, real_run, T, origin_s=S)['within_one_period']
    missing = _metrics(S, [], [], 60.0)                                 # the outage not seen at all
    b = alignment(lock, missing, lock_run, real_run, T, origin_s=S)
    assert b['cf_windows'] == {'lockstep': 1, 'realtime': 0} and not b['within_one_period']
