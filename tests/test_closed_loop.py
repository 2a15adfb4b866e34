"""Closed loop without ROS against the RK4 plant (ffsm_sim.plant), the paper's circle, h = 0.01 s,
|tau| <= 10 N m. Scenario numbers: docs/controller.md."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ffsm_model import model as fm
from ffsm_eval.closed_loop import circle, run_closed_loop, second_lap_error
from ffsm_nmpc_node.config import NmpcConfig
from ffsm_interfaces.step_info import FALLBACK_CODES
from ffsm_interfaces.step_info import STATUS_CODES

MODEL = fm.default_model()

# the paper's obstacle as designed in docs/controller.md: a disc of radius 0.1 m on a circular path
# (radius 0.4 m, 0.4 m/s, clockwise) centred 1.4 m from the origin at polar angle 3.0 rad; its centre reaches
# the reference circle once per 2 pi s, when the EE arrives there (T1 = 3 + 2 pi, T2 = T1 + 2 pi)
OBS_PHI, OBS_RC, OBS_RHO, OBS_R, OBS_V = 3.0, 1.4, 0.4, 0.1, 0.4
T1 = OBS_PHI + 2 * math.pi
T2 = T1 + 2 * math.pi


def paper_obstacle(t: float) -> np.ndarray:
    c = OBS_RC * np.array([math.cos(OBS_PHI), math.sin(OBS_PHI)])
    w = OBS_V / OBS_RHO
    th = OBS_PHI + math.pi - w * (t - T1)
    p = c + OBS_RHO * np.array([math.cos(th), math.sin(th)])
    v = OBS_V * np.array([math.sin(th), -math.cos(th)])
    return np.array([[p[0], p[1], v[0], v[1], OBS_R]])


def test_second_lap_error_with_relinearisation_along_the_horizon():
    cfg = NmpcConfig()
    log = run_closed_loop(MODEL, cfg, 2 * math.pi + 1.0)
    rms, mx = second_lap_error(log)
    assert rms <= 1e-4 and mx <= 5e-4, (rms, mx)
    assert np.all(np.abs(log.tau) <= 10.0 + 1e-12)
    assert not np.any(log.fallback[log.t >= 2 * math.pi] != FALLBACK_CODES['none'])


def test_frozen_jacobian_is_worse_than_relinearised():
    cfg = NmpcConfig(relinearize=False)
    log = run_closed_loop(MODEL, cfg, 2 * math.pi + 0.5)
    rms, _ = second_lap_error(log)
    assert rms > 1.5e-4


def test_cf_windows_the_circle_predictor_keeps_the_error_under_2cm():
    win = [(5.0, 7.0), (8.0, 10.0)]
    link_up = lambda t: not any(a <= t < b for a, b in win)  # noqa: E731
    errs = {}
    for kind in ('circle', 'poly'):
        log = run_closed_loop(MODEL, NmpcConfig(predictor=kind), 10.2, link_up=link_up)
        inside = np.zeros_like(log.t, bool)
        settled = np.zeros_like(log.t, bool)
        for a, b in win:
            inside |= (log.t >= a) & (log.t < b)
            settled |= (log.t >= a + 0.1) & (log.t < b)
        errs[kind] = float(log.err[inside].max())
        assert np.all(log.lambda_cf[settled] == 1.0)
        assert np.all(log.lambda_cf[(log.t > 4.0) & (log.t < 4.9)] == 0.0)
    assert errs['circle'] <= 0.02, errs


@pytest.mark.parametrize('kw', [{'predictor': 'circle', 'max_prediction_horizon': 0.5},
                                {'predictor': 'auto', 'trusted_prediction_horizon': 0.5}])
def test_long_cf_brings_the_arm_to_rest_and_resumes(kw):
    cfg = NmpcConfig(**kw)
    link_up = lambda t: not (5.0 <= t < 8.0)  # noqa: E731
    log = run_closed_loop(MODEL, cfg, 9.5, link_up=link_up)
    brake = log.mode == 1
    assert np.any(brake) and log.t[brake].min() == pytest.approx(5.5 + 0.01, abs=0.02)
    k = np.searchsorted(log.t, 7.95)
    assert np.max(np.abs(log.q[k, 3:] - log.q[k - 20, 3:])) < 0.01          # at rest before the link returns
    assert np.all(log.mode[log.t > 8.1] == 0)


@pytest.mark.slow
def test_paper_obstacle_is_avoided_twice_and_tracking_recovers():
    cfg = NmpcConfig()
    t_end = T2 + 2.5
    log = run_closed_loop(MODEL, cfg, t_end, obstacles=paper_obstacle, check_substeps=True)
    assert log.clearance.min() >= cfg.d_uf, log.clearance.min()
    # every failed QP was handled by a fallback (a finite, limited torque was always sent)
    failed = ~np.isin(log.status, [STATUS_CODES['solved'], STATUS_CODES['solved_inaccurate'],
                                   STATUS_CODES['max_iter_reached'], STATUS_CODES['time_limit_reached']])
    assert np.all(log.fallback[failed] != FALLBACK_CODES['none'])
    assert np.all(np.isfinite(log.tau)) and np.all(np.abs(log.tau) <= 10.0 + 1e-12)
    # visible avoidance at both encounters
    for T in (T1, T2):
        sel = (log.t > T - 1.0) & (log.t < T + 1.0)
        assert log.err[sel].max() > 0.02
    # "passed": the disc is wholly outside the reference circle again after T2
    p = np.array([paper_obstacle(t)[0, :2] for t in log.t])
    outside = np.linalg.norm(p, axis=1) - OBS_R >= 1.0
    t_pass = log.t[(log.t > T2) & outside].min()
    after = log.t >= t_pass + 1.5
    assert np.any(after) and log.err[after].max() < 1e-3
