"""Scenario campaigns: draw, run, measure and summarise many scenarios (the instrument of safety).

    ./ffsm campaign SPEC.yaml --out DIR [--workers N] [--mode pure|graph] [--scheduler ADDRESS|local]
                    [--resume] [--limit K] [--no-avoidability]

For every index ``i < count`` of the spec (:mod:`ffsm_graph.campaign_spec`) one scenario is drawn
and written to ``DIR/scenarios/<name>.yaml`` (a plain scenario file: ``./ffsm run`` on it reproduces
the run), then run and measured (:mod:`ffsm_eval.campaign_metrics`); its result lands at once in
``DIR/results/<name>.json``, so a killed campaign loses only the scenarios in flight and
``--resume`` skips every finished one. At the end (and on ``--resume`` with nothing left)
``DIR/results.csv``, ``DIR/summary.json`` and ``DIR/report.md`` (+ ``DIR/plots/*.png``) are
written from all results.

Each scenario gets one *class*:

- ``invalid``: the drawn scenario is refused by the scenario validation (e.g. r(0) out of reach);
- ``unavoidable``: the feasibility screen (an obstacle starts within d_uf of a body, or passes
  within d_uf of the satellite base, which the arm cannot move out of the way) -- reported
  separately, never mixed into the success rate, never dropped;
- ``safe`` (clearance >= d_uf throughout), ``below_d_uf`` (0 < clearance < d_uf) or ``collision``.

For ``below_d_uf`` and ``collision`` runs the avoidability check
(:mod:`ffsm_eval.avoidability`, a long-horizon trajectory optimisation with full knowledge of the
obstacle motion) decides ``avoidable`` / ``likely_unavoidable`` from the state a second before the
clearance minimum.

Modes: ``pure`` runs the controller core and the plant in-process (the default); ``graph`` runs the
real node graph per scenario (``./ffsm run`` machinery, its own leased ROS domain, N at a time) and
measures the recorded bag. The obstacle-free twin (encounters, detours) is always run pure.
Parallelism: ``--workers N`` processes on this host; ``--scheduler tcp://host:8786`` a Dask
distributed cluster (``--scheduler local``: a Dask LocalCluster of N worker processes). The
workers only compute; this process writes every file.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import tempfile
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np
import yaml

from ffsm_eval.campaign_metrics import RECOVERY_WINDOW_S
from ffsm_graph.campaign_report import num as _num
from ffsm_graph.campaign_spec import CampaignSpec, draw_scenario, load_spec, scenario_dict
from ffsm_model.errors import ConfigError

__all__ = ['add_arguments', 'main', 'run_campaign', 'evaluate_index', 'summarise', 'TABLE_COLUMNS']

#: the flat columns of results.csv (nested figures stay in the per-scenario JSON)
TABLE_COLUMNS = (
    'index', 'name', 'class', 'reason', 'family', 'obstacles', 'max_obstacle_speed', 'cf_windows',
    'max_window_s', 'random_drops', 'noise_std', 'tau_max', 'mismatch', 'min_clearance_m',
    'min_clearance_body', 'min_clearance_substep_m', 'collisions', 'time_below_d_uf_s', 'max_tau_ratio',
    'non_finite', 'qp_solved', 'qp_iteration_cap', 'fallbacks', 'fallback_counts', 'step_ms_p50',
    'step_ms_p99', 'step_ms_max', 'tracking_rms_m', 'rms_error_m', 'cf_events', 'cf_max_error_m', 'cf_excess_max_error_m',
    'cf_recovery_max_s', 'cf_unrecovered', 'cf_untrackable', 'encounter_count', 'detour_m', 'needed_m',
    'avoid_recovery_max_s', 'avoidability', 'avoid_best_clearance_m', 'avoid_min_deviation_m',
    'dropped_messages', 'longest_gap_s', 'wall_s', 'scenario')


# ------------------------------------------------------------------------------------ one scenario
def _finite(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else (None if math.isnan(x) else ('inf' if x > 0 else '-inf'))
    if isinstance(x, np.bool_):
        return bool(x)
    return x


AVOID_LEAD_S = 1.0          # the check starts this long before the clearance minimum [s]
AVOID_WINDOW_S = 2.5        # and looks this far ahead (1.5 s past the minimum) [s]
AVOID_DT = 0.02             # torque hold of the optimised motion [s]


def _velocities(tr) -> np.ndarray:
    """The trace's state velocities (recorded in pure mode, else differentiated)."""
    return tr.qd if tr.qd is not None else np.gradient(tr.q, float(tr.t[1] - tr.t[0]), axis=0)


def _check(scn, cfg, q0: np.ndarray, qd0: np.ndarray, t0: float, duration: float, **kw: Any):
    """The long-horizon optimiser (:func:`ffsm_eval.avoidability.check_avoidability`) on ``scn``
    from (q0, qd0) at t0: the scenario's reference and true obstacle motion, the controller's model
    for the optimisation (its NLP is built once per process and obstacle count), every motion found
    verified on the plant's model, the controller's torque limits and d_uf, torques held AVOID_DT."""
    from ffsm_eval import avoidability
    from ffsm_graph.scenario_loop import scenario_functions
    from ffsm_model import model as fm
    ref, obst = scenario_functions(scn)
    n = len(q0) - 3
    return avoidability.check_avoidability(
        fm.model_from_dict(scn.model), q0, qd0, t0, duration, lambda t: ref(float(t)), obst,
        _tau_limits(cfg, n), float(cfg.d_uf), dt=AVOID_DT, plant_model=fm.model_from_dict(scn.plant_model), **kw)


