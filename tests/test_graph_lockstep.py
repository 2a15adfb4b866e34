"""The full lockstep graph on a real DDS domain: ffsm_sim_node + virtual_leader_node + obstacle_node +
ffsm_nmpc_node, each its own process started by ``ffsm_graph.launcher``.

The test watches the graph from outside (its own rclpy context): every tick is answered by exactly
one torque command stamped with the state's stamp, every torque is finite and within the limits,
and the end-effector error, from ``/ffsm/ee_pose`` against ``/leader/ground_truth`` matched by
``t_s`` (the controller never sees the ground truth), is below ``EE_BOUND`` after ``SETTLE_S``.
The pure closed loop (``closed_loop.run_closed_loop``, same model and start) gives < 0.1 mm over
the same window; the bound leaves room for the core being tuned while staying far below the
first-lap transient (> 0.1 m at 1.5-2 s), so it fails if the graph does not close the loop.
"""
from __future__ import annotations

import time

import numpy as np
import pytest

import signal

from ffsm_graph.launcher import GraphSpec, Launcher, NodeSpec, RestartPolicy
from ffsm_model import model as fm
from ffsm_model.ik import initial_configuration
from rosnode import TestSideNode

pytestmark = pytest.mark.ros

SIM_S = 3.5             # simulated time [s] (~50 ticks/s of wall time on the lockstep graph)
SETTLE_S = 2.5          # [s]
EE_BOUND = 5e-3         # [m] max EE error for t >= SETTLE_S
TAU_MAX = 10.0
PERIOD_NS = 10_000_000


class Watcher(TestSideNode):
    """Test-side node: records states, commands, EE poses, ground truth, step info, diagnostics."""

    def __init__(self):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        from ffsm_interfaces import topics as tp
        super().__init__('graph_test_watcher')
        self.states: dict[int, object] = {}
        self.cmds: list = []
        self.ee: dict[int, np.ndarray] = {}
        self.truth: dict[int, np.ndarray] = {}
        self.info: list = []
        self.cmd_wall: list[float] = []
        self.state_wall: dict[int, float] = {}
        self.info_wall: list[float] = []
        self.diags: list = []
        from std_msgs.msg import Empty
        self.tp = tp
        deep = tp.qos(tp.QosSpec('reliable', 'volatile', 1000))    # no drop while the test is starved of CPU
        sub = self.node.create_subscription
        sub(JointState, tp.TOPIC_JOINT_STATES, self._on_state, deep)
        sub(JointState, tp.TOPIC_TORQUE_CMD, self._on_cmd, deep)
        sub(PoseStamped, tp.TOPIC_EE_POSE, self._on_ee, deep)
        sub(Float64MultiArray, tp.TOPIC_LEADER_TRUTH, self._on_truth, deep)
        sub(Float64MultiArray, tp.TOPIC_STEP_INFO, self._on_info, deep)
        sub(DiagnosticArray, tp.TOPIC_DIAGNOSTICS, self.diags.append, deep)
        self._empty = Empty
        self.pub_start = self.node.create_publisher(Empty, tp.TOPIC_START, tp.qos(tp.QOS_START))

    def _on_state(self, msg):
        from ffsm_interfaces.convert import stamp_to_ns
        k = stamp_to_ns(msg.header.stamp)
        if k not in self.states:
            self.states[k] = msg
            self.state_wall[k] = time.monotonic()

    def _on_cmd(self, msg):
        self.cmds.append(msg)
        self.cmd_wall.append(time.monotonic())

    def _on_info(self, msg):
        self.info.append(msg)
        self.info_wall.append(time.monotonic())

    def _on_ee(self, msg):
        from ffsm_interfaces.convert import stamp_to_ns
        self.ee[stamp_to_ns(msg.header.stamp)] = np.array([msg.pose.position.x, msg.pose.position.y])

    def _on_truth(self, msg):
        from ffsm_interfaces.convert import labelled_row
        row = labelled_row(msg)
        self.truth[int(round(row['t_s'] * 1e9))] = np.array([row['x_m'], row['y_m']])

    def open_run(self, timeout: float = 20.0) -> None:
        """Open a graph whose simulator holds tick 0 (``lockstep_start_topic``) once this watcher
        is matched to the simulator's and the controller's publishers, so it sees every tick."""
        tp = self.tp
        topics = (tp.TOPIC_JOINT_STATES, tp.TOPIC_TORQUE_CMD, tp.TOPIC_STEP_INFO, tp.TOPIC_LEADER_TRUTH)
        assert self.spin_until(lambda: all(self.node.count_publishers(t) > 0 for t in topics), timeout), \
            'the graph did not come up'
        self.spin_until(lambda: False, 0.3)            # let the matching settle on both sides
        self.pub_start.publish(self._empty())



