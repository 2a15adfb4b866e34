"""Rejoin after a CF (issue 14 item 3): the minimum-time re-timing of the leader's path."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ffsm_nmpc_node.config import NmpcConfig
from ffsm_nmpc_node.reference import ReferenceTracker, catch_up
from virtual_leader import trajectories as tj

H = 0.01


def _feedback_time(lag, rate, a, rate_max, dt=1e-4):
    """Arrival time of the classic time-optimal feedback for the lag's double integrator
    (``u = -a sign(L + L'|L'| / 2a)``, held at the rate bound): an independent check."""
    x, v, t = lag, 1.0 - rate, 0.0
    lo, hi = 1.0 - rate_max, 1.0
    while abs(x) > 1e-4 or abs(v) > 1e-2:
        sw = x + v * abs(v) / (2 * a)
        u = -a * math.copysign(1.0, sw) if abs(sw) > 1e-9 else -a * math.copysign(1.0, v)
        v_new = min(max(v + u * dt, lo), hi)
        x += 0.5 * (v + v_new) * dt
        v = v_new
        t += dt
        assert t < 100
    return t


@pytest.mark.parametrize('lag, rate', [(2.5, 0.0), (0.3, 0.0), (0.05, 1.0), (0.2, 1.4), (1.0, 0.5),
                                       (-0.5, 1.0), (-0.5, 0.0)])
def test_catch_up_is_the_minimum_time_profile_within_its_bounds(lag, rate):
    a, rmax = 1.0, 1.5
    p = catch_up(3.0, lag, rate, a, rmax)
    t = 3.0 + np.linspace(0.0, p.T + 1.0, 40001)
    s = p.s(t)
    sd = np.gradient(s, t)
    sdd = np.diff(sd) / np.diff(t)
    assert s[0] == pytest.approx(3.0 - lag, abs=1e-12) and sd[0] == pytest.approx(rate, abs=1e-3)
    assert np.all(sd >= -1e-9) and np.all(sd <= rmax + 1e-9)
    assert np.max(np.abs(sdd[2:-2])) <= a * (1 + 1e-6) + 1e-6 or np.sort(np.abs(sdd))[-4] <= a + 1e-6
    after = t >= 3.0 + p.T
    assert np.allclose(s[after], t[after], atol=1e-12)                 # s(t) = t once caught up
    assert np.max(np.abs(s - t)) <= abs(lag) + 1e-12 or lag < 0 or rate < 1
    # the time-optimal feedback arrives at the same time (to its discretisation)
    assert p.T == pytest.approx(_feedback_time(lag, rate, a, rmax), abs=0.02)


def test_catch_up_closed_forms():
    # from rest, lag 2.5 s, |s''| <= 1, s' <= 1.5: accelerate 1.5 s, cruise 5.5 s, decelerate 0.5 s
    assert catch_up(0.0, 2.5, 0.0, 1.0, 1.5).T == pytest.approx(7.5, abs=1e-12)
    # no rate bound reached: T = (v0 + 2 sqrt(a L0 + v0^2 / 2)) / a, v0 = 1 - rate0
    p = catch_up(0.0, 0.05, 1.0, 2.0, 3.0)
    assert p.T == pytest.approx(2 * math.sqrt(0.05 * 2.0) / 2.0, abs=1e-12)
    assert catch_up(0.0, 0.0, 1.0, 1.0, 1.5).T == 0.0
    # a larger acceleration or rate bound never takes longer
    assert catch_up(0.0, 2.5, 0.0, 2.0, 1.5).T < 7.5 and catch_up(0.0, 2.5, 0.0, 1.0, 2.0).T < 7.5
    with pytest.raises(ValueError, match='rate_max'):
        catch_up(0.0, 1.0, 0.0, 1.0, 1.0)


def _circle(t):
    return tj.circle().position(np.asarray(t, float))


def _feed(tr, k0, k1):
    for k in range(k0, k1):
        t = k * H
        tr.on_pose(t, _circle(np.array([t]))[0])
        tp = t + H * np.arange(1, 21)
        tr.on_preview(tp, _circle(tp))


def test_tracker_rejoin_re_times_the_path_and_ends_on_the_real_time_reference():
    cfg = NmpcConfig(predictor='circle', rejoin=True, rejoin_accel=1.0, rejoin_speed=1.5)
    tr = ReferenceTracker(cfg)
    for k in range(300):
        _feed(tr, k, k + 1)
        tr.horizon(k * H, k * H + H * np.arange(1, 21))
    degraded = [tr.horizon(k * H, k * H + H * np.arange(1, 21))[2].degraded for k in range(300, 900)]
    assert degraded[-1]                                   # braked after max_prediction_horizon
    tau_stop = 7.5                                        # the arm stopped on the path, at rest
    p0 = _circle(np.array([tau_stop]))[0]
    rej, Rs = [], []
    for k in range(900, 2000):
        t = k * H
        _feed(tr, k, k + 1)
        times = t + H * np.arange(1, 21)
        R, lam, info = tr.horizon(t, times, ee=(p0, np.zeros(2)))
        rej.append(info.rejoin)
        if k >= 903:
            Rs.append((t, times, R))
        if k == 903:
            plan = tr.last_plan
            assert info.rejoin and tr.rejoins == 1
            # starts where the arm is (nearest path point, at rest), lag t - tau_stop
            assert plan.s([t])[0] == pytest.approx(tau_stop, abs=0.01)
            assert plan.T == pytest.approx(catch_up(0, t - tau_stop, 0.0, 1.0, 1.5).T, abs=0.03)
    T_end = plan.t0 + plan.T
    for t, times, R in Rs:
        # on the path: the paper circle (linear interpolation of 10 ms samples: h^2 / 8 chord error)
        assert np.allclose(np.linalg.norm(R, axis=1), 1.0, atol=2e-5)
        if t >= T_end:                                    # caught up: the real-time reference
            assert np.allclose(R, _circle(times), atol=1e-12)
        else:                                             # the re-timed one: rho(s(t))
            assert np.allclose(R, _circle(plan.s(times)), atol=2e-5)
    assert any(rej) and not rej[-1] and tr.rejoins == 1


def test_no_rejoin_when_the_arm_is_on_the_reference_after_a_bridged_outage():
    tr = ReferenceTracker(NmpcConfig(predictor='circle', rejoin=True))
    _feed(tr, 0, 300)
    for k in range(300, 400):                            # 1 s outage: bridged, no brake
        assert not tr.horizon(k * H, k * H + H * np.arange(1, 21))[2].degraded
    for k in range(400, 420):
        _feed(tr, k, k + 1)
        t = k * H
        p = _circle(np.array([t]))[0]
        R, _, info = tr.horizon(t, t + H * np.arange(1, 21), ee=(p, np.array([-p[1], p[0]])))
        assert not info.rejoin
    assert tr.rejoins == 0


def test_closed_loop_recovers_under_1mm_within_the_catch_up_bound_after_a_brake():
    """Paper circle, ``circle`` predictor braking 0.3 s into a 1 s outage: with the rejoin the EE is
    under 1 mm for good by the catch-up time of the largest possible lag (the brake's start to the
    link's return, the arm at rest: the re-timing is monotone in both) plus a settling time."""
    from ffsm_model import model as fm
    from ffsm_eval.closed_loop import on_reference_velocity, run_closed_loop
    from ffsm_model.ik import initial_configuration
    # the default bounds (1 m/s^2, 1.5x): followable under the 10 N m limits (measured: 3x / 3 m/s^2
    # are not, the arm falls behind its re-timed reference)
    cfg = NmpcConfig(predictor='circle', max_prediction_horizon=0.3, rejoin=True)
    model = fm.default_model()
    a, b = 4.0, 5.0
    q0 = initial_configuration(model, (1.0, 0.0))
    qd0 = on_reference_velocity(model, q0, (0.0, 1.0))
    log = run_closed_loop(model, cfg, b + 5.0, link_up=lambda t: not (a <= t < b), q0=q0, qd0=qd0)
    assert log.err[(log.t > 3.0) & (log.t < a)].max() < 1e-3      # on the reference before
    assert log.err[log.t >= b].max() > 0.05                         # the brake left it far behind
    lag_max = b - (a + cfg.max_prediction_horizon)
    bound = catch_up(0.0, lag_max, 0.0, cfg.rejoin_accel, cfg.rejoin_speed).T + 0.5
    late = log.t >= b + bound
    assert log.err[late].max() < 1e-3, (bound, log.err[late].max())
