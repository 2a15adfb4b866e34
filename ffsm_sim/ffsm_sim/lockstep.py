"""The simulator's lockstep tick state machine (pure: no ROS; tested without DDS in
tests/test_sim_lockstep.py). Stamps are integers [ns]; ``now`` is a monotonic wall time [s].

Tick k has time ``t_k = k * period_ns``. A tick starts (:meth:`Lockstep.start_tick`: the node
publishes ``/clock`` t_k), waits for the inputs in ``wait_for`` stamped t_k (inputs stamped for a
later tick are kept: the leader and the obstacle node publish tick k+1 ahead, on ``/clock`` t_k),
then its state goes out (:meth:`take_state`). The command stamped t_k, once that state is out,
answers the tick (:meth:`command_verdict`); the node integrates one period and :meth:`advance` s to
k+1 (unless the run is at ``stop_at_ns``: the last state is held). With no progress for
``resend_s`` (wall), tick k is re-published (:meth:`resend_due`). Two stamps within
``TICK_MATCH_NS`` are the same tick.
"""
from __future__ import annotations

import math
from typing import Iterable

__all__ = ['Lockstep', 'TICK_MATCH_NS', 'MAX_KEPT']

#: stamps closer than this [ns] name the same tick
TICK_MATCH_NS = 1000
#: at most this many stamps are kept per input (ahead means one or two ticks)
MAX_KEPT = 64


class Lockstep:
    """State of the lockstep handshake. ``started``: False while tick 0 waits for the run's start
    signal (:meth:`start`). ``stop_at_ns``: 0, or the first tick time at which the run holds."""

    def __init__(self, period_ns: int, wait_for: Iterable[str], resend_s: float, stop_at_ns: int = 0,
                 started: bool = True) -> None:
        self.period_ns = int(period_ns)
        self.wait_for = tuple(wait_for)
        self.resend_s = float(resend_s)
        self.stop_at_ns = int(stop_at_ns)
        self.k = 0
        self.started = bool(started)
        self.stopped = False
        self.state_out = False
        self.waiting: set[str] = set()
        # stamps received per awaited input, from the current tick on
        self._got: dict[str, set[int]] = {w: set() for w in self.wait_for}
        self._last_progress = -math.inf

    @property
    def t_k_ns(self) -> int:
        return self.k * self.period_ns

    def _has(self, key: str, t_ns: int) -> bool:
        return any(abs(s - t_ns) < TICK_MATCH_NS for s in self._got[key])

    def start(self) -> bool:
        """The start signal: True if it starts the run now (the node then starts tick 0)."""
        if self.started:
            return False
        self.started = True
        return True

    def start_tick(self, now: float) -> str:
        """Tick k begins (the node publishes ``/clock`` t_k). Returns the counter to count:
        ``lockstep_inputs_ahead`` (every input of the tick was in already) or
        ``lockstep_inputs_awaited``."""
        t_k = self.t_k_ns
        for got in self._got.values():
            got.difference_update([s for s in got if s < t_k - TICK_MATCH_NS])
        self.waiting = {w for w in self.wait_for if not self._has(w, t_k)}
        self.state_out = False
        self._last_progress = now
        return 'lockstep_inputs_awaited' if self.waiting else 'lockstep_inputs_ahead'

    def got_input(self, key: str, stamp_ns: int) -> bool:
        """An input ``key`` stamped ``stamp_ns``: kept if awaited and for this tick or a later one.
        True if the current tick was waiting for it (the node then tries :meth:`take_state`)."""
        if key not in self._got:
            return False
        t_k = self.t_k_ns
        if stamp_ns < t_k - TICK_MATCH_NS:
            return False
        got = self._got[key]
        if len(got) < MAX_KEPT:
            got.add(stamp_ns)
        if key in self.waiting and abs(stamp_ns - t_k) < TICK_MATCH_NS:
            self.waiting.discard(key)
            return True
        return False

    def take_state(self, now: float) -> bool:
        """True once per tick, when nothing is awaited any more: publish the state of t_k now."""
        if self.waiting or self.state_out:
            return False
        self.state_out = True
        self._last_progress = now
        return True

    def command_verdict(self, stamp_ns: int) -> str | None:
        """A valid command stamped ``stamp_ns``: None if it answers the tick (its state is out),
        else ``stale_stamp`` (an earlier tick) or ``future_stamp``."""
        if stamp_ns < self.t_k_ns:
            return 'stale_stamp'
        if not (stamp_ns == self.t_k_ns and self.state_out):
            return 'future_stamp'
        return None

    def at_stop(self) -> bool:
        """The run is at ``stop_at_ns``: do not advance (``stopped`` becomes True)."""
        if self.stop_at_ns > 0 and self.t_k_ns >= self.stop_at_ns:
            self.stopped = True
            return True
        return False

    def advance(self, now: float) -> str:
        """k += 1 and start that tick (:meth:`start_tick`; its counter is returned)."""
        self.k += 1
        return self.start_tick(now)

    def resend_due(self, now: float) -> bool:
        """No progress for ``resend_s``: True (re-publish tick k, and its state if it is out), and
        the wait starts again."""
        if not self.started or self.stopped or now - self._last_progress < self.resend_s:
            return False
        self._last_progress = now
        return True
