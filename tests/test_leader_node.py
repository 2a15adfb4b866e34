"""virtual_leader node: parameter mapping (pure) and a lockstep run on a real DDS domain.

The node runs as its own process; the test plays the simulator: it publishes /clock, waits for the
ground-truth row of that tick (re-sending the clock like the simulator's lockstep resend) and records
every pose and preview that arrives.
"""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from ffsm_model.errors import ConfigError
from virtual_leader.params import (LEADER_SPECS, LEGACY_KEYS, SECTION_KEYS, canonical_section, from_params,
                                   leader_config, to_params)

DT_NS = 10_000_000
WINDOW = (0.05, 0.10)            # ticks 5..9 withheld


# ------------------------------------------------------------------------------------------- pure
def test_to_params_from_params_round_trip():
    section = {'rate_hz': 50, 'preview': {'n': 12, 'dt': 0.02},
               'trajectory': {'type': 'lissajous', 'amplitude': [1, 0.5]},
               'dropouts': {'windows': [[5, 7]], 'random': {'model': 'bernoulli', 'p': 0.01}, 'seed': 4},
               'noise': {'std': 0.001, 'seed': 9}}
    p = to_params(section)
    assert set(p) == {'mode', 'rate_hz', 'preview_n', 'preview_dt', 'frame_id', 'noise_std', 'noise_seed',
                      'trajectory_yaml', 'dropouts_yaml', 'diagnostics_period_s', 'realtime_start_topic',
                      'realtime_phase_s'}
    assert all(isinstance(v, (bool, int, float, str)) for v in p.values())      # flat ROS parameter values
    back = from_params(p)
    assert back['trajectory']['omega'] == [1.0, 2.0] and back['dropouts']['windows'] == [[5.0, 7.0]]
    assert (back['preview_n'], back['preview_dt'], back['noise_std'], back['noise_seed']) == (12, 0.02, 0.001, 9)
    assert set(back) == set(SECTION_KEYS)              # the canonical section: the node's parameter names
    assert to_params(back) == p
    assert from_params(to_params(None))['trajectory']['type'] == 'circle'


def test_section_keys_are_node_parameter_names():
    names = {s.name for s in LEADER_SPECS}
    for key in SECTION_KEYS:                            # structured ones carried by <key>_yaml
        assert key in names or key + '_yaml' in names, key
    assert set(LEGACY_KEYS.values()) <= names


def test_legacy_keys_give_the_same_parameters():
    old = {'preview': {'n': 12, 'dt': 0.02}, 'noise': {'std': 0.001, 'seed': 9}, 'rate_hz': 50}
    new = {'preview_n': 12, 'preview_dt': 0.02, 'noise_std': 0.001, 'noise_seed': 9, 'rate_hz': 50}
    assert to_params(old) == to_params(new)
    assert canonical_section(old) == new
    assert canonical_section({'preview': None}) == {}


@pytest.mark.parametrize('section, name, hint', [
    ({'preview_m': 3}, 'leader.preview_m', 'preview_n'),
    ({'noise_sd': 0.1}, 'leader.noise_sd', 'noise_std'),
    ({'trajectroy': {}}, 'leader.trajectroy', 'trajectory'),
    ({'preview': {'nn': 3}}, 'leader.preview.nn', 'n'),
])
def test_unknown_key_names_it_and_suggests_the_closest(section, name, hint):
    with pytest.raises(ConfigError) as exc:
        to_params(section)
    assert exc.value.name == name
    assert f'did you mean {hint}?' in str(exc.value)


def test_legacy_and_new_key_together_is_an_error():
    with pytest.raises(ConfigError, match=r'^leader\.preview_n: given twice \(also as leader\.preview\.n\)'):
        to_params({'preview': {'n': 12}, 'preview_n': 12})


def test_csv_path_resolved_against_scenario_dir(tmp_path):
    (tmp_path / 'r.csv').write_text('0,0,0\n1,1,1\n')
    p = to_params({'trajectory': {'type': 'csv', 'file': 'r.csv'}}, base_dir=tmp_path)
    assert str(tmp_path) in p['trajectory_yaml']
    assert leader_config(p).trajectory.kind == 'csv'


@pytest.mark.parametrize('section, name', [
    ({'rate_hz': 0}, 'leader.rate_hz'),
    ({'preview': {'n': 0}}, 'leader.preview.n'),
    ({'preview': {'dt': -0.01}}, 'leader.preview.dt'),
    ({'preview': {'m': 1}}, 'leader.preview.m'),
    ({'mode': 'fast'}, 'leader.mode'),
    ({'noise': {'std': -1}}, 'leader.noise.std'),
    ({'preview_n': 0}, 'leader.preview_n'),
    ({'noise_seed': -1}, 'leader.noise_seed'),
    ({'trajectory': {'type': 'circle', 'radius': -1}}, 'leader.trajectory.radius'),
    ({'dropouts': {'windows': [[2, 1]]}}, 'leader.dropouts.windows[0]'),
    ({'colour': 'red'}, 'leader.colour'),
])
def test_section_validation_names_the_key(section, name):
    with pytest.raises(ConfigError) as exc:
        to_params(section)
    assert exc.value.name == name


