"""Where the controller step's time goes, per part, numpy reference vs compiled kernels (issue 13).

    .venv/bin/python tools/step_parts.py [--obstacles 1,5,20] [--steps 600] [--kernels numpy,numba]

The bench's step scenario (``ffsm_bench.bench._Loop``: paper circle, Np 20, Nc 10, the obstacles of
``obstacles_near_arm``, 50 warm-up steps). Both controllers run side by side, step for step, on one
plant driven by the first one's torque, so they solve the same QPs and a load change on the shared
machine hits both alike. Each part of ``NmpcController.step`` is timed with the thread's CPU clock
(``time.thread_time``: not inflated by other processes) and the wall clock; the step's p50 / p99 are
reported in both. Also prints the numba cold start (compile, or load from the on-disk cache).
Run with OPENBLAS_NUM_THREADS=1 (as ./ffsm bench does).
"""
from __future__ import annotations

import argparse
import time

import numpy as np

# the compiled path does the stopping distance and the active rows inside _dampers_compiled (two kernel
# calls); the numpy path in _stopping_distance and _active_damper_rows
PARTS = ('_nominal_rollout', '_linearise', '_cost', '_dampers', '_stopping_distance', '_active_damper_rows',
         '_dampers_compiled', '_constraints', '_solve', '_torque')


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--obstacles', default='1,5,20')
    p.add_argument('--steps', type=int, default=600)
    p.add_argument('--kernels', default='numpy,numba')
    args = p.parse_args()
    t0 = time.perf_counter()
    from ffsm_nmpc_node import kernels as K
    from ffsm_nmpc_node.barycentric import BarycentricModel
    from ffsm_model.model import default_model
    model = default_model()
    t1 = time.perf_counter()
    if K.AVAILABLE:
        K.warm_up(BarycentricModel(model))
    print(f'numba import {t1 - t0:.2f} s, kernels compiled / loaded from the cache in {time.perf_counter() - t1:.2f} s')
    from ffsm_bench import bench
    from ffsm_nmpc_node.mpc import NmpcController
    which = args.kernels.split(',')
    for m in [int(x) for x in args.obstacles.split(',')]:
        cfg = {'h': 0.01, 'Np': 20, 'Nc': 10, 'max_obstacles': min(m, 16)}
        loop = bench._Loop(model, cfg, 0.01, 10)
        ctrls = [NmpcController(model, loop.config, kernels=k) for k in which]
        acc = [{name: np.zeros(args.steps) for name in PARTS} for _ in ctrls]
        cur = [0]
        for ci, ctrl in enumerate(ctrls):
            for name in PARTS:
                f = getattr(ctrl, name)

                def timed(*a, _f=f, _d=acc[ci][name], **kw):
                    s = time.thread_time()
                    try:
                        return _f(*a, **kw)
                    finally:
                        if cur[0] >= 0:
                            _d[cur[0]] += time.thread_time() - s
                setattr(ctrl, name, timed)
        obs = bench.obstacles_near_arm(m)
        wall = np.zeros((len(ctrls), args.steps))
        cpu = np.zeros((len(ctrls), args.steps))
        active = np.zeros(args.steps)
        for k in range(-50, args.steps):
            cur[0] = k
            t = loop.k * loop.h
            q, qd = loop.plant.state
            r = bench.reference(t + loop.h * np.arange(1, loop.Np + 1))
            taus = []
            for ci, ctrl in enumerate(ctrls):
                c0, w0 = time.thread_time(), time.perf_counter()
                res = ctrl.step(t, q, qd, r, obs)
                w1, c1 = time.perf_counter(), time.thread_time()
                taus.append(res.tau)
                if k >= 0:
                    wall[ci, k], cpu[ci, k] = w1 - w0, c1 - c0
                    active[k] = res.active_dampers
            if len(taus) > 1:
                assert np.max(np.abs(taus[0] - taus[-1])) <= 1e-9, (m, k)
            loop.plant.step(taus[0])
            loop.loop.k += 1
        print(f'\n{m} obstacle(s), {args.steps} steps, mean active damper rows {active.mean():.1f}')
        print('  part [ms per step, CPU] mean / p99' + ''.join(f'{k:>20s}' for k in which))
        for name in PARTS:
            print(f'  {name:32s}' + ''.join(f'{1e3 * acc[ci][name].mean():10.3f}{1e3 * np.percentile(acc[ci][name], 99):10.3f}'
                                            for ci in range(len(ctrls))))
        for lab, arr in (('step CPU', cpu), ('step wall', wall)):
            for qn, qq in (('p50', 50), ('p99', 99)):
                print(f'  {lab + " " + qn:32s}' + ''.join(f'{1e3 * np.percentile(arr[ci], qq):10.3f}'
                                                        for ci in range(len(ctrls))))
        if len(ctrls) > 1:
            print(f'  {"ratio p50 CPU " + which[0] + "/" + which[-1]:32s}'
                  f'{np.percentile(cpu[0], 50) / np.percentile(cpu[-1], 50):10.2f}')


if __name__ == '__main__':
    main()
