"""Hostile clients on the domain of a launched lockstep paper run (issue 15).

Two clients publish on every subscription of every node of the graph (simulator, controller, leader,
obstacle node), from before the first ``/clock`` to the end of the run, at ~250 Hz each:

- **foreign** (node ``hostile_client``): well-formed messages stamped for the current or the next
  tick, 0.3 s ahead, 100 s ahead (before the first clock too), a valid command for the current tick,
  ``/clock`` jumps, the start signal. Every one must be refused by the publisher check
  (``rejected_<input>_foreign_publisher``) and ignored by evaluation (``skipped_messages``).
- **impostors** (nodes named ``ffsm_sim``, ``ffsm_nmpc``, ``virtual_leader``, ``obstacle_node``: a
  stray node with a graph node's name passes the publisher check, README threat model): ill-formed
  messages only (NaN / Inf, wrong lengths, unknown and missing joints, truncated and mis-sized
  PointCloud2 (point_step 48), stamps far ahead and behind, ``/clock`` with a negative time). Every
  one must be refused by the content and stamp checks, counted by reason, and skipped by evaluation.

The run must complete (exit 0, the simulator reports the whole duration), and its tracking and
clearance figures and its end-effector path must equal the clean golden run's over the same window
within the golden tolerances (``ffsm_graph.golden``): the graph did not notice. The run is the paper
scenario cut to DURATION_S (the first avoidance and the approach of the second are inside).
"""
from __future__ import annotations

import collections
import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from ffsm_interfaces import topics as T

pytestmark = [pytest.mark.ros, pytest.mark.flaky(reruns=0)]

DURATION_S = 3.0
PERIOD_NS = 10_000_000
RATE_HZ = 250.0             # per client
NAMES = T.joint_names(2)


