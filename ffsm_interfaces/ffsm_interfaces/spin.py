"""Spinning a node with the cheaper executor (node-side: imports rclpy when called).

rclpy's ``SingleThreadedExecutor`` rebuilds its wait set in Python on every ``spin_once`` (every
subscription, timer, service and QoS event handler of the node, parameter services included);
on this project's nodes that costs about 135 us of CPU per received message more than the C++
``rclpy.experimental.EventsExecutor`` (docs/performance.md). :func:`make_executor` returns an
EventsExecutor when the installed rclpy has one (7.1.4 and later), else a SingleThreadedExecutor;
:func:`spin` spins one node until its context shuts down.

:class:`TakeLoop` is the controller's loop: one reused wait set over a node's subscriptions, messages
taken directly (no executor on the hot path; the executor only serves services/timers every 0.1 s).
:func:`spin` / :func:`spin_guarded` (the simulator, the leader, the obstacle node) use it too, with
the node's timers in the wait set (:func:`spin_take`): the executor's per-``spin_once`` wait-set
rebuild was about half of those nodes' CPU (docs/performance.md, third round).

Two properties of the EventsExecutor of rclpy 7.1.5 that matter here: ``spin()`` never fires
timers (so :func:`spin` loops on ``spin_once``), and it serves ready callbacks in arrival order
(FIFO), not in creation order.
"""
from __future__ import annotations

import os
from typing import Any

__all__ = ['make_executor', 'spin', 'spin_guarded', 'spin_take', 'take_loop_enabled', 'events_executor_available',
           'TakeLoop', 'guard_inputs', 'input_key', 'install_gate']


def input_key(topic: str) -> str:
    """Counter key of an input topic: ``/ffsm/torque_cmd`` -> ``torque_cmd``, ``/clock`` -> ``clock``,
    ``/leader/ground_truth`` -> ``leader_ground_truth``, ``/obstacles/states`` -> ``obstacles``."""
    special = {'/obstacles/states': 'obstacles', '/ffsm/start': 'start'}
    if topic in special:
        return special[topic]
    parts = [p for p in topic.split('/') if p]
    if parts and parts[0] == 'ffsm':
        parts = parts[1:]
    return '_'.join(parts) or 'root'


def guard_inputs(node: Any, gate: Any, on_reject: Any) -> None:
    """Check the publisher of every message on the node's subscriptions that ``gate``
    (``ffsm_interfaces.admission.PublisherGate``) guards, rclpy's own ``/clock`` subscription
    (``use_sim_time``) included: :class:`TakeLoop` takes those messages with their publisher GID
    (``ffsm_interfaces.gidtake``), and a message the gate refuses is dropped before its callback and
    reported as ``on_reject(topic, reason)``. The executor never serves these subscriptions (they
    are moved into a callback group that never executes), so the check cannot be bypassed by the
    housekeeping ``spin_once``. The A/B executor loop (``FFSM_SPIN=executor``) cannot check
    (rclpy's take gives no GID): :func:`install_gate` refuses to start a node in it unless
    ``allow_foreign_publishers`` is true."""
    node.ffsm_gate = (gate, on_reject)


