"""NMPC core known answers: config validation, condensed matrices, barycentric model, QP."""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from ffsm_model import model as fm
from ffsm_model.errors import ConfigError
from ffsm_nmpc_node.barycentric import BarycentricModel
from ffsm_eval.closed_loop import circle
from ffsm_model.ik import initial_configuration
from ffsm_nmpc_node.condensed import condense, discrete_double_integrator, rollout
from ffsm_nmpc_node.config import NMPC_PARAMS, NmpcConfig, config_from_dict
from ffsm_nmpc_node.mpc import NmpcController, step_info_row
from ffsm_interfaces.step_info import step_info_labels
from ffsm_interfaces.step_info import FALLBACK_CODES
from ffsm_interfaces.step_info import STATUS_CODES

MODEL = fm.default_model()
ROOT = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------ config
@pytest.mark.parametrize('key,value', [('Np', 0), ('h', -0.01), ('Q', 0.0), ('tau_max', [-1.0]),
                                        ('predictor', 'spline'), ('xi', float('nan')),
                                        ('osqp_max_iter', 2.5), ('theta_dot_max', [0.0])])
def test_invalid_values_name_the_parameter(key, value):
    with pytest.raises(ConfigError, match=f'^{key}'):
        config_from_dict({key: value})


@pytest.mark.parametrize('kw,name', [({'Nc': 30, 'Np': 20}, 'Nc'), ({'d_sr': 0.04}, 'd_sr'),
                                      ({'d_if': 0.1, 'd_sr': 0.1}, 'd_if'),
                                      ({'predictor_K': 5, 'predictor_N': 5}, 'predictor_K')])
def test_cross_checks_name_the_parameter(kw, name):
    with pytest.raises(ConfigError, match=f'^{name}'):
        NmpcConfig(**kw)


def test_defaults_match_table_and_unknown_key_rejected():
    """The NMPC defaults are written twice (the ParamSpec table and the dataclass fields) and once
    more in the shipped params file: the three agree, and the validated config keeps them."""
    plain = (lambda v: list(v) if isinstance(v, tuple) else v)
    specs = {s.name: s.default for s in NMPC_PARAMS}
    field_defaults = {f.name: plain(f.default) for f in dataclasses.fields(NmpcConfig)}
    assert field_defaults == specs
    shipped = yaml.safe_load((ROOT / 'ros2_ws/params/ffsm_nmpc.yaml').read_text())['ffsm_nmpc']['ros__parameters']
    assert {k: shipped[k] for k in specs} == specs
    for cfg in (config_from_dict({}), NmpcConfig()):
        assert {k: plain(getattr(cfg, k)) for k in specs} == specs
    with pytest.raises(ConfigError, match='^nmpc.bogus'):
        config_from_dict({'bogus': 1}, prefix='nmpc.')
    with pytest.raises(ConfigError, match='tau_max'):
        NmpcController(MODEL, NmpcConfig(tau_max=(1.0, 2.0, 3.0)))


# ------------------------------------------------------------------ condensed (Eq. 11-12)
def test_zoh_double_integrator_is_exact():
    A, B = discrete_double_integrator(2, 0.01)
    x = np.array([0.1, -0.2, 0.3, 0.4]); u = np.array([2.0, -1.0]); h = 0.01
    exact = np.concatenate([x[:2] + h * x[2:] + 0.5 * h * h * u, x[2:] + h * u])
    assert np.allclose(A @ x + B @ u, exact, atol=1e-15)


@pytest.mark.parametrize('Np,Nc', [(20, 5), (7, 7), (10, 1)])
def test_condensed_matrices_equal_a_direct_rollout(Np, Nc):
    rng = np.random.default_rng(Np + Nc)
    n, h = 2, 0.01
    cm = condense(n, h, Np, Nc)
    Phi, Ups, Th = cm.flat()
    x0 = rng.normal(size=2 * n); u_prev = rng.normal(size=n); dU = rng.normal(size=(Nc, n))
    X, U = rollout(x0, u_prev, dU, h, Np)
    assert np.allclose(Phi @ x0 + Ups @ u_prev + Th @ dU.ravel(), X.ravel(), atol=1e-13)
    Psi = cm.Psi.reshape(Np * n, Nc * n)
    assert np.allclose(np.tile(u_prev, Np) + Psi @ dU.ravel(), U.ravel(), atol=1e-13)
    # output form with C = [I 0] (positions only)
    C = np.hstack([np.eye(n), np.zeros((n, n))])
    Phi_y, Ups_y, Th_y = cm.flat(C)
    assert np.allclose(Phi_y @ x0 + Ups_y @ u_prev + Th_y @ dU.ravel(), X[:, :n].ravel(), atol=1e-13)


