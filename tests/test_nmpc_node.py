"""The controller node ``ffsm_nmpc_node``: parameter table and params file, invalid parameters, its
subscriptions seen through the graph API, and hostile input on a real DDS domain (fuzz-lite).

The fuzz-lite test drives the node alone (realtime clock): valid joint states with their base
odometry are answered by exactly one torque command stamped like the state; each hostile message
(NaN, Inf, wrong length, missing / unknown / absent names, huge values, future and stale stamps,
wrong frames, a non-unit quaternion, an empty preview, a NaN obstacle) is answered by nothing and
counted under its own ``rejected_<topic>_<reason>`` key; a burst leaves the node alive; every
command ever published is finite and within ``tau_max``.
"""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from ffsm_model.model_params import MODEL_SPECS, model_from_params, model_to_params
from ffsm_model.paramspec import defaults
from ffsm_model import model as fm
from ffsm_model.errors import ConfigError
from ffsm_nmpc_node.params import NODE_PARAMS, REJECT_REASONS, node_config
from rosnode import TestSideNode, exit_output, stop_node

ROOT = Path(__file__).resolve().parents[1]
EXE = str(Path(sys.executable).with_name('ffsm_nmpc_node'))
PARAMS_FILE = ROOT / 'ros2_ws/params/ffsm_nmpc.yaml'
TAU_MAX = 4.0


# ------------------------------------------------------------------------------------------ pure
def test_params_file_holds_every_parameter_at_its_default():
    data = yaml.safe_load(PARAMS_FILE.read_text())
    values = data['ffsm_nmpc']['ros__parameters']
    assert set(values) == {s.name for s in NODE_PARAMS}
    assert values == defaults(NODE_PARAMS)
    cfg = node_config(values)
    assert cfg.model == fm.default_model() and cfg.tau_max.tolist() == [10.0, 10.0]


def test_model_params_are_shared_with_the_simulator_and_round_trip():
    from ffsm_sim.params import SIM_SPECS
    sim = {s.name: s for s in SIM_SPECS}
    assert all(sim[s.name] == s for s in MODEL_SPECS)
    assert model_to_params(fm.default_model()) == defaults(MODEL_SPECS)
    three = fm.FfsmModel(m0=30.0, I0=5.0, base_size=(0.8, 0.6), mount=(0.4, 0.1),
                         links=(fm.LinkParams(.5, .4, 4, .3), fm.LinkParams(.3, .3, 2, .1),
                                fm.LinkParams(.2, .1, 1, .05)))
    assert model_from_params(model_to_params(three)) == three
    cfg = node_config({**model_to_params(three), 'tau_max': [1.0, 2.0, 3.0]})
    assert cfg.n == 3 and cfg.tau_max.tolist() == [1.0, 2.0, 3.0]


@pytest.mark.parametrize('values, name', [
    ({'Np': 0}, 'Np'), ({'Nc': 30}, 'Nc'), ({'link_m': [4.0, -3.0]}, r'link_m\[1\]'),
    ({'link_b': [0.5]}, 'link_b'), ({'tau_max': [1.0, 2.0, 3.0]}, 'tau_max'),
    ({'base_velocity_source': 'magic'}, 'base_velocity_source'), ({'future_tolerance_s': 0.0}, 'future_tolerance_s'),
    ({'bogus': 1}, 'bogus'),
])
def test_invalid_values_name_the_parameter(values, name):
    with pytest.raises(ConfigError, match=rf'^{name}:'):
        node_config(values)


# ------------------------------------------------------------------------------------------ ROS
def start_node(*params: str, params_file: Path | None = None) -> subprocess.Popen:
    args = [EXE, '--ros-args']
    if params_file is not None:
        args += ['--params-file', str(params_file)]
    for p in params:
        args += ['-p', p]
    args += ['-p', 'allow_foreign_publishers:=true']   # the test's own node publishes the inputs
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True, env=dict(os.environ))



@pytest.mark.ros
@pytest.mark.parametrize('param, name', [
    ('Nc:=40', 'Nc'), ('link_m:=[4.0, -3.0]', 'link_m[1]'), ('predictor:=oracle', 'predictor'),
])
def test_invalid_parameter_exits_2_naming_it(ros_domain, param, name):
    proc = start_node(param)
    out = exit_output(proc)
    assert proc.returncode == 2, out
    assert f'invalid parameter {name}:' in out
    assert 'Traceback' not in out


