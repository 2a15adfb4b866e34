"""The ROS 2 launch files (ffsm_graph/launch/<scenario>.launch.py) match the launcher's GraphSpec.

launch / launch_ros have no PyPI wheels, so the files are checked three ways instead of launched:
1. generated == committed: the .launch.py text exactly, the params files within PARAM_ATOL (numbers
   solved for by the scenario loader differ in their last bits between CPUs / BLAS builds);
2. the AST: only os / ament_index_python / launch / launch_ros imports, ``generate_launch_description``,
   the NODES table equal to the GraphSpec ``./ffsm run`` builds (node names, executables, packages),
   every executable a console script of that package (pyproject.toml);
3. executed against minimal stand-ins of launch / launch_ros / ament_index_python that record what the
   file asks for: every Node's parameters file exists in the share layout and holds the GraphSpec's
   parameters; the recorder's ``out`` is the ``bag`` argument; lockstep files publish /ffsm/start.
"""
from __future__ import annotations

import ast
import sys
import tomllib
import types
from pathlib import Path

import pytest
import yaml

from ffsm_graph import launch_files as LF
from ffsm_graph.cmd_run import build_graph
from ffsm_graph.scenario import list_scenarios, load_scenario

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / 'ffsm_graph' / 'launch'
SCENARIOS = [p.stem for p in list_scenarios()]


def _graph(name: str):
    scn = load_scenario(ROOT / 'ros2_ws' / 'scenarios' / f'{name}.yaml')
    graph, recorder = build_graph(scn, Path('bag'))
    return scn, graph, recorder


def test_every_shipped_scenario_has_a_launch_file():
    assert SCENARIOS and 'paper' in SCENARIOS
    assert sorted(p.name[:-len('.launch.py')] for p in LAUNCH.glob('*.launch.py')) == sorted(SCENARIOS)


@pytest.mark.parametrize('name', SCENARIOS)
def test_committed_files_are_the_generated_ones(name):
    generated = LF.generate(ROOT / 'ros2_ws' / 'scenarios' / f'{name}.yaml')
    for rel, text in generated.items():
        path = LAUNCH / rel
        assert path.is_file(), f'{path} missing: run python -m ffsm_graph.launch_files'
        if rel.endswith('.yaml'):
            assert LF.same_params(path.read_text(), text), f'{path} is stale: run python -m ffsm_graph.launch_files'
        else:
            assert path.read_text() == text, f'{path} is stale: run python -m ffsm_graph.launch_files'


def test_same_params_tolerance_is_absolute_and_small():
    a = yaml.safe_dump({'/**': {'ros__parameters': {'x': [1.0, 1e-13], 'n': 3, 'b': True, 's': 'a'}}})
    b = yaml.safe_dump({'/**': {'ros__parameters': {'x': [1.0, 0.0], 'n': 3, 'b': True, 's': 'a'}}})
    c = yaml.safe_dump({'/**': {'ros__parameters': {'x': [1.0 + 1e-6, 0.0], 'n': 3, 'b': True, 's': 'a'}}})
    d = yaml.safe_dump({'/**': {'ros__parameters': {'x': [1.0, 0.0], 'n': 3, 'b': 1, 's': 'a'}}})
    assert LF.same_params(a, b) and not LF.same_params(a, c) and not LF.same_params(b, d)


def _scripts() -> dict[str, str]:
    """console script -> the ROS package whose setup.py declares it (its lib/<pkg>/ in an install;
    the targets are ffsm_interfaces.entry for the nodes, which set up the stop signals first)."""
    import re
    out = {}
    for setup in ROOT.glob('*/setup.py'):
        for name in re.findall(r"'([A-Za-z0-9_]+)\s*=\s*[A-Za-z0-9_.]+:[A-Za-z0-9_]+'", setup.read_text()):
            out[name] = setup.parent.name
    scripts = tomllib.loads((ROOT / 'pyproject.toml').read_text())['project']['scripts']
    assert set(out) == set(scripts), (sorted(out), sorted(scripts))
    return out


