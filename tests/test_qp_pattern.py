"""The QP that OSQP solves is the QP the controller builds (pure, no ROS).

The controller writes its dense QP data into fixed CSC patterns (``_A_pattern``, ``_P_pattern``);
an entry of the dense data outside the pattern would be dropped silently and OSQP would solve a
different problem (it did: the torque rows kept only the diagonal of H).
"""
from __future__ import annotations

import numpy as np
import pytest

from ffsm_model import model as fm
from ffsm_nmpc_node.closed_loop import initial_configuration
from ffsm_nmpc_node.config import NmpcConfig
from ffsm_nmpc_node import mpc
from ffsm_nmpc_node.mpc import STATUS_CODES, NmpcController

MODEL = fm.default_model()


def _state(thd):
    q0 = initial_configuration(MODEL, (1.0, 0.3))
    qd0 = np.zeros(MODEL.dof)
    qd0[3:] = thd
    qd0[:3] = fm.base_velocity(MODEL, q0, qd0[3:])
    return q0, qd0


@pytest.mark.parametrize('cfg', [NmpcConfig(), NmpcConfig(Np=12, Nc=4, torque_stride=1, damper_stride=3,
                                                          max_obstacles=2),
                                 NmpcConfig(theta_min=(-3.0,), theta_max=(3.0,), theta_dot_max=(2.0,))])
@pytest.mark.parametrize('mode', ['track', 'brake'])
def test_dense_qp_lies_inside_the_solver_patterns(cfg, mode):
    ctrl = NmpcController(MODEL, cfg)
    ctrl.record_qp = True
    q0, qd0 = _state([0.8, -1.1])
    ee = fm.end_effector_position(MODEL, q0)
    R = ee + 0.01 * np.arange(1, cfg.Np + 1)[:, None] * np.array([0.0, 1.0])
    obs = np.array([[ee[0] + 0.25, ee[1] + 0.1, -0.2, 0.0, 0.1],
                    [ee[0] - 0.5, ee[1] - 0.3, 0.0, 0.1, 0.1]])
    for k in range(3):
        ctrl.step(0.01 * k, q0, qd0, R, obs, mode=mode)
        qp = ctrl.last_qp
        Au, Pu = qp['Au'], qp['Pu']
        A = ctrl._A_pattern.copy()
        A.data = Au[ctrl._A_rows, ctrl._A_cols]
        assert np.array_equal(A.toarray(), Au), 'dense A has entries outside the CSC pattern'
        P = ctrl._P_pattern.copy()
        P.data = Pu[ctrl._P_rows, ctrl._P_cols]
        assert np.array_equal(P.toarray(), np.triu(Pu)), 'dense P has entries outside the CSC pattern'
        # the torque rows carry the coupling of H (off-diagonal inertia) in the solver's matrix
        H0 = ctrl.bm.evaluate(q0[3:][None], qd0[3:][None], np.zeros(1), dynamics=True)['H'][0]
        n = MODEL.n
        assert abs(H0[0, 1]) > 1e-3
        # (the mean of H at the period's two ends: within 1 % of H at its start, and symmetric)
        blk = A.toarray()[ctrl.L.rows_tau][:n, :n]
        assert abs(blk[0, 1]) > 1e-3 and blk[0, 1] == pytest.approx(blk[1, 0], rel=1e-12)
        np.testing.assert_allclose(blk, H0, rtol=1e-2, atol=1e-2 * np.abs(H0).max())


def test_acceptance_residual_is_in_the_rows_units():
    """A slack row's violation counts in m/s (times slack_scale), every other row as is."""
    cfg = NmpcConfig(slack_scale=1e-3)
    ctrl = NmpcController(MODEL, cfg)
    L = ctrl.L
    nz = L.n_du + L.n_s
    A = np.zeros((L.n_rows, nz))
    lo = np.full(L.n_rows, -np.inf)
    hi = np.full(L.n_rows, np.inf)
    z = np.zeros(nz)
    r_s = L.rows_slack.start
    A[r_s, L.n_du] = 1.0
    lo[r_s] = 0.0
    z[L.n_du] = -0.5                      # s~ = -0.5: a slack of -0.5e-3 m/s
    assert ctrl._primal_residual(A, z, lo, hi) == pytest.approx(0.5e-3)
    A[0, 0] = 1.0                         # a torque row violated by 0.2 N m
    hi[0] = -0.2
    assert ctrl._primal_residual(A, z, lo, hi) == pytest.approx(0.2)