class Harness(TestSideNode):
    """Test-side node in its own context: publishes at the controller, records what it publishes."""

    def __init__(self):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Odometry, Path as PathMsg
        from sensor_msgs.msg import JointState, PointCloud2

        from ffsm_interfaces import topics as tp
        super().__init__('nmpc_test_harness')
        self.cmds: list = []
        self.diags: list = []
        q = tp.qos(tp.QOS_STATE)
        self.pub_js = self.node.create_publisher(JointState, tp.TOPIC_JOINT_STATES, q)
        self.pub_odom = self.node.create_publisher(Odometry, tp.TOPIC_BASE_ODOM, q)
        self.pub_pose = self.node.create_publisher(PoseStamped, tp.TOPIC_LEADER_POSE, q)
        self.pub_preview = self.node.create_publisher(PathMsg, tp.TOPIC_LEADER_PREVIEW, tp.qos(tp.QOS_LATEST))
        self.pub_obs = self.node.create_publisher(PointCloud2, tp.TOPIC_OBSTACLES, q)
        self.node.create_subscription(JointState, tp.TOPIC_TORQUE_CMD, self.cmds.append, q)
        self.node.create_subscription(DiagnosticArray, tp.TOPIC_DIAGNOSTICS, self.diags.append, q)

    def matched(self) -> bool:
        return all(p.get_subscription_count() > 0 for p in (self.pub_js, self.pub_odom, self.pub_pose,
                                                            self.pub_preview, self.pub_obs))



def counters(diag_array) -> dict[str, str]:
    return {kv.key: kv.value for kv in diag_array.status[0].values}


@pytest.mark.ros
def test_subscriptions_exclude_the_ground_truth_and_params_file_loads(ros_domain):
    proc = start_node(params_file=PARAMS_FILE)       # also: rcl parses the file (.inf lists included)
    h = Harness()
    try:
        assert h.spin_until(lambda: 'ffsm_nmpc' in h.node.get_node_names(), 20.0), 'node not discovered'
        subs: set[str] = set()

        def found():
            subs.update(t for t, _ in h.node.get_subscriber_names_and_types_by_node('ffsm_nmpc', '/'))
            return {'/ffsm/joint_states', '/leader/preview', '/obstacles/states'} <= subs
        assert h.spin_until(found, 10.0), subs
        h.spin_for(0.5)
        found()
    finally:
        h.close()
        out = stop_node(proc)
    assert subs == {'/ffsm/joint_states', '/ffsm/base_odom', '/leader/pose', '/leader/preview',
                    '/obstacles/states'}, (subs, out)
    assert '/leader/ground_truth' not in subs


def test_reject_reasons_cover_the_documented_cases():
    assert {'non_finite', 'wrong_length', 'missing_joint', 'unknown_joint', 'huge_value', 'stale_stamp',
            'future_stamp'} <= set(REJECT_REASONS['joint_states'])


