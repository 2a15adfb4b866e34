"""Parameters of the simulator node and its torque-command checks (pure: no rclpy).

The model parameters (``model_*``, ``link_*``) are ``ffsm_model.model_params.MODEL_SPECS``, shared
with the controller node (same names in both).

ROS parameters (``SIM_SPECS``; every one has a description and a range, an invalid value stops the
node with exit code 2 and a message naming the parameter)::

    model_m0, model_I0          float       base mass [kg], base inertia [kg m^2]
    model_base_size             float[2]    base rectangle (width, height) [m]
    model_mount                 float[2]    joint 1 in the base frame [m]
    link_a, link_b, link_m, link_I float[n] per-link geometry [m], mass [kg], inertia [kg m^2]
    initial_theta               float[n]    initial joint angles [rad] (at rest, zero momentum,
                                            system CoM at the world origin)
    initial_psi0                float       initial base attitude [rad]
    initial_theta_dot           float[1|n]  initial joint rates [rad/s] (zero: at rest); the base
                                            velocities follow from zero momentum
    control_period_s            float       control period T [s]
    substeps                    int         RK4 steps per control period
    plant_kernel                str         auto | numba | numpy: the compiled period or the numpy reference
    tau_max                     float[1|n]  torque limit per joint [N m]; commands beyond it are clamped
    mode                        str         lockstep | realtime
    command_timeout_s           float       realtime: a command older than this gives zero torque [s]
    lockstep_wait_for           str[]       lockstep: inputs awaited before publishing the state
                                            (['none'] or []: nothing; an empty list cannot be typed in a params file)
                                            (subset of leader, obstacles)
    lockstep_start_topic        str         lockstep: hold tick 0 until std_msgs/Empty arrives here ('' = go)
    realtime_start_topic        str         realtime: start at the instant (std_msgs/Header stamp) received here ('' = go)
    lockstep_stop_at_s          float       lockstep: stop advancing at the first tick >= this time (0 = never)
    lockstep_max_speed          float       lockstep: at most this many times real time (0 = unpaced)
    lockstep_resend_s           float       lockstep: wall time without progress before tick k is
                                            re-published [s]
    diagnostics_period_s        float       wall period of /diagnostics [s]
    markers_every               int         publish /ffsm/markers every k-th state (0 = never)

The number of joints n is the length of ``link_a``; the other per-link lists and ``initial_theta``
must have the same length.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from ffsm_model.model_params import MODEL_SPECS, model_from_params
from ffsm_model.paramspec import ParamSpec, validate_params
from ffsm_model.errors import ConfigError
from ffsm_model.model import FfsmModel

__all__ = ['SIM_SPECS', 'MODES', 'WAIT_FOR_CHOICES', 'SimConfig', 'sim_config', 'REJECT_REASONS',
           'CommandCheck', 'check_torque_command']

MODES = ('lockstep', 'realtime')
WAIT_FOR_CHOICES = ('leader', 'obstacles', 'none')   # 'none' alone: wait for nothing (an empty list
#                                                     cannot be typed in a ROS params file)

SIM_SPECS: tuple[ParamSpec, ...] = MODEL_SPECS + (   # model part shared with the controller
    ParamSpec('initial_theta', 'float_list', [0.5, 1.0], 'initial joint angles theta_i [rad] (at rest)',
              min=-100.0, max=100.0, min_len=1, max_len=16),
    ParamSpec('initial_psi0', 'float', 0.0, 'initial base attitude psi0 [rad]', min=-100.0, max=100.0),
    ParamSpec('initial_theta_dot', 'float_list', [0.0], 'initial joint rates [rad/s] (one value for all '
              'joints or one per joint); the base velocities follow from zero momentum', min=-100.0, max=100.0, min_len=1, max_len=16),
    ParamSpec('control_period_s', 'float', 0.01, 'control period T: one torque per period [s]',
              min=1e-5, max=1.0),
    ParamSpec('substeps', 'int', 10, 'RK4 integration steps per control period [1]', min=1, max=10000),
    ParamSpec('plant_kernel', 'str', 'auto', 'the plant period: numba (compiled, ffsm_sim.plant_kernel), numpy '
              '(the reference) or auto (numba when installed); the two agree to rounding',
              choices=('auto', 'numba', 'numpy')),
    ParamSpec('tau_max', 'float_list', [10.0], 'joint torque limit |tau_i| <= tau_max_i, commands beyond '
              'are clamped [N m] (one value for all joints or one per joint)', min=0.0,
              exclusive_min=True, min_len=1, max_len=16),
    ParamSpec('mode', 'str', 'lockstep', 'lockstep (publish /clock, advance on each command) or realtime '
              '(wall-clock timer)', choices=MODES),
    ParamSpec('command_timeout_s', 'float', 0.05, 'realtime: a command whose stamp is older than this '
              'gives zero torque (reported) [s]', min=0.0, exclusive_min=True, max=3600.0),
    ParamSpec('lockstep_wait_for', 'str_list', ['leader', 'obstacles'], 'lockstep: inputs stamped t_k '
              'awaited before the state of tick k is published (leader, obstacles; [] = none)',
              choices=WAIT_FOR_CHOICES, max_len=2),
    ParamSpec('lockstep_start_topic', 'str', '', "lockstep: hold tick 0 until a std_msgs/Empty arrives on this "
              "topic (transient local; '' = start at once). ./ffsm run opens it once the recorder is subscribed"),
    ParamSpec('realtime_start_topic', 'str', '', "realtime: hold the first tick until the common start instant arrives on this topic (std_msgs/Header, stamp = the instant, latched; ffsm_interfaces.startgate) and start at it; '' = start at once"),
    ParamSpec('lockstep_stop_at_s', 'float', 0.0, 'lockstep: do not advance beyond the first tick at or after this '
              'time (the run is over; 0 = never) [s]', min=0.0),
    ParamSpec('lockstep_max_speed', 'float', 0.0, 'lockstep: advance at most this many times faster than real time '
              '(1.0: the pace of a realtime run, to watch it live; 0 = as fast as the graph answers) [1]',
              min=0.0, max=1000.0),
    ParamSpec('lockstep_resend_s', 'float', 0.2, 'lockstep: wall time without progress before tick k '
              '(clock and state) is re-published [s]', min=0.0, exclusive_min=True, max=3600.0),
    ParamSpec('diagnostics_period_s', 'float', 1.0, 'wall-clock period of /diagnostics [s]', min=0.0,
              exclusive_min=True, max=3600.0),
    ParamSpec('markers_every', 'int', 10, 'publish /ffsm/markers with every k-th state (0 = never) [1]',
              min=0, max=1000000),
)


@dataclass(frozen=True, eq=False)
class SimConfig:
    """Validated simulator configuration."""
    model: FfsmModel
    initial_theta: np.ndarray          # (n,) [rad]
    initial_psi0: float                # [rad]
    initial_theta_dot: np.ndarray      # (n,) [rad/s]
    control_period_s: float            # [s]
    substeps: int
    plant_kernel: str
    tau_max: np.ndarray                # (n,) [N m]
    mode: str
    command_timeout_s: float           # [s]
    lockstep_wait_for: tuple[str, ...]
    lockstep_resend_s: float           # [s]
    lockstep_max_speed: float          # [1], 0 = unpaced
    lockstep_start_topic: str
    realtime_start_topic: str
    lockstep_stop_at_s: float          # [s]
    diagnostics_period_s: float        # [s]
    markers_every: int

    @property
    def n(self) -> int:
        return self.model.n

    @property
    def period_ns(self) -> int:
        """The control period in integer nanoseconds (tick k is stamped ``k * period_ns``)."""
        return int(round(self.control_period_s * 1e9))

    @property
    def dt_substep(self) -> float:
        return self.control_period_s / self.substeps


def sim_config(values: Mapping[str, Any]) -> SimConfig:
    """Validate parameter values (a dict as returned by ``declare_and_get`` or from a scenario; missing
    keys take defaults) and build the config. Raises ``ConfigError`` naming the parameter."""
    v = validate_params(SIM_SPECS, dict(values))
    model = model_from_params(v)             # names the bad model parameter (link_b, link_a[0], ...)
    n = model.n
    if len(v['initial_theta']) != n:
        raise ConfigError('initial_theta', f'needs {n} values (one per link, as link_a)', v['initial_theta'])
    if len(v['tau_max']) not in (1, n):
        raise ConfigError('tau_max', f'needs 1 or {n} values', v['tau_max'])
    if len(v['initial_theta_dot']) not in (1, n):
        raise ConfigError('initial_theta_dot', f'needs 1 or {n} values', v['initial_theta_dot'])
    if len(set(v['lockstep_wait_for'])) != len(v['lockstep_wait_for']):
        raise ConfigError('lockstep_wait_for', 'duplicate entries', v['lockstep_wait_for'])
    if 'none' in v['lockstep_wait_for'] and len(v['lockstep_wait_for']) > 1:
        raise ConfigError('lockstep_wait_for', "'none' cannot be combined with other entries", v['lockstep_wait_for'])
    period_ns = round(v['control_period_s'] * 1e9)
    if abs(period_ns - v['control_period_s'] * 1e9) > 1e-3:
        raise ConfigError('control_period_s', 'must be a whole number of nanoseconds', v['control_period_s'])
    tau = np.asarray(v['tau_max'], dtype=float)
    return SimConfig(
        model=model, initial_theta=np.asarray(v['initial_theta'], dtype=float),
        initial_psi0=float(v['initial_psi0']),
        initial_theta_dot=np.broadcast_to(np.asarray(v['initial_theta_dot'], dtype=float), (n,)).copy(),
        control_period_s=float(v['control_period_s']),
        substeps=int(v['substeps']), plant_kernel=v['plant_kernel'], tau_max=np.broadcast_to(tau, (n,)).copy(), mode=v['mode'],
        command_timeout_s=float(v['command_timeout_s']), lockstep_wait_for=tuple(w for w in v['lockstep_wait_for'] if w != 'none'),
        lockstep_resend_s=float(v['lockstep_resend_s']), lockstep_max_speed=float(v['lockstep_max_speed']),
        lockstep_start_topic=v['lockstep_start_topic'], realtime_start_topic=v['realtime_start_topic'], lockstep_stop_at_s=float(v['lockstep_stop_at_s']), diagnostics_period_s=float(v['diagnostics_period_s']),
        markers_every=int(v['markers_every']))


# ------------------------------------------------------------------------------ torque commands

REJECT_REASONS = ('non_finite', 'wrong_length', 'unknown_joint', 'missing_joint', 'stale_stamp',
                  'future_stamp')
"""Why a torque command is rejected (``rejected_<reason>`` counters on /diagnostics):

