"""ffsm_eval.avoidability against known answers.

* the optimiser's CoM-frame model (Routh reduction, any momentum) against the real plant;
* its symbolic clearance (links as segments, base as rectangle) against ffsm_model.geometry and
  against closed_loop.true_clearance, and the verification geometry against a hand-made case;
* a static obstacle far away: avoidable, the reference tracked (deviation ~ 0);
* an obstacle sweeping through the base (which the arm cannot move): likely unavoidable, the best
  clearance found negative;
* an obstacle just outside the reference circle: the EE must stay ``r + d_uf`` from its centre while
  the reference passes ``delta`` from it, so no motion deviates by less than ``r + d_uf - delta``
  (the link behind the EE points away from the obstacle, so the EE is the body that binds);
  the optimiser's minimum lies at that bound plus its own margin;
* an obstacle overlapping the arm at t0: proven unavoidable;
* the verification rejects a motion the plant disagrees with (a plant with a longer link 2 than
  the optimiser's model), and only verified motions count.

Windows are short (1.2 s at dt = 0.04 s) and the NLP is not expanded so that every case takes
seconds; the campaign runs 2-3 s at 0.02 s.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip('casadi')

from ffsm_model import model as fm  # noqa: E402
from ffsm_model.errors import ConfigError  # noqa: E402
from ffsm_eval import avoidability as av  # noqa: E402
from ffsm_eval.closed_loop import initial_configuration, on_reference_velocity, true_clearance  # noqa: E402

MODEL = fm.default_model()
W = 0.5                                   # reference angular rate [rad/s] on the unit circle
D_UF = 0.05
TAU = np.array([10.0, 10.0])
FAST = dict(dt=0.04, expand=False, max_phase2=1)


def ref(t: float) -> np.ndarray:
    return np.array([math.cos(W * t), math.sin(W * t)])


def start_state(t0: float = 0.0):
    q0 = initial_configuration(MODEL, ref(t0))
    qd0 = on_reference_velocity(MODEL, q0, [-W * math.sin(W * t0), W * math.cos(W * t0)])
    return q0, qd0


def static(x: float, y: float, r: float):
    row = np.array([[x, y, 0.0, 0.0, r]])
    return lambda t: row


# ------------------------------------------------------------------ the model and the geometry

def test_com_frame_model_matches_plant_with_momentum():
    """Random torques, a state with linear and angular momentum: the optimiser's model (RK4, two
    steps per 20 ms) reproduces the plant's joints to well under a millimetre over 2 s."""
    from ffsm_sim.plant import simulate
    rng = np.random.default_rng(1)
    q0 = fm.configuration_at_rest(MODEL, [0.4, 1.2], psi0=0.3)
    q0[:2] += [0.3, -0.2]
    qd0 = rng.normal(0.0, 0.5, MODEL.dof)
    dt, N = 0.02, 100
    U = rng.uniform(-10, 10, (N, 2))
    res = simulate(MODEL, q0, U, dt, substeps=20, qd0=qd0)
    x, L, com, v = av.reduced_state(MODEL, q0, qd0)
    assert abs(L) > 0.1 and np.linalg.norm(v) > 0.1          # the case is not the trivial one
    dyn = av._dyn(MODEL)
    err = 0.0
    for k in range(N + 1):
        J = np.asarray(dyn.joints(x, com + v * k * dt)).T
        err = max(err, float(np.abs(J - fm.joint_positions(MODEL, res.q[k])).max()))
        if k < N:
            x = np.asarray(dyn.step(x, U[k], L, dt / 2)[1]).ravel()
    assert err < 1e-6


def test_symbolic_clearance_matches_independent_geometry():
    rng = np.random.default_rng(2)
    dyn = av._dyn(MODEL)
    cf = dyn.clearance_fn(2)
    for _ in range(40):
        th = rng.uniform(-math.pi, math.pi, 2)
        q = fm.configuration_at_rest(MODEL, th, psi0=rng.uniform(-math.pi, math.pi))
        q[:2] += rng.normal(0, 0.3, 2)
        qd = np.zeros(MODEL.dof)
        x, _, com, _ = av.reduced_state(MODEL, q, qd)
        obs = np.column_stack([rng.uniform(-2, 2, (2, 2)), np.zeros((2, 2)), rng.uniform(0.05, 0.3, 2)])
        obs[1, :2] = q[:2] + rng.uniform(-0.4, 0.4, 2)        # often inside the base: signed distance
        sym = np.asarray(cf(x, com, obs.ravel())).ravel().reshape(2, 3)
        ref_c = av.clearance_history(MODEL, q[None], obs[None])[0]
        np.testing.assert_allclose(sym, ref_c, atol=2e-5)      # sqrt smoothing: <= 1e-5 m at 0
        assert ref_c.min() == pytest.approx(true_clearance(MODEL, q, obs), abs=1e-12)


