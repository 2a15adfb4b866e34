"""Test isolation for the whole suite.

``ros_domain`` (function fixture): every test that creates DDS participants (rclpy nodes in the
test process, node processes, the launcher, ``./ffsm topic``) takes it::

    def test_x(ros_domain):          # ros_domain: int, leased for this test only
        ...                          # os.environ has ROS_DOMAIN_ID=<ros_domain> and
                                     # ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST; restored afterwards

The id is leased with the same machine-wide lock files as the launcher (ffsm_graph.domains), so
parallel pytest sessions and ``./ffsm run`` on the same machine never share a domain. Pass it on to
the launcher as ``Launcher(spec, domain=ros_domain)``.

Leftover processes: every process started under this session inherits
``FFSM_TEST_SESSION=<uuid>``; after each test, any such process, child of pytest, or process on a
domain the test leased, that did not exist before the test and is still alive 3 s later fails the
test (it is killed, and named with its command line); the same check runs at the end of the
session.
"""
from __future__ import annotations

import os
import signal
import time
import uuid

import pytest

from ffsm_graph import domains, procs

SESSION_KEY = 'FFSM_TEST_SESSION'
_ROS_ENV = ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS',
            'FASTRTPS_DEFAULT_PROFILES_FILE')


def pytest_configure(config):
    os.environ[SESSION_KEY] = uuid.uuid4().hex      # fresh per session, also when nested
    os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')


@pytest.fixture
def ros_domain():
    """A leased ROS_DOMAIN_ID (int) for this test, with os.environ set for it (localhost discovery)."""
    lease = domains.acquire_domain(timeout=60.0)
    _LEASED.append(lease.id)
    saved = {k: os.environ.get(k) for k in _ROS_ENV}
    os.environ['ROS_DOMAIN_ID'] = str(lease.id)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.pop('ROS_LOCALHOST_ONLY', None)
    os.environ.pop('ROS_STATIC_PEERS', None)
    os.environ.update(domains.dds_env())     # fast re-discovery profile, as in launched graphs
    try:
        yield lease.id
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        lease.release()


_LEASED: list[int] = []      # domain ids leased by the running test


def _ours() -> dict[int, procs.ProcInfo]:
    """Processes of this session: marked with its FFSM_TEST_SESSION, children of pytest, or (any
    marking) on a domain the running test leased, e.g. our console scripts started with a fresh env."""
    me = os.getpid()
    found = {}
    domains_ = {str(d) for d in _LEASED}
    for p in procs.list_processes():
        if p.zombie or p.pid == me:
            continue
        env = procs._environ(p.pid)
        if env.get(SESSION_KEY) == os.environ[SESSION_KEY] or (domains_ and env.get('ROS_DOMAIN_ID') in domains_):
            found[p.pid] = p
    for p in procs.descendants(me):
        if not p.zombie:
            found[p.pid] = p
    return found


def _kill(leftovers) -> None:
    for p in leftovers:
        try:
            os.kill(p.pid, signal.SIGKILL)
        except OSError:
            pass


def _describe(leftovers) -> str:
    return '\n'.join(f'  pid {p.pid} (ppid {p.ppid}): {p.cmdline[:200]}' for p in leftovers)


def _wait_gone(before: set[int], grace: float) -> list[procs.ProcInfo]:
    """Our processes not in ``before`` that are still alive after ``grace`` [s]. A clean scan right
    after processes exited (ours seen earlier, or unreaped children of pytest) is repeated twice
    0.2 s apart: a process caught between fork and exec can be missed by one scan."""
    deadline = time.monotonic() + grace
    recheck = 2 if any(p.zombie for p in procs.descendants(os.getpid())) else 0
    while True:
        left = [p for pid, p in _ours().items() if pid not in before]
        if left:
            recheck = 2
            if time.monotonic() > deadline:
                return left
        elif recheck == 0:
            return []
        else:
            recheck -= 1
        time.sleep(0.1 if left else 0.2)


@pytest.fixture(autouse=True)
def _no_leftover_processes():
    _LEASED.clear()
    before = set(_ours())
    yield
    left = _wait_gone(before, grace=3.0)
    _LEASED.clear()
    if left:
        _kill(left)
        pytest.fail('test left processes running (now killed):\n' + _describe(left), pytrace=False)


def pytest_sessionfinish(session, exitstatus):
    left = _wait_gone(set(), grace=3.0)
    if left:
        _kill(left)
        reporter = session.config.pluginmanager.get_plugin('terminalreporter')
        text = 'LEFTOVER PROCESSES at the end of the test session (now killed):\n' + _describe(left)
        if reporter is not None:
            reporter.write_line(text, red=True, bold=True)
        else:
            print(text)
        session.exitstatus = 1


def pytest_collection_modifyitems(config, items):
    """DDS tests (marker ``ros``) depend on discovery and delivery timing on a shared 2-core machine;
    a real regression fails every attempt, a timing flake does not: each such test gets up to two
    reruns (pytest-rerunfailures), unless it sets its own ``flaky`` marker."""
    for item in items:
        if item.get_closest_marker('ros') is not None and item.get_closest_marker('flaky') is None:
            item.add_marker(pytest.mark.flaky(reruns=2, reruns_delay=1))
