"""Real-time scheduling for the control loop's processes (``./ffsm run --rt``; issue 16; pure, no rclpy).

:func:`apply` puts every thread of the given processes (the simulator and the controller) under
``SCHED_FIFO`` at a priority (``os.sched_setscheduler``) and pins each process to a CPU
(``os.sched_setaffinity``; default :func:`default_cpu_plan`: one CPU per process, the last usable
ones, the simulator and the controller on different CPUs). Measured (docs/performance.md): both on
one CPU was worse (their 15 FIFO threads each - DDS receive, events - queue behind each other: 83
missed periods in 20 s, p99 35.6 ms) than one CPU each (3 missed, p99 4.9-6.2 ms) or no pinning
(0-2 missed, p99 5.4-5.5 ms). Each step is reported, and so is a refusal: ``SCHED_FIFO`` needs CAP_SYS_NICE or
an ``RLIMIT_RTPRIO`` (``ulimit -r``) of at least the priority; without it the run goes on at normal
priority and says so. The kernel's RT throttling (``/proc/sys/kernel/sched_rt_runtime_us``, 95 % of
each second by default) still bounds what the FIFO threads can take from the rest of the machine.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable, Mapping

__all__ = ['DEFAULT_PRIORITY', 'default_cpu_plan', 'threads_of', 'apply', 'policy_of']

DEFAULT_PRIORITY = 10


def default_cpu_plan(n: int) -> list[set[int]]:
    """One CPU for each of ``n`` processes: the last ``n`` usable CPUs, in order (fewer usable CPUs
    than processes: all on the last one)."""
    usable = sorted(os.sched_getaffinity(0))
    if n <= len(usable):
        return [{c} for c in usable[len(usable) - n:]]
    return [{usable[-1]} for _ in range(n)]


def threads_of(pid: int) -> list[int]:
    """Thread ids of process ``pid`` ([] if it is gone)."""
    try:
        return sorted(int(t.name) for t in Path(f'/proc/{int(pid)}/task').iterdir())
    except OSError:
        return []


def policy_of(tid: int) -> str:
    """'fifo', 'rr', 'other', ... for thread ``tid`` ('' if it is gone)."""
    try:
        pol = os.sched_getscheduler(tid)
    except OSError:
        return ''
    return {os.SCHED_FIFO: 'fifo', os.SCHED_RR: 'rr', os.SCHED_OTHER: 'other'}.get(pol, str(pol))


def apply(pids: Mapping[str, int | None], priority: int = DEFAULT_PRIORITY,
          cpus: Iterable[int] | None = None) -> tuple[bool, list[str]]:
    """SCHED_FIFO ``priority`` for every thread of every process in ``pids`` (name -> pid), and
    affinity: ``cpus`` for all of them, or (None) :func:`default_cpu_plan`. Returns
    ``(all_permitted, report lines)``; never raises for a refusal."""
    if not 1 <= int(priority) <= 99:
        raise ValueError(f'SCHED_FIFO priority must be 1..99, got {priority!r}')
    plan = default_cpu_plan(len(pids)) if cpus is None else [set(cpus) for _ in pids]
    lines: list[str] = []
    ok = True
    for (name, pid), cpu_set in zip(pids.items(), plan):
        if pid is None:
            lines.append(f'{name}: not running, nothing applied')
            ok = False
            continue
        tids = threads_of(pid)
        fifo_err = aff_err = None
        n_fifo = n_aff = 0
        for tid in tids:
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(int(priority)))
                n_fifo += 1
            except ProcessLookupError:
                continue
            except OSError as exc:          # PermissionError: no CAP_SYS_NICE / RLIMIT_RTPRIO
                fifo_err = fifo_err or exc
            try:
                os.sched_setaffinity(tid, cpu_set)
                n_aff += 1
            except ProcessLookupError:
                continue
            except OSError as exc:
                aff_err = aff_err or exc
        parts = []
        if fifo_err is None and n_fifo:
            parts.append(f'SCHED_FIFO priority {priority} on {n_fifo} thread(s)')
        else:
            ok = False
            why = f'{type(fifo_err).__name__}: {fifo_err.strerror or fifo_err}' if fifo_err else 'no threads'
            parts.append(f'SCHED_FIFO NOT permitted ({why}; needs CAP_SYS_NICE or ulimit -r >= {priority}): '
                         'normal priority')
        if aff_err is None and n_aff:
            parts.append(f'pinned to CPU {sorted(cpu_set)}')
        else:
            ok = False
            why = f'{type(aff_err).__name__}: {aff_err.strerror or aff_err}' if aff_err else 'no threads'
            parts.append(f'affinity NOT set ({why})')
        lines.append(f'{name} (pid {pid}): ' + ', '.join(parts))
    return ok, lines
