"""Evaluation on synthetic bags whose true metrics are known by construction.

The bag is written directly (rosbags writer, messages serialized with rclpy's serializer; no DDS)
on the real topic names with the real types and the contract's encodings (labelled
Float64MultiArray rows, PointCloud2 obstacles with FLOAT64 fields).

Construction (dt = 0.01 s, t in [0, 14] s, arm at rest: base at the origin, theta = 0, so the
joints sit at x = 0.5, 1.5 and the tip at 2.5 on the x axis):
- reference r(t) = (cos t, sin t); the recorded EE is r(t) + (0.01, 0), except on the CF window
  [3, 4) s where it is r(t) + (0.05, 0): e(t) = 0.01 m, and 0.05 m in the CF window.
- obstacle 7 at (2.0, 0.5 + 0.05 (t - 6)^2), r = 0.2: nearest to link 2 at t = 6 s, clearance 0.3 m.
- obstacle 9 fixed at (-1.5, 0), r = 0.3: nearest to the base square (half side 0.5): 0.7 m.
- obstacle 11, present for t in [8, 10.5] only, at (1.0, 2 (t - 9.25)), r = 0.1, crosses link 1:
  clearance |y| - 0.1, minimum -0.1 at t = 9.25 s, one contact.
- applied torque (0.5, 0.5), except every 10th state (2.0, 0.5): saturation 10 % at tau_max = 2.
- torque commands answer every state but three; step_info: lambda_cf = 1 on [3.02, 4.0),
  active_dampers > 0 on [5, 7], 5 fallback steps, solve_ms = 1 + (k mod 100) / 100.
- every 50th tick is published twice (a lockstep resend): it must be counted once.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from ffsm_interfaces import topics as T
from ffsm_eval.evaluation import METRIC_KEYS, analyse, evaluate, labelled_rows, load_run

DT = 0.01
N = 1401            # t = 0 .. 14 s
CF = (3.0, 4.0)
STEP_LABELS = ('t_s,solve_ms,step_ms,iterations,osqp_status,status,fallback,lambda_cf,predictor,cond_number,'
               'active_dampers,min_pred_clearance_m,clamped,tau_1,tau_2,u_1,u_2').split(',')


def _obstacles(t: float) -> list[tuple[float, ...]]:
    """(x, y, z, vx, vy, vz, radius, id) rows at time t."""
    rows = [(2.0, 0.5 + 0.05 * (t - 6.0) ** 2, 0.0, 0.0, 0.1 * (t - 6.0), 0.0, 0.2, 7.0),
            (-1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.3, 9.0)]
    if 8.0 - 1e-9 <= t <= 10.5 + 1e-9:
        rows.append((1.0, 2.0 * (t - 9.25), 0.0, 0.0, 2.0, 0.0, 0.1, 11.0))
    return rows


def write_synthetic_bag(path: Path, *, with_ee_pose: bool = True, missing_cmd=(100, 200, 300)) -> None:
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    from sensor_msgs.msg import JointState, PointCloud2, PointField
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension
    store = get_typestore(Stores.ROS2_JAZZY)
    w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    w.open()
    types = {T.TOPIC_LEADER_TRUTH: 'std_msgs/msg/Float64MultiArray', T.TOPIC_EE_POSE: 'geometry_msgs/msg/PoseStamped',
             T.TOPIC_JOINT_STATES: 'sensor_msgs/msg/JointState', T.TOPIC_BASE_ODOM: 'nav_msgs/msg/Odometry',
             T.TOPIC_OBSTACLES: 'sensor_msgs/msg/PointCloud2', T.TOPIC_STEP_INFO: 'std_msgs/msg/Float64MultiArray',
             T.TOPIC_TORQUE_CMD: 'sensor_msgs/msg/JointState'}
    if not with_ee_pose:
        del types[T.TOPIC_EE_POSE]
    conns = {t: w.add_connection(t, ty, typestore=store) for t, ty in types.items()}
    log_ns = 1_700_000_000 * 10**9

    def put(topic, msg):
        nonlocal log_ns
        if topic in conns:
            log_ns += 1000
            w.write(conns[topic], log_ns, serialize_message(msg))

    for k in range(N):
        t = round(k * DT, 10)
        sec, nsec = divmod(k * 10_000_000, 10**9)
        for _ in range(2 if k % 50 == 0 else 1):
            link_up = 0.0 if CF[0] - 1e-9 <= t < CF[1] - 1e-9 else 1.0
            gt = Float64MultiArray()
            gt.layout.dim = [MultiArrayDimension(label=','.join(T.GROUND_TRUTH_FIELDS), size=7, stride=7)]
            gt.data = [t, math.cos(t), math.sin(t), -math.sin(t), math.cos(t), link_up, link_up]
            put(T.TOPIC_LEADER_TRUTH, gt)

            pc = PointCloud2()
            pc.header.stamp.sec, pc.header.stamp.nanosec = sec, nsec
            pc.header.frame_id = T.WORLD_FRAME
            pc.fields = [PointField(name=nm, offset=8 * i, datatype=PointField.FLOAT64, count=1)
                         for i, nm in enumerate(T.OBSTACLE_FIELDS)]
            rows = _obstacles(t)
            pc.height, pc.width, pc.point_step, pc.row_step = 1, len(rows), 64, 64 * len(rows)
            pc.is_dense = True
            pc.data = np.array(rows, dtype='<f8').tobytes()
            put(T.TOPIC_OBSTACLES, pc)

            js = JointState()
            js.header.stamp.sec, js.header.stamp.nanosec = sec, nsec
            js.name = ['joint2', 'joint1']           # out of order on purpose: looked up by name
            js.position = [0.0, 0.0]
            js.velocity = [0.0, 0.0]
            js.effort = [0.5, 2.0 if k % 10 == 0 else 0.5]
            put(T.TOPIC_JOINT_STATES, js)
            od = Odometry()
            od.header.stamp = js.header.stamp
            od.header.frame_id, od.child_frame_id = T.WORLD_FRAME, T.BASE_FRAME
            od.pose.pose.orientation.w = 1.0
            put(T.TOPIC_BASE_ODOM, od)
            ee = PoseStamped()
            ee.header.stamp = js.header.stamp
            off = 0.05 if CF[0] - 1e-9 <= t < CF[1] - 1e-9 else 0.01
            ee.pose.position.x, ee.pose.position.y = math.cos(t) + off, math.sin(t)
            put(T.TOPIC_EE_POSE, ee)

            if k not in missing_cmd:
                cmd = JointState()
                cmd.header.stamp = js.header.stamp
                cmd.name = ['joint1', 'joint2']
                cmd.effort = [0.5, 0.5]
                put(T.TOPIC_TORQUE_CMD, cmd)
                row = dict.fromkeys(STEP_LABELS, 0.0)
                row.update(t_s=t, solve_ms=1.0 + (k % 100) / 100.0, step_ms=2.0,
                           lambda_cf=1.0 if 3.02 - 1e-9 <= t < 4.0 - 1e-9 else 0.0,
                           predictor=2.0 if 3.02 - 1e-9 <= t < 4.0 - 1e-9 else 0.0,
                           cond_number=10.0 + t, active_dampers=1.0 if 5.0 - 1e-9 <= t <= 7.0 + 1e-9 else 0.0,
                           fallback=1.0 if k in (10, 20, 30, 40, 50) else 0.0)
                si = Float64MultiArray()
                si.layout.dim = [MultiArrayDimension(label=','.join(STEP_LABELS), size=len(STEP_LABELS),
                                                     stride=len(STEP_LABELS))]
                si.data = [row[lab] for lab in STEP_LABELS]
                put(T.TOPIC_STEP_INFO, si)
    w.close()


@pytest.fixture(scope='module')
def bag(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp('eval') / 'bag'
    write_synthetic_bag(p)
    return p


def test_known_metrics(bag):
    m = evaluate(bag, settle_s=5.0, period_s=2 * math.pi, tau_max=2.0, d_uf=0.05, d_if=0.3)
    assert set(METRIC_KEYS) <= set(m)
    t = np.arange(N) * DT
    in_cf = (t >= CF[0] - 1e-9) & (t < CF[1] - 1e-9)
    e = np.where(in_cf, 0.05, 0.01)
    assert m['samples'] == N                      # resends counted once
    assert m['rms_error_m'] == pytest.approx(math.sqrt(np.mean(e ** 2)), rel=1e-9)
    assert m['max_error_m'] == pytest.approx(0.05, rel=1e-9)
    assert m['settled_rms_error_m'] == pytest.approx(0.01, rel=1e-9)
    assert m['second_lap_rms_error_m'] == pytest.approx(0.01, rel=1e-9)

    assert len(m['cf_events']) == 1
    ev = m['cf_events'][0]
    assert ev['start_s'] == pytest.approx(3.0) and ev['end_s'] == pytest.approx(4.0)
    assert ev['duration_s'] == pytest.approx(1.0)
    assert ev['max_error_m'] == pytest.approx(0.05, rel=1e-9)
    assert ev['detection_delay_s'] == pytest.approx(0.02, abs=1e-9)

    obs = {o['id']: o for o in m['obstacles']}
    assert obs[7]['min_clearance_m'] == pytest.approx(0.3, abs=1e-9)
    assert obs[7]['time_s'] == pytest.approx(6.0) and obs[7]['body'] == 'link2'
    assert obs[9]['min_clearance_m'] == pytest.approx(0.7, abs=1e-9) and obs[9]['body'] == 'base'
    assert obs[11]['min_clearance_m'] == pytest.approx(-0.1, abs=1e-9)
    assert obs[11]['time_s'] == pytest.approx(9.25) and obs[11]['body'] == 'link1'
    assert m['min_clearance_m'] == pytest.approx(-0.1, abs=1e-9)
    assert m['min_clearance_time_s'] == pytest.approx(9.25)
    assert m['collisions'] == 1
    # clearance of obstacle 11 < d_uf = 0.05 while |y| < 0.15, i.e. |t - 9.25| < 0.075 -> 15 samples
    assert m['clearance_below_d_uf'] == 15

    assert len(m['avoidance_events']) == 1
    av = m['avoidance_events'][0]
    assert av['time_s'] == pytest.approx(6.0) and av['obstacle_id'] == 7
    assert av['start_s'] == pytest.approx(5.0) and av['end_s'] == pytest.approx(7.0)

    assert m['torque_saturation_fraction'] == pytest.approx(len(range(0, N, 10)) / N)
    solve = 1.0 + (np.array([k for k in range(N) if k not in (100, 200, 300)]) % 100) / 100.0
    assert m['solve_ms']['median'] == pytest.approx(np.median(solve))
    assert m['solve_ms']['max'] == pytest.approx(1.99)
    assert m['solve_ms']['p99'] == pytest.approx(np.percentile(solve, 99))
    assert m['missed_periods'] == 3
    assert m['control_steps'] == N - 3
    assert m['fallbacks'] == 5
    assert sum(m['fallback_codes'].values()) == 5
    assert m['predictor']['steps'] == 98         # t = 3.02 .. 3.99
    assert m['predictor']['cond_number_max'] == pytest.approx(13.99)
    json.dumps(m)                                 # JSON-ready (no numpy types, no NaN)


def test_ee_from_the_model_when_no_ee_topic(tmp_path):
    p = tmp_path / 'noee'
    write_synthetic_bag(p, with_ee_pose=False)
    run = load_run(p)
    assert run.ee_source.startswith('model')
    np.testing.assert_allclose(run.ee_xy, np.tile([2.5, 0.0], (N, 1)), atol=1e-12)   # tip of the straight arm
    m = analyse(run).metrics
    t = np.arange(N) * DT
    e = np.hypot(np.cos(t) - 2.5, np.sin(t))
    assert m['max_error_m'] == pytest.approx(e.max(), rel=1e-9)


def test_missing_topics_give_none(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    p = tmp_path / 'empty'
    w = Writer(p, version=9, storage_plugin=StoragePlugin.MCAP)
    w.open()
    w.close()
    m = evaluate(p)
    assert set(METRIC_KEYS) <= set(m)
    assert m['rms_error_m'] is None and m['min_clearance_m'] is None and m['solve_ms'] is None
    assert m['cf_events'] == []


def test_labelled_rows_by_label_not_position():
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label='y_m, t_s ,x_m', size=3, stride=3)]
    msg.data = [2.0, 0.5, 1.0, 3.0, 0.6, 1.5]
    labels, rows = labelled_rows(msg)
    assert labels == ['y_m', 't_s', 'x_m']
    assert rows[:, labels.index('t_s')].tolist() == [0.5, 0.6]
    msg.data = [1.0, 2.0]                           # not a multiple of the label count
    assert labelled_rows(msg) is None


def test_cli_outputs(bag, tmp_path):
    from ffsm_graph.cli import main
    out = tmp_path / 'out'
    code = main(['eval', str(bag), '--json', str(out / 'm.json'), '--plots', str(out / 'plots'),
                 '--tau-max', '2', '--d-uf', '0.05', '--d-if', '0.3', '--settle', '5'])
    assert code == 0
    m = json.loads((out / 'm.json').read_text())
    for key in ('rms_error_m', 'max_error_m', 'settled_rms_error_m', 'second_lap_rms_error_m', 'cf_events',
                'min_clearance_m', 'collisions', 'torque_saturation_fraction', 'solve_ms', 'missed_periods',
                'fallbacks'):
        assert key in m
    assert set(m['solve_ms']) >= {'median', 'p99', 'max'}
    assert set(m['cf_events'][0]) >= {'start_s', 'end_s', 'duration_s', 'max_error_m'}
    pngs = {p.name for p in (out / 'plots').glob('*.png')}
    assert pngs == {'fig4_x.png', 'fig5_y.png', 'fig6_error.png', 'fig7_xy.png', 'torques.png', 'clearance.png',
                    'solve_time.png'}
    report = (out / 'plots' / 'report.md').read_text()
    for png in pngs:
        assert f']({png})' in report
    assert 'RMS error (Eq. 26)' in report


def test_eval_does_not_import_rclpy():
    import subprocess
    import sys
    code = ('import sys, ffsm_eval.evaluation, ffsm_eval.plots, ffsm_eval.report, ffsm_graph.cmd_eval, '
            'ffsm_recorder.bagtools; sys.exit(1 if "rclpy" in sys.modules else 0)')
    assert subprocess.run([sys.executable, '-c', code], timeout=60).returncode == 0


def _cf_run(link_up: np.ndarray, lam: np.ndarray | None, err: np.ndarray):
    """A RunData on t = 0, 0.01, ..: reference (t, 0), EE (t, err), the given link / lambda rows."""
    from ffsm_eval.evaluation import RunData
    from ffsm_model.model import default_model
    t = 0.01 * np.arange(link_up.size)
    run = RunData(model=default_model())
    run.gt_t = t
    run.gt = {'t_s': t, 'x_m': t, 'y_m': np.zeros_like(t), 'link_up': link_up.astype(float)}
    run.ee_t = t
    run.ee_xy = np.column_stack([t, err])
    if lam is not None:
        run.step = {'t_s': t, 'lambda_cf': lam.astype(float)}
    return run


def test_cf_events_are_detected_outages_dropped_messages_counted_apart():
    """Single lost messages (under cf_timeout) are dropped messages, not CF events; an outage the
    controller detected is one event with start, end, max error and the recovery time."""
    n = 1000
    up = np.ones(n, bool)
    up[[100, 205, 310, 311]] = False                   # isolated losses: no CF
    up[400:600] = False                                # a 2 s outage, t = 4.00 .. 5.99
    lam = np.zeros(n, bool)
    lam[406:603] = True                                # detected at 4.06 s, cleared 3 messages later
    err = np.full(n, 0.001)
    err[400:600] = np.linspace(0.001, 0.04, 200)       # drifts to 40 mm during the outage
    err[600:650] = 0.02                                # back under 10 mm at 6.50 s
    err[700] = 0.012                                   # ... and once more over it at 7.00 s
    m = analyse(_cf_run(up, lam, err)).metrics
    assert len(m['cf_events']) == 1
    ev = m['cf_events'][0]
    assert ev['start_s'] == pytest.approx(4.0) and ev['end_s'] == pytest.approx(6.0)
    assert ev['detected_s'] == pytest.approx(4.06) and ev['detection_delay_s'] == pytest.approx(0.06)
    assert ev['max_error_m'] == pytest.approx(0.04)
    assert ev['recovery_s'] == pytest.approx(1.01) and ev['recovered']    # under 10 mm from 7.01 s
    assert ev['max_error_after_m'] == pytest.approx(0.02)
    d = m['dropped_messages']
    assert d['count'] == 204 and d['gaps'] == 4
    assert d['longest_gap_s'] == pytest.approx(2.01)                      # 3.99 -> 6.00
    assert d['fraction'] == pytest.approx(0.204)
    # never recovered: recovery None
    err[900:] = 0.05
    ev = analyse(_cf_run(up, lam, err)).metrics['cf_events'][0]
    assert ev['recovery_s'] is None and not ev['recovered']
    # no controller records: outages longer than cf_timeout
    evs = analyse(_cf_run(up, None, err), cf_timeout=0.05).metrics['cf_events']
    assert [(e['start_s'], e['end_s']) for e in evs] == [(pytest.approx(4.0), pytest.approx(6.0))]
    assert evs[0]['detected_s'] is None
