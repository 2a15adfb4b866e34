"""Property-based tests (hypothesis) of the controller's pure core.

Stated input ranges (what the tests draw from; docs/reliability.md repeats them):

- state: base position |x0|, |y0| <= 2 m, attitude |psi0| <= pi, joint angles |theta_i| <= 2 pi,
  base rate and joint rates |qd_i| <= 3 (m/s, rad/s);
- reference: every point of the (Np, 2) horizon in [-4, 4]^2 m (far outside the workspace included);
- obstacles: 0..3 discs, centre in [-3, 3]^2 m (overlapping the arm included), velocity
  |v| <= 2 m/s per axis, radius 0.01..1 m;
- mode: track or brake.

Properties: ``NmpcController.step`` returns finite torques within ``tau_max`` and a status / fallback
from the documented code tables, for a fresh controller and for one carried across many examples
(warm starts from unrelated previous states); with NaN / Inf anywhere in the input it still returns
a finite torque within the limits, flagged non_finite. The predictors and the CF tracker never
return non-finite values for finite, strictly increasing samples.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ffsm_model import model as fm
from ffsm_nmpc_node.config import NmpcConfig
from ffsm_nmpc_node.mpc import NmpcController
from ffsm_interfaces.step_info import MODE_CODES
from ffsm_interfaces.step_info import FALLBACK_CODES
from ffsm_interfaces.step_info import STATUS_CODES
from ffsm_nmpc_node.obstacles import ObstacleTracker
from ffsm_nmpc_node.predictor import predict
from ffsm_interfaces.step_info import PREDICTOR_CODES
from ffsm_nmpc_node.reference import ReferenceTracker

MODEL = fm.default_model()
N = MODEL.n
CFG = NmpcConfig(max_obstacles=2, Np=12, Nc=4, tau_max=(10.0, 6.0))
TAU_MAX = np.array([10.0, 6.0])
SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow],
                    database=None)

finite = st.floats(allow_nan=False, allow_infinity=False)


def vec(lo: float, hi: float, n: int):
    return st.lists(st.floats(lo, hi, allow_nan=False), min_size=n, max_size=n).map(np.array)


state = st.tuples(vec(-2, 2, 2), st.floats(-math.pi, math.pi), vec(-2 * math.pi, 2 * math.pi, N),
                  vec(-3, 3, 3 + N)).map(lambda s: (np.concatenate([s[0], [s[1]], s[2]]), s[3]))
reference = st.lists(vec(-4, 4, 2), min_size=CFG.Np, max_size=CFG.Np).map(np.array)
obstacle = st.tuples(vec(-3, 3, 2), vec(-2, 2, 2), st.floats(0.01, 1.0)).map(
    lambda o: np.concatenate([o[0], o[1], [o[2]]]))
obstacles = st.lists(obstacle, min_size=0, max_size=3).map(lambda L: np.array(L).reshape(-1, 5))
mode = st.sampled_from(['track', 'brake'])

_SHARED = NmpcController(MODEL, CFG)     # carried across examples: warm starts from unrelated states


def check_result(res) -> None:
    assert res.tau.shape == (N,)
    assert np.all(np.isfinite(res.tau)), res.tau
    assert np.all(np.abs(res.tau) <= TAU_MAX * (1 + 1e-12)), res.tau
    assert res.status in STATUS_CODES.values()
    assert res.fallback in FALLBACK_CODES.values()
    assert res.mode in MODE_CODES.values()
    assert np.all(np.isfinite(res.u))


@SETTINGS
@given(state, reference, obstacles, mode)
def test_step_fresh_controller_finite_within_limits(s, R, obs, md):
    q, qd = s
    ctrl = NmpcController(MODEL, CFG)
    res = ctrl.step(0.0, q, qd, R, obs, mode=md)
    check_result(res)
    if res.fallback == FALLBACK_CODES['none']:
        assert res.status in (STATUS_CODES['solved'], STATUS_CODES['solved_inaccurate'],
                              STATUS_CODES['max_iter_reached'], STATUS_CODES['time_limit_reached'])
        assert np.all(np.isfinite(res.predicted_ee))


@SETTINGS
@given(st.lists(st.tuples(state, reference, obstacles, mode), min_size=1, max_size=4))
def test_step_shared_controller_sequences(steps):
    for k, ((q, qd), R, obs, md) in enumerate(steps):
        check_result(_SHARED.step(0.01 * k, q, qd, R, obs, mode=md))


bad = st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308])


@SETTINGS
@given(state, reference, obstacles, st.sampled_from(['q', 'qd', 'R', 'obs']), bad,
       st.integers(0, 10 ** 6))
def test_step_hostile_values_give_safe_torque(s, R, obs, where, value, idx):
    q, qd = (a.copy() for a in s)
    if where == 'obs' and obs.shape[0] == 0:
        obs = np.array([[0.5, 0.5, 0.0, 0.0, 0.1]])
    arr = {'q': q, 'qd': qd, 'R': R, 'obs': obs}[where]
    arr.reshape(-1)[idx % arr.size] = value
    ctrl = NmpcController(MODEL, CFG)
    res = ctrl.step(0.0, q, qd, R, obs)
    check_result(res)
    if not math.isfinite(value):
        assert res.status == STATUS_CODES['non_finite'] and res.fallback != FALLBACK_CODES['none']
        assert ctrl.counters['non_finite_input'] == 1


# ------------------------------------------------------------------------------------- predictors

@st.composite
def samples(draw):
    """Strictly increasing finite times (spacing 1 ns..5 s, clusters included) and finite positions (|r| <= 100 m)."""
    m = draw(st.integers(1, 60))
    t0 = draw(st.floats(-1e4, 1e4))
    gaps = draw(st.lists(st.one_of(st.floats(1e-6, 1.0), st.sampled_from([1e-9, 1e-7, 5.0])),
                         min_size=m - 1, max_size=m - 1))      # clustered times included
    t = t0 + np.concatenate([[0.0], np.cumsum(gaps)])
    if np.any(np.diff(t) <= 0):          # rounding at large t0 could merge two times
        t = t0 + np.arange(m) * 1e-3 if abs(t0) < 1e3 else np.arange(m) * 1e-3
    kind_r = draw(st.sampled_from(['random', 'circle', 'line', 'constant']))
    if kind_r == 'random':
        r = np.array(draw(st.lists(vec(-100, 100, 2), min_size=m, max_size=m)))
    else:
        a = draw(st.floats(0.01, 10)); w = draw(st.floats(-5, 5)); c = draw(vec(-10, 10, 2))
        tau = t - t[0]
        if kind_r == 'circle':
            r = c + a * np.column_stack([np.cos(w * tau), np.sin(w * tau)])
        elif kind_r == 'line':
            r = c + np.column_stack([a * tau, w * tau])
        else:
            r = np.broadcast_to(c, (m, 2)).copy()
    horizon = draw(st.floats(0.0, 10.0))
    tq = t[-1] + np.linspace(0.0, horizon, draw(st.integers(1, 50)))
    return t, r, tq


@settings(max_examples=200, deadline=None, database=None)
@given(samples(), st.sampled_from(['poly', 'circle', 'hold', 'auto', 'conic', 'fourier', 'cv', 'ca']), st.integers(0, 12))
def test_predictors_never_non_finite(smp, kind, K):
    t, r, tq = smp
    with np.errstate(all='ignore'):
        p = predict(kind, t, r, tq, K)
    assert p.xy.shape == (len(tq), 2)
    assert np.all(np.isfinite(p.xy)), (kind, K, p)
    assert p.code in PREDICTOR_CODES.values()


@settings(max_examples=100, deadline=None, database=None)
@given(samples(), st.lists(st.tuples(st.one_of(st.floats(-1e6, 1e6), bad),
                                     st.floats(allow_nan=True, allow_infinity=True)), max_size=5),
       st.floats(0.0, 20.0), st.sampled_from(['poly', 'circle', 'hold', 'auto', 'conic', 'fourier', 'cv', 'ca']))
def test_reference_tracker_horizon_finite(smp, junk, dt, kind):
    """Real samples interleaved with junk (NaN, Inf, out of order) -> horizon always finite."""
    t, r, _ = smp
    tr = ReferenceTracker(NmpcConfig(predictor=kind, predictor_N=20, predictor_K=5))
    for i, (ti, ri) in enumerate(zip(t, r)):
        tr.on_pose(float(ti), ri)
        if i < len(junk):
            jt, jx = junk[i]
            tr.on_pose(jt, [jx, 0.0])
            tr.on_preview([ti + 0.01, jt], [[jx, jx], [0.0, 0.0]])
    times = t[-1] + dt + 0.01 * np.arange(1, 21)
    with np.errstate(all='ignore'):
        R, lam, info = tr.horizon(float(t[-1] + dt), times)
    assert R.shape == (20, 2) and np.all(np.isfinite(R))
    assert lam in (0.0, 1.0)
    assert info.predictor in PREDICTOR_CODES.values()


@settings(max_examples=100, deadline=None, database=None)
@given(obstacles, st.floats(0.0, 100.0), st.floats(0.0, 1e3))
def test_obstacle_tracker_margin_grows_and_stays_finite(obs, t0, age):
    cfg = NmpcConfig()
    tr = ObstacleTracker(cfg)
    assert tr.update(t0, obs)
    cur = tr.current(t0 + age)
    assert cur.shape == obs.shape and np.all(np.isfinite(cur))
    if obs.shape[0]:
        grown = max(0.0, age - cfg.obstacle_timeout) * cfg.obstacle_margin_rate
        np.testing.assert_allclose(cur[:, 4], obs[:, 4] + grown, rtol=1e-12, atol=1e-9)
    assert not tr.update(t0, np.full((1, 5), np.nan)) and tr.rejected['non_finite'] == 1
    assert not tr.update(t0, np.zeros((2, 4))) and tr.rejected['bad_shape'] == 1
