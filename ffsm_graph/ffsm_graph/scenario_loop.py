"""A scenario through the pure closed loop: controller core + plant in-process, no ROS (pure).

:func:`run_scenario_pure` reproduces what the lockstep graph does with the same scenario: the node
parameters come from :func:`~ffsm_graph.scenario_params.node_parameters` (the launcher's own
source), the leader is the leader node's core (:class:`virtual_leader.params.LeaderCore`: its
preview length, dropouts and noise streams), the obstacles are the obstacle node's motions, the
plant is the simulator's (its model, which may differ from the controller's, and its substeps),
and the controller is :class:`~ffsm_nmpc_node.mpc.NmpcController` behind the same reference and
obstacle trackers as the controller node.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from ffsm_eval.campaign_metrics import Trace, status_names
from ffsm_graph.scenario import Scenario

__all__ = ['run_scenario_pure', 'scenario_functions', 'initial_state']


def scenario_functions(scn: Scenario):
    """``(reference(t (K,)) -> (K, 2), obstacles(t) -> (m, 5))``: the scenario's true motions."""
    from obstacle_node.motions import obstacle_states, obstacles_from_list
    from virtual_leader.trajectories import trajectory_from_dict
    traj = trajectory_from_dict(scn.leader.get('trajectory'), 'leader.trajectory', base_dir=scn.base_dir or None)
    obs = obstacles_from_list(scn.obstacles)

    def ref(t: Any) -> np.ndarray:
        return np.asarray(traj.position(np.asarray(t, float)), float)

    def obstacles(t: float) -> np.ndarray:
        return obstacle_states(obs, t)[0] if obs else np.zeros((0, 5))
    return ref, obstacles


class _RecordingLeader:
    """The leader node's core, remembering whether it published at each tick (the trace's link_up)."""

    def __init__(self, params: dict[str, Any]) -> None:
        from virtual_leader.params import LeaderCore, leader_config
        self.core = LeaderCore(leader_config({k: v for k, v in params.items() if k != 'use_sim_time'}))
        self.published: list[bool] = []

    def tick(self, t_ns: int):
        lt = self.core.tick(t_ns)
        self.published.append(bool(lt.publish))
        return lt


def initial_state(sim: dict[str, Any], plant_model: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(q0, qd0)`` of the plant from the simulator's parameters (``initial_theta``,
    ``initial_theta_dot`` (one value broadcasts), ``initial_psi0``): zero momentum, base at rest."""
    from ffsm_model import model as fm
    theta0 = np.asarray(sim['initial_theta'], float)
    thd0 = np.asarray(sim.get('initial_theta_dot', [0.0] * plant_model.n), float)
    if thd0.size == 1 and plant_model.n > 1:
        thd0 = np.full(plant_model.n, float(thd0[0]))
    q0 = fm.configuration_at_rest(plant_model, theta0, float(sim['initial_psi0']))
    return q0, np.concatenate([fm.base_velocity(plant_model, q0, thd0), thd0])


def run_scenario_pure(scn: Scenario, *, obstacles: bool = True, substep_clearance: bool = True,
                      dropouts: bool = True) -> Trace:
    """Run ``scn`` (lockstep semantics) and return its :class:`Trace`.

    obstacles : False runs the obstacle-free twin (same everything, no obstacle).
    dropouts : False runs it without the leader's dropouts (no CF window, no random loss; the
        pose noise stays): the reference the arm can follow without an outage.
    substep_clearance : also measure the clearance at every plant substep (``min_clearance_substep_m``).
    """
    from ffsm_graph.scenario_params import node_parameters
    from ffsm_model import model as fm
    from ffsm_eval.closed_loop import run_closed_loop
    from ffsm_nmpc_node.config import config_from_dict
    from ffsm_nmpc_node.mpc import NmpcController

    if (not obstacles and scn.obstacles) or (not dropouts and scn.leader.get('dropouts')):
        d = scn.to_dict()
        if not obstacles:
            d['obstacles'] = []
        if not dropouts:
            d['leader'] = {k: v for k, v in d['leader'].items() if k != 'dropouts'}
        from ffsm_graph.scenario import scenario_from_dict
        scn = scenario_from_dict(d, source=scn.source, base_dir=scn.base_dir)
    params = node_parameters(scn)
    sim = params['ffsm_sim']
    model = fm.model_from_dict(scn.model)
    plant_model = fm.model_from_dict(scn.plant_model)
    cfg = config_from_dict(scn.controller)
    ref, obst = scenario_functions(scn)
    have_obs = bool(scn.obstacles)
    q0, qd0 = initial_state(sim, plant_model)
    ctrl = NmpcController(model, cfg)
    leader = _RecordingLeader(params['virtual_leader'])
    log = run_closed_loop(model, cfg, float(scn.run['duration_s']), reference=lambda t: ref(t),
                          obstacles=obst if have_obs else None, q0=q0, qd0=qd0,
                          substeps=int(sim['substeps']), check_substeps=have_obs and substep_clearance,
                          controller=ctrl, plant_model=plant_model, leader=leader)
    K = log.t.size
    obs = np.array([obst(float(tk)) for tk in log.t]) if have_obs else np.zeros((K, 0, 5))
    sn, fn_ = status_names()
    link_up = np.asarray(leader.published, bool)         # the leader published at this tick
    return Trace(t=log.t, q=log.q, ref=log.ref, tau=log.tau, obstacles=obs, link_up=link_up,
                 cf=np.asarray(log.lambda_cf, float) >= 0.5, status=np.asarray(log.status, float),
                 fallback=np.asarray(log.fallback, float), step_ms=1e3 * np.asarray(log.step_time, float),
                 status_names=sn, fallback_names=fn_, qd=log.qd,
                 min_clearance_substep_m=float(np.min(log.clearance)) if have_obs and K else math.inf)
