"""The controller node's admission of one input message (pure: no rclpy; tested without DDS in
tests/test_nmpc_inputs.py).

Each ``*_reason`` function takes what the node decoded from a message (arrays in SI units, frame
ids, the header stamp [ns]) and returns the first reason it is refused (the counter suffix of
``rejected_<topic>_<reason>``, ``ffsm_nmpc_node.params.REJECT_REASONS``) or None. The checks run in
a fixed order, per topic: the shape and values first, the frames, then the stamp. The stamps are
judged against the node's own clock ``now_ns`` (sim time: 0 before the first ``/clock``), never
against the newest stamp received:

- future: later than the clock by more than ``future_tolerance_s`` -> ``future_stamp``;
- stale: earlier than the clock by more than ``future_tolerance_s`` -> ``stale_stamp``;
- due (sim time): the clock has reached the stamp (realtime: always);
- clock went back: by more than the tolerance below the newest answered state, or to 0 (a
  restarted simulator), once the clock has started: a new run.

What a message may change once admitted (ordering against the messages admitted before, the
lockstep pairing) is in ``ffsm_nmpc_node.pairing``. The node's own command gets one last check too
(:func:`checked_command`).
"""
from __future__ import annotations

from typing import AbstractSet

import numpy as np

from ffsm_interfaces.admission import judge_stamp
from ffsm_nmpc_node.params import NodeConfig, check_values

__all__ = ['is_future', 'is_stale', 'is_due', 'clock_went_back', 'stamp_verdict', 'joint_state_reason',
           'odometry_reason', 'leader_pose_reason', 'preview_reason', 'obstacles_reason', 'checked_command']


def is_future(stamp_ns: int, now_ns: int, tolerance_s: float) -> bool:
    return judge_stamp(stamp_ns, now_ns, round(tolerance_s * 1e9)) is not None


def is_stale(stamp_ns: int, now_ns: int, tolerance_s: float) -> bool:
    return stamp_ns < now_ns - tolerance_s * 1e9


def is_due(stamp_ns: int, now_ns: int, use_sim_time: bool) -> bool:
    return not use_sim_time or stamp_ns <= now_ns


def clock_went_back(now_ns: int, last_stamp_ns: int | None, tolerance_s: float, use_sim_time: bool,
                    clock_started: bool) -> bool:
    return bool(use_sim_time and last_stamp_ns is not None and clock_started
                and (now_ns + tolerance_s * 1e9 < last_stamp_ns or (now_ns == 0 and last_stamp_ns > 0)))


def stamp_verdict(stamp_ns: int, now_ns: int, tolerance_s: float) -> str | None:
    """``future_stamp``, ``stale_stamp`` (against the node's clock ``now_ns``, see above) or None."""
    if is_future(stamp_ns, now_ns, tolerance_s):
        return 'future_stamp'
    if is_stale(stamp_ns, now_ns, tolerance_s):
        return 'stale_stamp'
    return None


def joint_state_reason(stamp_ns: int, now_ns: int, pos: np.ndarray, vel: np.ndarray,
                       cfg: NodeConfig) -> str | None:
    """``/ffsm/joint_states`` already reordered by joint name: ``pos`` (n,) [rad], ``vel`` (n,) [rad/s]."""
    if len(pos) != cfg.n or len(vel) != cfg.n:
        return 'wrong_length'
    return (check_values(pos, cfg.max_abs_position) or check_values(vel, cfg.max_abs_rate)
            or stamp_verdict(stamp_ns, now_ns, cfg.future_tolerance_s))


def odometry_reason(stamp_ns: int, now_ns: int, frame_id: str, child_frame_id: str, quat: np.ndarray,
                    pose: np.ndarray, twist: np.ndarray, cfg: NodeConfig) -> str | None:
    """``/ffsm/base_odom``: ``quat`` (x, y, z, w) as sent, ``pose`` (x0 [m], y0 [m], psi0 [rad]),
    ``twist`` (3,) [m/s, m/s, rad/s]. Planar: the orientation must be a unit rotation about z."""
    if not np.all(np.isfinite(quat)):
        return 'non_finite'
    if frame_id != cfg.frame_id or child_frame_id != cfg.base_frame_id:
        return 'wrong_frame'
    if abs(float(np.linalg.norm(quat)) - 1.0) > 1e-3 or abs(quat[0]) > 1e-6 or abs(quat[1]) > 1e-6:
        return 'bad_quaternion'
    return (check_values(pose, cfg.max_abs_position) or check_values(twist, cfg.max_abs_rate)
            or stamp_verdict(stamp_ns, now_ns, cfg.future_tolerance_s))


def leader_pose_reason(stamp_ns: int, now_ns: int, frame_id: str, xy: np.ndarray,
                       cfg: NodeConfig) -> str | None:
    """``/leader/pose``: ``xy`` (2,) [m] in ``frame_id``."""
    return (check_values(xy, cfg.max_abs_position) or (None if frame_id == cfg.frame_id else 'wrong_frame')
            or stamp_verdict(stamp_ns, now_ns, cfg.future_tolerance_s))


def preview_reason(stamp_ns: int, now_ns: int, frame_id: str, count: int,
                   pose_frames: AbstractSet[str] | None, xys: np.ndarray | None,
                   cfg: NodeConfig) -> str | None:
    """``/leader/preview``: ``count`` poses; ``pose_frames`` (the set of the poses' frame ids) and
    ``xys`` (count, 2) [m] are only read when ``0 < count <= max_preview_poses``."""
    if count == 0:
        return 'empty'
    if count > cfg.max_preview_poses:
        return 'too_long'
    if not pose_frames <= {'', cfg.frame_id}:
        return 'wrong_frame'
    return (check_values(xys, cfg.max_abs_position) or (None if frame_id == cfg.frame_id else 'wrong_frame')
            or stamp_verdict(stamp_ns, now_ns, cfg.future_tolerance_s))


def obstacles_reason(stamp_ns: int, now_ns: int, frame_id: str, states: np.ndarray,
                     cfg: NodeConfig) -> str | None:
    """``/obstacles/states``: ``states`` (m, 5) rows ``(x, y, vx, vy, r)`` [m, m/s]."""
    if frame_id != cfg.frame_id:
        return 'wrong_frame'
    return (check_values(states[:, [0, 1, 4]], cfg.max_abs_position)
            or check_values(states[:, 2:4], cfg.max_abs_rate)
            or stamp_verdict(stamp_ns, now_ns, cfg.future_tolerance_s))


def checked_command(tau: np.ndarray, tau_max: np.ndarray) -> tuple[np.ndarray, str | None]:
    """The torque the node sends for the controller's ``tau`` (n,) [N m], and what to count:
    not n finite values -> zeros, ``torque_non_finite``; beyond ``tau_max`` (n,) [N m] -> clamped,
    ``torque_clamped_node``; else unchanged, None."""
    lim = np.asarray(tau_max, float)
    tau = np.asarray(tau, float).reshape(-1)
    note = None
    if tau.shape != lim.shape or not np.all(np.isfinite(tau)):
        note, tau = 'torque_non_finite', np.zeros(lim.shape)
    if np.any(np.abs(tau) > lim):
        note, tau = 'torque_clamped_node', np.clip(tau, -lim, lim)
    assert np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= lim)
    return tau, note
