"""The simulator node on a real DDS domain (its own process, started like the launcher does).

- lockstep with ``lockstep_wait_for=[]``: a scripted torque sequence published by the test gives the
  joint trajectory of the pure plant simulation of the same sequence (clamping and the documented
  zero-torque fail-safe included) to 1e-12, two runs are identical, and every rejection is counted on
  /diagnostics;
- realtime: no command -> zero torque (counted), commands answered -> applied;
- invalid parameters: exit code 2 naming the parameter.
"""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ffsm_model import model as fm
from ffsm_sim.plant import simulate
from rosnode import TestSideNode, exit_output, stop_node

pytestmark = pytest.mark.ros

EXE = str(Path(sys.executable).with_name('ffsm_sim_node'))
TAU_MAX = 3.0
THETA0 = [0.4, 1.1]
PSI0 = 0.2
K = 60
NAN_TICK = 20          # a NaN command stamped for this tick: dropped, the tick waits for the valid one


def start_node(*params: str) -> subprocess.Popen:
    args = [EXE, '--ros-args']
    for p in params:
        args += ['-p', p]
    args += ['-p', 'allow_foreign_publishers:=true']   # the test's own node publishes the inputs
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True, env=dict(os.environ))



def scripted_torques() -> np.ndarray:
    k = np.arange(K)
    return np.stack([4.0 * np.sin(0.15 * k), -2.0 * np.cos(0.1 * k) + 0.5], axis=-1)


class Harness(TestSideNode):
    """A test-side rclpy node in its own context: answers joint states with torque commands."""

    def __init__(self):
        from diagnostic_msgs.msg import DiagnosticArray
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState

        from ffsm_interfaces import topics as tp
        super().__init__('sim_test_harness')
        self.states: dict[int, JointState] = {}
        self.diags: list = []
        self.clocks: list[int] = []
        self.pub = self.node.create_publisher(JointState, tp.TOPIC_TORQUE_CMD, tp.qos(tp.QOS_STATE))
        self.node.create_subscription(JointState, tp.TOPIC_JOINT_STATES, self._on_state, tp.qos(tp.QOS_STATE))
        self.node.create_subscription(DiagnosticArray, tp.TOPIC_DIAGNOSTICS, self.diags.append,
                                      tp.qos(tp.QOS_STATE))
        self.node.create_subscription(Clock, tp.TOPIC_CLOCK, self._on_clock, tp.qos(tp.QOS_LATEST))
        self.new_states: list[int] = []

    def _on_state(self, msg):
        from ffsm_interfaces.convert import stamp_to_ns
        t = stamp_to_ns(msg.header.stamp)
        if t not in self.states:
            self.states[t] = msg
            self.new_states.append(t)

    def _on_clock(self, msg):
        from ffsm_interfaces.convert import stamp_to_ns
        self.clocks.append(stamp_to_ns(msg.clock))

    def send(self, stamp_ns: int, effort, names=('joint1', 'joint2')):
        from ffsm_interfaces.convert import joint_state_msg
        self.pub.publish(joint_state_msg(stamp_ns, list(names), effort=list(effort)))



def counters(diag_array) -> dict[str, str]:
    st = diag_array.status[0]
    return {kv.key: kv.value for kv in st.values}


