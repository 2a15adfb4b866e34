"""The IPOPT peer's own symbolic model (CasADi) against ffsm_model.model (an independent numpy
derivation): H, c, a(theta) and the EE position must agree to 1e-9, and the peer's NLP must
produce a finite, torque-limited step."""
from __future__ import annotations

import math

import numpy as np
import pytest

casadi = pytest.importorskip('casadi')

from ffsm_model import model as fm  # noqa: E402
from ffsm_bench import peer_ipopt as pi  # noqa: E402


def _models():
    out = [fm.default_model()]
    # a non-paper model: three links, off-axis mount, unequal a/b
    out.append(fm.FfsmModel(m0=25.0, I0=3.1, base_size=(0.8, 0.6), mount=(0.4, 0.15), links=(
        fm.LinkParams(0.3, 0.45, 3.0, 0.2), fm.LinkParams(0.4, 0.2, 2.0, 0.11),
        fm.LinkParams(0.25, 0.35, 1.5, 0.05))))
    return out


@pytest.fixture(scope='module', params=[0, 1], ids=['paper', 'three_link'])
def pair(request):
    model = _models()[request.param]
    return model, pi.SymbolicModel(model)


def _samples(n, k=12, seed=3):
    rng = np.random.default_rng(seed)
    return (rng.uniform(-math.pi, math.pi, (k, n)), rng.uniform(-2.0, 2.0, (k, n)),
            rng.uniform(-math.pi, math.pi, k))


def test_the_peer_reads_the_one_model_description():
    """No second encoding of the arm: the peer's symbolic model holds the FfsmModel it was built
    from, a changed number in it changes the peer's dynamics (and only through it), and the model's
    ROS-parameter specs default to the same FfsmModel."""
    from ffsm_model.model_params import MODEL_SPECS, model_to_params
    model = fm.default_model()
    heavier = fm.FfsmModel(m0=80.0)
    sm, sm_h = pi.SymbolicModel(model), pi.SymbolicModel(heavier)
    assert sm.model is model and sm_h.model is heavier
    th = np.array([0.3, 1.1])
    np.testing.assert_allclose(np.asarray(sm_h.H(th)), fm.generalized_inertia(heavier, th), rtol=0, atol=1e-9)
    assert not np.allclose(np.asarray(sm_h.H(th)), np.asarray(sm.H(th)))
    with pytest.raises(TypeError, match='FfsmModel'):
        pi.SymbolicModel({'m0': 40.0})
    with pytest.raises(pi.ConfigError, match='peer.symbolic'):
        pi.IpoptPeer(heavier, pi.PeerConfig(Np=2), symbolic=sm)
    assert {s.name: s.default for s in MODEL_SPECS} == model_to_params(model)


def test_generalized_inertia_and_coriolis_match(pair):
    model, sm = pair
    for th, thd, _ in zip(*_samples(model.n)):
        H_ref, c_ref = fm.reduced_dynamics_terms(model, th, thd)
        np.testing.assert_allclose(np.asarray(sm.H(th)), H_ref, rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.asarray(sm.c(th, thd)).ravel(), c_ref, rtol=0, atol=1e-9)


def test_base_attitude_rate_and_ee_match(pair):
    model, sm = pair
    for th, _, psi in zip(*_samples(model.n)):
        np.testing.assert_allclose(np.asarray(sm.a(th)).ravel(),
                                   fm.base_attitude_rate_map(model, th), rtol=0, atol=1e-9)
        q = fm.configuration_at_rest(model, th, psi0=psi)
        np.testing.assert_allclose(np.asarray(sm.ee(psi, th)).ravel(),
                                   fm.end_effector_position(model, q), rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.asarray(sm.joints(psi, th)).T,
                                   fm.joint_positions(model, q), rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.asarray(sm.base(psi, th)).ravel(), q[:2], rtol=0, atol=1e-9)


