"""ffsm_interfaces.cdr: every encoder byte for byte against rclpy's own serialization of the same message
(no DDS needed: rclpy.serialization only uses the type support).

rclpy leaves the alignment padding uninitialised (whatever was in its buffer), so the comparison
masks exactly the bytes our encoder wrote as padding: found by encoding once with zero padding and
once with 0xff padding. Everything else (lengths, every value and string byte) must be equal, and
rclpy must read our bytes back into an equal message."""
from __future__ import annotations

import struct

import numpy as np
import pytest

pytest.importorskip('rclpy')

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from ffsm_interfaces import cdr  # noqa: E402
from ffsm_interfaces.convert import (joint_state_msg, make_labelled_row, ns_to_stamp, obstacles_to_cloud,  # noqa: E402
                                obstacles_to_cloud_fields, odometry_msg, pose_stamped_msg, yaw_to_quaternion)

RNG = np.random.default_rng(7)
STAMPS = [0, 1, 999_999_999, 1_000_000_000, 10_000_000, 123_456_789_012, 2**31 * 1_000_000_000 - 1,
          2**31 * 1_000_000_000 + 5, 2**33 * 1_000_000_000 + 7, -1, -3_000_000_001]   # beyond int32: wrapped
FRAMES = ['', 'w', 'wo', 'wor', 'world', 'base_link', 'a_frame_with_9', 'ü-frame']


def encode_both_paddings(encode) -> tuple[bytes, bytes]:
    """``encode()`` with the encoder's alignment padding as zeros and as 0xff bytes (what the padding
    holds must not matter to anything compared)."""
    zeros = encode()
    saved = cdr._PAD
    try:
        cdr._PAD = b'\xff' * 8
        ones = encode()
    finally:
        cdr._PAD = saved
    return zeros, ones


class _Expect:
    """``_ser(msg) == encoded`` compares our encoding of msg (a zero-argument callable) with rclpy's."""

    def __init__(self, msg) -> None:
        self.msg = msg

    def __eq__(self, encode) -> bool:
        ref = bytes(serialize_message(self.msg))
        ours, ours_ff = encode_both_paddings(encode)
        # serialize_message's buffer may be longer than the message: its size estimate aligns an
        # empty float64 sequence for its elements, the serializer does not (the wire bytes end
        # where ours do: test_golden_bag_messages); the tail is never read (deserialization below)
        assert len(ref) == len(ours) or (len(ours) < len(ref) <= len(ours) + 16), \
            f'{len(ours)} bytes, rclpy {len(ref)}'
        ref = ref[:len(ours)]
        pad = [i for i in range(len(ours)) if ours[i] != ours_ff[i]]
        assert all(ours[i] == 0 for i in pad)
        masked_ref = bytearray(ref)
        for i in pad:
            masked_ref[i] = 0
        assert ours == bytes(masked_ref), (ours.hex(' '), ref.hex(' '))
        back = deserialize_message(ours, type(self.msg))
        assert back == deserialize_message(ref, type(self.msg))       # a stamp beyond int32 wraps in both

        return True


def _ser(msg) -> _Expect:
    return _Expect(msg)


class _Lazy:
    def __init__(self, fn, *args, **kwargs) -> None:
        self.call = lambda: fn(*args, **kwargs)

    def __call__(self) -> bytes:
        return self.call()


@pytest.mark.parametrize('t_ns', STAMPS)
def test_clock(t_ns):
    from rosgraph_msgs.msg import Clock
    assert _Lazy(cdr.clock_cdr, t_ns) == _ser(Clock(clock=ns_to_stamp(t_ns)))


@pytest.mark.parametrize('frame', FRAMES)
def test_pose_stamped(frame):
    for t_ns in STAMPS:
        x, y, yaw = RNG.normal(size=3) * 10
        msg = pose_stamped_msg(t_ns, (x, y), yaw, frame_id=frame)
        assert _Lazy(cdr.pose_stamped_cdr, t_ns, frame, x, y, yaw_to_quaternion(yaw)) == _ser(msg)


def _path_msg(t_ns, frame, stamps, xys, pose_frame):
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path
    path = Path()
    path.header.stamp = ns_to_stamp(t_ns)
    path.header.frame_id = frame
    for s, (x, y) in zip(stamps, xys):
        ps = PoseStamped()
        ps.header.stamp = ns_to_stamp(int(s))
        ps.header.frame_id = pose_frame
        ps.pose.position.x, ps.pose.position.y = float(x), float(y)
        ps.pose.orientation.w = 1.0
        path.poses.append(ps)
    return path


@pytest.mark.parametrize('frame', FRAMES)
@pytest.mark.parametrize('m', [0, 1, 2, 3, 20, 40])
def test_path(frame, m):
    t_ns = 1_230_000_000
    stamps = [t_ns + 50_000_000 * (i + 1) for i in range(m)]
    xys = RNG.normal(size=(m, 2))
    assert _Lazy(cdr.path_cdr, t_ns, frame, stamps, xys) == _ser(_path_msg(t_ns, frame, stamps, xys, frame))
    assert _Lazy(cdr.path_cdr, t_ns, frame, stamps, xys, pose_frame_id='x') == _ser(
        _path_msg(t_ns, frame, stamps, xys, 'x'))


