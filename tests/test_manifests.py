"""package.xml declares what each package imports, with keys rosdep can resolve.

Every Python file of a package (``<pkg>/<pkg>/*.py``, and for ffsm_graph its launch files) is parsed;
every imported top-level module that is not in the standard library maps to one rosdep key
(``IMPORT_KEYS``; a ROS package or message package is its own key). The test fails when

- a package imports a module that has no key in the table (add it, and to package.xml),
- a package.xml lacks the key of a module the package imports (``exec_depend`` / ``depend``),
- a package.xml declares an exec dependency that nothing in the package imports and that is not
  explained in ``DECLARED_NOT_IMPORTED`` (message types recorded by name, tools the launch files run),
- a key is neither a rosdistro key (``ROSDISTRO_KEYS``, checked against ros/rosdistro 8468e88ccd:
  rosdep/python.yaml and jazzy/distribution.yaml) nor defined in ``ros2_ws/rosdep.yaml``,
- a workspace dependency is left out (there is no accepted cycle: tests/test_layers.py checks that
  the imports point one way).

Pure: no ROS, no rosdep, runs on every supported Python.
"""
from __future__ import annotations

import ast
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ('ffsm_model', 'ffsm_interfaces', 'ffsm_sim', 'ffsm_nmpc_node', 'virtual_leader', 'obstacle_node',
            'ffsm_recorder', 'ffsm_eval', 'ffsm_graph', 'ffsm_bench')

# imported top-level module -> rosdep key (ROS packages map to themselves, see _key)
IMPORT_KEYS = {
    'numpy': 'python3-numpy',
    'scipy': 'python3-scipy',
    'yaml': 'python3-yaml',
    'matplotlib': 'python3-matplotlib',
    'osqp': 'python3-osqp-pip',
    'rosbags': 'python3-rosbags-pip',
    'mcap': 'python3-mcap-pip',
    'mcap_ros2': 'mcap-ros2-support',
    'dask': 'python3-dask-pip',
    'distributed': 'python3-dask-pip',
    'foxglove': 'python3-foxglove-sdk-pip',
    'casadi': 'casadi-pip',
    'daqp': 'python3-daqp-pip',
    'piqp': 'python3-piqp-pip',
    'numba': 'python3-numba-pip',
}
ROS_PACKAGES = {'rclpy', 'ament_index_python', 'launch', 'launch_ros', 'builtin_interfaces', 'rcl_interfaces',
                'std_msgs', 'sensor_msgs', 'geometry_msgs', 'nav_msgs', 'visualization_msgs', 'diagnostic_msgs',
                'rosgraph_msgs', 'tf2_msgs'}
# optional imports with a fallback (the caller catches ImportError): not a dependency
OPTIONAL = {('ffsm_bench', 'pyinstrument'): 'bench profiler; ./ffsm bench falls back to cProfile'}

# rosdistro keys used here (ros/rosdistro 8468e88ccd): rosdep/python.yaml ...
ROSDISTRO_KEYS = {'python3-numpy', 'python3-scipy', 'python3-yaml', 'python3-matplotlib', 'python3-rosbags-pip',
                  'mcap-ros2-support', 'casadi-pip', 'python3-pytest', 'python3-websockets',
                  # ... and jazzy/distribution.yaml (released ROS packages)
                  'rclpy', 'ament_index_python', 'builtin_interfaces', 'rcl_interfaces', 'std_msgs', 'sensor_msgs',
                  'geometry_msgs', 'nav_msgs', 'visualization_msgs', 'diagnostic_msgs', 'rosgraph_msgs',
                  'launch', 'launch_ros', 'ros2launch', 'ros2topic'}

DECLARED_NOT_IMPORTED = {
    'ffsm_recorder': {
        'visualization_msgs': 'the recorder and the Foxglove bridge import message classes by type name',
        'rosgraph_msgs': 'the recorder and the Foxglove bridge import message classes by type name',
    },
    'ffsm_graph': {
        'ros2launch': 'ros2 launch ffsm_graph <scenario>.launch.py',
        'ros2topic': 'the lockstep launch files send the start signal with ros2 topic pub',
    },
}
# no accepted cycle any more: imports point one way (tests/test_layers.py, issue 18)
LAZY_CYCLE: dict[str, set[str]] = {}


def _key(module: str) -> str | None:
    if module in PACKAGES or module in ROS_PACKAGES:
        return module
    return IMPORT_KEYS.get(module)


def _files(pkg: str) -> list[Path]:
    files = sorted((ROOT / pkg / pkg).glob('*.py'))
    if pkg == 'ffsm_graph':
        files += sorted((ROOT / pkg / 'launch').glob('*.launch.py'))
    return files