@pytest.mark.ros
def test_hostile_input_is_rejected_counted_and_never_yields_a_bad_torque(ros_domain):
    from ffsm_interfaces.convert import (joint_state_msg, obstacles_to_cloud, odometry_msg, pose_stamped_msg,
                                    stamp_to_ns)
    from nav_msgs.msg import Path as PathMsg

    from ffsm_model.ik import initial_configuration
    model = fm.default_model()
    q0 = initial_configuration(model, (1.0, 0.0))
    names = ['joint1', 'joint2']
    proc = start_node(f'tau_max:=[{TAU_MAX}]', 'diagnostics_period_s:=0.2')
    h = Harness()
    sent_valid: list[int] = []
    try:
        assert h.spin_until(h.matched, 20.0), 'controller subscriptions not matched'
        h.spin_for(0.3)
        last = [0]

        def stamp() -> int:
            # now (the node judges stamps against its own wall clock: more than future_tolerance_s
            # behind it is stale_stamp), strictly increasing
            last[0] = max(last[0] + 1_000_000, time.time_ns())
            return last[0]

        def leader(t_ns):
            h.pub_pose.publish(pose_stamped_msg(t_ns, [1.0, 0.0]))
            path = PathMsg()
            path.header = pose_stamped_msg(t_ns, [0, 0]).header
            path.poses = [pose_stamped_msg(t_ns + i * 10_000_000, [np.cos(0.01 * i), np.sin(0.01 * i)])
                          for i in range(1, 41)]
            h.pub_preview.publish(path)

        def valid(t_ns, js_names=names, theta=q0[3:], wait=True):
            h.pub_odom.publish(odometry_msg(t_ns, q0[:3], [0.0, 0.0, 0.0]))
            order = [names.index(nm) for nm in js_names]
            h.pub_js.publish(joint_state_msg(t_ns, js_names, np.asarray(theta)[order],
                                             np.array([0.3, -0.2])[order]))
            sent_valid.append(t_ns)
            if wait:
                assert h.spin_until(lambda: any(stamp_to_ns(c.header.stamp) == t_ns for c in h.cmds), 10.0), \
                    f'no command for the valid state {t_ns}'

        t = stamp()
        leader(t)
        h.spin_for(0.2)
        # before any base odometry: the node waits (no command) and counts it
        h.pub_js.publish(joint_state_msg(stamp(), names, q0[3:], [0.0, 0.0]))
        h.spin_for(0.4)
        assert not h.cmds, 'commanded without base odometry'
        valid(stamp())
        valid(stamp(), js_names=['joint2', 'joint1'])            # reordered by name: accepted
        n_answered = len(h.cmds)

        # hostile joint states (no command expected for any of them)
        js = h.pub_js.publish
        js(joint_state_msg(stamp(), names, [np.nan, 1.0], [0.0, 0.0]))        # non_finite
        js(joint_state_msg(stamp(), names, [0.1, 1.0], [np.inf, 0.0]))        # non_finite
        js(joint_state_msg(stamp(), names, [0.1, 1.0, 2.0], [0.0, 0.0, 0.0]))  # wrong_length
        js(joint_state_msg(stamp(), names, [0.1, 1.0], []))                   # wrong_length (no velocity)
        js(joint_state_msg(stamp(), ['joint1'], [0.1], [0.0]))                # missing_joint
        js(joint_state_msg(stamp(), [], [0.1, 1.0], [0.0, 0.0]))              # missing_joint (no names)
        js(joint_state_msg(stamp(), ['joint1', 'wrist'], [0.1, 1.0], [0.0, 0.0]))   # unknown_joint
        js(joint_state_msg(stamp(), names, [1e9, 1.0], [0.0, 0.0]))           # huge_value
        js(joint_state_msg(stamp() + 100 * 10 ** 9, names, [0.1, 1.0], [0.0, 0.0]))  # future_stamp
        js(joint_state_msg(sent_valid[0] - 10_000_000, names, [0.1, 1.0], [0.0, 0.0]))  # stale_stamp
        # hostile odometry, leader pose / preview, obstacles
        od = odometry_msg(stamp(), [np.nan, 0.0, 0.0], [0.0, 0.0, 0.0])
        h.pub_odom.publish(od)                                               # non_finite
        h.pub_odom.publish(odometry_msg(stamp(), q0[:3], [0, 0, 0], frame_id='map'))   # wrong_frame
        od = odometry_msg(stamp(), q0[:3], [0, 0, 0])
        od.pose.pose.orientation.w = 3.0
        h.pub_odom.publish(od)                                               # bad_quaternion
        h.pub_pose.publish(pose_stamped_msg(stamp(), [np.nan, 0.0]))          # non_finite
        h.pub_pose.publish(pose_stamped_msg(stamp(), [1.0, 0.0], frame_id='base_link'))  # wrong_frame
        empty = PathMsg()
        empty.header = pose_stamped_msg(stamp(), [0, 0]).header
        h.pub_preview.publish(empty)                                         # empty
        h.pub_obs.publish(obstacles_to_cloud(stamp(), np.array([[0.0, 0.0, 0.0, 0.0, np.nan]])))  # non_finite
        h.pub_obs.publish(obstacles_to_cloud(stamp(), np.array([[2.0, 2.0, 0.0, 0.0, 0.1]]),
                                             frame_id='map'))                # wrong_frame
        h.spin_for(0.5)
        assert len(h.cmds) == n_answered, 'a hostile message produced a command'

        # the node still answers valid states, then a burst of 60 states at once
        valid(stamp())
        for _ in range(60):
            valid(stamp(), wait=False)
        assert h.spin_until(lambda: any(stamp_to_ns(c.header.stamp) == sent_valid[-1] for c in h.cmds), 15.0)
        h.diags.clear()
        assert h.spin_until(lambda: any(counters(d).get('rejected_obstacles_wrong_frame') == '1'
                                        for d in h.diags), 5.0)
        diag = counters(h.diags[-1])
        assert proc.poll() is None, 'the controller died'
    finally:
        h.close()
        out = stop_node(proc)

    expected = {
        'joint_states': {'non_finite': 2, 'wrong_length': 2, 'missing_joint': 2, 'unknown_joint': 1,
                         'huge_value': 1, 'future_stamp': 1, 'stale_stamp': 1},
        'base_odom': {'non_finite': 1, 'wrong_frame': 1, 'bad_quaternion': 1},
        'leader_pose': {'non_finite': 1, 'wrong_frame': 1},
        'leader_preview': {'empty': 1},
        'obstacles': {'non_finite': 1, 'wrong_frame': 1},
    }
    for topic, reasons in REJECT_REASONS.items():
        for r in reasons:
            want = expected.get(topic, {}).get(r, 0)
            assert diag[f'rejected_{topic}_{r}'] == str(want), (topic, r, diag, out[-2000:])
    assert diag['step_exceptions'] == '0' and diag['torque_non_finite'] == '0'
    assert int(diag['waiting_for_odom']) == 1
    tau = np.array([list(c.effort) for c in h.cmds])
    assert np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= TAU_MAX)
    stamps = [stamp_to_ns(c.header.stamp) for c in h.cmds]
    assert set(stamps) <= set(sent_valid) and len(set(stamps)) == len(stamps)
    assert int(diag['steps']) == len(stamps)
    print(f'fuzz-lite: {sum(sum(v.values()) for v in expected.values())} hostile messages rejected, '
          f'{len(stamps)} commands for {len(sent_valid)} valid states (burst: '
          f'{diag["states_superseded"]} superseded), max |tau| {np.abs(tau).max():.2f} N m')


