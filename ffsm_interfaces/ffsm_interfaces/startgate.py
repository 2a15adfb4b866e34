"""The realtime start gate (issue 16): every node of a realtime run starts the scenario at the same
wall instant, as lockstep's start signal starts them at the same tick.

``./ffsm run`` (the run monitor, ``ffsm_interfaces.admission.RUN_MONITOR``) publishes one latched
``std_msgs/Header`` on ``/ffsm/start_at`` whose ``stamp`` is the start instant S (wall clock, ROS
system time), :data:`START_MARGIN_S` ahead of the moment it is published so that every node has it
before S. A node with ``realtime_start_topic`` set holds its periodic timers until then; at S it
resets them (their period then counts from S) and runs its first tick: the simulator's first state,
the leader's and the obstacle node's trajectory time 0 (their epoch *is* S, not the wall time of
their first tick). Realtime and lockstep runs of one scenario therefore see the same CF windows and
obstacle encounters, to within the timer jitter of a period.

Pure functions here (no rclpy at import); :func:`install` is the thin rclpy part the nodes call.
"""
from __future__ import annotations

import time
from typing import Any, Callable, Sequence

__all__ = ['START_MARGIN_S', 'MAX_WAIT_S', 'start_instant_ns', 'wait_plan', 'sleep_until_ns', 'install']

#: how far ahead of its publication the start instant lies [s] (every node must have it by then)
START_MARGIN_S = 0.5
#: a start instant further ahead than this is refused (a stale or hostile message) [s]
MAX_WAIT_S = 10.0


def start_instant_ns(now_ns: int, margin_s: float = START_MARGIN_S) -> int:
    """The start instant for a run opened at ``now_ns``: ``margin_s`` later, on a whole millisecond."""
    if not margin_s >= 0.0:
        raise ValueError(f'margin_s must be >= 0, got {margin_s!r}')
    t = int(now_ns) + int(round(margin_s * 1e9))
    return -(-t // 1_000_000) * 1_000_000


def wait_plan(start_ns: int, now_ns: int, max_wait_s: float = MAX_WAIT_S) -> tuple[str, float]:
    """What a node does with start instant ``start_ns`` received at ``now_ns``: ``('wait', s)`` (sleep
    ``s`` seconds, then start), ``('late', s)`` (S passed ``s`` seconds ago: start at once, epoch
    still S) or ``('refuse', s)`` (S lies more than ``max_wait_s`` ahead, or is not positive)."""
    d = (int(start_ns) - int(now_ns)) * 1e-9
    if start_ns <= 0 or d > max_wait_s:
        return 'refuse', d
    if d > 0:
        return 'wait', d
    return 'late', -d


def sleep_until_ns(start_ns: int, clock_ns: Callable[[], int] = time.time_ns) -> int:
    """Sleep until ``clock_ns() >= start_ns`` (coarse sleep, then a short spin); returns the time."""
    while True:
        now = clock_ns()
        left = start_ns - now
        if left <= 0:
            return now
        if left > 2_000_000:
            time.sleep((left - 1_000_000) * 1e-9)
        else:
            time.sleep(0)


def install(node: Any, topic: str, timers: Sequence[Any], on_start: Callable[[int], None],
            on_refused: Callable[[str], None] | None = None, phase_s: float = 0.0) -> Any:
    """Hold ``timers`` (cancelled) until the start instant arrives on ``topic``; then sleep until it
    (plus ``phase_s``), reset the timers (their period counts from there) and call
    ``on_start(start_ns)`` (the node's first tick; ``start_ns`` is S itself, the node's epoch, whatever
    the phase). Returns the subscription. The node's clock must be the system clock (realtime mode).

    ``phase_s``: the leader and the obstacle node tick half a control period after the simulator
    (``./ffsm run`` sets it), so their messages go out between the states instead of at the same
    instant, when the simulator and the controller need both cores."""
    from std_msgs.msg import Header

    from ffsm_interfaces import topics as T
    from ffsm_interfaces.convert import stamp_to_ns
    for t in timers:
        t.cancel()
    state = {'started': False}

    def now_ns() -> int:
        return node.get_clock().now().nanoseconds

    def cb(msg: Header) -> None:
        if state['started']:
            return
        start_ns = stamp_to_ns(msg.stamp)
        plan, d = wait_plan(start_ns, now_ns())
        if plan == 'refuse':
            if on_refused is not None:
                on_refused(f'start instant {d:.3f} s ahead (more than {MAX_WAIT_S} s) or not a time: ignored')
            return
        state['started'] = True
        if plan == 'wait' or phase_s > 0:
            sleep_until_ns(start_ns + int(round(phase_s * 1e9)), now_ns)
        for t in timers:
            t.reset()
        on_start(start_ns)

    return node.create_subscription(Header, topic, cb, T.qos(T.QOS_START))
