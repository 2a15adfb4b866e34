"""Detours no larger than needed (issue 13, part 3): the tapered reference shaping
(``ref_slope``) and the braking-curve damper gain (``damper_braking``), with known answers."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ffsm_model import model as fm
from ffsm_model.ik import initial_configuration
from ffsm_nmpc_node.config import NmpcConfig
from ffsm_nmpc_node.mpc import NmpcController, braking_gain, shape_reference

from test_dampers import _rollout_constraint  # noqa: E402  (same directory on sys.path)

MODEL = fm.default_model()


def _chord(Np=201, half=0.5):
    return np.stack([np.linspace(-half, half, Np), np.zeros(Np)], axis=1)


@pytest.mark.parametrize('S', [0.5, 1.0, 2.0])
def test_tapered_shaping_is_the_hull_of_the_disc_and_two_points(S):
    """A chord through the centre: inside |a| <= a_t the arc (|r - c| = rho), then straight ramps of
    slope S down to the chord at |a| = L = rho sqrt(1 + S^2) / S, nothing moved beyond L; the peak
    deviation stays rho; the shaped path's slope never exceeds S and it has no jump."""
    R = _chord()
    obs = np.array([[0.0, 0.0, 0.0, 0.0, 0.1]])
    shoulder, ee = np.array([0.0, -1.0]), np.array([-0.6, 0.0])
    Rs, moved = shape_reference(R, obs, ee, shoulder, 0.01, 0.05, S)
    rho = 0.15
    a = R[:, 0]
    a_t, y_t, L = rho * S / math.sqrt(1 + S * S), rho / math.sqrt(1 + S * S), rho * math.sqrt(1 + S * S) / S
    want = np.where(np.abs(a) <= a_t, np.sqrt(np.maximum(rho ** 2 - a ** 2, 0)),
                    np.maximum(y_t - S * (np.abs(a) - a_t), 0.0))
    assert np.allclose(Rs[:, 0], a)                               # pushed along s (-y) only
    assert np.allclose(-Rs[:, 1], want, atol=1e-12)               # shoulder side: y < 0
    assert np.array_equal(moved, np.abs(a) < L - 1e-12)
    assert np.max(np.abs(Rs[:, 1])) == pytest.approx(rho, abs=1e-12)
    slope = np.abs(np.diff(Rs[:, 1]) / np.diff(Rs[:, 0]))
    assert slope.max() <= S + 1e-9
    arc = np.abs(a) <= a_t
    assert np.allclose(np.linalg.norm(Rs[arc], axis=1), rho)


def test_tapered_shaping_reduces_to_the_disc_and_keeps_clear_of_it():
    """slope inf is the plain disc (bit for bit the former shaping); any finite slope keeps every
    shaped point at least rho from the centre, also for a moving obstacle and off-centre chords."""
    obs = np.array([[0.02, 0.03, 0.3, -0.2, 0.1]])
    shoulder, ee = np.array([0.0, -1.0]), np.array([-0.6, 0.0])
    rng = np.random.default_rng(4)
    for _ in range(20):
        R = _chord(40, 0.4) + np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.12, 0.12)])
        Rd, md = shape_reference(R, obs, ee, shoulder, 0.01, 0.05)
        Ri, mi = shape_reference(R, obs, ee, shoulder, 0.01, 0.05, math.inf)
        assert np.array_equal(Rd, Ri) and np.array_equal(md, mi)
        Rs, ms = shape_reference(R, obs, ee, shoulder, 0.01, 0.05, 0.5)
        cj = obs[0, :2] + 0.01 * np.arange(1, 41)[:, None] * obs[0, 2:4]
        assert np.all(np.linalg.norm(Rs - cj, axis=1) >= 0.15 - 1e-12)
        assert np.all(ms >= md)                                     # the hull contains the disc


