"""Scenario -> ROS parameters of every node of the graph (pure; no rclpy).

One function, :func:`node_parameters`, turns a validated :class:`~ffsm_graph.scenario.Scenario` into
the parameter dict of each node; the launcher writes each dict to a ``--params-file``. Shared
quantities are set once in the scenario and propagated here:

- ``run.period_s``  -> simulator ``control_period_s``, controller ``h``, leader ``preview_dt``
  (unless the leader section sets it);
- ``run.mode``      -> simulator ``mode``; ``use_sim_time`` = (mode == lockstep) for every node;
- ``model``         -> the model parameters of the controller, and of the simulator unless
  ``sim.model`` gives the plant a different one (model mismatch; same names);
- ``initial_state`` -> the simulator's ``initial_theta`` / ``initial_psi0`` (IK onto r(0) at rest
  when ``theta`` is not given);
- ``controller.tau_max`` -> the simulator's actuator limit unless ``sim.tau_max`` is given.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from ffsm_model.paramspec import ParamSpec
from ffsm_model.errors import ConfigError
from ffsm_model.model import model_from_dict
from ffsm_model.model_params import model_to_params

__all__ = ['node_parameters', 'sim_scenario_specs', 'initial_theta', 'initial_theta_dot', 'check_start_clear',
           'reach_warnings']

#: simulator parameters a scenario's ``sim:`` section may set (the rest comes from other sections)
SIM_SCENARIO_KEYS = ('substeps', 'plant_kernel', 'tau_max', 'command_timeout_s', 'lockstep_wait_for', 'lockstep_resend_s',
                     'lockstep_max_speed',
                     'diagnostics_period_s', 'markers_every')


def sim_scenario_specs() -> tuple[ParamSpec, ...]:
    from ffsm_sim.params import SIM_SPECS
    by_name = {s.name: s for s in SIM_SPECS}
    out = []
    for k in SIM_SCENARIO_KEYS:
        s = by_name[k]
        if k == 'tau_max':       # default: the controller's limit
            s = ParamSpec(s.name, s.type, [], s.description + '; empty: controller.tau_max', min=s.min,
                          exclusive_min=s.exclusive_min, max_len=s.max_len)
        out.append(s)
    return tuple(out)


def _model_params(model_dict: dict[str, Any]) -> dict[str, Any]:
    """A scenario's ``model`` mapping -> the nodes' model parameters (``model_m0`` .. ``link_I``)."""
    return model_to_params(model_from_dict(model_dict))


def initial_theta(scn) -> list[float]:
    """The initial joint angles [rad]: as given, or IK putting the EE on the reference at t = 0."""
    if scn.initial_state['theta']:
        return [float(v) for v in scn.initial_state['theta']]
    from ffsm_model.ik import initial_configuration
    from virtual_leader.trajectories import trajectory_from_dict
    model = model_from_dict(scn.plant_model)      # the simulator places the real arm
    traj = trajectory_from_dict(scn.leader.get('trajectory'), 'leader.trajectory', base_dir=scn.base_dir or None)
    r0 = np.asarray(traj.position(0.0), float)
    elbow = 1 if scn.initial_state['elbow'] == 'up' else -1
    try:
        q0 = initial_configuration(model, r0, psi0=float(scn.initial_state['psi0']), elbow=elbow)
    except Exception as exc:   # unreachable start point
        raise ConfigError('initial_state.theta', f'cannot place the end effector on r(0) = {r0.tolist()} '
                          f'({exc}); give theta explicitly') from None
    return [float(v) for v in np.asarray(q0)[3:]]


def initial_theta_dot(scn, theta: list[float]) -> list[float]:
    """The initial joint rates [rad/s]: as given; zero (``motion: rest``); or, for
    ``motion: on_reference``, the rates whose end-effector velocity (generalized Jacobian, base
    reaction included) equals the reference velocity at t = 0 (least squares for n != 2)."""
    if scn.initial_state['theta_dot']:
        return [float(v) for v in scn.initial_state['theta_dot']]
    n = len(theta)
    if scn.initial_state['motion'] == 'rest':
        return [0.0] * n
    from ffsm_model import model as fm
    from virtual_leader.trajectories import trajectory_from_dict
    model = fm.model_from_dict(scn.plant_model)
    traj = trajectory_from_dict(scn.leader.get('trajectory'), 'leader.trajectory', base_dir=scn.base_dir or None)
    v0 = np.asarray(traj.velocity(0.0), float)
    q0 = fm.configuration_at_rest(model, theta, float(scn.initial_state['psi0']))
    lk = model.links[-1]
    Jg = fm.generalized_jacobian(model, q0, model.n, lk.a + lk.b)
    sol, *_ = np.linalg.lstsq(Jg, v0, rcond=None)
    if np.linalg.cond(Jg) > 1e8 or not np.all(np.isfinite(sol)):
        raise ConfigError('initial_state.motion', 'the arm is singular at the initial configuration; '
                          'give theta_dot explicitly')
    return [float(x) for x in sol]


def check_start_clear(scn, theta0: list[float]) -> None:
    """Raise ConfigError naming the obstacle if one is closer to the arm or base than the
    controller's ``d_uf`` at t = 0 (the run would start inside the unsafe zone, or in contact)."""
    if not scn.obstacles:
        return
    from ffsm_model import model as fm
    from ffsm_model.clearance import true_clearance
    from obstacle_node.motions import obstacle_states, obstacles_from_list
    model = fm.model_from_dict(scn.plant_model)
    q0 = fm.configuration_at_rest(model, np.asarray(theta0, float), float(scn.initial_state['psi0']))
    states, _ = obstacle_states(obstacles_from_list(scn.obstacles), 0.0)
    d_uf = float(scn.controller.get('d_uf', 0.05))
    for i, row in enumerate(states):
        d = true_clearance(model, q0, row[None, :])
        if d <= d_uf:
            what = 'overlaps the arm or base' if d <= 0 else f'is within d_uf = {d_uf} m of the arm or base'
            raise ConfigError(f'obstacles[{i}]', f'{what} at t = 0 (clearance {d:.3f} m at the initial '
                              'configuration): the run would start in collision; move the obstacle or '
                              'the initial state', row[:2].tolist())


