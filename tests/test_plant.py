"""ffsm_sim.plant: conservation laws over long runs, work-energy, ZOH semantics, RK4 order."""
from __future__ import annotations

import numpy as np
import pytest

from ffsm_model import model as fm
from ffsm_model.errors import ConfigError
from ffsm_sim import plant_kernel
from ffsm_sim.plant import Plant, rk4_step, simulate


def sinusoidal_torque(n):
    amp = np.array([0.8, -0.5, 0.3, 0.2])[:n]
    freq = np.array([1.3, 2.1, 0.7, 1.7])[:n]
    phase = np.array([0.0, 0.4, 1.0, -0.3])[:n]
    return lambda t: amp * np.sin(freq * t + phase)


def _three_link():
    return fm.FfsmModel(links=(fm.LinkParams(0.5, 0.5, 4.0, 0.333), fm.LinkParams(0.4, 0.4, 3.0, 0.16),
                               fm.LinkParams(0.3, 0.3, 1.5, 0.045)))


def _one_link():
    return fm.FfsmModel(links=(fm.LinkParams(0.5, 0.5, 4.0, 0.333),))


def test_conservation_over_10s_of_sinusoidal_torques_default_model():
    """From rest with the CoM at the origin: momentum drift < 1e-10, CoM fixed to 1e-10 m,
    KE = work of the torques to 1e-8 J (dt = 1 ms RK4, 1000 control periods of 10 ms)."""
    m = fm.default_model()
    q0 = fm.configuration_at_rest(m, np.array([0.3, 0.8]), 0.1)
    r = simulate(m, q0, sinusoidal_torque(2), control_period=0.01, substeps=10, steps=1000)
    P = fm.momentum(m, r.q, r.qd)
    com = fm.system_com(m, r.q)
    ke = fm.kinetic_energy(m, r.q, r.qd)
    drift, com_err, e_err = np.abs(P).max(), np.abs(com).max(), np.abs(ke - r.work).max()
    print(f'default, 10 s: momentum drift {drift:.2e}, CoM {com_err:.2e} m, |KE - W| {e_err:.2e} J '
          f'(max KE {ke.max():.3f} J, max |qd| {np.abs(r.qd).max():.2f})')
    assert r.t[-1] == pytest.approx(10.0)
    assert ke.max() > 0.5 and np.ptp(r.q[:, 3:], axis=0).min() > 0.5      # the arm really moved
    assert np.ptp(r.q[:, 2]) > 0.01                                          # and the base reacted
    assert drift < 1e-10
    assert com_err < 1e-10
    assert e_err < 1e-8
    # the base attitude follows the zero-momentum map: psi0_dot = a(theta) . theta_dot
    a = fm.base_attitude_rate_map(m, r.q[:, 3:])
    assert np.abs(r.qd[:, 2] - np.einsum('ij,ij->i', a, r.qd[:, 3:])).max() < 1e-10


@pytest.mark.parametrize('make', [_one_link, _three_link], ids=['n1', 'n3'])
def test_other_arm_lengths_run_and_conserve(make):
    m = make()
    q0 = fm.configuration_at_rest(m, np.linspace(0.2, 0.9, m.n), -0.3)
    r = simulate(m, q0, sinusoidal_torque(m.n), control_period=0.01, substeps=10, steps=300)
    P = fm.momentum(m, r.q, r.qd)
    com = fm.system_com(m, r.q)
    ke = fm.kinetic_energy(m, r.q, r.qd)
    print(f'n={m.n}, 3 s: momentum drift {np.abs(P).max():.2e}, CoM {np.abs(com).max():.2e} m, '
          f'|KE - W| {np.abs(ke - r.work).max():.2e} J')
    assert np.all(np.isfinite(r.q)) and ke.max() > 0.05
    assert np.abs(P).max() < 1e-10
    assert np.abs(com).max() < 1e-10
    assert np.abs(ke - r.work).max() < 1e-8


def test_nonzero_momentum_is_conserved_too():
    """The plant makes no zero-momentum assumption: a drifting, spinning start keeps its momentum."""
    m = fm.default_model()
    q0 = fm.configuration_at_rest(m, np.array([0.5, -0.4]))
    qd0 = np.array([0.05, -0.02, 0.1, 0.3, -0.2])
    r = simulate(m, q0, sinusoidal_torque(2), control_period=0.01, substeps=10, steps=200, qd0=qd0)
    P = fm.momentum(m, r.q, r.qd)
    assert np.abs(P - P[0]).max() < 1e-10
    com = fm.system_com(m, r.q)
    np.testing.assert_allclose(com, com[0] + np.outer(r.t, P[0, :2] / m.total_mass), atol=1e-10)


