"""Issue 16 (pure parts): the realtime start gate's plan, the CPU budget reader, SCHED_FIFO/affinity
reporting, and the simulator's and obstacle node's marker builders (frame_locked, DELETE/DELETEALL).
No timed assertions: CPU time is compared with itself, the start plan with given clock values."""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from ffsm_interfaces import startgate
from ffsm_graph.cpu_budget import CpuBudget, proc_cpu_s
from ffsm_graph import rt_sched


# ------------------------------------------------------------------------------------ start gate
def test_start_instant_is_ahead_by_the_margin_on_a_whole_millisecond():
    now = 1_797_000_000_123_456_789
    s = startgate.start_instant_ns(now, 0.5)
    assert s % 1_000_000 == 0
    assert now + 500_000_000 <= s < now + 501_000_000
    assert startgate.start_instant_ns(now, 0.0) >= now
    with pytest.raises(ValueError):
        startgate.start_instant_ns(now, -1.0)
    with pytest.raises(ValueError):
        startgate.start_instant_ns(now, float('nan'))


def test_wait_plan_waits_starts_late_or_refuses():
    s = 2_000_000_000_000_000_000
    assert startgate.wait_plan(s, s - 300_000_000) == ('wait', pytest.approx(0.3))
    plan, late = startgate.wait_plan(s, s + 20_000_000)
    assert plan == 'late' and late == pytest.approx(0.02)
    assert startgate.wait_plan(s, s)[0] == 'late'
    assert startgate.wait_plan(s, s - int((startgate.MAX_WAIT_S + 1) * 1e9))[0] == 'refuse'
    assert startgate.wait_plan(0, s)[0] == 'refuse'
    assert startgate.wait_plan(-5, s)[0] == 'refuse'


def test_sleep_until_returns_at_or_after_the_instant():
    clock = iter(range(0, 10**9, 400_000))       # a fake clock: 0.4 ms per reading, no real waiting

    def now():
        return next(clock)
    t = startgate.sleep_until_ns(1_000_000, now)
    assert t >= 1_000_000


# ------------------------------------------------------------------------------------ CPU budget
def _burn(seconds_cpu: float) -> None:
    t0 = proc_cpu_s(os.getpid())
    x = 0.0
    while proc_cpu_s(os.getpid()) - t0 < seconds_cpu:
        for i in range(20000):
            x += i * 1e-9


def test_proc_cpu_counts_this_process_and_none_for_a_gone_one():
    a = proc_cpu_s(os.getpid())
    assert a is not None and a >= 0.0
    _burn(0.1)
    assert proc_cpu_s(os.getpid()) - a >= 0.1
    p = subprocess.Popen([sys.executable, '-c', 'pass'])
    p.wait()
    assert proc_cpu_s(p.pid) is None
    assert proc_cpu_s(None) is None


def test_cpu_budget_per_tick():
    b = CpuBudget({'me': os.getpid(), 'nobody': None})
    _burn(0.1)
    b.stop()
    per = b.per_tick_ms(10)
    assert set(per) == {'me', 'total'}
    assert per['me'] >= 10.0 - 1e-9 and per['total'] == per['me']       # >= 100 ms CPU over 10 ticks
    assert b.per_tick_ms(0) == {}


# ------------------------------------------------------------------------------------ --rt
def test_rt_apply_reports_fifo_or_refusal_and_does_what_it_says():
    p = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(30)'])
    try:
        ok, lines = rt_sched.apply({'child': p.pid, 'gone': None}, priority=1)
        assert not ok                                   # 'gone' is not running
        child = [ln for ln in lines if ln.startswith('child')][0]
        assert any(ln.startswith('gone: not running') for ln in lines)
        if 'SCHED_FIFO priority 1' in child:
            assert all(rt_sched.policy_of(t) == 'fifo' for t in rt_sched.threads_of(p.pid))
        else:
            assert 'SCHED_FIFO NOT permitted' in child
            assert all(rt_sched.policy_of(t) == 'other' for t in rt_sched.threads_of(p.pid))
        if 'pinned to CPU' in child:
            want = rt_sched.default_cpu_plan(2)[0]              # child is the first of two processes
            assert f'pinned to CPU {sorted(want)}' in child
            assert all(os.sched_getaffinity(t) == want for t in rt_sched.threads_of(p.pid))
    finally:
        p.kill()
        p.wait()
    with pytest.raises(ValueError):
        rt_sched.apply({}, priority=0)


def test_default_cpu_plan_gives_each_process_its_own_cpu_when_there_are_enough():
    usable = sorted(os.sched_getaffinity(0))
    plan = rt_sched.default_cpu_plan(2)
    assert len(plan) == 2 and all(len(c) == 1 and c <= set(usable) for c in plan)
    if len(usable) >= 2:
        assert plan[0] != plan[1] and plan[1] == {usable[-1]}
    else:
        assert plan == [{usable[0]}, {usable[0]}]
    assert rt_sched.default_cpu_plan(len(usable) + 1) == [{usable[-1]}] * (len(usable) + 1)


