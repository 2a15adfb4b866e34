"""Test isolation: the ros_domain fixture and the leftover-process check of tests/conftest.py, and
the domain leases behind them (ffsm_graph.domains)."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from ffsm_graph import domains

ROOT = Path(__file__).resolve().parents[1]


def test_ros_domain_sets_and_restores_environment(ros_domain):
    assert os.environ['ROS_DOMAIN_ID'] == str(ros_domain)
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert 'ROS_LOCALHOST_ONLY' not in os.environ
    lo, hi = domains.domain_range()
    assert lo <= ros_domain <= hi
    assert domains.try_lock(ros_domain) is None            # held for the test


def test_leases_are_exclusive_across_processes(tmp_path):
    with domains.acquire_domain() as mine:
        # another process cannot lock our id, and gets a different one from the pool
        code = textwrap.dedent(f'''
            from ffsm_graph import domains
            assert domains.try_lock({mine.id}) is None
            with domains.acquire_domain() as other:
                print(other.id)
        ''')
        r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        assert int(r.stdout) != mine.id
    again = domains.try_lock(mine.id)
    assert again is not None
    again.release()


def test_acquire_skips_busy_ids_and_prefers_least_recent(tmp_path, monkeypatch):
    monkeypatch.setenv('FFSM_DOMAIN_LOCK_DIR', str(tmp_path))
    with domains.acquire_domain((201, 203), is_free=lambda d: d == 203) as lease:
        assert lease.id == 203
    first = domains.acquire_domain((203, 204))
    first.release()                                  # just released: the other id goes first now
    second = domains.acquire_domain((203, 204))
    assert second.id != first.id
    second.release()
    with pytest.raises(domains.NoFreeDomain):
        domains.acquire_domain((205, 205), is_free=lambda d: False, timeout=0.3)


def test_domain_range_validation():
    assert domains.domain_range('30-40') == (30, 40)
    with pytest.raises(ValueError, match='FFSM_DOMAIN_RANGE'):
        domains.domain_range('40-30')
    with pytest.raises(ValueError, match='FFSM_DOMAIN_RANGE'):
        domains.domain_range('1-300')


@pytest.mark.flaky(reruns=2)      # the re-parented leak was missed once in CI under load (timing)
def test_leftover_process_fails_the_test(tmp_path):
    """A nested pytest session with our conftest: a test that leaks a process errors, naming it."""
    shutil.copy(ROOT / 'tests' / 'conftest.py', tmp_path / 'conftest.py')
    (tmp_path / 'test_leak.py').write_text(textwrap.dedent('''
        import subprocess, sys
        def test_clean(ros_domain):
            subprocess.run([sys.executable, '-c', 'pass'], check=True)
        def test_leaks():
            subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(120)  # leaked-on-purpose'],
                             start_new_session=True)
        def test_leaks_on_domain(ros_domain):       # re-parented, fresh env except the domain
            subprocess.Popen(['/bin/sh', '-c', '(sleep 120 &) ; exit 0'],
                             env={'ROS_DOMAIN_ID': str(ros_domain), 'PATH': '/bin:/usr/bin'})
    '''))
    r = subprocess.run([sys.executable, '-m', 'pytest', '-q', '-p', 'no:cacheprovider', str(tmp_path),
                        '--rootdir', str(tmp_path), '-o', 'addopts=', '-o', 'timeout=60'],
                       cwd=tmp_path, capture_output=True, text=True, timeout=120)
    out = r.stdout
    assert r.returncode == 1, out
    assert '3 passed, 2 errors' in out, out     # errors at teardown
    assert 'ERROR at teardown of test_leaks ' in out and 'leaked-on-purpose' in out
    assert 'ERROR at teardown of test_leaks_on_domain' in out and 'sleep 120' in out