def test_preview_cdr_decoder_matches_rclpy_deserialization():
    """The node takes /leader/preview raw and decodes it itself (docs/performance.md); the answer is
    rclpy's own deserialization of the same bytes."""
    from nav_msgs.msg import Path as PathMsg
    from rclpy.serialization import deserialize_message, serialize_message

    from ffsm_interfaces.convert import pose_stamped_msg
    from ffsm_interfaces.cdr import decode_path_cdr
    rng = np.random.default_rng(7)
    for m in (0, 1, 3, 20, 41):
        path = PathMsg()
        path.header = pose_stamped_msg(int(rng.integers(0, 10 ** 12)), [0, 0], frame_id='w' * int(rng.integers(0, 9))).header
        path.poses = [pose_stamped_msg(int(rng.integers(0, 10 ** 12)), rng.normal(size=2) * 1e3,
                                       frame_id=('world', '', 'map', 'x' * 13)[i % 4]) for i in range(m)]
        for ps in path.poses:
            ps.pose.position.z = float(rng.normal())
        raw = serialize_message(path)
        ref = deserialize_message(raw, PathMsg)
        stamp_ns, frame, count, frames, times, xys = decode_path_cdr(raw, 10000)
        assert stamp_ns == ref.header.stamp.sec * 10 ** 9 + ref.header.stamp.nanosec
        assert frame == ref.header.frame_id and count == len(ref.poses) == m
        assert frames == {ps.header.frame_id for ps in ref.poses}
        np.testing.assert_array_equal(times, [ps.header.stamp.sec + ps.header.stamp.nanosec * 1e-9 for ps in ref.poses])
        np.testing.assert_array_equal(
            xys, np.array([[ps.pose.position.x, ps.pose.position.y] for ps in ref.poses], float).reshape(-1, 2))
        if m:
            assert decode_path_cdr(raw, m - 1)[3:] == (None, None, None)    # too long: not decoded
            with pytest.raises(Exception):
                decode_path_cdr(raw[:-8], 10000)                            # truncated: refused


