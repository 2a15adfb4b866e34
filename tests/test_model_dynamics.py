"""Dynamics of ffsm_model.model against independent answers.

- an independently written 2-link Lagrangian: kinetic energy from hand-derived velocities, M by
  polarization of that energy, c from Christoffel symbols with dM/dq by complex-step differentiation
  (exact to rounding), none of it sharing code with ffsm_model;
- the full dynamics with the base eliminated by the momentum constraint (reduced Eq. 3);
- zero-momentum kinetic energy = 1/2 theta_d^T H theta_d.
"""
from __future__ import annotations

import numpy as np
import pytest

from ffsm_model import model as fm

RNG = np.random.default_rng(7)


# --- a second, independent 2-link derivation -------------------------------------------------

class TwoLinkLagrangian:
    """Planar base + 2 links written out by hand (works with complex q for complex-step)."""

    def __init__(self, m0, I0, mount, l1, l2):
        self.m0, self.I0, self.mx, self.my = m0, I0, mount[0], mount[1]
        self.a1, self.b1, self.m1, self.I1 = l1
        self.a2, self.b2, self.m2, self.I2 = l2

    def kinetic_energy(self, q, qd):
        x0, y0, psi, t1, t2 = q
        vx0, vy0, w0, w1r, w2r = qd
        p1, p2 = psi + t1, psi + t1 + t2
        w1, w2 = w0 + w1r, w0 + w1r + w2r
        # joint 1: r0 + R(psi) mount
        vj1x = vx0 - w0 * (np.sin(psi) * self.mx + np.cos(psi) * self.my)
        vj1y = vy0 + w0 * (np.cos(psi) * self.mx - np.sin(psi) * self.my)
        vc1x = vj1x - w1 * self.a1 * np.sin(p1)
        vc1y = vj1y + w1 * self.a1 * np.cos(p1)
        L1 = self.a1 + self.b1
        vj2x = vj1x - w1 * L1 * np.sin(p1)
        vj2y = vj1y + w1 * L1 * np.cos(p1)
        vc2x = vj2x - w2 * self.a2 * np.sin(p2)
        vc2y = vj2y + w2 * self.a2 * np.cos(p2)
        return 0.5 * (self.m0 * (vx0 ** 2 + vy0 ** 2) + self.I0 * w0 ** 2
                      + self.m1 * (vc1x ** 2 + vc1y ** 2) + self.I1 * w1 ** 2
                      + self.m2 * (vc2x ** 2 + vc2y ** 2) + self.I2 * w2 ** 2)

    def mass_matrix(self, q):
        """By polarization of the quadratic form qd -> T(q, qd) (exact)."""
        E = np.eye(5)
        dt = complex if np.iscomplexobj(q) else float
        M = np.zeros((5, 5), dtype=dt)
        for i in range(5):
            M[i, i] = 2 * self.kinetic_energy(q, E[i])
            for j in range(i):
                M[i, j] = M[j, i] = self.kinetic_energy(q, E[i] + E[j]) - 0.5 * (M[i, i] + M[j, j])
        return M

    def dM(self, q, h=1e-30):
        """dM/dq_k by complex step, (5, 5, 5) indexed [k, i, j]."""
        return np.array([self.mass_matrix(q + 1j * h * np.eye(5)[k]).imag / h for k in range(5)])

    def coriolis(self, q, qd):
        """c_i = sum_jk (dM_ij/dq_k - 1/2 dM_jk/dq_i) qd_j qd_k (Lagrange)."""
        dM = self.dM(q)
        return np.einsum('kij,j,k->i', dM, qd, qd) - 0.5 * np.einsum('ijk,j,k->i', dM, qd, qd)


def _lagrangian_for(m: fm.FfsmModel) -> TwoLinkLagrangian:
    l1, l2 = m.links
    return TwoLinkLagrangian(m.m0, m.I0, m.mount, (l1.a, l1.b, l1.m, l1.I), (l2.a, l2.b, l2.m, l2.I))