def test_yaml_parameter_errors_name_the_parameter():
    p = to_params(None)
    with pytest.raises(ConfigError, match=r'^trajectory_yaml: not valid YAML'):
        leader_config(dict(p, trajectory_yaml='{type: [circle'))
    with pytest.raises(ConfigError, match=r'^dropouts_yaml\.random\.p:'):
        leader_config(dict(p, dropouts_yaml='{random: {model: bernoulli, p: 2}}'))


# ------------------------------------------------------------------------------------------- DDS
def _start(params_file, *extra) -> subprocess.Popen:
    cmd = [sys.executable, '-m', 'virtual_leader.node', '--ros-args', '--params-file', str(params_file), *extra,
           '-p', 'allow_foreign_publishers:=true']   # the test publishes /clock
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True,
                            env=dict(os.environ))


def _stop(proc: subprocess.Popen) -> tuple[int, str]:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
    out = proc.stdout.read().decode(errors='replace') if proc.stdout else ''
    return proc.returncode, out


@pytest.mark.ros
def test_bad_parameter_exits_2_without_traceback(ros_domain, tmp_path):
    f = tmp_path / 'p.yaml'
    f.write_text("virtual_leader:\n  ros__parameters:\n    trajectory_yaml: '{type: circle, radius: -2}'\n")
    proc = _start(f)
    try:
        proc.wait(timeout=30)
    finally:
        rc, out = _stop(proc)
    assert rc == 2
    assert 'trajectory_yaml.radius' in out and 'Traceback' not in out


