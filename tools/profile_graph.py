#!/usr/bin/env python3
"""Measure the node graph: lockstep tick rate and the time of each stage of a tick; realtime missed
periods and the state -> command latency. Nothing here is estimated: every figure is a difference
of two recorded times.

    .venv/bin/python tools/profile_graph.py lockstep [--duration 3] [--scenario paper] [--json F]
    .venv/bin/python tools/profile_graph.py realtime [--duration 60] [--json F]
    .venv/bin/python tools/profile_graph.py bag DIR [--period 0.01]      # analyse a recorded run
    .venv/bin/python tools/profile_graph.py plant [--substeps 10]        # the pure plant step

Where the times come from (docs/performance.md):

- Lockstep stages come from the recorder's receive times (``log_time``, one clock, one process) of
  the messages of each tick k: ``/clock`` (t_k) -> ``/leader/ground_truth`` and
  ``/obstacles/states`` (t_k) -> ``/ffsm/joint_states`` (t_k) -> ``/ffsm/torque_cmd`` (t_k) ->
  ``/clock`` (t_{k+1}). The differences are the stages: ``inputs`` (clock -> the later of the
  leader's and the obstacle node's answers: one hop + their callbacks), ``sim_release`` (-> state:
  one hop into the sim + its publish), ``controller`` (state -> command: hop + drain + step +
  publish), ``sim_step`` (command -> next clock: hop + plant integration + publish). The recorder
  sees every message one hop late, the same hop for every topic, so the differences are fair.
- The controller's own step time is in ``/nmpc/step_info`` (``step_ms``, ``solve_ms``).
- Realtime: the simulator counts the command arrival latency itself (``/diagnostics`` of
  ``ffsm_sim``: ``cmd_latency_p50_ms`` etc., arrival at the simulator minus the state stamp) and
  the missed periods (a tick at which the command for the previous state had not arrived);
  :func:`realtime_from_bag` gives the recorder's view of the same run.

Importable (no rclpy at import): :func:`lockstep_stages`, :func:`realtime_from_bag`,
:func:`sim_diagnostics`, :func:`profile_run`, :func:`plant_step_cost`.
"""
from __future__ import annotations

import argparse
import io
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from ffsm_interfaces.cdr import header_stamp_ns

__all__ = ['lockstep_stages', 'realtime_from_bag', 'sim_diagnostics', 'profile_run', 'plant_step_cost',
           'read_bag_times', 'ProcSampler']

_TOPICS = ('/clock', '/leader/ground_truth', '/obstacles/states', '/ffsm/joint_states', '/ffsm/torque_cmd',
           '/nmpc/step_info', '/diagnostics')


