"""A/B of the QP solve: one cold DAQP solve of every active damper row (the first arm) against row
generation + warm start (``NmpcController.generate_rows`` / ``warm_start``, issue 13).

    .venv/bin/python tools/qp_rows_ab.py [--obstacles 1,5,20] [--steps 600]

The bench's step scenario (``ffsm_bench.bench._Loop``: paper circle, Np 20, Nc 10, the obstacles of
``obstacles_near_arm``, 50 warm-up steps). Both controllers step on the same plant state every
period, in alternating order (a load change hits both alike); the plant is driven by the first
(the first arm). Per step: thread CPU time of the whole step and of the solve (``time.thread_time``),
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
    p.add_argument('--arms', default='before,after',
                   help='comma list of before (cold, every row), after (row generation + warm start), '
                        'warm (warm start, every row), rows (row generation, cold)')
    args = p.parse_args()
    flags = {'before': (False, False), 'after': (True, True), 'warm': (False, True), 'rows': (True, False)}
    names = tuple(args.arms.split(','))
    from ffsm_bench import bench
    from ffsm_model.model import default_model
    from ffsm_nmpc_node.mpc import NmpcController
    model = default_model()
    print(f'load average at start: {os.getloadavg()[0]:.2f}')
    for m in [int(x) for x in args.obstacles.split(',')]:
        cfg = {'h': 0.01, 'Np': 20, 'Nc': 10, 'max_obstacles': min(m, 16)}
        loop = bench._Loop(model, cfg, 0.01, 10)
        ctrls = [NmpcController(model, loop.config) for _ in names]
        for ctrl, name in zip(ctrls, names):
            ctrl.generate_rows, ctrl.warm_start = flags[name]
        na = len(ctrls)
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
        cpu = np.zeros((na, args.steps))
        iters = np.zeros((na, args.steps))
        solves = np.zeros(args.steps)
        active = np.zeros(args.steps)
        dtau = 0.0
        fallbacks = [0] * na
        for k in range(-50, args.steps):
            cur[0] = k
            t = loop.loop.k * loop.h
            q, qd = loop.plant.state
            r = bench.reference(t + loop.h * np.arange(1, loop.Np + 1))
            res = [None] * na
            order = np.roll(np.arange(na), k)                 # each arm first in turn
            for ci in order:
                c0 = time.thread_time()
                res[ci] = ctrls[ci].step(t, q, qd, r, obs)
                if k >= 0:
                    cpu[ci, k] = time.thread_time() - c0
                    iters[ci, k] = res[ci].iterations
                    fallbacks[ci] += int(res[ci].fallback != 0)
            if k >= 0:
                active[k] = res[0].active_dampers
                dtau = max(dtau, max(float(np.max(np.abs(res[0].tau - x.tau))) for x in res))
            loop.plant.step(res[0].tau)
            loop.loop.k += 1
        print(f'\n{m} obstacle(s), {args.steps} steps, mean active damper rows {active.mean():.1f}, '
              f'largest torque difference {dtau:.1e} N m, fallbacks {fallbacks}, '
              f'backstop solves {[c.counters["backstop_used"] for c in ctrls]}')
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
