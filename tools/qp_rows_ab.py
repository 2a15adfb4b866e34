"""A/B of the QP solve: one cold DAQP solve of every active damper row (before) against row
generation + warm start (``NmpcController.generate_rows`` / ``warm_start``, issue 13).

    .venv/bin/python tools/qp_rows_ab.py [--obstacles 1,5,20] [--steps 600]

The bench's step scenario (``ffsm_bench.bench._Loop``: paper circle, Np 20, Nc 10, the obstacles of
``obstacles_near_arm``, 50 warm-up steps). Both controllers step on the same plant state every
period, in alternating order (a load change hits both alike); the plant is driven by the first
(before). Per step: thread CPU time of the whole step and of the solve (``time.thread_time``),
DAQP iterations, solves per step, and the largest torque difference between the two (the same QP
answer: rounding level). Run with OPENBLAS_NUM_THREADS=1 (as ./ffsm bench does).
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--obstacles', default='1,5,20')
    p.add_argument('--steps', type=int, default=600)
    args = p.parse_args()
    from ffsm_bench import bench
    from ffsm_model.model import default_model
    from ffsm_nmpc_node.mpc import NmpcController
    model = default_model()
    print(f'load average at start: {os.getloadavg()[0]:.2f}')
    for m in [int(x) for x in args.obstacles.split(',')]:
        cfg = {'h': 0.01, 'Np': 20, 'Nc': 10, 'max_obstacles': min(m, 16)}
        loop = bench._Loop(model, cfg, 0.01, 10)
        ctrls = [NmpcController(model, loop.config), NmpcController(model, loop.config)]
        ctrls[0].generate_rows = ctrls[0].warm_start = False
        names = ('before', 'after')
        solve_cpu = [np.zeros(args.steps) for _ in ctrls]
        for ci, ctrl in enumerate(ctrls):
            f = ctrl._solve

            def timed(*a, _f=f, _d=solve_cpu[ci], **kw):
                s = time.thread_time()
                try:
                    return _f(*a, **kw)
                finally:
                    if cur[0] >= 0:
                        _d[cur[0]] += time.thread_time() - s
            ctrl._solve = timed
        cur = [0]
        obs = bench.obstacles_near_arm(m)
        cpu = np.zeros((2, args.steps))
        iters = np.zeros((2, args.steps))
        solves = np.zeros(args.steps)
        active = np.zeros(args.steps)
        dtau = 0.0
        fallbacks = [0, 0]
        for k in range(-50, args.steps):
            cur[0] = k
            t = loop.loop.k * loop.h
            q, qd = loop.plant.state
            r = bench.reference(t + loop.h * np.arange(1, loop.Np + 1))
            res = [None, None]
            for ci in ((0, 1) if k % 2 == 0 else (1, 0)):
                c0 = time.thread_time()
                res[ci] = ctrls[ci].step(t, q, qd, r, obs)
                if k >= 0:
                    cpu[ci, k] = time.thread_time() - c0
                    iters[ci, k] = res[ci].iterations
                    fallbacks[ci] += int(res[ci].fallback != 0)
            if k >= 0:
                active[k] = res[0].active_dampers
                dtau = max(dtau, float(np.max(np.abs(res[0].tau - res[1].tau))))
            loop.plant.step(res[0].tau)
            loop.loop.k += 1
        print(f'\n{m} obstacle(s), {args.steps} steps, mean active damper rows {active.mean():.1f}, '
              f'largest torque difference {dtau:.1e} N m, fallbacks {fallbacks}')
        print(f'  {"[ms, thread CPU]":26s}' + ''.join(f'{n:>10s}' for n in names))
        for lab, arr in (('step', cpu), ('solve', np.array(solve_cpu))):
            for qn in (50, 99):
                print(f'  {lab + " p" + str(qn):26s}' + ''.join(f'{1e3 * np.percentile(a, qn):10.3f}' for a in arr))
            print(f'  {lab + " max":26s}' + ''.join(f'{1e3 * a.max():10.3f}' for a in arr))
        for qn in (50, 99):
            print(f'  {"DAQP iterations p" + str(qn):26s}' + ''.join(f'{np.percentile(a, qn):10.0f}' for a in iters))
        print(f'  {"DAQP iterations max":26s}' + ''.join(f'{a.max():10.0f}' for a in iters))
    print(f'\nload average at end: {os.getloadavg()[0]:.2f}')


if __name__ == '__main__':
    main()
