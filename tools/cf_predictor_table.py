"""Each CF predictor's open-loop error on the standard campaign's reference families: a measurement.

    nice -n 19 .venv/bin/python tools/cf_predictor_table.py [--draws 160] [--predictors auto circle poly ...]

No controller, no arm: ``--draws`` references drawn from the ranges of ``campaigns/standard.yaml``
(circle, ellipse, Lissajous, figure-eight; seeded, the same draws for every predictor), each with
an outage starting at a uniform time in [1.5, 8] s (the campaign's CF windows start after 1.5 s) and
pose noise 0 / 1 / 2 mm on every sample (the leader's noise); the history is every pose from t = 0
plus the 0.4 s preview received with the last one. Printed per family x noise x predictor: the
prediction error 2 s and 3 s after the end of the preview (median / max over the draws) [mm], and
for ``auto`` which models it chose and how often its trust bound was at least the actual error
(less 0.1 mm).

Runs on the code importable as ``ffsm_nmpc_node`` (``PYTHONPATH=<old checkout>/ffsm_nmpc_node``
measures an older version with the same script and the same draws).
"""
from __future__ import annotations

import argparse
import math
from collections import Counter

import numpy as np

from ffsm_nmpc_node.predictor import fit_model
from virtual_leader.trajectories import trajectory_from_dict

H = 0.01
PREVIEW = 40


def draw(rng: np.random.Generator, fam: str) -> dict:
    sp, ph = rng.uniform(0.3, 1.0), rng.uniform(0, 2 * math.pi)
    if fam == 'circle':
        R = rng.uniform(0.9, 1.3)
        return {'type': 'circle', 'center': [0, 0], 'radius': R, 'omega': sp / R * rng.choice([1, -1]), 'phase': ph}
    if fam == 'ellipse':
        a, b = rng.uniform(1.0, 1.3), rng.uniform(0.8, 1.05)
        return {'type': 'ellipse', 'center': [0, 0], 'a': a, 'b': b, 'omega': sp / math.sqrt((a * a + b * b) / 2),
                'phase': ph}
    if fam == 'lissajous':
        amp = [rng.uniform(0.25, 0.45), rng.uniform(0.25, 0.5)]
        ra = [[1, 2], [2, 1], [2, 3], [3, 2]][int(rng.integers(4))]
        base = min(sp, 0.7) / math.hypot(amp[0] * ra[0], amp[1] * ra[1]) * math.sqrt(2)
        return {'type': 'lissajous', 'center': [1.1, 0], 'amplitude': amp, 'omega': [base * ra[0], base * ra[1]],
                'phase': [ph, rng.uniform(0, math.pi)]}
    amp = [rng.uniform(0.3, 0.5), rng.uniform(0.25, 0.45)]
    return {'type': 'figure_eight', 'center': [1.1, 0], 'amplitude': amp,
            'omega': min(sp, 0.7) / math.hypot(amp[0], 2 * amp[1]) * math.sqrt(2)}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog='tools/cf_predictor_table.py')
    ap.add_argument('--draws', type=int, default=160)
    ap.add_argument('--predictors', nargs='+', default=['auto', 'circle', 'poly', 'conic', 'fourier', 'ca'])
    args = ap.parse_args(argv)
    fams = ('circle', 'ellipse', 'lissajous', 'figure_eight')
    rng = np.random.default_rng(7)
    cases = []
    for k in range(args.draws):
        fam = fams[k % 4]
        d = draw(rng, fam)
        t_cf = round(float(rng.uniform(1.5, 8.0)), 2)
        std = (0.0, 0.001, 0.002)[k % 3]
        tp = np.concatenate([H * np.arange(round(t_cf / H) + 1), t_cf + H * np.arange(1, PREVIEW + 1)])
        traj = trajectory_from_dict(d, 'reference')
        r = np.asarray(traj.position(tp)) + rng.normal(0.0, std, (len(tp), 2))
        cases.append((fam, std, tp, r, traj))
    leads = np.array([2.0, 3.0])
    print('| family | noise | predictor | error 2 s after the preview, median / max [mm] | 3 s, median / max [mm] | chosen (auto) | bound >= error at 2 s / 3 s (auto) |')
    print('|---|---|---|---|---|---|---|')
    for fam in fams:
        for std in (0.0, 0.001, 0.002):
            sel = [c for c in cases if c[0] == fam and c[1] == std]
            for kind in args.predictors:
                E, names, cover = [], Counter(), []
                for _, _, tp, r, traj in sel:
                    m = fit_model(kind, tp, r)
                    tq = tp[-1] + leads
                    e = np.linalg.norm(m.xy(tq) - np.asarray(traj.position(tq)), axis=1)
                    E.append(np.where(np.isfinite(e), e, np.inf))
                    names[m.name] += 1
                    if kind == 'auto':
                        cover.append(m.bound(tq) + 1e-4 >= e)       # (0.1 mm: rounding-level errors)
                E = 1e3 * np.array(E)
                ch = ', '.join(f'{n} {c}' for n, c in names.most_common()) if kind == 'auto' else ''
                cv = (f'{np.mean([c[0] for c in cover]):.0%} / {np.mean([c[1] for c in cover]):.0%}'
                      if cover else '')
                print(f'| {fam} | {1e3 * std:g} mm | {kind} | {np.median(E[:, 0]):.1f} / {E[:, 0].max():.1f} | '
                      f'{np.median(E[:, 1]):.1f} / {E[:, 1].max():.1f} | {ch} | {cv} |', flush=True)


if __name__ == '__main__':
    main()