# ------------------------------------------------------------------------------------ markers
def test_sim_markers_are_world_fixed_and_deleted_when_not_drawable():
    from visualization_msgs.msg import Marker

    from ffsm_model import model as fm
    from ffsm_sim.markers import MARKER_IDS, MARKER_NS, markers_delete_all, markers_msg
    model = fm.default_model()
    q = np.concatenate([[0.1, -0.2, 0.3], np.full(model.n, 0.4)])
    arr = markers_msg(model, q, 1_500_000_000)
    assert [m.id for m in arr.markers] == list(MARKER_IDS)
    assert all(m.action == Marker.ADD and m.ns == MARKER_NS and m.frame_locked is False
               and m.header.frame_id == 'world' for m in arr.markers)
    assert arr.markers[0].header.stamp.sec == 1 and arr.markers[0].header.stamp.nanosec == 500_000_000
    ee = fm.end_effector_position(model, q)
    assert arr.markers[3].pose.position.x == pytest.approx(ee[0])
    bad = markers_msg(model, np.where(np.arange(q.size) == 4, np.nan, q), 2)
    assert [(m.action, m.ns) for m in bad.markers] == [(Marker.DELETEALL, MARKER_NS)]
    assert [(m.action, m.ns) for m in markers_delete_all(3).markers] == [(Marker.DELETEALL, MARKER_NS)]


def test_obstacle_markers_delete_the_obstacles_that_vanished():
    from visualization_msgs.msg import Marker

    from obstacle_node.markers import ObstacleMarkers, markers
    states = np.array([[0.5, 0.0, 0.1, 0.0, 0.1], [1.0, 1.0, 0.0, 0.0, 0.2]])
    arr = markers(10, 'world', states, [3, 7], gone={1, 5})
    acts = [(m.action, m.id) for m in arr.markers]
    assert acts == [(Marker.DELETE, 1), (Marker.DELETE, 5), (Marker.ADD, 3), (Marker.ADD, 7)]
    assert all(m.frame_locked is False and m.ns == 'obstacles' for m in arr.markers)
    assert arr.markers[3].scale.x == pytest.approx(0.4)
    assert [m.action for m in markers(10, 'world', states[:0], [], gone=()).markers] == []
    seq = ObstacleMarkers()                      # successive arrays: the vanished ones are deleted once
    assert [(m.action, m.id) for m in seq.update(1, 'world', states, [3, 7]).markers] == [
        (Marker.ADD, 3), (Marker.ADD, 7)]
    assert [(m.action, m.id) for m in seq.update(2, 'world', states[1:], [7]).markers] == [
        (Marker.DELETE, 3), (Marker.ADD, 7)]
    assert [(m.action, m.id) for m in seq.update(3, 'world', states[1:], [7]).markers] == [(Marker.ADD, 7)]


def test_pose_stamped_reader_matches_rclpy_serialization():
    from rclpy.serialization import serialize_message

    from ffsm_interfaces.cdr import pose_stamped_cdr, pose_stamped_xy
    from ffsm_interfaces.convert import pose_stamped_msg
    for frame in ('world', '', 'a_much_longer_frame_name'):
        raw = serialize_message(pose_stamped_msg(1_234_567_891, [0.125, -3.5], frame_id=frame))
        assert pose_stamped_xy(raw) == (1_234_567_891, 0.125, -3.5)
    assert pose_stamped_xy(pose_stamped_cdr(5, 'world', 1.0, 2.0)) == (5, 1.0, 2.0)
    import struct
    with pytest.raises((ValueError, struct.error)):
        pose_stamped_xy(b'\x00\x01\x00\x00' + b'\x00' * 8)
    with pytest.raises(ValueError):
        pose_stamped_xy(b'\x00\x01\x00\x00' + b'\x00' * 8 + b'\x06\x00\x00\x00world\x00')


def test_timing_window_keeps_the_newest_samples_and_reports_percentiles():
    from ffsm_sim.stats import Window
    w = Window(100)
    assert w.values('cmd_latency') == {'cmd_latency_n': '0', 'cmd_latency_p50_ms': '',
                                       'cmd_latency_p99_ms': '', 'cmd_latency_max_ms': ''}
    for x in range(1, 201):              # 1..200 ms: only 101..200 are kept
        w.add(x)
    v = w.values('tick')
    assert len(w) == 100 and v['tick_n'] == '100'
    assert v['tick_max_ms'] == '200.000' and v['tick_p50_ms'] == '150.500'
    assert float(v['tick_p99_ms']) == pytest.approx(199.01)