def test_clearance_history_hand_made_case():
    """Base centred at the origin, psi0 = 0, arm straight along +x: a disc of radius 0.1 centred at
    (0, -0.9) is 0.4 m below the base's bottom edge (y = -0.5) minus its radius: 0.3 m; the arm
    (y = 0 from x = 0.5 to 2.5) is 0.9 - 0.1 = 0.8 m from it (its nearest point x = 0.5)."""
    q = np.zeros(MODEL.dof)
    obs = np.array([[[0.0, -0.9, 0.0, 0.0, 0.1]]])
    C = av.clearance_history(MODEL, q[None], obs)[0, 0]
    np.testing.assert_allclose(C, [0.3, math.hypot(0.5, 0.9) - 0.1, math.hypot(1.5, 0.9) - 0.1], atol=1e-12)


# ------------------------------------------------------------------ known answers

def test_far_static_obstacle_is_avoidable_without_deviation():
    q0, qd0 = start_state()
    r = av.check_avoidability(MODEL, q0, qd0, 0.0, 1.2, ref, static(3.0, 3.0, 0.1), TAU, D_UF, **FAST)
    assert r.verdict == 'avoidable' and r.reason == 'verified_motion'
    assert r.min_deviation_m < 2e-3
    assert r.best_clearance_m > 2.5
    assert r.motion is not None and r.motion.ok and r.motion.min_clearance >= D_UF
    assert r.duration == pytest.approx(1.2) and r.guesses_tried >= 1 and r.solve_time_s > 0
    assert av.min_deviation(MODEL, q0, qd0, 0.0, 1.2, ref, static(3.0, 3.0, 0.1), TAU, D_UF,
                            n_guesses=1, **FAST) < 2e-3


def test_obstacle_through_the_base_is_likely_unavoidable():
    """A 0.2 m disc crossing the base centre at 1 m/s: the base (40 kg of 47) moves only by the
    arm's reaction, a few centimetres, so the overlap is about the disc's radius plus half the base."""
    q0, qd0 = start_state()
    obs = lambda t: np.array([[-1.3 + 1.0 * t, 0.0, 1.0, 0.0, 0.2]])      # noqa: E731
    r = av.check_avoidability(MODEL, q0, qd0, 0.0, 1.2, ref, obs, TAU, D_UF, n_guesses=2, **FAST)
    assert r.verdict == 'likely_unavoidable' and r.reason == 'no_feasible_motion'
    assert math.isnan(r.min_deviation_m)
    assert r.best_clearance_m < -0.4
    assert r.guesses_tried == 2 and len(r.detail['phase1']) >= 2
    assert r.initial_clearance_m > D_UF                       # it was not decided at t0


def test_small_detour_matches_the_geometric_minimum():
    """Obstacle radius 0.1 centred 1.08 m from the CoM at 0.5 rad, the reference the unit circle
    at 0.5 rad/s: the reference passes delta = 0.08 m from its centre at t = 1 s. The EE must keep
    r + d_uf = 0.15 m from the centre, so every collision-free motion deviates by at least
    0.15 - 0.08 = 0.07 m, and pulling the EE straight inwards achieves it while link 2 (whose outer
    end binds) stays clear. The optimiser keeps its margin (2 mm) on top."""
    delta, rad, ang = 0.08, 0.1, 0.5
    bound = rad + D_UF - delta
    q0, qd0 = start_state()
    centre = np.array([(1 + delta) * math.cos(ang), (1 + delta) * math.sin(ang)])
    obs = static(centre[0], centre[1], rad)
    r = av.check_avoidability(MODEL, q0, qd0, 0.0, 1.6, ref, obs, TAU, D_UF, **FAST)
    assert r.verdict == 'avoidable'
    assert bound - 1e-3 <= r.min_deviation_m <= bound + r.detail['margin'] + 5e-3
    mv = r.motion
    assert mv.min_clearance >= D_UF and np.argmin(mv.clearance_by_body) == 2
    ee = fm.end_effector_position(MODEL, mv.q)
    assert np.linalg.norm(ee - centre, axis=1).min() >= rad + D_UF
    # the largest deviation happens at the encounter (reference closest to the centre at t = 1 s)
    assert abs(mv.t[int(np.argmax(mv.deviation))] - 1.0) < 0.15


