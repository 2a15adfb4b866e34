"""``./ffsm run SCENARIO --out DIR``: start the graph with the recorder, show progress, stop, evaluate.

    ./ffsm run ros2_ws/scenarios/paper.yaml --out runs/paper [--mode lockstep|realtime]
               [--duration S] [--domain N] [--no-eval] [--discovery-range LOCALHOST|SUBNET]

What lands in DIR: ``scenario.yaml`` (the canonical, validated scenario that ran), ``bag/`` (rosbag2,
MCAP storage), ``logs/<node>.log``, and after evaluation ``metrics.json``, ``report.md`` and
``plots/*.png``. Exit code: 0 on success, 1 when a node died or the run did not complete, 2 on a bad
scenario or output directory.

What the run reports is what the simulator did: progress from the simulator's own joint states, and
at the end its tick count and time from its ``/diagnostics``; the monitor accepts both only from the
``ffsm_sim`` node (publisher check, ``ffsm_interfaces.admission``), so a stray or hostile publisher on the
domain cannot make a run look complete. A lockstep run completed when the simulator reports a time
>= the duration.
"""
from __future__ import annotations

import argparse
import math
import os
import shutil
import struct
import sys
import threading
import time
from pathlib import Path
from typing import Any

from ffsm_interfaces import topics as T
from ffsm_graph.cpu_budget import CpuBudget
from ffsm_graph.scenario import Scenario, load_scenario, resolve_scenario
from ffsm_model.errors import ConfigError

__all__ = ['add_arguments', 'main', 'run_scenario', 'RunResult', 'check_output_dir', 'build_graph']

NODE_SIM, NODE_LEADER, NODE_OBSTACLES, NODE_NMPC, NODE_RECORDER = (
    'ffsm_sim', 'virtual_leader', 'obstacle_node', 'ffsm_nmpc', 'ffsm_recorder')



def bridge_node_spec(model_params: dict[str, Any], port: int, host: str = '127.0.0.1'):
    """The launcher's NodeSpec of the Foxglove bridge (``ffsm_recorder.foxglove_bridge``; imported
    only with ``--foxglove``) for a graph whose plant has ``model_params``."""
    from ffsm_graph.launcher import NodeSpec
    from ffsm_recorder.foxglove_bridge import MODEL_SPECS, NODE_NAME
    params = {k: v for k, v in model_params.items() if k in {s.name for s in MODEL_SPECS}}
    params.update({'host': host, 'port': int(port), 'use_sim_time': False})
    return NodeSpec(NODE_NAME, executable='ffsm_foxglove_bridge', parameters=params, required=False)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('scenario', help='scenario YAML file, or the name of a shipped one (paper, paper_no_cf, ...)')
    p.add_argument('--out', required=True, help='output directory (created; must be empty or absent)')
    p.add_argument('--mode', choices=('lockstep', 'realtime'), help='override run.mode')
    p.add_argument('--duration', type=float, help='override run.duration_s [s of simulated time]')
    p.add_argument('--domain', type=int, help='ROS_DOMAIN_ID (default: a free one, leased for the run)')
    p.add_argument('--discovery-range', default='LOCALHOST', choices=('LOCALHOST', 'SUBNET'),
                   help='DDS discovery range; SUBNET lets other hosts see the graph (explicit opt-in)')
    p.add_argument('--no-eval', action='store_true', help='record only, skip the evaluation')
    p.add_argument('--force', action='store_true', help='allow a non-empty output directory (its bag/ is replaced)')
    p.add_argument('--quiet', action='store_true', help="do not echo the nodes' log lines")
    p.add_argument('--rt', action='store_true',
                   help='real-time scheduling for the simulator and the controller: SCHED_FIFO (priority '
                        '10) and one CPU each (pinned), when this process may set them (CAP_SYS_NICE or ulimit -r); '
                        'says so clearly when not permitted (ffsm_graph.rt_sched)')
    p.add_argument('--foxglove', nargs='?', type=int, const=8765, default=None, metavar='PORT',
                   help='live view: serve the run over the Foxglove WebSocket protocol on ws://127.0.0.1:PORT '
                        '(default 8765; ffsm_recorder.foxglove_bridge)')


