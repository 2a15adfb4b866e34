"""Virtual leader node: /leader/pose, /leader/preview (withheld during dropouts), /leader/ground_truth.

Thin adapter around :class:`virtual_leader.params.LeaderCore`. Lockstep (``use_sim_time`` true):
one tick per new ``/clock`` value (deduplicated by stamp; a repeated stamp re-publishes the same
ground-truth rows so a simulator that missed them can proceed). **Ahead of the clock** (issue 16):
the messages of tick k+1 depend only on its time, so on ``/clock`` t_k the node publishes tick
t_{k+1} = t_k + T as well (T = the smallest step between two clock values; tick t_k itself is
published only if it was not already, i.e. at the first clocks or after an irregular step). The
simulator and the controller pair these messages by stamp, so the leader's hop is off the tick's
critical path. Realtime: a wall timer at ``rate_hz``; trajectory time starts at the first tick, or
at the common start instant when ``realtime_start_topic`` is set (``ffsm_interfaces.startgate``).
``/diagnostics`` on a wall (steady) timer.

    virtual_leader_node --ros-args -p use_sim_time:=true -p "dropouts_yaml:='{windows: [[5, 7]]}'"
"""
from __future__ import annotations

import sys

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64MultiArray

from ffsm_interfaces import startgate
from ffsm_interfaces import topics as T
from ffsm_interfaces.cdr import labelled_row_cdr, path_cdr, pose_stamped_cdr
from ffsm_interfaces.convert import diagnostic_array, stamp_to_ns
from ffsm_interfaces.rosparams import declare_and_get, reject_unknown_overrides, resolve_clock_mode
from ffsm_interfaces.admission import PUBLISHER_REASONS, PUBLISHER_SPECS
from ffsm_interfaces.ahead import TicksAhead
from ffsm_interfaces.spin import input_key, install_gate, run_node
from virtual_leader.params import LEADER_SPECS, LeaderCore, LeaderTick, leader_config

__all__ = ['VirtualLeaderNode', 'main']

NODE_NAME = 'virtual_leader'


