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
