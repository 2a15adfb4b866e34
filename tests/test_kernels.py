"""The compiled kernels (ffsm_nmpc_node.kernels) against the numpy reference they replace.

The numpy path (``BarycentricModel.evaluate``, ``dampers.clearances``) is the reference (itself
tested against ``ffsm_model`` and finite differences in test_barycentric.py / test_dampers.py); the
compiled one must give the same outputs to 1e-12 on random states, obstacles inside and outside
the bodies, and every batch shape the controller uses; a closed loop with either must command the
same torques.
"""
from __future__ import annotations

import numpy as np
import pytest

from ffsm_model.model import default_model
from ffsm_nmpc_node import kernels
from ffsm_nmpc_node.barycentric import BarycentricModel
from ffsm_nmpc_node.dampers import clearances
from ffsm_nmpc_node.mpc import NmpcController

pytestmark = pytest.mark.skipif(not kernels.AVAILABLE, reason='numba not installed')

TOL = 1e-12
# The torque bound of the closed-loop comparison, from the loop's measured sensitivity: two numpy
# controllers on the same loop, one fed the state perturbed by 1e-15 (relative, rounding level: what
# another CPU's BLAS or the compiled sums can differ by), commanded torques up to 3.5e-7 N m apart
# over these 150 steps (2026-12-18, AMD EPYC; never a different active-row count). On this machine
# the two kernels agree exactly; 1e-5 N m (30x the measured spread, 1e-6 of tau_max) lets another
# CPU round differently and still fails a wrong kernel: a compiled clearance 1e-6 m off (injected)
# moved the torque by 1.6e-5 N m.
TAU_TOL = 1e-5


@pytest.fixture(scope='module')
def bm():
    return BarycentricModel(default_model())


def _close(a, b):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    scale = np.maximum(1.0, np.abs(a))
    return float(np.max(np.abs(a - b) / scale)) if a.size else 0.0


@pytest.mark.parametrize('batch', [(1,), (21,), (6, 3), (2, 3, 4)])
@pytest.mark.parametrize('kw', [dict(dynamics=True, da=True), dict(dynamics=True),
                                dict(dynamics=False, with_a=True), dict(dynamics=False)])
def test_evaluate_matches_the_numpy_model(bm, batch, kw):
    rng = np.random.default_rng(len(batch) * 7 + len(kw))
    th = rng.uniform(-np.pi, np.pi, batch + (bm.n,))
    thd = rng.normal(0.0, 2.0, batch + (bm.n,))
    psi = rng.uniform(-np.pi, np.pi, batch)
    ref = bm.evaluate(th, thd, psi, **kw)
    got = kernels.evaluate(bm, th, thd, psi, **kw)
    assert ref.keys() == got.keys()
    for key in ref:
        assert _close(ref[key], got[key]) <= TOL, key


@pytest.mark.parametrize('batch', [(1,), (20,), (4, 4)])
def test_clearances_match_the_numpy_reference(bm, batch):
    rng = np.random.default_rng(sum(batch))
    th = rng.uniform(-np.pi, np.pi, batch + (bm.n,))
    psi = rng.uniform(-np.pi, np.pi, batch)
    ev = bm.evaluate(th, np.zeros_like(th), np.zeros(batch), dynamics=False, with_a=True)
    m = 6
    obs = np.empty(batch + (m, 3))
    obs[..., :2] = rng.uniform(-1.5, 1.5, batch + (m, 2))
    obs[..., 2] = rng.uniform(0.02, 0.3, batch + (m,))
    # one centre exactly inside the base (its CoM, rotated), one on a joint (zero distance)
    c, s = np.cos(psi), np.sin(psi)
    p0, p2 = ev['points'][..., 0, :], ev['points'][..., 2, :]
    obs[..., 0, 0], obs[..., 0, 1] = c * p0[..., 0] - s * p0[..., 1], s * p0[..., 0] + c * p0[..., 1]
    obs[..., 1, 0], obs[..., 1, 1] = c * p2[..., 0] - s * p2[..., 1], s * p2[..., 0] + c * p2[..., 1]
    ref = clearances(ev, psi, obs)
    got = kernels.clearances(ev, psi, obs)
    assert (ref.d[..., 0, -1] < 0).all(), 'the first obstacle is inside the base'
    for f in ref._fields:
        assert _close(getattr(ref, f), getattr(got, f)) <= TOL, f


