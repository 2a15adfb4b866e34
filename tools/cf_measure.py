"""Communication-failure measurement on the pure closed loop (no ROS): a measurement, not a test.

    .venv/bin/python tools/cf_measure.py [--predictors auto circle poly] [--seeds 3] [--long]

Randomized outages on four smooth reference families with no obstacle near: the paper circle
(R 1 m, 1 rad/s), an ellipse (1.1 x 0.9 m, 0.6 rad/s), a 2:3 Lissajous curve and a figure-eight,
each tracked within 0.3 mm without an outage (the ellipse 1.1 x 0.8 m at 0.8 rad/s and the
figure-eight of ``figure_eight_bursty`` saturate the 10 N m torques with no outage at all: 72 mm and
25 mm, so they would measure the arm, not the predictor). Per (family, outage duration 2 s / 3 s, pose noise 0 / 2 mm,
seed) one run with two outages: the first starts at a random time in [6, 7] s (the predictor has a
history), the second 4-5 s after the first ends; the run ends 3 s after the second. The leader's
noise (``virtual_leader.dropouts.noise_offsets``) is on the pose and on every preview point.

Printed per family x duration x noise x predictor: max EE error during the outage (median and max
over the outages) and the recovery time after the link returns (error under 10 mm from then on until
the next outage or the end of the run; ``never`` counted separately): p50 / p90 / max.

``--long``: the 6 s outage on the paper circle ([5, 11] s, run to 16 s; ``--outage`` / ``--after``
change the 6 s / 5 s): the time after the link's return until the error is under 1 mm and stays
there.

Runs on the code importable as ``ffsm_nmpc_node`` (so ``PYTHONPATH=<old checkout>/ffsm_nmpc_node``
measures an older version with the same script).
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np

from ffsm_model import model as fm
from ffsm_eval.closed_loop import on_reference_velocity, run_closed_loop
from ffsm_model.ik import initial_configuration
from ffsm_nmpc_node.config import NmpcConfig
from virtual_leader import trajectories as tj
from virtual_leader.dropouts import DropoutSchedule, noise_offsets

FAMILIES = {
    'circle': lambda: tj.circle(),
    'ellipse': lambda: tj.ellipse(a=1.1, b=0.9, omega=0.6),
    'lissajous': lambda: tj.lissajous(center=(0.9, 0.0), amplitude=(0.3, 0.4), omega=(0.4, 0.6),
                                      phase=(0.0, 0.5)),
    'figure_eight': lambda: tj.figure_eight(center=(1.1, 0.0), amplitude=(0.4, 0.3), omega=0.5),
}
RECOVERED_M = 0.010


def outage_windows(seed: int, duration: float) -> tuple[tuple[tuple[float, float], ...], float]:
    rng = np.random.default_rng(seed)
    a1 = round(float(rng.uniform(6.0, 7.0)), 2)
    a2 = round(a1 + duration + float(rng.uniform(4.0, 5.0)), 2)
    return ((a1, a1 + duration), (a2, a2 + duration)), a2 + duration + 3.0


def measure_run(model, cfg: NmpcConfig, traj, windows, t_end: float, noise_std: float, seed: int,
                threshold: float = RECOVERED_M):
    h = cfg.h
    drop = DropoutSchedule(windows=windows)
    ref = lambda t: np.asarray(traj.position(t), float)  # noqa: E731
    link_up = lambda t: bool(drop.link_up(int(round(t / h)), t))  # noqa: E731
    noise = ((lambda k: noise_offsets(seed, k, noise_std, (cfg.Np + 1, 2))) if noise_std > 0 else None)
    q0 = initial_configuration(model, ref(0.0))
    qd0 = on_reference_velocity(model, q0, traj.velocity(0.0))
    log = run_closed_loop(model, cfg, t_end, reference=ref, link_up=link_up, q0=q0, qd0=qd0, noise=noise)
    out = []
    for i, (a, b) in enumerate(windows):
        nxt = windows[i + 1][0] if i + 1 < len(windows) else math.inf
        during = (log.t >= a) & (log.t < b)
        after = (log.t >= b) & (log.t < nxt)
        e = log.err[after]
        bad = np.flatnonzero(e >= threshold)
        if bad.size == 0:
            rec = 0.0
        elif bad[-1] + 1 < e.size and e.size * h > bad[-1] * h + 0.5:
            rec = float((bad[-1] + 1) * h)        # under the threshold from then on (>= 0.5 s seen)
        else:
            rec = math.inf
        out.append({'max_mm': 1e3 * float(log.err[during].max()), 'recovery_s': rec,
                    'err_at_start_mm': 1e3 * float(log.err[log.t >= a][0])})
    return out, log


def fmt_rec(r: list[float]) -> str:
    fin = np.array([x for x in r if math.isfinite(x)])
    never = len(r) - fin.size
    if not fin.size:
        return f'never {never}/{len(r)}'
    s = (f'p50 {np.percentile(fin, 50):.2f} p90 {np.percentile(fin, 90):.2f} max {fin.max():.2f}')
    return s + (f', never {never}/{len(r)}' if never else '')


def campaign(args) -> None:
    model = fm.default_model()
    print(f'| family | outage | noise | predictor | max err median [mm] | max err max [mm] | '
          f'recovery < 10 mm [s] |')
    print('|---|---|---|---|---|---|---|')
    totals: dict[str, list] = {}
    for fam in args.families:
        traj = FAMILIES[fam]()
        for dur in args.durations:
            for std in args.noise:
                for pred in args.predictors:
                    cfg = NmpcConfig(predictor=pred, **dict(args.extra))
                    mx, rec = [], []
                    for s in range(args.seeds):
                        seed = 1000 * s + int(10 * dur) + (7 if std else 0)
                        windows, t_end = outage_windows(seed, dur)
                        res, _ = measure_run(model, cfg, traj, windows, t_end, std, seed)
                        mx += [r['max_mm'] for r in res]
                        rec += [r['recovery_s'] for r in res]
                    totals.setdefault(pred, []).extend(rec)
                    print(f'| {fam} | {dur:g} s | {1e3 * std:g} mm | {pred} | {np.median(mx):.1f} | '
                          f'{max(mx):.1f} | {fmt_rec(rec)} |', flush=True)
    for pred, rec in totals.items():
        print(f'all outages, {pred}: recovery < 10 mm [s] {fmt_rec(rec)}')


def long_outage(args) -> None:
    model = fm.default_model()
    traj = FAMILIES['circle']()
    for pred in args.predictors:
        cfg = NmpcConfig(predictor=pred, **dict(args.extra))
        b = 5.0 + args.outage
        res, log = measure_run(model, cfg, traj, ((5.0, b),), b + args.after, 0.0, 0, threshold=1e-3)
        after = log.t >= b
        first = np.flatnonzero(after & (log.err < 1e-3))
        t_first = float(log.t[first[0]] - b) if first.size else math.inf
        print(f'{args.outage:g} s outage on the paper circle, {pred}: max error during {res[0]["max_mm"]:.0f} mm; after '
              f'the return: first under 1 mm at +{t_first:.2f} s, under 1 mm for good from '
              f'+{res[0]["recovery_s"]:.2f} s; max error in the last 2 s '
              f'{1e3 * log.err[log.t >= b + args.after - 2.0].max():.3f} mm; error at the return '
              f'{1e3 * log.err[after][0]:.0f} mm', flush=True)


def _kv(s: str):
    k, v = s.split('=', 1)
    if v.lower() in ('true', 'false'):
        return k, v.lower() == 'true'
    try:
        return k, int(v)
    except ValueError:
        try:
            return k, float(v)
        except ValueError:
            return k, v


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog='tools/cf_measure.py')
    ap.add_argument('--predictors', nargs='+', default=['auto', 'circle', 'poly'])
    ap.add_argument('--families', nargs='+', default=list(FAMILIES), choices=list(FAMILIES))
    ap.add_argument('--durations', nargs='+', type=float, default=[2.0, 3.0])
    ap.add_argument('--noise', nargs='+', type=float, default=[0.0, 0.002], help='pose noise std [m]')
    ap.add_argument('--seeds', type=int, default=3, help='runs per cell (two outages each)')
    ap.add_argument('--long', action='store_true', help='only the long outage on the paper circle')
    ap.add_argument('--outage', type=float, default=6.0, help='--long: outage [5, 5 + this] s')
    ap.add_argument('--after', type=float, default=5.0, help='--long: run this long after the outage [s]')
    ap.add_argument('--set', dest='extra', nargs='*', type=_kv, default=[],
                    help='extra controller parameters, key=value')
    args = ap.parse_args(argv)
    t0 = time.time()
    if args.long:
        long_outage(args)
    else:
        campaign(args)
    print(f'({time.time() - t0:.0f} s)')


if __name__ == '__main__':
    main()
