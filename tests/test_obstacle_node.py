"""obstacle_node: the PointCloud2 encoding (ffsm_interfaces.convert) and a lockstep run on a real DDS domain."""
from __future__ import annotations

import math
import os
import signal
import struct
import subprocess
import sys
import time

import numpy as np

from obstacle_node.motions import PAPER_DEFAULTS
import pytest

from ffsm_interfaces.convert import (FLOAT64, InvalidMessage, cloud_to_obstacles, obstacles_to_cloud,
                                obstacles_to_cloud_fields)
from ffsm_interfaces.topics import OBSTACLE_FIELDS

DT_NS = 10_000_000
STATES = np.array([[1.0, -2.0, 0.3, 0.4, 0.1], [0.5, 0.25, -1.0, 0.0, 0.35]])


# ------------------------------------------------------------------------------------------ encoding
def test_cloud_layout_is_the_documented_one():
    msg = obstacles_to_cloud(1_234_000_000_000, STATES, [4, 9])
    assert [f.name for f in msg.fields] == list(OBSTACLE_FIELDS)
    assert [f.offset for f in msg.fields] == list(range(0, 64, 8))
    assert {f.datatype for f in msg.fields} == {FLOAT64} and {f.count for f in msg.fields} == {1}
    assert (msg.point_step, msg.height, msg.width, msg.row_step) == (64, 1, 2, 128)
    assert not msg.is_bigendian and msg.is_dense and msg.header.frame_id == 'world'
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1234, 0)
    # independent decoding with struct: x y z vx vy vz radius id, little-endian doubles
    rows = [struct.unpack('<8d', bytes(msg.data[i * 64:(i + 1) * 64])) for i in range(2)]
    assert rows[0] == (1.0, -2.0, 0.0, 0.3, 0.4, 0.0, 0.1, 4.0)
    assert rows[1] == (0.5, 0.25, 0.0, -1.0, 0.0, 0.0, 0.35, 9.0)
    states, ids = cloud_to_obstacles(msg)
    np.testing.assert_array_equal(states, STATES)
    np.testing.assert_array_equal(ids, [4, 9])


def test_decoder_looks_fields_up_by_name():
    """A cloud with the fields in another order and padding decodes the same."""
    from sensor_msgs.msg import PointCloud2, PointField
    order = ['id', 'radius', 'vy', 'vx', 'y', 'x']
    msg = PointCloud2()
    msg.fields = [PointField(name=n, offset=8 * i, datatype=FLOAT64, count=1) for i, n in enumerate(order)]
    msg.point_step, msg.width, msg.height = 56, 2, 1
    data = b''
    for s, i in zip(STATES, [4, 9]):
        data += struct.pack('<6d', i, s[4], s[3], s[2], s[1], s[0]) + b'\0' * 8
    msg.data = data
    states, ids = cloud_to_obstacles(msg)
    np.testing.assert_array_equal(states, STATES)
    np.testing.assert_array_equal(ids, [4, 9])


def _bad(mutate):
    msg = obstacles_to_cloud(0, STATES, [0, 1])
    mutate(msg)
    with pytest.raises(InvalidMessage) as exc:
        cloud_to_obstacles(msg)
    return exc.value.reason


def test_decoder_rejects_bad_clouds():
    def nan(m):
        d = bytearray(m.data)
        d[8:16] = struct.pack('<d', float('nan'))
        m.data = bytes(d)

    def neg_radius(m):
        d = bytearray(m.data)
        d[48:56] = struct.pack('<d', -0.1)
        m.data = bytes(d)

    def frac_id(m):
        d = bytearray(m.data)
        d[56:64] = struct.pack('<d', 0.5)
        m.data = bytes(d)

    def float32(m):
        m.fields[0].datatype = 7

    def short(m):
        m.data = bytes(m.data)[:-8]

    def missing(m):
        m.fields = [f for f in m.fields if f.name != 'radius']

    def big(m):
        m.is_bigendian = True

    def width(m):
        m.width = 3

    assert _bad(nan) == 'non_finite'
    assert _bad(neg_radius) == 'bad_radius'
    assert _bad(frac_id) == 'bad_id'
    assert _bad(float32) == 'bad_fields'
    assert _bad(missing) == 'bad_fields'
    assert _bad(short) == 'bad_size'
    assert _bad(width) == 'bad_size'
    assert _bad(big) == 'big_endian'


def test_empty_cloud():
    fields, data = obstacles_to_cloud_fields(np.zeros((0, 5)))
    assert data == b'' and len(fields) == 8
    s, i = cloud_to_obstacles(obstacles_to_cloud(0, np.zeros((0, 5))))
    assert s.shape == (0, 5) and i.shape == (0,)


