"""Clean stop on SIGINT / SIGTERM at any moment (pure standard library).

rclpy's own signal handler shuts the context down from inside the signal, while a callback may be
half-way through a publish: "publisher's context is invalid" and exit 1 (issue 15). The graph's
processes therefore run with rclpy's handlers off (``rclpy.init(signal_handler_options=NO)``) and
these: a signal only sets a flag (:func:`requested`); the spin loops (``ffsm_interfaces.spin``, the
controller's) check it at every wakeup (<= 0.1 s) and return, then the node is destroyed and the
context shut down in order, and the process exits 0.

The console scripts start in ``ffsm_interfaces.entry``, which calls :func:`install` before importing the
node (rclpy, numpy: ~1 s), so a signal during the imports is a clean stop as well; the launcher
starts the project's nodes with SIGINT/SIGTERM blocked (the mask is inherited through exec), so a
signal during the interpreter's own start-up stays pending until :func:`install` unblocks it
(``procs.block_stop_signals``).
"""
from __future__ import annotations

import signal
import threading

__all__ = ['install', 'requested', 'request', 'reset']

_EVENT = threading.Event()
_INSTALLED = False


def _handler(signum, frame) -> None:  # noqa: ARG001
    _EVENT.set()


def install() -> None:
    """Make SIGINT and SIGTERM set the stop flag (idempotent; main thread only)."""
    global _INSTALLED
    if _INSTALLED:
        return
    signal.signal(signal.SIGINT, _handler)
    signal.signal(signal.SIGTERM, _handler)
    # started with them blocked (procs.node_preexec): a signal that came meanwhile is delivered now
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    _INSTALLED = True


def installed() -> bool:
    return _INSTALLED


def requested() -> bool:
    """True once SIGINT or SIGTERM arrived (or :func:`request` was called)."""
    return _EVENT.is_set()


def request() -> None:
    _EVENT.set()


def reset() -> None:
    _EVENT.clear()
