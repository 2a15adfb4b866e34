"""TF chain and URDF of the FFSM (ffsm_recorder.tf_tree), and /tf in a bag read by independent readers.

Pure: the messages are built and decoded with the rosbags typestore (tf2_msgs has no wheel), the bag is
written by the recorder's BagSink and read back with rosbags and with mcap + mcap-ros2-support.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from ffsm_recorder import tf_tree
from ffsm_recorder.recorder import BagSink
from ffsm_model.model import default_model, joint_positions, model_from_dict

ROOT = Path(__file__).resolve().parents[1]
TS = tf_tree.typestore()


def _three_link():
    return model_from_dict({'mount': [0.4, -0.1], 'links': [{'a': 0.3, 'b': 0.2, 'm': 2, 'I': 0.1},
                                                            {'a': 0.4, 'b': 0.1, 'm': 2, 'I': 0.1},
                                                            {'a': 0.2, 'b': 0.2, 'm': 1, 'I': 0.05}]})


@pytest.mark.parametrize('model', [default_model(), _three_link()], ids=['paper', 'three_link'])
def test_chain_composes_to_the_model_kinematics(model):
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = np.concatenate([rng.uniform(-2, 2, 2), rng.uniform(-math.pi, math.pi, 1 + model.n)])
        chain = tf_tree.transforms(model, q[:3], q[3:])
        assert [(p, c) for p, c, _, _ in chain] == list(zip(tf_tree.frame_names(model.n),
                                                            tf_tree.frame_names(model.n)[1:]))
        pose = tf_tree.compose(chain)
        pts = joint_positions(model, q)
        frames = [f'link{i + 1}' for i in range(model.n)] + ['ee']
        # the positions are sums of a few products of O(1) terms: agreement to ~1e-15 per term
        got = np.array([pose[f][:2] for f in frames])
        np.testing.assert_allclose(got, pts, rtol=0, atol=1e-12)
        assert abs(pose['base_link'][2] - q[2]) < 1e-12
        for q_ in (t[3] for t in chain):
            assert abs(np.linalg.norm(q_) - 1.0) < 1e-12


def test_theta_length_is_checked():
    with pytest.raises(ValueError, match='2 joints'):
        tf_tree.transforms(default_model(), (0, 0, 0), [0.0])


def _js(stamp_ns: int, pos) -> bytes:
    Time, Header = TS.types['builtin_interfaces/msg/Time'], TS.types['std_msgs/msg/Header']
    JS = TS.types['sensor_msgs/msg/JointState']
    msg = JS(header=Header(stamp=Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id=''),
             name=['joint1', 'joint2'], position=np.array(pos, float), velocity=np.zeros(2), effort=np.zeros(2))
    return bytes(TS.serialize_cdr(msg, 'sensor_msgs/msg/JointState'))


def _odom(stamp_ns: int, x: float, y: float, yaw: float) -> bytes:
    t = TS.types
    Time, Header = t['builtin_interfaces/msg/Time'], t['std_msgs/msg/Header']
    P, Q, Pose = t['geometry_msgs/msg/Point'], t['geometry_msgs/msg/Quaternion'], t['geometry_msgs/msg/Pose']
    PwC, TwC = t['geometry_msgs/msg/PoseWithCovariance'], t['geometry_msgs/msg/TwistWithCovariance']
    Tw, V = t['geometry_msgs/msg/Twist'], t['geometry_msgs/msg/Vector3']
    msg = t['nav_msgs/msg/Odometry'](
        header=Header(stamp=Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id='world'),
        child_frame_id='base_link',
        pose=PwC(pose=Pose(position=P(x=x, y=y, z=0.0), orientation=Q(x=0.0, y=0.0, z=math.sin(yaw / 2),
                                                                        w=math.cos(yaw / 2))),
                 covariance=np.zeros(36)),
        twist=TwC(twist=Tw(linear=V(x=0.0, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=0.0)), covariance=np.zeros(36)))
    return bytes(TS.serialize_cdr(msg, 'nav_msgs/msg/Odometry'))


def test_states_pair_by_stamp_in_any_order_and_bad_input_is_counted():
    tf = tf_tree.TfFromStates(default_model())
    assert tf.joint_states(_js(10_000_000, [0.1, 0.2])) is None       # waits for the odometry of its stamp
    assert tf.odometry(_odom(20_000_000, 1.0, 2.0, 0.3)) is None       # another stamp: no pair yet
    out = tf.odometry(_odom(10_000_000, 0.5, -0.5, 0.1))
    assert out is not None
    msg = TS.deserialize_cdr(out, tf_tree.TF_TYPE)
    assert len(msg.transforms) == 4          # world->base_link->link1->link2->ee
    assert all(t.header.stamp.sec == 0 and t.header.stamp.nanosec == 10_000_000 for t in msg.transforms)
    base = msg.transforms[0]
    assert (base.header.frame_id, base.child_frame_id) == ('world', 'base_link')
    assert (base.transform.translation.x, base.transform.translation.y) == (0.5, -0.5)
    # 20 ms came before its joint state: it pairs when the joint state arrives
    assert tf.joint_states(_js(20_000_000, [0.0, 0.0])) is not None
    assert tf.published == 2 and tf.rejected == 0
    assert tf.joint_states(_js(30_000_000, [math.nan, 0.0])) is None
    assert tf.joint_states(b'\x00\x01garbage') is None
    assert tf.joint_states(_js(30_000_000, [0.1])) is None               # wrong joint count
    assert tf.rejected == 3 and tf.published == 2


def test_bag_with_tf_reads_with_rosbags_and_mcap(tmp_path):
    from rosbags.highlevel import AnyReader

    bag = tmp_path / 'bag'
    sink = BagSink(bag)
    sink.open()
    sink.add_topic(tf_tree.TF_TOPIC, tf_tree.TF_TYPE)
    model = default_model()
    for k in range(5):
        chain = tf_tree.transforms(model, (0.01 * k, 0.0, 0.0), (0.1 * k, -0.1 * k))
        sink.put(tf_tree.TF_TOPIC, 1_000 + k, tf_tree.tf_message_cdr(k * 10_000_000, chain))
    sink.close()
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == '/tf']
        assert len(conns) == 1 and conns[0].msgtype == tf_tree.TF_TYPE
        msgs = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=conns)]
    assert len(msgs) == 5 and [t.child_frame_id for t in msgs[3].transforms] == ['base_link', 'link1', 'link2', 'ee']
    # an independent decoder: mcap-ros2-support builds its decoder from the schema text in the file
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    mcap_file = next(bag.glob('*.mcap'))
    with open(mcap_file, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        decoded = [m for _, ch, _, m in reader.iter_decoded_messages(topics=['/tf'])]
        schema = next(s for s in reader.get_summary().schemas.values() if s.name == tf_tree.TF_TYPE)
    assert b'geometry_msgs/TransformStamped[] transforms' in schema.data and b'MSG: geometry_msgs/Quaternion' in schema.data
    assert len(decoded) == 5
    last = decoded[4].transforms
    assert last[2].header.frame_id == 'link1' and last[2].child_frame_id == 'link2'
    assert math.isclose(2 * math.atan2(last[2].transform.rotation.z, last[2].transform.rotation.w), -0.4,
                        abs_tol=1e-12)


def test_urdf_is_generated_from_the_model_and_matches_the_tf_frames():
    text = (ROOT / 'ffsm_graph' / 'urdf' / 'ffsm.urdf').read_text()
    assert text == tf_tree.urdf(default_model()), 'regenerate ffsm_graph/urdf/ffsm.urdf with tf_tree.urdf'
    for model in (default_model(), _three_link()):
        robot = ET.fromstring(tf_tree.urdf(model))
        links = [e.get('name') for e in robot.findall('link')]
        assert links == tf_tree.frame_names(model.n)[1:]
        chain = tf_tree.transforms(model, (0, 0, 0), [0.0] * model.n)
        joints = robot.findall('joint')
        assert len(joints) == model.n + 1
        for joint, (parent, child, xyz, _) in zip(joints, chain[1:]):
            assert (joint.find('parent').get('link'), joint.find('child').get('link')) == (parent, child)
            origin = [float(v) for v in joint.find('origin').get('xyz').split()]
            assert origin == [xyz[0], xyz[1], 0.0]
        assert [j.get('type') for j in joints] == ['continuous'] * model.n + ['fixed']
        masses = [float(e.get('value')) for e in robot.iter('mass')]
        assert masses == [model.m0] + [lk.m for lk in model.links]
