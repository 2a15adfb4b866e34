"""Test-side rclpy nodes, shared by the graph and node tests.

``TestSideNode`` is a node in its own ``rclpy.Context`` with a single-threaded executor: the test
creates its publishers and subscriptions on ``self.node`` and spins with :meth:`spin_until` /
:meth:`spin_for`; :meth:`close` tears everything down. ``stop_node`` stops a node process started
by a test (process group SIGINT -> SIGTERM -> SIGKILL) and returns what it printed.

rclpy is imported when a node is made, so collecting the tests needs no ROS.
"""
from __future__ import annotations

import subprocess
import time
from typing import Callable

__all__ = ['TestSideNode', 'stop_node', 'exit_output']


class TestSideNode:
    """A test-side node in its own context (``self.rclpy``, ``self.ctx``, ``self.node``, ``self.executor``)."""

    __test__ = False          # not a test class for pytest

    spin_step_s = 0.02        # executor wait per round in spin_until [s]

    def __init__(self, name: str, take_loop: bool = False, **node_kwargs) -> None:
        """``take_loop``: serve the subscriptions with ``ffsm_interfaces.spin.TakeLoop`` (every
        pending message per wake; services, timers and events every 0.1 s) instead of one callback
        per ``spin_once``: a watcher of the 100 Hz topics that must not fall behind a graph faster
        than real time (a reliable keep-last writer drops what a slow reader has not taken)."""
        import rclpy
        import rclpy.executors
        self.rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node(name, context=self.ctx, **node_kwargs)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._take_loop = take_loop
        self._loop = None

    def spin_until(self, cond: Callable[[], bool], timeout: float) -> bool:
        """Spin until ``cond()`` is true or ``timeout`` [s] of wall time passed; returns ``cond()``."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if cond():
                return True
            if self._take_loop:
                from ffsm_interfaces.spin import TakeLoop
                if self._loop is None:
                    self._loop = TakeLoop(self.node, executor=self.executor)
                now = time.monotonic()
                self._loop.housekeeping(now)
                if self._loop.wait(min(self.spin_step_s, self._loop.time_to_housekeeping(now))):
                    self._loop.take_pending()
            else:
                self.executor.spin_once(timeout_sec=self.spin_step_s)
        return cond()

    def spin_for(self, seconds: float) -> None:
        """Serve callbacks for ``seconds`` [s] of wall time."""
        self.spin_until(lambda: False, seconds)

    def close(self) -> None:
        if self._loop is not None:
            self._loop.shutdown()              # (shuts the executor down too)
            self._loop = None
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.ctx)


def stop_node(proc: subprocess.Popen) -> str:
    """Stop a node process (its whole process group) and return its captured output."""
    from ffsm_graph import procs
    procs.stop_group(proc)
    out = proc.stdout.read() if proc.stdout else ''
    proc.wait(timeout=10)
    return out


def exit_output(proc: subprocess.Popen, timeout: float = 30.0) -> str:
    """Wait for a node process that should exit by itself (e.g. on an invalid parameter) and return
    what it printed; a process still running after ``timeout`` [s] is stopped (its return code is
    then not the one the test expects)."""
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        out = stop_node(proc)
    return out