def run_lockstep(period_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, str], str]:
    taus = scripted_torques()
    proc = start_node('mode:=lockstep', 'lockstep_wait_for:=[]', f'tau_max:=[{TAU_MAX}]',
                      f'initial_theta:={THETA0}', f'initial_psi0:={PSI0}', 'control_period_s:=0.01',
                      'substeps:=10', 'lockstep_resend_s:=0.1', 'diagnostics_period_s:=0.2')
    h = Harness()
    out = ''
    try:
        assert h.spin_until(lambda: 0 in h.states, 30.0), 'no initial state from the node'
        for k in range(K):
            t_k = k * period_ns
            assert h.spin_until(lambda: t_k in h.states, 20.0), f'no state for tick {k}'
            if k == 10:
                # rejected, none of them answers tick 10 (old or future stamp): no advance
                h.send(t_k - period_ns, [np.nan, 0.0])                        # non_finite
                h.send(t_k - period_ns, [0.1])                                # wrong_length
                h.send(t_k - period_ns, [0.1, 0.2], names=('joint1', 'elbow'))  # unknown_joint
                h.send(t_k - period_ns, [0.1, 0.2], names=('joint1', 'joint1'))  # missing_joint
                h.send(t_k - period_ns, [0.1, 0.2])                           # stale_stamp
                h.send(t_k + period_ns, [0.1, 0.2])                           # future_stamp
            if k == NAN_TICK:
                h.send(t_k, [np.nan, 1.0])          # stamped for tick k: dropped, does not answer it (issue 15)
                h.send(t_k, [1.0])                  # wrong length, stamped for tick k: dropped too
                h.spin_for(0.05)
                assert (k + 1) * period_ns not in h.states, 'an ill-formed command advanced the tick'
            if k % 2:
                h.send(t_k, taus[k][::-1], names=('joint2', 'joint1'))        # names in another order
            else:
                h.send(t_k, taus[k])
        assert h.spin_until(lambda: K * period_ns in h.states, 20.0)
        h.diags.clear()
        assert h.spin_until(lambda: any(counters(d).get('tick') == str(K) for d in h.diags), 10.0)
        diag = [counters(d) for d in h.diags if counters(d).get('tick') == str(K)][-1]
    finally:
        h.close()
        out = stop_node(proc)
    stamps = sorted(h.states)
    assert stamps == [k * period_ns for k in range(K + 1)], out
    pos = np.array([list(h.states[t].position) for t in stamps])
    vel = np.array([list(h.states[t].velocity) for t in stamps])
    eff = np.array([list(h.states[t].effort) for t in stamps])
    return pos, vel, eff, diag, out


def test_lockstep_matches_pure_simulation_and_is_reproducible(ros_domain):
    period_ns = 10_000_000
    pos1, vel1, eff1, diag, out = run_lockstep(period_ns)

    model = fm.default_model()
    applied = np.clip(scripted_torques(), -TAU_MAX, TAU_MAX)
    ref = simulate(model, fm.configuration_at_rest(model, np.array(THETA0), PSI0), applied,
                   control_period=0.01, substeps=10)
    err_q = np.abs(pos1 - ref.q[:, 3:]).max()
    err_qd = np.abs(vel1 - ref.qd[:, 3:]).max()
    print(f'lockstep node vs pure plant over {K} steps: |dtheta| {err_q:.1e} rad, |dtheta_dot| {err_qd:.1e}')
    assert err_q <= 1e-12 and err_qd <= 1e-12
    np.testing.assert_array_equal(eff1[1:], applied)           # effort = torque applied, clamped
    np.testing.assert_array_equal(eff1[0], [0.0, 0.0])
    assert np.ptp(pos1, axis=0).min() > 0.05                    # it really moved

    assert diag['mode'] == 'lockstep'
    for reason in ('non_finite', 'wrong_length', 'unknown_joint', 'missing_joint', 'stale_stamp',
                   'future_stamp'):
        expected = 2 if reason in ('non_finite', 'wrong_length') else 1
        assert diag[f'rejected_{reason}'] == str(expected), (reason, diag)
    n_clamped = int(np.sum(np.any(np.abs(scripted_torques()) > TAU_MAX, axis=1)))
    assert n_clamped > 0
    assert diag['clamped_beyond_limits'] == str(n_clamped)
    assert diag['commands_accepted'] == str(K)
    assert abs(float(diag['momentum_L'])) < 1e-10 and abs(float(diag['com_x_m'])) < 1e-10

    pos2, vel2, eff2, _, _ = run_lockstep(period_ns)
    np.testing.assert_array_equal(pos1, pos2)
    np.testing.assert_array_equal(vel1, vel2)
    np.testing.assert_array_equal(eff1, eff2)


