"""What the controller node does with admitted inputs before a step (pure: no rclpy; tested without
DDS in tests/test_nmpc_pairing.py). Every stamp is an integer [ns].

- :class:`StateSlot`: the joint state waiting for its step. A repeat of the state answered last or
  of the one waiting is a duplicate (the simulator's lockstep resend); a state older than the one
  answered, or than a waiting state that is due, is ``stale_stamp``; a newer one supersedes the one
  waiting. A state stamped after the node's clock (sim time) waits until the clock reaches it, and a
  state that is due supersedes it.
- :class:`OdomBuffer`: the base odometry, newest 32, paired with a state by stamp
  (``odom_stamp_tolerance_s``). Older than the newest admitted: ``stale_stamp``; equal: a resend.
- :class:`TickInputs`: lockstep pairing by stamp (issue 16). The leader and the obstacle node publish
  the inputs of tick k+1 ahead, on ``/clock`` t_k; an input stamped after the node's clock is held
  (at most 64) and applied just before the step on the first state stamped at or after it, by stamp
  and then arrival, so the step on state t_k sees exactly the inputs stamped <= t_k whatever order
  DDS delivered them in. The watermarks (newest stamp per input) tell which inputs of a tick are
  still missing: an input that came at each of the last two steps is expected for this one too.
- :class:`StartupHold`: before the first step of a lockstep process, hold until every tick input has
  its entitled publisher matched, at most ``lockstep_startup_wait_s``.
"""
from __future__ import annotations

from collections import deque
from typing import Callable, NamedTuple

import numpy as np

from ffsm_nmpc_node.inputs import is_due

__all__ = ['TICK_INPUTS', 'StateSlot', 'OdomRecord', 'OdomBuffer', 'TickInputs', 'StartupHold']

#: the inputs of a lockstep tick the controller pairs by stamp
TICK_INPUTS = ('leader_pose', 'leader_preview', 'obstacles')


class StateSlot:
    """The joint state waiting for its step (``pending``: ``(stamp_ns, theta (n,) [rad],
    theta_dot (n,) [rad/s])`` or None) and the stamp of the newest state answered."""

    def __init__(self) -> None:
        self.pending: tuple[int, np.ndarray, np.ndarray] | None = None
        self.answered_ns: int | None = None

    def repeat(self, stamp_ns: int) -> str | None:
        """``answered`` (the state answered last: send its command again), ``pending`` (the state
        already waiting) or None (a new stamp)."""
        if stamp_ns == self.answered_ns:
            return 'answered'
        if self.pending is not None and stamp_ns == self.pending[0]:
            return 'pending'
        return None

    def offer(self, stamp_ns: int, pos: np.ndarray, vel: np.ndarray, now_ns: int,
              use_sim_time: bool) -> str | None:
        """A checked new state: ``stale_stamp`` (refused: older than the state answered, or than
        the waiting state once that one is due), ``superseded`` (it replaces the waiting state) or
        None (it waits)."""
        p = self.pending
        if (self.answered_ns is not None and stamp_ns < self.answered_ns) or (
                p is not None and stamp_ns < p[0] and is_due(p[0], now_ns, use_sim_time)):
            return 'stale_stamp'
        self.pending = (stamp_ns, pos, vel)
        return 'superseded' if p is not None else None


class OdomRecord(NamedTuple):
    stamp_ns: int
    pose: np.ndarray     # (3,) x0 [m], y0 [m], psi0 [rad] in world
    twist: np.ndarray    # (3,) [m/s, m/s, rad/s]


class OdomBuffer:
    """The newest ``size`` admitted odometry messages, in stamp order."""

    def __init__(self, size: int = 32) -> None:
        self._d: deque[OdomRecord] = deque(maxlen=size)
        self.ever = False                # an odometry has been admitted (since the run started)
        self._waited_ns: int | None = None

    def add(self, stamp_ns: int, pose: np.ndarray, twist: np.ndarray) -> str | None:
        """Admit a checked odometry: ``stale_stamp`` if older than the newest (refused), None
        otherwise (equal to the newest: a resend, nothing changes)."""
        if self._d and stamp_ns <= self._d[-1].stamp_ns:
            return 'stale_stamp' if stamp_ns < self._d[-1].stamp_ns else None
        self._d.append(OdomRecord(stamp_ns, pose, twist))
        self.ever = True
        return None

    def pair(self, stamp_ns: int, tolerance_s: float) -> tuple[OdomRecord | None, str | None]:
        """The newest odometry within ``tolerance_s`` of ``stamp_ns``, and what to count when there
        is none: ``waiting_for_odom`` (none admitted yet; once per state), ``states_without_odom``
        (a newer one is in: this state's will never come, drop the state) or None (not yet)."""
        tol = tolerance_s * 1e9
        for rec in reversed(self._d):
            if abs(rec.stamp_ns - stamp_ns) <= tol:
                return rec, None
        if not self.ever:
            if self._waited_ns != stamp_ns:
                self._waited_ns = stamp_ns
                return None, 'waiting_for_odom'
            return None, None
        if self._d[-1].stamp_ns > stamp_ns + tol:
            return None, 'states_without_odom'
        return None, None


