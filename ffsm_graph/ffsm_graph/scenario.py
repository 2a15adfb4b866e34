"""Scenario files: one YAML document that describes a whole run (pure; no rclpy).

Schema (every section optional; unknown keys and invalid values raise ``ConfigError`` naming the
dotted key, e.g. ``controller.Np`` or ``leader.dropouts.windows[1]``)::

    name: paper                     # str, used for output names
    description: ...                # str
    model: {...}                    # ffsm_model.model.model_from_dict keys (m0, I0, base_size, mount, links)
    initial_state:
      theta: [..]                   # [rad] joint angles at rest; omit to place the EE on r(0) by IK
      psi0: 0.0                     # [rad] base attitude
      elbow: up | down              # IK branch when theta is omitted
      motion: rest | on_reference   # on_reference: start with the EE moving at the reference velocity
      theta_dot: [..]               # [rad/s] explicit initial joint rates (overrides motion)
    leader:                         # the leader node's parameter names (virtual_leader.params.SECTION_KEYS)
      trajectory: {...}             # -> trajectory_yaml: virtual_leader.trajectories (type circle|paper|ellipse|lissajous|figure_eight|waypoints|csv)
      dropouts: {...}               # -> dropouts_yaml: virtual_leader.dropouts (windows, random, seed)
      preview_n: 40                 # preview_dt (default run.period_s), rate_hz (default 1 / run.period_s),
      noise_std: 0.0                #   noise_seed, frame_id, mode, diagnostics_period_s
                                    # (the nested keys of earlier releases, preview: {n, dt} and
                                    # noise: {std, seed}, are read through virtual_leader.params.LEGACY_KEYS)
    obstacles: [...]                # obstacle_node.motions: [{id, radius, motion: {type, ...}}]; [] for none
    controller: {...}               # ffsm_nmpc_node.config.NMPC_PARAMS names (h, Np, Nc, Q, T, tau_max, ...)
    sim: {...}                      # ffsm_sim.params names (substeps, command_timeout_s, ...)
      model: {...}                  # the PLANT's model where it differs from the controller's
                                    # (model mismatch): the keys of ``model:``, merged over it;
                                    # links by index, each link dict partial ({m: 3.45}); the
                                    # canonical form holds the whole plant model, or {} (= model)
    run:
      mode: lockstep | realtime
      duration_s: 14.0              # [s] of simulated time
      period_s: 0.01                # [s] control period: the simulator's step, the controller's h,
                                    #     the leader's preview spacing unless they say otherwise
      discovery_timeout_s: 20.0     # [s] wall time for every node to appear on the graph
      background_nice: 10           # niceness of the leader, the obstacle node and the recorder (0..19)
    recording:
      topics: []                    # [] = every topic of the graph
      compression: zstd | none
    evaluation:
      settle_s: 1.0                 # [s] the settled metrics start here
      lap_period_s: 0.0             # [s] period of the reference for the second-lap figure; 0 = from the trajectory

``load_scenario(path)`` returns a ``Scenario`` whose sections are validated, canonical dicts
(defaults filled in), and ``Scenario.to_yaml()`` writes it back; the run command copies that
canonical form into the output directory so evaluation and re-runs see exactly what ran.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import yaml

from ffsm_graph import share as _share
from ffsm_model.paramspec import ParamSpec, validate_params
from ffsm_model.errors import ConfigError, closest_key

__all__ = ['Scenario', 'load_scenario', 'scenario_from_dict', 'merge_model', 'SECTIONS', 'RUN_SPECS', 'SCENARIO_DIR',
           'list_scenarios', 'resolve_scenario']

# ros2_ws/scenarios in a checkout, share/ffsm_graph/scenarios in a colcon install (ffsm_graph.share)
SCENARIO_DIR = _share.data_path('scenarios', strict=False)

SECTIONS = ('name', 'description', 'model', 'initial_state', 'leader', 'obstacles', 'controller', 'sim',
            'run', 'recording', 'evaluation')

RUN_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec('mode', 'str', 'lockstep', 'lockstep (deterministic, as fast as the graph goes) or realtime '
              '(paced by the wall clock)', choices=('lockstep', 'realtime')),
    ParamSpec('duration_s', 'float', 14.0, 'simulated duration of the run [s]', min=0.0, exclusive_min=True,
              max=3600.0),
    ParamSpec('period_s', 'float', 0.01, 'control period [s]', min=1e-4, max=1.0),
    ParamSpec('discovery_timeout_s', 'float', 20.0, 'wall time for every node to be discovered [s]',
              min=0.0, exclusive_min=True),
    ParamSpec('background_nice', 'int', 10, 'niceness of the processes off the control path (leader, '
              'obstacle node, recorder): they yield the CPU to the simulator and the controller; 0 = '
              'all equal', min=0, max=19),
)
INITIAL_STATE_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec('theta', 'float_list', [], 'joint angles at rest [rad]; empty: inverse kinematics onto r(0)'),
    ParamSpec('psi0', 'float', 0.0, 'base attitude [rad]'),
    ParamSpec('elbow', 'str', 'up', 'IK branch when theta is empty', choices=('up', 'down')),
    ParamSpec('motion', 'str', 'rest', 'rest: joint rates zero; on_reference: joint rates that give the end '
              'effector the reference velocity at t = 0 (generalized Jacobian, zero momentum)',
              choices=('rest', 'on_reference')),
    ParamSpec('theta_dot', 'float_list', [], 'initial joint rates [rad/s]; overrides motion when given'),
)
RECORDING_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec('topics', 'str_list', [], 'topics to record; empty: every topic of the graph'),
    ParamSpec('compression', 'str', 'zstd', 'MCAP chunk compression', choices=('zstd', 'none')),
)
EVALUATION_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec('settle_s', 'float', 1.0, 'the settled metrics start at this time [s]', min=0.0),
    ParamSpec('lap_period_s', 'float', 0.0, 'period of the reference [s]; 0: from the trajectory', min=0.0),
)


def _mapping(value: Any, where: str) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise ConfigError(where, 'expected a mapping', value)
    return dict(value)


def _prefixed(exc: ConfigError, prefix: str) -> ConfigError:
    if exc.name.startswith(prefix):
        return exc
    msg = str(exc)
    if msg.startswith(exc.name + ': '):
        msg = msg[len(exc.name) + 2:]
    return ConfigError(prefix + exc.name, msg)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. Every section is a canonical dict (plain YAML types, defaults filled)."""
    name: str
    description: str
    model: dict[str, Any]
    initial_state: dict[str, Any]
    leader: dict[str, Any]
    obstacles: list[dict[str, Any]]
    controller: dict[str, Any]
    sim: dict[str, Any]
    run: dict[str, Any]
    recording: dict[str, Any]
    evaluation: dict[str, Any]
    source: str = ''
    base_dir: str = field(default='', compare=False)

    def to_dict(self) -> dict[str, Any]:
        return {k: copy.deepcopy(getattr(self, k)) for k in SECTIONS}

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=None)

    def with_overrides(self, **run: Any) -> 'Scenario':
        """A copy with ``run`` keys replaced (``mode``, ``duration_s``), re-validated."""
        d = self.to_dict()
        d['run'].update({k: v for k, v in run.items() if v is not None})
        return scenario_from_dict(d, source=self.source, base_dir=self.base_dir)

    # ---- derived quantities used by the runner and evaluation
    @property
    def plant_model(self) -> dict[str, Any]:
        """The simulator's model dict: ``sim.model`` when the scenario sets a mismatch, else ``model``."""
        return copy.deepcopy(self.sim.get('model') or self.model)

    @property
    def period_s(self) -> float:
        return float(self.run['period_s'])

    def lap_period_s(self) -> float:
        """Period of the reference [s] (0 if it is not periodic)."""
        if self.evaluation['lap_period_s'] > 0:
            return float(self.evaluation['lap_period_s'])
        tr = self.leader.get('trajectory', {})
        kind = tr.get('type', 'circle')
        if kind in ('circle', 'paper', 'ellipse', 'figure_eight'):
            omega = abs(float(tr.get('omega', 1.0)))
            return 2 * math.pi / omega if omega > 0 else 0.0
        return 0.0


