"""Live view over the Foxglove WebSocket protocol (ffsm_recorder.foxglove_bridge), seen by a WebSocket client.

1. The bridge's Foxglove side alone (no DDS): a ``websockets`` client speaking ``foxglove.sdk.v1`` gets
   serverInfo and the advertised channels (cdr + ros2msg schemas), subscribes, and decodes what the
   bridge forwards: a JointState, the /tf computed from it and the odometry, the URDF.
2. ``./ffsm run paper --foxglove PORT`` (a real graph): the client sees the graph's topics advertised
   and receives joint states and /tf of the running simulation.
"""
from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from ffsm_recorder import tf_tree
from ffsm_recorder.foxglove_bridge import BRIDGE_SPECS, Bridge
from ffsm_model.paramspec import validate_params

websockets = pytest.importorskip('websockets')
ROOT = Path(__file__).resolve().parents[1]
SUBPROTOCOL = 'foxglove.sdk.v1'
TS = tf_tree.typestore()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


class Client:
    """A minimal Foxglove WebSocket client: channels by topic, decoded messages by topic."""

    def __init__(self, ws):
        self.ws = ws
        self.channels: dict[str, dict] = {}
        self.by_sub: dict[int, str] = {}
        self.messages: dict[str, list[bytes]] = {}
        self.server_info: dict | None = None

    async def pump(self, until, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while not until():
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f'timed out; channels {sorted(self.channels)}, '
                                     f'messages { {t: len(v) for t, v in self.messages.items()} }')
            try:
                m = await asyncio.wait_for(self.ws.recv(), min(left, 1.0))
            except asyncio.TimeoutError:
                continue
            if isinstance(m, str):
                d = json.loads(m)
                if d['op'] == 'serverInfo':
                    self.server_info = d
                elif d['op'] == 'advertise':
                    for ch in d['channels']:
                        self.channels[ch['topic']] = ch
            else:
                assert m[0] == 0x01, m[:1]                     # opcode: message data
                sub_id, _log_time = struct.unpack_from('<IQ', m, 1)
                self.messages.setdefault(self.by_sub[sub_id], []).append(bytes(m[13:]))

    async def subscribe(self, topics) -> None:
        subs = []
        for topic in topics:
            sid = len(self.by_sub) + 1
            self.by_sub[sid] = topic
            subs.append({'id': sid, 'channelId': self.channels[topic]['id']})
        await self.ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))

    def decode(self, topic: str, i: int = -1):
        return TS.deserialize_cdr(self.messages[topic][i], self.channels[topic]['schemaName'])


def _js(stamp_ns: int, pos) -> bytes:
    import numpy as np
    t = TS.types
    msg = t['sensor_msgs/msg/JointState'](
        header=t['std_msgs/msg/Header'](stamp=t['builtin_interfaces/msg/Time'](sec=0, nanosec=stamp_ns), frame_id=''),
        name=['joint1', 'joint2'], position=np.array(pos, float), velocity=np.zeros(2), effort=np.zeros(2))
    return bytes(TS.serialize_cdr(msg, 'sensor_msgs/msg/JointState'))