@pytest.mark.parametrize('name', SCENARIOS)
def test_launch_file_ast_matches_graphspec(name):
    tree = ast.parse((LAUNCH / f'{name}.launch.py').read_text())
    imported = set()
    for n in ast.walk(tree):
        if isinstance(n, ast.Import):
            imported |= {a.name.split('.')[0] for a in n.names}
        elif isinstance(n, ast.ImportFrom):
            imported.add(n.module.split('.')[0])
    assert imported <= {'os', 'ament_index_python', 'launch', 'launch_ros'}, imported
    consts = {t.id: ast.literal_eval(n.value) for n in tree.body if isinstance(n, ast.Assign)
              for t in n.targets if isinstance(t, ast.Name)}
    assert any(isinstance(n, ast.FunctionDef) and n.name == 'generate_launch_description' for n in tree.body)
    scn, graph, recorder = _graph(name)
    assert consts['SCENARIO'] == name and consts['MODE'] == scn.run['mode']
    want = [(LF.EXECUTABLE_PACKAGE[s.executable], s.executable, s.name) for s in graph.nodes]
    assert [tuple(x) for x in consts['NODES']] == want
    assert tuple(consts['RECORDER']) == ('ffsm_recorder', recorder.executable, recorder.name)
    scripts = _scripts()
    for package, executable, _ in want + [tuple(consts['RECORDER']), ('ffsm_recorder', 'ffsm_foxglove_bridge', '')]:
        assert scripts.get(executable) == package, (executable, package)
    # Node(...) calls name their package, executable, name and parameters
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, 'id', '') == 'Node']
    assert len(calls) == 3
    for c in calls:
        assert {'package', 'executable', 'name', 'output'} <= {k.arg for k in c.keywords}


class _Recorded:
    """A stand-in launch action / substitution: keeps its arguments."""
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _stub_modules(share: Path) -> dict[str, types.ModuleType]:
    mods = {}
    for name in ('launch', 'launch.actions', 'launch.conditions', 'launch.substitutions', 'launch_ros',
                 'launch_ros.actions', 'ament_index_python', 'ament_index_python.packages'):
        mods[name] = types.ModuleType(name)
    for mod, names in (('launch', ['LaunchDescription']),
                       ('launch.actions', ['DeclareLaunchArgument', 'ExecuteProcess', 'TimerAction']),
                       ('launch.conditions', ['IfCondition']), ('launch.substitutions', ['LaunchConfiguration']),
                       ('launch_ros.actions', ['Node'])):
        for n in names:
            setattr(mods[mod], n, type(n, (_Recorded,), {}))

    def get_package_share_directory(pkg: str) -> str:
        assert pkg == 'ffsm_graph', pkg
        return str(share)
    mods['ament_index_python.packages'].get_package_share_directory = get_package_share_directory
    return mods


@pytest.mark.parametrize('name', SCENARIOS)
def test_launch_file_runs_against_stand_ins(name, monkeypatch):
    # the share layout of an install: share/ffsm_graph/launch/... is ffsm_graph/launch/... here
    share = ROOT / 'ffsm_graph'
    for mod_name, mod in _stub_modules(share).items():
        monkeypatch.setitem(sys.modules, mod_name, mod)
    code = compile((LAUNCH / f'{name}.launch.py').read_text(), f'{name}.launch.py', 'exec')
    ns: dict = {'__name__': 'launch_file'}
    exec(code, ns)  # noqa: S102 - our own generated file, against stand-ins
    ld = ns['generate_launch_description']()
    actions = ld.args[0]
    kinds = [type(a).__name__ for a in actions]
    args = {a.args[0]: a.kwargs['default_value'] for a in actions if kinds[actions.index(a)] == 'DeclareLaunchArgument'}
    assert args == {'bag': f'ffsm_bag_{name}', 'record': 'true', 'foxglove': 'false'}
    nodes = {a.kwargs['name']: a for a in actions if type(a).__name__ == 'Node'}
    scn, graph, recorder = _graph(name)
    assert set(nodes) == {s.name for s in graph.nodes} | {recorder.name, 'ffsm_foxglove_bridge'}
    for spec in list(graph.nodes) + [recorder]:
        node = nodes[spec.name]
        assert node.kwargs['executable'] == spec.executable
        files = [p for p in node.kwargs['parameters'] if isinstance(p, str)]
        assert len(files) == 1 and Path(files[0]).is_file(), files
        loaded = yaml.safe_load(Path(files[0]).read_text())['/**']['ros__parameters']
        want = {k: v for k, v in spec.parameters.items() if spec is not recorder or k != 'out'}
        assert LF._close(loaded, yaml.safe_load(yaml.safe_dump(LF._plain(dict(want)))), LF.PARAM_ATOL), spec.name
    rec_extra = [p for p in nodes[recorder.name].kwargs['parameters'] if isinstance(p, dict)]
    assert len(rec_extra) == 1 and type(rec_extra[0]['out']).__name__ == 'LaunchConfiguration'
    assert rec_extra[0]['out'].args == ('bag',)
    timers = [a for a in actions if type(a).__name__ == 'TimerAction']
    if scn.run['mode'] == 'lockstep':
        assert len(timers) == 1
        cmd = timers[0].kwargs['actions'][0].kwargs['cmd']
        assert cmd[:3] == ['ros2', 'topic', 'pub'] and '/ffsm/start' in cmd and 'transient_local' in cmd
    else:
        assert not timers