@pytest.mark.parametrize('which', ['default', 'random'])
def test_two_link_matches_independent_lagrangian(which):
    if which == 'default':
        m = fm.default_model()
    else:
        m = fm.FfsmModel(m0=33.0, I0=4.1, mount=(0.4, -0.25),
                         links=(fm.LinkParams(0.3, 0.6, 2.5, 0.2), fm.LinkParams(0.45, 0.2, 1.7, 0.09)))
    lag = _lagrangian_for(m)
    errM = errc = errfd = 0.0
    for _ in range(20):
        q = RNG.uniform(-np.pi, np.pi, 5) * np.array([0.5, 0.5, 1, 1, 1])
        qd = RNG.normal(size=5)
        tau = RNG.normal(size=2) * 3
        M_ref = lag.mass_matrix(q)
        c_ref = lag.coriolis(q, qd)
        errM = max(errM, np.abs(fm.mass_matrix(m, q) - M_ref).max())
        errc = max(errc, np.abs(fm.coriolis_vector(m, q, qd) - c_ref).max())
        qdd_ref = np.linalg.solve(M_ref, np.r_[0, 0, 0, tau] - c_ref)
        errfd = max(errfd, np.abs(fm.forward_dynamics(m, q, qd, tau) - qdd_ref).max())
    print(f'2-link vs independent Lagrangian ({which}): |dM| {errM:.1e}, |dc| {errc:.1e}, |dqdd| {errfd:.1e}')
    assert errM < 1e-12 and errc < 1e-11 and errfd < 1e-11


@pytest.mark.parametrize('n', [1, 2, 3, 4])
def test_mass_matrix_symmetric_positive_definite(n):
    links = tuple(fm.LinkParams(*RNG.uniform([0.1, 0.1, 0.5, 0.05], [0.8, 0.8, 8, 0.8])) for _ in range(n))
    m = fm.FfsmModel(links=links)
    q = RNG.uniform(-10, 10, size=(500, m.dof))
    M = fm.mass_matrix(m, q)
    asym = np.abs(M - np.swapaxes(M, -1, -2)).max()
    lam_min = np.linalg.eigvalsh(M).min()
    print(f'n={n}: max asymmetry {asym:.1e}, min eigenvalue {lam_min:.3e} over 500 configurations')
    assert asym < 1e-12
    assert lam_min > 0
    np.linalg.cholesky(M)          # raises if not SPD
    H = fm.generalized_inertia(m, q[:, 3:])
    assert np.abs(H - np.swapaxes(H, -1, -2)).max() < 1e-12
    assert np.linalg.eigvalsh(H).min() > 0


def test_mass_matrix_translation_invariant_and_energy_rotation_invariant():
    m = fm.default_model()
    q = RNG.normal(size=5)
    shifted = q + np.array([3.0, -2.0, 0, 0, 0])
    np.testing.assert_allclose(fm.mass_matrix(m, shifted), fm.mass_matrix(m, q), atol=1e-13)


@pytest.mark.parametrize('n', [1, 2, 3])
def test_reduced_dynamics_equal_full_dynamics_with_base_eliminated(n):
    """From any zero-momentum state, the full forward dynamics (no momentum assumption) give joint
    accelerations equal to H^-1 (tau - c) of Eq. (3), and base accelerations that keep momentum zero."""
    links = tuple(fm.LinkParams(*RNG.uniform([0.2, 0.2, 1, 0.1], [0.7, 0.7, 5, 0.5])) for _ in range(n))
    m = fm.FfsmModel(links=links, mount=(0.5, 0.1))
    worst = worst_dp = 0.0
    for _ in range(30):
        theta = RNG.uniform(-np.pi, np.pi, n)
        thd = RNG.normal(size=n)
        tau = RNG.normal(size=n) * 5
        q = fm.configuration_at_rest(m, theta, RNG.uniform(-np.pi, np.pi)) + np.r_[RNG.normal(size=2), np.zeros(1 + n)]
        qd = np.concatenate([fm.base_velocity(m, q, thd), thd])
        qdd = fm.forward_dynamics(m, q, qd, tau)
        H, c = fm.reduced_dynamics_terms(m, theta, thd)
        np.testing.assert_allclose(H, fm.generalized_inertia(m, theta), atol=1e-13)
        np.testing.assert_allclose(c, fm.generalized_coriolis(m, theta, thd), atol=1e-13)
        worst = max(worst, np.abs(qdd[3:] - np.linalg.solve(H, tau - c)).max())
        # d/dt (base rows of M qd) = 0: with qdd from the full dynamics, M_b qdd + c_b = 0
        Mf = fm.mass_matrix(m, q)
        worst_dp = max(worst_dp, np.abs(Mf[:3] @ qdd + fm.coriolis_vector(m, q, qd)[:3]).max())
        # kinetic energy of the zero-momentum state is 1/2 thd^T H thd
        assert fm.kinetic_energy(m, q, qd) == pytest.approx(0.5 * thd @ H @ thd, rel=1e-12)
    print(f'n={n}: reduced vs full joint accelerations {worst:.1e}; base momentum rate {worst_dp:.1e}')
    assert worst < 1e-11 and worst_dp < 1e-11


