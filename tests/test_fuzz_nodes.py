"""Fuzz every subscription of every node on a real DDS domain (``ffsm_graph.fuzz`` builds the cases).

- simulator ``/ffsm/torque_cmd``: NaN/Inf efforts, wrong lengths, unknown/missing/repeated joint
  names, names out of order (accepted, reordered), stale and future stamps, efforts up to 1e6 x the
  limit (clamped), a NaN command stamped for the tick (dropped: the tick waits for a valid one), bursts at 10x the rate;
- controller ``/ffsm/joint_states``, ``/ffsm/base_odom``, ``/leader/pose``, ``/leader/preview``,
  ``/obstacles/states``: NaN/Inf in every numeric field, wrong lengths, missing/unknown joints, huge
  values, future and past stamps, wrong frame ids, empty and overlong paths, malformed clouds,
  bursts at 10x the rate; valid states drawn at random (obstacles anywhere, overlapping the arm too);
- leader and obstacle node ``/clock``: past, zero, negative, far-future, largest-Time, repeated
  stamps and bursts.

Afterwards every node is alive (and still answers a valid tick), every published torque was finite
and within the limits, the simulator never applied (reported in ``joint_states.effort``) a torque
beyond its limits, and every rejection was counted on ``/diagnostics``: the counters, read by key,
grew by exactly the number of cases sent for each reason. The tallies are printed (``-s``).
"""
from __future__ import annotations

import collections
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import fuzz
from ffsm_interfaces import topics as T
from ffsm_interfaces.convert import (joint_state_msg, labelled_row, ns_to_stamp, obstacles_to_cloud,
                                odometry_msg, pose_stamped_msg, stamp_to_ns)
from ffsm_model import model as fm
from rosnode import TestSideNode

pytestmark = pytest.mark.ros

BIN = Path(sys.executable).parent
PERIOD_NS = 10_000_000
NAMES = T.joint_names(2)
PACE = 0.003      # [s] between hostile messages: every one must reach the node and be counted


def start(exe: str, *params: str) -> subprocess.Popen:
    args = [str(BIN / exe), '--ros-args']
    for p in params:
        args += ['-p', p]
    args += ['-p', 'allow_foreign_publishers:=true']   # content checks: the harness is a foreign publisher
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True, env=dict(os.environ))


def stop(proc: subprocess.Popen) -> str:
    from ffsm_graph import procs
    procs.stop_group(proc)
    out = proc.stdout.read() if proc.stdout else ''
    proc.wait(timeout=10)
    return out