# ------------------------------------------------------------------ barycentric model vs ffsm_model
def test_barycentric_model_matches_ffsm_model():
    rng = np.random.default_rng(5)
    bm = BarycentricModel(MODEL)
    th, thd, psi = rng.normal(size=(6, 2)), rng.normal(size=(6, 2)), rng.normal(size=6)
    ev = bm.evaluate(th, thd, psi, da=True)
    q = fm.configuration_at_rest(MODEL, th, psi)
    assert np.allclose(ev['points'][:, 1:], fm.joint_positions(MODEL, q), atol=1e-12)
    assert np.allclose(ev['corners'], fm.base_corners(MODEL, q), atol=1e-12)
    H, c = fm.reduced_dynamics_terms(MODEL, th, thd)
    assert np.allclose(ev['H'], H, atol=1e-12)
    assert np.allclose(ev['c'], c, atol=1e-12)
    assert np.allclose(ev['a'], fm.base_attitude_rate_map(MODEL, th), atol=1e-12)
    eps = 1e-6
    for j in range(2):
        d = np.zeros(2); d[j] = eps
        fd = (fm.base_attitude_rate_map(MODEL, th + d) - fm.base_attitude_rate_map(MODEL, th - d)) / (2 * eps)
        assert np.allclose(ev['da'][:, :, j], fd, atol=1e-8)


def test_initial_configuration_puts_the_ee_on_the_reference_at_rest():
    q0 = initial_configuration(MODEL, circle(0.0))
    assert np.allclose(fm.end_effector_position(MODEL, q0), [1.0, 0.0], atol=1e-12)
    assert np.allclose(fm.system_com(MODEL, q0), 0.0, atol=1e-12)
    assert q0[4] > 0          # elbow = +1 branch


# ------------------------------------------------------------------ QP known answer
def _moving_state():
    q0 = initial_configuration(MODEL, (1.0, 0.0))
    qd0 = np.zeros(MODEL.dof)
    qd0[3:] = [0.2, -0.1]
    qd0[:3] = fm.base_velocity(MODEL, q0, qd0[3:])
    return q0, qd0


def held_torque(q0, qd0, u, h):
    """The torque the controller applies for u at its first step (no previous plan: the nominal
    next state is theta + h theta_dot, theta_dot): the mean of H u + c at the period's two ends."""
    th, thd = q0[3:], qd0[3:]
    H0, c0 = fm.reduced_dynamics_terms(MODEL, th, thd)
    H1, c1 = fm.reduced_dynamics_terms(MODEL, th + h * thd, thd)
    return 0.5 * ((H0 + H1) @ u + c0 + c1)


def test_unconstrained_qp_equals_the_closed_form_solution():
    """No active constraint: the QP's dU equals -M^-1 theta/2 of Eq. (16) (here -P^-1 q)."""
    cfg = NmpcConfig(tau_max=(1e6,))
    ctrl = NmpcController(MODEL, cfg)
    ctrl.record_qp = True
    q0, qd0 = _moving_state()
    ee = fm.end_effector_position(MODEL, q0)
    R = ee + 0.001 * np.arange(1, cfg.Np + 1)[:, None] * np.array([0.0, 1.0])
    res = ctrl.step(0.0, q0, qd0, R, None)
    assert res.status == STATUS_CODES['solved'] and res.fallback == FALLBACK_CODES['none']
    qp = ctrl.last_qp
    dU_closed = np.linalg.solve(qp['P_du'], -qp['q_du'])
    u0 = dU_closed[:2]                                  # u_prev = 0 at the first step
    assert np.allclose(res.u, u0, rtol=1e-6, atol=1e-8)
    assert np.allclose(res.tau, held_torque(q0, qd0, u0, cfg.h), rtol=1e-6, atol=1e-8)


def test_torque_limits_are_general_linear_constraints_and_output_is_clamped():
    cfg = NmpcConfig(tau_max=(0.5,))
    ctrl = NmpcController(MODEL, cfg)
    q0, qd0 = _moving_state()
    R = np.tile(fm.end_effector_position(MODEL, q0) + [0.0, 0.3], (cfg.Np, 1))   # far: saturates
    res = ctrl.step(0.0, q0, qd0, R, None)
    assert np.all(np.isfinite(res.tau)) and np.all(np.abs(res.tau) <= 0.5 + 1e-12)
    if res.fallback == FALLBACK_CODES['none'] and not res.clamped:
        assert np.allclose(res.tau, held_torque(q0, qd0, res.u, cfg.h), atol=1e-9)
    assert np.max(np.abs(res.tau)) > 0.4                 # the limit is reached (it binds)


