"""Faults injected into the pure controller core, closed loop against the RK4 plant (no ROS).

- solver failures during an obstacle encounter: the QP solver's result (and its backstop's) replaced by "primal infeasible" (no
  solution) on every other step, and by a whole 5-step outage, around the closest approach. The
  fallback is used for each (shifted plan, then zero acceleration / brake), counted
  (``qp_failed``, ``fallback_*``) and recorded (``status``/``fallback`` of the step), every torque is
  finite and within the limits, and the clearance (checked at every RK4 substep) never falls below d_uf;
- an infeasible constraint set: an obstacle placed overlapping the arm. The step never fails
  (slacked dampers, fallbacks), torques stay within the limits and the arm moves away (clearance grows).

Figures are printed with ``-s``. The obstacle is the paper's disc (tests/test_closed_loop.py), timed to
meet the end effector on the first lap (t = 3 s) to keep the runs short.
"""
from __future__ import annotations

import math
import numpy as np

from ffsm_model import model as fm
from ffsm_eval.closed_loop import circle, run_closed_loop
from ffsm_model.clearance import true_clearance
from ffsm_model.ik import initial_configuration
from ffsm_nmpc_node.config import NmpcConfig
from ffsm_nmpc_node.mpc import NmpcController
from ffsm_interfaces.step_info import FALLBACK_CODES
from ffsm_interfaces.step_info import STATUS_CODES

MODEL = fm.default_model()
OBS_PHI, OBS_RC, OBS_RHO, OBS_R, OBS_V = 3.0, 1.4, 0.4, 0.1, 0.4
T_MEET = OBS_PHI


def obstacle(t: float) -> np.ndarray:
    c = OBS_RC * np.array([math.cos(OBS_PHI), math.sin(OBS_PHI)])
    w = OBS_V / OBS_RHO
    th = OBS_PHI + math.pi - w * (t - T_MEET)
    p = c + OBS_RHO * np.array([math.cos(th), math.sin(th)])
    v = OBS_V * np.array([math.sin(th), -math.cos(th)])
    return np.array([[p[0], p[1], v[0], v[1], OBS_R]])


def inject_failures(ctrl: NmpcController, fail_steps: set[int]) -> list[int]:
    """Replace the solver's answer (and its backstop's) by 'primal infeasible' (no solution) on the
    given step numbers."""
    hit: list[int] = []

    def failing(backend):
        real = backend.solve

        def solve(*args, **kwargs):
            res = real(*args, **kwargs)
            k = ctrl.counters['steps'] - 1
            if k in fail_steps:
                if not hit or hit[-1] != k:
                    hit.append(k)
                return res._replace(z=None, status='primal_infeasible', raw_status=-1)
            return res
        backend.solve = solve
    failing(ctrl.solver)
    if ctrl.backstop is not None:
        failing(ctrl.backstop)
    return hit


def test_injected_solver_failures_use_the_fallback_and_keep_the_clearance():
    cfg = NmpcConfig()
    ctrl = NmpcController(MODEL, cfg)
    h = cfg.h
    k_meet = int(round(T_MEET / h))
    fail = set(range(k_meet - 60, k_meet + 20, 2)) | set(range(k_meet - 5, k_meet))   # alternate + 5 in a row
    hit = inject_failures(ctrl, fail)
    log = run_closed_loop(MODEL, cfg, T_MEET + 1.5, obstacles=obstacle, check_substeps=True, controller=ctrl)
    k = np.arange(len(log.t))
    injected = np.isin(k, sorted(hit))
    print(f'\n[faults] injected solver failures {len(hit)}: fallbacks used '
          f'{int(np.sum(log.fallback[injected] != 0))}, min clearance {log.clearance.min():.4f} m '
          f'(d_uf {cfg.d_uf} m), max |tau| {np.abs(log.tau).max():.3f} N m')
    assert len(hit) == len(fail)
    assert np.all(log.status[injected] == STATUS_CODES['primal_infeasible'])          # recorded
    assert np.all(log.fallback[injected] != FALLBACK_CODES['none'])                    # used
    assert set(log.fallback[injected]) <= {FALLBACK_CODES['shifted_plan'], FALLBACK_CODES['zero_accel'],
                                           FALLBACK_CODES['brake']}
    c = log.counters
    assert c['qp_failed'] >= len(hit)                                                  # counted
    assert (c['fallback_shifted_plan'] + c['fallback_zero_accel'] + c['fallback_brake']) >= len(hit)
    assert np.all(np.isfinite(log.tau)) and np.all(np.abs(log.tau) <= 10.0)
    assert log.clearance.min() >= cfg.d_uf, log.clearance.min()
    # the obstacle was really met (the protection was needed): it came within the influence distance
    assert log.clearance.min() < cfg.d_if


def test_obstacle_overlapping_the_arm_is_survived_and_left():
    cfg = NmpcConfig()
    q0 = initial_configuration(MODEL, circle(0.0))
    ee = fm.end_effector_position(MODEL, q0)
    joints = fm.joint_positions(MODEL, q0)
    centre = 0.5 * (joints[1] + ee)                      # on link 2: the arm is inside the disc
    disc = np.array([[centre[0], centre[1], 0.0, 0.0, 0.15]])
    d0 = true_clearance(MODEL, q0, disc)
    assert d0 < 0.0
    log = run_closed_loop(MODEL, cfg, 1.5, obstacles=lambda t: disc, q0=q0)
    print(f'\n[faults] overlapping obstacle: clearance {d0:.3f} m at t = 0 -> {log.clearance[-1]:.3f} m at '
          f'{log.t[-1]:.2f} s; statuses {dict(zip(*np.unique(log.status, return_counts=True)))}, '
          f'fallbacks {int(np.sum(log.fallback != 0))}')
    assert np.all(np.isfinite(log.tau)) and np.all(np.abs(log.tau) <= 10.0)
    assert np.all(np.isin(log.status, list(STATUS_CODES.values())))
    assert log.clearance[-1] > d0 + 0.05                 # it pushes out of the disc


def test_no_reference_yet_holds_the_arm_without_entering_cf():
    """Before the first leader message (start, restart) the tracker asks for the brake (degraded)
    but is not in CF: the first messages are tracked at once, without the cf_clear_count hysteresis."""
    import numpy as np

    from ffsm_nmpc_node.config import NmpcConfig
    from ffsm_nmpc_node.reference import ReferenceTracker
    tr = ReferenceTracker(NmpcConfig())
    times = 1.0 + 0.01 * np.arange(1, 21)
    R, lam, info = tr.horizon(1.0, times)
    assert info.degraded and not info.cf and not tr.cf and tr.cf_events == 0
    assert lam == 0.0 and info.lambda_cf == 0.0 and np.all(R == 0.0)    # no outage: no CF in step_info
    tr.on_pose(1.0, [0.5, 0.2])
    R, lam, info = tr.horizon(1.01, times + 0.01)
    assert not info.degraded and not info.cf and lam == 0.0
    np.testing.assert_allclose(R[0], [0.5, 0.2])