def _avoidability(scn, tr, row: dict[str, Any], cfg) -> dict[str, Any]:
    """The long-horizon check (:func:`_check`) from ``AVOID_LEAD_S`` before the clearance minimum,
    with the run's own torques as one of the guesses."""
    h = float(tr.t[1] - tr.t[0])
    k_min = int(np.argmin(np.abs(tr.t - row['min_clearance_time_s'])))
    k0 = max(0, k_min - int(round(AVOID_LEAD_S / h)))
    stride = max(1, int(round(AVOID_DT / h)))
    rec_tau = tr.tau[k0::stride][:int(round(AVOID_WINDOW_S / AVOID_DT))]
    res = _check(scn, cfg, tr.q[k0], _velocities(tr)[k0], float(tr.t[k0]), AVOID_WINDOW_S, recorded_tau=rec_tau)
    return {'avoidability': res.verdict, 'avoid_best_clearance_m': res.best_clearance_m,
            'avoid_min_deviation_m': res.min_deviation_m, 'avoid_t0_s': res.t0, 'avoid_solve_s': res.solve_time_s,
            'avoid_reason': res.reason}


YARDSTICK_LEAD_S = 1.5      # the detour yardstick's window starts this long before the twin's closest pass [s]
YARDSTICK_AFTER_S = 1.5     # and ends this long after it [s]


def _detour_yardstick(scn, tr, free, encounters: list[dict[str, Any]], cfg) -> None:
    """The optimiser's minimum deviation for each encounter that needs one (issue 13's yardstick for
    detours), written into the encounter dicts.

    Window: ``YARDSTICK_LEAD_S`` before to ``YARDSTICK_AFTER_S`` after the obstacle-free twin's
    closest pass. From the twin's state at the window's start (the arm tracking, as it would be had
    nothing come near) :func:`_check` finds the collision-free motion (clearance >= d_uf to every
    obstacle, same torque limits, full knowledge of the obstacle motion) whose largest EE deviation
    from the reference over the window is smallest: ``yardstick_m`` (nan: it found none).
    ``detour_window_m`` is the run's largest ``|ee - reference|`` over the same window,
    ``twin_error_window_m`` the twin's (its noise and tracking floor);
    ``yardstick_ratio = detour_window_m / yardstick_m``.
    """
    from ffsm_model import model as fm
    model = fm.model_from_dict(scn.model)
    t = tr.t
    h = float(t[1] - t[0])
    qd = _velocities(free)
    err = np.linalg.norm(fm.end_effector_position(model, tr.q) - tr.ref, axis=1)
    err_free = np.linalg.norm(fm.end_effector_position(model, free.q) - free.ref, axis=1)
    for e in encounters:
        if not _num(e['needed_m']) > 0:
            continue
        k_min = int(np.argmin(np.abs(t - _num(e['twin_min_clearance_time_s']))))
        k0 = max(0, k_min - int(round(YARDSTICK_LEAD_S / h)))
        k1 = min(t.size, k_min + int(round(YARDSTICK_AFTER_S / h)) + 1)
        duration = float(t[k1 - 1] - t[k0])
        if duration < 4 * AVOID_DT:
            continue
        try:
            y = float(_check(scn, cfg, free.q[k0], qd[k0], float(t[k0]), duration, n_guesses=3).min_deviation_m)
        except Exception as exc:  # noqa: BLE001 - the optimiser failing is reported, not fatal
            e['yardstick_error'] = f'{type(exc).__name__}: {exc}'[:200]
            y = math.nan
        e.update(yardstick_m=y, yardstick_t0_s=float(t[k0]), yardstick_window_s=duration,
                 detour_window_m=float(err[k0:k1].max()), twin_error_window_m=float(err_free[k0:k1].max()),
                 yardstick_ratio=float(err[k0:k1].max() / y) if y > 0 else math.nan)


def _tau_limits(cfg, n: int) -> np.ndarray:
    return np.asarray(cfg.per_joint('tau_max', n), float)


