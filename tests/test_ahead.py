"""Publishing a lockstep tick ahead of the clock (ffsm_interfaces.ahead), without DDS."""
from __future__ import annotations

from ffsm_interfaces.ahead import TicksAhead

T = 10


def _run(clocks):
    """Feed ``clocks`` to a TicksAhead as the nodes do; returns the stamps published, in order."""
    ahead: TicksAhead[str] = TicksAhead()
    out = []
    for t in clocks:
        act = ahead.on_clock(t)
        out += [('again', p) for p in act.republish]
        for s in act.compute:
            out.append(s)
            ahead.keep(s, f'msg{s}')
    return out, ahead


def test_each_clock_publishes_the_next_tick_ahead():
    out, ahead = _run([0, T, 2 * T, 3 * T])
    assert out == [0, T, 2 * T, 3 * T, 4 * T]      # t_0 alone, then one tick ahead each
    assert ahead.step_ns == T and ahead.kept_stamps() == [3 * T, 4 * T]


def test_a_lagging_node_that_misses_a_clock_never_publishes_out_of_order():
    """/clock is keep-last 1: a node that lags sees 0, 10, 30 (20 overwritten). Predicting with the
    step it saw last (20) would publish 50 before 40; the smallest step keeps the order."""
    out, ahead = _run([0, T, 3 * T, 4 * T, 6 * T, 7 * T])
    stamps = [s for s in out if not isinstance(s, tuple)]
    assert stamps == sorted(set(stamps)), stamps
    assert stamps == [0, T, 2 * T, 3 * T, 4 * T, 5 * T, 6 * T, 7 * T, 8 * T]
    assert ahead.step_ns == T


def test_a_skip_before_the_period_is_known_is_corrected_by_the_smaller_step():
    """The known limit: a clock skipped at the very start (steps seen 20, then 10) publishes 40
    before 30 once, with the step it had; from the smaller step on, the order holds."""
    out, ahead = _run([0, 2 * T, 3 * T, 4 * T, 5 * T])
    assert out == [0, 2 * T, 4 * T, 3 * T, 5 * T, 6 * T]
    assert ahead.step_ns == T


def test_a_repeated_clock_republishes_this_tick_and_the_one_ahead():
    out, ahead = _run([0, T, T])
    assert out == [0, T, 2 * T, ('again', f'msg{T}'), ('again', f'msg{2 * T}')]
    assert ahead.repeats == 1


def test_a_clock_that_goes_back_starts_over_and_a_negative_one_is_refused():
    ahead: TicksAhead[str] = TicksAhead()
    for t in (0, T, 2 * T):
        for s in ahead.on_clock(t).compute:
            ahead.keep(s, str(s))
    assert ahead.on_clock(-1).refused and ahead.last_clock_ns == 2 * T
    act = ahead.on_clock(0)                                    # a restarted simulator
    assert act.compute == (0,) and ahead.step_ns is None and ahead.kept_stamps() == []
