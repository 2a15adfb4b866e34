"""Graph-level faults: kill a node of the running lockstep graph (SIGKILL), let the launcher restart it
(``RestartPolicy('on-failure')``), and measure what the controller does and how fast it recovers.

Each graph is built from a shipped scenario (``ffsm_graph.scenario_params.node_parameters``, the
same path as ``./ffsm run``) with the few changes a case needs, stated in the case. The test
watches the graph from outside (its own rclpy context on the test's domain) and asserts, in every
case: all ``/ffsm/torque_cmd`` efforts are finite and within ``tau_max``; the clearance between the
arm (from ``/ffsm/joint_states`` + ``/ffsm/base_odom``) and the *true* obstacle (the scenario's
motion evaluated at the state's stamp, not what the controller believed) stays >= ``d_uf`` where an
obstacle is present; the launcher reported the death and the restart; the recovery time is within
the stated bound. Figures are printed (``-s``) and copied into docs/reliability.md.

The fourth fault, the controller killed and restarted, is
``tests/test_graph_lockstep.py::test_restarted_controller_resumes_tracking_within_a_few_periods``
(not repeated here).

Lockstep and a dead input node: the simulator waits for the inputs in ``lockstep_wait_for`` before
it publishes a tick's state. With the dead node in that list the simulation clock simply stops
during the outage (the simulator re-sends the tick until the restarted node answers): no fault is
visible in simulated time. So each case removes the killed node from ``lockstep_wait_for``: the
simulation runs on through the outage, and the communication failure is real in simulated time
(its length in simulated time depends on how fast the graph runs during the restart: measured,
not fixed).
"""
from __future__ import annotations

import math
import signal
import time

import numpy as np
import pytest

from ffsm_graph.launcher import GraphSpec, Launcher, NodeSpec, RestartPolicy
from rosnode import TestSideNode

pytestmark = pytest.mark.ros

PERIOD_NS = 10_000_000
H = 0.01
EXECUTABLES = {'ffsm_sim': 'ffsm_sim_node', 'virtual_leader': 'virtual_leader_node',
               'obstacle_node': 'obstacle_node', 'ffsm_nmpc': 'ffsm_nmpc_node'}

# case 1: leader killed
MAX_PREDICTION_S = 0.5      # controller.max_prediction_horizon for the case [s]
LEADER_KILL_S = 1.0         # kill at this simulated time [s]
LEADER_OUTAGE_MAX_S = 6.0   # longer outages (a very slow restart) fail the case as inconclusive [s]
CF_CLEAR_PERIODS = 15       # lambda back to 0 within this many periods of the controller's first new pose
                            # (cf_clear_count 3 + the restarted leader's lag behind the free-running sim)
# the paper circle at half speed: after a brake of 2-4 s at omega = 1 rad/s the torque-limited
# catch-up takes > 8 s also in the pure closed loop (docs/reliability.md); at 0.5 rad/s 2.4-5.6 s
LEADER_CIRCLE = {'type': 'circle', 'center': [0.0, 0.0], 'radius': 1.0, 'omega': 0.5, 'phase': 0.0}
EE_BOUND = 0.01             # [m] EE error considered "tracking again"
EE_RECOVERY_FACTOR = 1.25   # graph recovery <= this x the pure closed loop's for the same CF window
EE_RECOVERY_SLACK_S = 0.5   # + this [s] (the torque-limited catch-up after a long brake is sensitive)

# case 2: obstacle node killed
OBSTACLE_KILL_S = 2.3       # before the encounter at T1 = 3.0 s
OBSTACLE_END_S = 3.8        # the encounter is over [s]

# case 3: simulator killed
SIM_KILL_S = 1.5
SIM_RUN2_S = 1.5            # simulated time observed after the restart [s]
RESUME_PERIODS = 3          # tracking (lambda 0, no fallback) within this many periods of the new t = 0


# ------------------------------------------------------------------------------------------ graph