def _stats(a: Any) -> dict[str, float]:
    a = np.asarray(a, dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {'n': 0}
    return {'n': int(a.size), 'mean': float(a.mean()), 'p50': float(np.percentile(a, 50)),
            'p90': float(np.percentile(a, 90)), 'p99': float(np.percentile(a, 99)), 'max': float(a.max())}


def read_bag_times(bag_dir: Any) -> dict[str, Any]:
    """First receive time [ns, recorder wall clock] of each stamp on the stage topics, the
    ``/nmpc/step_info`` rows and the ``ffsm_sim`` diagnostics key/values (in order).

    Returns ``{'first': {topic: {stamp_ns: log_ns}}, 'count': {topic: n}, 'step_info': [dict],
    'sim_diag': [dict]}``.
    """
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    first: dict[str, dict[int, int]] = {t: {} for t in _TOPICS[:5]}
    count: dict[str, int] = {t: 0 for t in _TOPICS}
    step_info: list[dict[str, float]] = []
    sim_diag: list[dict[str, str]] = []
    with Reader(Path(bag_dir)) as reader:
        conns = [c for c in reader.connections if c.topic in _TOPICS]
        for conn, log_ns, raw in reader.messages(connections=conns):
            raw = bytes(raw)
            count[conn.topic] += 1
            if conn.topic in first:
                if conn.topic == '/leader/ground_truth':
                    msg = ts.deserialize_cdr(raw, conn.msgtype)
                    labels = msg.layout.dim[0].label.split(',')
                    stamp = int(round(float(msg.data[labels.index('t_s')]) * 1e9))
                else:
                    stamp = header_stamp_ns(raw)
                first[conn.topic].setdefault(stamp, int(log_ns))
            elif conn.topic == '/nmpc/step_info':
                msg = ts.deserialize_cdr(raw, conn.msgtype)
                labels = [s.strip() for s in msg.layout.dim[0].label.split(',')]
                step_info.append(dict(zip(labels, (float(v) for v in msg.data))))
            else:
                msg = ts.deserialize_cdr(raw, conn.msgtype)
                for st in msg.status:
                    if st.name == 'ffsm_sim':
                        sim_diag.append({kv.key: kv.value for kv in st.values})
    return {'first': first, 'count': count, 'step_info': step_info, 'sim_diag': sim_diag}


def lockstep_stages(bag_dir: Any, period_s: float = 0.01, times: dict[str, Any] | None = None) -> dict[str, Any]:
    """Per-tick stage times [ms] of a lockstep run and its rate (see the module docstring).

    Returns ``{'ticks', 'sim_s_per_wall_s', 'tick_ms' (stats), 'stages_ms': {stage: stats},
    'step_info_ms': {'step_ms': stats, 'solve_ms': stats}, 'resends'}``. Ticks without all five
    messages (the first, dropouts of the leader do not matter: the ground truth is always sent) are
    skipped. The rate is taken between the first and the last state (startup excluded).
    """
    times = times or read_bag_times(bag_dir)
    f = times['first']
    clock, truth, obst = f['/clock'], f['/leader/ground_truth'], f['/obstacles/states']
    state, cmd = f['/ffsm/joint_states'], f['/ffsm/torque_cmd']
    period_ns = int(round(period_s * 1e9))
    stages: dict[str, list[float]] = {'inputs': [], 'sim_release': [], 'controller': [], 'sim_step': [],
                                      'tick': []}
    for k in sorted(state):
        nxt = k + period_ns
        if not all(k in d for d in (clock, cmd)) or nxt not in clock:
            continue
        ins = [d[k] for d in (truth, obst) if k in d]
        t_in = max(ins) if ins else clock[k]
        stages['inputs'].append((t_in - clock[k]) * 1e-6)
        stages['sim_release'].append((state[k] - t_in) * 1e-6)
        stages['controller'].append((cmd[k] - state[k]) * 1e-6)
        stages['sim_step'].append((clock[nxt] - cmd[k]) * 1e-6)
        stages['tick'].append((clock[nxt] - clock[k]) * 1e-6)
    st = sorted(state)
    out: dict[str, Any] = {'ticks': len(stages['tick'])}
    if len(st) >= 2:
        sim_span = (st[-1] - st[0]) * 1e-9
        wall_span = (state[st[-1]] - state[st[0]]) * 1e-9
        out['sim_span_s'] = sim_span
        out['wall_span_s'] = wall_span
        out['sim_s_per_wall_s'] = sim_span / wall_span if wall_span > 0 else None
        out['ticks_per_s'] = (len(st) - 1) / wall_span if wall_span > 0 else None
    out['tick_ms'] = _stats(stages.pop('tick'))
    out['stages_ms'] = {k: _stats(v) for k, v in stages.items()}
    si = times['step_info']
    out['step_info_ms'] = {key: _stats([r[key] for r in si if key in r]) for key in ('step_ms', 'solve_ms')}
    if times['sim_diag']:
        last = times['sim_diag'][-1]
        out['resends'] = int(last.get('lockstep_resends', 0))
    return out


def sim_diagnostics(times: dict[str, Any]) -> dict[str, Any]:
    """The newest ``ffsm_sim`` diagnostics key/values of a run (strings as published)."""
    return dict(times['sim_diag'][-1]) if times['sim_diag'] else {}


def realtime_from_bag(bag_dir: Any, period_s: float = 0.01, times: dict[str, Any] | None = None) -> dict[str, Any]:
    """Realtime figures of a recorded run.

    ``at_sim``: what the simulator measured itself (its last ``/diagnostics``: command arrival
    minus state stamp [ms] p50/p99/max, missed periods, late timer ticks). ``at_recorder``: the
    recorder's receive time of each command minus its stamp (the state stamp, wall clock) and the
    states never answered / answered later than one period.
    """
    times = times or read_bag_times(bag_dir)
    f = times['first']
    state, cmd = f['/ffsm/joint_states'], f['/ffsm/torque_cmd']
    st = sorted(state)
    lat = [(cmd[s] - s) * 1e-6 for s in st[:-1] if s in cmd]
    out: dict[str, Any] = {'states': len(st), 'commands': len(cmd)}
    if len(st) >= 2:
        out['wall_span_s'] = (state[st[-1]] - state[st[0]]) * 1e-9
        gaps = np.diff(np.array(st, dtype=np.int64)) * 1e-6
        out['state_interval_ms'] = _stats(gaps)
        out['state_intervals_over_1p5_periods'] = int(np.sum(gaps > 1.5 * period_s * 1e3))
    out['at_recorder'] = {'latency_ms': _stats(lat),
                          'unanswered_states': int(len(st) - 1 - len(lat)) if st else 0,
                          'late_commands': int(np.sum(np.asarray(lat) > period_s * 1e3)) if lat else 0}
    d = sim_diagnostics(times)
    if d:
        keys = ('cmd_latency_p50_ms', 'cmd_latency_p99_ms', 'cmd_latency_max_ms', 'cmd_latency_n',
                'commands_late', 'missed_periods', 'late_ticks', 'zero_torque_timeouts', 'tick_p50_ms',
                'tick_p99_ms', 'tick_max_ms', 'tick_n')
        out['at_sim'] = {k: (float(d[k]) if d.get(k) not in (None, '') else None) for k in keys}
    si = times['step_info']
    out['step_info_ms'] = {key: _stats([r[key] for r in si if key in r]) for key in ('step_ms', 'solve_ms')}
    return out


class ProcSampler:
    """Samples the CPU time (user + system) of every descendant process of this one from /proc,
    every ``period_s`` in a thread, with wall times (``time.time_ns``, the recorder's clock). The
    process tree is re-scanned (all of /proc) every ``scan_s`` only; in between only the known
    descendants are read (a full scan every 0.1 s cost this process ~1 ms per tick on a busy machine).

    ``nice``: if set, the descendants that are the ROS nodes named in ``nice_nodes`` (default the
    control loop: ``ffsm_sim``, ``ffsm_nmpc``) are reniced to it, all their threads, when first seen
    (``--nice``: the loop given priority over the rest of the machine, as a real-time deployment
    would; needs CAP_SYS_NICE for negative values). ``fifo``: instead, SCHED_FIFO at this priority
    (1-99) for the same processes (the kernel's RT throttling, 95 % of each second by default,
    bounds what they can take from the rest of the machine).

    :meth:`cpu_between` gives each process's CPU seconds between two wall times (linear
    interpolation between samples), so startup and shutdown can be cut off with the bag's first and
    last state. CPU time is what a stage costs whatever the load of the machine; wall times on a
    loaded 2-core machine mostly measure the queue.
    """

    def __init__(self, period_s: float = 0.1, scan_s: float = 1.0, nice: int | None = None,
                 nice_nodes: tuple[str, ...] = ('ffsm_sim', 'ffsm_nmpc'), fifo: int | None = None) -> None:
        import os
        import threading
        self._os = os
        self.period_s = period_s
        self.scan_s = scan_s
        self.nice = nice
        self.nice_nodes = tuple(nice_nodes)
        self.fifo = fifo
        self.reniced: dict[str, int] = {}
        self._known: set[int] = set()
        self._next_scan = 0.0
        self.samples: dict[int, list[tuple[int, float]]] = {}
        self.names: dict[int, str] = {}
        self._tck = os.sysconf('SC_CLK_TCK')
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> 'ProcSampler':
        self._thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def _name(self, pid: int) -> str:
        try:
            argv = Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')
        except OSError:
            return str(pid)
        argv = [a.decode(errors='replace') for a in argv if a]
        for i, a in enumerate(argv):
            if a.startswith('__node:='):
                return a.split('=', 1)[1]
        exe = [Path(a).name for a in argv[:3]]
        return ' '.join(exe) or str(pid)

    @staticmethod
    def _is_node(pid: int) -> bool:
        try:
            return b'__node:=' in Path(f'/proc/{pid}/cmdline').read_bytes()
        except OSError:
            return False

    def _renice(self, pid: int) -> Any:
        """Renice every thread of ``pid`` (Linux nice values are per thread; the DDS threads exist
        already). Returns the nice value or the error text."""
        os = self._os
        try:
            for tid in os.listdir(f'/proc/{pid}/task'):
                if self.fifo is not None:
                    os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(self.fifo))
                else:
                    os.setpriority(os.PRIO_PROCESS, int(tid), self.nice)
            return f'SCHED_FIFO {self.fifo}' if self.fifo is not None else self.nice
        except OSError as exc:
            return f'failed: {exc}'

    def _read(self, pids) -> tuple[dict[int, int], dict[int, float]]:
        parent: dict[int, int] = {}
        cpu: dict[int, float] = {}
        for pid in pids:
            try:
                txt = Path(f'/proc/{pid}/stat').read_text()
            except OSError:
                continue
            rest = txt[txt.rfind(')') + 2:].split()
            parent[pid] = int(rest[1])
            cpu[pid] = (int(rest[11]) + int(rest[12])) / self._tck
        return parent, cpu

    def _sample(self) -> None:
        os = self._os
        me = os.getpid()
        mono = time.monotonic()
        if mono >= self._next_scan:
            self._next_scan = mono + self.scan_s
            parent, cpu = self._read(int(d) for d in os.listdir('/proc') if d.isdigit())
            known = set()
            for pid in cpu:
                p = pid
                while p in parent and p > 1:
                    if p == me:
                        known.add(pid)
                        break
                    p = parent[p]
            self._known = known
        else:
            _, cpu = self._read(self._known | {me})
        now = time.time_ns()
        for pid in self._known | {me}:
            if pid not in cpu:
                continue
            if pid not in self.names or self.names[pid].isdigit():
                name = 'this process (launcher, monitor)' if pid == me else self._name(pid)
                self.names[pid] = name
                if ((self.nice is not None or self.fifo is not None) and pid != me and name in self.nice_nodes
                        and name not in self.reniced and self._is_node(pid)):
                    self.reniced[name] = self._renice(pid)
            self.samples.setdefault(pid, []).append((now, cpu[pid]))

    def _run(self) -> None:
        while not self._stop.is_set():
            self._sample()
            self._stop.wait(self.period_s)

    def cpu_between(self, t0_ns: int, t1_ns: int) -> dict[str, float]:
        """CPU seconds of each process (by node name) between two wall times [ns]."""
        out: dict[str, float] = {}
        for pid, ss in self.samples.items():
            if len(ss) < 2:
                continue
            t = np.array([s[0] for s in ss], dtype=float)
            c = np.array([s[1] for s in ss])
            val = float(np.interp(t1_ns, t, c) - np.interp(t0_ns, t, c))
            if val > 0:
                name = self.names[pid]
                out[name] = out.get(name, 0.0) + val
        return out


