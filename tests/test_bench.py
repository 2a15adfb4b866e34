"""``./ffsm bench``: it runs, writes strict JSON with the documented keys, and renders BENCHMARKS.md.

No timing is asserted (figures belong to the benchmark, not to the tests)."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ffsm_bench import bench

ROOT = Path(__file__).resolve().parents[1]

TOP_KEYS = {'schema', 'command', 'quick', 'date', 'machine', 'options', 'task', 'plant', 'controller',
            'closed_loop', 'peer', 'comparison', 'graph', 'targets', 'duration_s'}
MACHINE_KEYS = {'cpu_model', 'cpu_count', 'cpus_usable', 'python', 'numpy', 'numpy_blas', 'osqp', 'casadi'}
CONFIG_KEYS = {'Np', 'Nc', 'obstacles', 'obstacles_in_qp', 'qp_solver', 'steps', 'step_ms', 'solve_ms', 'build_ms',
               'build_share', 'breakdown_source', 'osqp_iterations', 'active_dampers_mean',
               'fallback_steps', 'statuses'}
STAT_KEYS = {'n', 'median', 'p99', 'max'}


def _check_result(res: dict, with_peer: bool) -> None:
    assert TOP_KEYS <= set(res), TOP_KEYS - set(res)
    assert res['schema'] == bench.SCHEMA
    assert MACHINE_KEYS <= set(res['machine'])
    ctrl = res['controller']
    assert ctrl.get('available'), ctrl.get('reason')
    opts = res['options']
    d = ctrl['default_solver']
    assert d == 'daqp'
    want = ({(Np, 1, d) for Np in opts['np_list']} | {(20, m, d) for m in opts['obstacle_counts']}
            | {(20, m, o) for o in opts['other_solvers'] for m in opts['solver_obstacle_counts']})
    assert {(r['Np'], r['obstacles'], r['qp_solver']) for r in ctrl['configs']} == want
    for r in ctrl['configs']:
        assert CONFIG_KEYS <= set(r), CONFIG_KEYS - set(r)
        assert r['Nc'] == r['Np'] // 2
        assert STAT_KEYS <= set(r['step_ms']) and r['step_ms']['n'] == opts['grid_steps']
        assert 0 < r['step_ms']['median'] <= r['step_ms']['p99'] <= r['step_ms']['max']
        assert r['solve_ms']['median'] <= r['step_ms']['max']
        assert 0.0 <= r['build_share'] <= 1.0
        assert sum(r['statuses'].values()) == opts['grid_steps']
    assert {'Np_exponent', 'obstacle_exponent', 'Np_points', 'obstacle_points'} <= set(ctrl['growth'])
    assert STAT_KEYS <= set(res['plant']['step_ms'])
    cl = res['closed_loop']
    assert cl['sim_s_per_wall_s'] > 0 and cl['rms_mm'] >= 0
    assert cl['rms_window_s'][0] < cl['rms_window_s'][1] <= opts['track_t_end'] + 1e-9
    if with_peer:
        peer = res['peer']
        assert peer.get('available'), peer.get('reason')
        assert STAT_KEYS <= set(peer['step_ms']) and peer['rms_mm'] >= 0
        cmp_ = res['comparison']
        assert math.isclose(cmp_['step_ratio_median'],
                            peer['step_ms']['median'] / cl['step_ms']['median'])
        assert math.isclose(cmp_['rms_ratio'], cl['rms_mm'] / peer['rms_mm'])
        # the side by side with one obstacle: both controllers on the same task and steps
        po, oo = peer['one_obstacle'], peer['ours_one_obstacle']
        assert po['steps'] == oo['steps'] > 0 and oo['rms_mm'] >= 0 and po['rms_mm'] >= 0
        assert oo['min_clearance_m'] > 0 and STAT_KEYS <= set(oo['step_ms'])
        sp = next(t for t in res['targets'] if t['id'] == 'peer_speedup_obstacle')
        assert math.isclose(sp['value'], po['step_ms']['median'] / oo['step_ms']['median'])
    else:
        assert res['peer']['available'] is False and 'reason' in res['peer']
    assert res['graph']['available'] in (True, False)
    if not res['graph']['available']:
        assert res['graph']['reason']
    ids = [t['id'] for t in res['targets']]
    assert ids == [tid for tid, _ in bench.TARGETS]
    for t in res['targets']:
        assert t['status'] in ('pass', 'miss', 'n/a')
        assert (t['status'] == 'n/a') == (t['value'] is None)


def test_growth_exponent_known_answers():
    x = [10, 20, 40, 80]
    assert bench.growth_exponent(x, [3.0 * v for v in x]) == pytest.approx(1.0)
    assert bench.growth_exponent(x, [0.5 * v ** 2 for v in x]) == pytest.approx(2.0)
    assert bench.growth_exponent([0, 1, 5, 20], [1.0, 2.0, 2.0, 2.0]) == pytest.approx(0.0, abs=1e-12)
    assert bench.growth_exponent([5], [1.0]) is None


def test_obstacles_ring_and_initial_state():
    from ffsm_model import model as fm
    obs = bench.obstacles_near_arm(5)
    assert obs.shape == (5, 5)
    np.testing.assert_allclose(np.hypot(obs[:, 0], obs[:, 1]), 1.3)
    assert bench.obstacles_near_arm(0).shape == (0, 5)
    model = fm.default_model()
    th = bench.initial_theta_on_circle(model)
    q = fm.configuration_at_rest(model, th)
    np.testing.assert_allclose(fm.end_effector_position(model, q), [1.0, 0.0], atol=1e-10)
    np.testing.assert_allclose(fm.system_com(model, q), 0.0, atol=1e-12)
    assert th[1] > 0


def test_bench_loop_is_the_one_closed_loop():
    """The bench's controller figures come from ffsm_eval.closed_loop (no private loop): the same
    start, obstacles and configuration give the torques of run_closed_loop, bit for bit."""
    from ffsm_eval.closed_loop import ClosedLoop, run_closed_loop
    from ffsm_model import model as fm
    from ffsm_nmpc_node.config import config_from_dict
    model = fm.default_model()
    cfg = {'h': 0.01, 'Np': 10, 'Nc': 5, 'max_obstacles': 1}
    loop = bench._Loop(model, cfg, 0.01, 10)
    assert isinstance(loop.loop, ClosedLoop)
    obs = bench.obstacles_near_arm(1)
    ticks: list = []
    rec = loop.run(15, obs, ticks=ticks)
    q0 = fm.configuration_at_rest(model, bench.initial_theta_on_circle(model))
    log = run_closed_loop(model, config_from_dict(cfg), 0.15, reference=bench.reference, obstacles=lambda t: obs,
                          q0=q0, substeps=10)
    np.testing.assert_array_equal(np.array([tk.result.tau for tk in ticks]), log.tau)
    np.testing.assert_array_equal(rec['err'], log.err)


def test_run_benchmarks_tiny(tmp_path):
    """The whole pipeline with very small settings (function call, seconds)."""
    pytest.importorskip('casadi')
    opts = bench.BenchOptions(quick=True, np_list=(10, 20), obstacle_counts=(0, 1, 2), grid_steps=8,
                              warmup=3, track_t_end=0.06, graph=False, profile=True)
    logs: list[str] = []
    res = bench.run_benchmarks(opts, log=logs.append, command='test')
    text = json.dumps(res, allow_nan=False)          # strict JSON
    res = json.loads(text)
    _check_result(res, with_peer=True)
    assert res['profile']['top_self']
    report = bench.format_report(res)
    assert 'Targets' in report and 'IPOPT' in report
    md = bench.render_markdown(res, 'x.json')
    assert md.startswith('# Benchmarks') and 'do not edit' in md
    for tid, text in bench.TARGETS:
        assert text in md


def test_cli_from_json_renders_markdown(tmp_path):
    res = bench.run_benchmarks(bench.BenchOptions(quick=True, np_list=(10, 20), obstacle_counts=(1,),
                                                  grid_steps=5, warmup=2, track_t_end=0.05, peer=False,
                                                  graph=False, profile=False), log=lambda s: None)
    _check_result(res, with_peer=False)
    src = tmp_path / 'b.json'
    src.write_text(json.dumps(res, allow_nan=False))
    md = tmp_path / 'B.md'
    out = subprocess.run([sys.executable, '-m', 'ffsm_graph.cli', 'bench', '--from-json', str(src),
                          '--markdown', str(md)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert 'Controller step' in out.stdout
    assert md.read_text() == bench.render_markdown(res, str(src))


@pytest.mark.slow
@pytest.mark.ros
def test_ffsm_bench_quick_cli(tmp_path):
    """``./ffsm bench --quick`` end to end, graph included (the launcher leases its own ROS domain;
    under a minute on an idle 2-core machine)."""
    pytest.importorskip('casadi')
    out_json = tmp_path / 'q.json'
    env = dict(os.environ)
    proc = subprocess.run([str(ROOT / 'ffsm'), 'bench', '--quick', '--json', str(out_json)], cwd=tmp_path,
                          capture_output=True, text=True, timeout=240, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(out_json.read_text())
    _check_result(res, with_peer=True)
    assert res['quick'] is True and res['command'].startswith('./ffsm bench')
    assert res['machine']['blas_thread_env'].get('OPENBLAS_NUM_THREADS') == '1'
    assert not (tmp_path / 'BENCHMARKS.md').exists()


def _write_bag(path: Path, states: dict[int, int], cmds: dict[int, int]) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    JointState = store.types['sensor_msgs/msg/JointState']
    Header = store.types['std_msgs/msg/Header']
    Time = store.types['builtin_interfaces/msg/Time']

    def msg(stamp_ns: int, with_pos: bool) -> bytes:
        v = np.array([0.1, 0.2]) if with_pos else np.array([], dtype=float)
        m = JointState(header=Header(stamp=Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
                                     frame_id=''), name=['joint1', 'joint2'], position=v, velocity=v,
                       effort=np.array([1.0, 2.0]))
        return bytes(store.serialize_cdr(m, 'sensor_msgs/msg/JointState'))

    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        cs = w.add_connection('/ffsm/joint_states', 'sensor_msgs/msg/JointState', typestore=store)
        cc = w.add_connection('/ffsm/torque_cmd', 'sensor_msgs/msg/JointState', typestore=store)
        events = [(log, cs, st, True) for st, log in states.items()] + \
                 [(log, cc, st, False) for st, log in cmds.items()]
        for log, conn, st, pos in sorted(events, key=lambda e: e[0]):
            w.write(conn, log, msg(st, pos))


def test_bag_timing_known_answer(tmp_path):
    """Latency, unanswered and late commands, and the sim rate from a synthetic bag."""
    ms = 1_000_000
    t0 = 1_700_000_000 * 10**9
    # realtime-like: state k stamped t0 + 10 ms k, received 0.2 ms later; commands with latencies
    lat_ms = {0: 1.0, 1: 2.0, 2: 15.0, 3: 4.0}       # state 4 unanswered (and 5 is the last)
    states = {t0 + 10 * ms * k: t0 + 10 * ms * k + ms // 5 for k in range(6)}
    cmds = {t0 + 10 * ms * k: t0 + 10 * ms * k + int(v * ms) for k, v in lat_ms.items()}
    _write_bag(tmp_path / 'bag', states, cmds)
    fig = bench.bag_timing(tmp_path / 'bag', 0.01)
    assert fig['states'] == 6 and fig['commands'] == 4
    assert fig['unanswered_states'] == 1 and fig['late_commands'] == 1
    lat = np.array(list(lat_ms.values()))
    assert fig['latency_ms']['p50'] == pytest.approx(np.percentile(lat, 50))
    assert fig['latency_ms']['max'] == pytest.approx(15.0)
    assert fig['sim_s_per_wall_s'] == pytest.approx(1.0)
    # lockstep-like: 50 ms of simulated time in 10 ms of wall time
    states = {k * 10 * ms: t0 + 2 * ms * k for k in range(6)}
    _write_bag(tmp_path / 'bag2', states, {})
    assert bench.bag_timing(tmp_path / 'bag2', 0.01)['sim_s_per_wall_s'] == pytest.approx(5.0)


def test_sim_realtime_diagnostics_takes_the_newest_simulator_status(tmp_path):
    """The realtime figures measured at the simulator come from its newest /diagnostics status
    (other nodes' statuses and non-numeric values are ignored)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from ffsm_bench.bench import sim_realtime_diagnostics
    store = get_typestore(Stores.ROS2_JAZZY)
    ty = store.types
    Header, Time = ty['std_msgs/msg/Header'], ty['builtin_interfaces/msg/Time']
    Arr, St, KV = (ty['diagnostic_msgs/msg/DiagnosticArray'], ty['diagnostic_msgs/msg/DiagnosticStatus'],
                   ty['diagnostic_msgs/msg/KeyValue'])

    def status(hw: str, vals: dict[str, str]):
        return St(level=0, name=hw, message='ok', hardware_id=hw,
                  values=[KV(key=k, value=v) for k, v in vals.items()])

    msgs = [[status('ffsm_sim', {'missed_periods': '7', 'cmd_latency_p99_ms': '9.5'})],
            [status('ffsm_sim', {'missed_periods': '12', 'cmd_latency_p99_ms': '4.25', 'late_ticks': 'n/a',
                                 'mode': 'realtime'})],
            [status('ffsm_nmpc', {'missed_periods': '99'})]]
    bag = tmp_path / 'bag'
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', typestore=store)
        for i, sts in enumerate(msgs):
            m = Arr(header=Header(stamp=Time(sec=i, nanosec=0), frame_id=''), status=sts)
            w.write(c, i * 10**9, bytes(store.serialize_cdr(m, 'diagnostic_msgs/msg/DiagnosticArray')))
    got = sim_realtime_diagnostics(bag)
    assert got == {'missed_periods': 12.0, 'cmd_latency_p99_ms': 4.25}


def test_rt_target_is_judged_only_where_rt_was_permitted():
    """issue 16: the --rt latency target passes / misses on the --rt run's own figure, and is n/a
    with the refusal named where real-time scheduling was not permitted."""
    from ffsm_bench.bench import evaluate_targets

    def target(graph):
        return next(t for t in evaluate_targets({'graph': graph}) if t['id'] == 'realtime_rt_max')

    base = {'available': True, 'realtime': {'at_sim': {'cmd_latency_max_ms': 9.0}}}
    ok = target(dict(base, realtime_rt={'rt_permitted': True, 'at_sim': {'cmd_latency_max_ms': 4.2}}))
    assert (ok['status'], ok['value']) == ('pass', 4.2)
    miss = target(dict(base, realtime_rt={'rt_permitted': True, 'at_sim': {'cmd_latency_max_ms': 5.5}}))
    assert miss['status'] == 'miss'
    refused = target(dict(base, realtime_rt={'rt_permitted': False, 'rt_report': ['ffsm_sim: SCHED_FIFO refused'],
                                             'at_sim': {'cmd_latency_max_ms': 4.0}}))
    assert refused['status'] == 'n/a' and 'SCHED_FIFO refused' in refused['note']
    assert target(base)['status'] == 'n/a'
