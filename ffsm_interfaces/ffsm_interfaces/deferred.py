"""A periodic report that waits for the quiet part of the control period (pure: no rclpy; issue 16).

Building and publishing ``/diagnostics`` costs the simulator ~1.1 ms and the controller ~0.4 ms
(p50; percentiles over 10 000 samples, dozens of key/value strings). Run from a free-running 1 Hz
timer, it lands at a random phase of the 10 ms period, and about one time in three inside the
window between the state's stamp and the command's arrival: one tick a second late by that much,
which is exactly the p99 of a 100 Hz loop. So the report is only *requested* at its period and
published at the node's next quiet point (the simulator: the command of the tick handled; the
controller: its command sent), or once it has waited ``max_defer_s`` (a graph that stalled).

    rep = DeferredReport(max_defer_s=0.02)
    if rep.request(now, busy=awaiting_command):   # the period came
        publish()
    ...
    if rep.quiet():                               # a quiet point
        publish()
    if rep.overdue(now):                          # a point where the node is waiting anyway
        publish()
"""
from __future__ import annotations

__all__ = ['DeferredReport']


class DeferredReport:
    """``request`` at the report's period, ``quiet`` at each quiet point, ``overdue`` at a point
    where waiting longer makes no sense. Each returns True when the report should go out now;
    a requested report goes out exactly once."""

    def __init__(self, max_defer_s: float) -> None:
        if not max_defer_s >= 0.0:
            raise ValueError(f'max_defer_s must be >= 0, got {max_defer_s!r}')
        self.max_defer_s = float(max_defer_s)
        self.pending_since: float | None = None
        self.deferred = 0          # reports that waited for a quiet point
        self.forced = 0            # reports that went out overdue

    @property
    def pending(self) -> bool:
        return self.pending_since is not None

    def request(self, now: float, busy: bool) -> bool:
        """The period came at ``now`` [s]: True = publish now (the node is not in the critical part
        of a tick); else it waits for :meth:`quiet` / :meth:`overdue`."""
        if not busy:
            self.pending_since = None
            return True
        if self.pending_since is None:
            self.pending_since = float(now)
            self.deferred += 1
        return False

    def quiet(self) -> bool:
        """A quiet point: True (once) if a report is waiting."""
        if self.pending_since is None:
            return False
        self.pending_since = None
        return True

    def overdue(self, now: float) -> bool:
        """True (once) if a report has waited ``max_defer_s`` or more."""
        if self.pending_since is None or now - self.pending_since < self.max_defer_s:
            return False
        self.pending_since = None
        self.forced += 1
        return True

    def time_to_overdue(self, now: float) -> float:
        """Seconds until a waiting report is overdue (inf if none waits)."""
        if self.pending_since is None:
            return float('inf')
        return max(0.0, self.pending_since + self.max_defer_s - now)
