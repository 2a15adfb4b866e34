"""Why did an avoidance fail? One campaign scenario (or scenario file) through the pure loop, with the
controller's damper rows recorded. A measurement, not a test:

    .venv/bin/python tools/avoid_diag.py campaigns/standard.yaml 26 [--json OUT] [--plot PNG] ['{"Np": 40}']
    .venv/bin/python tools/avoid_diag.py ros2_ws/scenarios/paper.yaml

Printed per run: the minimum clearance (control ticks and plant substeps), its body and obstacle,
the obstacle's speed, and, for that (obstacle, body) pair over the 1.5 s before the minimum: the
closing speed -d_dot, the deceleration the torque limits give the body's nearest point away from the
obstacle (the controller's own ``_stopping_distance``), the stopping distance v^2 / 2a it implies
against the clearance left, when the pair's first damper row came on (and at what clearance), the
horizon (Np h, and how far the obstacle moves over it), and whether the torques were saturated.
"""
from __future__ import annotations

import json
import math
import sys

import numpy as np

from ffsm_model.clearance import body_clearances
from ffsm_graph.scenario import load_scenario, scenario_from_dict
from ffsm_graph.scenario_loop import run_scenario_pure
from ffsm_model import model as fm
from ffsm_nmpc_node import mpc as mpc_mod
from ffsm_nmpc_node.dampers import clearances

BODY = ['base', 'link1', 'link2']


def load(argv: list[str]):
    if argv[0].startswith('campaigns/') or 'campaign' in argv[0] and len(argv) > 1 and argv[1].isdigit():
        from ffsm_graph.campaign_spec import draw_scenario, load_spec, scenario_dict
        spec = load_spec(argv[0])
        d = scenario_dict(draw_scenario(spec, int(argv[1])))
        rest = argv[2:]
        return d, rest
    scn = load_scenario(argv[0])
    return scn.to_dict(), argv[1:]