def test_reduced_dynamics_match_full_forward_dynamics(pair):
    """theta_dd from the peer's reduced model equals the full model's joint accelerations on a
    zero-momentum state (a third route: no H or c of ffsm_model involved)."""
    model, sm = pair
    n = model.n
    rng = np.random.default_rng(7)
    for th, thd, psi in zip(*_samples(model.n, k=6)):
        tau = rng.uniform(-10, 10, n)
        q = fm.configuration_at_rest(model, th, psi0=psi)
        qd = np.concatenate([fm.base_velocity(model, q, thd), thd])
        np.testing.assert_allclose(fm.momentum(model, q, qd), 0.0, atol=1e-10)
        qdd = fm.forward_dynamics(model, q, qd, tau)
        x = np.concatenate([th, thd, [psi]])
        xdot = np.asarray(sm.xdot(x, tau)).ravel()
        np.testing.assert_allclose(xdot[n:2 * n], qdd[3:], rtol=0, atol=1e-8)
        np.testing.assert_allclose(xdot[2 * n], qd[2], rtol=0, atol=1e-9)


def test_peer_step_is_finite_and_within_limits():
    model = fm.default_model()
    cfg = pi.PeerConfig(Np=8, max_iter=50)
    peer = pi.IpoptPeer(model, cfg)
    x0 = pi.initial_state_on_circle(peer.model)
    np.testing.assert_allclose(np.asarray(peer.model.ee(0.0, x0[:2])).ravel(), [1.0, 0.0], atol=1e-10)
    ref = pi.paper_circle(cfg.h * np.arange(1, cfg.Np + 1))
    obstacles = np.array([[1.0, 0.6, 0.0, 0.0, 0.1]])
    res = peer.step(x0, np.zeros(2), ref, obstacles)
    assert res.success, res.status
    assert np.all(np.isfinite(res.tau)) and np.all(np.abs(res.tau) <= cfg.tau_max + 1e-9)
    assert res.predicted_ee.shape == (cfg.Np, 2)
    # the shooting solution is a trajectory of the real plant: replaying the planned torques on
    # ffsm_sim.plant (full dynamics, 1 ms RK4) reproduces the predicted EE path
    from ffsm_sim.plant import simulate
    sim = simulate(model, fm.configuration_at_rest(model, x0[:2]), res.tau_plan, cfg.h, substeps=10)
    ee_sim = fm.end_effector_position(model, sim.q[1:])
    np.testing.assert_allclose(res.predicted_ee, ee_sim, rtol=0, atol=1e-7)
    assert res.max_slack < 1e-6          # the obstacle at 0.6 m is not binding
    # warm-started second step converges in fewer iterations than the cold one
    res2 = peer.step(x0, res.tau, ref, obstacles)
    assert res2.success and res2.iterations <= res.iterations


def test_peer_closed_loop_runs_in_the_one_loop_and_the_plant_follows_its_prediction():
    """run_peer_closed_loop drives the peer through ffsm_eval.closed_loop.ClosedLoop on the full
    plant (ffsm_sim): the reduced state it hands the peer is the plant's, and the EE one period
    later is where the peer's own (independent, symbolic) model predicted it."""
    model = fm.default_model()
    peer = pi.IpoptPeer(model, pi.PeerConfig(Np=8, max_iter=50))
    th, thd, psi = np.array([0.2, 1.4]), np.array([0.3, -0.2]), 0.4
    q = fm.configuration_at_rest(model, th, psi0=psi)
    qd = np.concatenate([fm.base_velocity(model, q, thd), thd])
    np.testing.assert_allclose(pi.reduced_state(q, qd), np.concatenate([th, thd, [psi]]), rtol=0, atol=1e-15)
    steps = []
    ctrl_step = pi.PeerController.step

    def spy(self, *a, **k):
        res = ctrl_step(self, *a, **k)
        steps.append(res)
        return res
    pi.PeerController.step = spy
    try:
        run = pi.run_peer_closed_loop(peer, 0.05)
    finally:
        pi.PeerController.step = ctrl_step
    assert len(steps) == 5 and run.plant.startswith('ffsm_sim.plant')
    np.testing.assert_allclose(run.ee[0], [1.0, 0.0], atol=1e-10)
    for k in range(4):
        np.testing.assert_allclose(run.ee[k + 1], steps[k].predicted_ee[0], rtol=0, atol=1e-7)
    np.testing.assert_array_equal(run.tau, np.array([s.tau for s in steps]))
