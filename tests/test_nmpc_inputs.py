"""The controller node's stamp policy (ffsm_nmpc_node.inputs), without DDS."""
from __future__ import annotations

from ffsm_nmpc_node.inputs import clock_went_back, is_due, is_future, is_stale

MS = 1_000_000


def test_future_and_stale_are_judged_against_the_node_clock_with_the_tolerance():
    now = 5_000 * MS
    assert not is_future(now + 10 * MS, now, 0.01) and is_future(now + 10 * MS + 1, now, 0.01)
    assert not is_stale(now - 10 * MS, now, 0.01) and is_stale(now - 10 * MS - 1, now, 0.01)
    assert is_future(1, 0, 0.0)              # sim time before the first /clock: nothing is ahead of 0


def test_due_only_waits_in_sim_time():
    assert is_due(10, 10, True) and not is_due(11, 10, True) and is_due(11, 10, False)


def test_clock_went_back_is_a_new_run_only_in_started_sim_time():
    last = 2_000 * MS
    assert clock_went_back(last - 11 * MS, last, 0.01, True, True)
    assert not clock_went_back(last - 10 * MS, last, 0.01, True, True)     # within the tolerance
    assert clock_went_back(0, last, 0.01, True, True)                      # a restarted simulator
    assert not clock_went_back(0, last, 0.01, True, False)                 # clock not started yet
    assert not clock_went_back(0, last, 0.01, False, True)                 # realtime
    assert not clock_went_back(0, None, 0.01, True, True)                  # nothing answered yet


# ------------------------------------------------------------------ the checks of one message
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from ffsm_nmpc_node.inputs import (joint_state_reason, leader_pose_reason, obstacles_reason,  # noqa: E402
                                   odometry_reason, preview_reason, stamp_verdict)
from ffsm_nmpc_node.params import node_config  # noqa: E402

CFG = node_config({})                     # defaults: world / base_link, tolerance 0.5 s, |x| <= 1e4
NOW = 3_000 * MS
TOL = int(CFG.future_tolerance_s * 1e9)
Z2 = np.zeros(CFG.n)
UNIT_Z = np.array([0.0, 0.0, 0.0, 1.0])


def test_stamp_verdict_future_then_stale_at_the_tolerance():
    assert stamp_verdict(NOW + TOL, NOW, CFG.future_tolerance_s) is None
    assert stamp_verdict(NOW + TOL + 1, NOW, CFG.future_tolerance_s) == 'future_stamp'
    assert stamp_verdict(NOW - TOL, NOW, CFG.future_tolerance_s) is None
    assert stamp_verdict(NOW - TOL - 1, NOW, CFG.future_tolerance_s) == 'stale_stamp'


@pytest.mark.parametrize('stamp, pos, vel, want', [
    (NOW, Z2, Z2, None),
    (NOW + TOL + 1, Z2, Z2, 'future_stamp'),
    (NOW - TOL - 1, Z2, Z2, 'stale_stamp'),
    (NOW, np.array([np.nan, 0.0]), Z2, 'non_finite'),
    (NOW + TOL + 1, np.array([np.nan, 0.0]), Z2, 'non_finite'),       # values before the stamp
    (NOW, Z2, np.array([0.0, 2e4]), 'huge_value'),
    (NOW, np.zeros(3), np.zeros(3), 'wrong_length'),
])
def test_joint_state(stamp, pos, vel, want):
    assert joint_state_reason(stamp, NOW, pos, vel, CFG) == want


@pytest.mark.parametrize('frame, child, quat, pose, want', [
    ('world', 'base_link', UNIT_Z, np.zeros(3), None),
    ('map', 'base_link', UNIT_Z, np.zeros(3), 'wrong_frame'),
    ('world', 'base', UNIT_Z, np.zeros(3), 'wrong_frame'),
    ('world', 'base_link', np.array([0.0, 0.0, 0.0, 2.0]), np.zeros(3), 'bad_quaternion'),
    ('world', 'base_link', np.array([0.6, 0.0, 0.0, 0.8]), np.zeros(3), 'bad_quaternion'),   # not about z
    ('map', 'base_link', np.array([np.nan, 0.0, 0.0, 1.0]), np.zeros(3), 'non_finite'),
    ('world', 'base_link', UNIT_Z, np.array([0.0, np.inf, 0.0]), 'non_finite'),
])
def test_odometry(frame, child, quat, pose, want):
    assert odometry_reason(NOW, NOW, frame, child, quat, pose, np.zeros(3), CFG) == want


