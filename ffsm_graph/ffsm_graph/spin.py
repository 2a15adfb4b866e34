"""Spinning a node with the cheaper executor (node-side: imports rclpy when called).

rclpy's ``SingleThreadedExecutor`` rebuilds its wait set in Python on every ``spin_once`` (every
subscription, timer, service and QoS event handler of the node, parameter services included);
on this project's nodes that costs about 135 us of CPU per received message more than the C++
``rclpy.experimental.EventsExecutor`` (docs/performance.md). :func:`make_executor` returns an
EventsExecutor when the installed rclpy has one (7.1.4 and later), else a SingleThreadedExecutor;
:func:`spin` spins one node until its context shuts down.

Two properties of the EventsExecutor of rclpy 7.1.5 that matter here: ``spin()`` never fires
timers (so :func:`spin` loops on ``spin_once``), and it serves ready callbacks in arrival order
(FIFO), not in creation order.
"""
from __future__ import annotations

import os
from typing import Any

__all__ = ['make_executor', 'spin', 'events_executor_available']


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


def spin(node: Any, timeout_sec: float = 0.1) -> None:
    """Spin ``node`` until its context shuts down (SIGINT through rclpy's handler, or shutdown())."""
    executor = make_executor(node.context)
    executor.add_node(node)
    try:
        while node.context.ok():
            executor.spin_once(timeout_sec=timeout_sec)
    finally:
        executor.shutdown()
