"""``./ffsm topic`` against a live graph of small test nodes (started through the launcher), plus the
pure helpers (message -> YAML, QoS matching, rate statistics) against hand-computed answers."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import pytest
import yaml

from ffsm_graph import domains, topic_tool
from ffsm_graph.launcher import GraphSpec, Launcher, NodeSpec

ROOT = Path(__file__).resolve().parents[1]

NODE = textwrap.dedent('''
    import sys
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    rclpy.init(args=sys.argv)
    node = Node('x')
    role = node.declare_parameter('role', 'talker').value
    if role == 'talker':                      # reliable, 20 Hz
        pub = node.create_publisher(String, 'chatter', 10)
        n = [0]
        def tick():
            n[0] += 1
            pub.publish(String(data=f'hello {n[0]}'))
        node.create_timer(0.05, tick)
    elif role == 'best_effort':               # a reliable subscription would never match it
        pub = node.create_publisher(PoseStamped, 'be_pose',
                                    QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))
        msg = PoseStamped()
        msg.header.frame_id = 'world'
        msg.pose.position.x = 1.5
        node.create_timer(0.05, lambda: pub.publish(msg))
    elif role == 'latched':                   # published once: only transient_local gets it later
        pub = node.create_publisher(JointState, 'latched',
                                    QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        msg = JointState(name=['joint1', 'joint2'], position=[0.1, 0.2], velocity=[0.0] * 300)
        msg.header.frame_id = 'world'
        msg.header.stamp.sec = 42
        pub.publish(msg)
    elif role == 'listener':
        node.create_subscription(String, 'chatter', lambda m: None, 10)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
''')


@pytest.fixture(scope='module')
def graph(tmp_path_factory):
    script = tmp_path_factory.mktemp('topic_tool') / 'node.py'
    script.write_text(NODE)
    cmd = (sys.executable, str(script))
    spec = GraphSpec(tuple(NodeSpec(role, command=cmd, parameters={'role': role})
                           for role in ('talker', 'best_effort', 'latched', 'listener')))
    with domains.acquire_domain() as lease:
        with Launcher(spec, domain=lease.id, echo=False) as g:
            yield g


def ffsm_topic(graph, *args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env.pop('ROS_DOMAIN_ID', None)         # --domain must be what selects the graph
    return subprocess.run([str(ROOT / 'ffsm'), 'topic', '--domain', str(graph.domain_id), *args],
                          env=env, capture_output=True, text=True, timeout=timeout)


@pytest.mark.ros
def test_list_with_types(graph):
    r = ffsm_topic(graph, 'list', '-t')
    assert r.returncode == 0, r.stderr
    lines = set(r.stdout.splitlines())
    assert {'/chatter [std_msgs/msg/String]', '/be_pose [geometry_msgs/msg/PoseStamped]',
            '/latched [sensor_msgs/msg/JointState]', '/rosout [rcl_interfaces/msg/Log]'} <= lines
    r = ffsm_topic(graph, 'list')
    assert '/chatter' in r.stdout.splitlines()


@pytest.mark.ros
def test_info_verbose_names_nodes_and_qos(graph):
    r = ffsm_topic(graph, 'info', '/chatter', '-v')
    assert r.returncode == 0, r.stderr
    text = r.stdout
    assert text.startswith('Type: std_msgs/msg/String')
    assert 'Publisher count: 1' in text and 'Subscription count: 1' in text
    pub_part, sub_part = text.split('Subscription count: 1')
    assert 'Node name: talker' in pub_part and 'Endpoint type: PUBLISHER' in pub_part
    assert 'Node name: listener' in sub_part and 'Endpoint type: SUBSCRIPTION' in sub_part
    assert 'Reliability: RELIABLE' in pub_part
    r = ffsm_topic(graph, 'info', '/be_pose', '-v')
    assert 'Reliability: BEST_EFFORT' in r.stdout and 'Node name: best_effort' in r.stdout
    r = ffsm_topic(graph, 'info', '/latched')
    assert r.stdout.split('\n')[:2] == ['Type: sensor_msgs/msg/JointState', 'Publisher count: 1']
    r = ffsm_topic(graph, '--spin-time', '1', 'info', '/nope')
    assert r.returncode == 1 and 'Unknown topic /nope' in r.stderr


@pytest.mark.ros
def test_echo_once_matches_best_effort_publisher(graph):
    r = ffsm_topic(graph, 'echo', '/be_pose', '--once', '--timeout', '20')
    assert r.returncode == 0, r.stderr
    doc = yaml.safe_load(r.stdout.split('\n---')[0])
    assert doc['header']['frame_id'] == 'world'
    assert doc['pose']['position'] == {'x': 1.5, 'y': 0.0, 'z': 0.0}
    assert doc['pose']['orientation']['w'] == 1.0


@pytest.mark.ros
def test_echo_transient_local_field_and_truncation(graph):
    r = ffsm_topic(graph, 'echo', '/latched', '--once', '--timeout', '20')
    assert r.returncode == 0, r.stderr
    doc = yaml.safe_load(r.stdout.split('\n---')[0])
    assert doc['name'] == ['joint1', 'joint2'] and doc['position'] == [0.1, 0.2]
    assert doc['header']['stamp'] == {'sec': 42, 'nanosec': 0}
    assert len(doc['velocity']) == 129 and doc['velocity'][-1] == '...'     # 128 + marker
    r = ffsm_topic(graph, 'echo', '/latched', '--once', '--field', 'header.frame_id', '--timeout', '20')
    assert r.stdout.split('\n')[0] == 'world'
    r = ffsm_topic(graph, 'echo', '/latched', '--once', '--field', 'header.nope', '--timeout', '20')
    assert r.returncode == 2 and "'nope' is not a field" in r.stderr


@pytest.mark.ros
def test_echo_count_and_hz_on_talker(graph):
    r = ffsm_topic(graph, 'echo', '/chatter', '--count', '3', '--field', 'data', '--timeout', '20')
    values = [x for x in r.stdout.split('\n') if x.startswith('hello')]
    assert len(values) == 3
    numbers = [int(v.split()[1]) for v in values]
    assert numbers == sorted(numbers) and len(set(numbers)) == 3
    r = ffsm_topic(graph, 'hz', '/chatter', '--window', '30', '--duration', '2.5')
    assert r.returncode == 0, r.stderr
    last = [x for x in r.stdout.split('\n') if x.strip()][-2:]
    rate = float(last[0].split(':')[1])
    fields = last[1].split()
    lo, hi = float(fields[1].rstrip('s')), float(fields[3].rstrip('s'))
    assert lo <= 1.0 / rate <= hi                  # the mean period lies between min and max
    assert 5.0 < rate < 80.0                       # the talker's timer is 20 Hz (loose: loaded CI)
    assert int(fields[-1]) >= 10


@pytest.mark.ros
def test_echo_unknown_topic_fails_cleanly(graph):
    r = ffsm_topic(graph, 'echo', '/nope', '--wait', '1')
    assert r.returncode == 1 and 'topic /nope not found' in r.stderr


# ----------------------------------------------------------------------------------- pure helpers

def test_resolve_type():
    from sensor_msgs.msg import JointState
    assert topic_tool.resolve_type('sensor_msgs/msg/JointState') is JointState
    assert topic_tool.resolve_type('sensor_msgs/JointState') is JointState
    with pytest.raises(ValueError, match='not installed'):
        topic_tool.resolve_type('no_such_pkg_msgs/msg/X')
    with pytest.raises(ValueError, match='no type'):
        topic_tool.resolve_type('std_msgs/msg/NoSuchType')


def test_message_to_plain_and_fields():
    from geometry_msgs.msg import Point
    from nav_msgs.msg import Path as PathMsg
    from geometry_msgs.msg import PoseStamped
    path = PathMsg()
    path.poses = [PoseStamped(), PoseStamped()]
    path.poses[1].pose.position = Point(x=1.0, y=2.0, z=3.0)
    plain = topic_tool.message_to_plain(path)
    assert plain['poses'][1]['pose']['position'] == {'x': 1.0, 'y': 2.0, 'z': 3.0}
    assert list(plain) == ['header', 'poses']
    assert topic_tool.format_message(path, 'poses.1.pose.position.y') == '2.0'
    assert topic_tool.message_to_plain([1, 2, 3, 4], truncate=2) == [1, 2, '...']
    assert topic_tool.message_to_plain('abcdef', truncate=3) == 'abc...'
    with pytest.raises(ValueError, match='no item'):
        topic_tool.get_field(path, 'poses.7')


def test_matched_qos_follows_the_publishers():
    from rclpy.qos import DurabilityPolicy as D, ReliabilityPolicy as R
    rel_tl = SimpleNamespace(reliability=R.RELIABLE, durability=D.TRANSIENT_LOCAL)
    be_vol = SimpleNamespace(reliability=R.BEST_EFFORT, durability=D.VOLATILE)
    q = topic_tool.matched_qos([rel_tl])
    assert (q.reliability, q.durability) == (R.RELIABLE, D.TRANSIENT_LOCAL)
    q = topic_tool.matched_qos([rel_tl, be_vol])
    assert (q.reliability, q.durability) == (R.BEST_EFFORT, D.VOLATILE)
    q = topic_tool.matched_qos([])
    assert (q.reliability, q.durability) == (R.RELIABLE, D.VOLATILE)
    q = topic_tool.matched_qos([rel_tl], reliability='best_effort', durability='volatile')
    assert (q.reliability, q.durability) == (R.BEST_EFFORT, D.VOLATILE)


def test_rate_stats():
    assert topic_tool.rate_stats([1.0]) is None
    rate, lo, hi, std, n = topic_tool.rate_stats([0.0, 0.1, 0.3, 0.4])    # periods 0.1 0.2 0.1
    assert n == 3 and lo == pytest.approx(0.1) and hi == pytest.approx(0.2)
    assert rate == pytest.approx(3 / 0.4)
    assert std == pytest.approx((2 * (0.1 - 0.4 / 3) ** 2 + (0.2 - 0.4 / 3) ** 2) ** 0.5 / 3 ** 0.5)


def test_common_options_before_or_after_the_verb():
    import argparse
    parser = argparse.ArgumentParser()
    topic_tool.add_arguments(parser)
    assert parser.parse_args(['list', '--domain', '35', '-t']).domain == 35
    assert parser.parse_args(['--domain', '36', 'hz', '/x']).domain == 36
    assert parser.parse_args(['echo', '/x']).domain is None
    assert parser.parse_args(['info', '/x', '--spin-time', '1']).spin_time == 1.0