- ``non_finite``: a NaN or Inf effort.
- ``wrong_length``: ``len(effort)`` differs from n, or from ``len(name)`` when names are given.
- ``unknown_joint``: a name that is not ``joint1..jointN``.
- ``missing_joint``: names given but some joint missing (or a name repeated).
- ``stale_stamp``: lockstep: stamp earlier than the current tick; realtime: not newer than the last
  accepted command.
- ``future_stamp``: stamp later than the newest published state (it cannot answer any state).

Efforts beyond ``tau_max`` are not rejected: they are **clamped** to ``[-tau_max, tau_max]``
(saturation, as an actuator would) and counted as ``clamped_beyond_limits``; the clamped value is
what is applied and what ``/ffsm/joint_states.effort`` reports, so a torque beyond the limits is never
applied.
"""


@dataclass(frozen=True)
class CommandCheck:
    """Outcome of :func:`check_torque_command`: ``tau`` (n,) [N m] in joint order (clamped) when
    accepted, else ``reason`` (one of ``REJECT_REASONS``); ``clamped`` if any element was clamped."""
    tau: np.ndarray | None
    reason: str | None = None
    clamped: bool = False

    @property
    def accepted(self) -> bool:
        return self.reason is None


def check_torque_command(names: Sequence[str], effort: Sequence[float], joint_names: Sequence[str],
                         tau_max: np.ndarray) -> CommandCheck:
    """Validate a torque command's content (stamps are checked by the node, which knows the ticks).

    Parameters
    ----------
    names : JointState.name; empty = efforts in joint order.
    effort : JointState.effort [N m].
    joint_names : ``joint1..jointN``.
    tau_max : (n,) [N m].
    """
    n = len(joint_names)
    eff = np.asarray(list(effort), dtype=float).reshape(-1)
    names = list(names)
    if names:
        if len(names) != len(eff):
            return CommandCheck(None, 'wrong_length')
        index = {nm: i for i, nm in enumerate(joint_names)}
        for nm in names:
            if nm not in index:
                return CommandCheck(None, 'unknown_joint')
        if len(set(names)) != len(names) or len(names) != n:
            return CommandCheck(None, 'missing_joint')
        ordered = np.empty(n)
        for nm, e in zip(names, eff):
            ordered[index[nm]] = e
        eff = ordered
    elif len(eff) != n:
        return CommandCheck(None, 'wrong_length')
    if not np.all(np.isfinite(eff)):
        return CommandCheck(None, 'non_finite')
    clamped = np.clip(eff, -tau_max, tau_max)
    return CommandCheck(clamped, None, bool(np.any(clamped != eff)))
