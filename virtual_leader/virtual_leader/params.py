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
    realtime_phase_s     float  realtime: tick this long after the common instant (./ffsm run: half a period) [s]

The scenario section (``leader:``) uses the node's parameter names; a structured ``*_yaml``
parameter is written as the structure itself under the name without ``_yaml``::

    rate_hz: 100.0
    preview_n: 40
    preview_dt: 0.01
    frame_id: world
    mode: auto
    trajectory: {type: circle, center: [0, 0], radius: 1.0, omega: 1.0, phase: 0.0}   # -> trajectory_yaml
    dropouts: {windows: [[5.0, 7.0]], random: {model: bernoulli, p: 0.05}, seed: 0}   # -> dropouts_yaml
    noise_std: 0.0
    noise_seed: 0

The nested keys of earlier releases (``preview: {n, dt}``, ``noise: {std, seed}``) stay accepted:
:data:`LEGACY_KEYS` is the one table that maps them to the node's names, and an error names the key
as it was written (``leader.preview.n``).

``to_params(section)`` validates it (ConfigError naming ``leader.<key>``) and returns the parameter
dict; ``from_params(params)`` is its inverse (returns the canonical section, defaults filled in);
``canonical_section(section)`` rewrites the legacy keys only.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ffsm_model.paramspec import ParamSpec, dump_yaml_param, parse_yaml_param, validate_params
from ffsm_interfaces.topics import WORLD_FRAME
from ffsm_model.errors import ConfigError, closest_key
from virtual_leader.dropouts import (DropoutSchedule, dropouts_from_dict, dropouts_to_dict,
                                     noise_offsets)
from virtual_leader.trajectories import Trajectory, trajectory_from_dict, trajectory_to_dict

__all__ = ['LEADER_SPECS', 'LeaderConfig', 'leader_config', 'to_params', 'from_params', 'canonical_section',
           'SECTION_KEYS', 'LEGACY_KEYS', 'MODES', 'LeaderCore', 'LeaderTick']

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
    ParamSpec('realtime_phase_s', 'float', 0.0, 'realtime, with realtime_start_topic: the first tick, and the '
              'period with it, this long after the common start instant [s] (the trajectory time still counts '
              'from the instant). ./ffsm run sets half the control period: these messages then go out between '
              "the simulator's states, off the control path", min=0.0, max=1.0),
)

#: structured parameters: scenario key -> the string parameter that carries it
_STRUCTURED = {'trajectory': 'trajectory_yaml', 'dropouts': 'dropouts_yaml'}
#: the keys a scenario's ``leader:`` section takes: node parameter names (``realtime_start_topic`` and
#: ``realtime_phase_s`` are the launcher's), the structured ones without ``_yaml``
SECTION_KEYS: tuple[str, ...] = tuple(
    {v: k for k, v in _STRUCTURED.items()}.get(s.name, s.name) for s in LEADER_SPECS
    if s.name not in ('realtime_start_topic', 'realtime_phase_s'))
#: the one table of the scenario keys of earlier releases: (old section, old key) -> node parameter
LEGACY_KEYS: dict[tuple[str, str], str] = {
    ('preview', 'n'): 'preview_n', ('preview', 'dt'): 'preview_dt',
    ('noise', 'std'): 'noise_std', ('noise', 'seed'): 'noise_seed',
}
_LEGACY_SECTIONS = {old: tuple(k for (sec, k) in LEGACY_KEYS if sec == old) for (old, _) in LEGACY_KEYS}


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


def _canonical(section: Mapping[str, Any] | None, where: str) -> tuple[dict[str, Any], dict[str, str]]:
    """(section in node keys, {node key: the key as written, for errors})."""
    if section is not None and not isinstance(section, Mapping):
        raise ConfigError(where, 'expected a mapping', section)
    out: dict[str, Any] = {}
    written: dict[str, str] = {}
    for key, value in (section or {}).items():
        if key in _LEGACY_SECTIONS:
            value = {} if value is None else value
            if not isinstance(value, Mapping):
                raise ConfigError(f'{where}.{key}', 'expected a mapping with ' + ' and '.join(_LEGACY_SECTIONS[key])
                                  + f' (or give {", ".join(LEGACY_KEYS[(key, k)] for k in _LEGACY_SECTIONS[key])})',
                                  value)
            for sub, v in value.items():
                if (key, sub) not in LEGACY_KEYS:
                    raise ConfigError(f'{where}.{key}.{sub}', f'unknown key{closest_key(sub, _LEGACY_SECTIONS[key])}; '
                                      'known: ' + ', '.join(sorted(_LEGACY_SECTIONS[key])))
                new = LEGACY_KEYS[(key, sub)]
                if new in out:
                    raise ConfigError(f'{where}.{key}.{sub}', f'given twice (also as {where}.{written[new]})')
                out[new], written[new] = v, f'{key}.{sub}'
            continue
        if key not in SECTION_KEYS:
            hint = closest_key(key, SECTION_KEYS + tuple(f'{a}.{b}' for a, b in LEGACY_KEYS))
            raise ConfigError(f'{where}.{key}', f'unknown key{hint}; known: ' + ', '.join(SECTION_KEYS))
        if key in out:
            raise ConfigError(f'{where}.{key}', f'given twice (also as {where}.{written[key]})')
        out[key], written[key] = value, key
    return out, written


def canonical_section(section: Mapping[str, Any] | None, where: str = 'leader') -> dict[str, Any]:
    """A scenario ``leader`` section with the legacy keys (:data:`LEGACY_KEYS`) rewritten to the node's
    parameter names; values untouched. Unknown keys raise ConfigError naming ``<where>.<key>`` and
    suggesting the closest valid key."""
    return _canonical(section, where)[0]


def to_params(section: Mapping[str, Any] | None, where: str = 'leader',
              base_dir: str | Path | None = None) -> dict[str, Any]:
    """Scenario ``leader`` section -> ROS parameter dict (validated; errors name ``<where>.<key>``).

    A relative CSV trajectory file is made absolute against ``base_dir`` (the scenario's folder).
    """
    s, written = _canonical(section, where)
    traj = s.get('trajectory')
    if isinstance(traj, Mapping):
        traj = dict(traj)
        if (traj.get('type') == 'csv' and isinstance(traj.get('file'), str) and base_dir is not None
                and not Path(traj['file']).is_absolute()):
            traj['file'] = str((Path(base_dir) / traj['file']).resolve())
    flat = {k: v for k, v in s.items() if k not in _STRUCTURED}
    flat['trajectory_yaml'] = dump_yaml_param(trajectory_to_dict(traj, f'{where}.trajectory'))
    flat['dropouts_yaml'] = dump_yaml_param(dropouts_to_dict(s.get('dropouts'), f'{where}.dropouts'))
    try:
        return validate_params(LEADER_SPECS, flat)
    except ConfigError as exc:
        raise ConfigError(f'{where}.{written.get(exc.name, exc.name)}', str(exc).split(': ', 1)[1]) from None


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
    return {'rate_hz': c.rate_hz, 'preview_n': c.preview_n, 'preview_dt': c.preview_dt, 'frame_id': c.frame_id,
            'mode': c.mode, 'trajectory': c.trajectory_dict, 'dropouts': c.dropouts_dict,
            'noise_std': c.noise_std, 'noise_seed': c.noise_seed,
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