def main(argv: list[str]) -> dict:
    out_json = plot = None
    if '--json' in argv:
        i = argv.index('--json'); out_json = argv[i + 1]; del argv[i:i + 2]
    if '--plot' in argv:
        i = argv.index('--plot'); plot = argv[i + 1]; del argv[i:i + 2]
    d, rest = load(argv)
    if rest:
        d.setdefault('controller', {}).update(json.loads(rest[0]))
    scn = scenario_from_dict(d, source=d.get('name', 'scenario') + '.yaml')
    rec: list[dict] = []
    orig = mpc_mod.NmpcController.step

    def step(self, t, q, qd, reference, obstacles=None, mode='track'):
        self.record_qp = True
        res = orig(self, t, q, qd, reference, obstacles, mode)
        damp = self.last_qp['damp'] if self.last_qp else None
        obs = np.zeros((0, 5)) if obstacles is None else np.asarray(obstacles, float).reshape(-1, 5)
        rec.append({'t': t, 'obs': obs.copy(), 'rows': 0 if damp is None else int(damp.rows.size),
                    'pairs': set() if damp is None else set(int(p) for p in damp.pairs),
                    'clamped': bool(res.clamped), 'ctrl': self, 'slack': float(res.max_slack),
                    'hard': bool(damp is not None and damp.weight.size and damp.weight.max() >= self.config.slack_weight_hard)})
        return res
    mpc_mod.NmpcController.step = step
    try:
        tr = run_scenario_pure(scn, substep_clearance=True)
    finally:
        mpc_mod.NmpcController.step = orig
    plant = fm.model_from_dict(scn.plant_model)
    cfg = rec[0]['ctrl'].config
    cl = body_clearances(plant, tr.q, tr.obstacles)                # (K, m, 1+n)
    flat = cl.reshape(cl.shape[0], -1)
    k = int(np.argmin(flat.min(axis=1)))
    j, b = divmod(int(np.argmin(flat[k])), cl.shape[2])
    t = tr.t
    ob = tr.obstacles[:, j]
    speed = float(np.hypot(ob[k, 2], ob[k, 3]))
    d_jb = cl[:, j, b]
    h = float(cfg.h)
    ddot = np.gradient(d_jb, h)
    ctrl = rec[0]['ctrl']
    n = plant.n
    bc = (b - 1) if b > 0 else n                                   # the controller's body index
    # the controller's torque-limited deceleration of this body away from this obstacle
    w0 = max(0, k - int(1.5 / h))
    caps = np.full(cl.shape[0], np.nan)
    for kk in range(w0, k + 1):
        q, qd = tr.q[kk], tr.qd[kk]
        th, thd = q[3:], qd[3:]
        ev = ctrl.bm.evaluate(th[None], thd[None], np.zeros(1), dynamics=True)
        offset = q[0:2] - ev['points'][0, 0] if abs(q[2]) < 0 else None
        from ffsm_nmpc_node.dampers import rotate
        offset = q[0:2] - rotate(q[2], ev['points'][0, 0])
        o = np.concatenate([ob[kk, 0:2] - offset, ob[kk, 4:5]])[None, None]
        c1 = clearances({kx: ev[kx] for kx in ('points', 'dpoints', 'corners', 'a')}, np.array([q[2]]), o)
        _, cap = ctrl._stopping_distance(ev, c1, 0, ob[kk][None], thd, with_cap=True)
        caps[kk] = cap[0, bc]
    # damper rows of this pair: the controller orders obstacles by clearance; find the pair by body
    # and by the obstacle being the one handled (record the sorted position via distance ranking)
    B = n + 1
    active = np.zeros(cl.shape[0], bool)
    for kk, r in enumerate(rec[:cl.shape[0]]):
        if not r['pairs']:
            continue
        m_ = r['obs'].shape[0]
        # rank of obstacle j among the ones the controller saw (nearest first, as in _dampers)
        rank = int(np.argsort(cl[kk].min(axis=1), kind='stable').tolist().index(j)) if m_ > 1 else 0
        active[kk] = any(p == rank * B + bc for p in r['pairs'])
    win = slice(w0, k + 1)
    act_idx = np.flatnonzero(active[win])
    first = w0 + int(act_idx[0]) if act_idx.size else None
    # the last time the pair was clear of any damper before the minimum (continuous activity)
    if first is not None:
        kk = k
        while kk > w0 and active[kk - 1]:
            kk -= 1
        first_cont = kk if active[kk] else None
    else:
        first_cont = None
    vclose = np.maximum(-ddot, 0.0)
    stop = vclose ** 2 / (2 * caps)
    # the first tick in the window at which the stopping distance exceeded the clearance left above d_uf
    late = np.flatnonzero(stop[win] > d_jb[win] - cfg.d_uf)
    sat = np.array([r['clamped'] for r in rec[:cl.shape[0]]])
    tau_ratio = np.max(np.abs(tr.tau) / np.asarray(cfg.per_joint('tau_max', n)), axis=1)
    ee = fm.end_effector_position(plant, tr.q)
    slack = np.array([r['slack'] for r in rec[:cl.shape[0]]])
    hard = np.array([r['hard'] for r in rec[:cl.shape[0]]])
    err = np.linalg.norm(ee - tr.ref, axis=1)
    sl = np.flatnonzero((slack[win] > 1e-4) & active[win])
    ee_ob = float(np.hypot(*(ee[k] - ob[k, :2])) - ob[k, 4])
    res = {
        'scenario': d.get('name'), 'min_clearance_m': float(d_jb[k]), 'min_substep_m': float(tr.min_clearance_substep_m),
        't_min_s': float(t[k]), 'body': BODY[b] if b < len(BODY) else f'link{b}', 'obstacle': j,
        'obstacle_speed': speed, 'obstacle_radius': float(ob[k, 4]),
        'obstacle_motion': scn.obstacles[j].get('motion', {}).get('type') if isinstance(scn.obstacles[j].get('motion'), dict) else str(scn.obstacles[j].get('type', '')),
        'ee_clearance_at_min_m': ee_ob,
        'max_closing_speed': float(vclose[win].max()), 'closing_speed_at_activation': float(vclose[first_cont]) if first_cont is not None else math.nan,
        'cap_min': float(np.nanmin(caps[win])), 'cap_median': float(np.nanmedian(caps[win])),
        'first_row_s_before_min': float(t[k] - t[first]) if first is not None else math.nan,
        'rows_on_continuously_s_before_min': float(t[k] - t[first_cont]) if first_cont is not None else math.nan,
        'clearance_at_activation_m': float(d_jb[first_cont]) if first_cont is not None else math.nan,
        'stop_exceeds_gap_s_before_min': float(t[k] - t[w0 + late[0]]) if late.size else math.nan,
        'tau_saturated_share_window': float(np.mean(tau_ratio[win] > 0.999)),
        'slack_steps_window': int(sl.size), 'max_slack_window': float(slack[win].max()),
        'clearance_first_slack_m': float(d_jb[w0 + sl[0]]) if sl.size else math.nan,
        'hard_rows_from_s_before_min': float(t[k] - t[w0 + np.flatnonzero(hard[win])[0]]) if hard[win].any() else math.nan,
        'tracking_error_at_activation_m': float(err[first_cont]) if first_cont is not None else math.nan,
        'horizon_s': cfg.Np * h, 'obstacle_travel_over_horizon_m': speed * cfg.Np * h,
        'tau_max': list(cfg.per_joint('tau_max', n)),
    }
    for key, v in res.items():
        print(f'{key:36s} {v:.4f}' if isinstance(v, float) else f'{key:36s} {v}')
    if out_json:
        with open(out_json, 'w') as f:
            json.dump({**res, 't': t[win].tolist(), 'd': d_jb[win].tolist(), 'vclose': vclose[win].tolist(),
                       'cap': caps[win].tolist(), 'active': active[win].tolist(),
                       'tau_ratio': tau_ratio[win].tolist()}, f)
    if plot:
        import matplotlib
        matplotlib.use('Agg')
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
        tw = t[win] - t[k]
        ax[0].plot(tw, d_jb[win], label=f'clearance {res["body"]}-obs{j}')
        ax[0].axhline(cfg.d_uf, color='r', ls='--', lw=0.8, label='d_uf')
        ax[0].axhline(0, color='k', lw=0.6)
        ax[0].fill_between(tw, 0, d_jb[win].max(), where=active[win], alpha=0.15, label='damper row on')
        ax[0].legend(fontsize=7); ax[0].set_ylabel('m')
        ax[1].plot(tw, vclose[win], label='closing speed -d_dot')
        ax[1].plot(tw, np.sqrt(np.maximum(2 * caps[win] * (d_jb[win] - cfg.d_uf), 0)), label='sqrt(2 a (d - d_uf))')
        ax[1].legend(fontsize=7); ax[1].set_ylabel('m/s')
        ax[2].plot(tw, tau_ratio[win], label='max |tau| / tau_max')
        ax[2].legend(fontsize=7); ax[2].set_xlabel('t - t_min [s]')
        fig.suptitle(f'{res["scenario"]}: {res["body"]} vs obstacle {j} ({speed:.2f} m/s)', fontsize=9)
        fig.tight_layout(); fig.savefig(plot, dpi=90)
    return res


if __name__ == '__main__':
    main(sys.argv[1:])