def test_clearances_broadcast_obstacles_like_the_controller(bm):
    # _active_damper_rows passes the obstacles of each damper step broadcast over the perturbed states
    rng = np.random.default_rng(3)
    th = rng.uniform(-np.pi, np.pi, (5, bm.n + 1, bm.n))
    ev = bm.evaluate(th, np.zeros_like(th), np.zeros(th.shape[:-1]), dynamics=False, with_a=True)
    psi = rng.uniform(-1, 1, th.shape[:-1])
    ob = np.concatenate([rng.uniform(-1.5, 1.5, (5, 3, 2)), np.full((5, 3, 1), 0.1)], axis=-1)
    obs = np.broadcast_to(ob[:, None], (5, bm.n + 1, 3, 3))
    ref, got = clearances(ev, psi, obs), kernels.clearances(ev, psi, obs)
    for f in ref._fields:
        assert _close(getattr(ref, f), getattr(got, f)) <= TOL, f


def test_kernels_choice_is_checked():
    with pytest.raises(ValueError, match='kernels'):
        NmpcController(default_model(), kernels='fortran')


@pytest.mark.parametrize('moving, braking', [(False, True), (True, True), (True, False)])
def test_closed_loop_with_either_kernel_commands_the_same_torque(moving, braking):
    """The bench's scenario with five obstacles near the arm (damper rows active), static or
    moving, braking-curve gains or the constant gain: both controllers see the same states (one
    plant, the numba controller's torque applied) and must command the same torque to TAU_TOL at
    every step, with the same number of active damper rows."""
    from ffsm_bench import bench
    from ffsm_model import model as fm
    from ffsm_nmpc_node.config import config_from_dict
    from ffsm_sim.plant import Plant
    model = default_model()
    cfg = config_from_dict({'h': 0.01, 'Np': 20, 'Nc': 10, 'max_obstacles': 5, 'damper_braking': braking})
    ref_ctrl = NmpcController(model, cfg, kernels='numpy')
    fast = NmpcController(model, cfg, kernels='numba')
    assert (ref_ctrl.kernels, fast.kernels) == ('numpy', 'numba')
    q0 = fm.configuration_at_rest(model, bench.initial_theta_on_circle(model))
    plant = Plant(model, 0.001, 10, q0=q0, qd0=np.zeros_like(q0))
    obs = bench.obstacles_near_arm(5)
    if moving:
        obs[:, 2:4] = -0.2 * obs[:, 0:2] / np.hypot(obs[:, 0], obs[:, 1])[:, None]   # 0.2 m/s inwards
    active = 0
    for k in range(150):
        t = 0.01 * k
        q, qd = plant.state
        r = bench.reference(t + 0.01 * np.arange(1, 21))
        o = obs.copy()
        o[:, 0:2] += t * obs[:, 2:4]
        a, b = ref_ctrl.step(t, q, qd, r, o), fast.step(t, q, qd, r, o)
        assert np.max(np.abs(a.tau - b.tau)) <= TAU_TOL, k
        assert a.active_dampers == b.active_dampers
        active += b.active_dampers
        plant.step(b.tau)
    assert active > 0, 'the scenario exercises the damper rows'


