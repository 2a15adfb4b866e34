"""Parameters of the obstacle node (pure): ROS parameter table, scenario <-> parameter mapping.

ROS parameters cannot hold a list of mappings, so the obstacles are one *YAML string* parameter
holding the scenario's ``obstacles`` list verbatim (JSON text, which is YAML too)::

    mode            str    auto | lockstep | realtime     (auto = lockstep iff use_sim_time)
    rate_hz         float  realtime publish rate [Hz] (lockstep: one message per /clock tick)
    markers_rate_hz float  rate of /obstacles/markers in time of the node's clock [Hz]
    frame_id        str    frame of the published states
    obstacles_yaml  str    the obstacles list, e.g. '[{"radius": 0.1, "motion": {"type": "paper"}}]'
                           ('' = the paper's single obstacle, '[]' = none)
    diagnostics_period_s float  wall-clock period of /diagnostics [s]
    realtime_start_topic str    realtime: start at the common instant received here (ffsm_interfaces.startgate; '' = at once)
    realtime_phase_s     float  realtime: tick this long after the common instant (./ffsm run: half a period) [s]

Scenario section (``obstacles:`` is the list; the node settings sit beside it under ``obstacle_node:``)::

    obstacles:
      - {id: 0, radius: 0.1, motion: {type: paper, start: [-2.0, 0.5], velocity: [0.4, 0.0]}}
    obstacle_node: {rate_hz: 100.0, markers_rate_hz: 10.0}

``to_params(obstacles, node_section)`` validates (errors name ``obstacles[i].<key>`` /
``obstacle_node.<key>``) and returns the parameter dict; ``from_params(params)`` returns
``(obstacles, node_section)`` in canonical form.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ffsm_model.paramspec import ParamSpec, dump_yaml_param, parse_yaml_param, validate_params
from ffsm_interfaces.topics import WORLD_FRAME
from ffsm_model.errors import ConfigError, closest_key
from obstacle_node.motions import Obstacle, obstacle_states, obstacles_from_list, obstacles_to_list

__all__ = ['OBSTACLE_NODE_SPECS', 'ObstacleNodeConfig', 'obstacle_config', 'to_params', 'from_params',
           'ObstacleCore']

OBSTACLE_NODE_SPECS = (
    ParamSpec('mode', 'str', 'auto', 'lockstep (react to /clock) or realtime (wall timer); auto = lockstep '
              'iff use_sim_time', choices=('auto', 'lockstep', 'realtime')),
    ParamSpec('rate_hz', 'float', 100.0, 'realtime publish rate [Hz]', min=0.0, exclusive_min=True, max=10000.0),
    ParamSpec('markers_rate_hz', 'float', 10.0, 'rate of the marker array [Hz]', min=0.0, exclusive_min=True),
    ParamSpec('frame_id', 'str', WORLD_FRAME, 'frame of the published states'),
    ParamSpec('obstacles_yaml', 'str', '', "obstacle list as YAML/JSON text ('' = the paper obstacle)"),
    ParamSpec('diagnostics_period_s', 'float', 1.0, 'wall-clock period of /diagnostics [s]', min=0.0,
              exclusive_min=True),
    ParamSpec('realtime_start_topic', 'str', '', "realtime: hold the first tick until the common start instant arrives on this topic (std_msgs/Header, stamp = the instant, latched; ffsm_interfaces.startgate) and start at it; '' = start at once"),
    ParamSpec('realtime_phase_s', 'float', 0.0, 'realtime, with realtime_start_topic: the first tick, and the '
              'period with it, this long after the common start instant [s] (the trajectory time still counts '
              'from the instant). ./ffsm run sets half the control period: these messages then go out between '
              "the simulator's states, off the control path", min=0.0, max=1.0),
)
_NODE_KEYS = ('mode', 'rate_hz', 'markers_rate_hz', 'frame_id', 'diagnostics_period_s')


@dataclass(frozen=True, eq=False)
class ObstacleNodeConfig:
    mode: str
    rate_hz: float
    markers_rate_hz: float
    frame_id: str
    diagnostics_period_s: float
    obstacles: tuple[Obstacle, ...]
    obstacles_list: list


def to_params(obstacles: Any = None, node_section: Mapping[str, Any] | None = None,
              where: str = 'obstacles', node_where: str = 'obstacle_node') -> dict[str, Any]:
    """Scenario obstacles list (+ node settings) -> ROS parameter dict (validated)."""
    lst = obstacles_to_list(obstacles, where)
    sec = dict(node_section or {})
    for key in sec:
        if key not in _NODE_KEYS:
            raise ConfigError(f'{node_where}.{key}', f'unknown key{closest_key(key, _NODE_KEYS)}; known: ' + ', '.join(_NODE_KEYS))
    sec['obstacles_yaml'] = dump_yaml_param(lst)
    return validate_params(OBSTACLE_NODE_SPECS, sec, prefix=node_where + '.')


def obstacle_config(params: Mapping[str, Any]) -> ObstacleNodeConfig:
    """Parameter dict -> config; errors name the parameter (``obstacles_yaml[0].radius``)."""
    p = validate_params(OBSTACLE_NODE_SPECS, dict(params))
    raw = parse_yaml_param('obstacles_yaml', p['obstacles_yaml'])
    lst = obstacles_to_list(raw, 'obstacles_yaml')
    obs = tuple(obstacles_from_list(lst, 'obstacles_yaml'))
    return ObstacleNodeConfig(p['mode'], p['rate_hz'], p['markers_rate_hz'], p['frame_id'],
                              p['diagnostics_period_s'], obs, lst)


def from_params(params: Mapping[str, Any]) -> tuple[list, dict[str, Any]]:
    """Inverse of :func:`to_params`: (canonical obstacles list, node section)."""
    c = obstacle_config(params)
    return c.obstacles_list, {'mode': c.mode, 'rate_hz': c.rate_hz, 'markers_rate_hz': c.markers_rate_hz,
                              'frame_id': c.frame_id, 'diagnostics_period_s': c.diagnostics_period_s}


class ObstacleCore:
    """Tick -> obstacle states (pure). ``markers_due`` is true on the first tick of each marker slot
    ``floor(tau * markers_rate_hz + 1e-6)``."""

    def __init__(self, cfg: ObstacleNodeConfig) -> None:
        self.cfg = cfg
        self._last_marker_slot: int | None = None
        self.counters = {'ticks': 0, 'published': 0}

    def tick(self, t_ns: int, epoch_ns: int = 0) -> tuple[np.ndarray, np.ndarray, bool]:
        """States (m, 5) [x, y, vx, vy, radius], ids (m,), markers_due, at ROS time t_ns [ns]."""
        tau = (int(t_ns) - int(epoch_ns)) * 1e-9
        states, ids = obstacle_states(self.cfg.obstacles, tau)
        slot = int(np.floor(tau * self.cfg.markers_rate_hz + 1e-6))
        due = slot != self._last_marker_slot
        self._last_marker_slot = slot
        self.counters['ticks'] += 1
        self.counters['published'] += 1
        return states, ids, due
