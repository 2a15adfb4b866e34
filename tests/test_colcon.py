"""colcon builds ros2_ws (the six ament_python packages) and installs every console script where
``ros2 run <pkg> <exe>`` looks for it: install/<pkg>/lib/<pkg>/<exe>.

Build, install and log bases are in a temporary directory, so the checkout is not touched. The
expected scripts come from pyproject.toml (the venv's view), so the two packaging paths must agree.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ('ffsm_model', 'ffsm_graph', 'ffsm_sim', 'ffsm_nmpc_node', 'virtual_leader', 'obstacle_node')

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


def test_colcon_build_installs_every_entry_point(tmp_path):
    colcon = _colcon()
    if colcon is None:
        pytest.skip('colcon is not installed (pip install colcon-common-extensions ros-ament-package)')
    before = _source_files()
    env = dict(os.environ, PATH=f'{Path(sys.executable).parent}{os.pathsep}{os.environ.get("PATH", "")}',
               COLCON_HOME=str(tmp_path / 'colcon_home'))
    r = subprocess.run([colcon, '--log-base', str(tmp_path / 'log'), 'build',
                        '--base-paths', str(ROOT / 'ros2_ws' / 'src'),
                        '--build-base', str(tmp_path / 'build'), '--install-base', str(tmp_path / 'install'),
                        '--event-handlers', 'console_cohesion-', 'summary+'],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert f'{len(PACKAGES)} packages finished' in r.stdout, r.stdout[-2000:]
    install = tmp_path / 'install'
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
    # nothing extra in lib/<pkg>/ that pyproject.toml does not declare (the two packagings agree)
    for pkg in PACKAGES:
        lib = install / pkg / 'lib' / pkg
        found = {p.name for p in lib.iterdir()} if lib.is_dir() else set()
        assert found == {s for s, p in expected.items() if p == pkg}, (pkg, found)
    new = {p for p in _source_files() - before
           if any(part.endswith('.egg-info') or part in ('build', 'install', 'log') for part in Path(p).parts)}
    assert not new, f'colcon wrote into the checkout: {sorted(new)}'