def graph_spec(restart: RestartPolicy | None = None) -> GraphSpec:
    model = fm.default_model()
    theta0 = initial_configuration(model, (1.0, 0.0))[3:]        # EE on r(0), at rest
    return GraphSpec(name='lockstep_test', nodes=(
        NodeSpec('ffsm_sim', executable='ffsm_sim_node', parameters={
            'mode': 'lockstep', 'initial_theta': theta0.tolist(), 'tau_max': [TAU_MAX],
            'lockstep_wait_for': ['leader', 'obstacles'], 'markers_every': 0, 'diagnostics_period_s': 0.5,
            'lockstep_start_topic': '/ffsm/start',
            'input_publishers': ['/ffsm/start=graph_test_watcher']}),   # this test opens the run
        NodeSpec('virtual_leader', executable='virtual_leader_node', parameters={'use_sim_time': True}),
        NodeSpec('obstacle_node', executable='obstacle_node',
                 parameters={'use_sim_time': True, 'obstacles_yaml': '[]'}),
        NodeSpec('ffsm_nmpc', executable='ffsm_nmpc_node', parameters={
            'use_sim_time': True, 'tau_max': [TAU_MAX], 'diagnostics_period_s': 0.5},
            restart=restart or RestartPolicy()),
    ))


def test_lockstep_graph_tracks_the_circle(ros_domain):
    from ffsm_interfaces.convert import stamp_to_ns
    last = int(round(SIM_S * 1e9 / PERIOD_NS)) * PERIOD_NS
    w = Watcher()
    try:
        with Launcher(graph_spec(), domain=ros_domain, echo=False, grace_int=3.0) as graph:
            w.open_run()
            assert w.spin_until(lambda: len(w.states) > 0, 20.0), 'no state from the simulator'
            t0, k0 = time.monotonic(), len(w.states)
            ok = w.spin_until(lambda: last in w.states and last in w.ee, 45.0)
            wall = time.monotonic() - t0
            rate = (len(w.states) - k0) / wall
            graph.check()
            n_ticks = len(w.states)
            w.diags.clear()
            w.spin_until(lambda: any(d.status[0].name == 'ffsm_nmpc' for d in w.diags), 5.0)
            assert ok, (f'graph reached only t = {max(w.states, default=0) * 1e-9:.2f} s in {wall:.1f} s\n'
                        + '\n'.join(graph.output('ffsm_nmpc')[-20:]))
    finally:
        w.close()
    print(f'lockstep graph: {n_ticks} ticks, {rate:.1f} ticks/s of wall time after the first state')

    # every tick answered by commands stamped with its state's stamp; all finite and within limits
    cmd_stamps = {stamp_to_ns(c.header.stamp) for c in w.cmds}
    assert set(range(0, last, PERIOD_NS)) <= cmd_stamps
    assert cmd_stamps <= set(w.states)
    tau = np.array([list(c.effort) for c in w.cmds])
    assert tau.shape[1] == 2 and np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= TAU_MAX)
    assert all(list(c.name) == ['joint1', 'joint2'] for c in w.cmds)
    applied = np.array([list(w.states[t].effort) for t in sorted(w.states)])
    assert np.abs(applied).max() > 1.0                 # the controller really drove the arm

    # EE error against the ground truth (evaluation-only topic), matched by t_s
    common = sorted(set(w.ee) & set(w.truth))
    t = np.array(common) * 1e-9
    err = np.array([np.linalg.norm(w.ee[k] - w.truth[k]) for k in common])
    sel = t >= SETTLE_S - 1e-9
    assert sel.sum() >= 90, f'only {sel.sum()} matched samples after {SETTLE_S} s'
    print(f'EE error: max {err[~sel].max():.3e} m before {SETTLE_S} s, max {err[sel].max():.3e} m '
          f'after (bound {EE_BOUND} m)')
    assert err[sel].max() < EE_BOUND

    # the per-step records are labelled and complete; the diagnostics report no rejection
    from ffsm_interfaces.convert import labelled_row
    rows = [labelled_row(m) for m in w.info]
    assert rows and {'t_s', 'solve_ms', 'status', 'tau_1', 'tau_2'} <= set(rows[0])
    steps_ms = np.array([r['step_ms'] for r in rows])
    print(f'controller step (core) median {np.median(steps_ms):.2f} ms, max {steps_ms.max():.2f} ms')
    nmpc = [d.status[0] for d in w.diags if d.status[0].name == 'ffsm_nmpc']
    assert nmpc, 'no diagnostics from ffsm_nmpc'
    kv = {x.key: x.value for x in nmpc[-1].values}
    print('node timing [ms]:', {k: v for k, v in kv.items() if k.endswith(('_mean', '_max'))})
    assert all(v == '0' for k, v in kv.items() if k.startswith('rejected_')), kv
    assert kv['step_exceptions'] == '0' and kv['torque_non_finite'] == '0'