@pytest.mark.ros
def test_lockstep_dropout_window_on_dds(ros_domain, tmp_path):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64MultiArray

    from ffsm_interfaces import topics as T
    from ffsm_interfaces.convert import labelled_row, ns_to_stamp, stamp_to_ns

    f = tmp_path / 'leader.yaml'
    f.write_text('virtual_leader:\n  ros__parameters:\n    use_sim_time: true\n    mode: lockstep\n'
                 '    preview_n: 5\n    diagnostics_period_s: 0.3\n'
                 f"    dropouts_yaml: '{{\"windows\": [[{WINDOW[0]}, {WINDOW[1]}]]}}'\n")
    proc = _start(f)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('leader_probe', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    poses, previews, truth, diags = [], [], [], []
    try:
        node.create_subscription(PoseStamped, T.TOPIC_LEADER_POSE, poses.append, T.qos(T.QOS_STATE))
        node.create_subscription(Path, T.TOPIC_LEADER_PREVIEW, previews.append, T.qos(T.QOS_STATE))
        node.create_subscription(Float64MultiArray, T.TOPIC_LEADER_TRUTH, truth.append, T.qos(T.QOS_LOG))
        node.create_subscription(DiagnosticArray, T.TOPIC_DIAGNOSTICS, diags.append, T.qos(T.QOS_STATE))
        clock = node.create_publisher(Clock, T.TOPIC_CLOCK, T.qos(T.QOS_LATEST))

        def spin_until(cond, timeout):
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                if cond():
                    return True
                assert proc.poll() is None, 'leader died: ' + _stop(proc)[1]
                ex.spin_once(timeout_sec=0.05)
            return cond()

        assert spin_until(lambda: clock.get_subscription_count() >= 1
                          and node.count_publishers(T.TOPIC_LEADER_TRUTH) >= 1
                          and node.count_publishers(T.TOPIC_LEADER_POSE) >= 1, 30.0), 'leader not discovered'
        n_ticks = 16
        for k in range(n_ticks):
            t_ns = k * DT_NS
            msg = Clock(clock=ns_to_stamp(t_ns))

            def have(t=t_ns * 1e-9):
                return any(abs(labelled_row(m)['t_s'] - t) < 1e-12 for m in truth)
            for _ in range(40):                  # lockstep resend every 0.25 s, like the simulator
                clock.publish(msg)
                if spin_until(have, 0.25):
                    break
            assert have(), f'no ground truth for tick {k}'
        spin_until(lambda: False, 0.5)           # stragglers
        # ahead of the clock: on /clock t_k the node has published tick k+1 too
        assert spin_until(lambda: any(s.name == 'virtual_leader' and dict((v.key, v.value) for v in s.values)
                                      .get('ticks') == str(n_ticks + 1) for d in diags for s in d.status), 5.0)
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        rc, out = _stop(proc)
    assert rc == 0, out

    firsts = []                                  # ticks in the order they were first published
    for m in truth:
        k = round(labelled_row(m)['t_s'] * 100)
        if k not in firsts:
            firsts.append(k)
    assert firsts == list(range(n_ticks + 1))    # in order, one tick ahead of the last clock
    rows = {}
    for m in truth:                              # repeated stamps re-publish identical rows
        r = labelled_row(m)
        assert list(r) == list(T.GROUND_TRUTH_FIELDS)
        key = round(r['t_s'] * 100)
        assert rows.setdefault(key, r) == r
    assert sorted(rows) == list(range(n_ticks + 1))  # ground truth every tick, dropouts included
    inside = {k for k in range(n_ticks) if WINDOW[0] <= k * 0.01 < WINDOW[1]}
    assert inside == {5, 6, 7, 8, 9}
    for k, r in rows.items():
        t = k * 0.01
        assert (r['link_up'], r['published']) == ((0.0, 0.0) if k in inside else (1.0, 1.0))
        np.testing.assert_allclose([r['x_m'], r['y_m'], r['vx_mps'], r['vy_mps']],
                                   [math.cos(t), math.sin(t), -math.sin(t), math.cos(t)], atol=1e-12)

    pose_ticks = sorted({stamp_to_ns(p.header.stamp) // DT_NS for p in poses})
    assert pose_ticks == sorted(set(range(n_ticks + 1)) - inside)  # first missing 5, last missing 9
    for p in poses:
        t = stamp_to_ns(p.header.stamp) * 1e-9
        assert p.header.frame_id == 'world'
        assert (p.pose.position.x, p.pose.position.y) == pytest.approx((math.cos(t), math.sin(t)), abs=1e-12)
    prev_ticks = sorted({stamp_to_ns(p.header.stamp) // DT_NS for p in previews})
    assert set(prev_ticks) <= set(pose_ticks) and not set(prev_ticks) & inside
    assert prev_ticks and prev_ticks[-1] == n_ticks                  # keep_last 1: at least the newest
    for path in previews:
        t0 = stamp_to_ns(path.header.stamp)
        assert [stamp_to_ns(q.header.stamp) - t0 for q in path.poses] == [i * DT_NS for i in range(1, 6)]
        for q in path.poses:
            t = stamp_to_ns(q.header.stamp) * 1e-9
            assert (q.pose.position.x, q.pose.position.y) == pytest.approx((math.cos(t), math.sin(t)), abs=1e-12)
    last = [dict((v.key, v.value) for v in s.values) for d in diags for s in d.status if s.name == 'virtual_leader']
    final = [c for c in last if c.get('ticks') == str(n_ticks + 1)][-1]
    assert final['published'] == str(n_ticks + 1 - 5) and final['dropped'] == '5' and final['dropped_window'] == '5'


@pytest.mark.ros
def test_realtime_random_drops_withhold_pose_and_preview(ros_domain, tmp_path):
    """Realtime (wall timer): every ground-truth row marked published has its pose, no other has one."""
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64MultiArray

    from ffsm_interfaces import topics as T
    from ffsm_interfaces.convert import labelled_row, stamp_to_ns

    f = tmp_path / 'leader.yaml'
    f.write_text('virtual_leader:\n  ros__parameters:\n    rate_hz: 50.0\n    preview_n: 3\n'
                 "    dropouts_yaml: '{random: {model: bernoulli, p: 0.5}, seed: 2}'\n")
    proc = _start(f)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('leader_probe_rt', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    poses, previews, truth = [], [], []
    try:
        node.create_subscription(PoseStamped, T.TOPIC_LEADER_POSE, poses.append, T.qos(T.QOS_STATE))
        node.create_subscription(Path, T.TOPIC_LEADER_PREVIEW, previews.append, T.qos(T.QOS_STATE))
        node.create_subscription(Float64MultiArray, T.TOPIC_LEADER_TRUTH, truth.append, T.qos(T.QOS_LOG))
        deadline = time.monotonic() + 30.0
        while len(truth) < 60 and time.monotonic() < deadline:
            assert proc.poll() is None
            ex.spin_once(timeout_sec=0.05)
        # stop the leader first, then drain what is in flight
        rc, out = _stop(proc)
        for _ in range(20):
            ex.spin_once(timeout_sec=0.02)
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        _stop(proc)
    assert rc == 0, out
    rows = [labelled_row(m) for m in truth]
    assert len(rows) >= 60
    assert all(r['link_up'] == r['published'] for r in rows)       # every timer tick is a slot
    pub = [r['published'] for r in rows]
    assert 0.2 < np.mean(pub) < 0.8                                # p = 0.5: both happen
    # t_s is float seconds (sub-microsecond resolution at epoch times): match stamps within 1 us
    pose_t = np.array(sorted(stamp_to_ns(p.header.stamp) * 1e-9 for p in poses))
    prev_t = np.array(sorted(stamp_to_ns(p.header.stamp) * 1e-9 for p in previews))

    def near(ts, t):
        return ts.size > 0 and np.abs(ts - t).min() < 1e-6
    for r in rows:
        assert near(pose_t, r['t_s']) == (r['published'] == 1.0), r
        if r['published'] == 0.0:
            assert not near(prev_t, r['t_s'])
    assert all(len(p.poses) == 3 for p in previews)