def test_held_input_torque_rows_cannot_make_the_qp_infeasible():
    """Fast joints and a small torque limit: the held input u_{Nc-1} cannot meet the torque box at
    all its later steps (c_j changes along the horizon); those rows are soft, the QP stays feasible
    and the applied torque is within the limits."""
    cfg = NmpcConfig(tau_max=(0.5,), torque_stride=1, osqp_max_iter=20000)
    ctrl = NmpcController(MODEL, cfg)
    ctrl.record_qp = True
    q0, qd0 = _state([6.0, -9.0])
    ee = fm.end_effector_position(MODEL, q0)
    R = np.tile(ee, (cfg.Np, 1))
    res = ctrl.step(0.0, q0, qd0, R)
    assert res.status in (0, 1), res
    assert res.fallback == 0
    assert np.all(np.abs(res.tau) <= 0.5 + 1e-9)
    # the free-input rows (steps < Nc) hold as hard rows
    qp = ctrl.last_qp
    L = ctrl.L
    free = np.setdiff1d(np.arange(L.rows_tau.start, L.rows_tau.stop), L.held_tau_rows)
    assert len(free) == cfg.Nc * MODEL.n and len(L.held_tau_rows) > 0
    assert np.all(qp['Au'][L.held_tau_rows][:, L.n_du + L.n_s:].min(axis=1) == -1.0)


def test_stopping_distance_from_the_torque_box():
    """The activation's stopping distance is v^2 / a with v the closing speed and a the worst-case
    normal deceleration the torque box gives (checked against the box corners), and a weaker arm
    (smaller tau_max) needs a longer distance."""
    from itertools import product

    from ffsm_nmpc_node.dampers import clearances

    q0, qd0 = _state([0.6, -0.9])
    th, thd = q0[3:], qd0[3:]
    out = {}
    for tmax in (10.0, 3.0):
        ctrl = NmpcController(MODEL, NmpcConfig(tau_max=(tmax,), stopping_decel_share=0.7))
        ev = ctrl.bm.evaluate(th[None], thd[None], np.zeros(1), dynamics=True, with_a=True)
        ee = fm.end_effector_position(MODEL, q0) - q0[0:2] + ev['points'][0, 0]   # CoM frame
        obs = np.array([[ee[0] + 0.3, ee[1] + 0.2, -0.3, 0.1, 0.1]])
        cl = clearances({k: ev[k] for k in ('points', 'dpoints', 'corners', 'a')},
                        np.array([q0[2]]), obs[None, :, [0, 1, 4]])
        D = ctrl._stopping_distance(ev, cl, 0, obs, thd)                   # (m, B)
        H, c = ev['H'][0], ev['c'][0]
        for b in range(MODEL.n + 1):
            nv, jg = cl.normal[0, 0, b], cl.jg[0, 0, b]
            v = max(float(nv @ jg @ thd - nv @ obs[0, 2:4]), 0.0)
            g = nv @ jg @ np.linalg.inv(H)
            corners = [-(g @ (np.array(s) * tmax - c)) for s in product((-1.0, 1.0), repeat=MODEL.n)]
            best = max(corners)                  # largest normal acceleration away from the obstacle
            a = float(np.abs(g) @ np.full(MODEL.n, tmax) - abs(g @ c))
            assert a <= best + 1e-9              # worst case over the bias sign
            a_used = max(ctrl.config.stopping_decel_share * a, mpc._BRAKE_FLOOR)
            assert D[0, b] == pytest.approx(v * v / a_used, rel=1e-9, abs=1e-15)
        out[tmax] = D
    moving = out[10.0] > 0
    assert moving.any() and np.all(out[3.0][moving] > out[10.0][moving])


def test_reduced_qp_gives_the_full_qps_answer_while_no_damper_row_is_active():
    """No damper row active (the obstacle is far): the reduced QP (no damper and slack rows) and the
    full QP have the same minimiser; with an active row the full QP is solved."""
    cfg = NmpcConfig(osqp_eps_abs=1e-10, osqp_eps_rel=1e-10, osqp_max_iter=50000)
    q0, qd0 = _state([0.8, -1.1])
    ee = fm.end_effector_position(MODEL, q0)
    R = ee + 0.01 * np.arange(1, cfg.Np + 1)[:, None] * np.array([0.0, 1.0])
    far = np.array([[ee[0] + 3.0, ee[1] + 3.0, 0.0, 0.0, 0.1]])
    red, full = NmpcController(MODEL, cfg), NmpcController(MODEL, cfg)
    assert red._solver_red is not None
    full._solver_red = None                       # always the full QP
    for k in range(3):
        a = red.step(0.01 * k, q0, qd0, R, far)
        b = full.step(0.01 * k, q0, qd0, R, far)
        assert a.active_dampers == 0 and a.status == STATUS_CODES['solved'] == b.status
        np.testing.assert_allclose(a.tau, b.tau, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(a.predicted_ee, b.predicted_ee, atol=1e-8)
    near = np.array([[ee[0] + 0.2, ee[1] + 0.05, -0.2, 0.0, 0.1]])
    calls = []
    orig = red._solver.solve
    red._solver.solve = lambda **kw: calls.append(1) or orig(**kw)
    res = red.step(0.03, q0, qd0, R, near)
    assert res.active_dampers > 0 and calls == [1]