def profile_run(mode: str = 'lockstep', duration_s: float = 3.0, scenario: str = 'paper',
                keep: str | None = None, log=print, nice: int | None = None,
                fifo: int | None = None) -> dict[str, Any]:
    """Run ``scenario`` through ``ffsm_graph.cmd_run.run_scenario`` (recorder on, evaluation off,
    the launcher leases a free ROS domain) and analyse its bag.

    Returns ``{'mode', 'duration_s', 'code', 'wall_incl_startup_s', ...}`` plus
    :func:`lockstep_stages` (lockstep) or :func:`realtime_from_bag` (realtime). ``nice``: renice
    the control loop's processes (``ffsm_sim``, ``ffsm_nmpc``, all threads) to this (``ProcSampler``).
    """
    from ffsm_graph.cmd_run import run_scenario
    from ffsm_graph.scenario import load_scenario, resolve_scenario
    scn = load_scenario(resolve_scenario(scenario)).with_overrides(mode=mode, duration_s=duration_s)
    tmp = Path(keep) if keep else Path(tempfile.mkdtemp(prefix='ffsm-profile-'))
    buf = io.StringIO()
    try:
        load_before = float(Path('/proc/loadavg').read_text().split()[0])
        t0 = time.perf_counter()
        with ProcSampler(nice=nice, fifo=fifo) as sampler:
            rr = run_scenario(scn, tmp, evaluate=False, echo=False, progress_stream=buf, force=bool(keep))
        wall = time.perf_counter() - t0
        out: dict[str, Any] = {'mode': mode, 'scenario': scenario, 'duration_s': duration_s,
                               'code': int(rr['code']), 'wall_incl_startup_s': wall,
                               'loadavg_before': load_before}
        if nice is not None or fifo is not None:
            out['reniced'] = dict(sampler.reniced)
        bag = Path(rr['bag_dir'])
        if not (bag / 'metadata.yaml').exists():
            out['reason'] = 'no complete bag'
            out['log_tail'] = buf.getvalue().splitlines()[-10:]
            return out
        times = read_bag_times(bag)
        st = times['first']['/ffsm/joint_states']
        if len(st) >= 2:
            ks = sorted(st)
            cpu = sampler.cpu_between(st[ks[0]], st[ks[-1]])
            out['cpu_ms_per_tick'] = {k: 1e3 * v / (len(ks) - 1) for k, v in sorted(cpu.items())}
            out['cpu_ms_per_tick_total'] = sum(out['cpu_ms_per_tick'].values())
            out['loadavg_1min'] = float(Path('/proc/loadavg').read_text().split()[0])
        if mode == 'lockstep':
            out.update(lockstep_stages(bag, scn.period_s, times))
        else:
            out.update(realtime_from_bag(bag, scn.period_s, times))
        return out
    finally:
        if not keep:
            shutil.rmtree(tmp, ignore_errors=True)