class RunResult(dict):
    """``{'code', 'out_dir', 'bag_dir', 'sim_time_s', 'wall_s', 'metrics' (or None), 'sim_tick',
    'cpu_ms_per_tick' (per node process and total, from the run's start to its end; ffsm_graph.cpu_budget),
    'rt' (the --rt report lines, or None)}``."""


def run_pids(launcher) -> dict[str, int | None]:
    """pid of every node process of the run, and of this process (the launcher and the run monitor)."""
    pids: dict[str, int | None] = {name: launcher.pid(name) for name in
                                   (NODE_SIM, NODE_LEADER, NODE_OBSTACLES, NODE_NMPC, NODE_RECORDER)
                                   if name in launcher._procs}
    pids['run monitor'] = os.getpid()
    return pids


def check_output_dir(out: Path, force: bool = False) -> None:
    """Fail early (ConfigError naming --out) if ``out`` cannot hold a run."""
    if out.exists() and not out.is_dir():
        raise ConfigError('--out', f'{out} exists and is not a directory')
    if out.exists() and any(out.iterdir()) and not force:
        raise ConfigError('--out', f'{out} is not empty (use --force to reuse it)')
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / '.ffsm-write-probe'
        probe.write_bytes(b'x' * 4096)
        probe.unlink()
    except OSError as exc:
        raise ConfigError('--out', f'{out} is not writable: {exc.strerror or exc}') from None
    free = shutil.disk_usage(out).free
    if free < 50 * 1024 * 1024:
        raise ConfigError('--out', f'only {free // (1024 * 1024)} MiB free on the file system of {out}; '
                          'a run needs at least 50 MiB')


#: realtime: the leader and the obstacle node tick this fraction of the control period after the
#: simulator (their messages are stamped when they are made, so nothing else changes)
REALTIME_PHASE = 0.5


def build_graph(scn: Scenario, bag_dir: Path):
    """The GraphSpec of a scenario: simulator, leader, obstacles, controller, recorder."""
    from ffsm_graph.launcher import GraphSpec, NodeSpec
    from ffsm_graph.scenario_params import node_parameters
    params = node_parameters(scn)
    rec = params.pop(NODE_RECORDER)
    rec['out'] = str(bag_dir)
    if scn.run['mode'] == 'lockstep':
        # the run is opened (tick 0) only once the recorder is subscribed to every topic, and the
        # simulator holds the tick at the end of the duration: the bag holds the whole run, the same
        # ticks every time
        params[NODE_SIM]['lockstep_start_topic'] = T.TOPIC_START
        params[NODE_SIM]['lockstep_stop_at_s'] = float(scn.run['duration_s'])
    else:
        # the common start (ffsm_interfaces.startgate): simulator, leader and obstacle node hold their
        # first tick until the run is opened, then all start at the same wall instant; the leader and
        # the obstacle node tick half a period after it, between the simulator's states
        for name in (NODE_SIM, NODE_LEADER, NODE_OBSTACLES):
            params[name]['realtime_start_topic'] = T.TOPIC_START_AT
        for name in (NODE_LEADER, NODE_OBSTACLES):
            params[name]['realtime_phase_s'] = REALTIME_PHASE * float(scn.run['period_s'])
    # off the control path (the leader's and the obstacles' ticks are made ahead or between the
    # states, the recorder only listens): at a higher niceness they never delay the simulator or
    # the controller on a busy machine (docs/performance.md)
    bg = int(scn.run['background_nice'])
    nodes = [
        NodeSpec(NODE_SIM, executable='ffsm_sim_node', parameters=params[NODE_SIM]),
        NodeSpec(NODE_LEADER, executable='virtual_leader_node', parameters=params[NODE_LEADER], nice=bg),
        NodeSpec(NODE_OBSTACLES, executable='obstacle_node', parameters=params[NODE_OBSTACLES], nice=bg),
        NodeSpec(NODE_NMPC, executable='ffsm_nmpc_node', parameters=params[NODE_NMPC]),
    ]
    recorder = NodeSpec(NODE_RECORDER, executable='ffsm_recorder', parameters=rec, nice=bg)
    return GraphSpec(tuple(nodes), name=scn.name), recorder


