"""The controller node's stamp policy for its inputs (pure: no rclpy; tested without DDS in
tests/test_nmpc_inputs.py). The node asks these with its own clock ``now_ns`` (sim time: 0 before
the first ``/clock``), never with the newest stamp received.

- future: later than the clock by more than ``tolerance_s`` -> ``future_stamp``;
- stale: earlier than the clock by more than ``tolerance_s`` -> ``stale_stamp``;
- due (sim time): the clock has reached the stamp (realtime: always);
- clock went back: by more than ``tolerance_s`` below the newest answered state, or to 0 (a
  restarted simulator), once the clock has started: a new run.

The value checks (``params.check_values``), frames and lengths are in the node's callbacks.
"""
from __future__ import annotations

from ffsm_interfaces.admission import judge_stamp

__all__ = ['is_future', 'is_stale', 'is_due', 'clock_went_back']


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
