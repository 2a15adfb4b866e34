"""Classify the communication-failure outages of campaign scenarios (issue 14): a measurement, not a test.

    nice -n 19 .venv/bin/python tools/cf_classify.py campaigns/standard.yaml [--indices 5 6 ..] [--json out.json]

Default scenario set: every scenario of the spec that has CF windows, no obstacle and passes the
validation (the obstacle-free CF cases; drawn from (seed, index) alone). Per scenario the pure loop
(``run_scenario_pure``'s setup) is run twice: as drawn, recording the reference the controller used
and its mode at every tick, and the *twin*: the same scenario without any dropout (same noise). The
outages are the campaign's (``campaign_metrics.scenario_metrics``: the controller in CF). Per outage:

- ``pred_err``: max distance between the reference the controller tracked (R[0], for t + h) and the
  true reference r(t + h) over the ticks of the outage where it was not braking [m];
- ``braked``: seconds of the outage in brake mode;
- ``twin_err``: max error of the twin (no outage) over the outage and the 2 s after (``twin_to_next``:
  up to the next outage or the end), and the error over the 0.5 s before the outage [m];
- ``window``: time from the link's return to the next outage or the end of the run [s].

Class (first that applies): (c) torque-limited reference: the twin's error over the outage and 2 s
after, or the run's error before it, exceeds 10 mm, or the outage never recovered and the twin is
over 10 mm before the next outage; (a) predictor wrong: pred_err > 10 mm; (b) braked; (d) metrics: the
recovery window is shorter than 1 s (cut by the next outage or the end); ok: none of these.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

RECOVERED_M = 0.01


def _scenarios(spec, indices):
    from ffsm_graph.campaign_spec import draw_scenario, scenario_dict
    from ffsm_graph.scenario import scenario_from_dict
    from ffsm_nmpc_node.config import ConfigError
    for i in indices:
        d = scenario_dict(draw_scenario(spec, i))
        if d.get('obstacles') or not d['leader'].get('dropouts', {}).get('windows'):
            continue
        try:
            scn = scenario_from_dict(d, source=d['name'] + '.yaml')
            from ffsm_graph.scenario_params import initial_theta
            initial_theta(scn)
        except (ConfigError, ValueError):
            continue
        yield i, d, scn


def run_recorded(scn):
    """The pure loop of ``run_scenario_pure`` with the controller's reference and mode recorded."""
    from ffsm_graph.scenario_loop import _RecordingLeader, initial_state, scenario_functions
    from ffsm_graph.scenario_params import node_parameters
    from ffsm_model import model as fm
    from ffsm_eval.closed_loop import run_closed_loop
    from ffsm_nmpc_node.config import config_from_dict
    from ffsm_nmpc_node.mpc import NmpcController
    params = node_parameters(scn)
    sim = params['ffsm_sim']
    model = fm.model_from_dict(scn.model)
    plant_model = fm.model_from_dict(scn.plant_model)
    cfg = config_from_dict(scn.controller)
    ref, _ = scenario_functions(scn)
    q0, qd0 = initial_state(sim, plant_model)
    ctrl = NmpcController(model, cfg)
    rec = {'R0': [], 'brake': []}
    step = ctrl.step

    def recorded(t, q, qd, R, obstacles=None, mode='track'):
        rec['R0'].append(np.asarray(R, float)[0].copy())
        rec['brake'].append(mode == 'brake')
        return step(t, q, qd, R, obstacles, mode=mode)
    ctrl.step = recorded  # type: ignore[method-assign]
    leader = _RecordingLeader(params['virtual_leader'])
    log = run_closed_loop(model, cfg, float(scn.run['duration_s']), reference=lambda t: ref(t), q0=q0, qd0=qd0,
                          substeps=int(sim['substeps']), controller=ctrl, plant_model=plant_model, leader=leader)
    return log, np.asarray(leader.published, bool), np.array(rec['R0']), np.array(rec['brake']), cfg, plant_model, ref