def plant_step_cost(substeps: int = 10, period_s: float = 0.01, steps: int = 300) -> dict[str, Any]:
    """Wall time of one ``Plant.step`` (one control period, ``substeps`` RK4 steps) [ms]."""
    from ffsm_model.model import configuration_at_rest, default_model
    from ffsm_sim.plant import Plant
    model = default_model()
    plant = Plant(model, period_s / substeps, substeps, configuration_at_rest(model, np.array([0.3, 1.2])))
    tau = np.array([0.5, -0.3])
    dt = []
    for _ in range(steps):
        t0 = time.perf_counter()
        plant.step(tau)
        dt.append((time.perf_counter() - t0) * 1e3)
    return {'substeps': substeps, 'period_s': period_s, 'step_ms': _stats(dt)}


def _print_lockstep(r: dict[str, Any]) -> None:
    print(f"lockstep {r.get('scenario')} {r.get('duration_s')} s: code {r.get('code')}, {r.get('ticks')} ticks, "
          f"{r.get('ticks_per_s', float('nan')):.1f} ticks/s = {r.get('sim_s_per_wall_s', float('nan')):.3f}x "
          f"real time, resends {r.get('resends')}")
    rows = [('tick', r.get('tick_ms', {}))] + list(r.get('stages_ms', {}).items()) + \
        [(f'nmpc {k}', v) for k, v in r.get('step_info_ms', {}).items()]
    print(f"  {'stage [ms]':<18}{'p50':>8}{'mean':>8}{'p90':>8}{'p99':>8}{'max':>8}")
    for name, s in rows:
        if s.get('n'):
            print(f"  {name:<18}" + ''.join(f'{s[k]:8.3f}' for k in ('p50', 'mean', 'p90', 'p99', 'max')))
    if 'cpu_ms_per_tick' in r:
        print(f"  CPU per tick [ms] (total {r['cpu_ms_per_tick_total']:.3f}; load average {r['loadavg_1min']}):")
        for name, v in r['cpu_ms_per_tick'].items():
            print(f'    {name:<28}{v:8.3f}')


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('what', choices=('lockstep', 'realtime', 'bag', 'plant'))
    p.add_argument('bag', nargs='?', help='bag directory (for "bag")')
    p.add_argument('--duration', type=float, help='simulated seconds (lockstep default 3, realtime 60)')
    p.add_argument('--scenario', default='paper')
    p.add_argument('--period', type=float, default=0.01)
    p.add_argument('--substeps', type=int, default=10)
    p.add_argument('--keep', help='run into this directory and keep it')
    p.add_argument('--json', help='write the figures here')
    p.add_argument('--fifo', type=int, help='SCHED_FIFO at this priority (1-99) for the control loop '
                   '(ffsm_sim, ffsm_nmpc) instead of --nice (opt-in, CAP_SYS_NICE)')
    p.add_argument('--nice', type=int, help='renice the control loop (ffsm_sim, ffsm_nmpc: all threads) to '
                   'this, e.g. -15: before the other nodes and jobs of the machine (opt-in, CAP_SYS_NICE)')
    a = p.parse_args(argv)
    if a.what == 'plant':
        res = plant_step_cost(a.substeps, a.period)
        print(json.dumps(res, indent=1))
    elif a.what == 'bag':
        if not a.bag:
            p.error('bag needs a directory')
        times = read_bag_times(a.bag)
        if times['count'].get('/clock', 0) > 0:
            res = lockstep_stages(a.bag, a.period, times)
            _print_lockstep(res)
        else:
            res = realtime_from_bag(a.bag, a.period, times)
            print(json.dumps(res, indent=1))
    else:
        dur = a.duration if a.duration is not None else (3.0 if a.what == 'lockstep' else 60.0)
        res = profile_run(a.what, dur, a.scenario, keep=a.keep, nice=a.nice, fifo=a.fifo)
        if a.what == 'lockstep':
            _print_lockstep(res)
        else:
            print(json.dumps(res, indent=1))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
