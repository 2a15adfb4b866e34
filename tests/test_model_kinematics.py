"""Kinematics of ffsm_model.model against hand-written closed forms and 5-point finite differences."""
from __future__ import annotations

import numpy as np
import pytest

from ffsm_model import geometry as geo
from ffsm_model import model as fm
from ffsm_model.errors import ConfigError

RNG = np.random.default_rng(20240601)
FD_TOL = 1e-7


def fd5(f, x, direction, h=1e-3):
    """5-point central difference of f along direction at x (error O(h^4))."""
    d = np.asarray(direction, dtype=float)
    return (-f(x + 2 * h * d) + 8 * f(x + h * d) - 8 * f(x - h * d) + f(x - 2 * h * d)) / (12 * h)


def random_model(n: int, rng=RNG) -> fm.FfsmModel:
    links = tuple(fm.LinkParams(*rng.uniform([0.2, 0.2, 1.0, 0.1], [0.8, 0.8, 6.0, 0.6])) for _ in range(n))
    return fm.FfsmModel(m0=rng.uniform(20, 60), I0=rng.uniform(3, 10), base_size=(1.0, 0.8),
                        mount=tuple(rng.uniform(-0.5, 0.5, 2)), links=links)


def test_default_model_is_the_papers_system():
    m = fm.default_model()
    assert (m.m0, m.I0, m.base_size, m.mount) == (40.0, 6.667, (1.0, 1.0), (0.5, 0.0))
    assert [(lk.a, lk.b, lk.m, lk.I) for lk in m.links] == [(0.5, 0.5, 4.0, 0.333), (0.5, 0.5, 3.0, 0.25)]
    assert m.n == 2 and m.dof == 5 and m.total_mass == 47.0


def test_closed_form_positions_two_links():
    m = fm.default_model()
    x0, y0, psi, t1, t2 = 0.3, -0.2, 0.4, 0.7, -1.1
    q = np.array([x0, y0, psi, t1, t2])
    j1 = np.array([x0 + 0.5 * np.cos(psi), y0 + 0.5 * np.sin(psi)])
    j2 = j1 + 1.0 * np.array([np.cos(psi + t1), np.sin(psi + t1)])
    ee = j2 + 1.0 * np.array([np.cos(psi + t1 + t2), np.sin(psi + t1 + t2)])
    np.testing.assert_allclose(fm.joint_positions(m, q), [j1, j2, ee], atol=1e-15)
    np.testing.assert_allclose(fm.end_effector_position(m, q), ee, atol=1e-15)
    c1 = j1 + 0.5 * np.array([np.cos(psi + t1), np.sin(psi + t1)])
    c2 = j2 + 0.5 * np.array([np.cos(psi + t1 + t2), np.sin(psi + t1 + t2)])
    np.testing.assert_allclose(fm.link_com_positions(m, q), [c1, c2], atol=1e-15)
    com = (40 * np.array([x0, y0]) + 4 * c1 + 3 * c2) / 47
    np.testing.assert_allclose(fm.system_com(m, q), com, atol=1e-15)
    R = np.array([[np.cos(psi), -np.sin(psi)], [np.sin(psi), np.cos(psi)]])
    corners = np.array([x0, y0]) + np.array([[-.5, -.5], [.5, -.5], [.5, .5], [-.5, .5]]) @ R.T
    np.testing.assert_allclose(fm.base_corners(m, q), corners, atol=1e-15)


def test_batch_dimensions_match_single_evaluations():
    m = fm.default_model()
    q = RNG.normal(size=(3, 4, 5))
    qd = RNG.normal(size=(3, 4, 5))
    for f in (fm.joint_positions, fm.link_com_positions, fm.base_corners, fm.system_com, fm.mass_matrix):
        out = f(m, q)
        assert out.shape[:2] == (3, 4)
        np.testing.assert_allclose(out[1, 2], f(m, q[1, 2]), atol=1e-14)
    np.testing.assert_allclose(fm.coriolis_vector(m, q, qd)[2, 3], fm.coriolis_vector(m, q[2, 3], qd[2, 3]),
                               atol=1e-13)
    Jg = fm.generalized_jacobian(m, q, 2, 1.0)
    assert Jg.shape == (3, 4, 2, 2)
    np.testing.assert_allclose(Jg[0, 1], fm.generalized_jacobian(m, q[0, 1], 2, 1.0), atol=1e-14)


