"""The simulator's realtime mode: which torque each period is integrated with, and the command
timing statistics (pure: no ROS; tested without DDS in tests/test_sim_realtime.py). Stamps and
clock readings are integers [ns]; ``mono`` is a monotonic wall time [s].

Each timer tick publishes the state stamped with the node clock. The period after a state is
integrated with the newest accepted command: as soon as the command answering that state arrives
(:meth:`Realtime.command` says ``integrate``; counted ``integrated_early``), else at the next tick
(:meth:`Realtime.tick`) with the command held (``missed_periods``, counted from the first command
on). A held command whose stamp is older than ``command_timeout_s`` is replaced by zero torque
(``zero_torque_timeouts``); before the first command the torque is zero too
(``ticks_before_first_command``). A valid command is refused when it answers no state published
(``future_stamp``) or is not newer than the command held (``stale_stamp``).

Measured here (docs/performance.md): command latency = arrival - the stamp of the state it
answers [ms], for the first answer to each state (``commands_late``: more than one period); a late
tick is a timer tick more than 1.5 periods after the previous one (the simulator itself late).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ffsm_sim.stats import Window

__all__ = ['Realtime', 'CommandVerdict', 'TickPlan']


class CommandVerdict(NamedTuple):
    reason: str | None      # 'stale_stamp' / 'future_stamp' (refused), None (accepted: it is held now)
    late: bool              # the first answer to a state, later than one period (commands_late)
    integrate: bool         # it answers the newest state: integrate that period now (integrated_early)


class TickPlan(NamedTuple):
    tau: np.ndarray | None  # (n,) [N m]: integrate the period that ends now with it; None: done already
    events: tuple[str, ...]  # counters to count: late_ticks, missed_periods, ticks_before_first_command,
    #                          zero_torque_timeouts


class Realtime:
    """State of the realtime mode; ``window``: the newest samples the percentiles are taken over."""

    def __init__(self, n: int, period_s: float, command_timeout_s: float, window: int) -> None:
        self.n = int(n)
        self.period_s = float(period_s)
        self.command_timeout_s = float(command_timeout_s)
        self.latency_ms = Window(window)
        self.tick_ms = Window(window)
        self.last_cmd: np.ndarray | None = None
        self.last_cmd_ns = -1
        self.last_state_ns = -1
        self._first = True
        self._last_tick_mono: float | None = None
        self._lat_stamp_ns = -1
        self._integrated_for = -1            # stamp of the state whose period is integrated already

    @property
    def awaiting_command(self) -> bool:
        """The newest state is out and its command has not come yet (once a controller answers):
        the part of the period the command's latency is measured over."""
        return self.last_cmd is not None and self.last_state_ns >= 0 and self._integrated_for != self.last_state_ns

    def command(self, stamp_ns: int, tau: np.ndarray, now_ns: int) -> CommandVerdict:
        """A command that passed the value checks, stamped ``stamp_ns``, received at ``now_ns``."""
        late = False
        if self._lat_stamp_ns < stamp_ns <= self.last_state_ns:      # first answer to a state we sent
            self._lat_stamp_ns = stamp_ns
            lat_ms = (now_ns - stamp_ns) * 1e-6
            self.latency_ms.add(lat_ms)
            late = lat_ms > self.period_s * 1e3
        if stamp_ns <= self.last_cmd_ns:
            return CommandVerdict('stale_stamp', late, False)
        if stamp_ns > self.last_state_ns:
            return CommandVerdict('future_stamp', late, False)
        self.last_cmd, self.last_cmd_ns = tau, stamp_ns
        integrate = stamp_ns == self.last_state_ns and self._integrated_for != stamp_ns
        if integrate:
            # the answer to the newest state: integrate the period now, while waiting for the tick,
            # so the next state goes out at the start of its period (issue 16). The same torque the
            # tick would apply (the newest accepted command at the tick), only earlier.
            self._integrated_for = stamp_ns
        return CommandVerdict(None, late, integrate)

    def tick(self, now_ns: int, mono: float) -> TickPlan:
        """The timer ticked: the plan for the period that ends now; the state published now is
        stamped ``now_ns``."""
        events = []
        if self._last_tick_mono is not None:
            dt_ms = (mono - self._last_tick_mono) * 1e3
            self.tick_ms.add(dt_ms)
            if dt_ms > 1.5e3 * self.period_s:
                events.append('late_ticks')
        self._last_tick_mono = mono
        tau = None
        if self._first:
            self._first = False
        elif self._integrated_for != self.last_state_ns:
            # the previous state was not answered in its period: hold the newest command until its
            # stamp is command_timeout_s old, zero torque only after that (the documented timeout)
            if 0 <= self.last_cmd_ns < self.last_state_ns:
                events.append('missed_periods')
            if self.last_cmd is not None and now_ns - self.last_cmd_ns <= self.command_timeout_s * 1e9:
                tau = self.last_cmd
            elif self.last_cmd is None:
                tau = np.zeros(self.n)                      # no command yet: not a timeout
                events.append('ticks_before_first_command')
            else:
                tau = np.zeros(self.n)
                events.append('zero_torque_timeouts')
        self.last_state_ns = now_ns
        return TickPlan(tau, tuple(events))