class TickInputs:
    """Lockstep tick inputs (``TICK_INPUTS``): the held ones and the watermarks (see the module
    docstring). ``on_drop()`` is called when a held input is dropped to keep at most ``max_held``."""

    def __init__(self, max_held: int = 64, on_drop: Callable[[], None] | None = None) -> None:
        self.max_held = int(max_held)
        self._on_drop = on_drop
        self.rx: dict[str, int] = {k: -1 for k in TICK_INPUTS}            # newest stamp received
        self._had: dict[str, tuple[bool, bool]] = {k: (False, False) for k in TICK_INPUTS}
        self._held: list[tuple[int, int, Callable[[], None]]] = []
        self._seq = 0

    def hold(self, key: str, stamp_ns: int, now_ns: int, use_sim_time: bool,
             apply: Callable[[], None]) -> bool:
        """Sim time, ``stamp_ns`` after the clock ``now_ns``: hold ``apply`` (called by
        :meth:`release` at its step); its arrival counts for the watermark at once. Returns True if
        held, False if it is to be applied now."""
        if not use_sim_time or stamp_ns <= now_ns:
            return False
        if len(self._held) >= self.max_held:      # bounded: ahead means one or two ticks per input
            self._held.pop(0)
            if self._on_drop is not None:
                self._on_drop()
        self._seq += 1
        self._held.append((stamp_ns, self._seq, apply))
        self.received(key, stamp_ns)
        return True

    def received(self, key: str, stamp_ns: int) -> None:
        """An input of ``key`` stamped ``stamp_ns`` is in (applied, or held)."""
        self.rx[key] = max(self.rx[key], stamp_ns)

    def held_stamps(self) -> list[int]:
        return sorted(h[0] for h in self._held)

    def release(self, upto_ns: int) -> list[Callable[[], None]]:
        """The held inputs stamped <= ``upto_ns``, by stamp then arrival (removed); the rest stay."""
        due = sorted((h for h in self._held if h[0] <= upto_ns), key=lambda h: (h[0], h[1]))
        if due:
            self._held = [h for h in self._held if h[0] > upto_ns]
        return [h[2] for h in due]

    def missing(self, stamp_ns: int) -> list[str]:
        """The inputs expected for the step on ``stamp_ns`` (in at each of the last two steps) that
        are not in yet."""
        return [k for k in TICK_INPUTS if all(self._had[k]) and self.rx[k] < stamp_ns]

    def arrived(self, keys: list[str], stamp_ns: int) -> bool:
        return all(self.rx[k] >= stamp_ns for k in keys)

    def note_step(self, stamp_ns: int) -> None:
        """The step on ``stamp_ns`` runs: remember which inputs were in for it."""
        for k in TICK_INPUTS:
            self._had[k] = (self._had[k][1], self.rx[k] >= stamp_ns)


class StartupHold:
    """Lockstep, before the first step of the process: hold the state (the simulator re-sends the
    tick) until every tick input has a matched entitled publisher, at most ``wait_s``
    (``lockstep_startup_wait_s``) after the node started. Otherwise the first ticks would depend on
    how fast DDS discovery matched the leader to this node (measured: a run braked its first 14
    ticks because the simulator, already matched to the leader, released them before this node had
    matched the leader's writers)."""

    def __init__(self) -> None:
        self.done = False
        self.holds = 0                  # 1 once a state was held

    def hold(self, use_sim_time: bool, steps: int, matched: Callable[[], bool], elapsed_s: float,
             wait_s: float) -> bool:
        """True: hold the state. ``matched()`` (asked only while it matters): every tick input has
        its entitled publisher; ``elapsed_s``: since the node started [s] (wall)."""
        if not use_sim_time or steps or self.done:
            return False
        if matched() or elapsed_s > wait_s:
            self.done = True
            return False
        self.holds = 1
        return True