# ------------------------------------------------------------------ pairing by stamp (issue 16)
def _step_with_inputs(feed_ahead: bool, ahead_first: bool = True) -> bytes:
    """An in-process controller in sim time at t0; fed the tick inputs of t0 and (``feed_ahead``)
    those of t0 + 10 ms (far away: a different reference and obstacle), then the state of t0.
    Returns the serialized command for t0."""
    import rclpy
    from nav_msgs.msg import Path as PathMsg
    from rclpy.parameter import Parameter
    from rclpy.time import Time

    from ffsm_interfaces.convert import joint_state_msg, obstacles_to_cloud, odometry_msg, pose_stamped_msg
    from ffsm_model.ik import initial_configuration
    from ffsm_nmpc_node.node import NmpcNode
    model = fm.default_model()
    q0 = initial_configuration(model, (1.0, 0.0))
    t0, t1 = 1_000_000_000, 1_010_000_000
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = NmpcNode(context=ctx, parameter_overrides=[Parameter('use_sim_time', value=True),
                                                          Parameter('lockstep_startup_wait_s', value=0.0)])
        try:
            clock = node.get_clock()
            clock._set_ros_time_is_active(True)
            clock.set_ros_time_override(Time(nanoseconds=t0, clock_type=clock.clock_type))

            def leader(t_ns, x):
                node._on_leader_pose(pose_stamped_msg(t_ns, [x, 0.0]))
                path = PathMsg()
                path.header = pose_stamped_msg(t_ns, [0, 0]).header
                path.poses = [pose_stamped_msg(t_ns + i * 10_000_000, [x, 0.01 * i]) for i in range(1, 41)]
                node._on_leader_preview(path)

            def obstacles(t_ns, x):
                node._on_obstacles(obstacles_to_cloud(t_ns, np.array([[x, 0.0, 0.0, 0.0, 0.1]]), [0]))

            def ahead():
                leader(t1, -1.5)
                obstacles(t1, 1.2)
            if feed_ahead and ahead_first:
                ahead()
            leader(t0, 1.0)
            obstacles(t0, 2.5)
            if feed_ahead and not ahead_first:
                ahead()
            node._on_odom(odometry_msg(t0, q0[:3], [0.0, 0.0, 0.0]))
            node._on_joint_state(joint_state_msg(t0, ['joint1', 'joint2'], q0[3:], [0.0, 0.0]))
            assert node.service(None), 'no step on the state of t0'
            assert node._slot.answered_ns == t0
            held = node._ticks.held_stamps()
            assert held == ([t1, t1, t1] if feed_ahead else [])       # pose, preview, obstacles of t1
            return node._last_cmd
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


def test_tick_inputs_stamped_ahead_wait_for_their_own_step():
    """Lockstep pairing by stamp: inputs of the next tick (the leader and the obstacle node publish
    them ahead, on /clock t_k) are held; the step on state t0 sees exactly the inputs stamped <= t0,
    whether the next tick's inputs came before or after this tick's."""
    alone = _step_with_inputs(feed_ahead=False)
    assert _step_with_inputs(feed_ahead=True, ahead_first=True) == alone
    assert _step_with_inputs(feed_ahead=True, ahead_first=False) == alone


def test_each_rejection_is_counted_once_under_its_reason_and_changes_nothing():
    """In-process (no messages exchanged): the callbacks ask ffsm_nmpc_node.inputs / .pairing and
    count each refused message once, ``rejected_<topic>_<reason>``; nothing else moves."""
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.time import Time

    from ffsm_interfaces.convert import joint_state_msg, obstacles_to_cloud, odometry_msg, pose_stamped_msg
    from ffsm_nmpc_node.node import NmpcNode
    t0, s = 5_000_000_000, 1_000_000_000
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = NmpcNode(context=ctx, parameter_overrides=[Parameter('use_sim_time', value=True)])
        try:
            clock = node.get_clock()
            clock._set_ros_time_is_active(True)
            clock.set_ros_time_override(Time(nanoseconds=t0, clock_type=clock.clock_type))
            before = dict(node.counters)
            names = ['joint1', 'joint2']
            node._on_joint_state(joint_state_msg(t0 + s, names, [0.1, 0.2], [0.0, 0.0]))     # future
            node._on_joint_state(joint_state_msg(t0, names, [np.nan, 0.2], [0.0, 0.0]))      # NaN
            node._on_leader_pose(pose_stamped_msg(t0, [np.nan, 0.0]))                        # NaN
            node._on_leader_pose(pose_stamped_msg(t0, [1.0, 0.0]))                           # ok
            node._on_leader_pose(pose_stamped_msg(t0 - 1_000_000, [1.0, 0.0]))               # out of order
            cloud = obstacles_to_cloud(t0, np.array([[1.0, 0.0, 0.0, 0.0, 0.1]]), [0])
            cloud.header.frame_id = 'map'
            node._on_obstacles(cloud)                                                        # wrong frame
            node._on_odom(odometry_msg(t0 - s, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]))            # stale
            node._on_odom(odometry_msg(t0, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]))                # ok
            node._on_odom(odometry_msg(t0 - 1_000_000, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]))    # older: stale
            moved = {k: v - before.get(k, 0) for k, v in node.counters.items() if v != before.get(k, 0)}
            assert moved == {'rejected_joint_states_future_stamp': 1, 'rejected_joint_states_non_finite': 1,
                             'rejected_leader_pose_non_finite': 1, 'rejected_leader_pose_out_of_order': 1,
                             'rejected_obstacles_wrong_frame': 1, 'rejected_base_odom_stale_stamp': 2}
            assert node._slot.pending is None and node._ticks.held_stamps() == []
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
