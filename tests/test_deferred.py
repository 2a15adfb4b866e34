"""The /diagnostics report waits for the quiet part of the control period (ffsm_interfaces.deferred,
issue 16): requested at its period, published once, at the next quiet point or when overdue."""
from __future__ import annotations

import numpy as np
import pytest

from ffsm_interfaces.deferred import DeferredReport
from ffsm_sim.realtime import Realtime


def test_not_busy_publishes_at_once():
    rep = DeferredReport(0.02)
    assert rep.request(1.0, busy=False)
    assert not rep.pending and not rep.quiet() and not rep.overdue(5.0)
    assert rep.deferred == 0


def test_busy_waits_for_the_quiet_point_and_goes_out_once():
    rep = DeferredReport(0.02)
    assert not rep.request(1.0, busy=True)
    assert rep.pending and rep.time_to_overdue(1.005) == pytest.approx(0.015)
    assert not rep.overdue(1.019)
    assert rep.quiet()                       # the quiet point publishes it
    assert not rep.quiet() and not rep.overdue(9.0)      # once
    assert (rep.deferred, rep.forced) == (1, 0)


def test_a_report_that_finds_no_quiet_point_goes_out_overdue():
    rep = DeferredReport(0.02)
    assert not rep.request(1.0, busy=True)
    assert not rep.request(1.01, busy=True)  # a second request keeps the first one's deadline
    assert rep.overdue(1.02)
    assert not rep.pending and not rep.quiet()
    assert (rep.deferred, rep.forced) == (1, 1)
    assert rep.time_to_overdue(2.0) == float('inf')


def test_max_defer_is_validated():
    with pytest.raises(ValueError, match='max_defer_s'):
        DeferredReport(float('nan'))
    with pytest.raises(ValueError, match='max_defer_s'):
        DeferredReport(-1.0)


def test_realtime_awaits_the_command_between_the_state_and_its_answer():
    rt = Realtime(2, 0.01, 0.05, 100)
    rt.tick(0, 0.0)
    assert not rt.awaiting_command           # no controller has answered yet: nothing to protect
    assert rt.command(0, np.zeros(2), 3_000_000).integrate
    assert not rt.awaiting_command           # answered: the rest of the period is quiet
    rt.tick(10_000_000, 0.01)
    assert rt.awaiting_command               # the next state is out, its command not yet in
    rt.command(10_000_000, np.zeros(2), 13_000_000)
    assert not rt.awaiting_command