def required_torque(plant_model, q0, traj, t_end, dt=0.002):
    """Torque ratio the reference demands: the arm moved *exactly* along the reference (generalized
    Jacobian under zero momentum, the plant's model, from the run's initial configuration; a
    proportional term of 20 / s removes the integration drift), tau = H(theta) theta'' + c(theta,
    theta') by central differences. Returns (t (K,), |tau| (K, n)) [s, N m]; inf near a singularity."""
    from ffsm_model import model as fm
    n = plant_model.n
    lk = plant_model.links[-1]
    q = np.asarray(q0, float).copy()
    ts = np.arange(0.0, t_end, dt)
    th, thd = [], []

    def rate(q, t):
        J = fm.generalized_jacobian(plant_model, q, n, lk.a + lk.b)
        e = np.asarray(traj.position(t), float) - fm.end_effector_position(plant_model, q)
        v = np.asarray(traj.velocity(t), float) + 20.0 * e
        if abs(np.linalg.det(J)) < 1e-9:
            return None
        w = np.linalg.solve(J, v)
        return np.concatenate([fm.base_velocity(plant_model, q, w), w])
    for t in ts:
        k1 = rate(q, t)
        if k1 is None:
            break
        th.append(q[3:].copy())
        thd.append(k1[3:].copy())
        k2 = rate(q + 0.5 * dt * k1, t + 0.5 * dt)
        if k2 is None:
            break
        q = q + dt * k2
    th, thd = np.array(th), np.array(thd)
    K = len(th)
    tau = np.full((ts.size, n), np.inf)
    if K >= 3:
        thdd = np.gradient(thd, dt, axis=0)
        H, c = fm.reduced_dynamics_terms(plant_model, th, thd)
        tau[:K] = np.abs(np.einsum('kij,kj->ki', H, thdd) + c)
    return ts, tau


def classify(spec, indices, quiet=False):
    from ffsm_eval.campaign_metrics import Trace, scenario_metrics
    from ffsm_graph.scenario import scenario_from_dict
    rows = []
    for i, d, scn in _scenarios(spec, indices):
        t0 = time.time()
        log, up, R0, brake, cfg, pm, ref = run_recorded(scn)
        d2 = json.loads(json.dumps(d))
        d2['leader']['dropouts'] = {'windows': []}
        twin = run_recorded(scenario_from_dict(d2, source=d2['name'] + '.yaml'))[0]
        h = cfg.h
        tr = Trace(t=log.t, q=log.q, ref=log.ref, tau=log.tau, obstacles=np.zeros((log.t.size, 0, 5)), link_up=up,
                   cf=np.asarray(log.lambda_cf) >= 0.5, status=np.asarray(log.status, float),
                   fallback=np.asarray(log.fallback, float), step_ms=np.full(log.t.size, np.nan))
        m = scenario_metrics(pm, tr, d_uf=cfg.d_uf, d_if=cfg.d_if, tau_max=np.asarray(cfg.per_joint('tau_max', pm.n)),
                             settle_s=float(scn.evaluation['settle_s']), cf_timeout_s=cfg.cf_timeout)
        from virtual_leader.trajectories import trajectory_from_dict
        ts, tau_req = required_torque(pm, log.q[0], trajectory_from_dict(scn.leader['trajectory'], 'trajectory'),
                                      float(scn.run['duration_s']))
        tau_lim = float(cfg.per_joint('tau_max', pm.n)[0])
        r_next = np.asarray(ref(log.t + h), float)
        perr = np.linalg.norm(R0 - r_next, axis=1)
        traj = d['leader']['trajectory']
        noise = float(scn.leader.get('noise_std', 0.0))
        outs = m['outages']
        for n_o, o in enumerate(outs):
            a = int(round(o['start_s'] / h))
            b = int(round(o['end_s'] / h))
            nxt = int(round(outs[n_o + 1]['start_s'] / h)) if n_o + 1 < len(outs) else log.t.size
            sel = slice(a, b)
            nb = ~brake[sel]
            w_end = min(log.t.size, b + int(round(2.0 / h)))
            row = {'index': i, 'name': d['name'], 'family': traj['type'], 'noise': noise,
                   'tau_max': float(scn.controller.get('tau_max', [10.0])[0]),
                   'start_s': o['start_s'], 'length_s': o['length_s'], 'max_err': o['max_error_m'],
                   'recovery_s': o['recovery_s'], 'err_before': o['error_before_m'],
                   'pred_err': float(perr[sel][nb].max()) if np.any(nb) else 0.0,
                   'braked_s': float(np.sum(brake[sel]) * h),
                   'twin_err': float(twin.err[a:w_end].max()),
                   'twin_before': float(twin.err[max(0, a - 50):a].max()) if a > 0 else math.nan,
                   'twin_to_next': float(twin.err[a:max(w_end, nxt)].max()),
                   'window_s': float((nxt - b) * h),
                   'tau_need': float(tau_req[(ts >= o['start_s'] - 0.5) & (ts < o['end_s'] + 2.0)].max()) / tau_lim,
                   'predictors': sorted({int(x) for x in np.asarray(log.predictor)[sel]})}
            if row['twin_err'] > RECOVERED_M or not (row['err_before'] < RECOVERED_M) or (
                    not math.isfinite(row['recovery_s']) and row['twin_to_next'] > RECOVERED_M):
                row['cls'] = 'c'
            elif row['pred_err'] > RECOVERED_M:
                row['cls'] = 'a'
            elif row['braked_s'] > 0:
                row['cls'] = 'b'
            elif row['window_s'] < 1.0 and not math.isfinite(row['recovery_s']):
                row['cls'] = 'd'
            else:
                row['cls'] = 'ok'
            rows.append(row)
            if not quiet:
                print(f"{d['name']} {traj['type']:12s} noise {1e3 * noise:g} mm tau {row['tau_max']:.1f} "
                      f"[{o['start_s']:.2f}+{o['length_s']:.2f} s] max {1e3 * o['max_error_m']:.1f} mm "
                      f"pred {1e3 * row['pred_err']:.1f} mm brake {row['braked_s']:.2f} s twin "
                      f"{1e3 * row['twin_err']:.1f} / {1e3 * row['twin_to_next']:.1f} mm need {row['tau_need']:.2f} before {1e3 * o['error_before_m']:.1f} mm rec "
                      f"{o['recovery_s']:.2f} s win {row['window_s']:.2f} s pred {row['predictors']} -> {row['cls']}",
                      flush=True)
        if not quiet:
            print(f"  ({d['name']}: {time.time() - t0:.0f} s, twin RMS {1e3 * float(np.sqrt(np.mean(twin.err[100:] ** 2))):.1f} mm, "
                  f"exact tracking needs {float(tau_req.max()) / tau_lim:.2f} x tau_max)",
                  flush=True)
    return rows