def test_path_rejects_mismatch():
    with pytest.raises(ValueError, match='2 stamps for 3 poses'):
        cdr.path_cdr(0, 'world', [1, 2], np.zeros((3, 2)))


@pytest.mark.parametrize('n', [0, 1, 2, 3, 7])
@pytest.mark.parametrize('frame', ['', 'world', 'abcde'])
def test_joint_state(n, frame):
    names = [f'joint{i + 1}' for i in range(n)]
    pos, vel, eff = RNG.normal(size=(3, n))
    for args in ((pos, vel, eff), ((), (), eff), (pos, vel, ()), ((), (), ())):
        msg = joint_state_msg(5_000_000_001, names, *args, frame_id=frame)
        assert _Lazy(cdr.joint_state_cdr, 5_000_000_001, names, *args, frame_id=frame) == _ser(msg)
    # odd name lengths shift every later alignment
    names = ['a', 'bb', 'ccc', 'dddd', 'eeeee'][:n]
    msg = joint_state_msg(7, names, pos[:len(names)], (), eff[:len(names)])
    assert _Lazy(cdr.joint_state_cdr, 7, names, pos[:len(names)], (), eff[:len(names)]) == _ser(msg)


@pytest.mark.parametrize('frame,child', [('world', 'base_link'), ('', ''), ('w', 'bl'), ('wor', 'base')])
def test_odometry(frame, child):
    for t_ns in STAMPS:
        pose = RNG.normal(size=3)
        twist = RNG.normal(size=3)
        msg = odometry_msg(t_ns, pose, twist, frame, child)
        p, o, lin, ang = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist.linear, \
            msg.twist.twist.angular
        raw = _Lazy(cdr.odometry_cdr, t_ns, frame, child, (p.x, p.y, p.z), (o.x, o.y, o.z, o.w),
                    (lin.x, lin.y, lin.z), (ang.x, ang.y, ang.z))
        assert raw == _ser(msg)


@pytest.mark.parametrize('labels', [['t_s'], ['a', 'bb'], ['t_s', 'x', 'y', 'vx', 'vy', 'ax', 'ay'],
                                    [f'l{i}' for i in range(13)], ['abc']])
def test_labelled_row(labels):
    values = RNG.normal(size=len(labels))
    assert _Lazy(cdr.labelled_row_cdr, ','.join(labels), values) == _ser(make_labelled_row(labels, values))


@pytest.mark.parametrize('m', [0, 1, 3, 8])
@pytest.mark.parametrize('frame', ['world', '', 'abc'])
def test_point_cloud(m, frame):
    states = np.abs(RNG.normal(size=(m, 5))) + 0.1
    ids = list(range(10, 10 + m))
    msg = obstacles_to_cloud(42_000_000_000, states, ids, frame)
    fields, data = obstacles_to_cloud_fields(states, ids)
    raw = _Lazy(cdr.point_cloud_cdr, 42_000_000_000, frame, fields, 1, m, msg.point_step, data)
    assert raw == _ser(msg)


def test_round_trip_reads_back():
    """The bytes are a message rclpy reads (not only equal bytes: the same values come out)."""
    from nav_msgs.msg import Path
    xys = RNG.normal(size=(20, 2))
    stamps = [10 + i for i in range(20)]
    back = deserialize_message(cdr.path_cdr(3, 'world', stamps, xys), Path)
    assert [p.header.stamp.nanosec for p in back.poses] == stamps
    assert np.array_equal(np.array([[p.pose.position.x, p.pose.position.y] for p in back.poses]), xys)