class Clients:
    """The two clients (own rclpy context, one thread) and what they sent."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from std_msgs.msg import Float64MultiArray
        self.rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        mk = lambda name: rclpy.create_node(name, context=self.ctx, start_parameter_services=False,  # noqa: E731
                                            enable_rosout=False)
        self.foreign = mk('hostile_client')
        self.imp = {n: mk(n) for n in ('ffsm_sim', 'ffsm_nmpc', 'virtual_leader', 'obstacle_node')}
        self.ex = SingleThreadedExecutor(context=self.ctx)
        for n in [self.foreign, *self.imp.values()]:
            self.ex.add_node(n)
        self.t_now = 0                                   # newest tick the real controller answered [ns]
        self.foreign.create_subscription(Float64MultiArray, T.TOPIC_STEP_INFO, self._on_info, T.qos(T.QOS_LOG))
        self.pubs: dict[tuple[str, str], object] = {}
        self.sent: collections.Counter = collections.Counter()
        self.stop = threading.Event()
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _on_info(self, msg) -> None:
        from ffsm_interfaces.convert import labelled_row
        try:
            self.t_now = max(self.t_now, int(round(labelled_row(msg)['t_s'] * 1e9)))
        except Exception:  # noqa: BLE001
            pass

    def pub(self, node, topic: str, typ, qos):
        key = (node.get_name() + ('*' if node is self.foreign else ''), topic)
        if key not in self.pubs:
            self.pubs[key] = node.create_publisher(typ, topic, T.qos(qos))
        return self.pubs[key]

    # ------------------------------------------------------------------------------ the cases
    def cases(self, rng: np.random.Generator):
        """(node, topic, type, qos, message, label) for one round, around the current tick."""
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Odometry, Path as PathMsg
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState, PointCloud2
        from std_msgs.msg import Empty, Float64MultiArray

        import fuzz
        from ffsm_interfaces.convert import (joint_state_msg, make_labelled_row, ns_to_stamp, obstacles_to_cloud,
                                        odometry_msg, pose_stamped_msg)
        t = self.t_now
        nxt = t + PERIOD_NS
        far = 100 * 1_000_000_000
        th, thd = rng.uniform(-1, 1, 2), rng.uniform(-0.5, 0.5, 2)
        xy = rng.uniform(-1, 1, 2)
        obs = np.array([[*rng.uniform(-2, 2, 2), 0.0, 0.0, 0.2]])
        prev_st = [nxt + (i + 1) * PERIOD_NS for i in range(10)]
        prev_xy = xy + 0.01 * np.arange(1, 11)[:, None]
        f = self.foreign
        S, N, L, O = (self.imp[k] for k in ('ffsm_sim', 'ffsm_nmpc', 'virtual_leader', 'obstacle_node'))
        truth = lambda ts: make_labelled_row(T.GROUND_TRUTH_FIELDS, [ts, *xy, 0.0, 0.0, 1.0, 1.0])  # noqa: E731
        out = [
            # foreign, well-formed: would take ticks, move clocks and watermarks if accepted
            (f, T.TOPIC_TORQUE_CMD, JointState, T.QOS_STATE, joint_state_msg(t, NAMES, effort=[3.0, -3.0]), 'cmd now'),
            (f, T.TOPIC_JOINT_STATES, JointState, T.QOS_STATE, joint_state_msg(nxt, NAMES, th, thd), 'state next'),
            (f, T.TOPIC_JOINT_STATES, JointState, T.QOS_STATE, joint_state_msg(t + 300_000_000, NAMES, th, thd),
             'state +0.3 s'),
            (f, T.TOPIC_BASE_ODOM, Odometry, T.QOS_STATE, odometry_msg(nxt, np.array([0.1, 0.2, 0.3]), np.zeros(3)),
             'odom next'),
            (f, T.TOPIC_LEADER_POSE, PoseStamped, T.QOS_STATE, pose_stamped_msg(far, xy), 'pose +100 s'),
            (f, T.TOPIC_LEADER_POSE, PoseStamped, T.QOS_STATE, pose_stamped_msg(nxt, xy), 'pose next'),
            (f, T.TOPIC_LEADER_PREVIEW, PathMsg, T.QOS_LATEST, fuzz.path_msg(nxt, prev_st, prev_xy), 'preview'),
            (f, T.TOPIC_LEADER_TRUTH, Float64MultiArray, T.QOS_LOG, truth(nxt * 1e-9), 'truth next'),
            (f, T.TOPIC_OBSTACLES, PointCloud2, T.QOS_STATE, obstacles_to_cloud(nxt, obs), 'cloud next'),
            (f, T.TOPIC_CLOCK, Clock, T.QOS_LATEST, Clock(clock=ns_to_stamp(t + 300_000_000)), 'clock +0.3 s'),
            (f, T.TOPIC_CLOCK, Clock, T.QOS_LATEST, Clock(clock=ns_to_stamp(far)), 'clock +100 s'),
            (f, T.TOPIC_START, Empty, T.QOS_START, Empty(), 'start'),
        ]
        bad = rng.choice([math.nan, math.inf, -math.inf])
        m_step = obstacles_to_cloud(t + 1, obs)
        m_step.point_step = 48                               # fields beyond point_step
        m_step.row_step = 48
        m_trunc = obstacles_to_cloud(t + 1, obs)
        m_trunc.data = bytes(m_trunc.data)[:-8]
        m_wide = obstacles_to_cloud(t + 1, obs)
        m_wide.width += 1
        nan_obs = obs.copy()
        nan_obs[0, 0] = bad
        odom_nan = odometry_msg(t + 1, np.array([0.1, 0.2, 0.3]), np.zeros(3))
        odom_nan.pose.pose.position.x = bad
        no_labels = Float64MultiArray(data=[nxt * 1e-9, 1.0])
        out += [
            # impostors (a graph node's name), ill-formed only
            (N, T.TOPIC_TORQUE_CMD, JointState, T.QOS_STATE, joint_state_msg(t, NAMES, effort=[bad, 0.0]), 'cmd NaN now'),
            (N, T.TOPIC_TORQUE_CMD, JointState, T.QOS_STATE, joint_state_msg(t, NAMES, effort=[1.0]), 'cmd short now'),
            (N, T.TOPIC_TORQUE_CMD, JointState, T.QOS_STATE, joint_state_msg(t, ['joint1', 'elbow'], effort=[1.0, 1.0]),
             'cmd unknown joint'),
            (N, T.TOPIC_TORQUE_CMD, JointState, T.QOS_STATE, joint_state_msg(t + far, NAMES, effort=[1.0, 1.0]),
             'cmd +100 s'),
            (S, T.TOPIC_JOINT_STATES, JointState, T.QOS_STATE, joint_state_msg(nxt, NAMES, [bad, 0.0], thd), 'state NaN'),
            (S, T.TOPIC_JOINT_STATES, JointState, T.QOS_STATE, joint_state_msg(nxt, NAMES, [0.0], thd), 'state short'),
            (S, T.TOPIC_JOINT_STATES, JointState, T.QOS_STATE, joint_state_msg(nxt, ['joint1', 'wrist'], th, thd),
             'state unknown joint'),
            (S, T.TOPIC_JOINT_STATES, JointState, T.QOS_STATE, joint_state_msg(nxt, NAMES[:1], th[:1], thd[:1]),
             'state missing joint'),
            (S, T.TOPIC_JOINT_STATES, JointState, T.QOS_STATE,
             joint_state_msg(t + far + int(rng.integers(1, PERIOD_NS)), NAMES, th, thd), 'state +100 s'),
            (S, T.TOPIC_BASE_ODOM, Odometry, T.QOS_STATE, odom_nan, 'odom NaN'),
            (S, T.TOPIC_BASE_ODOM, Odometry, T.QOS_STATE,
             odometry_msg(t + 2 * far + 7, np.array([0.1, 0.2, 0.3]), np.zeros(3)), 'odom +200 s'),
            (S, T.TOPIC_CLOCK, Clock, T.QOS_LATEST, Clock(clock=ns_to_stamp(-1_000_000_000)), 'clock negative'),
            (L, T.TOPIC_LEADER_POSE, PoseStamped, T.QOS_STATE, pose_stamped_msg(nxt, np.array([bad, 0.0])), 'pose NaN'),
            (L, T.TOPIC_LEADER_POSE, PoseStamped, T.QOS_STATE, pose_stamped_msg(t + far, xy), 'pose +100 s'),
            (L, T.TOPIC_LEADER_PREVIEW, PathMsg, T.QOS_LATEST, fuzz.path_msg(nxt, [], np.zeros((0, 2))), 'preview empty'),
            (L, T.TOPIC_LEADER_TRUTH, Float64MultiArray, T.QOS_LOG, no_labels, 'truth without labels'),
            (O, T.TOPIC_OBSTACLES, PointCloud2, T.QOS_STATE, m_step, 'cloud point_step 48'),
            (O, T.TOPIC_OBSTACLES, PointCloud2, T.QOS_STATE, m_trunc, 'cloud truncated'),
            (O, T.TOPIC_OBSTACLES, PointCloud2, T.QOS_STATE, m_wide, 'cloud width + 1'),
            (O, T.TOPIC_OBSTACLES, PointCloud2, T.QOS_STATE, obstacles_to_cloud(t + 1, nan_obs), 'cloud NaN'),
        ]
        if t > 0:            # after the first clock: far in the past of the node's clock
            past = t - 50 * 1_000_000_000
            out += [
                (S, T.TOPIC_JOINT_STATES, JointState, T.QOS_STATE, joint_state_msg(past - 3, NAMES, th, thd),
                 'state -50 s'),
                (L, T.TOPIC_LEADER_POSE, PoseStamped, T.QOS_STATE, pose_stamped_msg(past, xy), 'pose -50 s'),
                (N, T.TOPIC_TORQUE_CMD, JointState, T.QOS_STATE, joint_state_msg(past, NAMES, effort=[1.0, 1.0]),
                 'cmd -50 s'),
            ]
        return out

    def _run(self) -> None:
        rng = np.random.default_rng(15)
        pause = 1.0 / (2 * RATE_HZ)
        try:
            while not self.stop.is_set():
                for node, topic, typ, qos, msg, label in self.cases(rng):
                    if self.stop.is_set():
                        break
                    self.pub(node, topic, typ, qos).publish(msg)
                    self.sent[('foreign' if node is self.foreign else 'impostor', label)] += 1
                    self.ex.spin_once(timeout_sec=pause)
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            self.error = exc

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=10)
        self.ex.shutdown()
        for n in [self.foreign, *self.imp.values()]:
            n.destroy_node()
        self.rclpy.shutdown(context=self.ctx)


def _window(run, t_end: float):
    """A copy of a loaded run (``evaluation.RunData``) cut to stamps <= ``t_end``."""
    import copy
    r = copy.copy(run)
    k = run.gt_t <= t_end + 1e-9
    r.gt_t, r.gt = run.gt_t[k], {a: v[k] for a, v in run.gt.items()}
    k = run.ee_t <= t_end + 1e-9
    r.ee_t, r.ee_xy = run.ee_t[k], run.ee_xy[k]
    k = run.state_t <= t_end + 1e-9
    r.state_t, r.q, r.effort = run.state_t[k], run.q[k], run.effort[k]
    r.obstacles = {}
    for oid, ser in run.obstacles.items():
        k = ser['t'] <= t_end + 1e-9
        r.obstacles[oid] = {a: v[k] for a, v in ser.items()}
    if run.step:
        k = run.step['t_s'] <= t_end + 1e-9
        r.step = {a: v[k] for a, v in run.step.items()}
    r.cmd_t = run.cmd_t[run.cmd_t <= t_end + 1e-9]
    return r


def _counters(bag: Path) -> dict[str, dict[str, int]]:
    """The last /diagnostics values of each graph node in the bag, as ints where they are."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    last: dict[str, dict[str, int]] = {}
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == T.TOPIC_DIAGNOSTICS]
        for conn, _, raw in reader.messages(connections=conns):
            for st in store.deserialize_cdr(raw, conn.msgtype).status:
                vals = {}
                for kv in st.values:
                    try:
                        vals[kv.key] = int(kv.value)
                    except ValueError:
                        pass
                last[st.name] = vals
    return last


