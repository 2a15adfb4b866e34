"""Table-driven validation: every scenario key and every node parameter, given an invalid value,
raises ``ConfigError`` whose ``name`` is that key.

Scenario cases change one value in a copy of ros2_ws/scenarios/paper.yaml and call
``scenario_from_dict``; the expected name is the dotted key (``controller.Np``, ``sim.tau_max[0]``).
Node cases call each node's ``validate_params`` table *and* its config builder (``sim_config``,
``leader_config``, ``obstacle_config``, ``node_config``, the recorder's ``config_from_values``),
expected name = the parameter (``tau_max``, ``link_a[0]``).

The invalid values are generated from each ``ParamSpec`` (wrong type, NaN, Inf, below min, above
max, bad enum, wrong list length, bad list element) plus an unknown key per section, and a
hand-written table of cross-field rules (list lengths vs the number of links, Nc <= Np, ...).
"""
from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import pytest
import yaml

from ffsm_model.paramspec import ParamSpec, validate_params
from ffsm_graph.scenario import (EVALUATION_SPECS, INITIAL_STATE_SPECS, RECORDING_SPECS, RUN_SPECS,
                                 SCENARIO_DIR, scenario_from_dict)
from ffsm_model.errors import ConfigError

PAPER = yaml.safe_load((SCENARIO_DIR / 'paper.yaml').read_text())
NAN, INF = math.nan, math.inf


def invalid_values(spec: ParamSpec) -> list[tuple[str, Any, str]]:
    """``(case, value, name suffix)`` for every way ``spec`` can be violated ('' = the key itself)."""
    t = spec.type
    out: list[tuple[str, Any, str]] = []
    if t == 'bool':
        return [('type', 'yes', ''), ('int', 1, '')]
    if t == 'str':
        out.append(('type', 5, ''))
        if spec.choices:
            out.append(('enum', 'no_such_choice', ''))
        return out
    if t in ('int', 'float'):
        out += [('type', 'x', ''), ('nan', NAN, ''), ('list', [1.0], '')]
        if not spec.allow_inf:
            out.append(('inf', INF, ''))
        if t == 'int':
            out.append(('fraction', 1.5, ''))
        if spec.min is not None:
            out.append(('below_min', spec.min if spec.exclusive_min else spec.min - 1, ''))
        if spec.max is not None:
            out.append(('above_max', spec.max * 2 + 1, ''))
        return out
    # lists
    out.append(('type', 'x', ''))
    if spec.min_len:
        out.append(('too_short', [], ''))
    if spec.max_len is not None:
        good = spec.choices[0] if spec.choices else (spec.min if spec.min is not None else 0) + 1
        out.append(('too_long', [good] * (spec.max_len + 1), ''))
    if t == 'str_list':
        out.append(('elem_type', [5], '[0]'))
        if spec.choices:
            out.append(('elem_enum', ['no_such_choice'], '[0]'))
        return out
    pad = [1.0] * max(0, (spec.min_len or 1) - 1)       # keep a valid length: the element is the fault
    if spec.min is not None and spec.min >= 1.0:
        pad = [spec.min + 1.0] * len(pad)
    out += [('elem_type', ['x'] + pad, '[0]'), ('elem_nan', [NAN] + pad, '[0]')]
    if not spec.allow_inf:
        out.append(('elem_inf', [INF] + pad, '[0]'))
    if spec.min is not None:
        out.append(('elem_below_min', [spec.min if spec.exclusive_min else spec.min - 1] + pad, '[0]'))
    if spec.max is not None:
        out.append(('elem_above_max', [spec.max * 2 + 1] + pad, '[0]'))
    return out


def assert_names(fn, expected: str) -> None:
    with pytest.raises(ConfigError) as ei:
        fn()
    assert ei.value.name == expected, f'expected {expected!r}, got {ei.value.name!r}: {ei.value}'


# ------------------------------------------------------------------------------------------ scenario

def _set(d: dict, path: tuple, value: Any) -> dict:
    d = copy.deepcopy(d)
    cur = d
    for k in path[:-1]:
        if isinstance(cur, dict):
            cur = cur.setdefault(k, {})
        else:
            cur = cur[k]
    cur[path[-1]] = value
    return d