def test_rk4_converges_at_fourth_order():
    m = fm.default_model()
    tau = sinusoidal_torque(2)
    q0 = fm.configuration_at_rest(m, np.array([0.3, 0.8]), 0.1)
    x0 = np.concatenate([q0, np.zeros(5), [0.0]])
    T = 2.0

    def run(h):
        x = x0.copy()
        k = int(round(T / h))
        for i in range(k):
            x = rk4_step(m, x, i * h, h, tau)
        return x

    ref = run(T / 3200)
    hs = [T / 100, T / 200, T / 400]
    errs = [np.abs(run(h)[:10] - ref[:10]).max() for h in hs]
    ratios = [errs[i] / errs[i + 1] for i in range(len(errs) - 1)]
    print('RK4 errors', ['%.2e' % e for e in errs], 'ratios', ['%.2f' % r for r in ratios])
    for rt in ratios:
        assert 14.0 < rt < 18.0


def test_zero_order_hold_matches_continuous_function_of_the_same_steps():
    m = fm.default_model()
    q0 = fm.configuration_at_rest(m, np.array([0.2, 0.4]))
    taus = np.array([[0.5, -0.2], [0.0, 0.3], [-0.4, 0.1]])
    r = simulate(m, q0, taus, control_period=0.01, substeps=5)
    # the same piecewise-constant torque as a function of time
    pw = lambda t: taus[min(int(np.floor(t / 0.01 + 1e-9)), 2)]          # noqa: E731
    p = Plant(m, 0.002, 5, q0)
    for k in range(3):
        p.step(lambda t, k=k: taus[k])
        np.testing.assert_allclose(p.q, r.q[k + 1], atol=1e-15)
    assert pw(0.015).tolist() == taus[1].tolist()
    np.testing.assert_array_equal(r.tau, taus)
    # and a run is reproducible bit for bit
    r2 = simulate(m, q0, taus, control_period=0.01, substeps=5)
    np.testing.assert_array_equal(r.q, r2.q)
    np.testing.assert_array_equal(r.qd, r2.qd)


def test_plant_step_and_errors():
    m = fm.default_model()
    p = Plant(m, 0.001, 10)
    assert p.control_period == pytest.approx(0.01)
    q, qd = p.state
    np.testing.assert_allclose(fm.system_com(m, q), 0, atol=1e-15)
    np.testing.assert_array_equal(qd, 0)
    p.step([0.0, 0.0])
    np.testing.assert_array_equal(p.qd, 0)                      # no torque, at rest: stays at rest
    p.step([1.0, 0.0], period=0.0035)                          # 4 substeps of 0.875 ms
    assert p.t == pytest.approx(0.0135)
    assert p.qd[3] > 0 and p.qd[2] < 0                          # joint 1 forward, base reacts backwards
    with pytest.raises(ValueError, match='tau'):
        p.step([1.0])
    with pytest.raises(ValueError, match='tau'):
        p.step([np.nan, 0.0])
    with pytest.raises(ConfigError, match='dt_substep'):
        Plant(m, 0.0, 10)
    with pytest.raises(ConfigError, match='substeps'):
        Plant(m, 0.001, 0)


def test_plant_step_bitwise_equal_to_rk4_step():
    """Plant.step's constant-torque path (_rk4_constant, lean solve) is the reference rk4_step loop
    bit for bit, over a long run with changing torques."""
    from ffsm_sim.plant import Plant, rk4_step
    model = fm.FfsmModel()
    rng = np.random.default_rng(3)
    q0 = fm.configuration_at_rest(model, np.array([0.4, -0.7]))
    qd0 = np.concatenate([fm.base_velocity(model, q0, np.array([0.3, -0.2])), [0.3, -0.2]])
    plant = Plant(model, 0.001, 10, q0, qd0, kernel='numpy')
    x = np.concatenate([q0, qd0, [0.0]])
    for k in range(300):
        tau = rng.normal(size=2) * 2.0
        plant.step(tau)
        for i in range(10):
            x = rk4_step(model, x, k * 0.01 + i * 0.001, 0.001, tau)
        q, qd = plant.state
        assert q.tobytes() == x[:5].tobytes() and qd.tobytes() == x[5:10].tobytes(), k
        assert plant.work == float(x[-1])