class VirtualLeaderNode(Node):
    """See the module docstring; raises ConfigError for an invalid parameter."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        values = declare_and_get(self, LEADER_SPECS)
        self.cfg = leader_config(values)
        self.start_topic = values['realtime_start_topic']
        self.start_phase_s = float(values['realtime_phase_s'])
        self.mode = mode = resolve_clock_mode(self, self.cfg.mode)
        self.core = LeaderCore(self.cfg)
        self.pub_pose = self.create_publisher(PoseStamped, T.TOPIC_LEADER_POSE, T.qos(T.QOS_STATE))
        self.pub_preview = self.create_publisher(Path, T.TOPIC_LEADER_PREVIEW, T.qos(T.QOS_LATEST))
        self.pub_truth = self.create_publisher(Float64MultiArray, T.TOPIC_LEADER_TRUTH, T.qos(T.QOS_LOG))
        self.pub_diag = self.create_publisher(DiagnosticArray, T.TOPIC_DIAGNOSTICS, T.qos(T.QOS_STATE))
        # lockstep: the ticks published (ffsm_interfaces.ahead), with their serialized ground-truth rows
        self._ahead: TicksAhead[bytes] = TicksAhead()
        self._truth_label = ','.join(T.GROUND_TRUTH_FIELDS)
        self.callback_exceptions = 0
        self._epoch_ns: int | None = 0 if mode == 'lockstep' else None
        self._counter = 0
        self.start_instant_ns: int | None = None          # realtime, common start: the instant S
        self.start_lag_ms: float | None = None            # first tick - S [ms]
        if mode == 'lockstep':
            self.create_subscription(ClockMsg, T.TOPIC_CLOCK, self._on_clock, T.qos(T.QOS_LATEST))
        else:
            timer = self.create_timer(1.0 / self.cfg.rate_hz, self._on_timer)
            if self.start_topic:
                startgate.install(self, self.start_topic, [timer], self._on_start,
                                  lambda why: self.get_logger().warn(why), phase_s=self.start_phase_s)
        # publisher identity of /clock (its own subscription and rclpy's TimeSource one)
        self._gate = install_gate(self, declare_and_get(self, PUBLISHER_SPECS), self._on_refused)
        reject_unknown_overrides(self)
        self._refused = {f'rejected_{input_key(t)}_{r}': 0 for t in sorted({s.topic_name for s in self.subscriptions})
                         if self._gate.guards(t) for r in PUBLISHER_REASONS}
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(self.cfg.diagnostics_period_s, self._publish_diagnostics, clock=self._steady)
        self.get_logger().info(
            f'{mode}: trajectory {self.cfg.trajectory_dict["type"]}, rate {self.cfg.rate_hz} Hz, preview '
            f'{self.cfg.preview_n} x {self.cfg.preview_dt} s, dropout windows {self.cfg.dropouts_dict["windows"]}, '
            f'random {self.cfg.dropouts_dict["random"]["model"]}')

    def _on_refused(self, topic: str, reason: str) -> None:
        key = f'rejected_{input_key(topic)}_{reason}'
        self._refused[key] = self._refused.get(key, 0) + 1

    # ------------------------------------------------------------------ ticks
    def _on_clock(self, msg: ClockMsg) -> None:
        """Lockstep: this tick (if not published yet) and the next one ahead (``ffsm_interfaces.ahead``)."""
        act = self._ahead.on_clock(stamp_to_ns(msg.clock))
        if act.refused:                 # not a time (rclpy's TimeSource refuses it too): dropped, counted
            self._refused['rejected_clock_negative'] = self._refused.get('rejected_clock_negative', 0) + 1
        for raw in act.republish:
            self.pub_truth.publish(raw)
        for t in act.compute:
            self._publish(self.core.tick(t, 0))

    def _on_start(self, start_ns: int) -> None:
        """Realtime common start: trajectory time 0 is the instant S itself; first tick now."""
        self.start_instant_ns = self._epoch_ns = start_ns
        self.start_lag_ms = (self.get_clock().now().nanoseconds - start_ns) * 1e-6
        self.get_logger().info(f'common start at {start_ns} ns (first tick {self.start_lag_ms:.3f} ms after it)')
        self._on_timer()

    def _on_timer(self) -> None:
        t_ns = self.get_clock().now().nanoseconds
        if self._epoch_ns is None:
            self._epoch_ns = t_ns
        self._publish(self.core.tick(t_ns, self._epoch_ns, slot=self._counter))
        self._counter += 1

    def _publish(self, tick: LeaderTick) -> None:
        # serialized directly (ffsm_interfaces.cdr, the bytes rclpy would send): building the preview as
        # a Path of preview_n PoseStamped objects cost ~1 ms of CPU per tick (docs/performance.md)
        frame = self.cfg.frame_id
        if tick.publish:
            self.pub_pose.publish(pose_stamped_cdr(tick.t_ns, frame, tick.pose[0], tick.pose[1]))
            self.pub_preview.publish(path_cdr(tick.t_ns, frame, tick.preview_ns.tolist(), tick.preview))
        truth = labelled_row_cdr(self._truth_label, tick.truth)
        if self.mode == 'lockstep':
            self._ahead.keep(tick.t_ns, truth)
        self.pub_truth.publish(truth)

    # ------------------------------------------------------------------ diagnostics
    def _publish_diagnostics(self) -> None:
        c = dict(self.core.counters)
        c['dropped'] = c['dropped_window'] + c['dropped_random']
        c['repeated_clock'] = self._ahead.repeats
        c['callback_exceptions'] = self.callback_exceptions
        c.update(self._refused)
        c['mode'] = self.mode
        if self.start_instant_ns is not None:
            c['start_instant_ns'] = self.start_instant_ns
            c['start_lag_ms'] = f'{self.start_lag_ms:.3f}'
        self.pub_diag.publish(diagnostic_array(self.get_clock().now().to_msg(), self.get_name(), 'virtual_leader',
                                               f'{self.mode}, trajectory {self.cfg.trajectory_dict["type"]}', c))


def main(args=None) -> int:
    """Console script ``virtual_leader_node``: 0 on a clean shutdown, 2 on an invalid parameter."""
    return run_node(VirtualLeaderNode, NODE_NAME, args)


if __name__ == '__main__':
    sys.exit(main())
