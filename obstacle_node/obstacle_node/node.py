"""Obstacle node: /obstacles/states (PointCloud2, one point per obstacle) and /obstacles/markers.

Thin adapter around :class:`obstacle_node.params.ObstacleCore`. Lockstep (``use_sim_time`` true):
one message per new ``/clock`` value (a repeated stamp re-publishes the same states so a simulator
that missed them can proceed). Realtime: a wall timer at ``rate_hz``, motion time starting at the
first tick. ``/diagnostics`` on a wall (steady) timer. Encoding: ``ffsm_interfaces.convert``.
"""
from __future__ import annotations

import sys

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import Marker, MarkerArray

from ffsm_interfaces import topics as T
from ffsm_interfaces.cdr import point_cloud_cdr
from ffsm_interfaces.convert import (OBSTACLE_POINT_STEP, diagnostic_array, ns_to_stamp, obstacles_to_cloud_fields,
                                stamp_to_ns)
from ffsm_interfaces.rosparams import declare_and_get, reject_unknown_overrides, resolve_clock_mode
from ffsm_interfaces.admission import PUBLISHER_REASONS, PUBLISHER_SPECS
from ffsm_interfaces.spin import input_key, install_gate
from obstacle_node.params import OBSTACLE_NODE_SPECS, ObstacleCore, obstacle_config

__all__ = ['ObstacleNode', 'main', 'markers']

NODE_NAME = 'obstacle_node'


def markers(stamp_ns: int, frame_id: str, states, ids) -> MarkerArray:
    """One SPHERE per obstacle (scale = diameter), namespace ``obstacles``, marker id = obstacle id."""
    arr = MarkerArray()
    for s, i in zip(states, ids):
        m = Marker()
        m.header.stamp = ns_to_stamp(stamp_ns)
        m.header.frame_id = frame_id
        m.ns = 'obstacles'
        m.id = int(i)
        m.type = Marker.SPHERE
        m.action = Marker.ADD
        m.pose.position.x = float(s[0])
        m.pose.position.y = float(s[1])
        m.pose.orientation.w = 1.0
        m.scale.x = m.scale.y = m.scale.z = 2.0 * float(s[4])
        m.color.r, m.color.g, m.color.b, m.color.a = 0.9, 0.3, 0.1, 0.8
        arr.markers.append(m)
    return arr


class ObstacleNode(Node):
    """See the module docstring; raises ConfigError for an invalid parameter."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.cfg = obstacle_config(declare_and_get(self, OBSTACLE_NODE_SPECS))
        self.mode = mode = resolve_clock_mode(self, self.cfg.mode)
        self.core = ObstacleCore(self.cfg)
        self.pub_states = self.create_publisher(PointCloud2, T.TOPIC_OBSTACLES, T.qos(T.QOS_STATE))
        self.pub_markers = self.create_publisher(MarkerArray, T.TOPIC_OBSTACLE_MARKERS, T.qos(T.QOS_LATEST))
        self.pub_diag = self.create_publisher(DiagnosticArray, T.TOPIC_DIAGNOSTICS, T.qos(T.QOS_STATE))
        self._last_clock_ns: int | None = None
        self._last_msg: bytes | None = None                    # serialized PointCloud2
        self.repeats = 0
        self.callback_exceptions = 0
        self._epoch_ns: int | None = 0 if mode == 'lockstep' else None
        if mode == 'lockstep':
            self.create_subscription(ClockMsg, T.TOPIC_CLOCK, self._on_clock, T.qos(T.QOS_LATEST))
        else:
            self.create_timer(1.0 / self.cfg.rate_hz, self._on_timer)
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
        t_ns = stamp_to_ns(msg.clock)
        if t_ns < 0:                    # not a time (rclpy's TimeSource refuses it too): dropped, counted
            self._refused['rejected_clock_negative'] = self._refused.get('rejected_clock_negative', 0) + 1
            return
        if t_ns == self._last_clock_ns:
            self.repeats += 1
            if self._last_msg is not None:
                self.pub_states.publish(self._last_msg)
            return
        self._last_clock_ns = t_ns
        self._publish(t_ns, 0)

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
        self._last_msg = msg
        self.pub_states.publish(msg)
        if markers_due:
            self.pub_markers.publish(markers(t_ns, self.cfg.frame_id, states, ids))

    def _publish_diagnostics(self) -> None:
        c = dict(self.core.counters)
        c['repeated_clock'] = self.repeats
        c['callback_exceptions'] = self.callback_exceptions
        c.update(self._refused)
        c['mode'] = self.mode
        self.pub_diag.publish(diagnostic_array(self.get_clock().now().to_msg(), self.get_name(), 'obstacle_node',
                                               f'{self.mode}, {len(self.cfg.obstacles)} obstacle(s)', c))


def main(args=None) -> int:
    """Console script ``obstacle_node``: 0 on a clean shutdown, 2 on an invalid parameter."""
    from ffsm_interfaces.spin import run_node
    return run_node(ObstacleNode, NODE_NAME, args)


if __name__ == '__main__':
    sys.exit(main())
