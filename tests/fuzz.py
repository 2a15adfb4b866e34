"""Hostile-message generator for the graph's subscriptions (fuzz tests, fault injection).

Each generator returns a list of :class:`Case`: a message for one topic and the diagnostics counter
the receiving node must increase by exactly one (``expect``), or ``None`` when the message is valid
or is not a rejection (a burst, reordered joint names). The cases follow the checks documented by
the nodes: ``ffsm_sim.params.REJECT_REASONS`` (torque commands) and
``ffsm_nmpc_node.params.REJECT_REASONS`` (controller inputs, counters ``rejected_<topic>_<reason>``).

Every case is built so that it is rejected for exactly one reason whatever the node's state, given
the stamps passed in: ``stamp_ns`` = the current tick (already answered), ``period_ns`` = control
period; "past" stamps are ``stamp_ns - period_ns`` (older than the newest accepted message),
"future" stamps are ``stamp_ns + future_ns`` (beyond the node's tolerance), content-invalid
messages carry ``stamp_ns + 1`` (neither a resend of the tick nor judged by its stamp).

Message classes are imported when a generator is called (ROS side only).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from ffsm_interfaces import topics as T
from ffsm_interfaces.convert import (joint_state_msg, ns_to_stamp, obstacles_to_cloud, odometry_msg,
                                pose_stamped_msg)

__all__ = ['Case', 'HOSTILE_FLOATS', 'torque_cmd_cases', 'joint_state_cases', 'odom_cases',
           'leader_pose_cases', 'leader_preview_cases', 'obstacle_cases', 'clock_stamps', 'path_msg']

HOSTILE_FLOATS = (math.nan, math.inf, -math.inf)


@dataclass
class Case:
    topic: str
    msg: Any
    expect: str | None     # counter that must grow by one (None: not a rejection)
    label: str


def _pick(rng: np.random.Generator, seq):
    return seq[int(rng.integers(len(seq)))]


# ------------------------------------------------------------------------------- simulator input

def torque_cmd_cases(rng: np.random.Generator, stamp_ns: int, period_ns: int, names: Sequence[str],
                     tau_max: float) -> list[Case]:
    """Hostile ``/ffsm/torque_cmd`` for a simulator in lockstep waiting at tick ``stamp_ns``.

    Content-invalid commands carry the previous tick's stamp, so none of them answers the tick
    (they would otherwise advance it with the documented zero-torque fail-safe). Counter names are
    the simulator's (``rejected_<reason>``).
    """
    n = len(names)
    names = list(names)
    past = stamp_ns - period_ns
    good = rng.uniform(-tau_max, tau_max, n)
    bad_val = _pick(rng, HOSTILE_FLOATS)
    i = int(rng.integers(n))
    nan_eff = good.copy()
    nan_eff[i] = bad_val
    cases = [
        Case(T.TOPIC_TORQUE_CMD, joint_state_msg(past, names, effort=nan_eff), 'rejected_non_finite', f'effort[{i}]={bad_val}'),
        Case(T.TOPIC_TORQUE_CMD, joint_state_msg(past, [], effort=nan_eff), 'rejected_non_finite', 'unnamed non-finite'),
        Case(T.TOPIC_TORQUE_CMD, joint_state_msg(past, names, effort=good[:-1]), 'rejected_wrong_length', 'short effort'),
        Case(T.TOPIC_TORQUE_CMD, joint_state_msg(past, [], effort=list(good) + [0.0]), 'rejected_wrong_length', 'long unnamed'),
        Case(T.TOPIC_TORQUE_CMD, joint_state_msg(past, names, effort=[]), 'rejected_wrong_length', 'empty effort'),
        Case(T.TOPIC_TORQUE_CMD, joint_state_msg(past, names[:-1] + ['elbow'], effort=good), 'rejected_unknown_joint', 'unknown name'),
        Case(T.TOPIC_TORQUE_CMD, joint_state_msg(past, names[:-1] + [names[0]], effort=good), 'rejected_missing_joint', 'repeated name'),
        Case(T.TOPIC_TORQUE_CMD, joint_state_msg(past, names[:-1], effort=good[:-1]), 'rejected_missing_joint', 'missing joint'),
        Case(T.TOPIC_TORQUE_CMD, joint_state_msg(past, names, effort=good), 'rejected_stale_stamp', 'past stamp'),
        Case(T.TOPIC_TORQUE_CMD, joint_state_msg(stamp_ns + period_ns * int(rng.integers(1, 10 ** 6)), names,
                                                 effort=good), 'rejected_future_stamp', 'future stamp'),
    ]
    return cases


# ------------------------------------------------------------------------------ controller inputs

def joint_state_cases(rng: np.random.Generator, stamp_ns: int, period_ns: int, future_ns: int,
                      names: Sequence[str], pos: np.ndarray, vel: np.ndarray,
                      max_abs_position: float, max_abs_rate: float) -> list[Case]:
    """Hostile ``/ffsm/joint_states`` (counters ``rejected_joint_states_<reason>``)."""
    names = list(names)
    n = len(names)
    s = stamp_ns + 1
    key = 'rejected_joint_states_'
    i = int(rng.integers(n))
    v = _pick(rng, HOSTILE_FLOATS)
    p_bad, v_bad = pos.copy(), vel.copy()
    p_bad[i] = v
    v_bad[(i + 1) % n] = _pick(rng, HOSTILE_FLOATS)
    huge_p, huge_v = pos.copy(), vel.copy()
    huge_p[i] = float(np.sign(rng.uniform(-1, 1)) or 1.0) * max_abs_position * float(rng.uniform(1.01, 1e6))
    huge_v[i] = max_abs_rate * float(rng.uniform(1.01, 1e6))
    return [
        Case(T.TOPIC_JOINT_STATES, joint_state_msg(s, names, p_bad, vel), key + 'non_finite', f'position[{i}]={v}'),
        Case(T.TOPIC_JOINT_STATES, joint_state_msg(s, names, pos, v_bad), key + 'non_finite', 'velocity non-finite'),
        Case(T.TOPIC_JOINT_STATES, joint_state_msg(s, names, huge_p, vel), key + 'huge_value', 'huge position'),
        Case(T.TOPIC_JOINT_STATES, joint_state_msg(s, names, pos, huge_v), key + 'huge_value', 'huge velocity'),
        Case(T.TOPIC_JOINT_STATES, joint_state_msg(s, names, list(pos) + [0.0], vel), key + 'wrong_length', 'long position'),
        Case(T.TOPIC_JOINT_STATES, joint_state_msg(s, names, [], vel), key + 'wrong_length', 'no position'),
        Case(T.TOPIC_JOINT_STATES, joint_state_msg(s, [], pos, vel), key + 'missing_joint', 'no names'),
        Case(T.TOPIC_JOINT_STATES, joint_state_msg(s, names[:-1], pos[:-1], vel[:-1]), key + 'missing_joint', 'joint missing'),
        Case(T.TOPIC_JOINT_STATES, joint_state_msg(s, names[:-1] + ['wrist'], pos, vel), key + 'unknown_joint', 'unknown joint'),
        Case(T.TOPIC_JOINT_STATES, joint_state_msg(stamp_ns + future_ns, names, pos, vel), key + 'future_stamp', 'future'),
        Case(T.TOPIC_JOINT_STATES, joint_state_msg(stamp_ns - period_ns, names, pos, vel), key + 'stale_stamp', 'past'),
    ]


def odom_cases(rng: np.random.Generator, stamp_ns: int, period_ns: int, future_ns: int, base_pose: np.ndarray,
               max_abs_position: float, max_abs_rate: float) -> list[Case]:
    """Hostile ``/ffsm/base_odom`` (counters ``rejected_base_odom_<reason>``)."""
    s = stamp_ns + 1
    key = 'rejected_base_odom_'
    zero = np.zeros(3)

    def od(stamp, pose=base_pose, twist=zero, frame=T.WORLD_FRAME, child=T.BASE_FRAME):
        return odometry_msg(stamp, pose, twist, frame, child)

    bad = _pick(rng, HOSTILE_FLOATS)
    p_nan = base_pose.copy()
    p_nan[int(rng.integers(2))] = bad
    m_nan = od(s)
    m_nan.pose.pose.position.x = bad
    m_twist = od(s)
    m_twist.twist.twist.angular.z = _pick(rng, HOSTILE_FLOATS)
    m_quat = od(s)
    m_quat.pose.pose.orientation.w = math.nan
    m_tilt = od(s)
    m_tilt.pose.pose.orientation.x = 0.5
    m_scale = od(s)
    m_scale.pose.pose.orientation.z *= 2.0
    m_scale.pose.pose.orientation.w *= 2.0
    m_huge = od(s)
    m_huge.pose.pose.position.y = max_abs_position * float(rng.uniform(1.01, 1e6))
    m_fast = od(s)
    m_fast.twist.twist.linear.x = max_abs_rate * float(rng.uniform(1.01, 1e6))
    return [
        Case(T.TOPIC_BASE_ODOM, m_nan, key + 'non_finite', f'position.x={bad}'),
        Case(T.TOPIC_BASE_ODOM, m_twist, key + 'non_finite', 'twist non-finite'),
        Case(T.TOPIC_BASE_ODOM, m_quat, key + 'non_finite', 'quaternion NaN'),
        Case(T.TOPIC_BASE_ODOM, m_tilt, key + 'bad_quaternion', 'tilted quaternion'),
        Case(T.TOPIC_BASE_ODOM, m_scale, key + 'bad_quaternion', 'non-unit quaternion'),
        Case(T.TOPIC_BASE_ODOM, m_huge, key + 'huge_value', 'huge position'),
        Case(T.TOPIC_BASE_ODOM, m_fast, key + 'huge_value', 'huge twist'),
        Case(T.TOPIC_BASE_ODOM, od(s, frame='map'), key + 'wrong_frame', 'frame map'),
        Case(T.TOPIC_BASE_ODOM, od(s, child='base_footprint'), key + 'wrong_frame', 'child frame'),
        Case(T.TOPIC_BASE_ODOM, od(stamp_ns + future_ns), key + 'future_stamp', 'future'),
        Case(T.TOPIC_BASE_ODOM, od(stamp_ns - period_ns), key + 'stale_stamp', 'past'),
    ]


def leader_pose_cases(rng: np.random.Generator, stamp_ns: int, period_ns: int, future_ns: int,
                      xy: np.ndarray, max_abs_position: float) -> list[Case]:
    """Hostile ``/leader/pose`` (counters ``rejected_leader_pose_<reason>``)."""
    s = stamp_ns + 1
    key = 'rejected_leader_pose_'
    bad = xy.copy()
    bad[int(rng.integers(2))] = _pick(rng, HOSTILE_FLOATS)
    huge = xy.copy()
    huge[0] = -max_abs_position * float(rng.uniform(1.01, 1e6))
    return [
        Case(T.TOPIC_LEADER_POSE, pose_stamped_msg(s, bad), key + 'non_finite', 'non-finite'),
        Case(T.TOPIC_LEADER_POSE, pose_stamped_msg(s, huge), key + 'huge_value', 'huge'),
        Case(T.TOPIC_LEADER_POSE, pose_stamped_msg(s, xy, frame_id='base_link'), key + 'wrong_frame', 'frame'),
        Case(T.TOPIC_LEADER_POSE, pose_stamped_msg(s, xy, frame_id=''), key + 'wrong_frame', 'empty frame'),
        Case(T.TOPIC_LEADER_POSE, pose_stamped_msg(stamp_ns + future_ns, xy), key + 'future_stamp', 'future'),
        Case(T.TOPIC_LEADER_POSE, pose_stamped_msg(stamp_ns - period_ns, xy), key + 'out_of_order', 'past'),
    ]


def path_msg(stamp_ns: int, stamps_ns: Sequence[int], xys: np.ndarray, frame_id: str = T.WORLD_FRAME,
             pose_frame: str = T.WORLD_FRAME):
    """A ``nav_msgs/Path`` (the leader's preview encoding)."""
    from nav_msgs.msg import Path
    msg = Path()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.poses = [pose_stamped_msg(int(s), xy, frame_id=pose_frame) for s, xy in zip(stamps_ns, xys)]
    return msg


def leader_preview_cases(rng: np.random.Generator, stamp_ns: int, period_ns: int, future_ns: int,
                         stamps_ns: Sequence[int], xys: np.ndarray, max_abs_position: float,
                         max_poses: int) -> list[Case]:
    """Hostile ``/leader/preview`` (counters ``rejected_leader_preview_<reason>``)."""
    s = stamp_ns + 1
    key = 'rejected_leader_preview_'
    m = len(stamps_ns)
    bad = xys.copy()
    bad[int(rng.integers(m)), int(rng.integers(2))] = _pick(rng, HOSTILE_FLOATS)
    huge = xys.copy()
    huge[int(rng.integers(m)), 1] = max_abs_position * float(rng.uniform(1.01, 1e6))
    rev = list(stamps_ns)[::-1]
    dup = list(stamps_ns)
    dup[-1] = dup[-2]
    long_n = max_poses + 1
    long_st = [stamp_ns + (k + 1) * period_ns for k in range(long_n)]
    long_xy = np.zeros((long_n, 2))
    return [
        Case(T.TOPIC_LEADER_PREVIEW, path_msg(s, [], np.zeros((0, 2))), key + 'empty', 'empty path'),
        Case(T.TOPIC_LEADER_PREVIEW, path_msg(s, long_st, long_xy), key + 'too_long', f'{long_n} poses'),
        Case(T.TOPIC_LEADER_PREVIEW, path_msg(s, stamps_ns, bad), key + 'non_finite', 'non-finite pose'),
        Case(T.TOPIC_LEADER_PREVIEW, path_msg(s, stamps_ns, huge), key + 'huge_value', 'huge pose'),
        Case(T.TOPIC_LEADER_PREVIEW, path_msg(s, stamps_ns, xys, frame_id='map'), key + 'wrong_frame', 'header frame'),
        Case(T.TOPIC_LEADER_PREVIEW, path_msg(s, stamps_ns, xys, pose_frame='map'), key + 'wrong_frame', 'pose frame'),
        Case(T.TOPIC_LEADER_PREVIEW, path_msg(stamp_ns + future_ns, stamps_ns, xys), key + 'future_stamp', 'future'),
        Case(T.TOPIC_LEADER_PREVIEW, path_msg(s, rev, xys), key + 'out_of_order', 'reversed stamps'),
        Case(T.TOPIC_LEADER_PREVIEW, path_msg(s, dup, xys), key + 'out_of_order', 'repeated stamp'),
    ]


def obstacle_cases(rng: np.random.Generator, stamp_ns: int, period_ns: int, future_ns: int,
                   states: np.ndarray, max_abs_position: float, max_abs_rate: float) -> list[Case]:
    """Hostile ``/obstacles/states`` (counters ``rejected_obstacles_<reason>``)."""
    s = stamp_ns + 1
    key = 'rejected_obstacles_'

    def cloud(st=states, stamp=s, frame=T.WORLD_FRAME, ids=None):
        return obstacles_to_cloud(stamp, st, ids, frame)

    m_fields = cloud()
    m_fields.fields = [f for f in m_fields.fields if f.name != 'radius']
    m_type = cloud()
    m_type.fields[0].datatype = 7                       # FLOAT32
    m_endian = cloud()
    m_endian.is_bigendian = True
    m_size = cloud()
    m_size.data = bytes(m_size.data)[:-8]
    m_width = cloud()
    m_width.width += 1
    nan_st = states.copy()
    nan_st[0, int(rng.integers(5))] = _pick(rng, HOSTILE_FLOATS)
    r0 = states.copy()
    r0[0, 4] = _pick(rng, [0.0, -0.1, -1e9])
    huge = states.copy()
    huge[0, 0] = max_abs_position * float(rng.uniform(1.01, 1e6))
    fast = states.copy()
    fast[0, 3] = -max_abs_rate * float(rng.uniform(1.01, 1e6))
    return [
        Case(T.TOPIC_OBSTACLES, m_fields, key + 'bad_fields', 'radius field missing'),
        Case(T.TOPIC_OBSTACLES, m_type, key + 'bad_fields', 'x is FLOAT32'),
        Case(T.TOPIC_OBSTACLES, m_endian, key + 'big_endian', 'big endian'),
        Case(T.TOPIC_OBSTACLES, m_size, key + 'bad_size', 'data short'),
        Case(T.TOPIC_OBSTACLES, m_width, key + 'bad_size', 'width too large'),
        Case(T.TOPIC_OBSTACLES, cloud(nan_st), key + 'non_finite', 'non-finite state'),
        Case(T.TOPIC_OBSTACLES, cloud(r0), key + 'bad_radius', f'radius {r0[0, 4]}'),
        Case(T.TOPIC_OBSTACLES, cloud(ids=[0.5] + list(range(1, len(states)))), key + 'bad_id', 'fractional id'),
        Case(T.TOPIC_OBSTACLES, cloud(huge), key + 'huge_value', 'huge position'),
        Case(T.TOPIC_OBSTACLES, cloud(fast), key + 'huge_value', 'huge velocity'),
        Case(T.TOPIC_OBSTACLES, cloud(frame='base_link'), key + 'wrong_frame', 'frame'),
        Case(T.TOPIC_OBSTACLES, cloud(stamp=stamp_ns + future_ns), key + 'future_stamp', 'future'),
        Case(T.TOPIC_OBSTACLES, cloud(stamp=stamp_ns - period_ns), key + 'out_of_order', 'past'),
    ]


# ------------------------------------------------------------------------------------------- clock

def clock_stamps(rng: np.random.Generator, t_ns: int, period_ns: int) -> list[tuple[int, str]]:
    """Hostile ``/clock`` values around tick ``t_ns``: ``(stamp [ns], label)``; time is the
    simulator's authority, so a node must survive them (and publish finite outputs), not reject."""
    big = (2 ** 31 - 1) * 1_000_000_000 + 999_999_999
    return [
        (t_ns - period_ns * int(rng.integers(1, 100)), 'past'),
        (max(0, t_ns - 3 * period_ns), 'far past'),
        (0, 'zero'),
        (-1_000_000_000, 'negative'),
        (t_ns + period_ns * int(rng.integers(1000, 10 ** 9)), 'future'),
        (big, 'largest Time'),
        (t_ns, 'repeat'),
        (t_ns + 1, 'one ns later'),
    ]