def evaluate_index(spec_data: dict[str, Any], spec_source: str, index: int, mode: str = 'pure',
                   avoidability: bool = True, work_dir: str | None = None,
                   substep_clearance: bool = False, cf_twin: bool = True,
                   detour_yardstick: bool = False) -> dict[str, Any]:
    """Draw, run and measure scenario ``index``; returns ``{'row', 'detail', 'yaml'}`` (plain data:
    runs in a worker process or on a Dask worker).

    substep_clearance : pure mode, also measure the clearance at every plant substep (the column
        ``min_clearance_substep_m``; about doubles the cost of a run with one obstacle). The figures
        of the table are computed at the control ticks, as in graph mode.
    cf_twin : with dropouts, also run the scenario without dropouts (pure, obstacles kept): each
        outage's ``recovery_s``, ``twin_max_error_m``, ``reference_trackable`` and
        ``excess_max_error_m`` (``campaign_metrics``).
    detour_yardstick : for every encounter that needs a deviation, the long-horizon optimiser's
        minimum deviation (:func:`_detour_yardstick`; tens of seconds per encounter)."""
    from ffsm_eval.campaign_metrics import scenario_metrics, screen
    from ffsm_model.clearance import body_clearances
    from ffsm_graph.scenario import scenario_from_dict
    from ffsm_graph.scenario_loop import run_scenario_pure
    from ffsm_model import model as fm
    from ffsm_nmpc_node.config import config_from_dict

    t_wall = time.monotonic()
    spec = CampaignSpec(name=spec_data.get('name', 'campaign'), seed=int(spec_data.get('seed', 0)),
                        count=int(spec_data.get('count', 1)), data=spec_data, source=spec_source)
    drawn = draw_scenario(spec, index)
    info = drawn['_draw']
    plain = scenario_dict(drawn)
    text = yaml.safe_dump(plain, sort_keys=False, default_flow_style=None)
    obs_speed = max((o['speed'] for o in info['obstacles']), default=0.0)
    row: dict[str, Any] = {
        'index': index, 'name': plain['name'], 'class': '', 'reason': '', 'family': info['family'],
        'obstacles': len(info['obstacles']), 'max_obstacle_speed': obs_speed, 'cf_windows': info['cf']['windows'],
        'max_window_s': info['cf']['max_window_s'], 'random_drops': info['cf']['random'],
        'noise_std': info['cf']['noise_std'], 'tau_max': info['tau_max'],
        'mismatch': ';'.join(f'{k}={v:.3f}' for k, v in info['mismatch'].items()),
        'avoidability': 'not_needed'}
    detail: dict[str, Any] = {'draw': info}

    def done(cls: str, reason: str = '') -> dict[str, Any]:
        row['class'], row['reason'] = cls, reason
        row['wall_s'] = time.monotonic() - t_wall
        return {'row': _finite(row), 'detail': _finite(detail), 'yaml': text}

    try:
        scn = scenario_from_dict(plain, source=plain['name'] + '.yaml')
    except ConfigError as exc:
        return done('invalid', str(exc))
    cfg = config_from_dict(scn.controller)
    plant = fm.model_from_dict(scn.plant_model)
    n = plant.n
    from ffsm_graph.scenario_params import initial_theta
    try:
        theta0 = initial_theta(scn)
    except ConfigError as exc:
        return done('invalid', str(exc))
    q0 = fm.configuration_at_rest(plant, np.asarray(theta0), float(scn.initial_state['psi0']))
    from ffsm_graph.scenario_loop import scenario_functions
    _, obst_fn = scenario_functions(scn)
    obs0 = obst_fn(0.0)[None, :, :] if scn.obstacles else np.zeros((1, 0, 5))
    reasons = screen(plant, q0, obs0, float(cfg.d_uf))
    if reasons:             # starts in conflict: ./ffsm run refuses it (check_start_clear)
        return done('unavoidable', ','.join(reasons))
    free = run_scenario_pure(scn, obstacles=False) if scn.obstacles else None
    if free is not None:
        obs_all = np.array([obst_fn(float(tk)) for tk in free.t])
        reasons = screen(plant, q0, obs_all, float(cfg.d_uf), q_free=free.q)
        if reasons:     # the obstacle-free arm's base meets an obstacle: counted, not run
            detail['twin_base_clearance_m'] = float(body_clearances(plant, free.q, obs_all)[:, :, 0].min())
            return done('unavoidable', ','.join(reasons))
    if mode == 'graph':
        tr = _graph_trace(scn, work_dir)
    else:
        tr = run_scenario_pure(scn, substep_clearance=substep_clearance)
    # the outages' twin: the same scenario with the link up throughout, obstacles kept (only where the
    # leader drops messages) -- what would the arm have done without the outage? An error the twin
    # has too (a reference beyond the torque limits, an avoidance) is not the outage's.
    nocf = (run_scenario_pure(scn, dropouts=False, substep_clearance=False)
            if cf_twin and scn.leader.get('dropouts') and not np.all(tr.link_up) else None)
    m = scenario_metrics(plant, tr, d_uf=float(cfg.d_uf), d_if=float(cfg.d_if), tau_max=_tau_limits(cfg, n),
                         settle_s=float(scn.evaluation['settle_s']), cf_timeout_s=float(cfg.cf_timeout), free=free,
                         nocf=nocf)
    if detour_yardstick and free is not None and m['encounters']:
        if free.qd is None:
            free = run_scenario_pure(scn, obstacles=False)
        _detour_yardstick(scn, tr, free, m['encounters'], cfg)
    detail.update({k: m[k] for k in ('min_clearance_per', 'status_counts', 'fallback_counts', 'outages', 'encounters')})
    for k in TABLE_COLUMNS:
        if k in m and k not in ('obstacles',):
            row[k] = m[k]
    row['fallback_counts'] = ';'.join(f'{k}={v}' for k, v in sorted(m['fallback_counts'].items()))
    outs = m['outages']
    row['cf_max_error_m'] = max((o['max_error_m'] for o in outs), default=math.nan)
    row['cf_excess_max_error_m'] = max((o['excess_max_error_m'] for o in outs if 'excess_max_error_m' in o),
                                       default=math.nan)
    rec = [o['recovery_s'] for o in outs]
    row['cf_recovery_max_s'] = max(rec, default=math.nan)
    row['cf_unrecovered'] = int(sum(1 for o in outs if not math.isfinite(o['recovery_s'])
                                    and not o.get('ongoing_at_end', False)))
    row['cf_untrackable'] = int(sum(1 for o in outs if not o.get('reference_trackable', True)))
    enc = [e for e in m['encounters'] if e['needed_m'] > 0]
    row['detour_m'] = max((e['detour_m'] for e in enc), default=math.nan)
    row['needed_m'] = max((e['needed_m'] for e in enc), default=math.nan)
    row['avoid_recovery_max_s'] = max((e['recovery_1mm_s'] for e in m['encounters']), default=math.nan)
    below = m['min_clearance_m'] < float(cfg.d_uf)
    cls = 'collision' if m['collisions'] > 0 else ('below_d_uf' if below else 'safe')
    if below and avoidability:
        if tr.qd is None:
            tr_av = run_scenario_pure(scn)
        else:
            tr_av = tr
        try:
            av = _avoidability(scn, tr_av, m, cfg)
        except ImportError as exc:
            av = {'avoidability': f'unavailable ({exc.name})'}
        except Exception as exc:  # noqa: BLE001 - the optimiser failing is reported, not fatal
            av = {'avoidability': f'error: {type(exc).__name__}: {exc}'[:200]}
        row.update(av)
    elif below:
        row['avoidability'] = 'not_checked'
    return done(cls)