def _odom(stamp_ns: int) -> bytes:
    import numpy as np
    t = TS.types
    pose = t['geometry_msgs/msg/Pose'](position=t['geometry_msgs/msg/Point'](x=0.25, y=-0.5, z=0.0),
                                       orientation=t['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0))
    v = t['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=0.0)
    msg = t['nav_msgs/msg/Odometry'](
        header=t['std_msgs/msg/Header'](stamp=t['builtin_interfaces/msg/Time'](sec=0, nanosec=stamp_ns),
                                        frame_id='world'),
        child_frame_id='base_link', pose=t['geometry_msgs/msg/PoseWithCovariance'](pose=pose, covariance=np.zeros(36)),
        twist=t['geometry_msgs/msg/TwistWithCovariance'](twist=t['geometry_msgs/msg/Twist'](linear=v, angular=v),
                                                         covariance=np.zeros(36)))
    return bytes(TS.serialize_cdr(msg, 'nav_msgs/msg/Odometry'))


def test_client_receives_channels_and_messages_from_the_bridge():
    bridge = Bridge(validate_params(BRIDGE_SPECS, {'port': 0}))
    try:
        bridge.channel('/ffsm/joint_states', 'sensor_msgs/msg/JointState')
        bridge.channel('/ffsm/base_odom', 'nav_msgs/msg/Odometry')

        async def scenario():
            async with websockets.connect(f'ws://127.0.0.1:{bridge.port}', subprotocols=[SUBPROTOCOL]) as ws:
                assert ws.subprotocol == SUBPROTOCOL
                c = Client(ws)
                want = {'/ffsm/joint_states', '/ffsm/base_odom', '/tf', '/robot_description'}
                await c.pump(lambda: c.server_info is not None and want <= set(c.channels), 10.0)
                for topic in want:
                    ch = c.channels[topic]
                    assert ch['encoding'] == 'cdr' and ch['schemaEncoding'] == 'ros2msg', ch
                    msgdef, _ = TS.generate_msgdef(ch['schemaName'], ros_version=2)
                    assert ch['schema'] == msgdef, topic           # the full definition, as in the bag
                await c.subscribe(sorted(want))
                await asyncio.sleep(0.3)                            # the subscription reaches the server
                bridge.forward('/ffsm/joint_states', _js(10_000_000, [0.3, -0.2]))
                bridge.forward('/ffsm/base_odom', _odom(10_000_000))
                await c.pump(lambda: all(c.messages.get(t) for t in want), 10.0)
                return c

        c = asyncio.run(scenario())
    finally:
        bridge.close()
    assert list(c.decode('/ffsm/joint_states').position) == [0.3, -0.2]
    tf = c.decode('/tf')
    assert [(t.header.frame_id, t.child_frame_id) for t in tf.transforms] == [
        ('world', 'base_link'), ('base_link', 'link1'), ('link1', 'link2'), ('link2', 'ee')]
    assert (tf.transforms[0].transform.translation.x, tf.transforms[0].transform.translation.y) == (0.25, -0.5)
    robot = ET.fromstring(c.decode('/robot_description').data)
    assert [e.get('name') for e in robot.findall('link')] == ['base_link', 'link1', 'link2', 'ee']


@pytest.mark.ros
@pytest.mark.slow
def test_ffsm_run_foxglove_serves_the_running_graph(ros_domain, tmp_path):
    port = _free_port()
    proc = subprocess.Popen([sys.executable, '-m', 'ffsm_graph.cli', 'run', 'paper', '--out', str(tmp_path / 'run'), '--duration', '6',
                             '--domain', str(ros_domain), '--quiet', '--no-eval', '--foxglove', str(port)],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ), start_new_session=True)
    try:
        async def watch():
            deadline = time.monotonic() + 90
            while True:                                   # the bridge starts with the graph
                try:
                    ws = await websockets.connect(f'ws://127.0.0.1:{port}', subprotocols=[SUBPROTOCOL])
                    break
                except OSError:
                    assert proc.poll() is None, proc.communicate()[1][-3000:]
                    assert time.monotonic() < deadline, 'the bridge never listened'
                    await asyncio.sleep(0.3)
            async with ws:
                c = Client(ws)
                want = {'/ffsm/joint_states', '/tf', '/nmpc/predicted_path', '/obstacles/states'}
                await c.pump(lambda: want <= set(c.channels), 60.0)
                await c.subscribe(sorted(want))
                await c.pump(lambda: len(c.messages.get('/ffsm/joint_states', [])) >= 20
                             and len(c.messages.get('/tf', [])) >= 20
                             and c.messages.get('/nmpc/predicted_path'), 90.0)
                return c

        c = asyncio.run(watch())
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
        try:
            out, err = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            out, err = proc.communicate()
    js = c.decode('/ffsm/joint_states')
    assert list(js.name) == ['joint1', 'joint2']
    tf = c.decode('/tf')
    assert tf.transforms[-1].child_frame_id == 'ee'
    # the /tf of one state carries that state's stamp
    stamps = {(m.header.stamp.sec, m.header.stamp.nanosec) for m in (c.decode('/ffsm/joint_states', i)
                                                                    for i in range(len(c.messages['/ffsm/joint_states'])))}
    assert (tf.transforms[0].header.stamp.sec, tf.transforms[0].header.stamp.nanosec) in stamps
    assert len(c.decode('/nmpc/predicted_path').poses) > 0


def _field_type(msgtype: str, path: list[str]) -> None:
    """Walk ``path`` (field names, ``name[i]`` for sequences) through the ROS definitions; AssertionError
    naming the missing field."""
    for part in path:
        name = part.split('[')[0]
        fields = dict(TS.fielddefs[msgtype][1])
        assert name in fields, f'{msgtype} has no field {name}'
        kind, arg = fields[name]
        # rosbags field kinds: NAME (a message), BASE, ARRAY / SEQUENCE of (kind, arg)
        while kind.name in ('SEQUENCE', 'ARRAY'):
            assert '[' in part, f'{name} is a sequence: index it'
            kind, arg = arg[0]
        msgtype = arg if kind.name == 'NAME' else None


def test_layout_is_generated_and_every_panel_and_path_resolves():
    from ffsm_graph import foxglove_layout as FL
    from ffsm_interfaces import topics as T
    from ffsm_interfaces.step_info import step_info_labels
    path = ROOT / 'ffsm_graph' / 'foxglove' / 'ffsm_layout.json'
    assert path.read_text() == FL.text(), 'stale: run python -m ffsm_graph.foxglove_layout'
    lay = json.loads(path.read_text())

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node['first']) + leaves(node['second'])
    panels = leaves(lay['layout'])
    assert sorted(panels) == sorted(lay['configById'])
    assert {p.split('!')[0] for p in panels} == {'3D', 'Plot'}
    types = {info.name: info.type for info in T.TOPICS}
    types.update({tf_tree.TF_TOPIC: tf_tree.TF_TYPE, tf_tree.DESCRIPTION_TOPIC: 'std_msgs/msg/String'})
    script = lay['userNodes']['ffsm_tracking_error']['sourceCode']
    assert f'export const output = "{FL.ERROR_TOPIC}"' in script
    for topic in ('/ffsm/ee_pose', '/leader/ground_truth'):
        assert topic in script and topic in types
    labels = {}
    for pid, cfg in lay['configById'].items():
        if pid.startswith('Plot!'):
            assert cfg['paths'], pid
            for p in cfg['paths']:
                topic, _, rest = p['value'].partition('.')
                labels[p['value']] = p['label']
                if topic == FL.ERROR_TOPIC:
                    assert rest in ('error_m', 'error_x_m', 'error_y_m') and f'{rest}:' in script
                    continue
                assert topic in types, p['value']
                _field_type(types[topic], rest.split('.'))
        else:
            for topic in cfg['topics']:
                assert topic in types, topic
            assert cfg['layers']['urdf']['topic'] == tf_tree.DESCRIPTION_TOPIC
    info = step_info_labels(2)
    # the labelled columns are the ones the labels name
    for value, label in labels.items():
        if value.startswith('/nmpc/step_info.data['):
            i = int(value.split('[')[1].rstrip(']'))
            assert info[i] == label.split(' ')[0], (value, label)
        if value.startswith('/leader/ground_truth.data['):
            assert T.GROUND_TRUTH_FIELDS[int(value.split('[')[1].rstrip(']'))] == label
    assert {'Plot!tracking_error', 'Plot!clearance', 'Plot!torques', 'Plot!cf_state'} <= set(panels)
