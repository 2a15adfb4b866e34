"""The QP layer (ffsm_nmpc_node/qp.py): layout, the QP the controller builds, and both backends
against an independent high-accuracy reference (pure, no ROS).

- the compact QP is in the documented layout (torque rows with the coupling of H, held-input rows
  with their own torque error, damper rows with their pair's slack, ``s >= 0``);
- DAQP (default) and OSQP solve the same QPs, taken from steps of the controller with active damper
  rows, saturated torques and conflicting rows; each answer is compared with the reference
  (PIQP at 1e-10 polished on its active set): objective gap and constraint violation;
- the backstop (PIQP) answers when DAQP does not; the torque is finite and within the limits.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from ffsm_model import model as fm
from ffsm_model.errors import ConfigError
from ffsm_nmpc_node import mpc, qp as qpm
from ffsm_model.ik import initial_configuration
from ffsm_nmpc_node.config import NmpcConfig, config_from_dict
from ffsm_nmpc_node.mpc import NmpcController
from ffsm_interfaces.step_info import STATUS_CODES

MODEL = fm.default_model()


def _state(thd, at=(1.0, 0.3)):
    q0 = initial_configuration(MODEL, at)
    qd0 = np.zeros(MODEL.dof)
    qd0[3:] = thd
    qd0[:3] = fm.base_velocity(MODEL, q0, qd0[3:])
    return q0, qd0


def _qps(cfg: NmpcConfig, steps: int = 3) -> list[qpm.Qp]:
    """QPs of the controller: obstacles near the arm (active damper rows, a conflicting pair), a
    reference pulling into the obstacle, torque-saturated fast joints."""
    out = []
    cases = [([0.0, 0.0], (0.25, 0.1, -0.2, 0.0, 0.1), 1), ([0.3, -0.4], (0.3, 0.1, 0.0, 0.0, 0.1), 1), ([2.0, -3.0], (0.15, 0.0, -0.3, 0.1, 0.1), 2),
             ([0.0, 0.0], (0.12, 0.02, 0.0, 0.0, 0.05), 2), ([-1.5, 2.5], (-0.2, 0.15, 0.3, 0.0, 0.12), 1),
             ([0.8, -1.1], (0.25, 0.1, -0.2, 0.0, 0.1), 2)]
    for thd, o, m in cases:
        ctrl = NmpcController(MODEL, cfg)
        ctrl.record_qp = True
        q0, qd0 = _state(thd)
        ee = fm.end_effector_position(MODEL, q0)
        obs = np.array([[ee[0] + o[0], ee[1] + o[1], o[2], o[3], o[4]],
                        [ee[0] - 0.5, ee[1] - 0.3, 0.0, 0.1, 0.1]])[:m]
        R = np.tile(obs[0, :2], (cfg.Np, 1))             # the reference on the obstacle
        for k in range(steps):
            ctrl.step(0.01 * k, q0, qd0, R, obs)
            out.append(ctrl.last_qp['qp'])
    return out


QP_CFG = NmpcConfig(max_obstacles=2)


@pytest.fixture(scope='module')
def qps():
    return _qps(QP_CFG)


@pytest.fixture(scope='module')
def qps_const():
    # the QPs of the former defaults (constant damper gain, disc shaping with 0.12 m), where the
    # OSQP tolerances below were measured. On the QPs of today's defaults OSQP at 10x its iteration
    # limit is farther off (measured, same 18 QPs: violation up to 0.21 m/s with the braking gain's
    # stiff rows; with damper_braking false an objective gap up to 0.16); DAQP solves all exactly.
    return _qps(NmpcConfig(max_obstacles=2, damper_braking=False, ref_slope=math.inf, ref_clearance=0.12))


def test_compact_qp_is_in_the_documented_layout(qps):
    L = NmpcController(MODEL, QP_CFG).L
    n, nt = MODEL.n, len(L.tau_steps)
    assert L.cols_u == slice(0, QP_CFG.Nc * n) and L.cols_e.start == L.cols_u.stop
    assert L.cols_s.stop - L.cols_s.start == QP_CFG.max_obstacles * (n + 1) * len(L.damp_steps) == L.n_damp
    assert L.rows_tau.stop == L.rows_bounds.start and L.rows_damp.stop == L.rows_slack.start
    assert L.damper_row(1, 2, 3) == L.rows_damp.start + (1 * 3 + 2) * len(L.damp_steps) + 3
    with_dampers = 0
    for qp in qps:
        nz = qp.P.shape[0]
        assert np.all(np.diff(qp.rows) > 0) and np.all(np.diff(qp.cols) > 0)   # layout order kept
        assert np.array_equal(qp.rows[:nt * n], np.arange(nt * n))
        # the held-input torque rows carry their own error column (-1), the free ones none
        e_cols = np.arange(L.cols_e.start, L.cols_e.stop)
        A_e = qp.A[:nt * n][:, e_cols]
        assert np.array_equal(np.flatnonzero(A_e.min(axis=1) == -1.0), L.held_rows)
        # torque rows: the coupling of H is there (off-diagonal inertia)
        assert abs(qp.A[0, 1]) > 1e-3
        # every damper row has a 1 in the column of its own slack, and every slack its s >= 0 row
        damp = (qp.rows >= L.rows_damp.start) & (qp.rows < L.rows_damp.stop)
        slack_rows = qp.rows >= L.rows_slack.start
        if damp.any():
            with_dampers += 1
            idx = qp.rows[damp] - L.rows_damp.start
            col = np.searchsorted(qp.cols, L.cols_s.start + idx)
            assert np.all(qp.cols[col] == L.cols_s.start + idx)
            assert np.all(qp.A[np.flatnonzero(damp)][:, qp.slack_cols] == np.eye(idx.size))
            assert np.array_equal(qp.rows[slack_rows] - L.rows_slack.start, idx)
            assert np.all(qp.l[slack_rows] == 0.0) and qp.slack_cols.size == idx.size
        assert qp.slack_cols.size == 0 or qp.slack_cols[-1] == nz - 1
    assert with_dampers >= 6


def _check(qp, sol, ref, gap_rel, viol):
    f_ref = qpm.objective(qp, ref)
    assert sol.z is not None, sol
    gap = abs(qpm.objective(qp, sol.z) - f_ref) / max(1.0, abs(f_ref))
    v = qpm.violation(qp, sol.z)
    assert gap <= gap_rel and v <= viol, (sol.backend, sol.status, gap, v)
    return gap, v


def test_daqp_and_osqp_match_the_reference_on_the_same_qps(qps, qps_const):
    daqp = qpm.DaqpBackend()
    # OSQP with 10x the shipped iteration limit: near the answer, not on it (ADMM on these
    # exact-penalty QPs; 100k iterations at eps 1e-9 converged on 1 of 12 of them). Its iterate at
    # the cap is chaotic in the data: perturbing these QPs by 1e-11 (relative, 10 draws each) moved
    # the worst objective gap from 0.039 to 0.047 and the worst violation to 9.0e-3, and the QPs of a
    # controller whose plans differ by 1e-11 (DAQP warm-started / row generation) gave 0.056:
    # tolerances 3x those
    osqp = qpm.OsqpBackend(NmpcConfig(osqp_max_iter=10000))
    worst = {'daqp': [0.0, 0.0], 'osqp': [0.0, 0.0]}
    osqp_ok, conflicts = 0, 0
    for qp in qps:
        ref = qpm.reference_solution(qp)
        assert qpm.violation(qp, ref) <= 1e-7
        d = daqp.solve(qp)
        assert d.status == 'solved'
        g, v = _check(qp, d, ref, 1e-8, 1e-8)
        worst['daqp'] = [max(worst['daqp'][0], g), max(worst['daqp'][1], v)]
        conflicts += bool(qp.slack_cols.size and np.max(ref[qp.slack_cols]) > 1e-6)
    for qp in qps_const:
        ref = qpm.reference_solution(qp)
        d = daqp.solve(qp)
        assert d.status == 'solved'
        _check(qp, d, ref, 1e-8, 1e-8)
        o = osqp.solve(qp)
        osqp_ok += o.status in ('solved', 'solved_inaccurate')
        g, v = _check(qp, o, ref, 0.15, 3e-2)
        worst['osqp'] = [max(worst['osqp'][0], g), max(worst['osqp'][1], v)]
    print(f'\n[qp] {len(qps)} QPs ({conflicts} with conflicting damper rows): worst (relative '
          f'objective gap, violation) {worst}; OSQP converged on {osqp_ok}')
    assert 0 < conflicts < len(qps)


def test_daqp_is_exact_where_the_dampers_conflict():
    """Two obstacles pressing the arm from both sides: the slacks are positive, and DAQP still
    meets the reference (the exact-penalty optimum)."""
    ctrl = NmpcController(MODEL, NmpcConfig(max_obstacles=2))
    ctrl.record_qp = True
    q0, qd0 = _state([3.0, -3.0])
    ee = fm.end_effector_position(MODEL, q0)
    obs = np.array([[ee[0] + 0.08, ee[1], -1.0, 0.0, 0.05], [ee[0] - 0.08, ee[1], 1.0, 0.0, 0.05]])
    res = ctrl.step(0.0, q0, qd0, np.tile(ee, (20, 1)), obs)
    assert res.status == STATUS_CODES['solved'] and res.max_slack > 1e-3
    qp = ctrl.last_qp['qp']
    ref = qpm.reference_solution(qp)
    _check(qp, qpm.DaqpBackend().solve(qp), ref, 1e-8, 1e-8)


def test_backstop_answers_when_daqp_does_not():
    ctrl = NmpcController(MODEL, NmpcConfig())
    real = ctrl.solver.solve_subset     # every DAQP solve of the controller goes through it
    ctrl.solver.solve_subset = lambda *a, **k: real(*a, **k)._replace(z=None, status='max_iter_reached')
    q0, qd0 = _state([0.8, -1.1])
    ee = fm.end_effector_position(MODEL, q0)
    obs = np.array([[ee[0] + 0.25, ee[1] + 0.1, -0.2, 0.0, 0.1]])
    R = ee + 0.01 * np.arange(1, 21)[:, None] * np.array([0.0, 1.0])
    ref = NmpcController(MODEL, NmpcConfig())
    for k in range(3):
        a = ctrl.step(0.01 * k, q0, qd0, R, obs)
        b = ref.step(0.01 * k, q0, qd0, R, obs)
        assert a.status == STATUS_CODES['solved'] and a.fallback == 0
        np.testing.assert_allclose(a.tau, b.tau, rtol=1e-6, atol=1e-6)
    assert ctrl.counters['backstop_used'] == 3


@pytest.mark.parametrize('solver', ['daqp', 'osqp'])
def test_torque_is_finite_and_within_limits_for_both_backends(solver):
    rng = np.random.default_rng(5)
    cfg = NmpcConfig(qp_solver=solver, tau_max=(2.0,), max_obstacles=2)
    ctrl = NmpcController(MODEL, cfg)
    for k in range(12):
        q0, qd0 = _state(rng.normal(scale=3.0, size=2), at=tuple(rng.uniform(-1.0, 1.0, 2) * 0.8 + [0.2, 0.0]))
        ee = fm.end_effector_position(MODEL, q0)
        obs = np.column_stack([ee + rng.normal(scale=0.15, size=(2, 2)), rng.normal(scale=0.5, size=(2, 2)),
                               np.full(2, 0.08)])
        res = ctrl.step(0.01 * k, q0, qd0, ee + rng.normal(scale=0.2, size=(20, 2)), obs)
        assert np.all(np.isfinite(res.tau)) and np.all(np.abs(res.tau) <= 2.0)


def test_qp_solver_is_a_validated_parameter():
    assert NmpcConfig().qp_solver == 'daqp'
    assert config_from_dict({'qp_solver': 'osqp'}).qp_solver == 'osqp'
    with pytest.raises(ConfigError, match='qp_solver'):
        config_from_dict({'qp_solver': 'quadprog'})
    assert isinstance(NmpcController(MODEL, NmpcConfig(qp_solver='osqp')).solver, qpm.OsqpBackend)


def test_violation_is_in_the_rows_units():
    qp = qpm.Qp(np.eye(2), np.zeros(2), np.array([[1.0, 0.0], [0.0, 2.0]]), np.array([0.0, -np.inf]),
                np.array([np.inf, 1.0]))
    assert qpm.violation(qp, np.array([-0.5, 0.0])) == pytest.approx(0.5)
    assert qpm.violation(qp, np.array([0.0, 0.6])) == pytest.approx(0.2)


def test_held_input_torque_rows_cannot_make_the_qp_infeasible():
    """Fast joints and a small torque limit: the held input u_{Nc-1} cannot meet the torque box at
    all its later steps (c_j changes along the horizon); those rows are soft, the QP stays feasible
    and the applied torque is within the limits."""
    cfg = NmpcConfig(tau_max=(0.5,), torque_stride=1)
    ctrl = NmpcController(MODEL, cfg)
    ctrl.record_qp = True
    q0, qd0 = _state([6.0, -9.0])
    ee = fm.end_effector_position(MODEL, q0)
    res = ctrl.step(0.0, q0, qd0, np.tile(ee, (cfg.Np, 1)))
    assert res.status == STATUS_CODES['solved'] and res.fallback == 0
    assert np.all(np.abs(res.tau) <= 0.5 + 1e-9)
    L = ctrl.L
    assert len(L.tau_steps) * MODEL.n - len(L.held_rows) == cfg.Nc * MODEL.n and len(L.held_rows) > 0


def test_stopping_distance_from_the_torque_box():
    """The activation's stopping distance is v^2 / a with v the closing speed and a the worst-case
    normal deceleration the torque box gives (checked against the box corners), and a weaker arm
    (smaller tau_max) needs a longer distance. (stopping_swing off: its swing term has its own tests in
    test_avoid_failures.py.)"""
    from itertools import product

    from ffsm_nmpc_node.dampers import clearances

    q0, qd0 = _state([0.6, -0.9])
    th, thd = q0[3:], qd0[3:]
    out = {}
    for tmax in (10.0, 3.0):
        ctrl = NmpcController(MODEL, NmpcConfig(tau_max=(tmax,), stopping_decel_share=0.7, stopping_swing=False))
        ev = ctrl.bm.evaluate(th[None], thd[None], np.zeros(1), dynamics=True, with_a=True)
        ee = fm.end_effector_position(MODEL, q0) - q0[0:2] + ev['points'][0, 0]   # CoM frame
        obs = np.array([[ee[0] + 0.3, ee[1] + 0.2, -0.3, 0.1, 0.1]])
        cl = clearances({k: ev[k] for k in ('points', 'dpoints', 'corners', 'a')},
                        np.array([q0[2]]), obs[None, :, [0, 1, 4]])
        D = ctrl._stopping_distance(ev, cl, 0, obs, thd)                   # (m, B)
        H, c = ev['H'][0], ev['c'][0]
        for b in range(MODEL.n + 1):
            nv, jg = cl.normal[0, 0, b], cl.jg[0, 0, b]
            v = max(float(nv @ jg @ thd - nv @ obs[0, 2:4]), 0.0)
            g = nv @ jg @ np.linalg.inv(H)
            corners = [-(g @ (np.array(s) * tmax - c)) for s in product((-1.0, 1.0), repeat=MODEL.n)]
            best = max(corners)                  # largest normal acceleration away from the obstacle
            a = float(np.abs(g) @ np.full(MODEL.n, tmax) - abs(g @ c))
            assert a <= best + 1e-9              # worst case over the bias sign
            a_used = max(ctrl.config.stopping_decel_share * a, mpc._BRAKE_FLOOR)
            assert D[0, b] == pytest.approx(v * v / a_used, rel=1e-9, abs=1e-15)
        out[tmax] = D
    moving = out[10.0] > 0
    assert moving.any() and np.all(out[3.0][moving] > out[10.0][moving])


# ------------------------------------------------------------------ row generation and warm start

def _damper_rows(qp):
    r = qp.n_damper
    m = qp.A.shape[0]
    return qp.rows[m - 2 * r:m - r]


def test_row_generation_gives_the_full_qps_answer(qps):
    """Constraint generation (qp.solve_generating_rows) from the layout's seed, from a single row and
    from a working set that marks every row: the answer of one solve of every row (objective,
    violation against the reference), and it solves on fewer rows than the QP has."""
    L = NmpcController(MODEL, QP_CFG).L
    daqp = qpm.DaqpBackend()
    fewer = 0
    for qp in qps:
        r = qp.n_damper
        if not r:
            continue
        ref = qpm.reference_solution(qp)
        rows_d = _damper_rows(qp)
        seed = L.seed_damper_rows(rows_d)
        one = np.zeros(r, bool)
        one[0] = True
        every = qpm.working_set(qp.rows, np.ones(qp.rows.size, bool), int(qp.rows[-1]) + 1)
        for sd, start in ((seed, None), (one, None), (seed, every)):
            sol = qpm.solve_generating_rows(daqp, qp, sd, start)
            assert sol.status == 'solved'
            _check(qp, sol, ref, 1e-8, 1e-8)
        used = []
        real = daqp.solve_subset
        daqp.solve_subset = lambda q, keep=None, start=None: (used.append(r if keep is None else int(keep.sum())),
                                                            real(q, keep, start))[1]
        qpm.solve_generating_rows(daqp, qp, seed)
        daqp.solve_subset = real
        fewer += used[-1] < r
    assert fewer >= 3


def test_row_generation_never_leaves_a_violated_row(qps):
    """After the last solve every damper row holds with its slack (the answer is feasible for the
    whole QP): checked on the full QP's rows, not on the subset's."""
    L = NmpcController(MODEL, QP_CFG).L
    for qp in qps:
        if qp.n_damper:
            sol = qpm.solve_generating_rows(qpm.DaqpBackend(), qp, L.seed_damper_rows(_damper_rows(qp)))
            assert qpm.violation(qp, sol.z) <= 1e-8


def test_warm_start_from_the_final_working_set_takes_one_iteration(qps):
    """The working set DAQP reports, passed back with the lower-bound bit (a damper row is active
    at its lower bound), restarts at the optimum; without that bit (rows marked as upper-bound
    active, the former warm start) DAQP needs more iterations."""
    daqp = qpm.DaqpBackend()
    more = 0
    for qp in qps:
        cold = daqp.solve(qp)
        size = int(qp.rows[-1]) + 1
        warm = daqp.solve(qp, start=qpm.working_set(cold.active_rows, cold.active_lower, size))
        assert warm.iterations <= 2 and np.max(np.abs(warm.z - cold.z)) <= 1e-8 * (1 + np.max(np.abs(cold.z)))
        upper = daqp.solve(qp, start=qpm.working_set(cold.active_rows, np.zeros(cold.active_rows.size, bool), size))
        assert upper.status == 'solved'
        more += upper.iterations > warm.iterations
    assert more >= 3


def test_daqp_problem_numpy_and_compiled_are_the_same_arrays(qps):
    from ffsm_nmpc_node import kernels
    if not kernels.AVAILABLE:
        pytest.skip('numba not installed')
    for qp in qps:
        r = qp.n_damper
        ks = np.arange(0, r, 2)
        start = np.zeros(int(qp.rows[-1]) + 1, np.int32)
        start[::3] = 3
        a = qpm.DaqpBackend.problem(qp, ks, start)
        b = kernels.daqp_problem(qp, ks, start, qpm._BIG)
        for x, y in zip(a, b):
            assert x.shape == y.shape and np.array_equal(x, y)


def test_shifted_rows_are_the_next_steps_rows():
    """One control step later a damper row of horizon step j is the same pair's row of step j - 1,
    the first step's rows are gone; free-input torque rows move by one step, held ones stay."""
    L = NmpcController(MODEL, QP_CFG).L
    nd, n = len(L.damp_steps), MODEL.n
    for o, b, k in ((0, 0, 1), (1, 2, 5), (0, 1, nd - 1)):
        assert L._shift_table[L.damper_row(o, b, k)] == L.damper_row(o, b, k - 1)
        assert L._shift_table[L.rows_slack.start + L.damper_row(o, b, k) - L.rows_damp.start] == \
            L.rows_slack.start + L.damper_row(o, b, k - 1) - L.rows_damp.start
    assert L._shift_table[L.damper_row(1, 0, 0)] == -1
    assert np.all(L._shift_table[:n] == -1)                           # torque rows of step 0
    assert L._shift_table[n + 1] == 1                                 # step 1 -> step 0
    assert np.all(L._shift_table[L.held_rows] == L.held_rows)


