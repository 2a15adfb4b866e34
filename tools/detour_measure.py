"""Detour per avoidance of one scenario through the pure loop (no ROS), with controller overrides.
A measurement, not a test:

    .venv/bin/python tools/detour_measure.py ros2_ws/scenarios/paper.yaml '{"ref_slope": Infinity}' [--keep-cf]

The leader's dropout windows are removed unless --keep-cf (a CF window would mix the predictor's
error into the figures). Printed: min clearance over the run (control ticks), fallbacks, max error
after 1 s, and every interval with the EE more than 1 mm off the reference (start, length, max error
and when): the intervals around the encounters are the detours (the obstacle-free run of a shipped
scenario tracks to < 0.1 mm), their lengths the time until the EE is back under 1 mm.
"""
from __future__ import annotations

import json
import sys
import time

import numpy as np

from ffsm_eval.campaign_metrics import intervals
from ffsm_model.clearance import body_clearances
from ffsm_graph.scenario import load_scenario, scenario_from_dict
from ffsm_graph.scenario_loop import run_scenario_pure
from ffsm_model import model as fm


def main(argv: list[str]) -> None:
    keep_cf = '--keep-cf' in argv
    args = [a for a in argv if a != '--keep-cf']
    scn = load_scenario(args[0])
    over = json.loads(args[1]) if len(args) > 1 else {}
    d = scn.to_dict()
    d.setdefault('controller', {}).update(over)
    if not keep_cf:
        d['leader'].pop('dropouts', None)
    scn = scenario_from_dict(d, source=scn.source, base_dir=scn.base_dir)
    t0 = time.time()
    tr = run_scenario_pure(scn)
    model = fm.model_from_dict(scn.plant_model)
    err = np.linalg.norm(fm.end_effector_position(model, tr.q) - tr.ref, axis=1)
    cl = body_clearances(model, tr.q, tr.obstacles).min(axis=(1, 2)) if tr.obstacles.size else np.array([np.inf])
    print(f'{scn.name} {over}: min clearance {cl.min():.4f} m, fallbacks {int(np.sum(tr.fallback != 0))}, '
          f'max error after 1 s {err[tr.t > 1].max():.3f} m ({time.time() - t0:.0f} s wall)')
    for i, j in intervals(err > 1e-3):
        if tr.t[j - 1] > 1.0:
            k = i + int(np.argmax(err[i:j]))
            print(f'  > 1 mm {tr.t[i]:.2f}-{tr.t[j - 1]:.2f} s ({tr.t[j - 1] - tr.t[i]:.2f} s): '
                  f'max {err[k]:.3f} m at {tr.t[k]:.2f} s')


if __name__ == '__main__':
    main(sys.argv[1:])