@pytest.mark.parametrize('n', [1, 2, 3])
def test_point_jacobians_match_finite_differences(n):
    m = random_model(n) if n != 2 else fm.default_model()
    worst = 0.0
    for _ in range(5):
        q = RNG.uniform(-np.pi, np.pi, m.dof)
        cases = [(0, RNG.uniform(-0.5, 0.5, 2))] + [(i, RNG.uniform(0, m.links[i - 1].length))
                                                   for i in range(1, n + 1)]
        cases.append((n, m.links[-1].length))     # the end effector
        for body, local in cases:
            J = fm.point_jacobian(m, q, body, local)
            for k in range(m.dof):
                col = fd5(lambda x: fm.point_position(m, x, body, local), q, np.eye(m.dof)[k])
                worst = max(worst, np.abs(J[:, k] - col).max())
    print(f'point Jacobian vs 5-point FD, n={n}: max |err| = {worst:.2e}')
    assert worst < FD_TOL


def _momentum_from_positions(m, q, qd):
    """Linear and angular momentum (about the origin) from 5-point FD velocities of the body points."""
    def bodies(x):
        return np.concatenate([x[None, 0:2], fm.link_com_positions(m, x)])
    r = bodies(q)
    v = fd5(bodies, q, qd)
    masses = np.array([m.m0] + [lk.m for lk in m.links])
    inertias = np.array([m.I0] + [lk.I for lk in m.links])
    omega = qd[2] + np.concatenate([[0.0], np.cumsum(qd[3:])])
    p = (masses[:, None] * v).sum(0)
    L = (masses * (r[:, 0] * v[:, 1] - r[:, 1] * v[:, 0])).sum() + (inertias * omega).sum()
    return np.array([p[0], p[1], L])


@pytest.mark.parametrize('n', [1, 2, 3])
def test_generalized_jacobian_zero_momentum_and_finite_differences(n):
    """J_g theta_d equals the FD derivative of the EE (and of points on every link) along the
    zero-momentum velocity, and that velocity has zero momentum computed from point velocities."""
    m = random_model(n) if n != 2 else fm.default_model()
    worst_j = worst_p = 0.0
    for _ in range(5):
        theta = RNG.uniform(-np.pi, np.pi, n)
        q = fm.configuration_at_rest(m, theta, RNG.uniform(-np.pi, np.pi))
        B = fm.base_velocity_map(m, q)
        for k in range(n):
            thd = np.eye(n)[k]
            qd = np.concatenate([B @ thd, thd])
            worst_p = max(worst_p, np.abs(_momentum_from_positions(m, q, qd)).max())
            for body in range(1, n + 1):
                s = RNG.uniform(0, m.links[body - 1].length)
                Jg = fm.generalized_jacobian(m, q, body, s)
                col = fd5(lambda x: fm.point_position(m, x, body, s), q, qd)
                worst_j = max(worst_j, np.abs(Jg[:, k] - col).max())
            Jg0 = fm.generalized_jacobian(m, q, 0, np.array([0.5, 0.5]))
            col0 = fd5(lambda x: fm.point_position(m, x, 0, np.array([0.5, 0.5])), q, qd)
            worst_j = max(worst_j, np.abs(Jg0[:, k] - col0).max())
    print(f'generalized Jacobian vs 5-point FD, n={n}: {worst_j:.2e}; momentum of B theta_d: {worst_p:.2e}')
    assert worst_j < FD_TOL
    assert worst_p < 1e-8   # limited by the FD velocities (h^4 truncation), not by B


def test_base_attitude_rate_map_is_the_psi0_row_and_pose_invariant():
    m = fm.default_model()
    theta = RNG.normal(size=(6, 2))
    a = fm.base_attitude_rate_map(m, theta)
    for psi in (0.0, 1.0, -2.5):
        q = fm.configuration_at_rest(m, theta, psi) + np.array([0.3, -0.7, 0, 0, 0])
        np.testing.assert_allclose(fm.base_velocity_map(m, q)[..., 2, :], a, atol=1e-14)


