"""Parameters of the virtual leader node (pure): ROS parameter table, scenario <-> parameter mapping.

ROS parameters cannot hold nested mappings, so the node takes flat scalars plus two *YAML string*
parameters that hold the scenario's nested sections verbatim (JSON text, which is YAML too)::

    mode            str    auto | lockstep | realtime     (auto = lockstep iff use_sim_time)
    rate_hz         float  publish rate of pose + preview [Hz]
    preview_n       int    number of preview poses N
    preview_dt      float  spacing of the preview poses [s]
    frame_id        str    frame of the published poses
    noise_std       float  measurement noise std dev on each published coordinate [m]
    noise_seed      int    seed of the noise
    trajectory_yaml str    the scenario's leader.trajectory mapping, e.g. '{"type": "circle", "radius": 1.0}'
    dropouts_yaml   str    the scenario's leader.dropouts mapping, e.g. '{"windows": [[5.0, 7.0]]}'
    diagnostics_period_s float  wall-clock period of /diagnostics [s]
    realtime_start_topic str    realtime: start at the common instant received here (ffsm_interfaces.startgate; '' = at once)

The scenario section (``leader:``) this maps from and back to::

    rate_hz: 100.0
    preview: {n: 40, dt: 0.01}
    frame_id: world
    mode: auto
    trajectory: {type: circle, center: [0, 0], radius: 1.0, omega: 1.0, phase: 0.0}
    dropouts: {windows: [[5.0, 7.0]], random: {model: bernoulli, p: 0.05}, seed: 0}
    noise: {std: 0.0, seed: 0}

``to_params(section)`` validates it (ConfigError naming ``leader.<key>``) and returns the parameter
dict; ``from_params(params)`` is its inverse (returns the canonical section, defaults filled in).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml

from ffsm_model.paramspec import ParamSpec, validate_params
from ffsm_interfaces.topics import WORLD_FRAME
from ffsm_model.errors import ConfigError
from virtual_leader.dropouts import (NOISE_SPECS, DropoutSchedule, dropouts_from_dict, dropouts_to_dict,
                                     noise_offsets)
from virtual_leader.trajectories import Trajectory, trajectory_from_dict, trajectory_to_dict

__all__ = ['LEADER_SPECS', 'LeaderConfig', 'leader_config', 'to_params', 'from_params', 'parse_yaml_param',
           'MODES', 'LeaderCore', 'LeaderTick']

MODES = ('auto', 'lockstep', 'realtime')

LEADER_SPECS = (
    ParamSpec('mode', 'str', 'auto', 'lockstep (react to /clock) or realtime (wall timer); auto = lockstep '
              'iff use_sim_time', choices=MODES),
    ParamSpec('rate_hz', 'float', 100.0, 'publish rate of pose and preview [Hz]', min=0.0, exclusive_min=True,
              max=10000.0),
    ParamSpec('preview_n', 'int', 40, 'number of preview poses N', min=1, max=100000),
    ParamSpec('preview_dt', 'float', 0.01, 'spacing of the preview poses [s]', min=0.0, exclusive_min=True),
    ParamSpec('frame_id', 'str', WORLD_FRAME, 'frame of the published poses'),
    ParamSpec('noise_std', 'float', 0.0, 'measurement noise std dev on each published coordinate [m]', min=0.0),
    ParamSpec('noise_seed', 'int', 0, 'seed of the measurement noise', min=0),
    ParamSpec('trajectory_yaml', 'str', '{}', 'trajectory mapping as YAML/JSON text ({} = the paper circle)'),
    ParamSpec('dropouts_yaml', 'str', '{}', 'dropout mapping as YAML/JSON text ({} = no dropouts)'),
    ParamSpec('diagnostics_period_s', 'float', 1.0, 'wall-clock period of /diagnostics [s]', min=0.0,
              exclusive_min=True),
    ParamSpec('realtime_start_topic', 'str', '', "realtime: hold the first tick until the common start instant arrives on this topic (std_msgs/Header, stamp = the instant, latched; ffsm_interfaces.startgate) and start at it; '' = start at once"),
)

_SECTION_KEYS = ('rate_hz', 'preview', 'frame_id', 'mode', 'trajectory', 'dropouts', 'noise',
                 'diagnostics_period_s')


@dataclass(frozen=True, eq=False)
class LeaderConfig:
    """Everything the leader node needs, validated."""
    mode: str
    rate_hz: float
    preview_n: int
    preview_dt: float
    frame_id: str
    noise_std: float
    noise_seed: int
    diagnostics_period_s: float
    trajectory: Trajectory
    dropouts: DropoutSchedule
    trajectory_dict: dict
    dropouts_dict: dict


def parse_yaml_param(name: str, text: str) -> Any:
    """Parse a YAML-string parameter; ConfigError naming ``name`` if it is not valid YAML."""
    try:
        value = yaml.safe_load(text) if text.strip() else None
    except yaml.YAMLError as exc:
        raise ConfigError(name, f'not valid YAML: {exc}', text) from None
    return value


def _dump(value: Any) -> str:
    return json.dumps(value, separators=(', ', ': '))


def to_params(section: Mapping[str, Any] | None, where: str = 'leader',
              base_dir: str | Path | None = None) -> dict[str, Any]:
    """Scenario ``leader`` section -> ROS parameter dict (validated; errors name ``<where>.<key>``).

    A relative CSV trajectory file is made absolute against ``base_dir`` (the scenario's folder).
    """
    s = dict(section or {})
    for key in s:
        if key not in _SECTION_KEYS:
            raise ConfigError(f'{where}.{key}', 'unknown key; known: ' + ', '.join(_SECTION_KEYS))
    traj = s.get('trajectory')
    if isinstance(traj, Mapping):
        traj = dict(traj)
        if (traj.get('type') == 'csv' and isinstance(traj.get('file'), str) and base_dir is not None
                and not Path(traj['file']).is_absolute()):
            traj['file'] = str((Path(base_dir) / traj['file']).resolve())
    traj_c = trajectory_to_dict(traj, f'{where}.trajectory')
    drop_c = dropouts_to_dict(s.get('dropouts'), f'{where}.dropouts')
    preview = s.get('preview') or {}
    if not isinstance(preview, Mapping):
        raise ConfigError(f'{where}.preview', 'expected a mapping with n and dt', preview)
    for key in preview:
        if key not in ('n', 'dt'):
            raise ConfigError(f'{where}.preview.{key}', 'unknown key; known: dt, n')
    noise = s.get('noise') or {}
    if not isinstance(noise, Mapping):
        raise ConfigError(f'{where}.noise', 'expected a mapping with std and seed', noise)
    noise_c = validate_params(NOISE_SPECS, dict(noise), prefix=f'{where}.noise.')
    flat = {'rate_hz': s.get('rate_hz', 100.0), 'preview_n': preview.get('n', 40),
            'preview_dt': preview.get('dt', 0.01), 'frame_id': s.get('frame_id', WORLD_FRAME),
            'mode': s.get('mode', 'auto'), 'noise_std': noise_c['std'], 'noise_seed': noise_c['seed'],
            'trajectory_yaml': _dump(traj_c), 'dropouts_yaml': _dump(drop_c),
            'diagnostics_period_s': s.get('diagnostics_period_s', 1.0)}
    names = {'preview_n': 'preview.n', 'preview_dt': 'preview.dt'}
    try:
        return validate_params(LEADER_SPECS, flat)
    except ConfigError as exc:
        raise ConfigError(f'{where}.{names.get(exc.name, exc.name)}', str(exc).split(': ', 1)[1]) from None


def leader_config(params: Mapping[str, Any]) -> LeaderConfig:
    """Validated parameter dict (as from ``declare_and_get``) -> LeaderConfig; errors name the parameter
    (``trajectory_yaml.radius`` for a key inside a YAML parameter)."""
    p = validate_params(LEADER_SPECS, dict(params))
    traj_d = parse_yaml_param('trajectory_yaml', p['trajectory_yaml'])
    drop_d = parse_yaml_param('dropouts_yaml', p['dropouts_yaml'])
    traj = trajectory_from_dict(traj_d, 'trajectory_yaml')
    traj_c = trajectory_to_dict(traj_d, 'trajectory_yaml')
    drop_c = dropouts_to_dict(drop_d, 'dropouts_yaml')
    return LeaderConfig(mode=p['mode'], rate_hz=p['rate_hz'], preview_n=p['preview_n'],
                        preview_dt=p['preview_dt'], frame_id=p['frame_id'], noise_std=p['noise_std'],
                        noise_seed=p['noise_seed'], diagnostics_period_s=p['diagnostics_period_s'],
                        trajectory=traj, dropouts=dropouts_from_dict(drop_c, 'dropouts_yaml'),
                        trajectory_dict=traj_c, dropouts_dict=drop_c)


def from_params(params: Mapping[str, Any]) -> dict[str, Any]:
    """ROS parameter dict -> canonical scenario ``leader`` section (inverse of :func:`to_params`)."""
    c = leader_config(params)
    return {'rate_hz': c.rate_hz, 'preview': {'n': c.preview_n, 'dt': c.preview_dt}, 'frame_id': c.frame_id,
            'mode': c.mode, 'trajectory': c.trajectory_dict, 'dropouts': c.dropouts_dict,
            'noise': {'std': c.noise_std, 'seed': c.noise_seed},
            'diagnostics_period_s': c.diagnostics_period_s}


# ------------------------------------------------------------------------------------ per-tick plan
@dataclass(frozen=True, eq=False)
class LeaderTick:
    """What the leader publishes at one tick (pure result of :meth:`LeaderCore.tick`).

    Attributes:
        t_ns: ROS time of the tick [ns]; tau: trajectory time (t - epoch) [s].
        slot: publish-slot index (the tick index of the dropout and noise decisions).
        new_slot: first tick of its slot (pose + preview are due).
        link_up, reason: dropout decision ('' / 'window' / 'random').
        publish: new_slot and link_up: pose and preview are published.
        position, velocity: (2,) true reference [m, m/s]; pose: (2,) published (noisy) position [m].
        preview_ns: (N,) stamps [ns]; preview: (N, 2) published (noisy) positions [m].
        truth: ground-truth row in GROUND_TRUTH_FIELDS order.
    """
    t_ns: int
    tau: float
    slot: int
    new_slot: bool
    link_up: bool
    reason: str
    publish: bool
    position: Any
    velocity: Any
    pose: Any
    preview_ns: Any
    preview: Any
    truth: tuple[float, ...]


class LeaderCore:
    """The leader's logic without ROS: tick -> what to publish (see docs/leader_obstacles.md).

    In lockstep the slot of a tick is ``floor(tau * rate_hz + 1e-6)`` (a pure function of the sim
    time) and pose/preview are due on the first tick of each slot; in realtime every timer tick is a
    slot and the caller passes its counter. Counters: ``ticks``, ``published``, ``dropped_window``,
    ``dropped_random`` (due messages withheld).
    """

    def __init__(self, cfg: LeaderConfig) -> None:
        self.cfg = cfg
        self._last_slot: int | None = None
        self._dt_ns = int(round(cfg.preview_dt * 1e9))
        self.counters = {'ticks': 0, 'published': 0, 'dropped_window': 0, 'dropped_random': 0}

    def tick(self, t_ns: int, epoch_ns: int = 0, slot: int | None = None) -> LeaderTick:
        cfg = self.cfg
        tau = (int(t_ns) - int(epoch_ns)) * 1e-9
        if slot is None:
            slot = int(np.floor(tau * cfg.rate_hz + 1e-6))
        new_slot = slot != self._last_slot
        self._last_slot = slot
        dec = cfg.dropouts.decide(slot, tau)
        publish = new_slot and dec.link_up
        n = cfg.preview_n
        times = tau + cfg.preview_dt * np.arange(0, n + 1)
        xy = cfg.trajectory.position(times)                    # (N+1, 2): now and the preview
        vel = cfg.trajectory.velocity(tau)
        noisy = xy + noise_offsets(cfg.noise_seed, slot, cfg.noise_std, xy.shape) if publish else xy
        self.counters['ticks'] += 1
        if publish:
            self.counters['published'] += 1
        elif new_slot:
            self.counters['dropped_' + dec.reason] += 1
        truth = (t_ns * 1e-9, float(xy[0, 0]), float(xy[0, 1]), float(vel[0]), float(vel[1]),
                 1.0 if dec.link_up else 0.0, 1.0 if publish else 0.0)
        preview_ns = int(t_ns) + self._dt_ns * np.arange(1, n + 1, dtype=np.int64)
        return LeaderTick(int(t_ns), tau, slot, new_slot, dec.link_up, dec.reason, publish, xy[0], vel,
                          noisy[0], preview_ns, noisy[1:], truth)