def test_odometry_stamp_is_checked_last():
    assert odometry_reason(NOW + TOL + 1, NOW, 'world', 'base_link', UNIT_Z, np.zeros(3), np.zeros(3),
                           CFG) == 'future_stamp'
    assert odometry_reason(NOW + TOL + 1, NOW, 'map', 'base_link', UNIT_Z, np.zeros(3), np.zeros(3),
                           CFG) == 'wrong_frame'


def test_leader_pose():
    xy = np.array([1.0, 0.5])
    assert leader_pose_reason(NOW, NOW, 'world', xy, CFG) is None
    assert leader_pose_reason(NOW, NOW, 'map', xy, CFG) == 'wrong_frame'
    assert leader_pose_reason(NOW, NOW, 'map', np.array([np.nan, 0.0]), CFG) == 'non_finite'
    assert leader_pose_reason(NOW + TOL + 1, NOW, 'world', xy, CFG) == 'future_stamp'
    assert leader_pose_reason(0, NOW, 'world', xy, CFG) == 'stale_stamp'
    assert leader_pose_reason(TOL + 1, 0, 'world', xy, CFG) == 'future_stamp'   # before the first /clock


def test_preview():
    xys = np.zeros((3, 2))
    ok = {'world'}
    assert preview_reason(NOW, NOW, 'world', 3, ok, xys, CFG) is None
    assert preview_reason(NOW, NOW, 'world', 3, {''}, xys, CFG) is None             # poses may leave it empty
    assert preview_reason(NOW, NOW, 'world', 0, None, None, CFG) == 'empty'
    assert preview_reason(NOW, NOW, 'world', CFG.max_preview_poses + 1, None, None, CFG) == 'too_long'
    assert preview_reason(NOW, NOW, 'world', 3, {'world', 'map'}, xys, CFG) == 'wrong_frame'
    assert preview_reason(NOW, NOW, 'map', 3, ok, xys, CFG) == 'wrong_frame'
    assert preview_reason(NOW, NOW, 'map', 3, ok, xys + np.nan, CFG) == 'non_finite'
    assert preview_reason(NOW + TOL + 1, NOW, 'world', 3, ok, xys, CFG) == 'future_stamp'


def test_obstacles():
    row = np.array([[1.0, 0.0, 0.1, 0.0, 0.2]])
    assert obstacles_reason(NOW, NOW, 'world', row, CFG) is None
    assert obstacles_reason(NOW, NOW, 'map', row, CFG) == 'wrong_frame'
    assert obstacles_reason(NOW, NOW, 'world', row * [1, 1, 1, 1, 1e5], CFG) == 'huge_value'        # radius
    assert obstacles_reason(NOW, NOW, 'world', row * [1, 1, np.nan, 1, 1], CFG) == 'non_finite'    # velocity
    assert obstacles_reason(NOW - TOL - 1, NOW, 'world', row, CFG) == 'stale_stamp'
    assert obstacles_reason(NOW, NOW, 'world', np.zeros((0, 5)), CFG) is None                     # none in view


def test_checked_command_zeroes_non_finite_and_clamps():
    from ffsm_nmpc_node.inputs import checked_command
    lim = np.array([10.0, 5.0])
    tau, note = checked_command(np.array([3.0, -4.0]), lim)
    assert note is None and tau.tolist() == [3.0, -4.0]
    tau, note = checked_command(np.array([30.0, -6.0]), lim)
    assert note == 'torque_clamped_node' and tau.tolist() == [10.0, -5.0]
    for bad in (np.array([np.nan, 0.0]), np.array([1.0, 2.0, 3.0]), np.array([np.inf, 1e9])):
        tau, note = checked_command(bad, lim)
        assert note == 'torque_non_finite' and tau.tolist() == [0.0, 0.0]