def scenario(name: str, **sections):
    """A shipped scenario with some keys of some sections replaced, re-validated."""
    from ffsm_graph.scenario import load_scenario, resolve_scenario, scenario_from_dict
    scn = load_scenario(resolve_scenario(name))
    d = scn.to_dict()
    for sec, values in sections.items():
        d[sec].update(values)
    return scenario_from_dict(d, source=scn.source, base_dir=scn.base_dir)


def graph_spec(scn, restart: dict[str, RestartPolicy], wait_for: list[str] | None = None) -> GraphSpec:
    from ffsm_graph.scenario_params import node_parameters
    params = node_parameters(scn)
    if wait_for is not None:            # after node_parameters: it drops 'obstacles' when there are none
        params['ffsm_sim']['lockstep_wait_for'] = list(wait_for)
    # paced at real time: the kill / restart cases are written for wall-clock restarts (seconds)
    # against simulated outages of the same length; unpaced, the graph runs 2x and more
    params['ffsm_sim'].update({'markers_every': 0, 'diagnostics_period_s': 0.5, 'lockstep_max_speed': 1.0})
    params['ffsm_nmpc'].update({'diagnostics_period_s': 0.25, 'publish_predicted_path': False})
    nodes = tuple(NodeSpec(name, executable=exe, parameters=params[name],
                           restart=restart.get(name, RestartPolicy()))
                  for name, exe in EXECUTABLES.items())
    return GraphSpec(nodes, name=f'faults_{scn.name}')


class Watcher(TestSideNode):
    """Test-side node. Every record is ``(wall, run, stamp_ns, payload)`` in arrival order; ``run``
    counts the times the topic's stamps went back by more than 0.5 s (a restarted simulator)."""

    def __init__(self, n: int = 2):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        from ffsm_interfaces import topics as tp
        super().__init__('fault_test_watcher', take_loop=True, start_parameter_services=False)
        self.names = tp.joint_names(n)
        self.rec: dict[str, list] = {k: [] for k in ('state', 'odom', 'ee', 'cmd', 'info', 'pose', 'truth', 'diag')}
        self._max: dict[str, int] = {}
        self._run: dict[str, int] = {}
        sub = self.node.create_subscription
        sub(JointState, tp.TOPIC_JOINT_STATES, self._on_state, tp.qos(tp.QOS_STATE))
        sub(Odometry, tp.TOPIC_BASE_ODOM, self._on_odom, tp.qos(tp.QOS_STATE))
        sub(PoseStamped, tp.TOPIC_EE_POSE, self._on_ee, tp.qos(tp.QOS_STATE))
        sub(JointState, tp.TOPIC_TORQUE_CMD, self._on_cmd, tp.qos(tp.QOS_STATE))
        sub(Float64MultiArray, tp.TOPIC_STEP_INFO, self._on_info, tp.qos(tp.QOS_LOG))
        sub(PoseStamped, tp.TOPIC_LEADER_POSE, self._on_pose, tp.qos(tp.QOS_STATE))
        sub(Float64MultiArray, tp.TOPIC_LEADER_TRUTH, self._on_truth, tp.qos(tp.QOS_LOG))
        sub(DiagnosticArray, tp.TOPIC_DIAGNOSTICS, self._on_diag, tp.qos(tp.QOS_STATE))

    def _add(self, topic: str, stamp_ns: int, payload) -> None:
        top = self._max.get(topic, -1)
        if stamp_ns < top - 500_000_000:
            self._run[topic] = self._run.get(topic, 0) + 1
            top = -1
        self._max[topic] = max(top, stamp_ns)
        self.rec[topic].append((time.monotonic(), self._run.get(topic, 0), stamp_ns, payload))

    def _on_state(self, msg):
        from ffsm_interfaces.convert import joint_state_arrays, stamp_to_ns
        pos, vel, eff = joint_state_arrays(msg, self.names)
        self._add('state', stamp_to_ns(msg.header.stamp), (pos, vel, eff))

    def _on_odom(self, msg):
        from ffsm_interfaces.convert import odometry_to_base, stamp_to_ns
        self._add('odom', stamp_to_ns(msg.header.stamp), odometry_to_base(msg)[0])

    def _on_ee(self, msg):
        from ffsm_interfaces.convert import stamp_to_ns
        self._add('ee', stamp_to_ns(msg.header.stamp), np.array([msg.pose.position.x, msg.pose.position.y]))

    def _on_cmd(self, msg):
        from ffsm_interfaces.convert import stamp_to_ns
        self._add('cmd', stamp_to_ns(msg.header.stamp), (list(msg.name), np.array(msg.effort, float)))

    def _on_info(self, msg):
        from ffsm_interfaces.convert import labelled_row
        row = labelled_row(msg)
        self._add('info', int(round(row['t_s'] * 1e9)), row)

    def _on_pose(self, msg):
        from ffsm_interfaces.convert import stamp_to_ns
        self._add('pose', stamp_to_ns(msg.header.stamp), None)

    def _on_truth(self, msg):
        from ffsm_interfaces.convert import labelled_row
        row = labelled_row(msg)
        self._add('truth', int(round(row['t_s'] * 1e9)), np.array([row['x_m'], row['y_m']]))

    def _on_diag(self, msg):
        for st in msg.status:
            if st.name == 'ffsm_nmpc':
                self.rec['diag'].append((time.monotonic(), 0, 0, {kv.key: kv.value for kv in st.values}))

    # ---- queries
    def stamps(self, topic: str, run: int | None = None) -> list[int]:
        return [s for _, r, s, _ in self.rec[topic] if run is None or r == run]

    def newest(self, topic: str, run: int = 0) -> int:
        return max(self.stamps(topic, run), default=-1)

    def by_stamp(self, topic: str, run: int = 0) -> dict[int, object]:
        out = {}
        for _, r, s, p in self.rec[topic]:
            if r == run:
                out.setdefault(s, p)
        return out


