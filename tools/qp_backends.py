"""Both QP backends side by side on the bench's controller loop (Np 20, Nc 10, paper circle,
obstacles on the 1.3 m ring of ``ffsm_bench.bench.obstacles_near_arm``): step thread-CPU and wall
p50 / p99, solve p50 / p99, active damper rows, fallbacks, backstop uses. A targeted run of the
``./ffsm bench`` controller grid for a loaded machine (a measurement, not a test):

    .venv/bin/python tools/qp_backends.py [--steps 300] [--obstacles 1 5 20] [--solvers daqp osqp]
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np

from ffsm_bench import bench
from ffsm_model import model as fm


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--steps', type=int, default=300)
    p.add_argument('--warmup', type=int, default=50)
    p.add_argument('--obstacles', type=int, nargs='+', default=[1, 5, 20])
    p.add_argument('--solvers', nargs='+', default=['daqp', 'osqp'])
    a = p.parse_args()
    model = fm.default_model()
    print(f'load average {os.getloadavg()}')
    for m in a.obstacles:
        for solver in a.solvers:
            cfg = {'h': 0.01, 'Np': 20, 'Nc': 10, 'max_obstacles': min(m, 16), 'qp_solver': solver}
            loop = bench._Loop(model, cfg, 0.01, 10)
            obs = bench.obstacles_near_arm(m)
            cpu: list[float] = []
            step = loop.ctrl.step

            def timed(*args, **kw):
                t0 = time.thread_time()
                r = step(*args, **kw)
                cpu.append(time.thread_time() - t0)
                return r
            loop.ctrl.step = timed  # type: ignore[method-assign]
            loop.run(a.warmup, obs, record=False)
            cpu.clear()
            rec = loop.run(a.steps, obs)
            c, w, s = 1e3 * np.asarray(cpu), 1e3 * rec['step_s'], 1e3 * rec['solve_s']
            pc = lambda x, q: float(np.percentile(x, q))  # noqa: E731
            print(f'{solver:4s} obstacles {m:2d} ({min(m, 16)} in QP): step CPU p50 {pc(c, 50):.2f} p99 '
                  f'{pc(c, 99):.2f} ms, wall p50 {pc(w, 50):.2f} p99 {pc(w, 99):.2f} ms; solve p50 {pc(s, 50):.3f} '
                  f'p99 {pc(s, 99):.3f} ms; damper rows {np.mean(rec["active"]):.1f}; fallbacks '
                  f'{int(rec["fallback"].sum())}; backstop {loop.ctrl.counters["backstop_used"]}', flush=True)


if __name__ == '__main__':
    main()
