"""Process helpers (Linux /proc, standard library only): find, count and stop the processes of a graph.

Every process the launcher starts carries ``FFSM_LAUNCH_ID=<uuid>`` in its environment (inherited by
its own children), and every process started under pytest carries ``FFSM_TEST_SESSION=<uuid>``
(set by tests/conftest.py). ``processes_with_env`` finds them wherever they were re-parented, which
is how tests count "zero processes of the graph left".
"""
from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import time
from dataclasses import dataclass

__all__ = ['ProcInfo', 'list_processes', 'descendants', 'processes_with_env', 'alive',
           'kill_group', 'stop_group', 'set_parent_death_signal', 'OUR_EXECUTABLES']

# console scripts of the project (pyproject.toml [project.scripts]); used to name leftovers
OUR_EXECUTABLES = ('ffsm_sim_node', 'ffsm_nmpc_node', 'virtual_leader_node', 'obstacle_node', 'ffsm_recorder')


@dataclass(frozen=True)
class ProcInfo:
    pid: int
    ppid: int
    pgid: int
    state: str          # one letter of /proc/<pid>/stat: R, S, D, Z (zombie), T, ...
    cmdline: str

    @property
    def zombie(self) -> bool:
        return self.state in ('Z', 'X')


def _read_stat(pid: int) -> ProcInfo | None:
    try:
        with open(f'/proc/{pid}/stat', 'rb') as f:
            stat = f.read().decode(errors='replace')
        with open(f'/proc/{pid}/cmdline', 'rb') as f:
            cmd = f.read().replace(b'\0', b' ').decode(errors='replace').strip()
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return None
    rest = stat[stat.rfind(')') + 2:].split()     # the command name may contain spaces and ')'
    return ProcInfo(pid, int(rest[1]), int(rest[2]), rest[0], cmd)


def list_processes() -> list[ProcInfo]:
    out = []
    for entry in os.listdir('/proc'):
        if entry.isdigit():
            info = _read_stat(int(entry))
            if info is not None:
                out.append(info)
    return out


def descendants(pid: int, procs: list[ProcInfo] | None = None) -> list[ProcInfo]:
    """All living descendants of ``pid`` (children, grandchildren, ...)."""
    procs = list_processes() if procs is None else procs
    children: dict[int, list[ProcInfo]] = {}
    for p in procs:
        children.setdefault(p.ppid, []).append(p)
    out, stack = [], [pid]
    while stack:
        for child in children.get(stack.pop(), ()):
            out.append(child)
            stack.append(child.pid)
    return out


def _environ(pid: int) -> dict[str, str]:
    try:
        with open(f'/proc/{pid}/environ', 'rb') as f:
            raw = f.read()
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return {}
    env = {}
    for item in raw.split(b'\0'):
        key, sep, value = item.partition(b'=')
        if sep:
            env[key.decode(errors='replace')] = value.decode(errors='replace')
    return env


def processes_with_env(key: str, value: str, include_zombies: bool = False) -> list[ProcInfo]:
    """Processes (other than this one) whose initial environment has ``key=value``."""
    me = os.getpid()
    out = []
    for p in list_processes():
        if p.pid == me or (p.zombie and not include_zombies):
            continue
        if _environ(p.pid).get(key) == value:
            out.append(p)
    return out


def alive(pid: int) -> bool:
    info = _read_stat(pid)
    return info is not None and not info.zombie


def kill_group(pgid: int, sig: int) -> bool:
    """Send ``sig`` to process group ``pgid``; False if the group no longer exists."""
    try:
        os.killpg(pgid, sig)
        return True
    except ProcessLookupError:
        return False
    except PermissionError:
        return False


def _group_alive(pgid: int) -> bool:
    return any(p.pgid == pgid and not p.zombie for p in list_processes())


def stop_group(proc: subprocess.Popen, grace_int: float = 5.0, grace_term: float = 2.0) -> list[str]:
    """Stop ``proc`` and its process group: SIGINT, then SIGTERM after ``grace_int`` [s], then SIGKILL
    after ``grace_term`` [s]. Returns the signals that had to be sent (e.g. ['SIGINT', 'SIGTERM']).

    ``proc`` must have been started with ``start_new_session=True`` (its pid is its group id).
    """
    sent = []
    pgid = proc.pid
    for sig, grace in ((signal.SIGINT, grace_int), (signal.SIGTERM, grace_term), (signal.SIGKILL, 5.0)):
        if proc.poll() is not None and not _group_alive(pgid):
            break
        if kill_group(pgid, sig):
            sent.append(sig.name)
        deadline = time.monotonic() + grace
        while time.monotonic() < deadline:
            if proc.poll() is not None and not _group_alive(pgid):
                break
            time.sleep(0.02)
    try:
        proc.wait(timeout=1.0)
    except subprocess.TimeoutExpired:
        pass
    return sent


_PR_SET_PDEATHSIG = 1
try:                                   # loaded here, not in the forked child
    _LIBC = ctypes.CDLL('libc.so.6', use_errno=True)
except OSError:
    _LIBC = None


def block_stop_signals() -> None:
    """preexec_fn part: SIGINT and SIGTERM blocked in the child (the mask is inherited through exec)
    until it installs its own handlers and unblocks them (the project's nodes do first thing,
    ``ffsm_interfaces.stopsignal``): a stop signal during the interpreter's start-up stays pending and
    is then a clean stop, not a KeyboardInterrupt traceback or a death by signal (nor lost, as an
    ignored one would be)."""
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})


#: console scripts that install ffsm_interfaces.stopsignal handlers at start (may be started with the
#: stop signals blocked, see block_stop_signals)
STOP_AWARE = frozenset({'ffsm_sim_node', 'ffsm_nmpc_node', 'virtual_leader_node', 'obstacle_node',
                        'ffsm_recorder'})


def node_preexec() -> None:
    """preexec_fn for the project's node processes: parent-death signal, stop signals blocked
    until the node's own handlers are in."""
    set_parent_death_signal()
    block_stop_signals()


def preexec(stop_aware: bool, nice: int = 0):
    """The preexec_fn of a graph process: :func:`node_preexec` for the project's stop-aware nodes,
    else :func:`set_parent_death_signal`; then ``os.nice(nice)`` (before exec, so every thread of
    the process inherits it)."""
    base = node_preexec if stop_aware else set_parent_death_signal

    def run() -> None:
        base()
        if nice:
            os.nice(int(nice))
    return run


def set_parent_death_signal(sig: int = signal.SIGTERM) -> None:
    """preexec_fn for Popen: the child receives ``sig`` when the thread that started it dies, so a
    launcher killed with SIGKILL still takes its nodes down. Linux only; a no-op elsewhere."""
    if _LIBC is not None:
        _LIBC.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
