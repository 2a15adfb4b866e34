"""Run the scenarios of ros2_ws/scenarios through the pure closed loop (no ROS): controller core +
RK4 plant, the scenario's leader trajectory, dropout schedule (windows + seeded random model) and
obstacles. Simplifications: the arm starts at rest with the EE on r(0) (IK, the scenario's elbow),
leader pose noise is not applied. A check, not a test:

    .venv/bin/python tools/nmpc_scenarios.py [name ...]
"""
from __future__ import annotations

import sys
import time

import numpy as np

from ffsm_graph.scenario import list_scenarios, load_scenario
from ffsm_model import model as fm
from ffsm_nmpc_node.closed_loop import initial_configuration, run_closed_loop
from ffsm_nmpc_node.config import config_from_dict
from obstacle_node.motions import obstacle_states, obstacles_from_list
from virtual_leader.dropouts import dropouts_from_dict
from virtual_leader.trajectories import trajectory_from_dict


def main(names: list[str]) -> None:
    for path in list_scenarios():
        if names and path.stem not in names:
            continue
        sc = load_scenario(path)
        model = fm.default_model()
        cfg = config_from_dict(sc.controller)
        traj = trajectory_from_dict(sc.leader['trajectory'])
        drop = dropouts_from_dict(sc.leader.get('dropouts'))
        obs = obstacles_from_list(sc.obstacles)
        h = cfg.h
        ref = lambda t: np.asarray(traj.position(t), float)  # noqa: E731
        link_up = lambda t: bool(drop.link_up(int(round(t / h)), t))  # noqa: E731
        obst = (lambda t: obstacle_states(obs, t)[0]) if obs else None
        elbow = -1 if sc.initial_state.get('elbow') == 'down' else 1
        q0 = initial_configuration(model, ref(0.0), elbow=elbow)
        t0 = time.process_time()
        log = run_closed_loop(model, cfg, float(sc.run['duration_s']), reference=ref, obstacles=obst,
                              link_up=link_up, q0=q0, check_substeps=obst is not None)
        cpu = time.process_time() - t0
        settle = float(sc.evaluation.get('settle_s', 4.0))
        late = log.t >= log.t[-1] - 1.0
        print(f'{sc.name}: {log.t[-1] + h:.1f} s, min clearance {log.clearance.min():.4f} m '
              f'(d_uf {cfg.d_uf}), torques finite {bool(np.all(np.isfinite(log.tau)))}, '
              f'|tau| max {np.abs(log.tau).max():.3f}, err after {settle} s: max '
              f'{log.err[log.t >= settle].max() * 1e3:.2f} mm, last 1 s max {log.err[late].max() * 1e3:.3f} mm, '
              f'CF steps {int(np.sum(log.lambda_cf > 0))}, OSQP it p50 {np.median(log.iterations):.0f} '
              f'max {log.iterations.max()}, step CPU+plant {cpu:.1f} s; counters {log.counters}', flush=True)


if __name__ == '__main__':
    main(sys.argv[1:])