def test_non_finite_input_gives_a_finite_safe_command():
    ctrl = NmpcController(MODEL, NmpcConfig())
    q0, qd0 = _moving_state()
    R = np.full((20, 2), np.nan)
    res = ctrl.step(0.0, q0, qd0, R, None)
    assert res.status == STATUS_CODES['non_finite']
    assert res.fallback == FALLBACK_CODES['zero_accel']
    assert np.all(np.isfinite(res.tau))
    res2 = ctrl.step(0.01, q0, qd0, R, None)
    assert res2.fallback == FALLBACK_CODES['brake'] and np.all(np.isfinite(res2.tau))
    assert ctrl.counters['fallback_zero_accel'] == 1 and ctrl.counters['fallback_brake'] == 1


def test_step_info_row_matches_labels():
    ctrl = NmpcController(MODEL, NmpcConfig())
    q0, qd0 = _moving_state()
    res = ctrl.step(0.0, q0, qd0, np.tile(fm.end_effector_position(MODEL, q0), (20, 1)), None)
    labels = step_info_labels(2)
    row = step_info_row(0.0, res, 0.0, 0, math.nan)
    assert len(row) == len(labels) and labels[-1] == 'u_2' and labels[0] == 't_s'
    assert row[labels.index('status')] == res.status


def test_shape_reference_moves_a_chord_onto_the_arc_on_the_shoulder_side():
    """A straight reference through an obstacle disc: points inside go to the circle of radius
    rho = radius + clearance on the shoulder's side (here y < 0), along one direction; points outside
    are unchanged; the shaped path is continuous (no jump larger than the raw spacing allows)."""
    from ffsm_nmpc_node.mpc import shape_reference
    h, Np = 0.01, 40
    R = np.stack([np.linspace(-0.4, 0.4, Np), np.zeros(Np)], axis=1)   # passes through the centre
    obs = np.array([[0.0, 0.0, 0.0, 0.0, 0.1]])
    shoulder = np.array([0.0, -1.0])
    ee = np.array([-0.5, 0.0])
    Rs, moved = shape_reference(R, obs, ee, shoulder, h, 0.05)
    rho = 0.15
    d = np.linalg.norm(Rs, axis=1)
    inside = np.abs(R[:, 0]) < rho
    assert np.array_equal(moved, inside)
    assert np.allclose(Rs[~inside], R[~inside])
    assert np.allclose(d[inside], rho) and np.all(Rs[inside, 1] < 0)          # on the arc, shoulder side
    assert np.allclose(Rs[inside, 0], R[inside, 0])                           # pushed along -y only
    assert np.max(np.linalg.norm(np.diff(Rs, axis=0), axis=1)) < rho          # continuous enough
    # a moving obstacle: the disc at step j is centred at p + j h v
    obs_m = np.array([[0.0, 0.3, 0.0, -30.0, 0.1]])                           # at y = 0 when j = 1
    Rm, mm = shape_reference(np.tile([0.0, 0.0], (Np, 1)), obs_m, ee, shoulder, h, 0.05)
    cj = obs_m[0, :2] + h * np.arange(1, Np + 1)[:, None] * obs_m[0, 2:4]
    assert np.all(np.linalg.norm(Rm - cj, axis=1) >= rho - 1e-12)
    # EE beyond the obstacle (seen from the shoulder): sideways, towards the EE's side (x > 0)
    Rb, _ = shape_reference(np.zeros((3, 2)), obs, np.array([0.3, 0.5]), shoulder, h, 0.05)
    assert np.allclose(Rb, [[rho, 0.0]] * 3)


def test_reference_shaping_off_or_far_leaves_the_qp_unchanged():
    """Shaping only changes the cost when a reference point is inside an inflated disc."""
    q0, qd0 = _moving_state()
    ee = fm.end_effector_position(MODEL, q0)
    R = ee + 0.001 * np.arange(1, 21)[:, None] * np.array([0.0, 1.0])
    obs_far = np.array([[ee[0] + 0.6, ee[1], 0.0, 0.0, 0.1]])
    out = {}
    for shaping in (True, False):
        ctrl = NmpcController(MODEL, NmpcConfig(ref_shaping=shaping))
        ctrl.record_qp = True
        res = ctrl.step(0.0, q0, qd0, R, obs_far)
        assert res.shaped_points == 0
        out[shaping] = ctrl.last_qp['q_du']
    assert np.allclose(out[True], out[False])
    obs_on = np.array([[R[10, 0], R[10, 1] + 0.02, 0.0, 0.0, 0.05]])
    ctrl = NmpcController(MODEL, NmpcConfig())
    res = ctrl.step(0.0, q0, qd0, R, obs_on)
    assert res.shaped_points > 0 and np.all(np.isfinite(res.tau))
