"""colcon builds ros2_ws (the six ament_python packages) and installs every console script where
``ros2 run <pkg> <exe>`` looks for it: install/<pkg>/lib/<pkg>/<exe>, and the data files (scenarios,
params, launch files, URDF, Foxglove layout) to share/ffsm_graph/; then a short scenario runs from the
install space only (the installed ``ffsm`` console script, the installed nodes, the scenario found
through ament_index), from a directory outside the checkout.

Build, install and log bases are in a temporary directory (one build for the module), so the
checkout is not touched. The expected scripts come from pyproject.toml (the venv's view), so the two
packaging paths must agree.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import yaml

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ('ffsm_model', 'ffsm_interfaces', 'ffsm_sim', 'ffsm_nmpc_node', 'virtual_leader', 'obstacle_node',
            'ffsm_recorder', 'ffsm_eval', 'ffsm_graph', 'ffsm_bench')

pytestmark = pytest.mark.colcon


def _colcon() -> str | None:
    here = Path(sys.executable).parent / 'colcon'
    return str(here) if here.exists() else shutil.which('colcon')


def _expected_scripts() -> dict[str, str]:
    """console script -> the ament package that declares it (its setup.py), checked against
    pyproject.toml [project.scripts]: the same scripts with the same targets (the venv's view)."""
    scripts = tomllib.loads((ROOT / 'pyproject.toml').read_text())['project']['scripts']
    declared: dict[str, tuple[str, str]] = {}
    for pkg in PACKAGES:
        text = (ROOT / pkg / 'setup.py').read_text()
        for name, target in re.findall(r"'([A-Za-z0-9_]+)\s*=\s*([A-Za-z0-9_.]+:[A-Za-z0-9_]+)'", text):
            assert name not in declared, f'{name} declared by {declared[name][0]} and {pkg}'
            declared[name] = (pkg, target)
    assert {n: t for n, (_, t) in declared.items()} == dict(scripts), (declared, scripts)
    return {name: pkg for name, (pkg, _) in declared.items()}


def _source_files() -> set[str]:
    out = set()
    for pkg in PACKAGES:
        for dirpath, dirnames, filenames in os.walk(ROOT / pkg):
            dirnames[:] = [d for d in dirnames if d != '__pycache__']
            out.update(os.path.relpath(os.path.join(dirpath, f), ROOT) for f in filenames + dirnames)
    return out


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory):
    """(install base, colcon stdout, checkout files created by the build)."""
    colcon = _colcon()
    if colcon is None:
        pytest.skip('colcon is not installed (pip install colcon-common-extensions ros-ament-package)')
    tmp_path = tmp_path_factory.mktemp('colcon')
    before = _source_files()
    env = dict(os.environ, PATH=f'{Path(sys.executable).parent}{os.pathsep}{os.environ.get("PATH", "")}',
               COLCON_HOME=str(tmp_path / 'colcon_home'))
    r = subprocess.run([colcon, '--log-base', str(tmp_path / 'log'), 'build',
                        '--base-paths', str(ROOT / 'ros2_ws' / 'src'),
                        '--build-base', str(tmp_path / 'build'), '--install-base', str(tmp_path / 'install'),
                        '--event-handlers', 'console_cohesion-', 'summary+'],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    new = {p for p in _source_files() - before
           if any(part.endswith('.egg-info') or part in ('build', 'install', 'log') for part in Path(p).parts)}
    return tmp_path / 'install', r.stdout, new


def test_colcon_build_installs_every_entry_point(colcon_install):
    install, stdout, new = colcon_install
    assert f'{len(PACKAGES)} packages finished' in stdout, stdout[-2000:]
    for pkg in PACKAGES:
        assert (install / pkg / 'share' / pkg / 'package.xml').is_file(), pkg
        assert (install / pkg / 'share' / 'ament_index' / 'resource_index' / 'packages' / pkg).is_file(), pkg
    expected = _expected_scripts()
    assert set(expected.values()) <= set(PACKAGES)
    for script, pkg in expected.items():
        exe = install / pkg / 'lib' / pkg / script
        assert exe.is_file(), f'{script} missing from install/{pkg}/lib/{pkg}/'
        assert os.access(exe, os.X_OK), exe
        text = exe.read_text()
        assert script in text, (script, text[:300])
    assert 'ffsm' in expected and expected['ffsm'] == 'ffsm_graph'
    # nothing extra in lib/<pkg>/ that pyproject.toml does not declare (the two packagings agree)
    for pkg in PACKAGES:
        lib = install / pkg / 'lib' / pkg
        found = {p.name for p in lib.iterdir()} if lib.is_dir() else set()
        assert found == {s for s, p in expected.items() if p == pkg}, (pkg, found)
    assert not new, f'colcon wrote into the checkout: {sorted(new)}'


def test_colcon_installs_the_data_files(colcon_install):
    install, _, _ = colcon_install
    share = install / 'ffsm_graph' / 'share' / 'ffsm_graph'
    for folder, src in (('scenarios', ROOT / 'ros2_ws' / 'scenarios'), ('params', ROOT / 'ros2_ws' / 'params'),
                        ('launch', ROOT / 'ffsm_graph' / 'launch'), ('urdf', ROOT / 'ffsm_graph' / 'urdf'),
                        ('foxglove', ROOT / 'ffsm_graph' / 'foxglove')):
        want = sorted(str(p.relative_to(src)) for p in src.rglob('*') if p.is_file() and '__pycache__' not in p.parts)
        got = sorted(str(p.relative_to(share / folder)) for p in (share / folder).rglob('*') if p.is_file())
        assert want and got == want, (folder, want, got)
        for rel in want:
            assert (share / folder / rel).read_bytes() == (src / rel).read_bytes(), rel


def _sourced_env(install: Path, ros_domain: int) -> dict[str, str]:
    """The environment of ``source install/setup.bash`` (as a ROS user does), checkout not on any path."""
    r = subprocess.run(['bash', '-c', f'source {install}/setup.bash && env -0'], capture_output=True,
                       timeout=60, env=dict(os.environ, PATH=f'{Path(sys.executable).parent}{os.pathsep}'
                                                             f'{os.environ.get("PATH", "")}'))
    assert r.returncode == 0, r.stderr.decode()[-2000:]
    env = dict(item.split('=', 1) for item in r.stdout.decode().split('\0') if '=' in item)
    assert str(install / 'ffsm_graph') in env.get('AMENT_PREFIX_PATH', ''), env.get('AMENT_PREFIX_PATH')
    env['ROS_DOMAIN_ID'] = str(ros_domain)
    return env


@pytest.mark.ros
def test_short_scenario_runs_from_the_install_space(colcon_install, ros_domain, tmp_path):
    install, _, _ = colcon_install
    env = _sourced_env(install, ros_domain)
    work = tmp_path / 'elsewhere'            # not the checkout: nothing relative to it can be found
    work.mkdir()
    probe = subprocess.run(
        [sys.executable, '-c', 'import json, ffsm_graph, ffsm_sim, ffsm_nmpc_node, virtual_leader, obstacle_node, '
         'ffsm_model, ffsm_interfaces, ffsm_recorder, ffsm_eval, ffsm_bench; from ffsm_graph import share, scenario, launcher; '
         'print(json.dumps({"mods": [m.__file__ for m in (ffsm_graph, ffsm_sim, ffsm_nmpc_node, virtual_leader, '
         'obstacle_node, ffsm_model, ffsm_interfaces, ffsm_recorder, ffsm_eval, ffsm_bench)], "source": share.in_source_tree(), "scenarios": str(scenario.SCENARIO_DIR), '
         '"paper": str(scenario.resolve_scenario("paper")), '
         '"exe": [launcher._ament_executable(e) for e in ("ffsm_sim_node", "ffsm_nmpc_node", "ffsm_recorder")]}))'],
        cwd=work, env=env, capture_output=True, text=True, timeout=60)
    assert probe.returncode == 0, probe.stderr[-2000:]
    import json
    info = json.loads(probe.stdout)
    for f in info['mods']:
        assert f.startswith(str(install)), f'{f} is not imported from the install space'
    assert info['source'] is False
    # an installed ffsm_graph starts the installed nodes (lib/<pkg>/<exe>, where ros2 run looks)
    assert info['exe'] == [str(install / 'ffsm_sim' / 'lib' / 'ffsm_sim' / 'ffsm_sim_node'),
                           str(install / 'ffsm_nmpc_node' / 'lib' / 'ffsm_nmpc_node' / 'ffsm_nmpc_node'),
                           str(install / 'ffsm_recorder' / 'lib' / 'ffsm_recorder' / 'ffsm_recorder')], info['exe']
    share = install / 'ffsm_graph' / 'share' / 'ffsm_graph'
    assert info['scenarios'] == str(share / 'scenarios') and info['paper'] == str(share / 'scenarios' / 'paper.yaml')
    ffsm = install / 'ffsm_graph' / 'lib' / 'ffsm_graph' / 'ffsm'
    r = subprocess.run([str(ffsm), 'test'], cwd=work, env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and 'runs from a checkout' in r.stderr, r.stderr
    r = subprocess.run([str(ffsm), 'run', 'paper', '--out', str(work / 'run'), '--duration', '0.2',
                        '--domain', str(ros_domain), '--quiet', '--no-eval'],
                       cwd=work, env=env, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    meta = yaml.safe_load((work / 'run' / 'bag' / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    counts = {t['topic_metadata']['name']: t['message_count'] for t in meta['topics_with_message_count']}
    assert counts.get('/ffsm/joint_states', 0) >= 20 and counts.get('/ffsm/torque_cmd', 0) >= 20, counts
    # /tf for every state (joint states + odometry of one stamp; the last pair may straddle the stop)
    assert counts['/ffsm/joint_states'] - 1 <= counts.get('/tf', 0) <= counts['/ffsm/joint_states'], counts
    assert counts.get('/robot_description') == 1, counts
