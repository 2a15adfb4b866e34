"""Do a realtime and a lockstep run of one scenario line up? (issue 16; pure: no rclpy)

A realtime run starts every node at one wall instant S (the common start); a lockstep run starts at
simulated time 0. With the same scenario, the open-loop parts of the two runs must then coincide
within one control period on the run's own time axis (t - S, against t):

- **CF windows**: each outage of the leader's ground truth (``link_up``) and the controller's
  detection of it (``lambda_cf``), from :func:`ffsm_eval.evaluation.analyse`;
- **obstacle motion**: the time shift that best maps each obstacle's realtime track onto its
  lockstep track (least squares along the lockstep velocity, over the common time span).

The avoidance events (an obstacle within d_if of the arm) are compared too, but they depend on the
closed loop, which differs between the modes by the realtime timing; they are reported, not judged.

    lock_run, real_run = load_run(lock_bag), load_run(rt_bag)
    a = alignment(analyse(lock_run).metrics, analyse(real_run).metrics, lock_run, real_run,
                  period_s=0.01, origin_s=S)
    a['within_one_period']
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ['alignment', 'obstacle_time_shift']


def obstacle_time_shift(t_ref: np.ndarray, xy_ref: np.ndarray, v_ref: np.ndarray, t: np.ndarray,
                        xy: np.ndarray) -> float | None:
    """The shift ``tau`` [s] with ``xy(t) ~ xy_ref(t - tau)``: least squares of the position
    difference along the reference velocity, over the samples of ``t`` inside ``t_ref``'s span
    where the obstacle moves (None if it never does there)."""
    t_ref, t = np.asarray(t_ref, float), np.asarray(t, float)
    if t_ref.size < 2 or t.size == 0:
        return None
    sel = (t >= t_ref[0]) & (t <= t_ref[-1])
    if not np.any(sel):
        return None
    ts = t[sel]
    ref = np.column_stack([np.interp(ts, t_ref, xy_ref[:, i]) for i in range(2)])
    vel = np.column_stack([np.interp(ts, t_ref, v_ref[:, i]) for i in range(2)])
    vv = np.einsum('ij,ij->i', vel, vel)
    moving = vv > 1e-12
    if not np.any(moving):
        return None
    d = np.asarray(xy, float)[sel] - ref
    # xy(t) = ref(t - tau) ~ ref(t) - tau v(t)  =>  tau = -sum(d . v) / sum(|v|^2)
    return float(-np.sum(np.einsum('ij,ij->i', d[moving], vel[moving])) / np.sum(vv[moving]))


def alignment(lock: dict[str, Any], real: dict[str, Any], lock_run: Any, real_run: Any, period_s: float,
              origin_s: float | None = None) -> dict[str, Any]:
    """Compare the metrics (``analyse(...).metrics``, :func:`~ffsm_eval.evaluation.analyse`) and runs
    (:func:`~ffsm_eval.evaluation.load_run`) of a lockstep and a realtime run of one scenario.

    ``origin_s``: the realtime run's common start instant S [s] (wall); None: its first state.
    Only what happens within the lockstep run's span is compared. Deltas are realtime minus
    lockstep, in periods. ``within_one_period``: every CF start, end and detection and every
    obstacle's time shift within one period, with the same number of CF windows in both."""
    T = float(period_s)
    s0 = float(real['t_start_s'] if origin_s is None else origin_s)
    span = float(lock['t_end_s'])

    def cf(m: dict[str, Any], o: float) -> list[tuple[float, float, float]]:
        out = []
        for e in m.get('cf_events') or []:
            start = e['start_s'] - o
            if start <= span + 1e-9:
                det = e.get('detected_s')
                out.append((start, e['end_s'] - o, math.nan if det is None else det - o))
        return out

    cf_l, cf_r = cf(lock, 0.0), cf(real, s0)
    cf_rows = [{'lockstep_s': list(a), 'realtime_s': list(b),
                'start_periods': (b[0] - a[0]) / T, 'end_periods': (min(b[1], span) - min(a[1], span)) / T,
                'detected_periods': (b[2] - a[2]) / T if math.isfinite(b[2] - a[2]) else None}
               for a, b in zip(cf_l, cf_r)]
    shifts: dict[str, float | None] = {}
    for oid, ol in sorted(lock_run.obstacles.items()):
        orr = real_run.obstacles.get(oid)
        if orr is None or ol['t'].size < 2:
            shifts[str(oid)] = None
            continue
        tau = obstacle_time_shift(ol['t'], np.column_stack([ol['x'], ol['y']]), np.column_stack([ol['vx'], ol['vy']]),
                                  orr['t'] - s0, np.column_stack([orr['x'], orr['y']]))
        shifts[str(oid)] = None if tau is None else tau / T

    def starts(m: dict[str, Any], o: float) -> list[float]:
        return [e['start_s'] - o for e in m.get('avoidance_events') or [] if e['start_s'] - o <= span]

    av = [(b - a) / T for a, b in zip(starts(lock, 0.0), starts(real, s0))]
    judged = [abs(r[k]) for r in cf_rows for k in ('start_periods', 'end_periods', 'detected_periods')
              if r[k] is not None] + [abs(v) for v in shifts.values() if v is not None]
    ok = len(cf_l) == len(cf_r) and all(v <= 1.0 for v in judged)
    return {'origin_s': s0, 'span_s': span, 'period_s': T,
            'cf_windows': {'lockstep': len(cf_l), 'realtime': len(cf_r)}, 'cf': cf_rows,
            'obstacle_shift_periods': shifts,
            'avoidance_start_periods': av,
            'max_abs_periods': max(judged) if judged else None,
            'within_one_period': bool(ok)}