def _graph_trace(scn, work_dir: str | None):
    """Run ``scn`` on the real node graph (its own leased domain) and read the bag back."""
    from ffsm_eval.campaign_metrics import trace_from_run
    from ffsm_graph.cmd_run import run_scenario
    from ffsm_eval.evaluation import load_run
    from ffsm_graph.scenario_loop import scenario_functions
    from ffsm_model import model as fm
    base = Path(work_dir) if work_dir else Path(tempfile.mkdtemp(prefix='ffsm-campaign-'))
    out = base / scn.name
    res = run_scenario(scn, out, evaluate=False, echo=False, force=True, progress_stream=open(os.devnull, 'w'))
    if res['code'] != 0:
        raise RuntimeError(f'graph run of {scn.name} failed (exit {res["code"]}); logs in {out / "logs"}')
    run = load_run(out / 'bag', fm.model_from_dict(scn.plant_model))
    ref, obst = scenario_functions(scn)
    tr = trace_from_run(run, ref, obst, scn.period_s)
    # the pure loop's ticks: t_k = k h for t_k < duration (the graph also records the final state)
    keep = tr.t < float(scn.run['duration_s']) - 0.5 * scn.period_s
    for f in ('t', 'q', 'ref', 'tau', 'obstacles', 'link_up', 'cf', 'status', 'fallback', 'step_ms'):
        setattr(tr, f, getattr(tr, f)[keep])
    return tr


def _worker_init() -> None:
    """A pool worker dies with the campaign: on Linux the kernel sends it SIGTERM when its parent
    exits (killed or not), so a killed campaign leaves no process computing lost results."""
    if sys.platform.startswith('linux'):
        import ctypes
        import signal
        try:
            ctypes.CDLL('libc.so.6', use_errno=True).prctl(1, int(signal.SIGTERM))    # PR_SET_PDEATHSIG
        except OSError:
            pass
        if os.getppid() == 1:           # the parent died before the call
            os._exit(1)


def _worker(args: tuple) -> dict[str, Any]:
    spec_data, source, index, mode, avoid, work_dir, substep, yardstick = args
    try:
        return evaluate_index(spec_data, source, index, mode, avoid, work_dir, substep,
                              detour_yardstick=yardstick)
    except Exception as exc:  # noqa: BLE001 - a crashed scenario is a result, not a lost one
        return {'row': {'index': index, 'name': f'{spec_data.get("name", "campaign")}-{index:04d}',
                        'class': 'error', 'reason': f'{type(exc).__name__}: {exc}'[:300]},
                'detail': {'traceback': traceback.format_exc()}, 'yaml': ''}


# ------------------------------------------------------------------------------------------- runner
def threading_main() -> bool:
    import threading
    return threading.current_thread() is threading.main_thread()


def _done_indices(out: Path) -> set[int]:
    got = set()
    for f in (out / 'results').glob('*.json'):
        try:
            got.add(int(json.loads(f.read_text())['row']['index']))
        except (ValueError, KeyError, OSError):
            continue
    return got


def _write_result(out: Path, res: dict[str, Any]) -> None:
    name = res['row']['name']
    if res.get('yaml'):
        (out / 'scenarios' / f'{name}.yaml').write_text(res['yaml'])
    tmp = out / 'results' / f'.{name}.json.tmp'
    tmp.write_text(json.dumps({'row': res['row'], 'detail': res['detail']}, indent=1))
    tmp.replace(out / 'results' / f'{name}.json')     # atomic: a killed campaign never leaves half a file