def _validate_leader(d: Any, base_dir: str | Path) -> dict[str, Any]:
    from virtual_leader.params import canonical_section, to_params
    d = _mapping(d, 'leader')
    to_params(d, where='leader', base_dir=base_dir or None)      # validates every key (errors name leader.<key>)
    return canonical_section(d)       # the node's parameter names (legacy keys rewritten, values as given)


def _validate_obstacles(d: Any) -> list[dict[str, Any]]:
    from obstacle_node.motions import obstacles_to_list
    if d is None:
        return []
    return obstacles_to_list(d, where='obstacles')


def _validate_controller(d: Any, period_s: float) -> dict[str, Any]:
    from ffsm_nmpc_node.config import NMPC_PARAMS, config_from_dict
    d = _mapping(d, 'controller')
    d.setdefault('h', period_s)
    config_from_dict(d, prefix='controller.')          # cross-field checks (Nc <= Np, d_uf < d_sr < d_if)
    values = validate_params(NMPC_PARAMS, d, prefix='controller.')
    if abs(values['h'] - period_s) > 1e-12:
        raise ConfigError('controller.h', f'must equal run.period_s ({period_s}) in this release', values['h'])
    return values


def merge_model(base: Mapping[str, Any], override: Any, where: str = 'sim.model') -> dict[str, Any]:
    """``override`` (a partial model dict) merged over the canonical model dict ``base``: top-level
    keys replace, ``links`` merge by index (a partial link dict replaces only the keys it gives; a
    longer list adds links, which must then be complete). Validated; errors name ``<where>.<key>``."""
    from ffsm_model.model import model_from_dict, model_to_dict
    over = _mapping(override, where)
    out = copy.deepcopy(dict(base))
    for k, v in over.items():
        if k != 'links':
            out[k] = v
            continue
        if isinstance(v, (str, bytes)) or not isinstance(v, (list, tuple)) or not v:
            raise ConfigError(f'{where}.links', 'expected a non-empty list of partial link mappings', v)
        links = [dict(lk) for lk in out.get('links', [])]
        for i, lk in enumerate(v):
            if not isinstance(lk, Mapping):
                raise ConfigError(f'{where}.links[{i}]', 'expected a mapping with some of a, b, m, I', lk)
            if i < len(links):
                links[i].update(lk)
            else:
                links.append(dict(lk))
        out['links'] = links
    try:
        return model_to_dict(model_from_dict(out))
    except ConfigError as exc:
        name = exc.name[len('model.'):] if exc.name.startswith('model.') else exc.name
        msg = str(exc)
        msg = msg[len(exc.name) + 2:] if msg.startswith(exc.name + ': ') else msg
        raise ConfigError(f'{where}.{name}', msg) from None