def test_hostile_clients_on_every_subscription_do_not_change_a_lockstep_paper_run(ros_domain, tmp_path):
    from ffsm_graph import golden
    from ffsm_graph.cmd_eval import eval_kwargs_from_scenario
    from ffsm_graph.cmd_run import run_scenario
    from ffsm_eval.evaluation import analyse, load_run
    from ffsm_graph.scenario import load_scenario, resolve_scenario
    gold = golden.GOLDEN_DIR / 'paper'
    if not (gold / 'metrics.json').exists():
        pytest.skip('no golden run committed')
    scn = load_scenario(resolve_scenario('paper')).with_overrides(mode='lockstep', duration_s=DURATION_S)
    clients = Clients()
    clients.thread.start()
    try:
        res = run_scenario(scn, tmp_path / 'run', domain=ros_domain, echo=False)
    finally:
        clients.close()
    assert clients.error is None, repr(clients.error)
    sent = clients.sent
    print(f'\n[hostile] sent {sum(sent.values())} messages: foreign {sum(v for (w, _), v in sent.items() if w == "foreign")}, '
          f'impostor {sum(v for (w, _), v in sent.items() if w == "impostor")}')
    assert res['code'] == 0, f'run not completed (exit {res["code"]}); logs in {tmp_path / "run" / "logs"}'
    assert res['sim_tick'] == round(DURATION_S * 1e9 / PERIOD_NS)
    m = res['metrics']

    # the graph did not notice: the clean golden run over the same window, within its tolerances
    kw = eval_kwargs_from_scenario(scn)
    model = kw.pop('model', None)
    clean = analyse(_window(load_run(gold / 'bag', model=model), DURATION_S), **kw).metrics
    bad = golden.compare_metrics(clean, m)
    traj = golden.trajectory_from_bag(tmp_path / 'run' / 'bag', model)
    gtraj = golden.load_trajectory(gold / 'trajectory.npz')
    keep = gtraj['t'] <= DURATION_S + 1e-9
    gtraj = {k: v[keep] for k, v in gtraj.items()}
    bad += golden.compare_trajectories(gtraj, traj, golden.avoidance_intervals(json_load(gold / 'metrics.json')))
    print(f'[hostile] RMS {m["rms_error_m"]:.6f} m (clean {clean["rms_error_m"]:.6f}), min clearance '
          f'{m["min_clearance_m"]:.6f} m (clean {clean["min_clearance_m"]:.6f}), collisions {m["collisions"]}')
    assert not bad, '\n'.join(str(b) for b in bad)

    # every rejection counted by reason, on the node that received it
    c = _counters(tmp_path / 'run' / 'bag')
    ctl = c['ffsm_nmpc']
    expect = {
        'ffsm_sim': ['rejected_torque_cmd_foreign_publisher', 'rejected_leader_ground_truth_foreign_publisher',
                     'rejected_obstacles_foreign_publisher', 'rejected_start_foreign_publisher',
                     'rejected_non_finite', 'rejected_wrong_length', 'rejected_unknown_joint',
                     'rejected_future_stamp', 'rejected_stale_stamp'],
        'ffsm_nmpc': [f'rejected_{k}_foreign_publisher' for k in
                      ('joint_states', 'base_odom', 'leader_pose', 'leader_preview', 'obstacles', 'clock')]
        + ['rejected_joint_states_non_finite', 'rejected_joint_states_wrong_length',
           'rejected_joint_states_unknown_joint', 'rejected_joint_states_missing_joint',
           'rejected_joint_states_future_stamp', 'rejected_joint_states_stale_stamp',
           'rejected_base_odom_non_finite', 'rejected_base_odom_future_stamp',
           'rejected_leader_pose_non_finite', 'rejected_leader_pose_future_stamp', 'rejected_leader_pose_stale_stamp',
           'rejected_leader_preview_empty', 'rejected_obstacles_bad_size',
           'rejected_obstacles_non_finite', 'callback_exceptions'],
        'virtual_leader': ['rejected_clock_foreign_publisher', 'callback_exceptions'],
        'obstacle_node': ['rejected_clock_foreign_publisher', 'callback_exceptions'],
    }
    for node, keys in expect.items():
        counted = {k: c[node].get(k, 0) for k in keys}
        print(f'[hostile] {node}: ' + ', '.join(f'{k} {v}' for k, v in counted.items()))
        assert all(v > 0 for v in counted.values()), (node, counted)
    unknown = {n: {k: v for k, v in c[n].items() if k.endswith('unknown_publisher') and v} for n in expect}
    print(f'[hostile] refused as unknown publisher (GID not named by the graph yet): {unknown}')
    assert ctl['step_exceptions'] == 0 and ctl['torque_non_finite'] == 0, ctl
    # evaluation skipped the hostile messages, by topic and reason
    skipped = m['skipped_messages']
    print(f'[hostile] evaluation skipped {skipped}')
    for topic in (T.TOPIC_JOINT_STATES, T.TOPIC_BASE_ODOM, T.TOPIC_LEADER_TRUTH, T.TOPIC_OBSTACLES,
                  T.TOPIC_TORQUE_CMD):
        assert skipped.get(topic, {}).get('foreign_publisher', 0) > 0, (topic, skipped)
    assert skipped[T.TOPIC_OBSTACLES].get('bad_fields', 0) > 0 and skipped[T.TOPIC_OBSTACLES].get('bad_size', 0) > 0
    assert skipped[T.TOPIC_JOINT_STATES].get('non_finite', 0) > 0


def json_load(path: Path):
    import json
    return json.loads(Path(path).read_text())