def test_braking_gain_known_answers():
    """sqrt(2 a / gap), capped at 0.5 / h; gap <= 0 gives the cap."""
    g = braking_gain(np.array([0.1, 0.02, 1e-4, 0.0, -0.01]), np.array([2.0, 2.0, 2.0, 2.0, 2.0]), 0.01)
    assert g[0] == pytest.approx(math.sqrt(40.0)) and g[1] == pytest.approx(math.sqrt(200.0))
    assert np.all(g[2:] == 50.0)
    # the row's allowed closing speed k gap is the braking curve sqrt(2 a gap) below the cap
    gap = np.linspace(0.01, 0.5, 20)
    assert np.allclose(braking_gain(gap, 1.5, 0.01) * gap, np.sqrt(3.0 * gap))


def test_damper_rows_with_the_braking_gain_are_the_linearised_damper():
    """With damper_braking each active row is d_dot + k (d - d_u) >= -s linearised about the
    nominal, k = max(xi_e / D_e, braking_gain(d_nom - d_u, braking_share brake_accel)) from the row's own nominal
    clearance (value and gradient against a nonlinear rollout); the rows differ from the constant
    gain's."""
    cfg = NmpcConfig(Np=10, Nc=4, d_if=2.0, d_sr=0.1, xi=0.5, brake_accel=0.3, damper_braking=True)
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
    ref = NmpcController(MODEL, NmpcConfig(Np=10, Nc=4, d_if=2.0, d_sr=0.1, xi=0.5, brake_accel=0.3,
                                           damper_braking=False))
    ref.record_qp = True
    ref.step(0.0, q0, qd0, R, obs)
    assert np.array_equal(ref.last_qp['damp'].rows, damp.rows)
    assert not np.allclose(ref.last_qp['damp'].lb, damp.lb)
    L = ctrl.L
    d_u = cfg.d_uf + cfg.damper_margin
    xi_e = max(cfg.xi, cfg.closing_gain * 0.4)
    D_e = max(cfg.d_if - d_u, xi_e ** 2 / cfg.brake_accel)
    dU0 = np.zeros(L.n_u)
    rng = np.random.default_rng(3)
    checked = 0
    for body in range(MODEL.n + 1):
        for k in (0, 4, len(L.damp_steps) - 1):
            hit = np.flatnonzero(damp.rows == L.damper_row(0, body, k))
            if not hit.size:
                continue
            i = int(hit[0])
            step = L.damp_steps[k]

            def g_true(dU, gain):
                return _rollout_constraint(ctrl, q0, qd0, dU, np.zeros(2), obs, step, body, gain, d_u)
            gap = g_true(dU0, 1.0) - g_true(dU0, 0.0)                  # d_nom - d_u
            # the torque box gives more than 0.3 m/s^2 here: a = brake_accel
            gain = max(xi_e / D_e, float(braking_gain(gap, cfg.braking_share * cfg.brake_accel, cfg.h)))
            assert gain > xi_e / D_e
            assert damp.G[i] @ dU0 - damp.lb[i] == pytest.approx(g_true(dU0, gain), abs=1e-6)
            direction = rng.normal(size=L.n_u)
            eps = 1e-4
            fd = (g_true(dU0 + eps * direction, gain) - g_true(dU0 - eps * direction, gain)) / (2 * eps)
            assert damp.G[i] @ direction == pytest.approx(fd, rel=1e-3, abs=1e-6)
            checked += 1
    assert checked >= 6


def test_a_huge_slope_is_the_disc():
    """A finite but huge slope gives the disc's shaping (no overflow in the hull's geometry)."""
    R = _chord(41, 0.4)
    obs = np.array([[0.0, 0.01, 0.0, 0.0, 0.1]])
    shoulder, ee = np.array([0.0, -1.0]), np.array([-0.6, 0.0])
    Rd, md = shape_reference(R, obs, ee, shoulder, 0.01, 0.05)
    Rh, mh = shape_reference(R, obs, ee, shoulder, 0.01, 0.05, 1e300)
    assert np.array_equal(md, mh) and np.allclose(Rd, Rh, atol=1e-9)
