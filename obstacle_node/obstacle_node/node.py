"""Obstacle node: /obstacles/states (PointCloud2, one point per obstacle) and /obstacles/markers.

Thin adapter around :class:`obstacle_node.params.ObstacleCore`. Lockstep (``use_sim_time`` true):
one message per new ``/clock`` value (a repeated stamp re-publishes the same states so a simulator
that missed them can proceed). **Ahead of the clock** (issue 16): on ``/clock`` t_k the node also
publishes the states of t_{k+1} = t_k + T (T = the smallest step between two clock values; t_k
itself only if it was not already published), so the simulator and the controller, which pair by
stamp, have them before they need them. Realtime: a wall timer at ``rate_hz``, motion time starting
at the first tick, or at the common start instant when ``realtime_start_topic`` is set. ``/diagnostics`` on a wall (steady) timer. Encoding: ``ffsm_interfaces.convert``.
"""
from __future__ import annotations

import sys

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

from ffsm_interfaces import startgate
from ffsm_interfaces import topics as T
from ffsm_interfaces.cdr import point_cloud_cdr
from ffsm_interfaces.convert import OBSTACLE_POINT_STEP, diagnostic_array, obstacles_to_cloud_fields, stamp_to_ns
from ffsm_interfaces.rosparams import declare_and_get, reject_unknown_overrides, resolve_clock_mode
from ffsm_interfaces.admission import PUBLISHER_REASONS, PUBLISHER_SPECS
from ffsm_interfaces.ahead import TicksAhead
from ffsm_interfaces.spin import input_key, install_gate, run_node
from obstacle_node.markers import ObstacleMarkers
from obstacle_node.params import OBSTACLE_NODE_SPECS, ObstacleCore, obstacle_config

__all__ = ['ObstacleNode', 'main']

NODE_NAME = 'obstacle_node'


class ObstacleNode(Node):
    """See the module docstring; raises ConfigError for an invalid parameter."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        values = declare_and_get(self, OBSTACLE_NODE_SPECS)
        self.cfg = obstacle_config(values)
        self.start_topic = values['realtime_start_topic']
        self.start_phase_s = float(values['realtime_phase_s'])
        self.mode = mode = resolve_clock_mode(self, self.cfg.mode)
        self.core = ObstacleCore(self.cfg)
        self.pub_states = self.create_publisher(PointCloud2, T.TOPIC_OBSTACLES, T.qos(T.QOS_STATE))
        self.pub_markers = self.create_publisher(MarkerArray, T.TOPIC_OBSTACLE_MARKERS, T.qos(T.QOS_LATEST))
        self.pub_diag = self.create_publisher(DiagnosticArray, T.TOPIC_DIAGNOSTICS, T.qos(T.QOS_STATE))
        # lockstep: the ticks published (ffsm_interfaces.ahead), with their serialized PointCloud2
        self._ahead: TicksAhead[bytes] = TicksAhead()
        self._markers = ObstacleMarkers()
        self.callback_exceptions = 0
        self._epoch_ns: int | None = 0 if mode == 'lockstep' else None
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
        self.create_timer(self.cfg.diagnostics_period_s, self._publish_diagnostics,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f'{mode}: {len(self.cfg.obstacles)} obstacle(s): '
                               + ', '.join(f'{o.id} {o.motion.kind} r={o.radius}' for o in self.cfg.obstacles))

    def _on_refused(self, topic: str, reason: str) -> None:
        key = f'rejected_{input_key(topic)}_{reason}'
        self._refused[key] = self._refused.get(key, 0) + 1

    def _on_clock(self, msg: ClockMsg) -> None:
        """Lockstep: this tick (if not published yet) and the next one ahead (``ffsm_interfaces.ahead``)."""
        act = self._ahead.on_clock(stamp_to_ns(msg.clock))
        if act.refused:                 # not a time (rclpy's TimeSource refuses it too): dropped, counted
            self._refused['rejected_clock_negative'] = self._refused.get('rejected_clock_negative', 0) + 1
        for raw in act.republish:
            self.pub_states.publish(raw)
        for t in act.compute:
            self._publish(t, 0)

    def _on_start(self, start_ns: int) -> None:
        """Realtime common start: motion time 0 is the instant S itself; first tick now."""
        self.start_instant_ns = self._epoch_ns = start_ns
        self.start_lag_ms = (self.get_clock().now().nanoseconds - start_ns) * 1e-6
        self.get_logger().info(f'common start at {start_ns} ns (first tick {self.start_lag_ms:.3f} ms after it)')
        self._on_timer()

    def _on_timer(self) -> None:
        t_ns = self.get_clock().now().nanoseconds
        if self._epoch_ns is None:
            self._epoch_ns = t_ns
        self._publish(t_ns, self._epoch_ns)

    def _publish(self, t_ns: int, epoch_ns: int) -> None:
        states, ids, markers_due = self.core.tick(t_ns, epoch_ns)
        # serialized directly (ffsm_interfaces.cdr: the bytes of obstacles_to_cloud's message)
        fields, data = obstacles_to_cloud_fields(states, ids)
        msg = point_cloud_cdr(t_ns, self.cfg.frame_id, fields, 1, len(data) // OBSTACLE_POINT_STEP,
                              OBSTACLE_POINT_STEP, data)
        if self.mode == 'lockstep':
            self._ahead.keep(t_ns, msg)
        self.pub_states.publish(msg)
        if markers_due:
            self.pub_markers.publish(self._markers.update(t_ns, self.cfg.frame_id, states, ids))

    def _publish_diagnostics(self) -> None:
        c = dict(self.core.counters)
        c['repeated_clock'] = self._ahead.repeats
        c['callback_exceptions'] = self.callback_exceptions
        c.update(self._refused)
        c['mode'] = self.mode
        if self.start_instant_ns is not None:
            c['start_instant_ns'] = self.start_instant_ns
            c['start_lag_ms'] = f'{self.start_lag_ms:.3f}'
        self.pub_diag.publish(diagnostic_array(self.get_clock().now().to_msg(), self.get_name(), 'obstacle_node',
                                               f'{self.mode}, {len(self.cfg.obstacles)} obstacle(s)', c))


def main(args=None) -> int:
    """Console script ``obstacle_node``: 0 on a clean shutdown, 2 on an invalid parameter."""
    return run_node(ObstacleNode, NODE_NAME, args)


if __name__ == '__main__':
    sys.exit(main())