def install_gate(node: Any, values: Any, on_reject: Any, unchecked_loop: str | None = None) -> Any:
    """Build the node's ``PublisherGate`` from its ``PUBLISHER_SPECS`` parameter values
    (``ffsm_interfaces.admission``), with the ROS graph as the GID -> node lookup, and
    :func:`guard_inputs` it. Returns the gate.

    ``unchecked_loop``: the environment setting that selected a loop without the publisher check
    (default: ``FFSM_SPIN=executor`` / ``FFSM_EXECUTOR=events`` when set, see
    :func:`take_loop_enabled`), or None. Such a loop (an A/B debug path, docs/performance.md) is
    refused with a ConfigError naming ``allow_foreign_publishers`` unless that is true: the node
    never runs with a publisher check that silently does nothing."""
    from ffsm_interfaces.admission import PublisherGate, gate_config
    from ffsm_model.errors import ConfigError
    cfg = gate_config(values)
    if unchecked_loop is None and not take_loop_enabled():
        unchecked_loop = ('FFSM_EXECUTOR=events' if os.environ.get('FFSM_EXECUTOR', '').strip().lower() == 'events'
                          else 'FFSM_SPIN=executor')
    if unchecked_loop and not cfg.allow_foreign:
        raise ConfigError('allow_foreign_publishers', f'{unchecked_loop} selects an A/B executor loop that '
                          'cannot check input publishers; set allow_foreign_publishers:=true to run it '
                          '(debug only), or unset it', False)

    def lookup(topic: str):
        return [(bytes(bytearray(i.endpoint_gid)), i.node_name) for i in node.get_publishers_info_by_topic(topic)]
    gate = PublisherGate(cfg.publishers, lookup, allow_foreign=cfg.allow_foreign)
    guard_inputs(node, gate, on_reject)
    return gate


class _TakenHere:
    """Callback group of the subscriptions a :class:`TakeLoop` serves itself (publisher check):
    the executor never runs them."""

    def __init__(self) -> None:
        from rclpy.callback_groups import CallbackGroup

        class Never(CallbackGroup):
            def can_execute(self, entity) -> bool:   # noqa: ARG002
                return False

            def beginning_execution(self, entity) -> bool:   # noqa: ARG002
                return False

            def ending_execution(self, entity) -> None:   # noqa: ARG002
                return None
        self.group = Never()


_TAKEN_HERE: _TakenHere | None = None


def _taken_here_group() -> Any:
    global _TAKEN_HERE
    if _TAKEN_HERE is None:
        _TAKEN_HERE = _TakenHere()
    return _TAKEN_HERE.group


_REFUSED = object()        # a guarded take whose message the gate refused (dropped, counted)


def events_executor_available() -> bool:
    try:
        from rclpy.experimental import EventsExecutor  # noqa: F401
    except ImportError:
        return False
    return True


def make_executor(context: Any = None, prefer_events: bool | None = None) -> Any:
    """An EventsExecutor (if available and ``prefer_events``), else a SingleThreadedExecutor.

    ``prefer_events`` None: true only if the environment has ``FFSM_EXECUTOR=events`` (opt-in, for A/B
    measurements, docs/performance.md)."""
    if prefer_events is None:
        prefer_events = os.environ.get('FFSM_EXECUTOR', 'single').strip().lower() == 'events'
    if prefer_events and events_executor_available():
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    from rclpy.executors import SingleThreadedExecutor
    return SingleThreadedExecutor(context=context)


def take_loop_enabled() -> bool:
    """The lean loop (:func:`spin_take`) is the default for :func:`spin` / :func:`spin_guarded`;
    ``FFSM_SPIN=executor`` (or ``FFSM_EXECUTOR=events``) in the environment selects the executor
    loop, kept for A/B measurements (docs/performance.md)."""
    if os.environ.get('FFSM_EXECUTOR', 'single').strip().lower() == 'events':
        return False
    return os.environ.get('FFSM_SPIN', 'take').strip().lower() != 'executor'


def spin_take(node: Any, on_error: Any = None) -> None:
    """Spin ``node`` with a :class:`TakeLoop` that also waits on the node's timers, until its context
    shuts down. Per wakeup: housekeeping (services, QoS events, every 0.1 s), the due timers, then
    the received messages (the executor's order: timers before subscriptions, subscriptions in
    creation order). ``on_error(exc)``: called for a ValueError/TypeError/OverflowError escaping a
    callback (the message is dropped, the loop goes on); without it the exception propagates."""
    import time

    from ffsm_interfaces import stopsignal
    loop = TakeLoop(node, timers=True)
    try:
        while node.context.ok() and not stopsignal.requested():
            try:
                now = time.monotonic()
                loop.housekeeping(now)
                ready = loop.wait(loop.time_to_housekeeping(now))
                loop.serve_timers()
                if ready:
                    loop.take_pending()
            except (ValueError, TypeError, OverflowError) as exc:
                if on_error is None:
                    raise
                on_error(exc)
    finally:
        loop.shutdown()


