"""Reference predictors (Eq. 23-25) and the CF tracker (Section 4.3)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ffsm_nmpc_node import predictor as P
from ffsm_nmpc_node.config import NmpcConfig
from ffsm_nmpc_node.obstacles import ObstacleTracker
from ffsm_nmpc_node.reference import ReferenceTracker


def _circle(t):
    return np.column_stack([np.cos(t), np.sin(t)])


def test_cramer_equals_determinant_definition_and_solve():
    rng = np.random.default_rng(0)
    M = rng.normal(size=(4, 4)) + 4 * np.eye(4)
    b = rng.normal(size=(4, 2))
    a = P.cramer_solve(M, b)
    assert np.allclose(a, np.linalg.solve(M, b), atol=1e-12)
    Mi = M.copy(); Mi[:, 2] = b[:, 1]
    assert a[2, 1] == pytest.approx(np.linalg.det(Mi) / np.linalg.det(M), rel=1e-12)


@pytest.mark.parametrize('N', [10, 40])
def test_cramer_fit_equals_least_squares_at_K5_with_scaled_time(N):
    t = 3.0 + 0.01 * np.arange(N)
    r = _circle(t)
    coef, t0, scale, cond = P.fit_polynomial(t, r, 5)
    tau = (t - t0) / scale
    assert tau[0] == 0.0 and tau[-1] == pytest.approx(1.0)
    V = tau[:, None] ** np.arange(6)
    ls = np.linalg.lstsq(V, r, rcond=None)[0]
    assert np.isfinite(cond) and cond > 1.0
    # normal equations + Cramer: forward error ~ cond(M) eps (the lstsq reference is far better,
    # ~ sqrt(cond(M)) eps). Measured on two machines: at most 0.1 cond(M) eps |.|, N = 10..100;
    # the bound allows (K + 1) cond(M) eps |.| (a machine- and BLAS-independent margin of ~50x)
    eps = np.finfo(float).eps
    assert np.max(np.abs(V @ coef - V @ ls)) <= 6 * cond * eps * np.max(np.abs(V @ ls))
    assert np.max(np.abs(coef - ls)) <= 6 * cond * eps * np.max(np.abs(ls))


def test_raw_seconds_would_be_singular_the_scaled_fit_is_not():
    t = 100.0 + 0.01 * np.arange(40)
    M_raw, _ = P.normal_equations(t, _circle(t), 3)
    assert np.linalg.cond(M_raw) > 1e15
    assert P.fit_polynomial(t, _circle(t), 3)[3] < 1e6


def test_normal_equation_rhs_is_sum_r_t_power():
    t = np.array([0.0, 0.5, 1.0]); r = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    _, b = P.normal_equations(t, r, 2)
    assert np.allclose(b[:, 0], [9.0, 0.5 * 3 + 5, 0.25 * 3 + 5])


def test_predictors_on_a_circle():
    t = 2.0 + 0.01 * np.arange(40)
    tq = t[-1] + 0.01 * np.arange(1, 201)               # 2 s ahead
    truth = _circle(tq)
    err = {k: np.linalg.norm(P.predict(k, t, _circle(t), tq, K=5).xy - truth, axis=1).max()
           for k in ('hold', 'poly', 'circle')}
    assert err['circle'] < 1e-9
    assert err['poly'] < 0.5 and err['hold'] > 1.0
    # a straight line: the circle fit falls back to a line, exactly
    line = np.column_stack([0.3 * t, 1.0 - 0.2 * t])
    p = P.predict('circle', t, line, tq)
    assert p.code == P.PREDICTOR_CODES['circle_line_fallback']
    assert np.allclose(p.xy, np.column_stack([0.3 * tq, 1.0 - 0.2 * tq]), atol=1e-9)


def test_cf_detection_hysteresis_and_degradation():
    cfg = NmpcConfig(cf_timeout=0.05, cf_clear_count=3, max_prediction_horizon=1.0, predictor='circle')
    tr = ReferenceTracker(cfg)
    h = 0.01
    horizon = lambda t: t + h * np.arange(1, 21)  # noqa: E731
    for k in range(100):
        t = k * h
        tr.on_pose(t, _circle(t)[0])
        tr.on_preview(horizon(t), _circle(horizon(t)))
        R, lam, info = tr.horizon(t, horizon(t))
        assert lam == 0.0 and not info.cf
    assert np.allclose(R, _circle(horizon(t)), atol=1e-12)
    t_last = t
    # link down: CF once older than the timeout
    seen_cf = None
    for k in range(100, 250):
        t = k * h
        R, lam, info = tr.horizon(t, horizon(t))
        if info.cf and seen_cf is None:
            seen_cf = t
    assert seen_cf == pytest.approx(t_last + 0.06)
    assert lam == 1.0 and info.predictor == P.PREDICTOR_CODES['circle'] and info.degraded
    assert np.max(np.linalg.norm(R - _circle(horizon(t)), axis=1)) < 1e-6
    # back: CF cleared only after cf_clear_count fresh messages
    flags = []
    for k in range(250, 255):
        t = k * h
        tr.on_pose(t, _circle(t)[0])
        flags.append(tr.horizon(t, horizon(t))[2].cf)
    assert flags == [True, True, False, False, False]
    assert tr.cf_events == 1


def test_obstacle_tracker_extrapolates_with_a_growing_margin():
    cfg = NmpcConfig(obstacle_timeout=0.05, obstacle_margin_rate=0.2)
    ot = ObstacleTracker(cfg)
    assert ot.current(0.0).shape == (0, 5)
    ot.update(1.0, [[0.0, 0.0, 0.4, 0.0, 0.1]])
    assert np.allclose(ot.current(1.02), [[0.008, 0.0, 0.4, 0.0, 0.1]])
    assert np.allclose(ot.current(1.55), [[0.22, 0.0, 0.4, 0.0, 0.1 + 0.2 * 0.5]])
    assert not ot.update(1.1, [[0.0, 0.0, math.nan, 0.0, 0.1]])
    assert not ot.update(1.1, [[0.0, 0.0, 0.1]])
    assert ot.rejected == {'bad_shape': 1, 'non_finite': 1}
