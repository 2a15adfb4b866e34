"""Parameters of the controller node ``ffsm_nmpc`` and its input checks (pure: no rclpy).

``NODE_PARAMS`` is everything the node declares, in three groups:

- ``NMPC_PARAMS`` (``ffsm_nmpc_node.config``): the controller (h, Np, Nc, Q, T, limits, dampers,
  CF, predictor, OSQP);
- ``MODEL_SPECS`` (``ffsm_model.model_params``): the controller's model, same names as the
  simulator's (``model_m0``, ``link_a``, ...);
- ``ADAPTER_SPECS``: what the ROS adapter itself needs (below).

:func:`node_config` splits a value dict into the three and validates the cross-checks. Every error
is a ``ConfigError`` naming the parameter.

The input checks (``check_*``) validate the numpy side of each subscription and return a reason
string (``None`` = accepted); the node counts ``rejected_<topic>_<reason>`` on ``/diagnostics``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ffsm_model.model_params import MODEL_PARAM_NAMES, MODEL_SPECS, model_from_params
from ffsm_model.paramspec import ParamSpec, validate_params
from ffsm_model.errors import ConfigError
from ffsm_model.model import FfsmModel
from ffsm_nmpc_node.config import NMPC_PARAMS, NmpcConfig, config_from_dict

__all__ = ['ADAPTER_SPECS', 'NODE_PARAMS', 'BASE_VELOCITY_SOURCES', 'NodeConfig', 'node_config',
           'REJECT_REASONS', 'check_values']

BASE_VELOCITY_SOURCES = ('model', 'odometry')

ADAPTER_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec('base_velocity_source', 'str', 'model', 'base velocity in qd: model (zero momentum, '
              'from theta_dot) or odometry (the twist of /ffsm/base_odom)', choices=BASE_VELOCITY_SOURCES),
    ParamSpec('odom_stamp_tolerance_s', 'float', 0.0, 'a joint state is paired with the base odometry '
              'whose stamp is within this of its own [s] (0: the same stamp, as the simulator publishes)',
              min=0.0, max=1.0),
    ParamSpec('future_tolerance_s', 'float', 0.5, 'messages stamped later than the ROS clock by more '
              'than this are rejected (future_stamp), earlier by more than this: stale_stamp [s]', min=0.0, exclusive_min=True, max=3600.0),
    ParamSpec('frame_id', 'str', 'world', 'frame that poses, paths, odometry and obstacles must be in'),
    ParamSpec('base_frame_id', 'str', 'base_link', 'child_frame_id the base odometry must carry'),
    ParamSpec('max_abs_position', 'float', 1.0e4, 'positions [m] and angles [rad] beyond this are '
              'rejected (huge_value)', min=0.0, exclusive_min=True),
    ParamSpec('max_abs_rate', 'float', 1.0e3, 'velocities [m/s, rad/s] beyond this are rejected '
              '(huge_value)', min=0.0, exclusive_min=True),
    ParamSpec('max_preview_poses', 'int', 10000, 'previews with more poses are rejected (too_long)',
              min=1, max=1000000),
    ParamSpec('drain_max', 'int', 200, 'pending messages served (drained) before a step, at most [1]',
              min=0, max=100000),
    ParamSpec('lockstep_input_wait_s', 'float', 0.02, 'lockstep: wait at most this (wall) for a tick '
              'input (leader pose/preview, obstacles) that came at each of the last two steps but not '
              'yet for this one [s] (0: never wait)', min=0.0, max=10.0),
    ParamSpec('lockstep_startup_wait_s', 'float', 3.0, 'lockstep: before its first step the node waits '
              'at most this (wall, from its start) for publishers of the leader pose, preview and '
              'obstacles to be matched [s] (0: never wait)', min=0.0, max=3600.0),
    ParamSpec('publish_predicted_path', 'bool', True, 'publish /nmpc/predicted_path', live=True),
    ParamSpec('predicted_path_every', 'int', 5, 'publish the predicted path every k-th control step '
              '[1] (1: every step; each 20-pose Path costs ~0.3-0.6 ms of CPU)', min=1, max=100000,
              live=True),
    ParamSpec('diagnostics_period_s', 'float', 1.0, 'wall-clock period of /diagnostics [s]', min=0.0,
              exclusive_min=True, max=3600.0),
)

NODE_PARAMS: tuple[ParamSpec, ...] = NMPC_PARAMS + MODEL_SPECS + ADAPTER_SPECS

#: rejection reasons per subscription (``rejected_<topic>_<reason>`` counters, all reported from 0)
REJECT_REASONS: dict[str, tuple[str, ...]] = {
    'joint_states': ('non_finite', 'wrong_length', 'unknown_joint', 'missing_joint', 'huge_value',
                     'stale_stamp', 'future_stamp'),
    'base_odom': ('non_finite', 'wrong_frame', 'bad_quaternion', 'huge_value', 'stale_stamp',
                  'future_stamp'),
    'leader_pose': ('non_finite', 'wrong_frame', 'huge_value', 'out_of_order', 'future_stamp', 'stale_stamp'),
    'leader_preview': ('empty', 'too_long', 'non_finite', 'wrong_frame', 'huge_value', 'out_of_order',
                       'future_stamp', 'stale_stamp'),
    'obstacles': ('bad_fields', 'big_endian', 'bad_size', 'non_finite', 'bad_radius', 'bad_id',
                  'wrong_frame', 'huge_value', 'out_of_order', 'future_stamp', 'stale_stamp'),
}


@dataclass(frozen=True, eq=False)
class NodeConfig:
    """Validated node configuration: the controller's config and model, and the adapter settings."""
    nmpc: NmpcConfig
    model: FfsmModel
    base_velocity_source: str
    odom_stamp_tolerance_s: float
    future_tolerance_s: float
    frame_id: str
    base_frame_id: str
    max_abs_position: float
    max_abs_rate: float
    max_preview_poses: int
    drain_max: int
    lockstep_input_wait_s: float
    lockstep_startup_wait_s: float
    publish_predicted_path: bool
    predicted_path_every: int
    diagnostics_period_s: float
    tau_max: np.ndarray          # (n,) [N m]

    @property
    def n(self) -> int:
        return self.model.n