# ------------------------------------------------------------------------------------------- DDS
@pytest.mark.ros
def test_lockstep_states_on_dds(ros_domain, tmp_path):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import PointCloud2
    from visualization_msgs.msg import Marker, MarkerArray

    from ffsm_interfaces import topics as T
    from ffsm_interfaces.convert import ns_to_stamp, stamp_to_ns

    f = tmp_path / 'obs.yaml'
    f.write_text('obstacle_node:\n  ros__parameters:\n    use_sim_time: true\n    markers_rate_hz: 50.0\n'
                 '    obstacles_yaml: \'[{"id": 3, "radius": 0.2, "motion": {"type": "circular", "radius": 1.5,'
                 ' "omega": 2.0}}, {"motion": {"type": "paper"}}]\'\n')
    proc = subprocess.Popen([sys.executable, '-m', 'obstacle_node.node', '--ros-args', '--params-file', str(f),
                             '-p', 'allow_foreign_publishers:=true'],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('obstacle_probe', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    clouds, marks = [], []
    try:
        node.create_subscription(PointCloud2, T.TOPIC_OBSTACLES, clouds.append, T.qos(T.QOS_STATE))
        node.create_subscription(MarkerArray, T.TOPIC_OBSTACLE_MARKERS, marks.append, T.qos(T.QOS_STATE))
        clock = node.create_publisher(Clock, T.TOPIC_CLOCK, T.qos(T.QOS_LATEST))

        def spin_until(cond, timeout):
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline and not cond():
                assert proc.poll() is None, 'obstacle node died'
                ex.spin_once(timeout_sec=0.05)
            return cond()

        assert spin_until(lambda: clock.get_subscription_count() >= 1
                          and node.count_publishers(T.TOPIC_OBSTACLES) >= 1, 30.0)
        n_ticks = 10
        for k in range(n_ticks):
            def have(t_ns=k * DT_NS):
                return any(stamp_to_ns(c.header.stamp) == t_ns for c in clouds)
            for _ in range(40):
                clock.publish(Clock(clock=ns_to_stamp(k * DT_NS)))
                if spin_until(have, 0.25):
                    break
            assert have(), f'no obstacle states for tick {k}'
        spin_until(lambda: False, 0.3)
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=10)
    assert proc.returncode == 0, proc.stdout.read().decode(errors='replace')

    firsts = []                                  # ticks in the order they were first published
    for c in clouds:
        k = stamp_to_ns(c.header.stamp) // DT_NS
        if k not in firsts:
            firsts.append(k)
    assert firsts == list(range(n_ticks + 1))    # in order, one tick ahead of the last clock
    seen = set()
    for c in clouds:
        t_ns = stamp_to_ns(c.header.stamp)
        seen.add(t_ns // DT_NS)
        t = t_ns * 1e-9
        states, ids = cloud_to_obstacles(c)
        np.testing.assert_array_equal(ids, [3, 1])
        np.testing.assert_allclose(states[0], [1.5 * math.cos(2 * t), 1.5 * math.sin(2 * t),
                                               -3 * math.sin(2 * t), 3 * math.cos(2 * t), 0.2], atol=1e-12)
        c, R, w, ph = (PAPER_DEFAULTS[k] for k in ('center', 'radius', 'omega', 'phase'))
        a = w * t + ph
        np.testing.assert_allclose(states[1], [c[0] + R * math.cos(a), c[1] + R * math.sin(a),
                                               -R * w * math.sin(a), R * w * math.cos(a), 0.1], atol=1e-12)
    assert seen == set(range(n_ticks + 1))
    assert marks, 'no markers'
    for arr in marks:
        assert [m.type for m in arr.markers] == [Marker.SPHERE, Marker.SPHERE]
        assert [m.scale.x for m in arr.markers] == pytest.approx([0.4, 0.2])
        assert [m.id for m in arr.markers] == [3, 1]


@pytest.mark.ros
@pytest.mark.parametrize('value, name', [("'[{radius: -0.1}]'", 'obstacles_yaml[0].radius'),
                                         ("'[{motion: {type: teleport}}]'", 'obstacles_yaml[0].motion.type'),
                                         ("'[{motion: {type: waypoints, times: [], points: []}}]'",
                                          'obstacles_yaml[0].motion.points')])
def test_bad_obstacles_exit_2_naming_the_parameter(ros_domain, tmp_path, value, name):
    f = tmp_path / 'obs.yaml'
    f.write_text(f'obstacle_node:\n  ros__parameters:\n    obstacles_yaml: {value}\n')
    proc = subprocess.Popen([sys.executable, '-m', 'obstacle_node.node', '--ros-args', '--params-file', str(f),
                             '-p', 'allow_foreign_publishers:=true'],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
    text = out.decode(errors='replace')
    assert proc.returncode == 2, text
    assert name in text and 'Traceback' not in text
