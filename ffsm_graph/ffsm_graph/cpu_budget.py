"""CPU budget per tick of a running graph, per node process (issue 16; pure, no rclpy).

CPU time is what a stage costs whatever the machine's load (wall times on a loaded 2-core machine
mostly measure the queue): for every node process, user + system time of all its threads from
``/proc/<pid>/stat`` (fields 14 and 15, in clock ticks) at two instants of the run, divided by the
ticks (states published) between them.

    budget = CpuBudget({'ffsm_sim': pid1, 'ffsm_nmpc': pid2, ...})   # first reading
    ...                                                               # the run
    budget.stop()                                                     # second reading
    budget.per_tick_ms(ticks)   # {'ffsm_sim': 2.1, ..., 'total': 9.8}
"""
from __future__ import annotations

import os
from typing import Mapping

__all__ = ['proc_cpu_s', 'CpuBudget']

_TCK = os.sysconf('SC_CLK_TCK') if hasattr(os, 'sysconf') else 100


def proc_cpu_s(pid: int | None) -> float | None:
    """User + system CPU seconds of process ``pid`` (all its threads); None if it is gone."""
    if pid is None:
        return None
    try:
        with open(f'/proc/{int(pid)}/stat', 'rb') as f:
            raw = f.read().decode(errors='replace')
    except OSError:
        return None
    # the command name (field 2) is in parentheses and may contain spaces: split after the last ')'
    rest = raw[raw.rfind(')') + 2:].split()
    try:
        return (int(rest[11]) + int(rest[12])) / _TCK     # utime, stime (fields 14, 15)
    except (IndexError, ValueError):
        return None


class CpuBudget:
    """CPU seconds of named processes between construction and :meth:`stop`."""

    def __init__(self, pids: Mapping[str, int | None]) -> None:
        self.pids = {name: pid for name, pid in pids.items() if pid is not None}
        self.start = {name: proc_cpu_s(pid) for name, pid in self.pids.items()}
        self.end: dict[str, float | None] = {}

    def stop(self) -> dict[str, float]:
        """Second reading; returns the CPU seconds per process (processes gone meanwhile left out)."""
        self.end = {name: proc_cpu_s(pid) for name, pid in self.pids.items()}
        return self.cpu_s()

    def cpu_s(self) -> dict[str, float]:
        out = {}
        for name, a in self.start.items():
            b = self.end.get(name)
            if a is not None and b is not None:
                out[name] = b - a
        return out

    def per_tick_ms(self, ticks: int) -> dict[str, float]:
        """CPU milliseconds per tick per process, and their ``total``; {} without ticks."""
        if ticks <= 0:
            return {}
        out = {name: 1e3 * s / ticks for name, s in sorted(self.cpu_s().items())}
        if out:
            out['total'] = sum(out.values())
        return out