class _Progress:
    """Watches the graph from this process: sim time, live tracking error."""

    def __init__(self, domain_env: dict[str, str], period_s: float = 0.01) -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from geometry_msgs.msg import PoseStamped
        from std_msgs.msg import Float64MultiArray
        self._rclpy = rclpy
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=int(domain_env['ROS_DOMAIN_ID']))
        from ffsm_interfaces.admission import RUN_MONITOR
        self.node = rclpy.create_node(RUN_MONITOR, context=self.ctx,
                                      start_parameter_services=False, enable_rosout=False)
        self.sim_report: dict[str, str] = {}     # the simulator's newest /diagnostics values
        self.refused = 0                         # messages of other publishers, dropped
        self.t_sim = -1.0                 # elapsed simulated time since the first state [s]
        self.states = 0                   # states received (EE poses: one per simulator tick)
        self._t_first: float | None = None  # stamp of the first state (0 in lockstep, epoch in realtime)
        self.ee: dict[int, tuple[float, float]] = {}
        # the EE and the ground truth are paired by period index k = round((stamp - t0) / T): t0 = 0
        # in lockstep (stamps are k T exactly), the common start instant in realtime (the simulator's
        # and the leader's wall stamps differ by their timer jitter, never by a period)
        self._period_ns = max(1, int(round(period_s * 1e9)))
        self._t0_ns = 0
        self.err = math.nan
        self.max_err = 0.0
        self._lock = threading.Lock()
        # raw (ffsm_interfaces.cdr reads the stamps and positions): the monitor runs beside the graph, at
        # 100 Hz the Python messages cost it ~1 ms of CPU per tick
        # the simulator's EE pose (one per state, the state's stamp) gives the ticks and the error;
        # not /ffsm/joint_states too: one reader less on the control path's first message
        self.node.create_subscription(PoseStamped, T.TOPIC_EE_POSE, self._on_ee, T.qos(T.QOS_STATE), raw=True)
        self.node.create_subscription(Float64MultiArray, T.TOPIC_LEADER_TRUTH, self._on_truth, T.qos(T.QOS_LOG),
                                      raw=True)
        self.node.create_subscription(DiagnosticArray, T.TOPIC_DIAGNOSTICS, self._on_diag, T.qos(T.QOS_STATE))
        from ffsm_interfaces.spin import TakeLoop, install_gate
        install_gate(self.node, {'input_publishers': [f'{T.TOPIC_DIAGNOSTICS}={NODE_SIM}']}, self._on_refused)
        from std_msgs.msg import Empty
        self._empty = Empty
        self.pub_start = self.node.create_publisher(Empty, T.TOPIC_START, T.qos(T.QOS_START))
        from std_msgs.msg import Header
        self._header = Header
        self.pub_start_at = self.node.create_publisher(Header, T.TOPIC_START_AT, T.qos(T.QOS_START))
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._loop = TakeLoop(self.node, self.executor)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._stop = threading.Event()
        self._thread.start()

    def _spin(self) -> None:
        loop = self._loop
        while not self._stop.is_set() and self.ctx.ok():
            try:
                now = time.monotonic()
                loop.housekeeping(now)
                if loop.wait(min(0.05, loop.time_to_housekeeping(now))):
                    loop.take_pending()
            except Exception:   # noqa: BLE001 - a message the callbacks cannot read: dropped
                if self._stop.is_set() or not self.ctx.ok():
                    break        # shutdown races

    def _on_refused(self, topic: str, _reason: str) -> None:
        if topic != T.TOPIC_DIAGNOSTICS:         # (the other nodes' reports: not the simulator's)
            self.refused += 1

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            if st.name == NODE_SIM:
                with self._lock:
                    self.sim_report = {kv.key: kv.value for kv in st.values}

    def simulator(self) -> tuple[int | None, float | None]:
        """(tick, time [s]) as the simulator last reported them (None, None before its first report)."""
        with self._lock:
            rep = dict(self.sim_report)
        try:
            return int(rep['tick']), float(rep['sim_time_s'])
        except (KeyError, ValueError):
            return None, None

    def _index(self, stamp_ns: int) -> int:
        return int(round((stamp_ns - self._t0_ns) / self._period_ns))

    def _on_ee(self, msg) -> None:
        from ffsm_interfaces.cdr import pose_stamped_xy
        try:
            stamp, x, y = pose_stamped_xy(bytes(msg))
        except (ValueError, struct.error):
            return
        k = self._index(stamp)
        t = stamp * 1e-9
        with self._lock:
            self.states += 1
            if self._t_first is None:
                # lockstep stamps start at 0; realtime stamps are wall (epoch) time
                self._t_first = 0.0 if t < 1e6 else t
            self.t_sim = max(self.t_sim, t - self._t_first)
            self.ee[k] = (x, y)
            if len(self.ee) > 2000:
                for key in sorted(self.ee)[:1000]:
                    del self.ee[key]

    def _on_truth(self, msg) -> None:
        from ffsm_interfaces.cdr import decode_labelled_row
        try:
            labels, data, _off = decode_labelled_row(bytes(msg))
        except (ValueError, struct.error, UnicodeDecodeError):
            return
        labels = labels or list(T.GROUND_TRUTH_FIELDS)
        try:
            row = dict(zip(labels, data))
            t_ns = int(round(row['t_s'] * 1e9))
            x, y = float(row['x_m']), float(row['y_m'])
        except (KeyError, ValueError, TypeError, OverflowError):
            return
        with self._lock:
            ee = self.ee.get(self._index(t_ns))
            if ee is not None:
                self.err = math.hypot(ee[0] - x, ee[1] - y)
                if (t_ns - self._t0_ns) * 1e-9 >= 1.0:
                    self.max_err = max(self.max_err, self.err)

    def recorder_missing(self, recorder: str, recorded: tuple[str, ...] = (), realtime: bool = False) -> list[str]:
        """Graph topics (of ffsm_interfaces.topics; only ``recorded`` if given) whose publishing node
        (``TopicInfo.publisher``) is not seen yet as a publisher, or that the ``recorder`` does not
        subscribe yet. Waiting for the publisher too matters: a node that starts late (a loaded
        machine) would otherwise have its first messages published before the recorder matched it."""
        graph_nodes = (NODE_SIM, NODE_NMPC, NODE_LEADER, NODE_OBSTACLES)
        missing = []
        for info in T.TOPICS:
            if info.name in (T.TOPIC_START, T.TOPIC_START_AT) or (recorded and info.name not in recorded):
                continue
            if realtime and info.name == T.TOPIC_CLOCK:
                continue                          # realtime: no /clock
            pubs = self.node.get_publishers_info_by_topic(info.name)
            if info.publisher in graph_nodes:
                if not any(p.node_name == info.publisher for p in pubs):
                    missing.append(f'{info.name} (no publisher {info.publisher} yet)')
                    continue
            elif not pubs:
                continue
            subs = self.node.get_subscriptions_info_by_topic(info.name)
            if not any(s.node_name == recorder for s in subs):
                missing.append(info.name)
        return missing

    def open_run(self) -> None:
        """Lockstep: the start signal (the simulator holds tick 0 until it arrives)."""
        self.pub_start.publish(self._empty())

    def open_realtime_run(self, start_ns: int) -> None:
        """Realtime: the common start instant (``ffsm_interfaces.startgate``); elapsed time counts from it."""
        from ffsm_interfaces.convert import ns_to_stamp
        with self._lock:
            self._t0_ns = int(start_ns)
            self._t_first = start_ns * 1e-9
            self.ee.clear()
        msg = self._header()
        msg.stamp = ns_to_stamp(int(start_ns))
        self.pub_start_at.publish(msg)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        try:
            self._loop.shutdown()
            self.executor.shutdown(timeout_sec=0.5)
            self.node.destroy_node()
            self._rclpy.shutdown(context=self.ctx)
        except Exception:
            pass