def reach_warnings(scn, step_s: float = 0.05) -> list[str]:
    """Warnings for a reference that leaves the workspace: |r(t) - CoM| beyond the arm's reach from
    the (fixed, zero-momentum) system centre of mass, anywhere in [0, duration] (sampled every
    ``step_s``). Not an error: the controller then tracks as close as it can."""
    from ffsm_model import model as fm
    from virtual_leader.trajectories import trajectory_from_dict
    model = fm.model_from_dict(scn.plant_model)
    theta0 = np.asarray(initial_theta(scn), float)
    q0 = fm.configuration_at_rest(model, theta0, float(scn.initial_state['psi0']))
    com = fm.system_com(model, q0)
    # the farthest any configuration puts the EE from the CoM: every barycentric vector aligned
    from ffsm_nmpc_node.barycentric import BarycentricModel
    reach = float(np.abs(BarycentricModel(model).W[-1]).sum())
    traj = trajectory_from_dict(scn.leader['trajectory'], base_dir=scn.base_dir or None)
    t = np.arange(0.0, float(scn.run['duration_s']) + 1e-9, step_s)
    r = np.array([np.asarray(traj.position(float(tk)), float) for tk in t])
    far = np.linalg.norm(r - com, axis=1) > reach
    if not far.any():
        return []
    k = np.flatnonzero(far)
    return [f'the reference leaves the workspace: |r(t) - CoM| up to {np.linalg.norm(r - com, axis=1).max():.3f} m '
            f'> reach {reach:.3f} m on {100.0 * far.mean():.0f} % of the run (first at t = {t[k[0]]:.2f} s); '
            'the end effector will trail it there']


def node_parameters(scn) -> dict[str, dict[str, Any]]:
    """Parameter dicts keyed by node name: ffsm_sim, virtual_leader, obstacle_node, ffsm_nmpc,
    ffsm_recorder (the recorder's ``out`` is filled in by the caller if it differs from
    ``<out>/bag``)."""
    from obstacle_node.params import to_params as obstacle_params
    from virtual_leader.params import canonical_section
    from virtual_leader.params import to_params as leader_params

    lockstep = scn.run['mode'] == 'lockstep'
    period = float(scn.run['period_s'])
    model = _model_params(scn.model)

    theta0 = initial_theta(scn)
    check_start_clear(scn, theta0)
    sim = _model_params(scn.plant_model)
    sim.update({k: v for k, v in scn.sim.items() if k != 'model' and not (k == 'tau_max' and not v)})
    sim.setdefault('tau_max', list(scn.controller['tau_max']))
    sim.update({'mode': scn.run['mode'], 'control_period_s': period,
                'initial_theta': theta0, 'initial_theta_dot': initial_theta_dot(scn, theta0),
                'initial_psi0': float(scn.initial_state['psi0']),
                'use_sim_time': False})
    if not scn.obstacles and 'obstacles' in sim.get('lockstep_wait_for', []):
        sim['lockstep_wait_for'] = [w for w in sim['lockstep_wait_for'] if w != 'obstacles'] or ['none']

    leader_sec = canonical_section(scn.leader)        # already canonical for a loaded Scenario
    leader_sec.setdefault('preview_dt', period)
    leader_sec.setdefault('rate_hz', 1.0 / period)
    leader = leader_params(leader_sec, base_dir=scn.base_dir or None)
    leader['mode'] = scn.run['mode']
    leader['use_sim_time'] = lockstep

    obstacles = obstacle_params(scn.obstacles)
    obstacles['mode'] = scn.run['mode']
    obstacles['use_sim_time'] = lockstep

    nmpc = dict(model)
    nmpc.update({k: (list(v) if isinstance(v, tuple) else v) for k, v in scn.controller.items()})
    nmpc['use_sim_time'] = lockstep

    recorder = {'topics': list(scn.recording['topics']), 'compression': scn.recording['compression'],
                'use_sim_time': False}
    recorder.update(_model_params(scn.plant_model))     # /tf is computed with the plant's model
    out = {'ffsm_sim': sim, 'virtual_leader': leader, 'obstacle_node': obstacles, 'ffsm_nmpc': nmpc,
           'ffsm_recorder': recorder}
    # an empty list cannot be typed in a ROS params file (rclpy sees it as unset): leave it out so
    # the node's default (the same empty list where it matters) applies
    return {node: {k: v for k, v in params.items() if not (isinstance(v, list) and not v)}
            for node, params in out.items()}