def test_linearisation_and_stopping_distance_match_the_numpy_path():
    """The compiled output sensitivity (psi along the horizon, d psi / d x, EE, d Y / d dU) and the
    stopping distance against the controller's numpy code at random states, obstacles moving."""
    from ffsm_nmpc_node.config import config_from_dict
    model = default_model()
    cfg = config_from_dict({'h': 0.01, 'Np': 20, 'Nc': 10, 'max_obstacles': 3})
    ref_ctrl, fast = NmpcController(model, cfg, kernels='numpy'), NmpcController(model, cfg, kernels='numba')
    rng = np.random.default_rng(11)
    n = model.n
    for _ in range(5):
        q = np.concatenate([rng.normal(0, 0.1, 2), rng.uniform(-np.pi, np.pi, 1 + n)])
        qd = np.concatenate([rng.normal(0, 0.05, 3), rng.normal(0, 1.0, n)])
        for ctrl in (ref_ctrl, fast):
            ctrl._u_prev = np.full(n, 0.3)
        noms = []
        for ctrl in (ref_ctrl, fast):
            nom = ctrl._nominal_rollout(q, qd)
            ctrl._linearise(nom, q)
            noms.append(nom)
        a, b = noms
        for f in ('psi_all', 'Dpsi', 'offset', 'ee', 'Y_nom', 'Gy'):
            assert _close(getattr(a, f), getattr(b, f)) <= TOL, f
        obs = np.concatenate([rng.uniform(-1.5, 1.5, (3, 2)), rng.normal(0, 0.3, (3, 2)),
                              rng.uniform(0.05, 0.2, (3, 1))], axis=1)
        steps = ref_ctrl.L.damp_steps
        ob = np.concatenate([obs[None, :, 0:2] + (steps * 0.01)[:, None, None] * obs[None, :, 2:4] - a.offset,
                             np.broadcast_to(obs[None, :, 4:5], (len(steps), 3, 1))], axis=-1)
        cl = clearances({k: a.ev[k][steps] for k in ('points', 'dpoints', 'corners', 'a')}, a.psi_all[steps], ob)
        thd = a.X[steps[0], n:]
        s_ref = ref_ctrl._stopping_distance(a.ev, cl, steps[0], obs, thd, with_cap=True)
        s_fast = fast._stopping_distance(a.ev, cl, steps[0], obs, thd, with_cap=True)
        for x, y in zip(s_ref, s_fast):
            assert _close(x, y) <= TOL


def test_compiled_assemble_gives_the_same_qp():
    """``qp.assemble(..., compiled=True)`` copies the same blocks into the same places: every array of
    the QP equal (exactly) to the numpy assembly, on a step with active damper rows."""
    from ffsm_nmpc_node.config import config_from_dict
    from ffsm_bench import bench
    from ffsm_model import model as fm
    model = default_model()
    ctrl = NmpcController(model, config_from_dict({'h': 0.01, 'Np': 20, 'Nc': 10, 'max_obstacles': 5}),
                          kernels='numpy')
    q0 = fm.configuration_at_rest(model, bench.initial_theta_on_circle(model))
    obs = bench.obstacles_near_arm(5)
    obs[:, 0:2] *= 0.85                       # closer to the arm: damper rows active at once
    nom = ctrl._nominal_rollout(q0, np.zeros_like(q0))
    ctrl._linearise(nom, q0)
    P_du, q_du = ctrl._cost(nom, bench.reference(0.01 * np.arange(1, 21)))
    damp = ctrl._dampers(nom, obs)
    assert damp.rows.size > 0
    ref = ctrl._constraints(nom, P_du, q_du, damp)
    ctrl.kernels = 'numba'
    got = ctrl._constraints(nom, P_du, q_du, damp)
    for f in ('P', 'q', 'A', 'l', 'u', 'cols', 'rows', 'slack_cols'):
        assert np.array_equal(getattr(ref, f), getattr(got, f)), f


@pytest.mark.parametrize('cfg', [
    {'max_obstacles': 5},
    {'max_obstacles': 3},                                              # the nearest 3 of 5: the ordering
    {'max_obstacles': 5, 'damper_braking': False},
    {'max_obstacles': 5, 'stopping_activation': False},
    {'max_obstacles': 5, 'stopping_activation': False, 'damper_braking': False},
    {'max_obstacles': 5, 'relinearize': False},
    {'max_obstacles': 1},
])
def test_compiled_dampers_match_the_numpy_path(cfg):
    """``NmpcController._dampers`` by the two compiled calls (``kernels.damper_prepare`` /
    ``damper_select``) against the numpy path: the same rows and pairs, G, lb, weights, the smallest
    clearance and the linearised clearance of a step to 1e-12, at random states near the bench's
    obstacles (moving, some on the arm), one obstacle or several."""
    from ffsm_bench import bench
    from ffsm_nmpc_node.config import config_from_dict
    model = default_model()
    conf = config_from_dict({'h': 0.01, 'Np': 20, 'Nc': 10, **cfg})
    ref_ctrl, fast = NmpcController(model, conf, kernels='numpy'), NmpcController(model, conf, kernels='numba')
    rng = np.random.default_rng(5)
    n = model.n
    rows_seen = 0
    for trial in range(8):
        q = np.concatenate([rng.normal(0, 0.1, 2), rng.uniform(-np.pi, np.pi, 1 + n)])
        qd = np.concatenate([rng.normal(0, 0.05, 3), rng.normal(0, 1.5, n)])
        m = 1 if trial == 0 else 5
        obs = bench.obstacles_near_arm(m)
        obs[:, 0:2] = obs[:, 0:2] * rng.uniform(0.3, 1.0, (m, 1)) + q[0:2]
        obs[:, 2:4] = rng.normal(0, 0.3, (m, 2))
        obs[:, 4] = rng.uniform(0.05, 0.3, m)
        damps = []
        for ctrl in (ref_ctrl, fast):
            ctrl._u_prev = np.full(n, 0.3)
            nom = ctrl._nominal_rollout(q, qd)
            ctrl._linearise(nom, q)
            damps.append((ctrl._dampers(nom, obs), nom))
        (a, nom), (b, _) = damps
        assert np.array_equal(a.rows, b.rows) and np.array_equal(a.pairs, b.pairs)
        for f in ('G', 'lb', 'weight'):
            assert _close(getattr(a, f), getattr(b, f)) <= TOL, f
        assert _close(a.min_clearance, b.min_clearance) <= TOL
        assert (a.dlin is None) == (b.dlin is None)
        if a.dlin is not None:
            dU = nom.dU_nom + rng.normal(0, 0.5, nom.dU_nom.size)
            assert _close(a.dlin(dU), b.dlin(dU)) <= TOL
        rows_seen += a.rows.size
    assert rows_seen > 0, 'the states exercise the damper rows'