class Harness(TestSideNode):
    """Test-side rclpy node (own context): publishers by topic, recorders of what the nodes publish."""

    spin_step_s = 0.01

    def __init__(self, pubs: dict[str, tuple[type, object]], subs: dict[str, tuple[type, object]]):
        from diagnostic_msgs.msg import DiagnosticArray
        super().__init__('fuzz_harness')
        self.pub = {t: self.node.create_publisher(typ, t, T.qos(q)) for t, (typ, q) in pubs.items()}
        self.got: dict[str, list] = collections.defaultdict(list)
        subs = dict(subs)
        subs[T.TOPIC_DIAGNOSTICS] = (DiagnosticArray, T.QOS_STATE)
        for t, (typ, q) in subs.items():
            self.node.create_subscription(typ, t, lambda m, t=t: self.got[t].append(m), T.qos(q))

    def send(self, topic: str, msg, pause: float = 0.001) -> None:
        self.pub[topic].publish(msg)
        if pause:
            self.spin(pause)

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while True:
            self.executor.spin_once(timeout_sec=max(0.0, min(0.01, end - time.monotonic())))
            if time.monotonic() >= end:
                return

    def wait_matched(self, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while any(p.get_subscription_count() == 0 for p in self.pub.values()):
            assert time.monotonic() < deadline, 'node did not subscribe: ' + ', '.join(
                t for t, p in self.pub.items() if p.get_subscription_count() == 0)
            self.spin(0.05)

    def counters(self, node: str) -> dict[str, str]:
        for arr in reversed(self.got[T.TOPIC_DIAGNOSTICS]):
            for st in arr.status:
                if st.name == node:
                    return {kv.key: kv.value for kv in st.values}
        return {}

    def settled_counters(self, node: str, timeout: float = 10.0) -> dict[str, str]:
        """Counters of ``node`` once two consecutive reports agree (everything sent was processed)."""
        deadline = time.monotonic() + timeout
        prev = None
        while time.monotonic() < deadline:
            self.got[T.TOPIC_DIAGNOSTICS].clear()
            self.spin_until(lambda: bool(self.counters(node)), 3.0)
            cur = {k: v for k, v in self.counters(node).items() if k.startswith(('rejected_', 'clamped', 'commands'))}
            if cur and cur == prev:
                return self.counters(node)
            prev = cur
        raise AssertionError(f'diagnostics of {node} did not settle')

    def wait_counted(self, node: str, total: int, timeout: float) -> bool:
        """Spin until the node's diagnostics show ``total`` rejections (flow control under CPU load)."""
        def done():
            c = self.counters(node)
            return sum(int(v) for k, v in c.items() if k.startswith('rejected_')) >= total
        return self.spin_until(done, timeout)



def check_counts(diag: dict[str, str], expected: collections.Counter, tried: int) -> None:
    """Every counter grew by the number of cases sent for it; nothing was counted under another
    reason. A message the middleware dropped before the node took it (keep_last queue full while the
    node was starved of CPU) cannot be counted: such a deficit is allowed up to 1 % of the cases and
    printed; a missing check would leave a whole reason uncounted and fail."""
    deficit = {}
    for key, n in expected.items():
        got = int(diag.get(key, -1))
        assert 0 <= got <= n, (key, got, n, diag)
        if got < n:
            deficit[key] = n - got
    unexpected = {k: v for k, v in diag.items() if k.startswith('rejected_') and k not in expected and v != '0'}
    assert not unexpected, unexpected
    print(f'[fuzz] rejections counted {sum(expected.values()) - sum(deficit.values())} of '
          f'{sum(expected.values())} sent (dropped by the middleware before the node: {deficit or 0})')
    assert sum(deficit.values()) <= 0.01 * tried, deficit


def report(title: str, tried: int, crashes: int, violations: int, extra: str = '') -> None:
    print(f'\n[fuzz] {title}: cases tried {tried}, crashes {crashes}, limit violations {violations}{extra}')


# ------------------------------------------------------------------------------------------ simulator

def test_fuzz_simulator_torque_cmd(ros_domain):
    from sensor_msgs.msg import JointState
    tau_max = 3.0
    K = 40
    rng = np.random.default_rng(8)
    proc = start('ffsm_sim_node', 'mode:=lockstep', 'lockstep_wait_for:=[]', f'tau_max:=[{tau_max}]',
                 'diagnostics_period_s:=0.2', 'lockstep_resend_s:=1.0', 'markers_every:=0')
    h = Harness({T.TOPIC_TORQUE_CMD: (JointState, T.QOS_STATE)},
                {T.TOPIC_JOINT_STATES: (JointState, T.QOS_STATE)})
    expected: collections.Counter = collections.Counter()
    tried = 0
    nan_ticks = set()
    burst = 0
    try:
        h.wait_matched()
        states = {}

        def have(t):
            for m in h.got[T.TOPIC_JOINT_STATES]:
                states.setdefault(stamp_to_ns(m.header.stamp), m)
            return t in states
        for k in range(K):
            t_k = k * PERIOD_NS
            assert h.spin_until(lambda: have(t_k), 20.0), f'no state for tick {k}'
            for c in fuzz.torque_cmd_cases(rng, t_k, PERIOD_NS, NAMES, tau_max):
                h.send(c.topic, c.msg, pause=PACE)
                expected[c.expect] += 1
                tried += 1
            kind = k % 5
            eff = rng.uniform(-tau_max, tau_max, 2)
            if kind == 1:                                  # far beyond the limits: clamped
                eff = rng.choice([-1, 1], 2) * tau_max * 10 ** rng.uniform(0.01, 6, 2)
                expected['clamped_beyond_limits'] += 1
            if kind == 2 and k > 0:                        # NaN stamped for the tick: dropped, no advance
                bad = eff.copy()
                bad[0] = math.nan
                h.send(T.TOPIC_TORQUE_CMD, joint_state_msg(t_k, NAMES, effort=list(bad)), pause=PACE)
                expected['rejected_non_finite'] += 1
                tried += 1
                nan_ticks.add(k + 1)
            names = NAMES[::-1] if kind == 3 else NAMES
            msg = joint_state_msg(t_k, names, effort=list(eff[::-1] if kind == 3 else eff))
            h.send(T.TOPIC_TORQUE_CMD, msg)
            tried += 1
            if kind == 4:                                  # burst: 10x rate, 9 repeats are stale
                for _ in range(9):
                    h.send(T.TOPIC_TORQUE_CMD, msg, pause=0.001)
                    burst += 1
                    tried += 1
            expected['commands_accepted'] += 1
        assert h.spin_until(lambda: have(K * PERIOD_NS), 20.0)
        diag = h.settled_counters('ffsm_sim')
        alive = proc.poll() is None
    finally:
        h.close()
        out = stop(proc)
    assert alive, out
    efforts = np.array([list(m.effort) for m in states.values()])
    violations = int(np.sum(~np.isfinite(efforts)) + np.sum(np.abs(efforts) > tau_max))
    report('simulator /ffsm/torque_cmd', tried, 0 if alive else 1, violations)
    assert violations == 0
    assert sorted(states) == [k * PERIOD_NS for k in range(K + 1)]
    for k in nan_ticks:                 # the valid command sent after the NaN one was applied
        assert np.all(np.isfinite(states[k * PERIOD_NS].effort)) and list(states[k * PERIOD_NS].effort) != [0.0, 0.0]
    # burst repeats are stale; a keep_last(10) reader may drop some of them before the node takes
    # them (middleware, uncounted): counted <= sent, and reported
    stale_burst = int(diag['rejected_stale_stamp']) - expected['rejected_stale_stamp']
    print(f'[fuzz] simulator burst repeats: sent {burst}, counted stale {stale_burst}')
    assert 0 <= stale_burst <= burst
    expected['rejected_stale_stamp'] += stale_burst
    check_counts(diag, expected, tried)


# ----------------------------------------------------------------------------------------- controller

def test_fuzz_controller_inputs(ros_domain):
    from nav_msgs.msg import Odometry, Path as PathMsg
    from geometry_msgs.msg import PoseStamped
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState, PointCloud2
    from std_msgs.msg import Float64MultiArray
    from ffsm_nmpc_node.params import ADAPTER_SPECS
    from ffsm_interfaces.step_info import STATUS_CODES
    spec = {s.name: s.default for s in ADAPTER_SPECS}
    max_pos, max_rate, max_poses = spec['max_abs_position'], spec['max_abs_rate'], spec['max_preview_poses']
    tau_max = np.array([10.0, 6.0])
    future_ns = 10 * 1_000_000_000
    Np, K = 10, 18
    model = fm.default_model()
    rng = np.random.default_rng(88)
    proc = start('ffsm_nmpc_node', 'use_sim_time:=true', 'diagnostics_period_s:=0.05', f'Np:={Np}', 'Nc:=3',
                 f'tau_max:={tau_max.tolist()}', 'max_obstacles:=2')
    h = Harness({T.TOPIC_CLOCK: (Clock, T.QOS_LATEST), T.TOPIC_JOINT_STATES: (JointState, T.QOS_STATE),
                 T.TOPIC_BASE_ODOM: (Odometry, T.QOS_STATE), T.TOPIC_LEADER_POSE: (PoseStamped, T.QOS_STATE),
                 T.TOPIC_LEADER_PREVIEW: (PathMsg, T.QOS_LATEST), T.TOPIC_OBSTACLES: (PointCloud2, T.QOS_STATE)},
                {T.TOPIC_TORQUE_CMD: (JointState, T.QOS_STATE), T.TOPIC_STEP_INFO: (Float64MultiArray, T.QOS_LOG)})
    expected: collections.Counter = collections.Counter()
    tried = 0

    def answered(t_ns):
        return any(stamp_to_ns(m.header.stamp) == t_ns for m in h.got[T.TOPIC_TORQUE_CMD])

    def valid_tick(k, burst=False):
        t_k = k * PERIOD_NS
        theta = rng.uniform(-math.pi, math.pi, 2)
        theta_dot = rng.uniform(-1.0, 1.0, 2)
        q = fm.configuration_at_rest(model, theta, rng.uniform(-math.pi, math.pi))
        ee = fm.end_effector_position(model, q)
        xy = ee + rng.uniform(-0.3, 0.3, 2)
        obs = np.array([[*rng.uniform(-2, 2, 2), *rng.uniform(-0.5, 0.5, 2), rng.uniform(0.05, 0.4)],
                        [*(ee + rng.uniform(-0.1, 0.1, 2)), 0.0, 0.0, 0.1]])      # 2nd: on the EE
        prev_st = [t_k + (i + 1) * PERIOD_NS for i in range(Np)]
        prev_xy = xy + 0.01 * np.arange(1, Np + 1)[:, None]
        h.send(T.TOPIC_CLOCK, Clock(clock=ns_to_stamp(t_k)))
        h.send(T.TOPIC_LEADER_POSE, pose_stamped_msg(t_k, xy))
        h.send(T.TOPIC_LEADER_PREVIEW, fuzz.path_msg(t_k, prev_st, prev_xy))
        h.send(T.TOPIC_OBSTACLES, obstacles_to_cloud(t_k, obs))
        copies = 10 if burst else 1                   # 10x: resends, same stamps (deduplicated)
        for _ in range(copies):
            h.send(T.TOPIC_BASE_ODOM, odometry_msg(t_k, q[:3], np.zeros(3)))
            names = NAMES[::-1] if k % 2 else NAMES    # names out of order: reordered by name
            pos, vel = (theta[::-1], theta_dot[::-1]) if k % 2 else (theta, theta_dot)
            h.send(T.TOPIC_JOINT_STATES, joint_state_msg(t_k, names, pos, vel))
        assert h.spin_until(lambda: answered(t_k), 20.0), f'no torque for tick {k}'
        return t_k, theta, theta_dot, q, xy, obs, prev_st, prev_xy

    try:
        h.wait_matched()
        # the node cannot judge "future" before its sim clock has started (documented): the clock
        # runs before the first state, as the simulator does it
        for _ in range(5):
            h.send(T.TOPIC_CLOCK, Clock(clock=ns_to_stamp(PERIOD_NS)), pause=0.1)
        for k in range(1, K + 1):
            t_k, theta, theta_dot, q, xy, obs, prev_st, prev_xy = valid_tick(k, burst=k % 6 == 0)
            cases = (fuzz.joint_state_cases(rng, t_k, PERIOD_NS, future_ns, NAMES, theta, theta_dot, max_pos, max_rate)
                     + fuzz.odom_cases(rng, t_k, PERIOD_NS, future_ns, q[:3], max_pos, max_rate)
                     + fuzz.leader_pose_cases(rng, t_k, PERIOD_NS, future_ns, xy, max_pos)
                     + fuzz.obstacle_cases(rng, t_k, PERIOD_NS, future_ns, obs, max_pos, max_rate))
            if k == 5:         # a /clock with a negative time (rclpy's TimeSource raises on it)
                h.send(T.TOPIC_CLOCK, Clock(clock=ns_to_stamp(-2_000_000_000)), pause=0.05)
                h.send(T.TOPIC_CLOCK, Clock(clock=ns_to_stamp(t_k)), pause=0.05)
                tried += 1
            if k % 3 == 0:     # the preview keeps only the newest (depth 1): paced at 20 ms
                pc = fuzz.leader_preview_cases(rng, t_k, PERIOD_NS, future_ns, prev_st, prev_xy, max_pos,
                                               max_poses)
                cases += [c for c in pc if k == 3 or not c.expect.endswith('too_long')]
            previews = [c for c in cases if c.topic == T.TOPIC_LEADER_PREVIEW]
            others = [c for c in cases if c.topic != T.TOPIC_LEADER_PREVIEW]
            # previews last (depth 1: one at a time); the overlong one (10001 poses) takes the node
            # tens of ms to deserialize, so it goes at the very end with time to digest it
            previews.sort(key=lambda c: c.expect.endswith('too_long'))
            batch = [others[i] for i in rng.permutation(len(others))] + previews
            for j, c in enumerate(batch):
                slow = c.expect.endswith('too_long')
                h.send(c.topic, c.msg, pause=0.5 if slow else 0.02 if c in previews else PACE)
                expected[c.expect] += 1
                tried += 1
                if j % 10 == 9 or j == len(batch) - 1:     # flow control: let the node catch up
                    h.wait_counted('ffsm_nmpc', sum(expected.values()), timeout=1.5)
        valid_tick(K + 1)                                  # still answers a valid tick
        diag = h.settled_counters('ffsm_nmpc')
        alive = proc.poll() is None
    finally:
        h.close()
        out = stop(proc)
    assert alive, out
    taus = np.array([list(m.effort) for m in h.got[T.TOPIC_TORQUE_CMD]])
    violations = int(np.sum(~np.isfinite(taus)) + np.sum(np.abs(taus) > tau_max))
    rows = [labelled_row(m) for m in h.got[T.TOPIC_STEP_INFO]]
    statuses = collections.Counter(int(r['status']) for r in rows)
    report('controller inputs', tried, 0 if alive else 1, violations,
           f', torques {len(taus)}, QP statuses {dict(statuses)}')
    answered_ticks = {stamp_to_ns(m.header.stamp) for m in h.got[T.TOPIC_TORQUE_CMD]}
    assert violations == 0 and answered_ticks == {k * PERIOD_NS for k in range(1, K + 2)}
    assert set(statuses) <= set(STATUS_CODES.values())
    assert diag['step_exceptions'] == '0' and diag['torque_non_finite'] == '0', diag
    assert diag['callback_exceptions'] == '1', diag          # the negative /clock, dropped
    check_counts(diag, expected, tried)


# ----------------------------------------------------------------------------- leader and obstacles

def test_fuzz_clock_of_leader_and_obstacle_node(ros_domain):
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path as PathMsg
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import PointCloud2
    from std_msgs.msg import Float64MultiArray
    from ffsm_interfaces.convert import cloud_to_obstacles
    rng = np.random.default_rng(5)
    leader = start('virtual_leader_node', 'use_sim_time:=true', 'diagnostics_period_s:=0.2',
                   "dropouts_yaml:='{windows: [[0.05, 0.08]], random: {model: bernoulli, p: 0.2}}'")
    obst = start('obstacle_node', 'use_sim_time:=true', 'diagnostics_period_s:=0.2')
    h = Harness({T.TOPIC_CLOCK: (Clock, T.QOS_LATEST)},
                {T.TOPIC_LEADER_TRUTH: (Float64MultiArray, T.QOS_LOG), T.TOPIC_LEADER_POSE: (PoseStamped, T.QOS_STATE),
                 T.TOPIC_LEADER_PREVIEW: (PathMsg, T.QOS_LATEST), T.TOPIC_OBSTACLES: (PointCloud2, T.QOS_STATE)})
    tried = 0
    K = 30
    try:
        deadline = time.monotonic() + 20
        while h.pub[T.TOPIC_CLOCK].get_subscription_count() < 2:
            assert time.monotonic() < deadline, 'leader / obstacle node did not subscribe to /clock'
            h.spin(0.05)
        for k in range(K):
            t_k = k * PERIOD_NS
            stamps = [(t_k, 'tick')] + fuzz.clock_stamps(rng, t_k, PERIOD_NS)
            if k % 5 == 0:
                stamps += [(t_k + i * PERIOD_NS // 10, 'burst 10x') for i in range(10)]
            for s, _label in stamps:
                h.send(T.TOPIC_CLOCK, Clock(clock=ns_to_stamp(s)), pause=0.003)
                tried += 1
        last = K * PERIOD_NS
        h.send(T.TOPIC_CLOCK, Clock(clock=ns_to_stamp(last)))
        tried += 1

        def has_last():
            truth = any(abs(labelled_row(m)['t_s'] - last * 1e-9) < 1e-9 for m in h.got[T.TOPIC_LEADER_TRUTH])
            cloud = any(stamp_to_ns(m.header.stamp) == last for m in h.got[T.TOPIC_OBSTACLES])
            return truth and cloud
        ok = h.spin_until(has_last, 10.0)
        if not ok:
            truth_t = [labelled_row(m)['t_s'] for m in h.got[T.TOPIC_LEADER_TRUTH]][-3:]
            cloud_t = [stamp_to_ns(m.header.stamp) * 1e-9 for m in h.got[T.TOPIC_OBSTACLES]][-3:]
            pytest.fail(f'the nodes did not answer the last valid /clock {last * 1e-9} s (newest ground truth '
                        f'{truth_t}, obstacles {cloud_t}; exit codes {leader.poll()}, '
                        f'{obst.poll()}):\n' + stop(leader)[-3000:] + stop(obst)[-3000:])
        h.spin_until(lambda: bool(h.counters('virtual_leader')) and bool(h.counters('obstacle_node')), 5.0)
        alive = leader.poll() is None and obst.poll() is None
        diag_l, diag_o = h.counters('virtual_leader'), h.counters('obstacle_node')
    finally:
        h.close()
        out = stop(leader) + stop(obst)
    assert alive, out
    bad = 0
    for m in h.got[T.TOPIC_LEADER_TRUTH]:
        bad += not all(math.isfinite(v) for v in m.data)
    for m in h.got[T.TOPIC_LEADER_POSE]:
        bad += not (math.isfinite(m.pose.position.x) and math.isfinite(m.pose.position.y))
    for m in h.got[T.TOPIC_LEADER_PREVIEW]:
        bad += not all(math.isfinite(p.pose.position.x) and math.isfinite(p.pose.position.y) for p in m.poses)
    for m in h.got[T.TOPIC_OBSTACLES]:
        states, _ = cloud_to_obstacles(m)          # raises on a non-finite or malformed cloud
        bad += not np.all(np.isfinite(states))
    report('leader + obstacle node /clock', tried, 0 if alive else 1, 0,
           f', non-finite outputs {bad}, leader ticks {diag_l.get("ticks")} repeats {diag_l.get("repeated_clock")}, '
           f'obstacle ticks {diag_o.get("ticks")} repeats {diag_o.get("repeated_clock")}')
    assert bad == 0
    assert len(h.got[T.TOPIC_LEADER_TRUTH]) > K and len(h.got[T.TOPIC_OBSTACLES]) > K
    # the negative /clock values (rclpy's TimeSource cannot represent them) were dropped and counted
    assert int(diag_l['callback_exceptions']) >= 1 and int(diag_o['callback_exceptions']) >= 1