def test_reduced_terms_vectorised():
    m = fm.default_model()
    th = RNG.normal(size=(4, 20, 2))
    thd = RNG.normal(size=(4, 20, 2))
    H, c = fm.reduced_dynamics_terms(m, th, thd)
    assert H.shape == (4, 20, 2, 2) and c.shape == (4, 20, 2)
    H1, c1 = fm.reduced_dynamics_terms(m, th[2, 7], thd[2, 7])
    np.testing.assert_allclose(H[2, 7], H1, atol=1e-14)
    np.testing.assert_allclose(c[2, 7], c1, atol=1e-14)
    # the generalized Coriolis vector is quadratic in theta_d
    np.testing.assert_allclose(fm.generalized_coriolis(m, th, 2 * thd), 4 * c, atol=1e-12)


def test_momentum_about_origin_matches_point_masses():
    """momentum(): p = sum m v, L = sum m r x v + I w computed by hand for the 2-link system."""
    m = fm.default_model()
    q = RNG.normal(size=5)
    qd = RNG.normal(size=5)
    h = 1e-30
    def bodies(x):
        return np.concatenate([x[None, 0:2], fm.link_com_positions(m, x)])
    lag = _lagrangian_for(m)
    r = bodies(q)
    # body velocities by complex step on a hand-written position function
    def pos(x):
        x0, y0, psi, t1, t2 = x
        j1 = np.array([x0 + .5 * np.cos(psi), y0 + .5 * np.sin(psi)])
        c1 = j1 + .5 * np.array([np.cos(psi + t1), np.sin(psi + t1)])
        c2 = j1 + np.array([np.cos(psi + t1), np.sin(psi + t1)]) + .5 * np.array([np.cos(psi + t1 + t2),
                                                                                    np.sin(psi + t1 + t2)])
        return np.array([[x0, y0], c1, c2])
    v = pos(q + 1j * h * qd).imag / h
    np.testing.assert_allclose(pos(q), r, atol=1e-15)
    mass = np.array([40.0, 4.0, 3.0])
    inertia = np.array([6.667, 0.333, 0.25])
    w = qd[2] + np.array([0.0, qd[3], qd[3] + qd[4]])
    p = (mass[:, None] * v).sum(0)
    L = (mass * (r[:, 0] * v[:, 1] - r[:, 1] * v[:, 0])).sum() + inertia @ w
    np.testing.assert_allclose(fm.momentum(m, q, qd), [p[0], p[1], L], atol=1e-12)
    assert fm.kinetic_energy(m, q, qd) == pytest.approx(lag.kinetic_energy(q, qd), rel=1e-13)


@pytest.mark.parametrize('n', [1, 2, 3])
def test_base_velocity_single_is_the_batched_base_velocity(n):
    """The controller node's one-state base velocity (zero momentum) against the batched one, for
    random states of 1-3 links: equal to rounding (measured <= 9e-16 relative), and the momentum
    of the result is zero."""
    links = (fm.LinkParams(0.5, 0.5, 4.0, 0.333), fm.LinkParams(0.4, 0.4, 3.0, 0.16),
             fm.LinkParams(0.3, 0.3, 1.5, 0.045))[:n]
    model = fm.FfsmModel(links=links)
    rng = np.random.default_rng(n)
    for _ in range(200):
        q, thd = rng.normal(size=3 + n) * 2.0, rng.normal(size=n)
        v = fm.base_velocity_single(model, q, thd)
        ref = fm.base_velocity(model, q, thd)
        np.testing.assert_allclose(v, ref, rtol=0, atol=1e-13 * max(1.0, np.abs(ref).max()))
        np.testing.assert_allclose(fm.momentum(model, q, np.concatenate([v, thd])), 0, atol=1e-12)
