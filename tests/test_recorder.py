"""Recorder: round trip on the real topic names and types, QoS matching, bursts, output-dir checks.

The recorder runs as its own process (as the launcher starts it); the publishers are synthetic
rclpy publishers in the test process. Both bag readers (rosbags, and mcap + mcap-ros2-support)
must read the result.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ffsm_interfaces import topics as T
from ffsm_recorder.recorder import SIDECAR_NAME, BagSink, RecorderError, check_output_dir, config_from_values
from ffsm_model.errors import ConfigError

pytestmark = pytest.mark.ros


def start_recorder(out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, '-m', 'ffsm_recorder.recorder', '--out', str(out), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ))


def stop_recorder(proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 20.0) -> tuple[int, str]:
    try:
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc.returncode, err


def wait_matched(pubs, timeout: float = 15.0) -> None:
    deadline = time.monotonic() + timeout
    while any(p.get_subscription_count() == 0 for p in pubs):
        if time.monotonic() > deadline:
            raise AssertionError('recorder did not subscribe to: '
                                 + ', '.join(p.topic_name for p in pubs if p.get_subscription_count() == 0))
        time.sleep(0.05)


@pytest.fixture
def rclpy_node(ros_domain):
    import rclpy
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('test_publisher', context=context)
    yield node
    node.destroy_node()
    rclpy.shutdown(context=context)


def _messages(k: int):
    """One message of each real type for tick k (values depend on k so content can be checked)."""
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState, PointCloud2, PointField
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension
    import numpy as np
    sec, nsec = divmod(k * 10_000_000, 1_000_000_000)
    js = JointState()
    js.header.stamp.sec, js.header.stamp.nanosec = sec, nsec
    js.name = ['joint1', 'joint2']
    js.position = [0.001 * k, -0.002 * k]
    js.velocity = [0.0, 0.0]
    js.effort = [1.0, -1.0]
    odom = Odometry()
    odom.header.stamp = js.header.stamp
    odom.header.frame_id, odom.child_frame_id = T.WORLD_FRAME, T.BASE_FRAME
    odom.pose.pose.position.x = 0.01 * k
    ee = PoseStamped()
    ee.header.stamp = js.header.stamp
    ee.header.frame_id = T.WORLD_FRAME
    ee.pose.position.x = float(k)
    gt = Float64MultiArray()
    gt.layout.dim = [MultiArrayDimension(label=','.join(T.GROUND_TRUTH_FIELDS), size=7, stride=7)]
    gt.data = [k * 0.01, 1.0, 0.0, 0.0, 1.0, 1.0, 1.0]
    pc = PointCloud2()
    pc.header.stamp = js.header.stamp
    pc.header.frame_id = T.WORLD_FRAME
    pc.fields = [PointField(name=n, offset=8 * i, datatype=PointField.FLOAT64, count=1)
                 for i, n in enumerate(T.OBSTACLE_FIELDS)]
    pc.height, pc.width, pc.point_step, pc.row_step = 1, 1, 64, 64
    pc.is_dense = True
    pc.data = np.array([1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.2, 0.0]).tobytes()
    clock = Clock()
    clock.clock = js.header.stamp
    return {T.TOPIC_JOINT_STATES: js, T.TOPIC_BASE_ODOM: odom, T.TOPIC_EE_POSE: ee,
            T.TOPIC_LEADER_TRUTH: gt, T.TOPIC_OBSTACLES: pc, T.TOPIC_CLOCK: clock}


_SPECS = {T.TOPIC_JOINT_STATES: T.QOS_STATE, T.TOPIC_BASE_ODOM: T.QOS_STATE, T.TOPIC_EE_POSE: T.QOS_STATE,
          T.TOPIC_LEADER_TRUTH: T.QOS_LOG, T.TOPIC_OBSTACLES: T.QOS_STATE, T.TOPIC_CLOCK: T.QOS_LATEST}


def test_round_trip_both_readers(rclpy_node, tmp_path):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    # a latched publisher that exists (and has published) before the recorder starts: the recorder
    # must match its transient_local durability to get the message
    latched_qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
    latched = rclpy_node.create_publisher(String, '/test/latched', latched_qos)
    latched.publish(String(data='hello'))
    proto = _messages(0)
    pubs = {t: rclpy_node.create_publisher(type(proto[t]), t, T.qos(_SPECS[t])) for t in proto}

    out = tmp_path / 'bag'
    proc = start_recorder(out)
    try:
        wait_matched(list(pubs.values()) + [latched])
        n = 50
        for k in range(n):
            for t, msg in _messages(k).items():
                pubs[t].publish(msg)
            time.sleep(0.002)
        time.sleep(1.0)
    finally:
        rc, err = stop_recorder(proc)
    assert rc == 0, err
    assert 'GAP' not in err

    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(out) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        for t in proto:
            assert counts[t] == n, (t, counts)
        assert counts['/test/latched'] == 1
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        assert qos[T.TOPIC_JOINT_STATES][0].reliability.name == 'RELIABLE'
        assert qos['/test/latched'][0].durability.name == 'TRANSIENT_LOCAL'
        ee_x = [store.deserialize_cdr(raw, c.msgtype).pose.position.x
                for c, _, raw in reader.messages() if c.topic == T.TOPIC_EE_POSE]
        assert ee_x == [float(k) for k in range(n)]
        stamps = [ts for _, ts, _ in reader.messages()]
        assert stamps == sorted(stamps)
        assert abs(stamps[0] / 1e9 - time.time()) < 120      # receive time (system clock), not the stamp

    # independent reader: mcap + mcap-ros2-support
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    mcaps = list(out.glob('*.mcap'))
    assert len(mcaps) == 1
    seen: dict[str, int] = {}
    with open(mcaps[0], 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_summary().chunk_indexes[0].compression == 'zstd'
        for _, channel, message, decoded in reader.iter_decoded_messages():
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
            if channel.topic == T.TOPIC_JOINT_STATES:
                k = round(decoded.position[0] / 0.001)
                assert decoded.header.stamp.sec * 10**9 + decoded.header.stamp.nanosec == k * 10_000_000
                assert list(decoded.name) == ['joint1', 'joint2']
    for t in proto:
        assert seen[t] == n

    side = json.loads((out / SIDECAR_NAME).read_text())
    assert side['complete'] is True and side['lost'] == 0
    assert side['topics'][T.TOPIC_JOINT_STATES] == {'type': 'sensor_msgs/msg/JointState', 'received': n,
                                                     'written': n, 'lost': 0}


def test_burst_nothing_lost(rclpy_node, tmp_path):
    """10x a 100 Hz nominal rate (1 kHz) on six topics at once for 3 s: published == recorded per topic."""
    from rosbags.rosbag2 import Reader
    proto = _messages(0)
    pubs = {t: rclpy_node.create_publisher(type(proto[t]), t, T.qos(_SPECS[t])) for t in proto}
    out = tmp_path / 'burst'
    proc = start_recorder(out)
    published = dict.fromkeys(proto, 0)
    try:
        wait_matched(list(pubs.values()))
        rate, duration = 1000.0, 3.0
        msgs = _messages(7)
        t0 = time.perf_counter()
        k = 0
        while time.perf_counter() - t0 < duration:
            while time.perf_counter() < t0 + k / rate:
                pass
            for t, msg in msgs.items():
                pubs[t].publish(msg)
                published[t] += 1
            k += 1
        time.sleep(1.5)
    finally:
        rc, err = stop_recorder(proc)
    assert rc == 0, err
    with Reader(out) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert {t: counts.get(t, 0) for t in proto} == published
    assert min(published.values()) > 1000


def test_sigterm_closes_cleanly(ros_domain, tmp_path):
    from rosbags.rosbag2 import Reader
    out = tmp_path / 'term'
    proc = start_recorder(out)
    time.sleep(1.5)
    rc, err = stop_recorder(proc, signal.SIGTERM)
    assert rc == 0, err
    assert (out / 'metadata.yaml').exists()
    with Reader(out) as reader:
        assert reader.message_count >= 0
    assert json.loads((out / SIDECAR_NAME).read_text())['complete'] is True


def test_unwritable_or_full_output_is_a_clear_error(tmp_path):
    # runs the real entry point, but fails before any DDS participant exists
    a_file = tmp_path / 'file.txt'
    a_file.write_text('x')
    cases = [
        ([str(a_file / 'bag')], 'not a directory'),
        (['/proc/ffsm_cannot_write_here/bag'], 'not writable'),
        ([str(tmp_path / 'ok'), '--min-free-mb', '1e12'], 'MB free'),
        ([str(tmp_path / 'ok'), '--compression', 'lz77'], 'compression'),
    ]
    for args, expected in cases:
        r = subprocess.run([sys.executable, '-m', 'ffsm_recorder.recorder', '--out', *args],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, (args, r.stderr)
        assert expected in r.stderr, (args, r.stderr)
        assert 'Traceback' not in r.stderr
    assert not (tmp_path / 'ok').exists()


def test_output_dir_checks(tmp_path):
    check_output_dir(tmp_path / 'new' / 'deeper', 0.0)     # does not exist: parent writable -> ok
    existing = tmp_path / 'existing'
    existing.mkdir()
    (existing / 'scenario.yaml').write_text('a: 1\n')
    check_output_dir(existing, 0.0)                        # exists, holds no bag -> ok
    (existing / 'existing.mcap').write_bytes(b'')
    with pytest.raises(RecorderError, match='already holds a bag'):
        check_output_dir(existing, 0.0)
    with pytest.raises(ConfigError, match='topics'):
        config_from_values({'out': str(tmp_path / 'x'), 'topics': ['relative/name']})
    with pytest.raises(ConfigError, match='out'):
        config_from_values({})


def test_sink_writes_into_existing_dir_and_counts(tmp_path):
    """BagSink alone (no DDS): an existing directory (the launcher's, with scenario.yaml) is used as is."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    out = tmp_path / 'run'
    out.mkdir()
    (out / 'scenario.yaml').write_text('name: test\n')
    sink = BagSink(out, flush_period_s=0.05)
    sink.open()
    sink.add_topic('/a', 'std_msgs/msg/String')
    Msg = store.types['std_msgs/msg/String']
    for i in range(500):
        sink.put('/a', 1_000_000_000 + i, store.serialize_cdr(Msg(data=str(i)), 'std_msgs/msg/String'))
    counts = sink.close()
    assert counts['/a'].received == counts['/a'].written == 500
    assert (out / 'scenario.yaml').read_text() == 'name: test\n'
    with Reader(out) as reader:
        data = [store.deserialize_cdr(raw, c.msgtype).data for c, _, raw in reader.messages()]
    assert data == [str(i) for i in range(500)]


def test_parameters_from_a_params_file_like_the_launcher(ros_domain, tmp_path):
    """The launcher passes ``--ros-args -r __node:=ffsm_recorder --params-file F``: out/topics from F."""
    from rosbags.rosbag2 import Reader
    out = tmp_path / 'fromparams'
    params = tmp_path / 'rec.params.yaml'
    params.write_text('/**:\n  ros__parameters:\n'
                      f'    out: {out}\n    topics: [/only/this]\n    compression: none\n')
    proc = subprocess.Popen([sys.executable, '-m', 'ffsm_recorder.recorder', '--ros-args', '-r',
                             '__node:=ffsm_recorder', '--params-file', str(params)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    import rclpy
    from std_msgs.msg import String
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('params_test_pub', context=context)
    try:
        wanted = node.create_publisher(String, '/only/this', 10)
        other = node.create_publisher(String, '/not/this', 10)
        wait_matched([wanted])
        for i in range(5):
            wanted.publish(String(data=str(i)))
            other.publish(String(data=str(i)))
        time.sleep(0.8)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
        rc, err = stop_recorder(proc)
    assert rc == 0, err
    with Reader(out) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == {'/only/this': 5}
    from mcap.reader import make_reader
    with open(next(out.glob('*.mcap')), 'rb') as f:
        assert make_reader(f).get_summary().chunk_indexes[0].compression == ''

    bad = tmp_path / 'bad.params.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    out: /proc/nope/bag\n')
    r = subprocess.run([sys.executable, '-m', 'ffsm_recorder.recorder', '--ros-args', '--params-file', str(bad)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and 'not writable' in r.stderr and 'Traceback' not in r.stderr