def node_config(values: Mapping[str, Any]) -> NodeConfig:
    """Validate a value dict (from ``declare_and_get`` or a scenario; missing keys take defaults)."""
    values = dict(values)
    values.pop('use_sim_time', None)
    v = validate_params(NODE_PARAMS, values)
    nmpc = config_from_dict({s.name: v[s.name] for s in NMPC_PARAMS})
    model = model_from_params({k: v[k] for k in MODEL_PARAM_NAMES})
    tau_max, *_ = nmpc.joint_limits(model.n)        # names tau_max / theta_max[i] if inconsistent
    for name in ('theta_dot_max',):
        nmpc.per_joint(name, model.n)
    kw = {s.name: v[s.name] for s in ADAPTER_SPECS}
    return NodeConfig(nmpc=nmpc, model=model, tau_max=np.array(tau_max, float), **kw)


def check_values(values: np.ndarray, limit: float) -> str | None:
    """``non_finite`` if any NaN/Inf, ``huge_value`` if any ``|value| > limit``, else None."""
    a = np.asarray(values, float)
    if not np.all(np.isfinite(a)):
        return 'non_finite'
    if a.size and float(np.max(np.abs(a))) > limit:
        return 'huge_value'
    return None


def stamp_reason(stamp_s: float, now_s: float, tolerance_s: float) -> str | None:
    """``future_stamp`` if ``stamp_s`` is later than ``now_s + tolerance_s`` (None otherwise)."""
    if not math.isfinite(stamp_s):
        return 'non_finite'
    return 'future_stamp' if stamp_s > now_s + tolerance_s else None