def test_no_kernel_compiles_during_control_steps():
    """``kernels.warm_up`` (the controller's constructor) compiles every kernel with the argument types
    of a real step: a closed loop with one and five moving obstacles (damper rows active, the
    ordering) adds no signature to any compiled kernel."""
    from ffsm_bench import bench
    from ffsm_model import model as fm
    from ffsm_nmpc_node.config import config_from_dict
    from ffsm_sim.plant import Plant
    model = default_model()
    ctrls = {m: NmpcController(model, config_from_dict({'h': 0.01, 'Np': 20, 'Nc': 10, 'max_obstacles': m}),
                               kernels='numba') for m in (1, 5)}
    disp = {k: v for k, v in vars(kernels).items() if hasattr(v, 'signatures') and hasattr(v, 'py_func')}
    assert 'damper_select' not in disp and '_damper_select_kernel' in disp
    before = {k: len(v.signatures) for k, v in disp.items()}
    active = 0
    for m, ctrl in ctrls.items():
        q0 = fm.configuration_at_rest(model, bench.initial_theta_on_circle(model))
        plant = Plant(model, 0.001, 10, q0=q0, qd0=np.zeros_like(q0))
        obs = bench.obstacles_near_arm(m)
        obs[:, 0:2] *= 0.9
        obs[:, 2:4] = -0.2 * obs[:, 0:2] / np.hypot(obs[:, 0], obs[:, 1])[:, None]
        for k in range(60):
            t = 0.01 * k
            q, qd = plant.state
            o = obs.copy()
            o[:, 0:2] += t * obs[:, 2:4]
            res = ctrl.step(t, q, qd, bench.reference(t + 0.01 * np.arange(1, 21)), o)
            active += res.active_dampers
            plant.step(res.tau)
    assert active > 0
    assert {k: len(v.signatures) for k, v in disp.items()} == before


