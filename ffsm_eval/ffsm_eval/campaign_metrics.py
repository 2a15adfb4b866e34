"""Per-scenario figures of a campaign, computed from a run's state history (pure; no rclpy).

A :class:`Trace` is what one run leaves behind, the same in both campaign modes: the pure closed
loop fills it from :class:`~ffsm_eval.closed_loop.ClosedLoopLog`, the graph mode from the
recorded bag (:func:`trace_from_run`). :func:`scenario_metrics` turns a trace into one flat row
of the campaign table. Every safety figure is computed here from the state ``q`` and the true
obstacle motion of the scenario, independently of what the controller believed:

- clearance of each body (base rectangle, links as segments) to each obstacle disc, at every
  control tick [m]; ``collisions`` = separate contact intervals (clearance <= 0);
- ``time_below_d_uf_s``: ticks with clearance < d_uf, times the period;
- tracking RMS *outside disturbances*: after ``settle_s``, outside every detected outage and the
  ``RECOVERY_WINDOW_S`` after it, and outside every encounter (see below) and the same window after;
- per outage (the leader's link down for longer than the controller's timeout, as detected by the
  controller): max error during it, recovery time after the link returns (``recovery_s``: the error
  back within ``RECOVERED_M`` of the dropout-free twin's error and staying there until the next
  outage or the end -- an error the twin has too is the reference's, not the outage's;
  ``recovery_abs_s``: the error itself back under ``RECOVERED_M`` for good; the window ends early at
  the start of an obstacle encounter, ``window_cut_by_encounter``; ``ongoing_at_end``: the
  link had not returned when the run ended, so there is no recovery to measure), the max error over the
  ``BEFORE_S`` before it and whether the arm was tracking then (under ``TRACKED_BEFORE_M``: an arm
  that cannot follow the reference under its torque limits is not the predictor's error), the
  time from the link's return to the next outage or the end (``window_s``), and with the
  dropout-free twin (``nocf``: the same scenario, obstacles included, without any dropout: the run
  the link would have given) the twin's max error over the outage and the ``RECOVERY_WINDOW_S``
  after it (``twin_max_error_m``): ``reference_trackable`` is False when that is over
  ``RECOVERED_M`` -- the arm cannot follow the reference there even without an outage (the torque
  limit, or an avoidance), so the outage's error is not the predictor's; and the outage's own error
  ``excess_max_error_m``, the max over the outage of the error beyond the twin's;
- per encounter (an obstacle within ``d_if`` of the obstacle-free twin run's arm, i.e. where the
  arm would have gone had it just tracked): the *needed* deviation ``max(0, d_uf - twin clearance)``
  (how far the tracking arm comes inside r + d_uf) and the *detour*, the largest distance between
  the EE and the twin's EE over the encounter and ``RECOVERY_WINDOW_S`` after it; and the time until
  the EE is back under 1 mm of the reference after it: ``recovery_1mm_s`` the error beyond the
  obstacle-free twin's back under 1 mm for good up to the next encounter (the twin has the same
  reference, noise and dropouts), ``recovery_1mm_abs_s`` the error itself.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ffsm_model import model as fm
from ffsm_model.clearance import body_clearances  # the one true clearance (re-exported here)

__all__ = ['Trace', 'body_clearances', 'scenario_metrics', 'screen', 'RECOVERED_M', 'RECOVERY_WINDOW_S',
           'TRACKED_M', 'intervals']

RECOVERED_M = 0.01          # CF recovery: error back under 10 mm [m]
TRACKED_M = 1e-3            # avoidance recovery: back under 1 mm [m]
RECOVERY_WINDOW_S = 2.0     # excluded from the undisturbed tracking figure after a disturbance [s]
BEFORE_S = 0.5              # an outage's 'error before' is the max error over this long before it [s]
TRACKED_BEFORE_M = 0.005    # ... and the arm was 'tracking' before it if that is under 5 mm [m]


@dataclass
class Trace:
    """One run at the control ticks (K ticks, n joints, m obstacles).

    t (K,) [s]; q (K, 3+n) [m, m, rad, rad..]; ref (K, 2) true reference [m]; tau (K, n) applied
    torque [N m]; obstacles (K, m, 5) true rows x, y, vx, vy, radius; link_up (K,) the leader
    published at this tick; cf (K,) the controller in CF mode (lambda >= 0.5); status / fallback (K,)
    the controller's codes (names in ``status_names`` / ``fallback_names``); step_ms (K,) controller
    step time [ms] (NaN where unknown); min_clearance_substep_m: the pure loop's clearance at every
    plant substep (NaN in graph mode).
    """
    t: np.ndarray
    q: np.ndarray
    ref: np.ndarray
    tau: np.ndarray
    obstacles: np.ndarray
    link_up: np.ndarray
    cf: np.ndarray
    status: np.ndarray
    fallback: np.ndarray
    step_ms: np.ndarray
    status_names: dict[int, str] = field(default_factory=dict)
    fallback_names: dict[int, str] = field(default_factory=dict)
    min_clearance_substep_m: float = math.nan
    qd: np.ndarray | None = None        # (K, 3+n) velocity [m/s, rad/s] where known (pure mode)


def intervals(mask: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs of True in a (K,) mask as half-open index pairs ``(i, j)``."""
    m = np.asarray(mask, bool)
    if not m.size:
        return []
    d = np.diff(np.concatenate([[0], m.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def _recovery(t: np.ndarray, err: np.ndarray, start: int, stop: int, thr: float) -> float:
    """Time from t[start] until err stays under thr up to index stop (inf if it never does)."""
    seg = err[start:stop]
    if not seg.size:
        return math.inf
    bad = np.flatnonzero(seg >= thr)
    if not bad.size:
        return 0.0
    if bad[-1] + 1 >= seg.size:
        return math.inf
    return float(t[start + bad[-1] + 1] - t[start])


def screen(model: fm.FfsmModel, q0: np.ndarray, obstacles: np.ndarray, d_uf: float,
           q_free: np.ndarray | None = None) -> list[str]:
    """The feasibility screen: reasons why no controller could avoid (empty: none).

    ``start_within_d_uf[j]``: obstacle j starts within d_uf of a body at the initial state;
    ``through_base[j]``: obstacle j comes within d_uf of the satellite base along the obstacle-free
    twin run (the base moves only by the arm's reaction: the arm cannot take it out of the way).
    obstacles : (K, m, 5) the true obstacle rows at the ticks of ``q_free`` (row 0: t = 0).
    """
    reasons = []
    if obstacles.size:
        d0 = body_clearances(model, q0[None, :], obstacles[:1])[0]               # (m, 1+n)
        for j in np.flatnonzero(d0.min(axis=1) <= d_uf):
            reasons.append(f'start_within_d_uf[{int(j)}]')
    if q_free is not None and obstacles.size:
        cl = body_clearances(model, q_free, obstacles)[:, :, 0]                  # base only (K, m)
        for j in np.flatnonzero(cl.min(axis=0) < d_uf):
            if f'start_within_d_uf[{int(j)}]' not in reasons:
                reasons.append(f'through_base[{int(j)}]')
    return reasons


def _pct(x: np.ndarray, p: float) -> float:
    x = x[np.isfinite(x)]
    return float(np.percentile(x, p)) if x.size else math.nan


def scenario_metrics(model: fm.FfsmModel, tr: Trace, *, d_uf: float, d_if: float, tau_max: np.ndarray,
                     settle_s: float, cf_timeout_s: float, free: Trace | None = None,
                     nocf: Trace | None = None) -> dict[str, Any]:
    """The campaign row of one run (flat dict of numbers, strings and lists; see the module doc).

    free : the same scenario without obstacles (the twin), for encounters and detours.
    nocf : the same scenario without dropouts (obstacles kept), for the outages' twin figures.
    """
    err_nocf = None
    if nocf is not None and nocf.q.shape == tr.q.shape:
        err_nocf = np.linalg.norm(fm.end_effector_position(model, nocf.q) - nocf.ref, axis=1)
    t, K = tr.t, tr.t.size
    h = float(np.median(np.diff(t))) if K > 1 else 0.01
    ee = fm.end_effector_position(model, tr.q)
    err = np.linalg.norm(ee - tr.ref, axis=1)
    row: dict[str, Any] = {'ticks': int(K), 'duration_s': float(K * h)}
    finite = np.all(np.isfinite(tr.q), axis=1) & np.all(np.isfinite(tr.tau), axis=1)
    row['non_finite'] = int(np.sum(~finite))
    tmax = np.broadcast_to(np.asarray(tau_max, float), (model.n,))
    row['max_tau_ratio'] = float(np.nanmax(np.abs(tr.tau) / tmax)) if K else math.nan

    # ---- clearance (independent geometry, every tick)
    m = tr.obstacles.shape[1] if tr.obstacles.ndim == 3 else 0
    row['obstacles'] = int(m)
    bodies = ['base'] + [f'link{i + 1}' for i in range(model.n)]
    if m:
        cl = body_clearances(model, tr.q, tr.obstacles)                 # (K, m, 1+n)
        per = cl.min(axis=0)                                            # (m, 1+n)
        row['min_clearance_per'] = {f'{j}:{bodies[b]}': float(per[j, b]) for j in range(m)
                                    for b in range(1 + model.n)}
        flat = cl.min(axis=2)                                           # (K, m)
        overall = flat.min(axis=1)                                      # (K,)
        k = int(np.argmin(overall))
        j = int(np.argmin(flat[k]))
        row.update(min_clearance_m=float(overall[k]), min_clearance_time_s=float(t[k]),
                   min_clearance_obstacle=j, min_clearance_body=bodies[int(np.argmin(cl[k, j]))],
                   collisions=int(sum(len(intervals(flat[:, jj] <= 0.0)) for jj in range(m))),
                   time_below_d_uf_s=float(np.sum(overall < d_uf) * h))
    else:
        row.update(min_clearance_m=math.inf, min_clearance_time_s=math.nan, min_clearance_obstacle=-1,
                   min_clearance_body='', collisions=0, time_below_d_uf_s=0.0, min_clearance_per={})
    row['min_clearance_substep_m'] = float(tr.min_clearance_substep_m)

    # ---- QP and step time
    sname = {int(k): v for k, v in tr.status_names.items()}
    fname = {int(k): v for k, v in tr.fallback_names.items()}
    st = np.nan_to_num(tr.status, nan=-1).astype(int)
    fb = np.nan_to_num(tr.fallback, nan=0).astype(int)
    row['status_counts'] = {sname.get(c, str(c)): int(np.sum(st == c)) for c in np.unique(st)}
    row['fallback_counts'] = {fname.get(c, str(c)): int(np.sum(fb == c)) for c in np.unique(fb) if c != 0}
    row['qp_solved'] = int(sum(v for k, v in row['status_counts'].items() if k.startswith('solved')))
    row['qp_iteration_cap'] = int(sum(v for k, v in row['status_counts'].items()
                                      if k in ('max_iter_reached', 'time_limit_reached')))
    row['fallbacks'] = int(np.sum(fb != 0))
    row['step_ms_p50'] = _pct(tr.step_ms, 50)
    row['step_ms_p99'] = _pct(tr.step_ms, 99)
    row['step_ms_max'] = float(np.nanmax(tr.step_ms)) if np.any(np.isfinite(tr.step_ms)) else math.nan

    # ---- disturbances: detected outages (controller in CF) and encounters (from the twin)
    disturbed = t < settle_s
    outages = []
    cf_runs = intervals(tr.cf)
    down_runs = intervals(~tr.link_up)
    row['dropped_messages'] = int(np.sum(~tr.link_up))
    row['longest_gap_s'] = float(max(((j - i) * h for i, j in down_runs), default=0.0))
    # where an obstacle comes within d_if of the obstacle-free twin's arm (without a twin, of the arm;
    # ``flat`` above): the encounters, and an outage's recovery is judged up to the next outage or the
    # next such encounter, whichever first
    twin = bool(m) and free is not None and free.q.shape == tr.q.shape
    clf = body_clearances(model, free.q, tr.obstacles).min(axis=2) if twin else None   # (K, m)
    near = ((clf if twin else flat).min(axis=1) < d_if) if m else np.zeros(K, bool)
    enc_start = np.array([i for i, _ in intervals(near)], int)
    for n_o, (i, j) in enumerate(cf_runs):
        # the outage: from the last message before the CF was detected to the link's return
        start = i
        while start > 0 and not tr.link_up[start - 1]:
            start -= 1
        nxt = cf_runs[n_o + 1][0] if n_o + 1 < len(cf_runs) else K
        later = enc_start[enc_start >= j]
        cut = bool(later.size and later[0] < nxt)
        nxt = int(later[0]) if cut else nxt
        # recovered: back within RECOVERED_M of what the arm does without the outage (the dropout-
        # free twin's error), for good up to the next outage or the end; a later error that the twin
        # has as well (the reference beyond the torque limit or the workspace) is not the outage's.
        # Without a twin, or when the twin is not comparable: the error itself (recovery_abs_s).
        rec_abs = _recovery(t, err, j, nxt, RECOVERED_M) if j < K else math.inf
        rec = rec_abs if err_nocf is None or j >= K else _recovery(
            t, np.maximum(err - err_nocf, 0.0), j, nxt, RECOVERED_M)
        before = err[max(0, start - int(round(BEFORE_S / h))):start]
        stop = min(K, j + int(round(RECOVERY_WINDOW_S / h)))
        o = {'start_s': float(t[start]), 'end_s': float(t[j - 1] + h), 'length_s': float((j - start) * h),
             'max_error_m': float(err[start:j].max()), 'recovery_s': rec, 'recovery_abs_s': rec_abs,
             'recovered': bool(math.isfinite(rec)), 'ongoing_at_end': bool(j >= K),
             'window_cut_by_encounter': cut,
             'window_s': float((nxt - j) * h),
             'error_before_m': float(before.max()) if before.size else math.nan,
             'tracking_before': bool(before.size and before.max() < TRACKED_BEFORE_M)}
        if err_nocf is not None:
            o['twin_max_error_m'] = float(err_nocf[start:stop].max())
            o['reference_trackable'] = bool(o['twin_max_error_m'] < RECOVERED_M)
            # the outage's own error: beyond what the arm does with the link up (same obstacles)
            o['excess_max_error_m'] = float(np.maximum(err[start:j] - err_nocf[start:j], 0.0).max())
        outages.append(o)
        disturbed[start:stop] = True
    row['outages'] = outages
    row['cf_events'] = len(outages)

    encounters = []
    if twin:
        ee_free = fm.end_effector_position(model, free.q)
        # the error beyond the obstacle-free twin's (same reference, noise and dropouts): what the
        # avoidance left; under pose noise the error itself is never under 1 mm for long
        excess = np.maximum(err - np.linalg.norm(ee_free - free.ref, axis=1), 0.0)
        runs = []
        for jj in range(m):
            for i, j in intervals(clf[:, jj] < d_if):
                runs.append((i, j, jj))
        runs.sort()
        for n_e, (i, j, jj) in enumerate(runs):
            stop = min(K, j + int(round(RECOVERY_WINDOW_S / h)))
            dev = float(np.max(np.linalg.norm(ee[i:stop] - ee_free[i:stop], axis=1)))
            needed = float(max(0.0, d_uf - clf[i:j, jj].min()))
            nxt = runs[n_e + 1][0] if n_e + 1 < len(runs) else K
            rec_abs = _recovery(t, err, j, max(nxt, j), TRACKED_M) if j < K else math.inf
            rec = _recovery(t, excess, j, max(nxt, j), TRACKED_M) if j < K else math.inf
            encounters.append({'obstacle': int(jj), 'start_s': float(t[i]), 'end_s': float(t[j - 1] + h),
                               'needed_m': needed, 'detour_m': dev,
                               'twin_min_clearance_m': float(clf[i:j, jj].min()),
                               'twin_min_clearance_time_s': float(t[i + int(np.argmin(clf[i:j, jj]))]),
                               'recovery_1mm_s': rec,
                               'recovery_1mm_abs_s': rec_abs, 'window_s': float(max(nxt - j, 0) * h)})
            disturbed[i:stop] = True
        row['twin_min_clearance_m'] = float(clf.min())
    elif m:
        # no twin: encounters where the real arm is within d_if (no needed / detour figures)
        for i, j in intervals(near):
            disturbed[i:min(K, j + int(round(RECOVERY_WINDOW_S / h)))] = True
    row['encounters'] = encounters
    row['encounter_count'] = len(encounters)
    ok = ~disturbed
    row['undisturbed_fraction'] = float(np.mean(ok)) if K else 0.0
    row['tracking_rms_m'] = float(np.sqrt(np.mean(err[ok] ** 2))) if np.any(ok) else math.nan
    row['tracking_max_m'] = float(err[ok].max()) if np.any(ok) else math.nan
    row['rms_error_m'] = float(np.sqrt(np.mean(err ** 2))) if K else math.nan
    row['max_error_m'] = float(err.max()) if K else math.nan
    return row


def status_names() -> tuple[dict[int, str], dict[int, str]]:
    """The controller's status and fallback code names (imported here so a bag-only caller can
    name them)."""
    from ffsm_interfaces.step_info import FALLBACK_CODES
    from ffsm_interfaces.step_info import STATUS_CODES
    return {v: k for k, v in STATUS_CODES.items()}, {v: k for k, v in FALLBACK_CODES.items()}


def trace_from_run(run: Any, ref_fn: Callable[[np.ndarray], np.ndarray],
                   obstacle_fn: Callable[[float], np.ndarray], h: float) -> Trace:
    """A :class:`Trace` from a recorded run (``ffsm_eval.evaluation.RunData``): the simulator's
    states at the ticks; the true reference and obstacles from the scenario's own definitions
    (``ref_fn(t (K,)) -> (K, 2)``, ``obstacle_fn(t) -> (m, 5)``); the leader's link state and the
    controller's step records aligned to the ticks."""
    t = np.asarray(run.state_t, float)
    K = t.size
    ref = np.asarray(ref_fn(t), float).reshape(K, 2)
    obs = np.array([obstacle_fn(float(tk)) for tk in t]) if K else np.zeros((0, 0, 5))
    if obs.ndim != 3:
        obs = obs.reshape(K, -1, 5)
    link_up = np.ones(K, bool)
    if run.gt_t.size and 'published' in run.gt:
        idx = np.clip(np.searchsorted(run.gt_t, t - 1e-9), 0, run.gt_t.size - 1)
        link_up = run.gt['published'][idx] > 0.5
    st = run.step
    nan = np.full(K, np.nan)

    def col(name: str, default: np.ndarray) -> np.ndarray:
        if not st or name not in st or not st['t_s'].size:
            return default
        idx = np.searchsorted(st['t_s'], t - 1e-9)
        hit = (idx < st['t_s'].size) & (np.abs(st['t_s'][np.clip(idx, 0, st['t_s'].size - 1)] - t) < 0.5 * h)
        out = default.copy()
        out[hit] = st[name][idx[hit]]
        return out

    cf = col('lambda_cf', np.zeros(K)) >= 0.5
    sn, fn_ = status_names()
    n = run.model.n
    tau = np.stack([col(f'tau_{i + 1}', np.full(K, np.nan)) for i in range(n)], axis=1) if K else np.zeros((0, n))
    if K > 1 and run.effort.size and not np.any(np.isfinite(tau)):
        # no step records: effort at tick k+1 is the torque applied over [t_k, t_k+1]
        tau[:-1] = run.effort[1:]
        tau[-1] = tau[-2]
    return Trace(t=t, q=run.q, ref=ref, tau=tau, obstacles=obs, link_up=link_up, cf=cf,
                 status=col('status', nan), fallback=col('fallback', np.zeros(K)), step_ms=col('step_ms', nan),
                 status_names=sn, fallback_names=fn_)
