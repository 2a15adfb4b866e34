"""Data-file lookup (ffsm_graph.share): the checkout here; FFSM_SHARE_DIR / an install layout otherwise.

The real install (ament_index after ``source install/setup.bash``) is exercised by test_colcon.py.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from ffsm_graph import share

ROOT = Path(__file__).resolve().parents[1]


def test_checkout_paths():
    assert share.in_source_tree()
    assert share.share_dir() == ROOT
    for folder, rel in share.FOLDERS.items():
        assert share.data_path(folder) == ROOT / rel
        assert (ROOT / rel).is_dir(), rel
    with pytest.raises(ValueError, match='unknown data folder'):
        share.data_path('nope')


def test_ffsm_share_dir_overrides_and_scenarios_follow(tmp_path):
    (tmp_path / 'scenarios').mkdir()
    (tmp_path / 'scenarios' / 'only_here.yaml').write_text((ROOT / 'ros2_ws' / 'scenarios' / 'paper.yaml').read_text())
    code = ('from ffsm_graph import share, scenario; print(share.in_source_tree(), scenario.SCENARIO_DIR, '
            '[p.stem for p in scenario.list_scenarios()], scenario.resolve_scenario("only_here"))')
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60,
                       env={'FFSM_SHARE_DIR': str(tmp_path), 'PATH': '/usr/bin:/bin'})
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ['False', str(tmp_path / 'scenarios'), "['only_here']",
                                str(tmp_path / 'scenarios' / 'only_here.yaml')]
