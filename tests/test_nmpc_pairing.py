"""The controller node's pairing of admitted inputs (ffsm_nmpc_node.pairing), without DDS."""
from __future__ import annotations

import numpy as np

from ffsm_nmpc_node.pairing import TICK_INPUTS, OdomBuffer, StartupHold, StateSlot, TickInputs

MS = 1_000_000
Z = np.zeros(2)


def test_state_slot_repeats_order_and_supersedes():
    s = StateSlot()
    assert s.repeat(10 * MS) is None
    assert s.offer(10 * MS, Z, Z, now_ns=10 * MS, use_sim_time=True) is None
    assert s.repeat(10 * MS) == 'pending'
    assert s.offer(20 * MS, Z + 1, Z, now_ns=20 * MS, use_sim_time=True) == 'superseded'
    assert s.pending[0] == 20 * MS and s.pending[1][0] == 1.0
    assert s.offer(15 * MS, Z, Z, now_ns=20 * MS, use_sim_time=True) == 'stale_stamp'   # older than a due one
    assert s.pending[0] == 20 * MS
    s.pending, s.answered_ns = None, 20 * MS                                               # the step ran
    assert s.repeat(20 * MS) == 'answered'
    assert s.offer(19 * MS, Z, Z, now_ns=30 * MS, use_sim_time=True) == 'stale_stamp'   # older than answered


def test_a_state_ahead_of_the_clock_waits_and_a_due_state_supersedes_it():
    s = StateSlot()
    assert s.offer(30 * MS, Z, Z, now_ns=20 * MS, use_sim_time=True) is None             # not due yet
    assert s.offer(20 * MS, Z, Z, now_ns=20 * MS, use_sim_time=True) == 'superseded'     # due: replaces it
    assert s.pending[0] == 20 * MS
    r = StateSlot()                                                                        # realtime: always due
    r.offer(30 * MS, Z, Z, now_ns=20 * MS, use_sim_time=False)
    assert r.offer(20 * MS, Z, Z, now_ns=20 * MS, use_sim_time=False) == 'stale_stamp'


def test_odometry_order_resend_and_pairing():
    b = OdomBuffer()
    assert b.pair(10 * MS, 0.0) == (None, 'waiting_for_odom')
    assert b.pair(10 * MS, 0.0) == (None, None)                     # counted once per state
    assert b.add(10 * MS, np.ones(3), np.zeros(3)) is None and b.ever
    assert b.add(10 * MS, np.full(3, 9.0), np.zeros(3)) is None     # a resend: the first one stays
    assert b.add(5 * MS, np.ones(3), np.zeros(3)) == 'stale_stamp'
    rec, note = b.pair(10 * MS, 0.0)
    assert note is None and rec.stamp_ns == 10 * MS and rec.pose[0] == 1.0
    assert b.pair(20 * MS, 0.0) == (None, None)                     # not in yet
    assert b.pair(9 * MS, 0.0) == (None, 'states_without_odom')     # a newer one is in: never
    assert b.pair(9 * MS, 0.001)[0].stamp_ns == 10 * MS             # within the tolerance


def test_a_held_input_is_applied_exactly_at_its_tick_by_stamp_then_arrival():
    got = []
    ti = TickInputs()
    t0, t1, t2 = 100 * MS, 110 * MS, 120 * MS
    assert not ti.hold('obstacles', t0, t0, True, lambda: got.append('o0'))     # not ahead: apply now
    assert not ti.hold('obstacles', t2, t0, False, lambda: got.append('rt'))    # realtime: never held
    # out of order: t2 before t1, the pose of t1 after its obstacles
    assert ti.hold('leader_pose', t2, t0, True, lambda: got.append('p2'))
    assert ti.hold('obstacles', t1, t0, True, lambda: got.append('o1'))
    assert ti.hold('leader_pose', t1, t0, True, lambda: got.append('p1'))
    assert ti.rx['leader_pose'] == t2 and ti.rx['obstacles'] == t1 and ti.rx['leader_preview'] == -1
    assert ti.release(t0) == [] and ti.held_stamps() == [t1, t1, t2]
    for f in ti.release(t1 + 5 * MS):                                           # the state of t1 (+ jitter)
        f()
    assert got == ['o1', 'p1'] and ti.held_stamps() == [t2]
    for f in ti.release(t2):
        f()
    assert got == ['o1', 'p1', 'p2'] and ti.held_stamps() == []


def test_held_inputs_are_bounded_and_drops_reported():
    drops = []
    ti = TickInputs(max_held=2, on_drop=lambda: drops.append(1))
    for k in range(3):
        ti.hold('obstacles', (k + 1) * MS, 0, True, lambda: None)
    assert len(drops) == 1 and ti.held_stamps() == [2 * MS, 3 * MS]      # the oldest went


def test_an_input_is_expected_after_two_steps_with_it():
    ti = TickInputs()
    for t in (10, 20):
        ti.received('leader_pose', t * MS)
        assert ti.missing(30 * MS) == []                  # not yet expected
        ti.note_step(t * MS)
    assert ti.missing(30 * MS) == ['leader_pose']
    assert not ti.arrived(['leader_pose'], 30 * MS)
    ti.received('leader_pose', 30 * MS)
    assert ti.arrived(['leader_pose'], 30 * MS) and ti.missing(30 * MS) == []
    ti.note_step(30 * MS)
    ti.note_step(40 * MS)                                 # a gap: not expected any more
    assert ti.missing(50 * MS) == []
    assert set(TICK_INPUTS) == set(ti.rx)


def test_startup_hold_until_matched_or_the_wait_is_over():
    h = StartupHold()
    asked = []

    def matched():
        asked.append(1)
        return False
    assert not h.hold(False, 0, matched, 0.0, 5.0) and not asked           # realtime: never
    assert h.hold(True, 0, matched, 1.0, 5.0) and h.holds == 1
    assert not h.hold(True, 0, matched, 6.0, 5.0) and h.done               # waited long enough
    assert not h.hold(True, 0, lambda: False, 0.0, 5.0)                    # done: never again
    h2 = StartupHold()
    assert not h2.hold(True, 0, lambda: True, 0.0, 5.0) and h2.holds == 0
    assert not StartupHold().hold(True, 3, matched, 0.0, 5.0)              # stepped already
