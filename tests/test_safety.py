"""The fallback safety filter (``ffsm_nmpc_node.safety.filter_input``): the torque box always
holds, the brake never adds kinetic energy (where per-joint clipping does), damper rows hold when
the torque limits allow, and the result is the kinetic-energy-metric projection of the desired
acceleration."""
from __future__ import annotations

import numpy as np
import pytest

from ffsm_model import model as fm
from ffsm_nmpc_node.barycentric import BarycentricModel
from ffsm_nmpc_node.safety import filter_input

MODEL = fm.default_model()
BM = BarycentricModel(MODEL)


def dynamics(theta, theta_dot):
    ev = BM.evaluate(np.asarray(theta, float)[None], np.asarray(theta_dot, float)[None], np.zeros(1),
                     dynamics=True)
    return ev['H'][0], ev['c'][0]


def test_reachable_desired_acceleration_is_returned_exactly():
    H, c = dynamics([0.4, 1.9], [0.3, -0.2])
    u_des = np.array([0.5, -0.8])
    res = filter_input(u_des, H, c, [50.0, 50.0])
    assert res.ok
    np.testing.assert_allclose(res.tau, H @ u_des + c, atol=1e-6)
    np.testing.assert_allclose(H @ res.u + c, res.tau, atol=1e-9)


def test_box_projection_in_the_kinetic_energy_metric():
    H, c = dynamics([-0.7, 2.4], [1.5, -2.0])
    u_des = np.array([-40.0, 60.0])
    tmax = np.array([3.0, 3.0])
    res = filter_input(u_des, H, c, tmax)
    assert np.all(np.abs(res.tau) <= tmax + 1e-12)
    # brute force over the box: nothing in it is nearer u_des in the metric (u - u_des)^T H (u - u_des)
    g = np.linspace(-3.0, 3.0, 601)
    T = np.stack(np.meshgrid(g, g, indexing='ij'), axis=-1).reshape(-1, 2)
    U = np.linalg.solve(H, (T - c).T).T
    cost = np.einsum('ki,ij,kj->k', U - u_des, H, U - u_des)
    best = cost.min()
    got = (res.u - u_des) @ H @ (res.u - u_des)
    assert got <= best * (1 + 1e-6) + 1e-9


def test_brake_never_adds_energy_where_clipping_does():
    rng = np.random.default_rng(4)
    clipping_adds = 0
    for _ in range(300):
        theta = rng.uniform(-np.pi, np.pi, 2)
        theta_dot = rng.uniform(-5.0, 5.0, 2)
        tmax = rng.uniform(1.0, 6.0, 2)
        H, c = dynamics(theta, theta_dot)
        u_des = -theta_dot / 0.2
        res = filter_input(u_des, H, c, tmax, brake_rates=theta_dot)
        assert np.all(np.abs(res.tau) <= tmax + 1e-12)
        assert theta_dot @ res.tau <= 1e-9, (theta, theta_dot, res.tau)
        clipped = np.clip(H @ u_des + c, -tmax, tmax)
        clipping_adds += theta_dot @ clipped > 1e-6
    assert clipping_adds > 0       # the case the filter exists for does occur in this sample


def test_damper_row_holds_when_the_limits_allow_and_is_violated_least_otherwise():
    H, c = dynamics([0.2, 1.6], [0.0, 0.0])
    tmax = np.array([10.0, 10.0])
    G = np.array([[1.0, 0.5]])
    # u_des = 0 violates G u >= 2; the filter moves to the row
    res = filter_input(np.zeros(2), H, c, tmax, G=G, b=np.array([2.0]))
    assert res.ok and G @ res.u >= 2.0 - 1e-6
    assert np.all(np.abs(res.tau) <= tmax + 1e-12)
    # an unreachable row: the box still holds, and G u is as large as the box allows
    res = filter_input(np.zeros(2), H, c, tmax, G=G, b=np.array([1e4]))
    assert np.all(np.abs(res.tau) <= tmax + 1e-12)
    corners = np.array([[s1, s2] for s1 in (-10.0, 10.0) for s2 in (-10.0, 10.0)])
    best = max(G[0] @ np.linalg.solve(H, t - c) for t in corners)
    assert G[0] @ res.u == pytest.approx(best, rel=1e-4)
    assert res.max_violation == pytest.approx(1e4 - best, rel=1e-4)


def test_rows_with_non_finite_bounds_are_ignored_and_bad_dynamics_give_a_bounded_torque():
    H, c = dynamics([0.2, 1.6], [0.4, 0.1])
    res = filter_input(np.array([0.1, 0.2]), H, c, [5.0], G=np.array([[1.0, 0.0]]), b=np.array([-np.inf]))
    assert res.ok
    np.testing.assert_allclose(res.tau, H @ np.array([0.1, 0.2]) + c, atol=1e-6)
    bad = filter_input(np.array([0.1, 0.2]), np.full((2, 2), np.nan), c, [5.0], brake_rates=[1.0, 1.0])
    assert not bad.ok
    assert np.all(np.isfinite(bad.tau)) and np.all(np.abs(bad.tau) <= 5.0)