def _validate_sim(d: Any, model: Mapping[str, Any]) -> dict[str, Any]:
    from ffsm_graph.scenario_params import sim_scenario_specs
    d = _mapping(d, 'sim')
    plant = d.pop('model', None)
    values = validate_params(sim_scenario_specs(), d, prefix='sim.')
    merged = merge_model(model, plant) if plant else {}
    if merged and merged['links'] and len(merged['links']) != len(model['links']):
        raise ConfigError('sim.model.links', f'the plant needs the controller model\'s {len(model["links"])} '
                          f'links, got {len(merged["links"])}')
    values['model'] = {} if merged == dict(model) else merged
    return values


def _check_against_model(controller: dict[str, Any], sim: dict[str, Any], n: int) -> None:
    """The per-joint lists must fit the model (the nodes check the same at start: fail here first)."""
    from ffsm_nmpc_node.config import config_from_dict
    cfg = config_from_dict(controller, prefix='controller.')
    try:
        cfg.joint_limits(n)
        cfg.per_joint('theta_dot_max', n)
    except ConfigError as exc:
        raise _prefixed(exc, 'controller.') from None
    if sim['tau_max'] and len(sim['tau_max']) not in (1, n):
        raise ConfigError('sim.tau_max', f'needs 1 or {n} values', sim['tau_max'])
    wait = sim['lockstep_wait_for']
    if len(set(wait)) != len(wait):
        raise ConfigError('sim.lockstep_wait_for', 'duplicate entries', wait)