def spin(node: Any, timeout_sec: float = 0.1) -> None:
    """Spin ``node`` until its context shuts down (SIGINT through rclpy's handler, or shutdown())."""
    from ffsm_interfaces import stopsignal
    if take_loop_enabled():
        return spin_take(node)
    executor = make_executor(node.context)
    executor.add_node(node)
    try:
        while node.context.ok() and not stopsignal.requested():
            executor.spin_once(timeout_sec=timeout_sec)
    finally:
        executor.shutdown()


def spin_guarded(node: Any, timeout_sec: float = 0.1) -> None:
    """Spin ``node`` like :func:`spin`, except that an exception escaping a callback is logged (at most
    every 5 s) and counted in ``node.callback_exceptions`` instead of killing the node: rclpy's own
    TimeSource raises ValueError on a /clock with a negative time, which any participant can publish."""
    import time
    last_log = [-1e9]

    def on_error(exc: BaseException) -> None:
        node.callback_exceptions += 1
        if time.monotonic() - last_log[0] > 5.0:
            last_log[0] = time.monotonic()
            node.get_logger().error(f'message dropped, callback failed ({type(exc).__name__}: {exc})')

    from ffsm_interfaces import stopsignal
    if take_loop_enabled():
        return spin_take(node, on_error)
    executor = make_executor(node.context)
    executor.add_node(node)
    try:
        while node.context.ok() and not stopsignal.requested():
            try:
                executor.spin_once(timeout_sec=timeout_sec)
            except (ValueError, TypeError, OverflowError) as exc:
                on_error(exc)
    finally:
        executor.shutdown()


def freeze_heap() -> None:
    """After a node's start-up: collect once, then move every object alive (the imports - rclpy,
    numpy, numba - the node, its controller) to the garbage collector's permanent generation. A full
    collection of a simulator process walked ~130 000 objects in 30-65 ms: a stall of several
    periods whenever one came due; frozen, the control loop's collections walk only what it made."""
    import gc
    gc.collect()
    gc.freeze()