def open_run(progress: _Progress, scn: Scenario, say) -> int | None:
    """Wait until the recorder is subscribed to every recorded topic (at most 20 s), then open the
    run: lockstep, the start signal; realtime, the common start instant S (returned, wall ns)."""
    from ffsm_interfaces import startgate
    t_gate = time.monotonic()
    recorded = tuple(scn.recording['topics'])
    realtime = scn.run['mode'] != 'lockstep'
    missing = progress.recorder_missing(NODE_RECORDER, recorded, realtime)
    while missing and time.monotonic() - t_gate < 20.0:
        time.sleep(0.1)
        missing = progress.recorder_missing(NODE_RECORDER, recorded, realtime)
    time.sleep(0.2)      # every endpoint is seen here: the recorder's own matching follows
    if missing:
        say(f'warning: the recorder has not subscribed to {", ".join(missing)} after 20 s; starting anyway')
    waited = time.monotonic() - t_gate
    if scn.run['mode'] == 'lockstep':
        progress.open_run()
        say(f'recorder subscribed to every topic after {waited:.1f} s: run started')
        return None
    start_ns = startgate.start_instant_ns(time.time_ns())
    progress.open_realtime_run(start_ns)
    say(f'recorder subscribed to every topic after {waited:.1f} s: every node starts at the common instant '
        f'{start_ns} ns (in {startgate.START_MARGIN_S:g} s)')
    return start_ns