def test_compiled_assemble_checks_finiteness_like_is_finite_qp():
    """The compiled assembly's ``finite`` (read by ``qp.is_finite_qp``) against the numpy check of the
    assembled arrays, with a NaN or an infinity put into each block in turn (an infinite bound is
    allowed, a NaN one is not)."""
    from ffsm_nmpc_node import qp as Q
    from ffsm_nmpc_node.config import config_from_dict
    model = default_model()
    ctrl = NmpcController(model, config_from_dict({'h': 0.01, 'Np': 20, 'Nc': 10, 'max_obstacles': 2}),
                          kernels='numpy')
    L = ctrl.L
    rng = np.random.default_rng(3)
    nt, nb, nr, nu = len(L.tau_steps) * L.n, 3, 4, L.n_u
    blocks = dict(P_u=rng.normal(size=(nu, nu)), q_u=rng.normal(size=nu), A_tau=rng.normal(size=(nt, nu)),
                  l_tau=-np.ones(nt), u_tau=np.ones(nt), A_bnd=rng.normal(size=(nb, nu)), l_bnd=-np.ones(nb),
                  u_bnd=np.ones(nb), G=rng.normal(size=(nr, nu)), lb=rng.normal(size=nr), row_weight=np.full(nr, 10.0))
    rows = L.rows_damp.start + np.array([0, 3, 7, 9])
    cases = [(None, None, 0.0)] + [(k, i, v) for k in blocks for i in (0, -1) for v in (np.nan, np.inf)]
    cases += [('held_weight', None, np.inf), ('slack_quadratic', None, np.nan)]
    seen = set()
    for key, i, v in cases:
        b = {k: a.copy() for k, a in blocks.items()}
        hw, sq = 1.0, 1e-3
        if key == 'held_weight':
            hw = v
        elif key == 'slack_quadratic':
            sq = v
        elif key is not None:
            b[key].reshape(-1)[i] = v
        args = (L, b['P_u'], b['q_u'], b['A_tau'], b['l_tau'], b['u_tau'], hw, b['A_bnd'], b['l_bnd'], b['u_bnd'], rows,
                b['G'], b['lb'], b['row_weight'], sq)
        ref, got = Q.assemble(*args), Q.assemble(*args, compiled=True)
        assert ref.finite is None and got.finite is not None
        assert got.finite == Q.is_finite_qp(ref), (key, i, v)
        seen.add(got.finite)
    assert seen == {True, False}


@pytest.mark.parametrize('slope', [0.5, 2.0, np.inf])
def test_reference_hits_is_false_only_where_shaping_moves_nothing(slope):
    """``kernels.reference_hits`` (the controller skips ``shape_reference`` when False) against
    ``shape_reference`` itself: random references and moving obstacles, some points inside the
    regions and some just outside (within 1e-6 of the region's edge): False never where a point is moved,
    True on most of the cases where one is."""
    from ffsm_nmpc_node.mpc import shape_reference
    rng = np.random.default_rng(17)
    h, clearance = 0.01, 0.07
    reach = np.sqrt(1.0 + (1.0 / slope) ** 2)
    moved_cases = hit_cases = 0
    for trial in range(300):
        R = np.cumsum(rng.normal(0, 0.01, (20, 2)), axis=0) + rng.uniform(-1, 1, 2)
        m = int(rng.integers(1, 4))
        obs = np.concatenate([rng.uniform(-1, 1, (m, 2)), rng.normal(0, 0.3, (m, 2)), rng.uniform(0.05, 0.2, (m, 1))],
                             axis=1)
        if trial % 3 == 0:       # put a reference point on the edge of the first region (+- rounding)
            j = int(rng.integers(0, 20))
            c = obs[0, 0:2] + h * (j + 1) * obs[0, 2:4]
            u = rng.normal(size=2)
            R[j] = c + u / np.linalg.norm(u) * (obs[0, 4] + clearance) * reach * (1 + rng.normal(0, 1e-6))
        hits = kernels.reference_hits(R, obs, h, clearance, slope)
        _, moved = shape_reference(R, obs, R[0] + 0.3, np.zeros(2), h, clearance, slope)
        moved_cases += bool(moved.any())
        hit_cases += hits
        assert hits or not moved.any(), trial
    assert moved_cases > 20 and hit_cases >= moved_cases


def test_compiled_seed_rows_match_the_numpy_seed():
    """``QpLayout.seed_damper_rows(..., compiled=True)`` (``kernels.seed_rows``) against its numpy code on
    random sets of active damper rows (sorted, unique: the layout order), single rows, whole pairs."""
    from ffsm_nmpc_node.config import config_from_dict
    L = NmpcController(default_model(), config_from_dict({'h': 0.01, 'Np': 20, 'Nc': 10, 'max_obstacles': 4}),
                       kernels='numpy').L
    rng = np.random.default_rng(23)
    all_rows = np.arange(L.rows_damp.start, L.rows_damp.stop)
    for trial in range(200):
        p = [0.05, 0.3, 0.9, 1.0][trial % 4]
        rows = all_rows[rng.random(all_rows.size) < p]
        assert np.array_equal(L.seed_damper_rows(rows), L.seed_damper_rows(rows, compiled=True)), trial
    one = all_rows[[7]]
    assert np.array_equal(L.seed_damper_rows(one), L.seed_damper_rows(one, compiled=True))
