"""Velocity-damper rows (Eq. 5, 7, 21): against finite differences of the true distance."""
from __future__ import annotations

import numpy as np
import pytest

from ffsm_model import model as fm
from ffsm_model.geometry import polygon_circle_distance, segment_circle_distance
from ffsm_nmpc_node.barycentric import BarycentricModel
from ffsm_model.ik import initial_configuration
from ffsm_nmpc_node.condensed import rollout
from ffsm_nmpc_node.config import NmpcConfig
from ffsm_nmpc_node.dampers import clearances
from ffsm_nmpc_node.mpc import NmpcController

MODEL = fm.default_model()


def body_distances(q, o, r):
    """True clearances (links 1..n, base) with the ffsm_model geometry (independent code)."""
    pts = fm.joint_positions(MODEL, q)
    _, d = segment_circle_distance(pts[:-1], pts[1:], o, r)
    _, db = polygon_circle_distance(fm.base_corners(MODEL, q), o, r)
    return np.concatenate([d, [db]])


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_clearance_derivatives_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    bm = BarycentricModel(MODEL)
    theta, psi = rng.uniform(-2, 2, 2), rng.uniform(-3, 3)
    theta_dot = rng.normal(size=2)
    o, r = rng.uniform(-1.5, 1.5, 2), 0.1
    vo = rng.normal(size=2) * 0.4
    ev = bm.evaluate(theta[None], theta_dot[None], np.zeros(1), da=False)
    cl = clearances(ev, np.array([psi]), np.array([[[o[0], o[1], r]]]))
    q = fm.configuration_at_rest(MODEL, theta, psi)
    assert np.allclose(cl.d[0, 0], body_distances(q, o, r), atol=1e-12)
    eps = 1e-6
    for j in range(2):
        dth = np.zeros(2); dth[j] = eps
        fd = (body_distances(fm.configuration_at_rest(MODEL, theta + dth, psi), o, r)
              - body_distances(fm.configuration_at_rest(MODEL, theta - dth, psi), o, r)) / (2 * eps)
        assert np.allclose(cl.dd_dtheta[0, 0, :, j], fd, atol=1e-6)
    fd = (body_distances(fm.configuration_at_rest(MODEL, theta, psi + eps), o, r)
          - body_distances(fm.configuration_at_rest(MODEL, theta, psi - eps), o, r)) / (2 * eps)
    assert np.allclose(cl.dd_dpsi[0, 0], fd, atol=1e-6)
    # d_dot along the zero-momentum motion (base reaction included) and the obstacle's own motion
    a = fm.base_attitude_rate_map(MODEL, theta)
    def d_at(s):
        qs = fm.configuration_at_rest(MODEL, theta + s * theta_dot, psi + s * a @ theta_dot)
        return body_distances(qs, o + s * vo, r)
    ddot_fd = (d_at(eps) - d_at(-eps)) / (2 * eps)
    ddot = np.einsum('bx,bx->b', cl.normal[0, 0], vo[None, :] - np.einsum('bxk,k->bx', cl.jg[0, 0], theta_dot))
    assert np.allclose(ddot, ddot_fd, atol=1e-6)


def _rollout_constraint(ctrl, q0, qd0, dU, u_prev, obs, step, body, gain, d_u):
    """True value of d_dot + gain (d - d_u) at horizon step ``step`` after applying dU."""
    c = ctrl.config
    n = MODEL.n
    X, _ = rollout(np.concatenate([q0[3:], qd0[3:]]), u_prev, dU.reshape(c.Nc, n), c.h, c.Np)
    Xall = np.vstack([np.concatenate([q0[3:], qd0[3:]]), X])
    a = fm.base_attitude_rate_map(MODEL, Xall[:, :n])
    rate = np.einsum('ji,ji->j', a, Xall[:, n:])
    psi = q0[2] + np.concatenate([[0], np.cumsum(0.5 * c.h * (rate[:-1] + rate[1:]))])
    th, thd = Xall[step, :n], Xall[step, n:]
    o = obs[0, :2] + step * c.h * obs[0, 2:4]
    qj = fm.configuration_at_rest(MODEL, th, psi[step])
    eps = 1e-6
    def d_at(s):
        qs = fm.configuration_at_rest(MODEL, th + s * thd, psi[step] + s * a[step] @ thd)
        return body_distances(qs, o + s * obs[0, 2:4], obs[0, 4])[body]
    d = body_distances(qj, o, obs[0, 4])[body]
    ddot = (d_at(eps) - d_at(-eps)) / (2 * eps)
    return ddot + gain * (d - d_u)


def test_damper_rows_of_the_qp_are_the_linearised_damper():
    """Each active QP row ``G dU + s >= lb`` is ``d_dot + gain (d - d_u) >= -s`` linearised about
    the nominal: value and gradient against a nonlinear rollout (psi0 integrated)."""
    cfg = NmpcConfig(Np=10, Nc=4, d_if=2.0, d_sr=0.1, xi=0.5, damper_braking=False)   # the constant gain
    ctrl = NmpcController(MODEL, cfg)
    ctrl.record_qp = True
    q0 = initial_configuration(MODEL, (1.0, 0.0))
    qd0 = np.zeros(MODEL.dof)
    qd0[3:] = [0.3, -0.5]
    qd0[:3] = fm.base_velocity(MODEL, q0, qd0[3:])
    ee = fm.end_effector_position(MODEL, q0)
    obs = np.array([[ee[0] + 0.35, ee[1] + 0.1, -0.4, 0.0, 0.1]])
    R = np.tile(ee, (cfg.Np, 1))
    ctrl.step(0.0, q0, qd0, R, obs)
    damp = ctrl.last_qp['damp']
    L = ctrl.L
    nu = L.n_u
    d_u = cfg.d_uf + cfg.damper_margin
    xi_e = max(cfg.xi, cfg.closing_gain * 0.4)
    D_e = max(cfg.d_if - d_u, xi_e ** 2 / cfg.brake_accel)
    gain = xi_e / D_e
    nd = len(L.damp_steps)
    dU0 = np.zeros(nu)             # nominal of the first step: no plan yet
    rng = np.random.default_rng(3)
    checked = 0
    for body in range(MODEL.n + 1):
        for k in (0, 4, nd - 1):
            hit = np.flatnonzero(damp.rows == L.damper_row(0, body, k))
            if not hit.size:
                continue
            i = int(hit[0])
            step = L.damp_steps[k]
            g_lin = lambda dU: damp.G[i] @ dU - damp.lb[i]  # noqa: E731
            g_true = lambda dU: _rollout_constraint(ctrl, q0, qd0, dU, np.zeros(2), obs, step, body, gain, d_u)  # noqa: E731
            assert g_lin(dU0) == pytest.approx(g_true(dU0), abs=1e-6)
            direction = rng.normal(size=nu)
            eps = 1e-4
            fd = (g_true(dU0 + eps * direction) - g_true(dU0 - eps * direction)) / (2 * eps)
            assert damp.G[i] @ direction == pytest.approx(fd, rel=1e-3, abs=1e-6)
            checked += 1
    assert checked >= 6