def test_configuration_at_rest_puts_com_at_origin():
    m = fm.default_model()
    theta = RNG.normal(size=(10, 2))
    psi = RNG.normal(size=10)
    q = fm.configuration_at_rest(m, theta, psi)
    assert np.abs(fm.system_com(m, q)).max() < 1e-15
    np.testing.assert_array_equal(q[:, 2], psi)
    np.testing.assert_array_equal(q[:, 3:], theta)
    np.testing.assert_allclose(fm.base_position_from_com(m, theta, psi), q[:, :2], atol=0)
    assert fm.configuration_at_rest(m, [0.0, 0.0]).shape == (5,)


def test_model_from_dict_roundtrip_and_errors():
    m = fm.default_model()
    assert fm.model_from_dict(fm.model_to_dict(m)) == m
    assert fm.model_from_dict({}) == m
    m3 = fm.model_from_dict({'links': [{'a': .5, 'b': .5, 'm': 4, 'I': .3}] * 3})
    assert m3.n == 3
    with pytest.raises(ConfigError, match=r'model\.links\[1\]\.m'):
        fm.model_from_dict({'links': [{'a': .5, 'b': .5, 'm': 4, 'I': .3}, {'a': .5, 'b': .5, 'm': -1, 'I': .3}]})
    with pytest.raises(ConfigError, match=r'model\.m0'):
        fm.model_from_dict({'m0': 0})
    with pytest.raises(ConfigError, match=r'model\.mass'):
        fm.model_from_dict({'mass': 3})
    with pytest.raises(ConfigError, match=r'model\.links'):
        fm.model_from_dict({'links': []})
    with pytest.raises(ConfigError, match=r'model\.base_size'):
        fm.model_from_dict({'base_size': [1.0, float('nan')]})
    with pytest.raises(ValueError, match='shape'):
        fm.mass_matrix(m, np.zeros(4))


# --- geometry -------------------------------------------------------------------------------

def test_segment_nearest_point_against_dense_sampling():
    a = RNG.normal(size=(50, 2))
    b = RNG.normal(size=(50, 2))
    p = RNG.normal(size=(50, 2)) * 2
    pt, s = geo.nearest_point_on_segment(a, b, p)
    ss = np.linspace(0, 1, 20001)
    samples = a[:, None, :] + ss[None, :, None] * (b - a)[:, None, :]
    brute = np.linalg.norm(samples - p[:, None, :], axis=-1).min(axis=1)
    d = geo.segment_point_distance(a, b, p)
    assert np.all(d <= brute + 1e-12)
    assert np.abs(d - brute).max() < 1e-6
    np.testing.assert_allclose(pt, a + s[:, None] * (b - a))
    # degenerate segment
    pt0, s0 = geo.nearest_point_on_segment([1.0, 1.0], [1.0, 1.0], [3.0, 0.0])
    np.testing.assert_array_equal(pt0, [1.0, 1.0])
    assert s0 == 0.0


def test_polygon_nearest_point_and_sign():
    m = fm.default_model()
    q = np.array([0.2, -0.1, 0.6, 0.0, 0.0])
    V = fm.base_corners(m, q)
    # outside: brute force over the boundary
    for _ in range(20):
        p = RNG.uniform(-2, 2, 2)
        pt, sd = geo.nearest_point_on_convex_polygon(V, p)
        edges = np.concatenate([V[k] + np.linspace(0, 1, 4001)[:, None] * (V[(k + 1) % 4] - V[k])
                                for k in range(4)])
        brute = np.linalg.norm(edges - p, axis=1).min()
        assert abs(abs(sd) - brute) < 1e-6
        # inside test via the base frame
        R = np.array([[np.cos(.6), -np.sin(.6)], [np.sin(.6), np.cos(.6)]])
        local = R.T @ (p - q[:2])
        inside = np.all(np.abs(local) <= 0.5)
        assert (sd < 0) == inside
    pt, sd = geo.nearest_point_on_convex_polygon(V, q[:2])
    assert sd == pytest.approx(-0.5)
    _, clr = geo.polygon_circle_distance(V, q[:2] + 2 * np.array([np.cos(.6), np.sin(.6)]), 0.3)
    assert clr == pytest.approx(2 - 0.5 - 0.3)
    _, clr = geo.segment_circle_distance([0, 0], [1, 0], [0.5, 1.0], 0.25)
    assert clr == pytest.approx(0.75)