def test_lean_solve_same_as_linalg_solve():
    """forward_dynamics_single(lean_solve=True): bit for bit the np.linalg.solve result, and for a
    non-finite state (the gufunc's result is not finite: np.linalg.solve decides) the same output."""
    model = fm.FfsmModel()
    rng = np.random.default_rng(4)
    for _ in range(50):
        q, qd, tau = rng.normal(size=5), rng.normal(size=5), rng.normal(size=2)
        a = fm.forward_dynamics_single(model, q, qd, tau)
        with np.errstate(invalid='ignore'):
            b = fm.forward_dynamics_single(model, q, qd, tau, lean_solve=True)
        assert a.tobytes() == b.tobytes()
    q = np.full(5, np.nan)
    with np.errstate(invalid='ignore'):
        ref = fm.forward_dynamics_single(model, q, np.zeros(5), np.zeros(2))
        out = fm.forward_dynamics_single(model, q, np.zeros(5), np.zeros(2), lean_solve=True)
    assert out.shape == (5,) and not np.all(np.isfinite(out))
    assert np.array_equal(out, ref, equal_nan=True)


def _random_start(model, rng):
    q0 = fm.configuration_at_rest(model, rng.normal(size=model.n))
    qd0 = np.zeros(model.dof)
    qd0[3:] = rng.normal(size=model.n) * 0.5
    qd0[:3] = fm.base_velocity(model, q0, qd0[3:])
    return q0, qd0


@pytest.mark.skipif(not plant_kernel.AVAILABLE, reason='numba is not installed')
@pytest.mark.parametrize('make', [fm.default_model, _three_link, _one_link])
def test_compiled_period_agrees_with_the_numpy_reference(make):
    """Plant(kernel='numba') (ffsm_sim.plant_kernel, Cholesky) against the numpy reference (LU),
    300 periods of random torques from random moving starts, 2 and 3 links. Measured: at most
    3e-15 apart, the same as the reference against itself with the start perturbed by 1e-15
    (relative): rounding, amplified by the dynamics. The bound leaves 300x of that."""
    model = make()
    for seed in range(3):
        rng = np.random.default_rng(seed)
        q0, qd0 = _random_start(model, rng)
        fast = Plant(model, 0.001, 10, q0, qd0, kernel='numba')
        ref = Plant(model, 0.001, 10, q0, qd0, kernel='numpy')
        assert fast.kernel == 'numba' and ref.kernel == 'numpy'
        for k in range(300):
            tau = rng.normal(size=model.n) * 3.0
            fast.step(tau)
            ref.step(tau)
            np.testing.assert_allclose(np.concatenate(fast.state), np.concatenate(ref.state), rtol=0, atol=1e-12,
                                       err_msg=f'seed {seed}, period {k}')
        assert fast.work == pytest.approx(ref.work, abs=1e-12)
        fast.step(tau, period=0.0035)                      # a shorter period: 4 substeps of 0.875 ms
        ref.step(tau, period=0.0035)
        np.testing.assert_allclose(np.concatenate(fast.state), np.concatenate(ref.state), rtol=0, atol=1e-12)


@pytest.mark.skipif(not plant_kernel.AVAILABLE, reason='numba is not installed')
def test_a_period_the_kernel_cannot_integrate_is_the_numpy_paths_result():
    """A diverging state (huge joint rate: the dynamics overflow): the kernel gives up and the
    numpy path decides, so both kernels return the same non-finite state."""
    model = fm.default_model()
    q0 = fm.configuration_at_rest(model, np.zeros(2))
    out = []
    for kernel in ('numba', 'numpy'):
        p = Plant(model, 0.001, 10, q0, np.array([0.0, 0.0, 0.0, 1e200, 0.0]), kernel=kernel)
        out.append(np.concatenate(p.step([0.0, 0.0])))
    assert not np.all(np.isfinite(out[0]))
    assert np.array_equal(out[0], out[1], equal_nan=True)


def test_plant_kernel_choice_is_validated():
    with pytest.raises(ConfigError, match='kernel'):
        Plant(fm.default_model(), 0.001, 10, kernel='fortran')
    assert Plant(fm.default_model(), 0.001, 10, kernel='numpy').kernel == 'numpy'
    assert Plant(fm.default_model(), 0.001, 10).kernel == ('numba' if plant_kernel.AVAILABLE else 'numpy')