def _executor(workers: int, scheduler: str | None):
    """(submit(fn, arg) -> future, wait_any(futures) -> (done, pending), close())."""
    if scheduler:
        from dask.distributed import Client, LocalCluster
        from dask.distributed import wait as dwait
        if scheduler == 'local':
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=':0', silence_logs=40)
            client = Client(cluster)
        else:
            cluster, client = None, Client(scheduler)

        def close() -> None:
            client.close()
            if cluster is not None:
                cluster.close()
        return (lambda fn, a: client.submit(fn, a, pure=False),
                lambda fs: dwait(fs, return_when='FIRST_COMPLETED'), close)
    if workers <= 1:
        class _Now:
            def __init__(self, v): self._v = v
            def result(self): return self._v
        return (lambda fn, a: _Now(fn(a)), lambda fs: (set(fs), set()), lambda: None)
    import multiprocessing as mp
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context('spawn'), initializer=_worker_init)

    def close() -> None:
        procs_ = list(getattr(pool, '_processes', {}).values())    # stop the scenarios in flight too
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs_:
            if p.is_alive():
                p.terminate()
        for p in procs_:
            p.join(timeout=5)
    return (pool.submit, lambda fs: wait(fs, return_when=FIRST_COMPLETED), close)


def run_campaign(spec: CampaignSpec, out: Path, *, workers: int = 1, mode: str = 'pure',
                 scheduler: str | None = None, resume: bool = False, limit: int | None = None,
                 indices: Iterable[int] | None = None, avoidability: bool = True, substep_clearance: bool = False,
                 detour_yardstick: bool = False, say: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run the campaign into ``out``; returns the summary (also written to ``out/summary.json``)."""
    say = say or (lambda s: print(f'ffsm campaign: {s}', file=sys.stderr, flush=True))
    out = Path(out)
    if out.exists() and any(out.iterdir()) and not resume and not (out / 'campaign.yaml').exists():
        raise ConfigError('--out', f'{out} is not empty and holds no campaign (use another directory)')
    if out.exists() and (out / 'campaign.yaml').exists() and not resume and any((out / 'results').glob('*.json')):
        raise ConfigError('--out', f'{out} holds a campaign already: --resume to continue it, or another --out')
    for sub in ('scenarios', 'results', 'plots'):
        (out / sub).mkdir(parents=True, exist_ok=True)
    spec_yaml = yaml.safe_dump(spec.data, sort_keys=False)
    if (out / 'campaign.yaml').exists() and resume:
        if yaml.safe_load((out / 'campaign.yaml').read_text()) != yaml.safe_load(spec_yaml):
            raise ConfigError('--resume', f'{out}/campaign.yaml differs from {spec.source}: not the same campaign')
    (out / 'campaign.yaml').write_text(spec_yaml)
    total = spec.count if limit is None else min(limit, spec.count)
    done = _done_indices(out) if resume else set()
    todo = [i for i in range(total) if i not in done]
    if indices is not None:         # a chosen subset (e.g. a campaign's failures): drawn exactly as in the full run
        chosen = sorted(set(int(i) for i in indices))
        bad = [i for i in chosen if not 0 <= i < spec.count]
        if bad:
            raise ConfigError('--indices', f'outside 0..{spec.count - 1}', bad)
        total = len(chosen)
        todo = [i for i in chosen if i not in done]
    say(f'{spec.name}: {total} scenarios ({len(done)} done already, {len(todo)} to run), mode {mode}, '
        f'{"Dask " + scheduler if scheduler else f"{workers} worker process(es)"} -> {out}')
    work_dir = str(out / 'graph') if mode == 'graph' else None
    import signal

    def _term(signum, _frame):
        raise KeyboardInterrupt
    old_term = signal.signal(signal.SIGTERM, _term) if threading_main() else None
    submit, wait_any, close = _executor(workers, scheduler)
    t0 = time.monotonic()
    failures = 0
    finished = 0
    try:
        pending = set()
        queue = list(todo)
        width = max(1, workers) * 2
        while queue or pending:
            while queue and len(pending) < width:
                i = queue.pop(0)
                pending.add(submit(_worker, (spec.data, spec.source, i, mode, avoidability, work_dir,
                                             substep_clearance, detour_yardstick)))
            ready, pending = wait_any(pending)
            pending = set(pending)
            for f in ready:
                res = f.result()
                _write_result(out, res)
                finished += 1
                r = res['row']
                if r['class'] in ('collision', 'below_d_uf', 'error'):
                    failures += 1
                el = time.monotonic() - t0
                eta = el / finished * (len(todo) - finished)
                cl = r.get('min_clearance_m')
                cl_txt = f'{cl:.3f} m' if isinstance(cl, (int, float)) else str(cl)
                say(f'[{len(done) + finished}/{total}] {r["name"]}: {r["class"]}'
                    f'{" (" + r["reason"][:80] + ")" if r.get("reason") else ""}, clearance {cl_txt}; '
                    f'failures so far {failures}; ETA {eta:.0f} s')
    except KeyboardInterrupt:
        say(f'interrupted after {finished} scenario(s): every finished one is in {out / "results"}; '
            f'continue with --resume')
        raise
    finally:
        close()
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
    summary = summarise(out)
    say(f'done in {time.monotonic() - t0:.0f} s: {out / "report.md"}')
    return summary


# ------------------------------------------------------------------------------------------ summary
def _load_results(out: Path) -> list[dict[str, Any]]:
    res = []
    for f in sorted((out / 'results').glob('*.json')):
        res.append(json.loads(f.read_text()))
    res.sort(key=lambda r: r['row']['index'])
    return res


def _q(xs: Iterable[float], p: float) -> float | None:
    a = np.array([x for x in xs if math.isfinite(x)], float)
    return float(np.percentile(a, p)) if a.size else None


def summarise(out: Path) -> dict[str, Any]:
    """results/*.json -> results.csv, summary.json, report.md, plots/."""
    out = Path(out)
    if not (out / 'results').is_dir():
        raise ConfigError('--out', f'{out} holds no campaign results (no results/ folder)')
    results = _load_results(out)
    rows = [r['row'] for r in results]
    with open(out / 'results.csv', 'w', newline='') as fh:
        w = csv.DictWriter(fh, fieldnames=list(TABLE_COLUMNS), extrasaction='ignore')
        w.writeheader()
        for r in rows:
            w.writerow({**r, 'scenario': f'scenarios/{r["name"]}.yaml'})
    classes: dict[str, int] = {}
    for r in rows:
        classes[r['class']] = classes.get(r['class'], 0) + 1
    ran = [r for r in rows if r['class'] in ('safe', 'below_d_uf', 'collision')]
    ran_all = [r for r in rows if 'min_clearance_m' in r]
    with_obs = [r for r in ran if r.get('obstacles', 0) > 0]
    avoid = [r for r in ran if r['class'] != 'safe']
    av_counts: dict[str, int] = {}
    for r in avoid:
        av_counts[r.get('avoidability', '?')] = av_counts.get(r.get('avoidability', '?'), 0) + 1
    outages = [o for r in results if r['row'] in ran_all for o in r['detail'].get('outages', [])]
    encs = [e for r in results if r['row'] in ran for e in r['detail'].get('encounters', []) if _num(e['needed_m']) > 0]
    status: dict[str, int] = {}
    fallback: dict[str, int] = {}
    for r in results:
        for k, v in (r['detail'].get('status_counts') or {}).items():
            status[k] = status.get(k, 0) + int(v)
        for k, v in (r['detail'].get('fallback_counts') or {}).items():
            fallback[k] = fallback.get(k, 0) + int(v)
    cl = [_num(r['min_clearance_m']) for r in with_obs]
    worst = sorted(with_obs, key=lambda r: _num(r['min_clearance_m']))[:10]

    def cf_table(key, bins):
        """Per outage-length band, over the outages that began with the arm tracking (error under
        5 mm over the 0.5 s before: the predictor's figure, not an untrackable reference's) and had no
        obstacle encounter during them or the 2 s after."""
        tab = []
        for lo, hi in bins:
            sel = [o for o in outages if lo <= _num(o['length_s']) < hi and o.get('tracking_before', True)
                   and not o.get('_encounter') and o.get('reference_trackable', True)]
            if key is not None:
                sel = [o for o in sel if (o.get('_noise') == key if not isinstance(key, tuple)
                                          else (o.get('_family'), o.get('_noise')) == key)]
            errs = [_num(o['max_error_m']) for o in sel]
            # an outage still on at the end of the run has no recovery to measure: counted apart
            ended = [o for o in sel if not o.get('ongoing_at_end', False)]
            recs = [_num(o['recovery_s']) for o in ended]
            tab.append({'length_s': [lo, hi], 'outages': len(sel), 'max_error_median_m': _q(errs, 50),
                        'max_error_p90_m': _q(errs, 90), 'max_error_max_m': max(errs, default=None),
                        'recovery_p50_s': _q(recs, 50), 'recovery_p90_s': _q(recs, 90),
                        'recovery_max_s': max(recs, default=None),
                        'unrecovered': sum(1 for x in recs if not math.isfinite(x)),
                        'ongoing_at_end': len(sel) - len(ended)})
        return tab
    def cf_all_table(bins):
        """Per outage-length band, over every outage with a dropout-free twin (obstacles kept), whatever
        the arm was doing: the outage's own error (beyond the twin's) and the recovery against the
        twin; an unrecovered one with less than 2 s to the next outage, encounter or the end is
        counted as ``censored`` too."""
        tab = []
        for lo, hi in bins:
            sel = [o for o in outages if lo <= _num(o['length_s']) < hi and 'excess_max_error_m' in o]
            errs = [_num(o['excess_max_error_m']) for o in sel]
            ended = [o for o in sel if not o.get('ongoing_at_end', False)]
            recs = [_num(o['recovery_s']) for o in ended]
            never = [o for o in ended if not math.isfinite(_num(o['recovery_s']))]
            tab.append({'length_s': [lo, hi], 'outages': len(sel), 'excess_median_m': _q(errs, 50),
                        'excess_p90_m': _q(errs, 90), 'excess_max_m': max(errs, default=None),
                        'recovery_p50_s': _q(recs, 50), 'recovery_p90_s': _q(recs, 90),
                        'recovery_max_s': max(recs, default=None), 'unrecovered': len(never),
                        'censored': sum(1 for o in never if _num(o.get('window_s', math.inf)) < RECOVERY_WINDOW_S),
                        'ongoing_at_end': len(sel) - len(ended)})
        return tab
    for r in results:
        encs_r = r['detail'].get('encounters', [])
        for o in r['detail'].get('outages', []):
            o['_noise'] = r['row'].get('noise_std', 0.0)
            o['_family'] = r['row'].get('family', '')
            # an obstacle encounter during the outage or its recovery is not the predictor's error
            o['_encounter'] = any(_num(e['start_s']) < _num(o['end_s']) + 2.0 and _num(e['end_s']) > _num(o['start_s'])
                                  for e in encs_r)
    bins = [(0.0, 1.0), (1.0, 2.0), (2.0, 3.0), (3.0, 6.5)]
    ratios = [_num(e['detour_m']) / _num(e['needed_m']) for e in encs]
    # an encounter followed within 2 s by the next one (or the end) cannot show a 2 s recovery unless
    # it recovered inside its window: such censored ones are counted apart, not as failures
    enc_all = [e for r in results if r['row'] in ran for e in r['detail'].get('encounters', [])]
    arec = [_num(e['recovery_1mm_s']) for e in enc_all
            if _num(e.get('window_s', math.inf)) >= 2.0 or _num(e['recovery_1mm_s']) <= 2.0]
    arec_abs = [_num(e.get('recovery_1mm_abs_s', e['recovery_1mm_s'])) for e in enc_all
                if _num(e.get('window_s', math.inf)) >= 2.0 or _num(e.get('recovery_1mm_abs_s', math.inf)) <= 2.0]
    # the optimiser's yardstick (--detour-yardstick): the run's deviation over the window / the minimum
    ystick = [e for e in encs if 'yardstick_m' in e]
    yratio = [_num(e['yardstick_ratio']) for e in ystick if _num(e['yardstick_m']) > 0]
    # stricter: the run's detour over the whole encounter and the 2 s after (detour_m, which also
    # holds a catch-up after the window) against the optimiser's minimum over its window
    ywhole = [_num(e['detour_m']) / _num(e['yardstick_m']) for e in ystick if _num(e['yardstick_m']) > 0]
    summary = {
        'campaign': yaml.safe_load((out / 'campaign.yaml').read_text()).get('name') if (out / 'campaign.yaml').exists() else '',
        'scenarios': len(rows), 'classes': classes,
        'ran': len(ran), 'ran_with_obstacles': len(with_obs),
        'collision_scenarios': sum(1 for r in ran if r['class'] == 'collision'),
        'below_d_uf_scenarios': sum(1 for r in ran if r['class'] == 'below_d_uf'),
        'collision_rate_with_obstacles': (sum(1 for r in with_obs if r['class'] == 'collision') / len(with_obs)
                                          if with_obs else None),
        'avoidability': av_counts,
        'worst_clearance_m': min(cl, default=None),
        'clearance_p10_m': _q(cl, 10),
        'qp_status': status, 'fallbacks': fallback,
        'steps': sum(status.values()),
        'scenarios_with_iteration_cap': sum(1 for r in ran_all if _num(r.get('qp_iteration_cap')) > 0),
        'scenarios_with_fallback': sum(1 for r in ran_all if _num(r.get('fallbacks')) > 0),
        'step_ms_p50_median': _q([_num(r.get('step_ms_p50')) for r in ran_all], 50),
        'step_ms_p99_median': _q([_num(r.get('step_ms_p99')) for r in ran_all], 50),
        'step_ms_p99_max': _q([_num(r.get('step_ms_p99')) for r in ran_all], 100),
        'scenarios_median_step_over_period': sum(1 for r in ran_all if _num(r.get('step_ms_p50')) > 10.0),
        'tracking_rms_median_m': _q([_num(r.get('tracking_rms_m')) for r in ran_all], 50),
        'tracking_rms_p90_m': _q([_num(r.get('tracking_rms_m')) for r in ran_all], 90),
        'non_finite_ticks': sum(int(_num(r.get('non_finite')) or 0) for r in ran_all),
        'max_tau_ratio': _q([_num(r.get('max_tau_ratio')) for r in ran_all], 100),
        'cf_outages': len(outages),
        'cf_outages_tracking_before': sum(1 for o in outages if o.get('tracking_before', True)),
        'cf_outages_in_tables': sum(1 for o in outages if o.get('tracking_before', True) and not o.get('_encounter')
                                    and o.get('reference_trackable', True)),
        'cf_outages_with_encounter': sum(1 for o in outages if o.get('_encounter')),
        'cf_outages_untrackable': sum(1 for o in outages if not o.get('reference_trackable', True)),
        'cf_outages_cut': sum(1 for o in outages if not math.isfinite(_num(o['recovery_s']))
                              and _num(o.get('window_s', math.inf)) < RECOVERY_WINDOW_S),
        'cf_by_family_noise': {f'{fam} {nz}': cf_table((fam, nz), bins)
                               for fam, nz in sorted({(o['_family'], o['_noise']) for o in outages})},
        'cf_by_length': cf_table(None, bins),
        'cf_all_by_length': cf_all_table(bins),
        'cf_by_length_noise': {str(nz): cf_table(nz, bins) for nz in sorted({o['_noise'] for o in outages})},
        'cf_unrecovered': sum(1 for o in outages if not math.isfinite(_num(o['recovery_s']))
                              and not o.get('ongoing_at_end', False)),
        'cf_unrecovered_abs': sum(1 for o in outages if not math.isfinite(_num(o.get('recovery_abs_s', o['recovery_s'])))
                                  and not o.get('ongoing_at_end', False)),
        'cf_ongoing_at_end': sum(1 for o in outages if o.get('ongoing_at_end', False)),
        'encounters_needing_deviation': len(encs),
        'detour_ratio_median': _q(ratios, 50), 'detour_ratio_p90': _q(ratios, 90),
        'detour_median_m': _q([_num(e['detour_m']) for e in encs], 50),
        'needed_median_m': _q([_num(e['needed_m']) for e in encs], 50),
        'avoid_recovery_within_2s': (sum(1 for x in arec if x <= 2.0) / len(arec)) if arec else None,
        'avoid_recovery_within_2s_abs': (sum(1 for x in arec_abs if x <= 2.0) / len(arec_abs)) if arec_abs else None,
        'avoid_recovery_judged': len(arec), 'encounters': len(enc_all),
        'yardstick_encounters': len(ystick),
        'yardstick_none': sum(1 for e in ystick if not _num(e['yardstick_m']) > 0),
        'yardstick_ratio_median': _q(yratio, 50), 'yardstick_ratio_p90': _q(yratio, 90),
        'yardstick_whole_ratio_median': _q(ywhole, 50), 'yardstick_whole_ratio_p90': _q(ywhole, 90),
        'yardstick_median_m': _q([_num(e['yardstick_m']) for e in ystick], 50),
        'detour_window_median_m': _q([_num(e['detour_window_m']) for e in ystick], 50),
        'avoid_recovery_p90_s': _q(arec, 90),
        'worst': [{'name': r['name'], 'class': r['class'], 'min_clearance_m': r['min_clearance_m'],
                   'body': r.get('min_clearance_body'), 'avoidability': r.get('avoidability'),
                   'scenario': f'scenarios/{r["name"]}.yaml'} for r in worst],
        'errors': [{'name': r['name'], 'reason': r['reason']} for r in rows if r['class'] == 'error'],
    }
    for o in outages:
        o.pop('_noise', None)
        o.pop('_family', None)
        o.pop('_encounter', None)
    (out / 'summary.json').write_text(json.dumps(_finite(summary), indent=1))
    from ffsm_graph.campaign_report import write_report
    write_report(out, summary, results)
    return summary


# ---------------------------------------------------------------------------------------------- CLI
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('spec', help='campaign spec YAML (campaigns/standard.yaml, campaigns/quick.yaml)')
    p.add_argument('--out', required=True, help='output directory (results/, scenarios/, report.md, ...)')
    p.add_argument('--workers', type=int, default=1, help='parallel scenarios (processes, or Dask workers '
                   'of --scheduler local) [default 1]')
    p.add_argument('--mode', choices=('pure', 'graph'), default='pure',
                   help='pure: controller core + plant in-process (default); graph: the real node graph per scenario')
    p.add_argument('--scheduler', help='Dask scheduler address (tcp://host:8786), or "local" for a LocalCluster')
    p.add_argument('--resume', action='store_true', help='continue a campaign in --out: skip finished scenarios')
    p.add_argument('--limit', type=int, help='only the first K scenarios of the spec')
    p.add_argument('--indices', help='only these scenario indices of the spec, comma-separated (17,25,26): '
                   'each drawn exactly as in the full campaign')
    p.add_argument('--detour-yardstick', action='store_true',
                   help='for every encounter needing a deviation, also find the long-horizon optimiser\'s '
                        'minimum deviation (the yardstick for detours; tens of seconds per encounter)')
    p.add_argument('--no-avoidability', action='store_true',
                   help='skip the long-horizon avoidability check of the runs that come below d_uf')
    p.add_argument('--substep-clearance', action='store_true',
                   help='pure mode: also measure the clearance at every plant substep (about 2x the cost)')
    p.add_argument('--summarise-only', action='store_true', help='rewrite results.csv / summary / report from results/')


def _parse_indices(text: str) -> list[int]:
    try:
        return [int(x) for x in text.replace(' ', '').split(',') if x]
    except ValueError:
        raise ConfigError('--indices', 'comma-separated integers', text) from None


def main(args: argparse.Namespace) -> int:
    try:
        if args.workers < 1:
            raise ConfigError('--workers', 'must be >= 1', args.workers)
        if args.summarise_only:
            summarise(Path(args.out))
            return 0
        spec = load_spec(args.spec)
        s = run_campaign(spec, Path(args.out), workers=args.workers, mode=args.mode, scheduler=args.scheduler,
                         resume=args.resume, limit=args.limit,
                         indices=_parse_indices(args.indices) if args.indices else None, avoidability=not args.no_avoidability,
                         substep_clearance=args.substep_clearance, detour_yardstick=args.detour_yardstick)
    except ConfigError as exc:
        print(f'ffsm campaign: error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    print(json.dumps({k: s[k] for k in ('scenarios', 'classes', 'collision_scenarios', 'below_d_uf_scenarios',
                                        'worst_clearance_m', 'fallbacks', 'scenarios_with_iteration_cap')},
                     default=str))
    return 1 if s['errors'] else 0