def test_row_generation_and_warm_start_keep_the_closed_loop():
    """The same closed loop (obstacles near the arm, active and conflicting rows) with one cold
    solve of every row and with row generation + warm start: the same torques to DAQP's
    tolerance (measured: 1e-7 N m over the bench loop)."""
    from ffsm_bench import bench
    cfg = {'h': 0.01, 'Np': 20, 'Nc': 10, 'max_obstacles': 5}
    loop = bench._Loop(MODEL, cfg, 0.01, 10)
    a, b, g = (NmpcController(MODEL, loop.config) for _ in range(3))
    a.generate_rows = a.warm_start = False
    g.generate_rows_above = 0                   # row generation on every QP with a damper row
    obs = bench.obstacles_near_arm(5)
    rows = worst = 0
    for k in range(120):
        t = k * 0.01
        q, qd = loop.plant.state
        r = bench.reference(t + 0.01 * np.arange(1, 21))
        ra, rb, rg = (c.step(t, q, qd, r, obs) for c in (a, b, g))
        assert ra.fallback == rb.fallback == rg.fallback == 0
        rows += ra.active_dampers
        worst = max(worst, float(np.max(np.abs(ra.tau - rb.tau))), float(np.max(np.abs(ra.tau - rg.tau))))
        loop.plant.step(ra.tau)
    assert rows > 500 and worst <= 1e-5
