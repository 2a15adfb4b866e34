"""Publishing a lockstep tick ahead of the clock (pure: no rclpy; tested in tests/test_ahead.py).

The graph's contract for the nodes whose output depends on time only (the virtual leader, the
obstacle node; issue 16): on ``/clock`` t_k such a node publishes the messages of tick
t_{k+1} = t_k + T as well, so the simulator and the controller, which pair inputs by stamp, have
them before they need them. Tick t_k itself is published only if it was not already (the first
clocks, an irregular step). T is the **smallest** step between two clock values seen: ``/clock`` is
keep-last 1, so a node that lags behind sees a skipped value as a double step, and predicting with
that step would publish t + 2T before t + T (out of order: that broke determinism once). A repeated
clock value re-publishes what was published for it and ahead of it (a simulator that missed them
can proceed); a clock that goes back (a restarted simulator) starts over.

:class:`TicksAhead` decides; the node computes and serializes the messages of a tick, publishes
them and hands them back with :meth:`TicksAhead.keep`.
"""
from __future__ import annotations

from typing import Any, Generic, NamedTuple, TypeVar

__all__ = ['TicksAhead', 'ClockAction']

P = TypeVar('P')


class ClockAction(NamedTuple):
    """What to do on one ``/clock`` value: nothing but count it (``refused``: a negative time),
    send stored messages again (``republish``, in stamp order), or compute and publish the ticks
    ``compute`` [ns], in this order."""
    refused: bool = False
    republish: tuple[Any, ...] = ()
    compute: tuple[int, ...] = ()


class TicksAhead(Generic[P]):
    """The ticks published so far (the newest: the current one and the one ahead), with their
    serialized messages ``P``."""

    def __init__(self) -> None:
        self.last_clock_ns: int | None = None
        self.step_ns: int | None = None          # the clock's period [ns], once two values were seen
        self.repeats = 0
        self._kept: dict[int, P] = {}

    def on_clock(self, t_ns: int) -> ClockAction:
        """The node received ``/clock`` = ``t_ns`` [ns]."""
        if t_ns < 0:                    # not a time (rclpy's TimeSource refuses it too)
            return ClockAction(refused=True)
        if t_ns == self.last_clock_ns:
            self.repeats += 1
            return ClockAction(republish=tuple(self._kept[s] for s in sorted(self._kept) if s >= t_ns))
        prev, self.last_clock_ns = self.last_clock_ns, t_ns
        if prev is not None and t_ns < prev:      # the clock went back (a restarted simulator)
            self._kept.clear()
            self.step_ns = None
            prev = None
        out = []
        if t_ns not in self._kept:
            out.append(t_ns)
        if prev is not None:
            step = t_ns - prev
            self.step_ns = step if self.step_ns is None else min(self.step_ns, step)
            nxt = t_ns + self.step_ns
            if nxt not in self._kept:
                out.append(nxt)
        for stamp in [s for s in self._kept if s < t_ns]:
            del self._kept[stamp]
        return ClockAction(compute=tuple(out))

    def keep(self, stamp_ns: int, payload: P) -> None:
        """The message published for tick ``stamp_ns`` (re-sent on a repeated clock)."""
        self._kept[stamp_ns] = payload

    def kept_stamps(self) -> list[int]:
        return sorted(self._kept)
