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
import time
from dataclasses import dataclass
from typing import Any, Callable, Protocol

import numpy as np

from ffsm_model import model as fm
from ffsm_model.clearance import true_clearance
from ffsm_model.geometry import paper_circle
from ffsm_model.ik import initial_configuration
from ffsm_nmpc_node.config import NmpcConfig
from ffsm_nmpc_node.mpc import NmpcController
from ffsm_nmpc_node.obstacles import ObstacleTracker
from ffsm_nmpc_node.reference import ReferenceTracker, end_effector_state

__all__ = ['thread_time_of_steps', 'initial_configuration', 'circle', 'true_clearance', 'ClosedLoopLog', 'run_closed_loop', 'ClosedLoop',
           'LoopController', 'Tick',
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


class LoopController(Protocol):
    """What the loop drives: ``NmpcController`` or any peer with the same ``step`` (the IPOPT peer's
    ``ffsm_bench.peer_ipopt.PeerController``). The result needs ``tau`` (n,) [N m]; the log reads
    ``status``, ``fallback``, ``mode``, ``active_dampers``, ``step_time_s``, ``solve_time_s``,
    ``iterations``, ``clamped`` where the result has them."""

    def step(self, t: float, q: np.ndarray, qd: np.ndarray, reference: np.ndarray, obstacles: np.ndarray,
             mode: str = 'track') -> Any: ...


@dataclass(frozen=True)
class Tick:
    """One control tick of :class:`ClosedLoop`.

    Attributes:
        k: tick index; t: its time k h [s].
        q, qd: (3+n,) plant state at t, from which the controller computed ``result`` [m, rad; m/s, rad/s].
        ee: (2,) EE position at t on the plant's model [m]; ref: (2,) true reference r(t) [m].
        reference: (Np, 2) the horizon the controller was given [m]; obstacles: (m, 5) the obstacle
            states it was given (the tracker's, extrapolated to t) [m, m/s].
        clearance: true minimum clearance at t (and at the substeps before it, ``check_substeps``) [m].
        lambda_cf: the reference tracker's CF weight; predictor: its predictor code.
        result: what ``controller.step`` returned (``tau`` applied over [t, t + h)).
        step_wall_s, plant_wall_s: wall time of ``controller.step`` and of the plant period [s].
    """
    k: int
    t: float
    q: np.ndarray
    qd: np.ndarray
    ee: np.ndarray
    ref: np.ndarray
    reference: np.ndarray
    obstacles: np.ndarray
    clearance: float
    lambda_cf: float
    predictor: int
    result: Any
    step_wall_s: float
    plant_wall_s: float


class ClosedLoop:
    """The one closed loop: leader -> reference and obstacle trackers -> controller -> plant (ZOH).

    Used by :func:`run_closed_loop` (tests, evaluation, golden checks, scenarios), by the benchmarks
    (``ffsm_bench.bench``) and by the IPOPT peer's closed loop (``ffsm_bench.peer_ipopt``): each
    :meth:`tick` does what the node graph does at one control tick ``t_k = k h`` (module
    docstring). The arguments are those of :func:`run_closed_loop`; ``controller`` may be any
    :class:`LoopController` (default: ``NmpcController(model, config)``).
    """

    def __init__(self, model: fm.FfsmModel, config: NmpcConfig, reference: PointFn = circle,
                 obstacles: Callable[[float], np.ndarray] | None = None,
                 link_up: Callable[[float], bool] | None = None, q0: np.ndarray | None = None,
                 substeps: int = 5, check_substeps: bool = False, controller: LoopController | None = None,
                 qd0: np.ndarray | None = None, noise: Callable[[int], np.ndarray] | None = None,
                 plant_model: fm.FfsmModel | None = None, leader=None) -> None:
        from ffsm_sim.plant import Plant   # harness only
        self.model, self.config = model, config
        self.plant_model = pm = model if plant_model is None else plant_model
        if q0 is None:
            q0 = initial_configuration(pm, reference(0.0))
        h = config.h
        self.plant = Plant(pm, dt_substep=h / substeps, substeps=substeps, q0=q0, qd0=qd0)
        self.controller = controller if controller is not None else NmpcController(model, config)
        self.reference_fn, self.obstacles_fn, self.link_up, self.noise, self.leader = (
            reference, obstacles, link_up, noise, leader)
        self.substeps, self.check_substeps = substeps, check_substeps
        self.reference_tracker = ReferenceTracker(config)
        self.obstacle_tracker = ObstacleTracker(config)
        self.k = 0
        self._clear_prev = math.inf

    def tick(self) -> Tick:
        """One control period: take in what the leader and the obstacle node publish at ``t = k h``,
        step the controller on the plant state, hold its torque over the period."""
        c, h, k = self.config, self.config.h, self.k
        t = k * h
        reft, obst, pm = self.reference_tracker, self.obstacle_tracker, self.plant_model
        q, qd = self.plant.state
        times = t + h * np.arange(1, c.Np + 1)
        if self.leader is not None:
            lt = self.leader.tick(int(round(t * 1e9)))
            if lt.publish:
                reft.on_pose(t, lt.pose)
                reft.on_preview(np.asarray(lt.preview_ns, float) * 1e-9, lt.preview)
            r_true = np.asarray(lt.position, float)
        else:
            if self.link_up is None or self.link_up(t):
                pts = np.array([self.reference_fn(s) for s in np.concatenate([[t], times])])
                if self.noise is not None:
                    pts = pts + self.noise(k)
                reft.on_pose(t, pts[0])
                reft.on_preview(times, pts[1:])
            r_true = self.reference_fn(t)
        obs_true = self.obstacles_fn(t) if self.obstacles_fn is not None else np.zeros((0, 5))
        obst.update(t, obs_true)
        R, lam, info = reft.horizon(t, times, ee=end_effector_state(self.model, q, qd))
        obs = obst.current(t)
        t0 = time.perf_counter()
        res = self.controller.step(t, q, qd, R, obs, mode='brake' if info.degraded else 'track')
        t1 = time.perf_counter()
        ee = fm.end_effector_position(pm, q)
        cl = min(true_clearance(pm, q, obs_true), self._clear_prev)
        if self.check_substeps and self.obstacles_fn is not None:
            self._clear_prev = math.inf
            for i in range(self.substeps):
                self.plant.step(res.tau, period=h / self.substeps)
                self._clear_prev = min(self._clear_prev, true_clearance(
                    pm, self.plant.q, self.obstacles_fn(t + (i + 1) * h / self.substeps)))
        else:
            self.plant.step(res.tau)
            self._clear_prev = math.inf
        t2 = time.perf_counter()
        self.k += 1
        return Tick(k, t, q, qd, ee, r_true, R, obs, cl, lam, info.predictor, res, t1 - t0, t2 - t1)


def run_closed_loop(model: fm.FfsmModel, config: NmpcConfig, duration: float,
                    reference: PointFn = circle, obstacles: Callable[[float], np.ndarray] | None = None,
                    link_up: Callable[[float], bool] | None = None, q0: np.ndarray | None = None,
                    substeps: int = 5, check_substeps: bool = False,
                    controller: NmpcController | None = None, qd0: np.ndarray | None = None,
                    noise: Callable[[int], np.ndarray] | None = None, plant_model: fm.FfsmModel | None = None,
                    leader=None) -> ClosedLoopLog:
    """Run the controller against the RK4 plant for ``duration`` [s] (:class:`ClosedLoop`).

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
    loop = ClosedLoop(model, config, reference=reference, obstacles=obstacles, link_up=link_up, q0=q0,
                      substeps=substeps, check_substeps=check_substeps, controller=controller, qd0=qd0,
                      noise=noise, plant_model=plant_model, leader=leader)
    ticks = [loop.tick() for _ in range(int(round(duration / config.h)))]
    res = [tk.result for tk in ticks]
    arr = {'t': np.asarray([tk.t for tk in ticks]), 'ee': np.asarray([tk.ee for tk in ticks]),
           'ref': np.asarray([tk.ref for tk in ticks]), 'clearance': np.asarray([tk.clearance for tk in ticks]),
           'lambda_cf': np.asarray([tk.lambda_cf for tk in ticks]),
           'predictor': np.asarray([tk.predictor for tk in ticks]),
           'q': np.asarray([tk.q for tk in ticks]), 'qd': np.asarray([tk.qd for tk in ticks])}
    for name, attr in (('tau', 'tau'), ('status', 'status'), ('fallback', 'fallback'), ('mode', 'mode'),
                       ('active_dampers', 'active_dampers'), ('step_time', 'step_time_s'),
                       ('solve_time', 'solve_time_s'), ('iterations', 'iterations'), ('clamped', 'clamped')):
        arr[name] = np.asarray([getattr(r, attr) for r in res])
    err = np.linalg.norm(arr['ee'] - arr['ref'], axis=1)
    return ClosedLoopLog(err=err, counters=dict(loop.controller.counters), **arr)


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


def thread_time_of_steps(controller: Any) -> list[float]:
    """Wrap ``controller.step`` so that each call appends its CPU time (this thread, [s]) to the
    returned list (a measurement aid for the timing entry points; the step itself is unchanged)."""
    cpu: list[float] = []
    step = controller.step

    def timed(*a, **k):
        t0 = time.thread_time()
        r = step(*a, **k)
        cpu.append(time.thread_time() - t0)
        return r
    controller.step = timed
    return cpu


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
    cpu = thread_time_of_steps(ctrl)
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