def test_obstacle_overlapping_at_t0_is_proven_unavoidable():
    q0, qd0 = start_state()
    ee = fm.end_effector_position(MODEL, q0)
    r = av.check_avoidability(MODEL, q0, qd0, 0.0, 0.4, ref, static(ee[0] + 0.12, ee[1], 0.1), TAU,
                              D_UF, n_guesses=1, phase2=False, **FAST)
    assert r.initial_clearance_m <= 0.02 + 1e-9
    assert r.verdict == 'likely_unavoidable' and r.reason == 'initial_clearance_below_d_uf'


def test_verification_rejects_a_motion_the_plant_disagrees_with():
    """The optimiser's model has the nominal link 2; the plant's is 0.1 m longer, so the detour
    computed for the nominal arm (EE 0.152 m from the obstacle centre, outside the circle) puts the
    real tip into the obstacle: the plant replay must reject it, and whatever is reported as
    avoidable must be a motion the plant itself keeps clear."""
    delta, rad, ang = 0.08, 0.1, 0.3
    obs = static((1 + delta) * math.cos(ang), (1 + delta) * math.sin(ang), rad)
    long2 = fm.FfsmModel(links=(MODEL.links[0], fm.LinkParams(0.5, 0.6, 3.0, 0.25)))
    q0, qd0 = start_state()
    r = av.check_avoidability(MODEL, q0, qd0, 0.0, 1.2, ref, obs, TAU, D_UF, plant_model=long2,
                              n_guesses=1, **FAST)
    solved = [e for e in r.detail['phase1'] + r.detail['phase2']
              if e.get('model_min_clearance', -1.0) >= D_UF + e['margin'] - 1e-6]
    assert solved and any(not e['ok'] for e in solved)          # the optimiser's word was not enough
    for e in r.detail['phase1'] + r.detail['phase2']:
        assert e['ok'] == (e['verified_clearance'] >= D_UF)
    if r.verdict == 'avoidable':
        assert r.motion.min_clearance >= D_UF
    # and directly: the nominal detour replayed on the long-link plant collides
    good = av.check_avoidability(MODEL, q0, qd0, 0.0, 1.2, ref, obs, TAU, D_UF, n_guesses=1, **FAST)
    bad = av.verify_motion(long2, q0, qd0, 0.0, good.motion.tau, 0.04, obs, ref, D_UF)
    assert good.motion.ok and not bad.ok and bad.min_clearance < D_UF


# ------------------------------------------------------------------ bad input

@pytest.mark.parametrize('kw, match', [
    (dict(tau_max=np.array([10.0, -1.0])), 'tau_max'),
    (dict(duration=0.01), 'duration'),
    (dict(d_uf=-0.1), 'd_uf'),
    (dict(dt=0.0), 'dt'),
    (dict(n_guesses=0), 'n_guesses'),
    (dict(q0=np.zeros(3)), 'q0'),
    (dict(obstacles=lambda t: np.zeros((1, 4))), 'obstacles'),
    (dict(obstacles=lambda t: np.full((1, 5), np.nan)), 'obstacles'),
    (dict(obstacles=lambda t: np.zeros((1 if t < 0.2 else 2, 5)) + [5, 5, 0, 0, 0.1]), 'constant'),
    (dict(reference=lambda t: np.array([np.nan, 0.0])), 'reference'),
    (dict(recorded_tau=np.zeros((3, 3))), 'recorded_tau'),
])
def test_bad_input_is_rejected_with_its_name(kw, match):
    q0, qd0 = start_state()
    args = dict(model=MODEL, q0=q0, qd0=qd0, t0=0.0, duration=0.4, reference=ref,
                obstacles=static(3.0, 3.0, 0.1), tau_max=TAU, d_uf=D_UF, dt=0.04, expand=False)
    args.update(kw)
    with pytest.raises(ConfigError, match=match):
        av.check_avoidability(**args)