RESUME_PERIODS = 2      # a restarted controller tracks again (leader reference, no fallback) within this
                        # many periods of its first answered tick (measured: 1, the held tick is braked)


def test_restarted_controller_resumes_tracking_within_a_few_periods(ros_domain):
    """SIGKILL the controller at t ~ 2.6 s (settled); the launcher restarts it; the lockstep simulator
    holds tick k meanwhile (no command, re-sends). Counted from the first tick the new process
    answers: the number of periods until a step tracks the leader again (lambda_cf = 0, no
    fallback), and the EE error afterwards."""
    from ffsm_interfaces.convert import labelled_row, stamp_to_ns
    kill_at = 2_600_000_000
    w = Watcher()
    try:
        with Launcher(graph_spec(RestartPolicy('on-failure', 1, 0.2)), domain=ros_domain, echo=False,
                      grace_int=3.0) as graph:
            w.open_run()
            assert w.spin_until(lambda: kill_at in w.states, 45.0), 'graph too slow to reach the kill time'
            graph.send_signal('ffsm_nmpc', signal.SIGKILL)
            k_kill = max(w.states)
            end = k_kill + 60 * PERIOD_NS
            assert w.spin_until(lambda: end in w.states and end in w.ee, 40.0), \
                'no progress after the restart\n' + '\n'.join(graph.output('ffsm_nmpc')[-20:])
            kinds = [e.kind for e in graph.events if e.node == 'ffsm_nmpc']
            assert 'restarted' in kinds, kinds
    finally:
        w.close()
    # the tick the simulator held while no controller answered: the longest wall gap to the next state
    ks = sorted(w.state_wall)
    gaps = [(w.state_wall[b] - w.state_wall[a], a) for a, b in zip(ks, ks[1:]) if a >= k_kill - 10 * PERIOD_NS]
    gap, k_held = max(gaps)
    assert gap > 0.3, f'no stall seen ({gap:.2f} s)'
    # rows for ticks >= the held one come from the restarted process (the old one never answered it)
    by_t = {}
    for m in w.info:
        r = labelled_row(m)
        if r['t_s'] >= k_held * 1e-9 - 1e-6:
            by_t.setdefault(round(r['t_s'], 6), r)
    rows = [by_t[t] for t in sorted(by_t)]
    assert rows, 'no step_info from the restarted controller'
    t_first = rows[0]['t_s']
    resumed = next(r['t_s'] for r in rows if r['lambda_cf'] == 0.0 and r['fallback'] == 0.0)
    periods = int(round((resumed - t_first) / (PERIOD_NS * 1e-9)))
    common = sorted(k for k in set(w.ee) & set(w.truth) if k > k_kill)
    err = np.array([np.linalg.norm(w.ee[k] - w.truth[k]) for k in common])
    print(f'restart: tick t = {t_first:.2f} s held {gap:.2f} s wall (kill seen at tick {k_kill * 1e-9:.2f} s), '
          f'tracking again after {periods} period(s); max EE error over the next '
          f'{len(err)} ticks {err.max():.2e} m, last {err[-1]:.2e} m')
    assert periods <= RESUME_PERIODS
    cmds_after = [c for c in w.cmds if stamp_to_ns(c.header.stamp) >= k_held]
    tau = np.array([list(c.effort) for c in cmds_after])
    assert np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= TAU_MAX)
    assert err[-20:].max() < EE_BOUND
