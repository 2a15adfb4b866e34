"""The simulator's lockstep state machine (ffsm_sim.lockstep), without DDS."""
from __future__ import annotations

from ffsm_sim.lockstep import MAX_KEPT, TICK_MATCH_NS, Lockstep

T = 10_000_000          # 10 ms [ns]


def _ls(**kw) -> Lockstep:
    return Lockstep(T, ('leader', 'obstacles'), resend_s=0.2, **kw)


def test_a_tick_waits_for_its_inputs_then_its_state_goes_out_once():
    ls = _ls()
    assert ls.start_tick(0.0) == 'lockstep_inputs_awaited' and ls.waiting == {'leader', 'obstacles'}
    assert not ls.take_state(0.0)
    assert ls.got_input('leader', 0) and not ls.take_state(0.0)        # obstacles still awaited
    assert not ls.got_input('nobody', 0)                                 # not awaited: ignored
    assert ls.got_input('obstacles', TICK_MATCH_NS - 1)                  # within the tick match
    assert ls.take_state(0.0) and not ls.take_state(0.0)                 # once per tick


def test_inputs_published_ahead_are_kept_for_their_tick():
    ls = _ls()
    ls.start_tick(0.0)
    assert not ls.got_input('leader', T) and not ls.got_input('obstacles', T)   # tick 1, early
    ls.got_input('leader', 0)
    ls.got_input('obstacles', 0)
    assert ls.take_state(0.0)
    assert ls.command_verdict(0) is None
    assert ls.advance(0.0) == 'lockstep_inputs_ahead' and ls.k == 1 and ls.t_k_ns == T
    assert ls.take_state(0.0)                                            # nothing awaited: out at once


def test_old_inputs_are_dropped_and_the_kept_set_is_bounded():
    ls = _ls()
    ls.k = 5
    ls.start_tick(0.0)
    assert not ls.got_input('leader', 4 * T)                             # an earlier tick: not kept
    for i in range(MAX_KEPT + 10):
        ls.got_input('obstacles', (6 + i) * T)
    assert len(ls._got['obstacles']) == MAX_KEPT
    ls.k = 7
    ls.start_tick(0.0)
    assert 'obstacles' not in ls.waiting and min(ls._got['obstacles']) == 7 * T


def test_command_verdicts():
    ls = _ls()
    ls.start_tick(0.0)
    assert ls.command_verdict(0) == 'future_stamp'                       # the state is not out yet
    ls.got_input('leader', 0)
    ls.got_input('obstacles', 0)
    ls.take_state(0.0)
    assert ls.command_verdict(T) == 'future_stamp'
    assert ls.command_verdict(0) is None
    ls.advance(0.0)
    assert ls.command_verdict(0) == 'stale_stamp'


def test_stop_holds_the_last_state():
    ls = _ls(stop_at_ns=2 * T)
    ls.start_tick(0.0)
    assert not ls.at_stop()
    ls.k = 2
    assert ls.at_stop() and ls.stopped and not ls.resend_due(100.0)


def test_resend_after_no_progress_and_not_before_the_start():
    ls = _ls(started=False)
    assert not ls.resend_due(100.0)                                      # waiting for the start signal
    assert ls.start() and not ls.start()
    ls.start_tick(1.0)
    assert not ls.resend_due(1.125) and ls.resend_due(1.25)
    assert not ls.resend_due(1.375) and ls.resend_due(1.5)              # the wait starts again
    ls.got_input('leader', 0)
    ls.got_input('obstacles', 0)
    assert ls.take_state(2.0) and not ls.resend_due(2.1)               # the state going out is progress
