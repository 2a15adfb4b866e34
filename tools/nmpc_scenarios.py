"""Run the scenarios of ros2_ws/scenarios through the pure closed loop (no ROS): controller core +
RK4 plant, the scenario's leader trajectory, dropout schedule (windows + seeded random model), leader
pose noise (the leader's own seeded stream, pose and preview) and obstacles; the initial state as the
simulator sets it (``initial_state``: theta or IK onto r(0), ``motion: on_reference`` / rest /
theta_dot, via ``ffsm_graph.scenario_params``). A check, not a test:

    .venv/bin/python tools/nmpc_scenarios.py [name ...]

Printed per scenario: min clearance (every plant substep), torque bounds, step CPU (thread time)
p50/p99, OSQP iterations and caps, fallbacks, and tracking: peak error while the reference is near
an obstacle ("blocked": the reference point within ``d_if`` of an obstacle's disc), max error once
the reference has been free for 1.5 s ("free"), the recovery time after each blocked episode (error
back under 1 mm), and the error over the last second.
"""
from __future__ import annotations

import sys

import numpy as np

from ffsm_graph.scenario import list_scenarios, load_scenario
from ffsm_graph.scenario_params import initial_theta, initial_theta_dot
from ffsm_model import model as fm
from ffsm_eval.closed_loop import run_closed_loop, thread_time_of_steps
from ffsm_nmpc_node.config import config_from_dict
from ffsm_nmpc_node.mpc import NmpcController
from obstacle_node.motions import obstacle_states, obstacles_from_list
from virtual_leader.dropouts import dropouts_from_dict, noise_offsets
from virtual_leader.trajectories import trajectory_from_dict

FREE_S = 1.5      # the reference must have been clear of every obstacle for this long [s]
RECOVERED = 1e-3  # error threshold of "recovered" [m]


def blocked_mask(t: np.ndarray, ref: np.ndarray, obst, d_if: float) -> np.ndarray:
    """(K,) True where the reference point is within d_if of an obstacle's disc."""
    if obst is None:
        return np.zeros(t.shape, bool)
    out = np.zeros(t.shape, bool)
    for k, tk in enumerate(t):
        o = obst(tk)
        out[k] = bool(np.any(np.linalg.norm(o[:, :2] - ref[k], axis=1) - o[:, 4] < d_if))
    return out


def tracking_report(log, blocked: np.ndarray, settle: float, h: float) -> dict:
    """Peak error while blocked, max error when free for FREE_S, recovery times [s]."""
    t, e = log.t, log.err
    last_blocked = np.full(t.shape, -np.inf)
    tb = -np.inf
    for k in range(len(t)):
        if blocked[k]:
            tb = t[k]
        last_blocked[k] = tb
    after = t >= settle
    free = after & (t - last_blocked >= FREE_S)
    rec = []
    ends = np.flatnonzero(blocked[:-1] & ~blocked[1:])
    for k in ends:
        nxt = np.flatnonzero(blocked[k + 1:])
        stop = k + 1 + (nxt[0] if nxt.size else len(t) - k - 1)
        ok = np.flatnonzero(e[k + 1:stop] < RECOVERED)
        # recovered = under the threshold from then on until the next blocked episode
        bad = np.flatnonzero(e[k + 1:stop] >= RECOVERED)
        if bad.size == 0:
            rec.append(0.0)
        elif bad[-1] + 1 < stop - k - 1 and ok.size:
            rec.append(float((bad[-1] + 1) * h))
        else:
            rec.append(float('inf'))       # not recovered before the next episode / the end
    return {'peak_blocked_mm': 1e3 * float(e[after & blocked].max()) if np.any(after & blocked) else 0.0,
            'max_free_mm': 1e3 * float(e[free].max()) if np.any(free) else float('nan'),
            'recovery_s': rec}


def run(path, name_filter: list[str]) -> None:
    sc = load_scenario(path)
    model = fm.model_from_dict(sc.model)
    cfg = config_from_dict(sc.controller)
    traj = trajectory_from_dict(sc.leader['trajectory'], base_dir=sc.base_dir or None)
    drop = dropouts_from_dict(sc.leader.get('dropouts'))
    std, seed = float(sc.leader.get('noise_std', 0.0)), int(sc.leader.get('noise_seed', 0))
    obs = obstacles_from_list(sc.obstacles)
    h = cfg.h
    ref = lambda t: np.asarray(traj.position(t), float)  # noqa: E731
    link_up = lambda t: bool(drop.link_up(int(round(t / h)), t))  # noqa: E731
    noise = (lambda k: noise_offsets(seed, k, std, (cfg.Np + 1, 2))) if std > 0 else None  # noqa: E731
    obst = (lambda t: obstacle_states(obs, t)[0]) if obs else None
    theta0 = initial_theta(sc)
    thd0 = initial_theta_dot(sc, theta0)
    q0 = fm.configuration_at_rest(model, np.asarray(theta0), float(sc.initial_state['psi0']))
    qd0 = np.concatenate([fm.base_velocity(model, q0, np.asarray(thd0)), thd0])
    ctrl = NmpcController(model, cfg)
    cpu = thread_time_of_steps(ctrl)
    log = run_closed_loop(model, cfg, float(sc.run['duration_s']), reference=ref, obstacles=obst,
                          link_up=link_up, q0=q0, qd0=qd0, noise=noise,
                          check_substeps=obst is not None, controller=ctrl)
    settle = float(sc.evaluation.get('settle_s', 1.0))
    late = log.t >= log.t[-1] - 1.0
    blocked = blocked_mask(log.t, log.ref, obst, cfg.d_if)
    tr = tracking_report(log, blocked, settle, h)
    cpu_ms = 1e3 * np.asarray(cpu)
    it = log.iterations
    cn = log.counters
    print(f'{sc.name}: {log.t[-1] + h:.1f} s, min clearance {log.clearance.min():.4f} m (d_uf {cfg.d_uf}), '
          f'torques finite {bool(np.all(np.isfinite(log.tau)))}, |tau| max {np.abs(log.tau).max():.3f}; '
          f'step CPU [ms] p50 {np.percentile(cpu_ms, 50):.2f} p99 {np.percentile(cpu_ms, 99):.2f}; '
          f'QP it p50 {np.median(it):.0f} p99 {np.percentile(it, 99):.0f}, at cap '
          f'{int(np.sum(log.status == 2))}; fallbacks {cn["fallback_qp_iterate"]}/{cn["fallback_shifted_plan"]}/'
          f'{cn["fallback_zero_accel"]}/{cn["fallback_brake"]} (iterate/shifted/zero/brake); '
          f'err after {settle} s: blocked peak {tr["peak_blocked_mm"]:.1f} mm, free max '
          f'{tr["max_free_mm"]:.3f} mm, recovery [s] {[round(r, 2) for r in tr["recovery_s"]]}, '
          f'last 1 s max {log.err[late].max() * 1e3:.3f} mm; CF steps {int(np.sum(log.lambda_cf > 0))}',
          flush=True)


def main(names: list[str]) -> None:
    for path in list_scenarios():
        if names and path.stem not in names:
            continue
        run(path, names)


if __name__ == '__main__':
    main(sys.argv[1:])