def test_golden_bag_messages():
    """The wire bytes rclpy published in the golden recording (bags/golden/paper), re-encoded from
    their decoded values: equal byte for byte outside the padding, same length."""
    from pathlib import Path as FsPath
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry, Path
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState, PointCloud2
    from std_msgs.msg import Float64MultiArray
    from ffsm_interfaces.convert import stamp_to_ns
    bag = FsPath(__file__).resolve().parents[1] / 'bags' / 'golden' / 'paper' / 'bag'
    if not (bag / 'metadata.yaml').exists():
        pytest.skip('no golden bag')
    from rosbags.rosbag2 import Reader

    def enc(topic, msg):
        t = stamp_to_ns(msg.clock) if topic == '/clock' else stamp_to_ns(msg.header.stamp)
        if topic == '/clock':
            return cdr.clock_cdr(t)
        if topic in ('/leader/pose', '/ffsm/ee_pose'):
            p, o = msg.pose.position, msg.pose.orientation
            return cdr.pose_stamped_cdr(t, msg.header.frame_id, p.x, p.y, (o.x, o.y, o.z, o.w), z=p.z)
        if topic in ('/leader/preview', '/nmpc/predicted_path'):
            return cdr.path_cdr(t, msg.header.frame_id, [stamp_to_ns(ps.header.stamp) for ps in msg.poses],
                                np.array([[ps.pose.position.x, ps.pose.position.y] for ps in msg.poses]))
        if topic in ('/ffsm/joint_states', '/ffsm/torque_cmd'):
            return cdr.joint_state_cdr(t, list(msg.name), msg.position, msg.velocity, msg.effort,
                                       msg.header.frame_id)
        if topic == '/ffsm/base_odom':
            p, o = msg.pose.pose.position, msg.pose.pose.orientation
            lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
            return cdr.odometry_cdr(t, msg.header.frame_id, msg.child_frame_id, (p.x, p.y, p.z),
                                    (o.x, o.y, o.z, o.w), (lin.x, lin.y, lin.z), (ang.x, ang.y, ang.z))
        if topic == '/obstacles/states':
            return cdr.point_cloud_cdr(t, msg.header.frame_id,
                                       [(f.name, f.offset, f.datatype, f.count) for f in msg.fields],
                                       msg.height, msg.width, msg.point_step, bytes(msg.data))
        raise AssertionError(topic)

    types = {'/clock': Clock, '/leader/pose': PoseStamped, '/ffsm/ee_pose': PoseStamped, '/leader/preview': Path,
             '/nmpc/predicted_path': Path, '/ffsm/joint_states': JointState, '/ffsm/torque_cmd': JointState,
             '/ffsm/base_odom': Odometry, '/obstacles/states': PointCloud2}
    rows = {'/leader/ground_truth', '/nmpc/step_info'}
    checked: dict[str, int] = {}
    with Reader(bag) as reader:
        for conn, _t, raw in reader.messages():
            topic = conn.topic
            if checked.get(topic, 0) >= 30 or (topic not in types and topic not in rows):
                continue
            checked[topic] = checked.get(topic, 0) + 1
            if topic in rows:
                msg = deserialize_message(raw, Float64MultiArray)
                ours = lambda msg=msg: cdr.labelled_row_cdr(msg.layout.dim[0].label, msg.data)  # noqa: E731
            else:
                msg = deserialize_message(raw, types[topic])
                ours = lambda topic=topic, msg=msg: enc(topic, msg)  # noqa: E731
            a, b = encode_both_paddings(ours)
            # the DDS layer pads the payload to a multiple of 4 (PointCloud2 ends with a bool)
            assert len(raw) == len(a) + (-len(a) % 4), (topic, len(a), len(raw))
            assert not any(raw[len(a):]), topic
            pad = {i for i in range(len(a)) if a[i] != b[i]}
            assert all(a[i] == raw[i] for i in range(len(a)) if i not in pad), (topic, a.hex(' '), bytes(raw).hex(' '))
    assert set(checked) == set(types) | rows, checked


@pytest.mark.parametrize('labels', [['t_s'], ['t_s', 'x', 'y'], ['a', 'bb', 'ccc'], []])
def test_decode_labelled_row(labels):
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension
    values = RNG.normal(size=len(labels)).tolist()
    msg = make_labelled_row(labels, values) if labels else Float64MultiArray(data=[1.0, 2.0])
    raw = bytes(serialize_message(msg))
    got_labels, data, off = cdr.decode_labelled_row(raw)
    assert got_labels == ([lab for lab in ','.join(labels).split(',')] if labels else [])
    assert data == list(msg.data) and off == msg.layout.data_offset
    # two dimensions, an offset: the first dimension's labels are the row's
    msg2 = Float64MultiArray(data=[1.0, 2.0, 3.0])
    msg2.layout.dim = [MultiArrayDimension(label='u,v', size=2, stride=2),
                       MultiArrayDimension(label='w', size=1, stride=1)]
    msg2.layout.data_offset = 1
    assert cdr.decode_labelled_row(bytes(serialize_message(msg2))) == (['u', 'v'], [1.0, 2.0, 3.0], 1)
    with pytest.raises((ValueError, struct.error)):
        cdr.decode_labelled_row(raw[:len(raw) - 4])
    with pytest.raises(ValueError):
        cdr.decode_labelled_row(b'\x01\x02' + raw[2:])


def test_header_stamp_ns():
    for t_ns in (s for s in STAMPS if -2**31 * 10**9 <= s < 2**31 * 10**9):
        msg = obstacles_to_cloud(t_ns, np.ones((1, 5)), [3])
        assert cdr.header_stamp_ns(bytes(serialize_message(msg))) == t_ns
        assert cdr.header_stamp_ns(cdr.clock_cdr(t_ns)) == t_ns
    with pytest.raises((ValueError, struct.error)):
        cdr.header_stamp_ns(b'\x00\x01\x00\x00\x01')