def _scenario_cases():
    from ffsm_graph.scenario_params import sim_scenario_specs
    from ffsm_nmpc_node.config import NMPC_PARAMS
    cases = []
    sections = [('run', RUN_SPECS), ('initial_state', INITIAL_STATE_SPECS), ('recording', RECORDING_SPECS),
                ('evaluation', EVALUATION_SPECS), ('controller', NMPC_PARAMS), ('sim', sim_scenario_specs())]
    for sec, specs in sections:
        for s in specs:
            for case, value, suffix in invalid_values(s):
                cases.append(pytest.param((sec, s.name), value, f'{sec}.{s.name}{suffix}',
                                          id=f'{sec}.{s.name}-{case}'))
        cases.append(pytest.param((sec, 'no_such_key'), 1, f'{sec}.no_such_key', id=f'{sec}-unknown'))
    # leader: flat keys and nested mappings
    L = 'leader'
    cases += [pytest.param((L, k), v, f'{L}.{name}', id=f'{L}.{name}-{case}') for k, v, name, case in [
        ('rate_hz', 0.0, 'rate_hz', 'below_min'), ('rate_hz', NAN, 'rate_hz', 'nan'),
        ('rate_hz', 'fast', 'rate_hz', 'type'), ('rate_hz', 1e9, 'rate_hz', 'above_max'),
        ('mode', 'sometimes', 'mode', 'enum'), ('frame_id', 3, 'frame_id', 'type'),
        ('no_such_key', 1, 'no_such_key', 'unknown'), ('preview', 'x', 'preview', 'type'),
        ('diagnostics_period_s', -1.0, 'diagnostics_period_s', 'below_min'),
        ('noise', 'x', 'noise', 'type')]]
    cases += [pytest.param((L, 'preview', k), v, f'{L}.preview.{k2}', id=f'{L}.preview.{k2}-{case}')
              for k, v, k2, case in [('n', 0, 'n', 'below_min'), ('n', 2.5, 'n', 'fraction'),
                                     ('dt', 0.0, 'dt', 'below_min'), ('dt', NAN, 'dt', 'nan'),
                                     ('x', 1, 'x', 'unknown')]]
    cases += [pytest.param((L, 'noise', k), v, f'{L}.noise.{k}', id=f'{L}.noise.{k}-{case}')
              for k, v, case in [('std', -1.0, 'below_min'), ('std', NAN, 'nan'), ('seed', -1, 'below_min'),
                                 ('bogus', 1, 'unknown')]]
    cases += [pytest.param((L, 'trajectory', k), v, f'{L}.trajectory.{k}', id=f'{L}.trajectory.{k}-{case}')
              for k, v, case in [('type', 'spiral', 'enum'), ('radius', NAN, 'nan'), ('omega', INF, 'inf'),
                                 ('center', [0.0], 'length'), ('bogus', 1, 'unknown')]]
    cases += [pytest.param((L, 'dropouts', 'windows'), v, f'{L}.dropouts.windows{sfx}',
                           id=f'{L}.dropouts.windows-{case}')
              for v, sfx, case in [([[5.0, 3.0]], '[0]', 'reversed'), ([[NAN, 1.0]], '[0]', 'nan'),
                                   ('x', '', 'type'), ([[1.0]], '[0]', 'length')]]
    # obstacles
    O = 'obstacles'
    cases += [pytest.param((O, 0, k), v, f'{O}[0].{k}', id=f'{O}[0].{k}-{case}')
              for k, v, case in [('radius', 0.0, 'below_min'), ('radius', NAN, 'nan'), ('radius', 'big', 'type'),
                                 ('id', 1.5, 'fraction'), ('bogus', 1, 'unknown')]]
    cases += [pytest.param((O, 0, 'motion', k), v, f'{O}[0].motion.{k}{sfx}', id=f'{O}[0].motion.{k}-{case}')
              for k, v, sfx, case in [('type', 'teleport', '', 'enum'), ('center', [NAN, 0.0], '[0]', 'nan'),
                                      ('center', [1.0], '', 'length'), ('bogus', 1, '', 'unknown')]]
    # model
    cases += [pytest.param(('model', k), v, f'model.{name}', id=f'model.{name}-{case}')
              for k, v, name, case in [('m0', 0.0, 'm0', 'below_min'), ('m0', NAN, 'm0', 'nan'),
                                       ('I0', -1.0, 'I0', 'below_min'), ('base_size', [1.0], 'base_size', 'length'),
                                       ('mount', 'x', 'mount', 'type'), ('links', [], 'links', 'empty'),
                                       ('bogus', 1, 'bogus', 'unknown')]]
    link = {'a': 0.5, 'b': 0.5, 'm': 4.0, 'I': 0.333}
    cases += [pytest.param(('model', 'links'), [link, dict(link, **{k: v})], f'model.links[1].{k}',
                           id=f'model.links[1].{k}-{case}')
              for k, v, case in [('a', -0.5, 'below_min'), ('m', NAN, 'nan'), ('I', 0.0, 'below_min'),
                                 ('zz', 1, 'unknown')]]
    # top level
    cases += [pytest.param(('no_such_section',), {}, 'no_such_section', id='top-unknown'),
              pytest.param(('name',), 'has space', 'name', id='name-space'),
              pytest.param(('description',), 5, 'description', id='description-type'),
              pytest.param(('controller',), [1], 'controller', id='controller-not-mapping')]
    # cross-field rules
    cases += [pytest.param(p, v, name, id=i) for p, v, name, i in [
        (('controller', 'Nc'), 30, 'controller.Nc', 'Nc>Np'),
        (('controller', 'd_uf'), 0.2, 'controller.d_sr', 'd_uf>=d_sr'),
        (('controller', 'd_if'), 0.05, 'controller.d_if', 'd_if<=d_sr'),
        (('controller', 'predictor_N'), 3, 'controller.predictor_K', 'K>N-1'),
        (('controller', 'max_prediction_horizon'), 0.01, 'controller.max_prediction_horizon', 'mph<cf_timeout'),
        (('controller', 'h'), 0.02, 'controller.h', 'h!=period'),
        (('controller', 'tau_max'), [1.0, 2.0, 3.0], 'controller.tau_max', 'tau_max-len-vs-links'),
        (('controller',), dict(PAPER['controller'], theta_min=[0.5], theta_max=[0.4]), 'controller.theta_max[0]',
         'theta_min>=theta_max'),
        (('initial_state', 'theta'), [0.1, 0.2, 0.3], 'initial_state.theta', 'theta-len-vs-links'),
        (('sim', 'tau_max'), [1.0, 2.0, 3.0], 'sim.tau_max', 'sim.tau_max-len-vs-links'),
        (('sim', 'lockstep_wait_for'), ['leader', 'leader'], 'sim.lockstep_wait_for', 'wait_for-duplicate'),
    ]]
    return cases