def scenario_from_dict(d: Mapping[str, Any], source: str = '', base_dir: str | Path = '') -> Scenario:
    """Validate a scenario dict (as loaded from YAML) into a :class:`Scenario`."""
    if not isinstance(d, Mapping):
        raise ConfigError('scenario', 'expected a YAML mapping at the top level', d)
    for k in d:
        if k not in SECTIONS:
            raise ConfigError(str(k), f'unknown scenario key{closest_key(k, SECTIONS)}; known: ' + ', '.join(SECTIONS))
    name = d.get('name', Path(source).stem if source else 'scenario')
    if not isinstance(name, str) or not name or any(c in name for c in '/\\ '):
        raise ConfigError('name', 'expected a non-empty string without spaces or slashes', name)
    description = d.get('description', '')
    if not isinstance(description, str):
        raise ConfigError('description', 'expected a string', description)

    from ffsm_model.model import model_from_dict, model_to_dict
    model = model_from_dict(_mapping(d.get('model'), 'model'))
    run = validate_params(RUN_SPECS, _mapping(d.get('run'), 'run'), prefix='run.')
    init = validate_params(INITIAL_STATE_SPECS, _mapping(d.get('initial_state'), 'initial_state'),
                           prefix='initial_state.')
    if init['theta'] and len(init['theta']) != model.n:
        raise ConfigError('initial_state.theta', f'needs {model.n} values (one per joint)', init['theta'])
    if init['theta_dot'] and len(init['theta_dot']) != model.n:
        raise ConfigError('initial_state.theta_dot', f'needs {model.n} values (one per joint)', init['theta_dot'])
    recording = validate_params(RECORDING_SPECS, _mapping(d.get('recording'), 'recording'), prefix='recording.')
    evaluation = validate_params(EVALUATION_SPECS, _mapping(d.get('evaluation'), 'evaluation'),
                                 prefix='evaluation.')
    leader = _validate_leader(d.get('leader'), base_dir)
    obstacles = _validate_obstacles(d.get('obstacles'))
    controller = _validate_controller(d.get('controller'), run['period_s'])
    model_d = model_to_dict(model)
    sim = _validate_sim(d.get('sim'), model_d)
    _check_against_model(controller, sim, model.n)
    return Scenario(name=name, description=description, model=model_d, initial_state=init,
                    leader=leader, obstacles=obstacles, controller=controller, sim=sim, run=run,
                    recording=recording, evaluation=evaluation, source=str(source), base_dir=str(base_dir))


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario YAML file; errors name the file and the key."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError('scenario', f'cannot read {path}: {exc.strerror}') from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError('scenario', f'{path} is not valid YAML: {exc}') from None
    return scenario_from_dict(data or {}, source=str(path), base_dir=path.parent)


def list_scenarios() -> list[Path]:
    """The scenario files shipped in ros2_ws/scenarios/ (share/ffsm_graph/scenarios/ when installed)."""
    return sorted(SCENARIO_DIR.glob('*.yaml'))


def resolve_scenario(name_or_path: str | Path) -> Path:
    """A path as given, or the name of a shipped scenario (``paper`` -> ros2_ws/scenarios/paper.yaml)."""
    p = Path(name_or_path)
    if p.exists():
        return p
    cand = SCENARIO_DIR / (str(name_or_path) + ('' if str(name_or_path).endswith('.yaml') else '.yaml'))
    if cand.exists():
        return cand
    raise ConfigError('scenario', f'no such file {p} and no shipped scenario of that name; shipped: '
                      + ', '.join(s.stem for s in list_scenarios()))
