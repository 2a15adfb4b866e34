"""The simulator's realtime policy (ffsm_sim.realtime), without DDS."""
from __future__ import annotations

import numpy as np

from ffsm_sim.realtime import Realtime

MS = 1_000_000
P = 10 * MS            # the control period [ns]


def _rt() -> Realtime:
    return Realtime(n=2, period_s=0.01, command_timeout_s=0.05, window=100)


def test_an_answer_in_time_is_integrated_at_once_and_its_latency_recorded():
    rt = _rt()
    assert rt.tick(0, 0.0) == (None, ())                            # the first tick: nothing to integrate
    v = rt.command(0, np.ones(2), 3 * MS)
    assert v == (None, False, True)
    assert rt.latency_ms.values('x')['x_max_ms'] == '3.000'
    assert rt.command(0, np.ones(2), 4 * MS).reason == 'stale_stamp'           # not newer than the held
    plan = rt.tick(P, 0.01)
    assert plan.tau is None and plan.events == ()                   # integrated already
    assert rt.command(2 * P, np.ones(2), P).reason == 'future_stamp'           # answers no state sent


def test_a_missed_period_holds_the_command_then_zero_after_the_timeout():
    rt = _rt()
    rt.tick(0, 0.0)
    rt.command(0, np.full(2, 2.0), 1 * MS)
    rt.tick(P, 0.01)
    plan = rt.tick(2 * P, 0.02)                                     # no answer to the state of P
    assert plan.events == ('missed_periods',) and np.all(plan.tau == 2.0)
    plan = rt.tick(6 * P, 0.06)                                     # 60 ms after the command: timed out
    assert 'zero_torque_timeouts' in plan.events and np.all(plan.tau == 0.0)
    assert 'late_ticks' in plan.events                              # 40 ms after the previous tick


def test_before_the_first_command_zero_torque_is_not_a_timeout():
    rt = _rt()
    rt.tick(0, 0.0)
    plan = rt.tick(P, 0.01)
    assert plan.events == ('ticks_before_first_command',) and np.all(plan.tau == 0.0)


def test_a_late_answer_is_counted_once_per_state():
    rt = _rt()
    rt.tick(0, 0.0)
    assert rt.command(0, np.zeros(2), 15 * MS).late
    assert not rt.command(0, np.zeros(2), 16 * MS).late             # a second answer: not measured again
    assert len(rt.latency_ms) == 1
