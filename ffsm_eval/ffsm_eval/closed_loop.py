"""Closed loop without ROS: ``res = controller.step(...); plant.step(res.tau)``.

The harness used by the tests, the evaluation and the benchmarks. It imports the plant
(``ffsm_sim.plant``) lazily: this module is the harness, not the controller, and the controller
modules never import the simulator.

A run reproduces what the node graph does at every control tick ``t_k = k h``: the leader
publishes ``r(t_k)`` and the preview ``r(t_k + i h)``, ``i = 1..Np`` when its link is up; the obstacle
states are published every tick; the controller's ``ReferenceTracker`` and ``ObstacleTracker`` take
them in, the controller computes ``tau`` and the plant integrates one period with it (ZOH).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ffsm_model import model as fm
from ffsm_model.clearance import true_clearance
from ffsm_model.geometry import paper_circle
from ffsm_model.ik import initial_configuration
from ffsm_nmpc_node.config import NmpcConfig
from ffsm_nmpc_node.mpc import NmpcController
from ffsm_nmpc_node.obstacles import ObstacleTracker
from ffsm_nmpc_node.reference import ReferenceTracker, end_effector_state

__all__ = ['initial_configuration', 'circle', 'true_clearance', 'ClosedLoopLog', 'run_closed_loop',
           'second_lap_error', 'LinearObstacle', 'on_reference_velocity']

PointFn = Callable[[float], np.ndarray]


# the paper circle, the IK at rest and the true clearance: one definition each, in ffsm_model (issue 18)
circle = paper_circle


@dataclass(frozen=True)
class LinearObstacle:
    """A disc moving at constant velocity: ``p(t) = p0 + v (t - t0)`` [m], radius [m]."""
    p0: tuple[float, float]
    v: tuple[float, float]
    radius: float
    t0: float = 0.0

    def state(self, t: float) -> np.ndarray:
        p = np.asarray(self.p0) + np.asarray(self.v) * (t - self.t0)
        return np.array([[p[0], p[1], self.v[0], self.v[1], self.radius]])


@dataclass
class ClosedLoopLog:
    t: np.ndarray           # (K,) [s]
    ee: np.ndarray          # (K, 2) EE position at t [m]
    ref: np.ndarray         # (K, 2) true reference r(t) [m]
    err: np.ndarray         # (K,) |ee - ref| [m]
    tau: np.ndarray         # (K, n) [N m]
    status: np.ndarray
    fallback: np.ndarray
    clearance: np.ndarray   # (K,) true minimum clearance at t (and the substeps before) [m]
    lambda_cf: np.ndarray
    predictor: np.ndarray
    mode: np.ndarray
    active_dampers: np.ndarray
    step_time: np.ndarray   # [s]
    solve_time: np.ndarray  # [s]
    iterations: np.ndarray
    clamped: np.ndarray
    counters: dict
    q: np.ndarray           # (K, 3+n)
    qd: np.ndarray | None = None   # (K, 3+n) velocity at t [m/s, rad/s]


def run_closed_loop(model: fm.FfsmModel, config: NmpcConfig, duration: float,
                    reference: PointFn = circle, obstacles: Callable[[float], np.ndarray] | None = None,
                    link_up: Callable[[float], bool] | None = None, q0: np.ndarray | None = None,
                    substeps: int = 5, check_substeps: bool = False,
                    controller: NmpcController | None = None, qd0: np.ndarray | None = None,
                    noise: Callable[[int], np.ndarray] | None = None, plant_model: fm.FfsmModel | None = None,
                    leader=None) -> ClosedLoopLog:
    """Run the controller against the RK4 plant for ``duration`` [s].

    Parameters
    ----------
    reference : r(t) -> (2,) the leader's trajectory [m].
    obstacles : t -> (m, 5) true obstacle states, or None.
    link_up : t -> bool, False during a CF window (no pose / preview published).
    q0 : initial configuration; default: IK with the EE on r(0).
    qd0 : (3+n,) initial velocity [m/s, rad/s]; default: at rest (:func:`on_reference_velocity`
        gives the scenarios' ``motion: on_reference``).
    noise : tick k -> (Np+1, 2) offsets [m] added to the published pose (row 0) and preview (rows
        1..Np), like the leader's measurement noise; None: exact.
    substeps : plant RK4 substeps per control period.
    check_substeps : also measure the clearance at every substep.
    plant_model : the plant's model when it differs from the controller's ``model`` (model
        mismatch); None: the same. The clearance is measured on the plant's geometry.
    leader : an object with ``tick(t_ns) -> LeaderTick`` (``virtual_leader.params.LeaderCore``): what
        the leader node publishes at each tick (its preview length, dropouts and noise), replacing
        ``reference`` / ``link_up`` / ``noise``; the logged reference is its true position.
    """
    from ffsm_sim.plant import Plant   # harness only

    c = config
    h = c.h
    pm = model if plant_model is None else plant_model
    if q0 is None:
        q0 = initial_configuration(pm, reference(0.0))
    plant = Plant(pm, dt_substep=h / substeps, substeps=substeps, q0=q0, qd0=qd0)
    ctrl = controller or NmpcController(model, c)
    reft = ReferenceTracker(c)
    obst = ObstacleTracker(c)
    K = int(round(duration / h))
    n = model.n
    rec = {k: [] for k in ('t', 'ee', 'ref', 'tau', 'status', 'fallback', 'clearance', 'lambda_cf',
                           'predictor', 'mode', 'active_dampers', 'step_time', 'solve_time',
                           'iterations', 'clamped', 'q', 'qd')}
    q, qd = plant.state
    clear_prev = math.inf
    for k in range(K):
        t = k * h
        if leader is not None:
            lt = leader.tick(int(round(t * 1e9)))
            if lt.publish:
                reft.on_pose(t, lt.pose)
                reft.on_preview(np.asarray(lt.preview_ns, float) * 1e-9, lt.preview)
            r_true = np.asarray(lt.position, float)
        elif link_up is None or link_up(t):
            times = t + h * np.arange(1, c.Np + 1)
            pts = np.array([reference(s) for s in np.concatenate([[t], times])])
            if noise is not None:
                pts = pts + noise(k)
            reft.on_pose(t, pts[0])
            reft.on_preview(times, pts[1:])
        if leader is None:
            r_true = reference(t)
        obs_true = obstacles(t) if obstacles is not None else np.zeros((0, 5))
        obst.update(t, obs_true)
        R, lam, info = reft.horizon(t, t + h * np.arange(1, c.Np + 1), ee=end_effector_state(model, q, qd))
        mode = 'brake' if info.degraded else 'track'
        res = ctrl.step(t, q, qd, R, obst.current(t), mode=mode)
        ee = fm.end_effector_position(pm, q)
        cl = min(true_clearance(pm, q, obs_true), clear_prev)
        rec['t'].append(t); rec['ee'].append(ee); rec['ref'].append(r_true)
        rec['tau'].append(res.tau); rec['status'].append(res.status); rec['fallback'].append(res.fallback)
        rec['clearance'].append(cl); rec['lambda_cf'].append(lam); rec['predictor'].append(info.predictor)
        rec['mode'].append(res.mode); rec['active_dampers'].append(res.active_dampers)
        rec['step_time'].append(res.step_time_s); rec['solve_time'].append(res.solve_time_s)
        rec['iterations'].append(res.iterations); rec['clamped'].append(res.clamped); rec['q'].append(q)
        rec['qd'].append(qd)
        if check_substeps and obstacles is not None:
            clear_prev = math.inf
            for i in range(substeps):
                plant.step(res.tau, period=h / substeps)
                clear_prev = min(clear_prev, true_clearance(pm, plant.q, obstacles(t + (i + 1) * h / substeps)))
            q, qd = plant.state
        else:
            q, qd = plant.step(res.tau)
            clear_prev = math.inf
    arr = {k: np.asarray(v) for k, v in rec.items()}
    err = np.linalg.norm(arr['ee'] - arr['ref'], axis=1)
    return ClosedLoopLog(err=err, counters=dict(ctrl.counters), **arr)


def on_reference_velocity(model: fm.FfsmModel, q0: np.ndarray, v_ee) -> np.ndarray:
    """(3+n,) velocity with the EE moving at ``v_ee`` [m/s] from ``q0`` under zero momentum (joint
    rates by least squares on the generalized Jacobian, base velocity from the momentum)."""
    lk = model.links[-1]
    Jg = fm.generalized_jacobian(model, q0, model.n, lk.a + lk.b)
    thd = np.linalg.lstsq(Jg, np.asarray(v_ee, float), rcond=None)[0]
    return np.concatenate([fm.base_velocity(model, q0, thd), thd])


def second_lap_error(log: ClosedLoopLog, t_from: float = 2 * math.pi) -> tuple[float, float]:
    """``(RMS, max)`` EE error for ``t >= t_from`` [m]."""
    sel = log.t >= t_from - 1e-12
    e = log.err[sel]
    return float(np.sqrt(np.mean(e ** 2))), float(e.max())


def _timing_main(argv: list[str] | None = None) -> None:
    """``python -m ffsm_eval.closed_loop [--obstacle paper] [--Np N] [--Nc N]``: step-time
    percentiles (wall and thread CPU time), OSQP iterations and fallbacks -- a measurement, not a
    test (figures depend on the machine and its load; the CPU time is the less load-sensitive one).

    ``--obstacle none`` (default): the no-obstacle circle, two laps, figures over the whole second lap
    [2 pi, 4 pi) (the same window as ``./ffsm bench``). ``--obstacle paper``: the
    paper's obstacle (``obstacle_node.motions`` preset ``paper``) over both encounters (to T2 + 2.5 s),
    clearance measured at every plant substep.
    """
    import argparse
    import time

    ap = argparse.ArgumentParser(prog='python -m ffsm_eval.closed_loop')
    ap.add_argument('--obstacle', choices=('none', 'paper'), default='none')
    ap.add_argument('--Np', type=int, default=20)
    ap.add_argument('--Nc', type=int, default=5)
    ap.add_argument('--T', type=float, default=NmpcConfig.T, help='input-increment weight T')
    args = ap.parse_args(argv)
    model = fm.default_model()
    cfg = NmpcConfig(Np=args.Np, Nc=min(args.Nc, args.Np), T=args.T)
    ctrl = NmpcController(model, cfg)
    cpu: list[float] = []
    step = ctrl.step

    def timed(*a, **k):
        t0 = time.thread_time()
        r = step(*a, **k)
        cpu.append(time.thread_time() - t0)
        return r
    ctrl.step = timed  # type: ignore[method-assign]
    if args.obstacle == 'paper':
        from obstacle_node.motions import PAPER_T1, obstacle_from_dict, obstacle_states
        obs = [obstacle_from_dict({'radius': 0.1, 'motion': {'type': 'paper'}})]
        t_end = PAPER_T1 + 2 * math.pi + 2.5
        log = run_closed_loop(model, cfg, t_end, obstacles=lambda t: obstacle_states(obs, t)[0],
                              check_substeps=True, controller=ctrl)
        sel = np.ones_like(log.t, bool)
        enc = []
        for T in (PAPER_T1, PAPER_T1 + 2 * math.pi):
            w = (log.t > T - 1.5) & (log.t < T + 1.5)
            late = (log.t >= T) & (log.t < T + 2.5) & (log.err >= 1e-3)
            t_rec = float(log.t[late].max() - T + cfg.h) if np.any(late) else 0.0
            enc.append(f'T={T:.2f} s: peak error {log.err[w].max() * 1e3:.1f} mm, under 1 mm from '
                       f'T + {t_rec:.2f} s')
        print(f'paper obstacle, 0 .. {t_end:.2f} s: min clearance {log.clearance.min():.4f} m '
              f'(d_uf {cfg.d_uf} m); {"; ".join(enc)}; final EE error {log.err[-1] * 1e3:.4f} mm')
    else:
        log = run_closed_loop(model, cfg, 4 * math.pi, controller=ctrl)
        sel = log.t >= 2 * math.pi
        rms, mx = second_lap_error(log)
        print(f'second lap [2 pi, 4 pi): EE RMS {rms * 1e3:.5f} mm, max {mx * 1e3:.5f} mm')
    st, so = 1e3 * log.step_time[sel], 1e3 * log.solve_time[sel]
    sc = 1e3 * np.asarray(cpu)[sel]
    it = log.iterations[sel]
    pct = lambda a: f'p50 {np.percentile(a, 50):.3f}, p99 {np.percentile(a, 99):.3f}, max {a.max():.3f}'  # noqa: E731
    print(f'Np {cfg.Np}, Nc {cfg.Nc}: step wall [ms] {pct(st)}; step CPU [ms] {pct(sc)}; '
          f'OSQP wall [ms] {pct(so)}')
    print(f'OSQP iterations p50 {np.percentile(it, 50):.0f}, p99 {np.percentile(it, 99):.0f}, '
          f'max {it.max()}, at the cap ({cfg.osqp_max_iter}) {int(np.sum(it >= cfg.osqp_max_iter))} '
          f'of {it.size}; counters {log.counters}')


if __name__ == '__main__':
    _timing_main()