def test_realtime_zero_torque_without_commands_then_applies_commands(ros_domain):
    proc = start_node('mode:=realtime', 'command_timeout_s:=0.1', 'diagnostics_period_s:=0.2',
                      f'initial_theta:={THETA0}')
    h = Harness()
    try:
        assert h.spin_until(lambda: len(h.states) >= 5, 30.0)
        first = h.states[min(h.states)]
        np.testing.assert_allclose(first.position, THETA0, atol=0)
        assert list(first.effort) == [0.0, 0.0]
        # zero torque before the first command: counted as such, not as a timeout
        assert h.spin_until(lambda: any(int(counters(d).get('ticks_before_first_command', 0)) > 0
                                        for d in h.diags), 10.0)
        assert all(int(counters(d).get('zero_torque_timeouts', 0)) == 0 for d in h.diags)
        # answer every new state with a constant torque
        h.new_states.clear()
        answered = 0
        deadline = time.monotonic() + 20.0
        last_answered = None
        while answered < 30 and time.monotonic() < deadline:
            h.executor.spin_once(timeout_sec=0.02)
            while h.new_states:
                last_answered = h.new_states.pop(0)
                h.send(last_answered, [1.0, -0.5])
                answered += 1
        assert answered >= 30
        assert h.spin_until(lambda: any(list(m.effort) == [1.0, -0.5] for m in h.states.values()), 5.0)
        last = h.states[max(h.states)]
        assert abs(last.position[0] - THETA0[0]) > 0 and last.velocity[0] > 0
        # stop answering: after the timeout the node falls back to zero torque
        h.new_states.clear()
        assert h.spin_until(lambda: h.new_states and list(h.states[h.new_states[-1]].effort) == [0.0, 0.0]
                            and len(h.new_states) > 20, 10.0)
        # ... and not before: the states stamped up to half the timeout (0.05 s; the answer to the last
        # state is in by then) after the last answered one carry the held command, every state stamped
        # later than command_timeout_s (0.1 s) zero torque (decided on the stamps alone)
        assert h.spin_until(lambda: any(int(counters(d).get('zero_torque_timeouts', 0)) > 0
                                        for d in h.diags), 5.0)
        after = sorted(s for s in h.states if s > last_answered)
        assert [list(h.states[t].effort) for t in after if t - last_answered <= 50_000_000] == \
            [[1.0, -0.5]] * sum(1 for t in after if t - last_answered <= 50_000_000)
        assert all(list(h.states[t].effort) == [0.0, 0.0] for t in after if t - last_answered > 100_000_000)
    finally:
        h.close()
        stop_node(proc)


@pytest.mark.parametrize('param, name', [
    ('substeps:=0', 'substeps'),
    ('link_m:=[4.0, -3.0]', 'link_m[1]'),
    ('initial_theta:=[0.1]', 'initial_theta'),
    ('mode:=fast', 'mode'),
    ('lockstep_wait_for:=[leader, radar]', 'lockstep_wait_for[1]'),
    ('tau_max:=[1.0, 2.0, 3.0]', 'tau_max'),
])
def test_invalid_parameter_exits_2_naming_it(ros_domain, param, name):
    proc = start_node(param)
    out = exit_output(proc)
    assert proc.returncode == 2, out
    assert f'invalid parameter {name}:' in out
    assert 'Traceback' not in out


def test_markers_cdr_is_the_serialized_markers_msg():
    """The simulator publishes /ffsm/markers pre-serialized (ffsm_sim.markers.markers_cdr): the same
    message as markers_msg, DELETEALL for a state that is not finite. Compared decoded (rclpy leaves
    its padding bytes uninitialised) and by length."""
    import numpy as np
    from rclpy.serialization import deserialize_message, serialize_message
    from visualization_msgs.msg import MarkerArray

    from ffsm_model.model import default_model
    from ffsm_sim.markers import markers_cdr, markers_msg
    model = default_model()
    rng = np.random.default_rng(7)
    for i in range(100):
        q = rng.normal(size=5) * 2.0
        if i % 10 == 0:
            q[i % 5] = (np.nan, np.inf, -np.inf)[i % 3]
        stamp = int(rng.integers(0, 2**62))
        want = serialize_message(markers_msg(model, q, stamp))
        got = markers_cdr(model, q, stamp)
        assert len(got) == len(want)
        assert deserialize_message(got, MarkerArray) == deserialize_message(want, MarkerArray), (i, q)