def _imports(pkg: str) -> dict[str, dict[str, bool]]:
    """module -> {file: imported at module level (True) or only inside a function (False)}."""
    out: dict[str, dict[str, bool]] = {}
    for f in _files(pkg):
        tree = ast.parse(f.read_text(), str(f))
        parents = {child: parent for parent in ast.walk(tree) for child in ast.iter_child_nodes(parent)}

        def in_function(n: ast.AST) -> bool:
            while n in parents:
                n = parents[n]
                if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                    return True
            return False

        for n in ast.walk(tree):
            if isinstance(n, ast.Import):
                mods = [a.name.split('.')[0] for a in n.names]
            elif isinstance(n, ast.ImportFrom) and n.level == 0 and n.module:
                mods = [n.module.split('.')[0]]
            else:
                continue
            for m in mods:
                if m in sys.stdlib_module_names or m == '__future__' or m == pkg:
                    continue
                if (pkg, m) in OPTIONAL:
                    continue
                top = not in_function(n)
                out.setdefault(m, {})
                out[m][f.name] = out[m].get(f.name, False) or top
    return out


def _declared(pkg: str) -> tuple[set[str], set[str]]:
    root = ET.parse(ROOT / pkg / 'package.xml').getroot()
    run = {e.text.strip() for tag in ('exec_depend', 'depend', 'run_depend') for e in root.iter(tag)}
    test = {e.text.strip() for e in root.iter('test_depend')}
    return run, test


def _local_keys() -> set[str]:
    return set(yaml.safe_load((ROOT / 'ros2_ws' / 'rosdep.yaml').read_text()))


@pytest.mark.parametrize('pkg', PACKAGES)
def test_package_xml_declares_every_import(pkg):
    imports = _imports(pkg)
    run, _ = _declared(pkg)
    unknown = sorted(m for m in imports if _key(m) is None)
    assert not unknown, f'{pkg} imports {unknown}: add their rosdep keys to IMPORT_KEYS and {pkg}/package.xml'
    missing = {}
    for m, where in imports.items():
        key = _key(m)
        if key in run:
            continue
        if m in LAZY_CYCLE.get(pkg, ()):
            top = sorted(f for f, is_top in where.items() if is_top)
            assert not top, f'{pkg}: {m} is imported at module level in {top}; only lazy imports may close the cycle'
            continue
        missing[m] = sorted(where)
    assert not missing, f'{pkg}/package.xml lacks <exec_depend> for: ' + ', '.join(
        f'{_key(m)} (import {m} in {files})' for m, files in sorted(missing.items()))


@pytest.mark.parametrize('pkg', PACKAGES)
def test_package_xml_declares_nothing_unused(pkg):
    used = {_key(m) for m in _imports(pkg)}
    run, _ = _declared(pkg)
    extra = run - used - set(DECLARED_NOT_IMPORTED.get(pkg, {}))
    assert not extra, f'{pkg}/package.xml declares {sorted(extra)}, which {pkg} does not import'


def test_every_key_resolves():
    local = _local_keys()
    assert not local & ROSDISTRO_KEYS, 'ros2_ws/rosdep.yaml redefines a rosdistro key'
    for name, spec in yaml.safe_load((ROOT / 'ros2_ws' / 'rosdep.yaml').read_text()).items():
        for os_name in ('debian', 'ubuntu'):
            assert spec[os_name]['pip']['packages'], (name, os_name)
    for pkg in PACKAGES:
        run, test = _declared(pkg)
        for key in sorted(run | test):
            assert key in PACKAGES or key in ROSDISTRO_KEYS or key in local, \
                f'{pkg}/package.xml: {key} is neither a rosdistro key nor defined in ros2_ws/rosdep.yaml'


def test_pip_keys_install_the_pinned_distributions():
    """The pip keys name distributions that constraints.txt pins (so rosdep and ./ffsm agree)."""
    pinned = {line.split('==')[0].lower() for line in (ROOT / 'constraints.txt').read_text().splitlines()
              if '==' in line}
    for name, spec in yaml.safe_load((ROOT / 'ros2_ws' / 'rosdep.yaml').read_text()).items():
        for dist in spec['ubuntu']['pip']['packages']:
            assert dist.lower() in pinned, (name, dist)


def test_checker_catches_a_missing_dependency(tmp_path, monkeypatch):
    """The check is not vacuous: a package that imports osqp without declaring it fails."""
    pkg = 'ffsm_model'
    fake = tmp_path / pkg
    (fake / pkg).mkdir(parents=True)
    (fake / pkg / 'x.py').write_text('import numpy\n\ndef f():\n    import osqp\n')
    (fake / 'package.xml').write_text((ROOT / pkg / 'package.xml').read_text())
    monkeypatch.setattr(sys.modules[__name__], 'ROOT', tmp_path)
    with pytest.raises(AssertionError, match='python3-osqp-pip'):
        test_package_xml_declares_every_import(pkg)