def summary(rows) -> str:
    out = []
    cls = {}
    for r in rows:
        cls.setdefault(r['cls'], []).append(r)
    out.append(f'{len(rows)} outages: ' + ', '.join(f'{k} {len(v)}' for k, v in sorted(cls.items())))
    fams = sorted({r['family'] for r in rows})
    out.append('| family | noise | length | outages | class c (arm) | max err median / max [mm] (not c) | '
               'recovery p90 / max [s] (not c) | unrecovered (not c) |')
    out.append('|---|---|---|---|---|---|---|---|')
    for f in fams:
        for nz in sorted({r['noise'] for r in rows}):
            for lo, hi in ((0, 1), (1, 2), (2, 3), (3, 6.5)):
                sel = [r for r in rows if r['family'] == f and r['noise'] == nz and lo <= r['length_s'] < hi]
                if not sel:
                    continue
                nc = [r for r in sel if r['cls'] != 'c']
                mx = [1e3 * r['max_err'] for r in nc]
                rec = [r['recovery_s'] for r in nc if math.isfinite(r['recovery_s'])]
                unrec = sum(1 for r in nc if not math.isfinite(r['recovery_s']))
                out.append(f"| {f} | {1e3 * nz:g} mm | {lo}-{hi} s | {len(sel)} | {len(sel) - len(nc)} | "
                           + (f"{np.median(mx):.1f} / {max(mx):.1f}" if mx else '-') + ' | '
                           + (f"{np.percentile(rec, 90):.2f} / {max(rec):.2f}" if rec else '-') + f' | {unrec} |')
    return '\n'.join(out)


def main(argv=None) -> int:
    from ffsm_graph.campaign_spec import load_spec
    ap = argparse.ArgumentParser(prog='tools/cf_classify.py')
    ap.add_argument('spec')
    ap.add_argument('--indices', nargs='*', type=int)
    ap.add_argument('--json')
    ap.add_argument('--set', dest='extra', nargs='*', default=[], help='controller overrides key=value (all scenarios)')
    args = ap.parse_args(argv)
    spec = load_spec(args.spec)
    if args.extra:
        import yaml
        base = spec.data.setdefault('base', {}).setdefault('controller', {})
        for kv in args.extra:
            k, v = kv.split('=', 1)
            base[k] = yaml.safe_load(v)
    idx = args.indices if args.indices else range(spec.count)
    t0 = time.time()
    rows = classify(spec, idx)
    print(summary(rows))
    print(f'({time.time() - t0:.0f} s)')
    if args.json:
        with open(args.json, 'w') as fh:
            json.dump(rows, fh, indent=1, default=float)
    return 0


if __name__ == '__main__':
    sys.exit(main())