def run_node(node_factory: Any, name: str, args: list[str] | None = None, spin_fn: Any = None) -> int:
    """The console-script body shared by the nodes (ros2/demos idiom): init, build the node, spin,
    clean up. Returns 0 on a clean stop (Ctrl-C, SIGTERM, external shutdown) and 2 when the node's
    parameters are invalid (ConfigError, logged as one line naming the parameter). SIGINT / SIGTERM
    only set ``ffsm_interfaces.stopsignal``'s flag (rclpy's own handlers are off: they shut the context
    down under a running callback), so the stop is clean at any moment."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    from ffsm_interfaces import stopsignal
    from ffsm_model.errors import ConfigError
    stopsignal.install()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        node = node_factory()
        freeze_heap()
        (spin_fn or spin_guarded)(node)
    except ConfigError as exc:
        rclpy.logging.get_logger(name).error(f'invalid parameter: {exc}')
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


class TakeLoop:
    """A lean wait/serve loop for one node: one wait set, reused, holding only the node's
    subscriptions (and the SIGINT guard condition); ready messages are taken from the subscriptions
    directly and handed to their callbacks (no executor tasks, no per-call wait-set construction).

    Why: the ``SingleThreadedExecutor`` builds a new wait set in Python on every ``spin_once`` that
    starts a new wait (every subscription, timer, service, guard condition and QoS event handler of
    the node: ~40 entities with the parameter services) and wraps each callback in a task; on the
    controller node that was ~40 % of its CPU (docs/performance.md). Here a wait costs a handful of
    C calls, and :meth:`take_pending` (the lockstep drain) costs one ``take`` per subscription and
    round.

    Semantics kept from the executor: subscriptions are served in creation order, one message per
    subscription per round (rounds repeat until one takes nothing), so a burst is served
    interleaved, never reordered within a topic; an exception in a callback propagates to the caller
    (the message is consumed, as with ``spin_once``). Everything else the node has (parameter
    services, QoS event handlers, timers, guard conditions) is served by :meth:`housekeeping`
    (``executor.spin_once(timeout_sec=0)``) every ``housekeeping_s``, which the caller runs from
    its loop; node timers therefore fire with up to ``housekeeping_s`` of jitter (the controller
    schedules its diagnostics itself instead).

    Uses rclpy's own wait-set binding (``rclpy_implementation.WaitSet``, what the executors use);
    checked with rclpy 7.1.5 (Jazzy).
    """

    def __init__(self, node: Any, executor: Any = None, housekeeping_s: float = 0.1,
                 timers: bool = False) -> None:
        """``timers``: the node's timers go into the wait set too and :meth:`serve_timers` runs the
        ready ones (on time, not only at housekeeping); without it they fire from housekeeping."""
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.impl.implementation_singleton import rclpy_implementation
        from rclpy.signals import SignalHandlerGuardCondition
        self.node = node
        self._impl = rclpy_implementation
        self._gc = SignalHandlerGuardCondition(node.context)
        if executor is None:
            executor = SingleThreadedExecutor(context=node.context)
            executor.add_node(node)
        self.executor = executor
        self.housekeeping_s = float(housekeeping_s)
        self._next_housekeeping = 0.0
        self._with_timers = bool(timers)
        self._timers_ready: list[Any] = []
        self._gid_takers: dict[int, Any] = {}
        self._refresh()

    def _refresh(self) -> None:
        """(Re)collect the node's subscriptions (creation order) and size the wait set."""
        from rclpy.subscription import Subscription
        subs = list(self.node.subscriptions)
        self._subs = subs
        self._handles = [s.handle for s in subs]
        self._pointers = [h.pointer for h in self._handles]
        self._ready: set[int] | None = None          # the ready subscriptions of the last wait
        guard = getattr(self.node, 'ffsm_gate', None)
        self._takers = []
        for s in subs:
            msg_only = s._callback_type is Subscription.CallbackType.MessageOnly
            if getattr(self.node, 'ffsm_gid_info', False):
                take = self._gid_info_take(s)
                msg_only = False
            elif guard is not None and guard[0].guards(s.topic_name):
                take = self._guarded_take(s, *guard)
            else:
                take = s.handle.take_message
            self._takers.append((take, s.msg_type, s.raw, s.callback, msg_only))
        self._timers = list(self.node.timers) if self._with_timers else []
        self._timer_handles = [t.handle for t in self._timers]
        self._ws = self._impl.WaitSet(len(subs), 1, len(self._timers), 0, 0, 0, self.node.context.handle)

    def _guarded_take(self, sub: Any, gate: Any, on_reject: Any) -> Any:
        """A take function for ``sub`` that checks the publisher (see :func:`guard_inputs`)."""
        from rclpy.serialization import deserialize_message

        from ffsm_interfaces.gidtake import GidTaker
        sub.callback_group = _taken_here_group()
        taker = self._gid_takers.get(id(sub))
        if taker is None or taker.subscription is not sub:
            taker = self._gid_takers[id(sub)] = GidTaker(sub)
        topic = sub.topic_name

        def take(msg_type: Any, raw: bool) -> Any:
            got = taker.take()
            if got is None:
                return None
            data, gid = got
            reason = gate.check(topic, gid)
            if reason is not None:
                on_reject(topic, reason)
                return _REFUSED
            return (data if raw else deserialize_message(data, msg_type)), {}
        return take

    def _gid_info_take(self, sub: Any) -> Any:
        """``node.ffsm_gid_info`` (the recorder): every message is passed on with
        ``{'publisher_gid': bytes}`` as its message info (the callback takes two arguments)."""
        from rclpy.serialization import deserialize_message

        from ffsm_interfaces.gidtake import GidTaker
        sub.callback_group = _taken_here_group()
        taker = self._gid_takers.get(id(sub))
        if taker is None or taker.subscription is not sub:
            taker = self._gid_takers[id(sub)] = GidTaker(sub)

        def take(msg_type: Any, raw: bool) -> Any:
            got = taker.take()
            if got is None:
                return None
            data, gid = got
            return (data if raw else deserialize_message(data, msg_type)), {'publisher_gid': gid}
        return take

    def wait(self, timeout_s: float) -> bool:
        """Block until a subscription has a message or (``timers``) a timer is due (or the timeout
        [s], or SIGINT). True if a subscription is ready."""
        ws = self._ws
        ws.clear_entities()
        for h in self._handles:
            ws.add_subscription(h)
        for h in self._timer_handles:
            ws.add_timer(h)
        ws.add_guard_condition(self._gc.handle)
        ws.wait(max(0, int(timeout_s * 1e9)))
        if self._timer_handles:
            ready = ws.get_ready_entities('timer')
            self._timers_ready = [t for t in self._timers if t.handle.pointer in ready] if ready else []
        ready = ws.get_ready_entities('subscription')
        self._ready = set(ready)
        return bool(ready)

    def serve_timers(self) -> int:
        """Run the callbacks of the timers the last :meth:`wait` found due (as the executor does:
        ``call_timer`` then the callback; a timer cancelled or already served meanwhile is
        skipped). Returns how many ran."""
        ready, self._timers_ready = self._timers_ready, []
        n = 0
        for tmr in ready:
            h = tmr.handle
            if h.is_timer_ready():
                h.call_timer()
                n += 1
                tmr.callback()
        return n

    def take_pending(self, max_messages: int = 1_000_000) -> int:
        """Serve the messages already received: rounds over the subscriptions in creation order, one
        message each, until a round takes nothing or ``max_messages`` were taken. Returns the count.

        Right after a :meth:`wait` only the subscriptions that wait found ready are taken from, and
        a subscription leaves the rounds at its first empty take: a message that arrives on another
        one meanwhile is served after the next wait (which returns at once for it). Without a wait
        since the last call, every subscription is tried. Why: a take on an empty subscription costs
        ~10 us, and the recorder's 18 subscriptions, tried twice per wake, were ~1.6 ms of its CPU
        per lockstep tick (docs/performance.md)."""
        if self._ready is not None:
            ready, self._ready = self._ready, None
            active = [t for t, p in zip(self._takers, self._pointers) if p in ready]
        else:
            active = list(self._takers)
        n = 0
        while active and n < max_messages:
            still = []
            for entry in active:
                take, msg_type, raw, callback, msg_only = entry
                got = take(msg_type, raw)
                if got is None:
                    continue
                still.append(entry)
                n += 1
                if got is _REFUSED:
                    pass
                elif msg_only:
                    callback(got[0])
                else:
                    callback(*got)
                if n >= max_messages:
                    break
            active = still
        return n

    def housekeeping(self, now: float) -> None:
        """Every ``housekeeping_s`` (monotonic ``now`` [s]): one ``executor.spin_once(timeout_sec=0)``
        for services, QoS events, timers; then re-collect the subscriptions (a parameter change can
        add one, e.g. ``use_sim_time``'s ``/clock``)."""
        if now < self._next_housekeeping:
            return
        self._next_housekeeping = now + self.housekeeping_s
        try:
            self.executor.spin_once(timeout_sec=0.0)
        finally:
            if len(self._subs) != sum(1 for _ in self.node.subscriptions) or (
                    self._with_timers and len(self._timers) != sum(1 for _ in self.node.timers)):
                self._refresh()

    def time_to_housekeeping(self, now: float) -> float:
        return max(0.0, self._next_housekeeping - now)

    def shutdown(self) -> None:
        for taker in self._gid_takers.values():
            taker.close()
        self._gid_takers.clear()
        try:
            self._gc.destroy()
        except Exception:                              # already gone with the context
            pass
        self.executor.shutdown()