def _group(params, key) -> dict[str, list]:
    out: dict[str, list] = {}
    for p in params:
        out.setdefault(key(p), []).append(p)
    return out


def _check_all(cases, run) -> int:
    """Run every case, collect every miss into one failure message (fast: one test per group)."""
    misses = []
    for p in cases:
        *args, expected = p.values
        try:
            run(*args)
        except ConfigError as exc:
            if exc.name != expected:
                misses.append(f'{p.id}: expected {expected!r}, got {exc.name!r} ({exc})')
        except Exception as exc:     # noqa: BLE001 - a crash instead of a ConfigError is a miss too
            misses.append(f'{p.id}: {type(exc).__name__} instead of ConfigError: {exc}')
        else:
            misses.append(f'{p.id}: accepted (no ConfigError)')
    assert not misses, f'{len(misses)} of {len(cases)} invalid values not rejected by name:\n' + '\n'.join(misses)
    return len(cases)


_SCN = _group(_scenario_cases(), lambda p: str(p.values[0][0]) if len(p.values[0]) > 1 else 'top')


@pytest.mark.parametrize('section', sorted(_SCN))
def test_scenario_invalid_value_names_the_key(section):
    def run(path, value):
        scenario_from_dict(_set(PAPER, path, value), source='paper.yaml', base_dir=SCENARIO_DIR)
    assert _check_all(_SCN[section], run) >= 1


def test_paper_scenario_itself_is_valid():
    scenario_from_dict(copy.deepcopy(PAPER), source='paper.yaml', base_dir=SCENARIO_DIR)


# --------------------------------------------------------------------------------------------- nodes

def _node_tables():
    from ffsm_recorder.recorder import RECORDER_SPECS, config_from_values
    from ffsm_nmpc_node.params import NODE_PARAMS, node_config
    from ffsm_sim.params import SIM_SPECS, sim_config
    from obstacle_node.params import OBSTACLE_NODE_SPECS, obstacle_config
    from virtual_leader.params import LEADER_SPECS, leader_config
    return {'ffsm_sim': (SIM_SPECS, sim_config, {}),
            'virtual_leader': (LEADER_SPECS, leader_config, {}),
            'obstacle_node': (OBSTACLE_NODE_SPECS, obstacle_config, {}),
            'ffsm_nmpc': (NODE_PARAMS, node_config, {}),
            'ffsm_recorder': (RECORDER_SPECS, config_from_values, {'out': '/tmp/ffsm_validation_never_written'})}