# --------------------------------------------------------------------------------------- checks

def check_torques(w: Watcher, tau_max: float) -> float:
    """Every command names joint1..N, is finite and within the limit; returns max |tau|."""
    assert w.rec['cmd'], 'no torque command seen'
    for _, _, stamp, (names, eff) in w.rec['cmd']:
        assert names == w.names, (stamp, names)
        assert eff.shape == (len(w.names),) and np.all(np.isfinite(eff)), (stamp, eff)
        assert np.all(np.abs(eff) <= tau_max), (stamp, eff)
    return max(float(np.abs(e).max()) for _, _, _, (_, e) in w.rec['cmd'])


def arm_configurations(w: Watcher, run: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(stamps [s] (S,), q (S, 3+n)) from the joint states and the odometry of the same stamp."""
    states, odom = w.by_stamp('state', run), w.by_stamp('odom', run)
    ks = sorted(set(states) & set(odom))
    q = np.array([np.concatenate([odom[k], states[k][0]]) for k in ks])
    return np.array(ks) * 1e-9, q


def true_clearances(scn, t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Clearance [m] between the arm (base + links) and the scenario's obstacles at their true
    position at each t (inf without obstacles)."""
    from ffsm_model.model import model_from_dict
    from ffsm_model.clearance import true_clearance
    from obstacle_node.motions import obstacle_states, obstacles_from_list
    model = model_from_dict(scn.model)
    obs = obstacles_from_list(scn.obstacles)
    return np.array([true_clearance(model, qi, obstacle_states(obs, ti)[0]) for ti, qi in zip(t, q)])


def ee_errors(w: Watcher, run: int = 0) -> tuple[np.ndarray, np.ndarray]:
    ee, truth = w.by_stamp('ee', run), w.by_stamp('truth', run)
    ks = sorted(set(ee) & set(truth))
    return np.array(ks) * 1e-9, np.array([np.linalg.norm(ee[k] - truth[k]) for k in ks])


def info_rows(w: Watcher, run: int = 0) -> list[dict]:
    return [w.by_stamp('info', run)[k] for k in sorted(w.by_stamp('info', run))]


def last_diag(w: Watcher, after_wall: float = -math.inf) -> dict[str, str]:
    rows = [d for wall, _, _, d in w.rec['diag'] if wall >= after_wall]
    assert rows, 'no diagnostics from ffsm_nmpc'
    return rows[-1]


def recovery_time(t: np.ndarray, err: np.ndarray, t_from: float, bound: float) -> float:
    """Time after ``t_from`` [s] from which ``err`` stays below ``bound`` to the end of the data."""
    sel = t >= t_from - 1e-9
    if err[sel][-1] >= bound:
        return math.inf                                  # not (yet) recovered at the end of the data
    above = np.where(sel & (err >= bound))[0]
    return 0.0 if len(above) == 0 else float(t[above[-1]] + H - t_from)


def node_events(graph, name: str) -> list[str]:
    return [e.kind for e in graph.events if e.node == name]


def wait_restarted(w: Watcher, graph, name: str, timeout: float = 30.0) -> None:
    assert w.spin_until(lambda: 'restarted' in node_events(graph, name), timeout), \
        f'{name} not restarted: {node_events(graph, name)}'


# ------------------------------------------------------------------------------------------ cases

def test_leader_killed_cf_predictor_brake_then_tracking_resumes(ros_domain):
    """SIGKILL the leader at t = 1 s; the launcher restarts it at once (delay 0). The simulator
    waits for the obstacle node only (an empty obstacle list is still published every tick), so
    the simulation runs through the outage. Expected: CF (lambda 1, the configured predictor) from
    cf_timeout after the last pose; brake once the outage exceeds max_prediction_horizon (0.5 s
    here), counted per step by the node and visible as the arm coming to rest; when the restarted
    leader's poses reach the controller, lambda back to 0 within CF_CLEAR_PERIODS periods and the
    EE back within EE_BOUND of the reference no later than the pure closed loop with the same CF
    window (x EE_RECOVERY_FACTOR + EE_RECOVERY_SLACK_S)."""
    from ffsm_interfaces.step_info import PREDICTOR_CODES
    scn = scenario('paper_no_obstacle', leader={'dropouts': {'windows': []}, 'trajectory': LEADER_CIRCLE},
                   controller={'max_prediction_horizon': MAX_PREDICTION_S})
    tau_max = float(scn.controller['tau_max'][0])
    spec = graph_spec(scn, {'virtual_leader': RestartPolicy('on-failure', 1, 0.0)}, wait_for=['obstacles'])
    kill_ns = int(round(LEADER_KILL_S * 1e9))
    w = Watcher()
    try:
        with Launcher(spec, domain=ros_domain, echo=False, grace_int=3.0) as graph:
            assert w.spin_until(lambda: w.newest('state') >= kill_ns and w.rec['diag'], 45.0), \
                'graph too slow to reach the kill time'
            diag_before = last_diag(w)
            graph.send_signal('virtual_leader', signal.SIGKILL)
            wall_kill = time.monotonic()
            wait_restarted(w, graph, 'virtual_leader')
            wall_restart = time.monotonic()
            assert w.spin_until(lambda: any(wall > wall_restart for wall, *_ in w.rec['pose']), 30.0), \
                'no pose from the restarted leader\n' + '\n'.join(graph.output('virtual_leader')[-10:])
            wall_back = time.monotonic()
            t_last, t_back = _pose_gap(w)
            # how long to watch: the pure closed loop recovers 3.4-3.7 s after short and long
            # outages alike (the arm, braked to rest, catches up with the circle at omega 0.5), and
            # the graph may take EE_RECOVERY_FACTOR x that + EE_RECOVERY_SLACK_S after the controller
            # hears the leader (up to ~0.3 s after this test does): the window covers all of it.
            # 1.8 x the outage + 1.5 s did not after short outages, and a graph recovering within
            # the bound failed as "not recovered by the end of the data" ((inf, 3.62)). The pure
            # loop is not run here: the watcher must keep spinning (keep_last queues)
            end_ns = int(round((t_back + max(2.2 * (t_back - t_last), 4.0) + 2.0) * 1e9))
            assert w.spin_until(lambda: w.newest('state') >= end_ns and w.newest('ee') >= end_ns, 60.0)
            w.spin_for(0.6)                              # a diagnostics report after the end
            graph.check()
            kinds = node_events(graph, 'virtual_leader')
    finally:
        w.close()
    assert 'restarting' in kinds and 'restarted' in kinds, kinds
    outage = t_back - t_last
    assert outage > MAX_PREDICTION_S + 0.1, f'outage {outage:.2f} s too short to reach the brake mode'
    assert outage <= LEADER_OUTAGE_MAX_S, f'outage {outage:.2f} s: too slow a restart for this case'
    rows = info_rows(w)
    ticks = [int(round(r['t_s'] / H)) for r in rows if r['t_s'] >= t_last - 1e-6]
    assert ticks == list(range(ticks[0], ticks[0] + len(ticks))), 'step_info rows lost by the watcher'
    # brake beyond the horizon, one count per step (brake_steps), until the controller hears the
    # leader again. The restarted participant is matched by the controller and by this test at
    # different moments, so the controller's first new pose is taken from its own count: the brake
    # run starts at the first step with t - t_last > max_prediction_horizon.
    diag = last_diag(w)
    braked = int(diag['brake_steps']) - int(diag_before['brake_steps'])
    braked_rows = [r for r in rows if r['t_s'] - t_last > MAX_PREDICTION_S + 1e-6]
    assert 0 < braked < len(braked_rows), (braked, len(braked_rows))
    t_heard = braked_rows[braked]['t_s']                # the first step not braked
    lag = int(round((t_heard - t_back) / H))
    # CF declared for the whole outage, the configured predictor while it is within the horizon
    cf_timeout = float(scn.controller['cf_timeout'])
    during = [r for r in rows if t_last + cf_timeout + 1e-6 < r['t_s'] < t_heard - 1e-6]
    bad = [(round(r['t_s'], 2), r['lambda_cf']) for r in during if r['lambda_cf'] != 1.0]
    assert not bad, (t_last, t_back, t_heard, bad[:10], len(bad), len(during))
    t_cf = min(r['t_s'] for r in during)
    assert t_cf <= t_last + cf_timeout + 2 * H
    predicted = [r for r in during if r['t_s'] - t_last <= MAX_PREDICTION_S - 1e-6]
    # the last received preview first (it covers the first preview_n periods of the outage), while
    # the whole horizon lies inside it; the configured predictor beyond (ReferenceTracker._reference)
    preview_end = t_last + int(scn.leader['preview_n']) * H
    horizon_s = int(scn.controller['Np']) * H
    assert predicted
    for r in predicted:
        inside = r['t_s'] + horizon_s <= preview_end - H / 2
        beyond = r['t_s'] + horizon_s > preview_end + 1.5 * H
        want = {PREDICTOR_CODES['preview']} if inside else {PREDICTOR_CODES[scn.controller['predictor']]} \
            if beyond else {PREDICTOR_CODES['preview'], PREDICTOR_CODES[scn.controller['predictor']]}
        assert r['predictor'] in want, (r['t_s'], t_last, preview_end, r['predictor'], want)
    states = w.by_stamp('state')
    k_start = min(k for k in states if k > (t_last + MAX_PREDICTION_S) * 1e9)
    k_end = max(k for k in states if k < t_heard * 1e9 - 1)
    speed_start = float(np.abs(states[k_start][1]).max())
    speed_end = float(np.abs(states[k_end][1]).max())
    assert speed_end < 0.1 * speed_start, (speed_start, speed_end)      # the arm came to rest
    # tracking again: lambda 0 within a few periods of the controller's first new pose
    t_track = next(r['t_s'] for r in rows if r['t_s'] >= t_heard - 1e-6 and r['lambda_cf'] == 0.0)
    periods = int(round((t_track - t_heard) / H))
    # EE error: the graph against the pure closed loop with the controller's CF window
    t, err = ee_errors(w)
    rec_s = recovery_time(t, err, t_heard, EE_BOUND)
    ref_log, ref_rec = pure_recovery(scn, t_last, t_heard)
    peak = float(err[t >= t_last].max())
    tau_peak = check_torques(w, tau_max)
    print(f'\nleader: last pose t = {t_last:.2f} s, killed; restarted leader heard by this test at {t_back:.2f} s '
          f'and by the controller at {t_heard:.2f} s ({lag} periods later): outage {t_heard - t_last:.2f} s sim, '
          f'{wall_back - wall_kill:.1f} s wall; CF (lambda 1) from {t_cf:.2f} s; {braked} braked steps from '
          f't_last + {MAX_PREDICTION_S} s; joint speed {speed_start:.3f} -> {speed_end:.4f} rad/s; lambda 0 '
          f'{periods} period(s) after the first new pose; peak EE error {peak:.3f} m, < {EE_BOUND} m for good '
          f'{rec_s:.2f} s after the leader is back (pure closed loop, same window: peak '
          f'{ref_log.err[ref_log.t >= t_last].max():.3f} m, {ref_rec:.2f} s); max |tau| {tau_peak:.3f} N m')
    assert periods <= CF_CLEAR_PERIODS, periods
    allowed = EE_RECOVERY_FACTOR * ref_rec + EE_RECOVERY_SLACK_S
    assert math.isfinite(rec_s) or t[-1] >= t_heard + allowed, \
        f'inconclusive: the watch ended {t[-1] - t_heard:.2f} s after the leader was heard, before the allowed {allowed:.2f} s'
    assert math.isfinite(ref_rec) and rec_s <= allowed, (rec_s, ref_rec)
    assert diag['step_exceptions'] == '0' and diag['torque_non_finite'] == '0'


def pure_recovery(scn, t_last: float, t_back: float):
    """The pure closed loop (``closed_loop.run_closed_loop``: same model, controller configuration,
    initial state and plant substeps, no ROS) with the leader silent for t_last < t < t_back; returns
    (log, time after t_back from which its EE error stays below EE_BOUND [s])."""
    from ffsm_graph.scenario_params import node_parameters
    from ffsm_model import model as fm
    from ffsm_eval.closed_loop import run_closed_loop
    from virtual_leader.trajectories import trajectory_from_dict
    from ffsm_nmpc_node.config import config_from_dict
    model = fm.model_from_dict(scn.model)
    cfg = config_from_dict(dict(scn.controller))
    sim = node_parameters(scn)['ffsm_sim']
    theta, theta_dot = np.array(sim['initial_theta']), np.array(sim['initial_theta_dot'])
    q0 = fm.configuration_at_rest(model, theta, sim['initial_psi0'])
    qd0 = np.concatenate([fm.base_velocity(model, q0, theta_dot), theta_dot])
    traj = trajectory_from_dict(scn.leader['trajectory'], 'leader.trajectory')
    log = run_closed_loop(model, cfg, t_back + 8.0, reference=lambda t: np.asarray(traj.position(t), float),
                          q0=q0, qd0=qd0,
                          substeps=int(sim['substeps']),
                          link_up=lambda t: not (t_last + 1e-6 < t < t_back - 1e-6))
    return log, recovery_time(log.t, log.err, t_back, EE_BOUND)


def _pose_gap(w: Watcher) -> tuple[float, float]:
    """(last pose stamp before the outage, first after) [s]: the largest gap in the pose stamps."""
    s = sorted(set(w.stamps('pose')))
    gap, a, b = max((b - a, a, b) for a, b in zip(s, s[1:]))
    return a * 1e-9, b * 1e-9


def test_obstacle_node_killed_last_obstacle_kept_with_growing_margin(ros_domain):
    """SIGKILL the obstacle node at t = 2.3 s, shortly before the obstacle meets the path
    (T1 = 3.0 s); restarted 0.5 s (wall) later. The simulator waits for the leader only. Expected:
    the controller keeps the last obstacle, extrapolated at constant velocity with a radius growing
    by obstacle_margin_rate beyond obstacle_timeout (``obstacles.py``), so the obstacle is never
    forgotten; the true clearance (the scenario's motion at every state stamp, also during the
    outage) stays >= d_uf; torques within the limits."""
    scn = scenario('paper_no_cf', sim={'lockstep_wait_for': ['leader']})
    tau_max = float(scn.controller['tau_max'][0])
    d_uf = float(scn.controller['d_uf'])
    spec = graph_spec(scn, {'obstacle_node': RestartPolicy('on-failure', 1, 0.5)})
    kill_ns = int(round(OBSTACLE_KILL_S * 1e9))
    end_ns = int(round(OBSTACLE_END_S * 1e9))
    w = Watcher()
    from sensor_msgs.msg import PointCloud2

    from ffsm_interfaces import topics as tp
    cloud_stamps: list[int] = []
    w.node.create_subscription(PointCloud2, tp.TOPIC_OBSTACLES,
                               lambda m: cloud_stamps.append(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec),
                               tp.qos(tp.QOS_STATE))
    try:
        with Launcher(spec, domain=ros_domain, echo=False, grace_int=3.0) as graph:
            assert w.spin_until(lambda: w.newest('state') >= kill_ns, 45.0), 'graph too slow to reach the kill time'
            graph.send_signal('obstacle_node', signal.SIGKILL)
            wait_restarted(w, graph, 'obstacle_node')
            # the simulator does not wait for the obstacles: under load the restarted process can
            # come up after end_ns (its start is seconds of wall time), so wait for its states too
            assert w.spin_until(lambda: w.newest('state') >= end_ns and w.newest('odom') >= end_ns
                                and max(cloud_stamps, default=0) > kill_ns + 0.2e9, 60.0), \
                'no obstacle state from the restarted node'
            w.spin_for(0.4)
            graph.check()
            kinds = node_events(graph, 'obstacle_node')
    finally:
        w.close()
    assert 'restarting' in kinds and 'restarted' in kinds, kinds
    s = sorted(set(cloud_stamps))
    gaps = [(b - a, a, b) for a, b in zip(s, s[1:])]
    gap, a, b = max(gaps)
    t_last, t_back = a * 1e-9, b * 1e-9
    assert gap > 0.2e9, f'no outage of the obstacle states seen ({gap * 1e-9:.2f} s)'
    rows = info_rows(w)
    during = [r for r in rows if t_last < r['t_s'] < t_back]
    assert during
    # the obstacle is kept: the controller's predicted clearance is never inf (= no obstacle); it is
    # nan only on fallback steps (no QP solution to predict with)
    kept = [r['min_pred_clearance_m'] for r in during]
    assert not any(math.isinf(v) for v in kept), kept
    assert all(math.isfinite(r['min_pred_clearance_m']) for r in during if r['fallback'] == 0.0), kept
    t, q = arm_configurations(w)
    cl = true_clearances(scn, t, q)
    out = (t > t_last) & (t < t_back)
    margin_end = float(scn.controller['obstacle_margin_rate']) * max(0.0, t_back - t_last
                                                                      - float(scn.controller['obstacle_timeout']))
    tau_peak = check_torques(w, tau_max)
    diag = last_diag(w)
    print(f'\nobstacle states missing from t = {t_last:.2f} to {t_back:.2f} s ({t_back - t_last:.2f} s sim; '
          f'margin grew to {margin_end:.3f} m); true clearance min {cl.min():.3f} m overall '
          f'(at t = {t[np.argmin(cl)]:.2f} s), {cl[out].min():.3f} m during the outage (d_uf {d_uf} m); '
          f'{sum(r["active_dampers"] > 0 for r in during)} of {len(during)} outage steps with active dampers; '
          f'max |tau| {tau_peak:.3f} N m; step_exceptions {diag["step_exceptions"]}')
    assert t.max() >= OBSTACLE_END_S - 1e-9 and np.any(out)
    assert cl.min() >= d_uf, cl.min()
    assert diag['step_exceptions'] == '0' and diag['torque_non_finite'] == '0'


def test_simulator_killed_commands_stop_then_resume_after_time_reset(ros_domain):
    """SIGKILL the simulator at t = 1.5 s; restarted 0.5 s (wall) later, it starts a new run at
    t = 0 (initial state of the scenario). Expected: no torque command while no state arrives;
    the controller detects the time reset (``time_resets`` 1), answers the new t = 0 and tracks
    (lambda 0, no fallback) within RESUME_PERIODS periods; no step exception; the new run tracks
    as the first one did."""
    scn = scenario('paper_no_cf')
    tau_max = float(scn.controller['tau_max'][0])
    d_uf = float(scn.controller['d_uf'])
    spec = graph_spec(scn, {'ffsm_sim': RestartPolicy('on-failure', 1, 0.5)})
    kill_ns = int(round(SIM_KILL_S * 1e9))
    end_ns = int(round(SIM_RUN2_S * 1e9))
    w = Watcher()
    try:
        with Launcher(spec, domain=ros_domain, echo=False, grace_int=3.0) as graph:
            assert w.spin_until(lambda: w.newest('state') >= kill_ns, 45.0), 'graph too slow to reach the kill time'
            graph.send_signal('ffsm_sim', signal.SIGKILL)
            wall_kill = time.monotonic()
            wait_restarted(w, graph, 'ffsm_sim')
            assert w.spin_until(lambda: w.newest('state', 1) >= end_ns and w.newest('ee', 1) >= end_ns, 60.0), \
                'no progress after the simulator restart\n' + '\n'.join(
                    graph.output('ffsm_nmpc')[-10:] + graph.output('ffsm_sim')[-10:]
                    + graph.output('virtual_leader')[-5:]) + f'\n{w.rec["diag"][-1:]}\n' + str(
                    [(r, s) for _, r, s, _ in w.rec['state'][-5:]])
            w.spin_for(0.6)
            graph.check()
            kinds = node_events(graph, 'ffsm_sim')
    finally:
        w.close()
    assert 'restarting' in kinds and 'restarted' in kinds, kinds
    first_new = min(wall for wall, r, _, _ in w.rec['state'] if r == 1)
    last_old = max(s for _, r, s, _ in w.rec['state'] if r == 0)
    # no command while no state arrives (the one in flight at the kill aside: stamped <= the last state)
    silent = [(wall, s) for wall, _, s, _ in w.rec['cmd'] if wall_kill + 0.05 < wall < first_new]
    assert all(s <= last_old for _, s in silent), silent
    assert not [x for x in silent if x[0] > wall_kill + 0.3], silent
    assert all(s <= last_old for wall, r, s, _ in w.rec['cmd'] if wall < first_new)
    # the new run: t = 0 answered, tracking again within a few periods
    cmd1 = sorted(set(w.stamps('cmd', 1)))
    states1 = sorted(w.by_stamp('state', 1))
    assert cmd1 and cmd1[0] == 0 and states1[0] == 0, (cmd1[:3], states1[:3])
    assert set(states1[:-1]) <= set(cmd1)              # every tick of the new run answered
    rows1 = info_rows(w, 1)
    t_track = next(r['t_s'] for r in rows1 if r['lambda_cf'] == 0.0 and r['fallback'] == 0.0)
    periods = int(round(t_track / H))
    t0, err0 = ee_errors(w, 0)
    t1, err1 = ee_errors(w, 1)
    t, q = arm_configurations(w, 1)
    cl = true_clearances(scn, t, q)
    tau_peak = check_torques(w, tau_max)
    diag = last_diag(w)
    print(f'\nsimulator killed at t = {last_old * 1e-9:.2f} s; silent {first_new - wall_kill:.2f} s wall with '
          f'{len(silent)} command(s) after the kill (stamped <= the last state); new run from t = 0: first '
          f'command for t = 0, tracking after {periods} period(s); time_resets {diag["time_resets"]}, '
          f'step_exceptions {diag["step_exceptions"]}; max EE error {err0.max():.2e} m (run 1) / '
          f'{err1.max():.2e} m (run 2, {len(err1)} ticks); min clearance {cl.min():.3f} m; max |tau| {tau_peak:.3f} N m')
    assert periods <= RESUME_PERIODS, periods
    assert diag['time_resets'] == '1', diag['time_resets']
    assert diag['step_exceptions'] == '0' and diag['torque_non_finite'] == '0'
    # the same stretch of the reference as run 1 (the later part of run 2 nears the obstacle)
    same = t1 <= t0.max() + 1e-9
    assert len(err1) >= 100 and err1[same].max() < max(5e-3, 2 * err0.max()), (err0.max(), err1[same].max())
    assert cl.min() >= d_uf
