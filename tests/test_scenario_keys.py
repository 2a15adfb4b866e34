"""Scenario keys are node parameter names; the keys of earlier releases still resolve the same (issue 18).

``tests/data/legacy_scenarios/`` holds the shipped scenario files as they were written before the
keys were renamed (``leader.preview: {n: 40}``, ``leader.noise: {std, seed}``): users' and graders'
scenario files in that format must keep giving exactly the same node parameters.
"""
from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

from ffsm_graph.campaign_spec import draw_scenario, load_spec, scenario_dict, spec_from_dict
from ffsm_graph.scenario import list_scenarios, load_scenario, scenario_from_dict
from ffsm_graph.scenario_params import node_parameters, sim_scenario_specs
from ffsm_model.errors import ConfigError
from ffsm_nmpc_node.config import NMPC_PARAMS
from virtual_leader.params import LEGACY_KEYS, SECTION_KEYS

ROOT = Path(__file__).resolve().parents[1]
LEGACY = ROOT / 'tests' / 'data' / 'legacy_scenarios'
SHIPPED = list_scenarios()


def test_every_shipped_scenario_has_its_legacy_twin_and_legacy_keys_are_exercised():
    assert SHIPPED and {p.name for p in SHIPPED} == {p.name for p in LEGACY.glob('*.yaml')}
    used = set()
    for p in LEGACY.glob('*.yaml'):
        leader = yaml.safe_load(p.read_text()).get('leader') or {}
        used |= {(sec, k) for sec, sub in leader.items() if isinstance(sub, dict) and sec in ('preview', 'noise')
                 for k in sub}
    assert used == {('preview', 'n'), ('noise', 'std'), ('noise', 'seed')}
    for p in SHIPPED:                  # the shipped files are written in the node's keys
        leader = yaml.safe_load(p.read_text()).get('leader') or {}
        assert set(leader) <= set(SECTION_KEYS), p.name


@pytest.mark.parametrize('path', SHIPPED, ids=lambda p: p.stem)
def test_legacy_and_new_format_resolve_to_identical_node_parameters(path):
    old, new = load_scenario(LEGACY / path.name), load_scenario(path)
    assert node_parameters(old) == node_parameters(new)
    assert old.to_dict() == new.to_dict()            # the canonical form (written to run dirs) too


@pytest.mark.parametrize('path', SHIPPED, ids=lambda p: p.stem)
def test_canonical_sections_use_node_parameter_names(path):
    scn = load_scenario(path)
    assert set(scn.leader) <= set(SECTION_KEYS)
    assert set(scn.controller) <= {s.name for s in NMPC_PARAMS}
    assert set(scn.sim) - {'model'} <= {s.name for s in sim_scenario_specs()}
    params = node_parameters(scn)
    for key, value in scn.controller.items():        # controller: the same key, the same value
        if not (isinstance(value, list) and not value):
            assert params['ffsm_nmpc'][key] == value, key
    for key, value in scn.sim.items():       # lockstep_wait_for drops 'obstacles' when there are none
        if key not in ('model', 'lockstep_wait_for') and not (isinstance(value, list) and not value):
            assert params['ffsm_sim'][key] == value, key
    for key, value in scn.leader.items():
        if key not in ('trajectory', 'dropouts'):
            assert params['virtual_leader'][key] == value, key


def test_legacy_key_table_maps_onto_leader_parameters():
    assert set(LEGACY_KEYS.values()) <= set(SECTION_KEYS)


@pytest.mark.parametrize('section, body, name, hint', [
    ('leader', {'preview_m': 3}, 'leader.preview_m', 'preview_n'),
    ('leader', {'noise': {'sdt': 0.1}}, 'leader.noise.sdt', 'std'),
    ('controller', {'Nq': 20}, 'controller.Nq', 'Np'),
    ('sim', {'substep': 10}, 'sim.substep', 'substeps'),
    ('model', {'m00': 40.0}, 'model.m00', 'm0'),
    ('run', {'duration': 3.0}, 'run.duration', 'duration_s'),
    ('evaluation', {'settle': 1.0}, 'evaluation.settle', 'settle_s'),
])
def test_unknown_key_is_named_with_the_closest_valid_one(section, body, name, hint):
    d = yaml.safe_load((LEGACY / 'paper.yaml').read_text())
    d[section] = {**(d.get(section) or {}), **body}
    with pytest.raises(ConfigError) as exc:
        scenario_from_dict(d)
    assert exc.value.name == name
    assert f'did you mean {hint}?' in str(exc.value)


def test_unknown_section_is_named_with_the_closest_valid_one():
    d = yaml.safe_load((LEGACY / 'paper.yaml').read_text())
    d['controler'] = d.pop('controller')
    with pytest.raises(ConfigError, match=r'^controler: unknown scenario key \(did you mean controller\?\)'):
        scenario_from_dict(d)
    d = yaml.safe_load((LEGACY / 'paper.yaml').read_text())
    d['obstacles'][0]['radus'] = 0.1
    with pytest.raises(ConfigError) as exc:
        scenario_from_dict(d)
    assert 'did you mean radius?' in str(exc.value)


def test_legacy_error_names_the_key_as_written():
    d = yaml.safe_load((LEGACY / 'paper.yaml').read_text())
    d['leader']['preview'] = {'n': 0}
    with pytest.raises(ConfigError) as exc:
        scenario_from_dict(d)
    assert exc.value.name == 'leader.preview.n'


def test_campaign_base_in_legacy_keys_draws_the_same_scenarios():
    spec = load_spec(ROOT / 'campaigns' / 'quick.yaml')
    data = copy.deepcopy(spec.data)
    assert data['base']['leader'] == {'preview_n': 40}
    data['base']['leader'] = {'preview': {'n': 40}}
    old = spec_from_dict(data, source='legacy')
    def resolved(sp, i):               # a draw may start in collision: then the same error
        scn = scenario_from_dict(scenario_dict(draw_scenario(sp, i)))
        try:
            return node_parameters(scn)
        except ConfigError as exc:
            return str(exc)
    for i in range(spec.count):
        assert resolved(spec, i) == resolved(old, i)


# ---- the one codec of the YAML-string parameters (trajectory_yaml, dropouts_yaml, obstacles_yaml)
def test_yaml_string_parameter_codec_round_trips_and_names_the_parameter():
    from ffsm_model.paramspec import dump_yaml_param, parse_yaml_param
    value = [{'id': 0, 'radius': 0.1, 'motion': {'type': 'paper'}}, {'windows': [[5.0, 7.0]]}]
    text = dump_yaml_param(value)
    assert '\n' not in text and parse_yaml_param('x_yaml', text) == value
    assert parse_yaml_param('x_yaml', '{windows: [[5, 7]]}') == {'windows': [[5, 7]]}     # hand-typed YAML
    assert parse_yaml_param('x_yaml', '  ') is None
    with pytest.raises(ConfigError, match=r'^x_yaml: not valid YAML'):
        parse_yaml_param('x_yaml', '{type: [circle')


def test_both_nodes_read_their_yaml_parameters_with_the_codec():
    from obstacle_node.params import obstacle_config
    from obstacle_node.params import to_params as obstacle_params
    from virtual_leader.params import leader_config, to_params
    with pytest.raises(ConfigError, match=r'^obstacles_yaml: not valid YAML'):
        obstacle_config(dict(obstacle_params([]), obstacles_yaml='[{radius: '))
    with pytest.raises(ConfigError, match=r'^dropouts_yaml: not valid YAML'):
        leader_config(dict(to_params(None), dropouts_yaml='{windows: [[5, 7]'))