def run_scenario(scn: Scenario, out: Path, *, domain: int | None = None, discovery_range: str = 'LOCALHOST',
                 evaluate: bool = True, echo: bool = True, force: bool = False,
                 progress_stream=sys.stderr, foxglove_port: int | None = None, rt: bool = False) -> RunResult:
    """Run ``scn`` into ``out`` (see the module docstring). Raises ConfigError on bad input."""
    from ffsm_graph.launcher import LaunchError, Launcher
    out = Path(out)
    check_output_dir(out, force=force)
    bag_dir = out / 'bag'
    if bag_dir.exists():
        shutil.rmtree(bag_dir)
    (out / 'scenario.yaml').write_text(scn.to_yaml())
    duration = float(scn.run['duration_s'])
    mode = scn.run['mode']
    graph, recorder = build_graph(scn, bag_dir)
    if foxglove_port is not None:
        graph = graph.with_node(bridge_node_spec(recorder.parameters, foxglove_port))
    say = (lambda s: print(f'ffsm run: {s}', file=progress_stream, flush=True))
    from ffsm_graph.scenario_params import reach_warnings
    for w in reach_warnings(scn):
        say('warning: ' + w)
    say(f'scenario {scn.name} ({mode}, {duration:g} s simulated) -> {out}')
    t_wall0 = time.monotonic()
    code = 1
    sim_t = 0.0
    launcher = Launcher(graph, domain=domain, discovery_range=discovery_range,
                        discovery_timeout=float(scn.run['discovery_timeout_s']), echo=echo,
                        log_dir=out / 'logs')
    # the recorder must be up (and subscribed) before the simulator starts stepping: it is started
    # first, the graph waits for the lockstep handshake anyway.
    launcher.spec = launcher.spec.__class__((recorder,) + launcher.spec.nodes, launcher.spec.name)
    progress = None
    budget = None
    rt_report = None
    cpu: dict[str, float] = {}
    try:
        launcher.start()
        say(f'graph up on ROS_DOMAIN_ID={launcher.domain_id} after {time.monotonic() - t_wall0:.1f} s')
        if rt:
            from ffsm_graph import rt_sched
            ok, rt_report = rt_sched.apply({NODE_SIM: launcher.pid(NODE_SIM), NODE_NMPC: launcher.pid(NODE_NMPC)})
            for line in rt_report:
                say('--rt: ' + line)
            if not ok:
                say('--rt: WARNING: real-time scheduling was not (fully) permitted; the run continues without it')
        progress = _Progress(launcher.env, scn.period_s)
        start_ns = open_run(progress, scn, say)
        if start_ns is not None:
            time.sleep(max(0.0, (start_ns - time.time_ns()) * 1e-9))
        budget = CpuBudget(run_pids(launcher))
        states0 = progress.states
        last_print = 0.0
        t_start = time.monotonic()
        stall_since = time.monotonic()
        last_t = -1.0
        while True:
            if launcher.failure is not None and launcher.failure.kind != 'finished':
                say(f'node {launcher.failure.node} died ({launcher.failure.text or launcher.failure.code}): '
                    'stopping the run')
                code = 1
                break
            with progress._lock:
                sim_t, err, max_err = progress.t_sim, progress.err, progress.max_err
            sim_said = progress.simulator()[1]
            if mode == 'lockstep':
                # the simulator's own report (its /diagnostics, ~1 Hz and at once on a warning):
                # joint states can come from any node that calls itself ffsm_sim
                sim_t = -1.0 if sim_said is None else sim_said
            now = time.monotonic()
            if sim_t > last_t:
                last_t, stall_since = sim_t, now
            done = sim_t >= duration - 1e-9
            if done:
                budget.stop()
                cpu = budget.per_tick_ms(progress.states - states0)
                code = 0
                if mode == 'lockstep':
                    time.sleep(1.0)      # the simulator holds the last tick: let the last messages land
                break
            if mode == 'realtime' and now - t_start > duration + 30.0:
                say('realtime run overran its duration by 30 s: stopping')
                break
            if now - stall_since > 30.0:
                say(f'no progress of the simulation time for 30 s (stuck at t = {sim_t:.2f} s): stopping')
                break
            if now - last_print >= 1.0:
                last_print = now
                frac = max(sim_t, 0.0) / duration
                err_txt = 'n/a' if math.isnan(err) else f'{err * 1000:.3f} mm'
                say(f't = {max(sim_t, 0.0):6.2f} / {duration:g} s [{frac * 100:5.1f} %]  '
                    f'error {err_txt}  (max after 1 s {max_err * 1000:.3f} mm)  '
                    f'{max(sim_t, 0.0) / max(now - t_start, 1e-9):.1f}x real time')
            time.sleep(0.05)
    except (LaunchError, ConfigError) as exc:
        say(f'error: {exc}')
        code = 1
    except KeyboardInterrupt:
        say('interrupted: stopping the graph')
        code = 130
    finally:
        sim_tick, sim_rep_t = (None, None) if progress is None else progress.simulator()
        refused = 0 if progress is None else progress.refused
        if progress is not None:
            progress.close()
        launcher.stop()
    wall = time.monotonic() - t_wall0
    if sim_tick is None:
        say('the simulator never reported its tick (/diagnostics): the run did not complete')
        code = code or 1
        sim_t = 0.0
    else:
        if mode == 'lockstep':
            sim_t = sim_rep_t
            if sim_rep_t < duration - 1e-9:
                code = code or 1
        say(f'simulator: tick {sim_tick}' + (f', t = {sim_rep_t:.2f} s' if mode == 'lockstep' else ' (states published)'))
    if refused:
        say(f'monitor: {refused} message(s) from publishers other than the graph\'s nodes ignored')
    say(f'graph stopped; simulated {max(sim_t, 0.0):.2f} s in {wall:.1f} s wall'
        + ('' if code == 0 else ' (run not completed)' if code == 1 else ''))
    if cpu:
        say('CPU budget per tick [ms]: ' + ', '.join(f'{k} {v:.2f}' for k, v in cpu.items()))
    result = RunResult(code=code, out_dir=str(out), bag_dir=str(bag_dir), sim_time_s=max(sim_t, 0.0),
                       wall_s=wall, metrics=None, sim_tick=sim_tick, cpu_ms_per_tick=cpu, rt=rt_report)
    if evaluate and (bag_dir / 'metadata.yaml').exists():
        from ffsm_graph.cmd_eval import evaluate_run
        result['metrics'] = evaluate_run(out, scn)
    elif evaluate:
        say(f'no complete bag in {bag_dir}: nothing to evaluate (try ./ffsm bag reindex {bag_dir})')
        code = code or 1
        result['code'] = code
    return result


def main(args: argparse.Namespace) -> int:
    try:
        scn = load_scenario(resolve_scenario(args.scenario))
        scn = scn.with_overrides(mode=args.mode, duration_s=args.duration)
        res = run_scenario(scn, Path(args.out), domain=args.domain, discovery_range=args.discovery_range,
                           evaluate=not args.no_eval, echo=not args.quiet, force=args.force,
                           foxglove_port=getattr(args, 'foxglove', None), rt=getattr(args, 'rt', False))
    except ConfigError as exc:
        print(f'ffsm run: error: {exc}', file=sys.stderr)
        return 2
    return int(res['code'])