def _node_cases():
    cases = []
    for node, (specs, _, base) in _node_tables().items():
        for s in specs:
            for case, value, suffix in invalid_values(s):
                cases.append(pytest.param(node, s.name, value, s.name + suffix, id=f'{node}.{s.name}-{case}'))
        cases.append(pytest.param(node, 'no_such_param', 1, 'no_such_param', id=f'{node}-unknown'))
    cases += [pytest.param(node, k, v, name, id=f'{node}.{i}') for node, k, v, name, i in [
        ('ffsm_sim', 'initial_theta', [0.1, 0.2, 0.3], 'initial_theta', 'theta-len-vs-links'),
        ('ffsm_sim', 'tau_max', [1.0, 2.0, 3.0], 'tau_max', 'tau_max-len-vs-links'),
        ('ffsm_sim', 'link_b', [0.5], 'link_b', 'link_b-len-vs-link_a'),
        ('ffsm_sim', 'lockstep_wait_for', ['obstacles', 'obstacles'], 'lockstep_wait_for', 'duplicate'),
        ('ffsm_sim', 'control_period_s', 0.0100000005, 'control_period_s', 'not-whole-ns'),
        ('ffsm_nmpc', 'tau_max', [1.0, 2.0, 3.0], 'tau_max', 'tau_max-len-vs-links'),
        ('ffsm_nmpc', 'theta_dot_max', [1.0, 2.0, 3.0], 'theta_dot_max', 'thd-len-vs-links'),
        ('ffsm_nmpc', 'link_m', [4.0], 'link_m', 'link_m-len-vs-link_a'),
        ('ffsm_nmpc', 'Nc', 30, 'Nc', 'Nc>Np'),
        ('virtual_leader', 'trajectory_yaml', '{type: [', 'trajectory_yaml', 'bad-yaml'),
        ('virtual_leader', 'dropouts_yaml', '{windows: [[2, 1]]}', 'dropouts_yaml.windows[0]', 'reversed'),
        ('obstacle_node', 'obstacles_yaml', '[{radius: -1}]', 'obstacles_yaml[0].radius', 'bad-radius'),
        ('ffsm_recorder', 'topics', ['relative'], 'topics[0]', 'relative-topic'),
    ]]
    return cases


def _is_spec_level(spec: ParamSpec, value: Any) -> bool:
    """Whether the table alone rejects ``value`` (cross-field rules need the builder)."""
    try:
        validate_params((spec,), {spec.name: value})
    except ConfigError:
        return True
    return False


_NODES = _group(_node_cases(), lambda p: p.values[0])


@pytest.mark.parametrize('node', sorted(_NODES))
def test_node_parameter_invalid_value_names_it(node):
    """The builder rejects every case by name; where the table alone can tell, so does validate_params."""
    specs, build, base = _node_tables()[node]
    by_name = {s.name: s for s in specs}

    def run_build(_node, key, value):
        build(dict(base, **{key: value}))

    def run_table(_node, key, value):
        validate_params(specs, dict(base, **{key: value}))

    _check_all(_NODES[node], run_build)
    table_level = [p for p in _NODES[node]
                   if p.values[1] not in by_name or _is_spec_level(by_name[p.values[1]], p.values[2])]
    _check_all(table_level, run_table)


def test_node_defaults_are_valid():
    for node, (specs, build, base) in _node_tables().items():
        build(dict(base))


# ------------------------------------------------------------------ checks beyond single values
def test_unknown_obstacle_key_lists_every_known_key():
    bad = copy.deepcopy(PAPER)
    bad['obstacles'] = [{'id': 0, 'radius': 0.1, 'speed': 3.0, 'motion': {'type': 'paper'}}]
    with pytest.raises(ConfigError) as exc:
        scenario_from_dict(bad)
    assert exc.value.name == 'obstacles[0].speed'
    assert 'motion' in str(exc.value) and 'radius' in str(exc.value)


@pytest.mark.parametrize('start, word', [([1.0, 0.0], 'overlaps'), ([1.14, 0.0], 'within d_uf')])
def test_obstacle_on_the_arm_at_t0_is_refused_naming_it(start, word):
    from ffsm_graph.scenario_params import node_parameters
    scn_dict = copy.deepcopy(PAPER)
    def still(at):
        return {'type': 'constant_velocity', 'start': at, 'velocity': [0.0, 0.0]}
    far = {'id': 0, 'radius': 0.1, 'motion': still([-2.0, 2.0])}
    near = {'id': 1, 'radius': 0.1, 'motion': still(start)}      # the EE starts at r(0) = (1, 0)
    scn_dict['obstacles'] = [far, near]
    with pytest.raises(ConfigError) as exc:
        node_parameters(scenario_from_dict(scn_dict))
    assert exc.value.name == 'obstacles[1]' and word in str(exc.value)
    scn_dict['obstacles'] = [far]
    node_parameters(scenario_from_dict(scn_dict))          # the far one alone is fine


def test_reference_beyond_the_reach_warns_but_is_accepted():
    from ffsm_graph.scenario_params import node_parameters, reach_warnings
    assert reach_warnings(scenario_from_dict(copy.deepcopy(PAPER))) == []
    big = copy.deepcopy(PAPER)
    big['leader']['trajectory'] = {'type': 'ellipse', 'center': [0.0, 0.0], 'a': 1.0, 'b': 3.0,
                                   'omega': 1.0}
    scn = scenario_from_dict(big)
    node_parameters(scn)
    (w,) = reach_warnings(scn)
    assert 'leaves the workspace' in w
