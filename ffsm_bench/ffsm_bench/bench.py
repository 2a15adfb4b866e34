"""Benchmarks of ffsm-nmpc (pure Python, no rclpy at import): the controller step, the plant, the
pure-Python closed loop, the CasADi + IPOPT peer, and (through the launcher) the node graph.

Everything reported is measured in this process with ``time.perf_counter``; nothing is estimated.
:func:`run_benchmarks` returns one JSON-able dict (schema in docs/benchmarks.md);
:func:`format_report` prints it as tables and :func:`render_markdown` turns it into BENCHMARKS.md.

The tracking task is the paper's (Section 5): EE reference x = cos t, y = sin t [m] in ``world``,
h = 0.01 s, |tau| <= 10 N m, starting at rest with the EE on r(0) (elbow branch theta_2 > 0).
"""
from __future__ import annotations

import dataclasses
import datetime as _dt
import math
import time
import traceback
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from ffsm_bench.machine import format_machine, machine_info
from ffsm_model.geometry import paper_circle
from ffsm_model.ik import initial_theta

__all__ = ['BenchOptions', 'run_benchmarks', 'format_report', 'render_markdown', 'TARGETS',
           'initial_theta_on_circle', 'obstacles_near_arm', 'growth_exponent', 'SCHEMA']

SCHEMA = 'ffsm-bench/1'
LAP = 2.0 * math.pi   # period of the paper circle [s]

Log = Callable[[str], None]


@dataclass(frozen=True)
class BenchOptions:
    """What to run.

    Attributes:
        quick: the short variant (about 30 s on an idle 2-core machine; must stay under a minute):
            fewer controller steps, short peer, tracking and graph runs (every section is still run).
        peer: run the CasADi + IPOPT peer (installs casadi if missing).
        graph: run the node-graph figures (lockstep, realtime).
        np_list: prediction horizons of the Np sweep (Nc = Np / 2, one obstacle).
        obstacle_counts: obstacle counts of the obstacle sweep (Np = 20, Nc = 10).
        grid_steps: control steps measured per configuration (after ``warmup`` steps).
        warmup: control steps run before measuring (cold start transient, first OSQP setup).
        track_t_end: simulated time of the tracking runs (ours and the peer) [s]; the RMS window
            is the second lap ``[2 pi, 4 pi)`` when it fits, else the second half of the run.
        track_T: input-increment weight ``T`` of our controller in the tracking run (see
            :func:`bench_tracking`).
        track_eps: OSQP ``eps_abs`` = ``eps_rel`` of our controller in the tracking run (the
            default 1e-6 is looser than the peer's IPOPT ``tol`` 1e-8; see :func:`bench_tracking`).
        peer_obstacle_steps: steps of the peer's one-obstacle timing run.
        lockstep_s: simulated duration of the lockstep graph run [s] (None: the paper scenario's).
        profile_steps: controller steps replayed under the profiler.
        realtime_s: wall duration of the realtime graph run [s].
        realtime_rt: also a realtime run with ``./ffsm run --rt``'s scheduling (SCHED_FIFO, one CPU
            each for the simulator and the controller), reported as not permitted where it is not.
        substeps: plant RK4 substeps per control period (1 ms at h = 0.01 s).
    """
    quick: bool = False
    peer: bool = True
    graph: bool = True
    np_list: tuple[int, ...] = (10, 20, 40, 80)
    obstacle_counts: tuple[int, ...] = (0, 1, 5, 20)
    # the other QP backends, side by side with the default one at Np = 20 (qp_solver)
    other_solvers: tuple[str, ...] = ('osqp',)
    solver_obstacle_counts: tuple[int, ...] = (1, 5, 20)
    grid_steps: int = 600
    warmup: int = 50
    track_t_end: float = 4.0 * math.pi
    track_T: float = 1.0e-4
    track_eps: float = 1.0e-7
    realtime_s: float = 60.0
    realtime_rt: bool = True
    peer_obstacle_steps: int = 300
    lockstep_s: float | None = None
    profile_steps: int = 300
    substeps: int = 10
    h: float = 0.01
    profile: bool = True

    @staticmethod
    def for_mode(quick: bool, **kw: Any) -> 'BenchOptions':
        if quick:
            # measured (load 2-2.5): 58 s with 100 + 20 grid steps, 1 s tracking, 50 peer obstacle
            # steps, 2 s lockstep, 5 s realtime. What costs: the Np = 80 and 20-obstacle grid rows
            # (50-80 ms a step at the cold start), the peer (75-100 ms a step, NLP build 1.5-4.5 s)
            # and the graph start-up (5-8 s per run, not shortened here); the figures of the quick
            # run only show that every part works (the grid measures the start transient)
            base = dict(quick=True, grid_steps=20, warmup=5, track_t_end=0.3, realtime_s=2.0,
                        peer_obstacle_steps=10, lockstep_s=1.0, profile_steps=30, realtime_rt=False)
            base.update(kw)
            return BenchOptions(**base)
        return BenchOptions(**kw)


# --------------------------------------------------------------------------------------------
# statistics

def _stats_ms(seconds: Sequence[float] | np.ndarray) -> dict[str, float | int]:
    a = np.asarray(seconds, dtype=float) * 1e3
    if a.size == 0:
        return {'n': 0}
    return {'n': int(a.size), 'median': float(np.median(a)), 'mean': float(np.mean(a)),
            'p99': float(np.percentile(a, 99)), 'max': float(np.max(a)), 'min': float(np.min(a))}


def _stats(values: Sequence[float] | np.ndarray) -> dict[str, float | int]:
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return {'n': 0}
    return {'n': int(a.size), 'median': float(np.median(a)), 'mean': float(np.mean(a)),
            'p99': float(np.percentile(a, 99)), 'max': float(np.max(a))}


def growth_exponent(x: Sequence[float], y: Sequence[float]) -> float | None:
    """Least-squares slope of log y against log x (points with x <= 0 or y <= 0 are dropped)."""
    pts = [(math.log(a), math.log(b)) for a, b in zip(x, y) if a > 0 and b > 0]
    if len(pts) < 2:
        return None
    lx, ly = np.array(pts).T
    return float(np.polyfit(lx, ly, 1)[0])


# --------------------------------------------------------------------------------------------
# the task

# the paper circle r(t) = (cos t, sin t) [m] (one definition, ffsm_model.geometry)
reference = paper_circle


def initial_theta_on_circle(model: Any, target: Sequence[float] = (1.0, 0.0), psi0: float = 0.0,
                            elbow: float = 1.0) -> np.ndarray:
    """Joint angles [rad] at rest, zero momentum, with the EE on ``target`` (``ffsm_model.ik``)."""
    return initial_theta(model, target, psi0, elbow)


def obstacles_near_arm(m: int, ring_radius: float = 1.3, radius: float = 0.05,
                       phase: float = 0.3) -> np.ndarray:
    """``m`` static obstacles (m, 5) [x, y, vx, vy, radius] evenly on a ring around the EE circle.

    With the default ring (1.3 m) and radius (0.05 m) each obstacle surface is 0.25 m from the EE
    path: inside the default damper influence distance (0.3 m), so damper rows are active as the
    arm passes, but clear of it.
    """
    if m <= 0:
        return np.zeros((0, 5))
    ang = phase + 2.0 * math.pi * np.arange(m) / m
    out = np.zeros((m, 5))
    out[:, 0] = ring_radius * np.cos(ang)
    out[:, 1] = ring_radius * np.sin(ang)
    out[:, 4] = radius
    return out


# --------------------------------------------------------------------------------------------
# the controller

def _controller_api() -> tuple[Any, Any, Any]:
    """(NmpcController, config_from_dict, NMPC_PARAMS) or raise ImportError."""
    from ffsm_nmpc_node.config import NMPC_PARAMS, config_from_dict
    from ffsm_nmpc_node.mpc import NmpcController
    return NmpcController, config_from_dict, NMPC_PARAMS


def _status_name(code: Any) -> str:
    try:
        from ffsm_interfaces.step_info import STATUS_CODES
        for name, value in STATUS_CODES.items():
            if value == code:
                return name
    except ImportError:
        pass
    return str(code)


def _spec_max(specs: Sequence[Any], name: str) -> float | None:
    for s in specs:
        if s.name == name:
            return s.max
    return None


def _breakdown(res: Any, ctrl: Any) -> tuple[float | None, float | None, str]:
    """(build_s, solve_s, source) of one step, from what the controller exposes."""
    for obj in (res, ctrl):
        tm = getattr(obj, 'timings', None) or getattr(obj, 'last_timings', None)
        if isinstance(tm, dict) and tm:
            solve = tm.get('solve_s', tm.get('solve'))
            build = tm.get('build_s', tm.get('build'))
            if build is None and solve is not None:
                build = sum(v for k, v in tm.items() if k not in ('solve_s', 'solve', 'total_s', 'total'))
            return build, solve, 'controller timings'
    build = getattr(res, 'build_time_s', None)
    solve = getattr(res, 'solve_time_s', None)
    if build is not None:
        return build, solve, 'controller build_time_s / solve_time_s'
    return None, solve, ('measured around the controller: solve = StepResult.solve_time_s (OSQP update + '
                         'solve), build = measured step - solve (re-linearisation, QP data, torque)')


class _Loop:
    """Our controller on the plant, tracking the paper circle: the one closed loop
    (``ffsm_eval.closed_loop.ClosedLoop``), started at rest with the EE on r(0); what every
    controller figure runs. ``run`` continues where the previous call stopped (warm-up, then the
    recorded steps)."""

    def __init__(self, model: Any, cfg_dict: dict[str, Any], h: float, substeps: int) -> None:
        from ffsm_eval.closed_loop import ClosedLoop
        from ffsm_model import model as fm
        NmpcController, config_from_dict, _ = _controller_api()
        self.fm, self.model, self.h = fm, model, h
        self.config = config_from_dict(cfg_dict)
        self.ctrl = NmpcController(model, self.config)
        self.Np = int(self.config.Np)
        q0 = fm.configuration_at_rest(model, initial_theta_on_circle(model))
        self._obstacles = np.zeros((0, 5))
        self.loop = ClosedLoop(model, self.config, reference=reference, obstacles=lambda t: self._obstacles,
                               q0=q0, qd0=np.zeros_like(q0), substeps=substeps, controller=self.ctrl)
        self.plant = self.loop.plant

    @property
    def k(self) -> int:
        return self.loop.k

    def run(self, steps: int, obstacles: np.ndarray, record: bool = True,
            ticks: list[Any] | None = None) -> dict[str, np.ndarray]:
        """``steps`` ticks with the static ``obstacles`` (m, 5); per-tick figures if ``record``;
        the ticks themselves appended to ``ticks`` if given."""
        K = int(steps)
        self._obstacles = np.asarray(obstacles, float).reshape(-1, 5)
        rec = {name: np.zeros(K) for name in ('step_s', 'plant_s', 'solve_s', 'build_s', 'iters',
                                              'active', 'fallback', 'err', 't')}
        rec['status'] = np.zeros(K, dtype=object)
        source = ''
        for i in range(K):
            tk = self.loop.tick()
            if ticks is not None:
                ticks.append(tk)
            if not record:
                continue
            res = tk.result
            build, solve, source = _breakdown(res, self.ctrl)
            rec['t'][i] = tk.t
            rec['step_s'][i] = tk.step_wall_s
            rec['plant_s'][i] = tk.plant_wall_s
            rec['solve_s'][i] = np.nan if solve is None else solve
            rec['build_s'][i] = (tk.step_wall_s - (solve or 0.0)) if build is None else build
            rec['iters'][i] = getattr(res, 'iterations', np.nan)
            rec['active'][i] = getattr(res, 'active_dampers', np.nan)
            fb = getattr(res, 'fallback', 0)
            rec['fallback'][i] = 0.0 if fb in (None, False, 0, '', 'none') else 1.0
            rec['status'][i] = _status_name(getattr(res, 'status', ''))
            rec['err'][i] = float(np.linalg.norm(tk.ee - tk.ref))
        rec['source'] = np.array(source)
        return rec


def bench_controller_grid(model: Any, opts: BenchOptions, log: Log) -> dict[str, Any]:
    """Step cost for the Np sweep (1 obstacle) and the obstacle sweep (Np = 20)."""
    _, _, specs = _controller_api()
    cap = _spec_max(specs, 'max_obstacles')
    default = _default_solver(specs)
    configs: list[tuple[int, int, str]] = [(Np, 1, default) for Np in opts.np_list]
    configs += [(20, m, default) for m in opts.obstacle_counts if (20, m, default) not in configs]
    if default is not None:
        configs += [(20, m, other) for other in opts.other_solvers if other != default
                    for m in opts.solver_obstacle_counts]
    rows = []
    for Np, m, solver in configs:
        in_qp = m if cap is None else int(min(m, cap))
        cfg = {'h': opts.h, 'Np': Np, 'Nc': max(1, Np // 2), 'max_obstacles': in_qp}
        if solver is not None:
            cfg['qp_solver'] = solver
        log(f'  controller Np={Np:3d} Nc={cfg["Nc"]:3d} obstacles={m:2d} solver={solver} ({opts.grid_steps} steps)')
        loop = _Loop(model, cfg, opts.h, opts.substeps)
        obs = obstacles_near_arm(m)
        loop.run(opts.warmup, obs, record=False)
        rec = loop.run(opts.grid_steps, obs)
        step = rec['step_s']
        solve = rec['solve_s']
        build = rec['build_s']
        share = float(np.nansum(build) / np.sum(step)) if np.sum(step) > 0 else None
        statuses: dict[str, int] = {}
        for s in rec['status']:
            statuses[s] = statuses.get(s, 0) + 1
        rows.append({
            'Np': Np, 'Nc': cfg['Nc'], 'obstacles': m, 'obstacles_in_qp': in_qp, 'qp_solver': solver,
            'steps': int(opts.grid_steps), 'warmup': int(opts.warmup),
            'step_ms': _stats_ms(step), 'solve_ms': _stats_ms(solve[np.isfinite(solve)]),
            'build_ms': _stats_ms(build[np.isfinite(build)]),
            'build_share': share, 'breakdown_source': str(rec['source']),
            'osqp_iterations': _stats(rec['iters'][np.isfinite(rec['iters'])]),
            'active_dampers_mean': float(np.nanmean(rec['active'])) if np.any(np.isfinite(rec['active'])) else None,
            'fallback_steps': int(np.sum(rec['fallback'])), 'statuses': statuses,
            'plant_step_ms': _stats_ms(rec['plant_s']),
            'tracking_error_mm': _stats(rec['err'] * 1e3),
        })
    main = [r for r in rows if r['qp_solver'] == default]
    np_rows = [r for r in main if r['obstacles'] == 1 and r['Np'] in opts.np_list]
    ob_rows = [r for r in main if r['Np'] == 20 and r['obstacles'] in opts.obstacle_counts]
    growth = {
        'Np_exponent': growth_exponent([r['Np'] for r in np_rows], [r['step_ms']['median'] for r in np_rows]),
        'Np_points': [[r['Np'], r['step_ms']['median']] for r in np_rows],
        'obstacle_exponent': growth_exponent([r['obstacles'] for r in ob_rows],
                                             [r['step_ms']['median'] for r in ob_rows]),
        'obstacle_points': [[r['obstacles'], r['step_ms']['median']] for r in ob_rows],
        'obstacle_cap_in_qp': cap,
        'method': 'least-squares slope of log(median step) vs log(Np) / log(obstacles), zero obstacles excluded',
    }
    return {'available': True, 'configs': rows, 'growth': growth, 'default_solver': default}


def _default_solver(specs: Sequence[Any]) -> str | None:
    for s in specs:
        if s.name == 'qp_solver':
            return str(s.default)
    return None


def _main_rows(ctrl: dict[str, Any]) -> list[dict[str, Any]]:
    """The grid rows of the default QP backend (the targets and growth fits use these)."""
    d = ctrl.get('default_solver')
    return [r for r in ctrl.get('configs', []) if r.get('qp_solver') == d]


def _tracking_config(opts: BenchOptions) -> dict[str, Any]:
    """Our controller's settings beside the peer (bench_tracking's docstring says why)."""
    return {'h': opts.h, 'Np': 20, 'Nc': 10, 'T': float(opts.track_T),
            'osqp_eps_abs': float(opts.track_eps), 'osqp_eps_rel': float(opts.track_eps)}


def bench_tracking(model: Any, opts: BenchOptions, log: Log) -> dict[str, Any]:
    """Our controller in closed loop on the circle (no obstacle): RMS and simulated s per wall s.

    Settings: Np = 20, Nc = Np / 2 (as in the grid), ``T = opts.track_T`` (1e-4), every other
    parameter at its default. Why T: on this task the second-lap RMS is set by how fast the
    controller rejects its own model error (the prediction holds the joint acceleration u over a
    period, the plant holds the torque H u + c: about 0.8 um one-step EE prediction error, RMS),
    and the default T = 1e-2 on the input increments makes that rejection slow. Measured on this
    loop (2 laps, window [2 pi, 4 pi)): T = 1e-2 -> 5.9 um, 1e-3 -> 3.1 um, 1e-4 -> 1.7 um,
    1e-6 -> 1.8 um; the OSQP tolerances (1e-4 .. 1e-8), polishing, torque_stride and Q_terminal
    change nothing (an exact dense solve of the same QP gives the same RMS). The default stays
    1e-2: with obstacles near the arm T = 1e-4 needs about 1.8x the OSQP iterations (mean 29 -> 52
    after the start) for no gain in accuracy there.

    Tolerance (``opts.track_eps``, 1e-7): since the torque is computed from both ends of the period
    (mpc.py) the model error no longer dominates at T = 1e-4 and the OSQP tolerance does. Measured
    on this loop (reduced QP, 2026-12-15): eps 1e-6 -> 1.60 um, 1e-7 -> 0.65 um (the peer's IPOPT
    runs at tol 1e-8). The step times of the comparison are those of this run, so the cost of the
    tighter tolerance is in the speed ratio too.
    """
    K = int(round(opts.track_t_end / opts.h))
    cfg = _tracking_config(opts)
    log(f'  our closed loop: {K} steps ({opts.track_t_end:.2f} s simulated), Np=20, Nc=10, '
        f'T={opts.track_T:g}, OSQP eps {opts.track_eps:g}, other defaults')
    loop = _Loop(model, cfg, opts.h, opts.substeps)
    t0 = time.perf_counter()
    rec = loop.run(K, np.zeros((0, 5)))
    wall = time.perf_counter() - t0
    win = _rms_window(opts.track_t_end)
    sel = (rec['t'] >= win[0]) & (rec['t'] < win[1])
    cfg_used = {f.name: getattr(loop.config, f.name) for f in dataclasses.fields(loop.config)}
    return {
        'config': {k: _jsonable(v) for k, v in cfg_used.items()},
        'steps': K, 't_end_s': opts.track_t_end, 'wall_s': wall,
        'sim_s_per_wall_s': opts.track_t_end / wall,
        'step_ms': _stats_ms(rec['step_s']), 'plant_step_ms': _stats_ms(rec['plant_s']),
        'rms_window_s': list(win), 'rms_mm': float(np.sqrt(np.mean(rec['err'][sel] ** 2)) * 1e3),
        'max_err_mm': float(np.max(rec['err'][sel]) * 1e3),
        'fallback_steps': int(np.sum(rec['fallback'])),
    }


def _rms_window(t_end: float) -> tuple[float, float]:
    if t_end >= 2 * LAP - 1e-9:
        return (LAP, 2 * LAP)
    return (0.5 * t_end, t_end)


def _jsonable(v: Any) -> Any:
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None     # strict JSON: no NaN / Infinity
    if isinstance(v, (int, np.integer, bool, str)) or v is None:
        return v.item() if isinstance(v, np.generic) else v
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_jsonable(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    return str(v)


# --------------------------------------------------------------------------------------------
# the plant alone

def bench_plant(model: Any, opts: BenchOptions, log: Log) -> dict[str, Any]:
    """The plant's control period with the default kernel (``Plant(kernel='auto')``: the compiled
    period when numba is installed) and, beside it, the numpy reference."""
    from ffsm_model import model as fm
    from ffsm_sim.plant import Plant
    steps = 100 if opts.quick else 500
    log(f'  plant: {steps} control periods of {opts.substeps} RK4 substeps, each kernel')
    th0 = initial_theta_on_circle(model)
    tau = np.array([1.0, -0.5])[:model.n] if model.n >= 2 else np.ones(model.n)

    def run(kernel: str) -> tuple[Any, np.ndarray]:
        plant = Plant(model, opts.h / opts.substeps, opts.substeps, q0=fm.configuration_at_rest(model, th0),
                      kernel=kernel)
        plant.step(tau)                                  # the kernel's first call (JIT load) apart
        times = np.zeros(steps)
        for k in range(steps):
            t0 = time.perf_counter()
            plant.step(tau * math.cos(0.01 * k))
            times[k] = time.perf_counter() - t0
        return plant, times
    plant, times = run('auto')
    _, ref_times = run('numpy')
    fd = np.zeros(200)
    q, qd = plant.state
    for k in range(fd.size):
        t0 = time.perf_counter()
        fm.forward_dynamics(model, q, qd, tau)
        fd[k] = time.perf_counter() - t0
    return {'substeps': opts.substeps, 'dt_substep_s': opts.h / opts.substeps, 'kernel': plant.kernel,
            'step_ms': _stats_ms(times), 'numpy_step_ms': _stats_ms(ref_times), 'forward_dynamics_ms': _stats_ms(fd),
            'plant_only_sim_s_per_wall_s': opts.h * steps / float(np.sum(times))}


# --------------------------------------------------------------------------------------------
# the peer

def bench_peer(model: Any, opts: BenchOptions, log: Log) -> dict[str, Any]:
    from ffsm_bench import peer_ipopt as pi
    pi.ensure_casadi(install=True, log=log)
    from ffsm_model import model as fm
    cfg = pi.PeerConfig(h=opts.h, Np=20, tau_max=10.0, max_obstacles=1)
    t0 = time.perf_counter()
    peer = pi.IpoptPeer(model, cfg)
    build_s = time.perf_counter() - t0
    th0 = initial_theta_on_circle(model)
    x0 = np.concatenate([th0, np.zeros(model.n), [0.0]])
    K = int(round(opts.track_t_end / opts.h))
    log(f'  IPOPT peer: NLP built in {build_s:.2f} s; closed loop {K} steps (about 60-70 ms each)')
    last = [time.perf_counter()]

    def progress(k: int, total: int) -> None:
        if time.perf_counter() - last[0] > 15.0:
            last[0] = time.perf_counter()
            log(f'    peer step {k}/{total}')

    run = pi.run_peer_closed_loop(peer, opts.track_t_end, x0=x0, model=model, progress=progress)
    win = _rms_window(opts.track_t_end)
    sel = (run.t >= win[0]) & (run.t < win[1])
    err = run.error()
    out = {
        'available': True, 'config': _jsonable(dataclasses.asdict(cfg)), 'build_s': build_s,
        'plant': run.plant, 'notes': run.notes, 'steps': K, 't_end_s': opts.track_t_end,
        'step_ms': _stats_ms(run.step_time_s), 'solve_ms': _stats_ms(run.solve_time_s),
        'ipopt_iterations': _stats(run.iterations), 'success_rate': float(np.mean(run.success)),
        'rms_window_s': list(win), 'rms_mm': float(np.sqrt(np.mean(err[sel] ** 2)) * 1e3),
        'max_err_mm': float(np.max(err[sel]) * 1e3),
        'options': 'ipopt: print_level 0, warm_start_init_point yes, mu_init 1e-5, tol 1e-8, '
                   f'max_iter {cfg.max_iter}; exact Hessian, MUMPS, CasADi SX virtual machine (no codegen)',
    }
    # the peer with one obstacle near the arm (timing only; the constraint is active part of the time)
    k_obs = min(int(opts.peer_obstacle_steps), max(5, K))
    peer.reset()
    obs = obstacles_near_arm(1)
    run_o = pi.run_peer_closed_loop(peer, k_obs * opts.h, x0=x0, model=model,
                                    obstacles_fn=lambda t: obs)
    err_o = run_o.error()
    out['one_obstacle'] = {'steps': k_obs, 'step_ms': _stats_ms(run_o.step_time_s),
                           'ipopt_iterations': _stats(run_o.iterations),
                           'success_rate': float(np.mean(run_o.success)),
                           'min_clearance_m': float(np.min(run_o.min_clearance)),
                           'rms_mm': float(np.sqrt(np.mean(err_o ** 2)) * 1e3),
                           'max_err_mm': float(np.max(err_o) * 1e3)}
    # ours on the same task (same start, obstacle, plant and steps; the settings of bench_tracking):
    # the side-by-side with an obstacle, the error over the whole run (start transient included)
    loop = _Loop(model, _tracking_config(opts), opts.h, opts.substeps)
    ticks: list[Any] = []
    rec = loop.run(k_obs, obs, ticks=ticks)
    out['ours_one_obstacle'] = {'steps': k_obs, 'step_ms': _stats_ms(rec['step_s']),
                                'min_clearance_m': float(min(tk.clearance for tk in ticks)),
                                'rms_mm': float(np.sqrt(np.mean(rec['err'] ** 2)) * 1e3),
                                'max_err_mm': float(np.max(rec['err']) * 1e3),
                                'fallback_steps': int(np.sum(rec['fallback']))}
    return out


# --------------------------------------------------------------------------------------------
# the graph

def sim_realtime_diagnostics(bag_dir: Any) -> dict[str, Any]:
    """The simulator's own realtime figures: its newest ``/diagnostics`` status in the bag
    (``hardware_id`` ffsm_sim): command arrival at the simulator minus the state stamp
    (``cmd_latency_p50_ms`` / ``_p99_ms`` / ``_max_ms`` over the newest 10000 states), ``missed_periods``
    (ticks at which the command for the previous state had not arrived), ``commands_late``,
    ``late_ticks``, ``zero_torque_timeouts``, ``tick_p99_ms``. Empty if the bag holds none."""
    from pathlib import Path

    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    from ffsm_interfaces import topics as T
    store = get_typestore(Stores.ROS2_JAZZY)
    newest: dict[str, str] = {}
    with Reader(Path(bag_dir)) as reader:
        conns = [c for c in reader.connections if c.topic == T.TOPIC_DIAGNOSTICS]
        for conn, _, raw in reader.messages(connections=conns):
            msg = store.deserialize_cdr(bytes(raw), conn.msgtype)
            for st in msg.status:
                if st.hardware_id == 'ffsm_sim':
                    newest = {kv.key: kv.value for kv in st.values}
    keys = ('start_instant_ns', 'cmd_latency_p50_ms', 'cmd_latency_p99_ms', 'cmd_latency_max_ms', 'cmd_latency_n',
            'missed_periods',
            'commands_late', 'late_ticks', 'zero_torque_timeouts', 'tick_p50_ms', 'tick_p99_ms', 'tick_max_ms')
    out: dict[str, Any] = {}
    for k in keys:
        if k in newest:
            try:
                out[k] = float(newest[k])
            except ValueError:
                continue
    return out


def bag_timing(bag_dir: Any, period_s: float) -> dict[str, Any]:
    """Timing figures of a recorded run from its bag.

    For every ``/ffsm/joint_states`` (the simulator's state, stamp t_k) and ``/ffsm/torque_cmd``
    (stamp = the state it answers) the recorder's receive time (``log_time``, wall clock
    ``time.time_ns()``) is used: the recorder subscribes to the same topics as the simulator, so the
    command's receive time at the recorder stands in for its arrival at the simulator.

    Returns sim seconds per wall second (first to last state), the state->command latency
    ``log_time(cmd) - stamp`` [ms] (meaningful in realtime, where stamps are wall-clock), the
    states never answered, and the commands later than one period.
    """
    from pathlib import Path

    from rosbags.rosbag2 import Reader

    from ffsm_interfaces import topics as T
    from ffsm_interfaces.cdr import header_stamp_ns
    states: dict[int, int] = {}
    cmds: dict[int, int] = {}
    with Reader(Path(bag_dir)) as reader:
        conns = [c for c in reader.connections if c.topic in (T.TOPIC_JOINT_STATES, T.TOPIC_TORQUE_CMD)]
        for conn, log_ns, raw in reader.messages(connections=conns):
            stamp = header_stamp_ns(bytes(raw))
            target = states if conn.topic == T.TOPIC_JOINT_STATES else cmds
            target.setdefault(stamp, int(log_ns))       # first copy (lockstep may re-send a tick)
    if len(states) < 2:
        return {'states': len(states), 'commands': len(cmds), 'reason': 'fewer than two states in the bag'}
    st_all = np.array(sorted(states))
    first_cmd = min(cmds) if cmds else None
    # states before the controller's first command (graph start-up) are counted apart
    st = st_all if first_cmd is None else st_all[st_all >= first_cmd]
    if st.size < 2:
        st = st_all
    log_first, log_last = states[int(st[0])], states[int(st[-1])]
    answered = [s for s in st[:-1] if int(s) in cmds]
    lat = np.array([(cmds[int(s)] - int(s)) * 1e-6 for s in answered])
    lat_log = np.array([(cmds[int(s)] - states[int(s)]) * 1e-6 for s in answered])
    out = {
        'states': int(st.size), 'commands': len(cmds),
        'states_before_first_command': int(st_all.size - st.size),
        'sim_span_s': float((st[-1] - st[0]) * 1e-9), 'wall_span_s': float((log_last - log_first) * 1e-9),
        'unanswered_states': int(st.size - 1 - len(answered)),
        'late_commands': int(np.sum(lat > period_s * 1e3)) if lat.size else 0,
        'latency_ms': ({'p50': float(np.percentile(lat, 50)), 'p99': float(np.percentile(lat, 99)),
                        'max': float(np.max(lat)), 'mean': float(np.mean(lat))} if lat.size else {}),
        'state_to_command_at_recorder_ms': ({'p50': float(np.percentile(lat_log, 50)),
                                             'p99': float(np.percentile(lat_log, 99)),
                                             'max': float(np.max(lat_log))} if lat_log.size else {}),
    }
    out['sim_s_per_wall_s'] = out['sim_span_s'] / out['wall_span_s'] if out['wall_span_s'] > 0 else None
    return out


def _run_realtime(scn: Any, out: Any, wall_s: float, rt: bool = False) -> dict[str, Any]:
    """Run the graph in realtime for ``wall_s`` wall seconds with the recorder (launcher directly);
    ``rt``: the simulator and the controller under ``ffsm_graph.rt_sched`` (as ``./ffsm run --rt``).

    ``cmd_run.run_scenario`` compares the realtime state stamps (wall clock, epoch) with the
    duration and stops at once, so the realtime run starts the same graph through the launcher.
    """
    from pathlib import Path

    from ffsm_graph.cmd_run import _Progress, build_graph, open_run, run_pids
    from ffsm_graph.cpu_budget import CpuBudget
    from ffsm_graph.launcher import Launcher
    cpu: dict[str, float] = {}
    rt_ok, rt_report = None, []
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    bag_dir = out / 'bag'
    graph, recorder = build_graph(scn, bag_dir)
    launcher = Launcher(graph, domain=None, discovery_range='LOCALHOST',
                        discovery_timeout=float(scn.run['discovery_timeout_s']), echo=False,
                        log_dir=out / 'logs')
    launcher.spec = launcher.spec.__class__((recorder,) + launcher.spec.nodes, launcher.spec.name)
    code = 0
    progress = None
    try:
        launcher.start()
        if rt:
            from ffsm_graph import rt_sched
            from ffsm_graph.cmd_run import NODE_NMPC, NODE_SIM
            rt_ok, rt_report = rt_sched.apply({NODE_SIM: launcher.pid(NODE_SIM), NODE_NMPC: launcher.pid(NODE_NMPC)})
        # the common start (ffsm_interfaces.startgate): the nodes hold their first tick until it is given
        progress = _Progress(launcher.env, scn.period_s)
        start_ns = open_run(progress, scn, lambda _s: None) or time.time_ns()
        time.sleep(max(0.0, (start_ns - time.time_ns()) * 1e-9))
        budget = CpuBudget(run_pids(launcher))
        states0 = progress.states
        t_end = time.monotonic() + wall_s
        while time.monotonic() < t_end:
            if launcher.failure is not None and launcher.failure.kind != 'finished':
                code = 1
                break
            time.sleep(0.1)
        budget.stop()
        cpu = budget.per_tick_ms(progress.states - states0)
    finally:
        if progress is not None:
            progress.close()
        launcher.stop()
    return {'code': code, 'bag_dir': str(bag_dir), 'sim_time_s': wall_s, 'cpu_ms_per_tick': cpu,
            'rt_permitted': rt_ok, 'rt_report': rt_report}


def _alignment(tmp: Any, out: dict[str, Any], period_s: float) -> dict[str, Any]:
    """issue 16: the realtime and the lockstep run of the paper scenario on one time axis
    (``ffsm_eval.alignment``; the realtime run's origin is its common start instant S, from the
    simulator's diagnostics)."""
    from ffsm_eval.alignment import alignment
    from ffsm_eval.evaluation import analyse, load_run
    lock_bag, real_bag = tmp / 'lockstep' / 'bag', tmp / 'realtime' / 'bag'
    if not ((lock_bag / 'metadata.yaml').exists() and (real_bag / 'metadata.yaml').exists()):
        return {'reason': 'a run left no complete bag'}
    s_ns = ((out.get('realtime') or {}).get('at_sim') or {}).get('start_instant_ns')
    try:
        lock_run, real_run = load_run(lock_bag), load_run(real_bag)
        return alignment(analyse(lock_run).metrics, analyse(real_run).metrics, lock_run, real_run, period_s,
                         origin_s=None if s_ns is None else s_ns * 1e-9)
    except Exception as exc:  # noqa: BLE001 - a figure of the bench, never its failure
        return {'reason': f'{type(exc).__name__}: {exc}'}


def bench_graph(opts: BenchOptions, log: Log) -> dict[str, Any]:
    """Lockstep and realtime figures of the node graph on the paper scenario (``ffsm_graph.cmd_run``)."""
    import io
    import shutil
    import tempfile
    from pathlib import Path
    try:
        from ffsm_graph.cmd_run import run_scenario
        from ffsm_graph.scenario import load_scenario, resolve_scenario
    except ImportError as exc:
        return {'available': False, 'reason': f'not available yet: the scenario runner is missing ({exc})'}
    try:
        scn = load_scenario(resolve_scenario('paper'))
    except Exception as exc:  # a missing file (ConfigError) or a section loader not landed yet
        return {'available': False, 'reason': f'not available yet: cannot load the paper scenario '
                                              f'({type(exc).__name__}: {exc})'}
    out: dict[str, Any] = {'available': True, 'scenario': scn.source, 'notes': []}
    tmp = Path(tempfile.mkdtemp(prefix='ffsm-bench-'))
    try:
        lock_s = float(scn.run['duration_s']) if opts.lockstep_s is None else float(opts.lockstep_s)
        runs = [('lockstep', scn.with_overrides(mode='lockstep', duration_s=lock_s)),
                ('realtime', scn.with_overrides(mode='realtime', duration_s=float(opts.realtime_s)))]
        if opts.realtime_rt:
            runs.append(('realtime_rt', runs[-1][1]))
        for name, sc in runs:
            log(f'  graph {name}: {sc.run["duration_s"]:g} s simulated (paper scenario, recorder on'
                + (', --rt scheduling' if name == 'realtime_rt' else '') + ')')
            buf = io.StringIO()
            t0 = time.perf_counter()
            if name == 'lockstep':
                rr = run_scenario(sc, tmp / name, evaluate=False, echo=False, progress_stream=buf)
            else:
                rr = _run_realtime(sc, tmp / name, float(opts.realtime_s), rt=name == 'realtime_rt')
            wall = time.perf_counter() - t0
            fig: dict[str, Any] = {'code': int(rr['code']), 'duration_s': float(sc.run['duration_s']),
                                   'sim_time_s': float(rr['sim_time_s']), 'wall_incl_startup_s': wall,
                                   'cpu_ms_per_tick': dict(rr.get('cpu_ms_per_tick') or {})}
            bag = Path(rr['bag_dir'])
            if (bag / 'metadata.yaml').exists():
                fig.update(bag_timing(bag, sc.period_s))
            else:
                fig['reason'] = 'no complete bag'
            if rr['code'] != 0:
                fig['runner_log_tail'] = buf.getvalue().splitlines()[-8:]
            if name == 'realtime_rt':
                fig['rt_permitted'], fig['rt_report'] = rr.get('rt_permitted'), list(rr.get('rt_report') or [])
                if not fig['rt_permitted']:
                    log('  graph realtime_rt: real-time scheduling not (fully) permitted here: '
                        + '; '.join(fig['rt_report']))
            if name.startswith('realtime'):
                fig['missed_periods'] = (fig.get('unanswered_states', 0) + fig.get('late_commands', 0)
                                         if 'states' in fig and fig.get('states', 0) >= 2 else None)
                if (bag / 'metadata.yaml').exists():
                    fig['at_sim'] = sim_realtime_diagnostics(bag)
            else:   # lockstep stamps are simulated time: only the recorder-side delay means something
                fig.pop('latency_ms', None)
                fig.pop('late_commands', None)
            out[name] = fig
        out['alignment'] = _alignment(tmp, out, scn.period_s)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    out['notes'].append('lockstep: sim s / wall s between the first and the last state in the bag (startup and '
                        'shutdown excluded)')
    out['notes'].append('CPU budget per tick: user + system CPU of each node process (all threads, /proc/<pid>/stat) '
                        'from the run\'s start to its end, divided by the states the simulator published meanwhile; '
                        '"run monitor" = the process running the launcher and the progress monitor')
    out['notes'].append('realtime at the simulator: its own /diagnostics (the newest in the bag): arrival of the '
                        'first command for a state minus that state stamp (taken at the start of the tick; the period '
                        'was integrated when the previous command arrived, so the state goes out at once), over the '
                        'newest 10000 states; missed '
                        'periods = ticks at which the command for the previous state had not arrived')
    out['notes'].append('realtime, recorder view: recorder receive time of /ffsm/torque_cmd minus its header stamp '
                        '(the state stamp, wall clock); missed periods = states never answered + commands later '
                        'than one period; the recorder runs at run.background_nice (10: behind the simulator and the '
                        'controller), so its receive times lag whenever they compute: the simulator\'s view decides')
    return out


# --------------------------------------------------------------------------------------------
# profile

def profile_controller(model: Any, opts: BenchOptions, Np: int = 20, m: int = 1, steps: int = 200,
                       top: int = 15) -> dict[str, Any]:
    """cProfile of the controller step (stdlib; deterministic, so absolute times are inflated)."""
    import cProfile
    import pstats
    _, _, specs = _controller_api()
    cap = _spec_max(specs, 'max_obstacles')
    loop = _Loop(model, {'h': opts.h, 'Np': Np, 'Nc': Np // 2,
                         'max_obstacles': m if cap is None else int(min(m, cap))}, opts.h, opts.substeps)
    obs = obstacles_near_arm(m)
    loop.run(opts.warmup, obs, record=False)
    prof = cProfile.Profile()
    ticks: list[Any] = []
    loop.run(steps, obs, record=False, ticks=ticks)
    states = [(tk.t, tk.q, tk.qd, tk.reference) for tk in ticks]
    # replay the recorded states under the profiler (same warm-start path as the loop)
    try:
        return _pyinstrument_profile(loop, states, obs, Np, m, top)
    except ImportError:
        pass
    prof.enable()
    for t, q, qd, r in states:
        loop.ctrl.step(t, q, qd, r, obs)
    prof.disable()
    st = pstats.Stats(prof)
    total = st.total_tt
    rows = []
    for (file, line, func), (cc, nc, tt, ct, _) in sorted(st.stats.items(), key=lambda kv: -kv[1][3]):
        rows.append({'function': f'{file.split("/")[-1]}:{line}({func})', 'calls_per_step': nc / steps,
                     'cum_ms_per_step': ct / steps * 1e3, 'self_ms_per_step': tt / steps * 1e3})
    by_self = sorted(rows, key=lambda r: -r['self_ms_per_step'])[:top]
    return {'tool': 'cProfile', 'Np': Np, 'obstacles': m, 'steps': steps,
            'profiled_ms_per_step': total / steps * 1e3, 'top_cumulative': rows[:top], 'top_self': by_self}


def _pyinstrument_profile(loop: Any, states: list[Any], obs: np.ndarray, Np: int, m: int,
                          top: int) -> dict[str, Any]:
    """Sampling profile (pyinstrument, 0.2 ms interval) of the replayed controller steps."""
    from pyinstrument import Profiler
    t0 = time.perf_counter()
    for t, q, qd, r in states:
        loop.ctrl.step(t, q, qd, r, obs)
    plain = (time.perf_counter() - t0) / len(states)
    prof = Profiler(interval=0.0002)
    prof.start()
    for t, q, qd, r in states:
        loop.ctrl.step(t, q, qd, r, obs)
    prof.stop()
    root = prof.last_session.root_frame()
    self_t: dict[str, float] = {}
    cum_t: dict[str, float] = {}

    def key(f: Any) -> str:
        return f"{(f.file_path_short or '?').split('/')[-1]}:{f.line_no}({f.function})"

    def walk(f: Any, parent: str | None, seen: frozenset) -> None:
        if f.function == '[self]' or getattr(f, 'is_synthetic', False):
            if parent is not None:
                self_t[parent] = self_t.get(parent, 0.0) + f.time
            return
        k = key(f)
        if k not in seen:                      # count recursion once in the cumulative time
            cum_t[k] = cum_t.get(k, 0.0) + f.time
        if not f.children:
            self_t[k] = self_t.get(k, 0.0) + f.time
        for c in f.children:
            walk(c, k, seen | {k})

    walk(root, None, frozenset())
    total = root.time
    n = len(states)
    rows = [{'function': k, 'self_ms_per_step': self_t.get(k, 0.0) / n * 1e3,
             'cum_ms_per_step': cum_t.get(k, 0.0) / n * 1e3, 'self_share': self_t.get(k, 0.0) / total,
             'calls_per_step': None} for k in cum_t]
    return {'tool': 'pyinstrument (sampling, 0.2 ms)', 'Np': Np, 'obstacles': m, 'steps': n,
            'unprofiled_ms_per_step': plain * 1e3, 'profiled_ms_per_step': total / n * 1e3,
            'top_self': sorted(rows, key=lambda r: -r['self_ms_per_step'])[:top],
            'top_cumulative': sorted(rows, key=lambda r: -r['cum_ms_per_step'])[:top]}


# --------------------------------------------------------------------------------------------
# targets

TARGETS: tuple[tuple[str, str], ...] = (
    ('step_p50', 'Np = 20, one obstacle: controller step p50 <= 0.5 ms'),
    ('step_p99', 'Np = 20, one obstacle: controller step p99 <= 2 ms'),
    ('peer_speedup', '>= 100x faster per step (median) than the IPOPT peer'),
    ('peer_rms', 'tracking RMS within 5x of the peer (same window)'),
    ('peer_speedup_obstacle', 'median step at least 100x faster than the IPOPT peer, one obstacle near the arm'),
    ('peer_rms_obstacle', 'tracking RMS within 5x of the peer, one obstacle near the arm'),
    ('growth_Np', 'step cost no worse than linear in Np up to 80 (exponent <= 1)'),
    ('growth_obstacles', 'step cost no worse than linear in obstacles up to 20 (exponent <= 1)'),
    ('lockstep', 'lockstep graph >= 10x faster than real time'),
    ('realtime_missed', 'realtime 100 Hz for 60 s: 0 missed periods'),
    ('realtime_latency', 'realtime 100 Hz: p99 latency state stamp -> command at the sim <= 3 ms'),
    # issue 13 (avoidance everywhere: the step with obstacles)
    ('step_p99_1', 'issue 13: Np = 20, one obstacle, step p99 <= 1 ms'),
    ('step_p50_5', 'issue 13: Np = 20, 5 obstacles, step p50 <= 1 ms'),
    ('step_p99_5', 'issue 13: Np = 20, 5 obstacles, step p99 <= 2 ms'),
    ('step_p99_20', 'issue 13: Np = 20, 20 obstacles, step p99 <= 5 ms'),
    # issue 16 (real time that holds)
    ('lockstep_4x', 'issue 16: lockstep >= 4x real time (paper scenario)'),
    ('realtime_max', 'issue 16: realtime 100 Hz, latency max at the sim <= 10 ms'),
    ('realtime_zero_torque', 'issue 16: realtime 100 Hz, 0 zero-torque timeouts at the sim'),
    ('realtime_rt_max', 'issue 16: realtime 100 Hz with --rt (where permitted), latency max at the sim <= 5 ms'),
    ('realtime_alignment', 'issue 16: realtime and lockstep paper runs: CF windows and obstacle motion within one period'),
)


def evaluate_targets(res: dict[str, Any]) -> list[dict[str, Any]]:
    out = []

    def put(tid: str, value: Any, limit: float, unit: str, ok: bool | None, note: str = '') -> None:
        text = dict(TARGETS)[tid]
        status = 'n/a' if ok is None else ('pass' if ok else 'miss')
        out.append({'id': tid, 'target': text, 'value': value, 'limit': limit, 'unit': unit,
                    'status': status, 'note': note})

    ctrl = res.get('controller', {})
    row = None
    for r in _main_rows(ctrl):
        if r['Np'] == 20 and r['obstacles'] == 1:
            row = r
    if row:
        put('step_p50', row['step_ms']['median'], 0.5, 'ms', row['step_ms']['median'] <= 0.5)
        put('step_p99', row['step_ms']['p99'], 2.0, 'ms', row['step_ms']['p99'] <= 2.0)
    else:
        put('step_p50', None, 0.5, 'ms', None, ctrl.get('reason', 'not measured'))
        put('step_p99', None, 2.0, 'ms', None, ctrl.get('reason', 'not measured'))
    cmp_ = res.get('comparison') or {}
    if cmp_.get('step_ratio_median') is not None:
        put('peer_speedup', cmp_['step_ratio_median'], 100.0, 'x', cmp_['step_ratio_median'] >= 100.0)
    else:
        put('peer_speedup', None, 100.0, 'x', None, cmp_.get('reason', 'peer or controller not run'))
    if cmp_.get('rms_ratio') is not None:
        w = cmp_.get('rms_window_s') or [0, 0]
        put('peer_rms', cmp_['rms_ratio'], 5.0, 'x', cmp_['rms_ratio'] <= 5.0,
            f"ours {cmp_['ours_rms_mm']:.3g} mm, peer {cmp_['peer_rms_mm']:.3g} mm, t in [{w[0]:.2f}, {w[1]:.2f}) s")
    else:
        put('peer_rms', None, 5.0, 'x', None, cmp_.get('reason', 'peer or controller not run'))
    po = (res.get('peer') or {}).get('one_obstacle') or {}
    oo = (res.get('peer') or {}).get('ours_one_obstacle') or {}
    if 'rms_mm' in po and 'rms_mm' in oo:
        sp = po['step_ms']['median'] / oo['step_ms']['median']
        put('peer_speedup_obstacle', sp, 100.0, 'x', sp >= 100.0, f"{po['steps']} steps, one obstacle near the arm")
        rr = oo['rms_mm'] / po['rms_mm'] if po['rms_mm'] > 0 else None
        put('peer_rms_obstacle', rr, 5.0, 'x', None if rr is None else rr <= 5.0,
            f"ours {oo['rms_mm']:.3g} mm, peer {po['rms_mm']:.3g} mm over the whole run")
    else:
        put('peer_speedup_obstacle', None, 100.0, 'x', None, 'peer or controller not run')
        put('peer_rms_obstacle', None, 5.0, 'x', None, 'peer or controller not run')
    g = ctrl.get('growth', {})
    for tid, key, pts in (('growth_Np', 'Np_exponent', 'Np_points'),
                          ('growth_obstacles', 'obstacle_exponent', 'obstacle_points')):
        v = g.get(key)
        note = '' if v is not None else ctrl.get('reason', 'not measured')
        if v is not None:
            xs = {p[0] for p in g.get(pts, [])}
            axis = 'Np' if tid == 'growth_Np' else 'obstacles'
            fb = [(r[axis], r['fallback_steps'] / max(r['steps'], 1)) for r in _main_rows(ctrl)
                  if r[axis] in xs and (r['obstacles'] == 1 if axis == 'Np' else r['Np'] == 20)]
            bad = [f'{x}: {f:.0%}' for x, f in fb if f > 0.05]
            if bad:
                note = ('fit includes configurations where the QP fell back (iteration/time limit) in '
                        + ', '.join(bad) + ' of the steps: their cost is capped by the limits')
        put(tid, v, 1.0, '', None if v is None else v <= 1.0, note)
    graph = res.get('graph', {})
    lock = graph.get('lockstep') or {}
    rt = graph.get('realtime') or {}
    reason = graph.get('reason', 'not run')
    v = lock.get('sim_s_per_wall_s')
    put('lockstep', v, 10.0, 'x', None if v is None else v >= 10.0, '' if v is not None else reason)
    at_sim = rt.get('at_sim') or {}
    v = at_sim.get('missed_periods', rt.get('missed_periods'))
    note = (f"at the simulator (its diagnostics); recorder view: {rt.get('missed_periods')}"
            if 'missed_periods' in at_sim else 'recorder view')
    put('realtime_missed', v, 0, '', None if v is None else v == 0, note if v is not None else reason)
    v = at_sim.get('cmd_latency_p99_ms', (rt.get('latency_ms') or {}).get('p99'))
    note = (f"at the simulator: arrival minus state stamp; recorder view p99 "
            f"{_f((rt.get('latency_ms') or {}).get('p99'))} ms" if 'cmd_latency_p99_ms' in at_sim else 'recorder view')
    put('realtime_latency', v, 3.0, 'ms', None if v is None else v <= 3.0, note if v is not None else reason)
    by_obst = {r['obstacles']: r for r in _main_rows(ctrl) if r['Np'] == 20}
    for tid, n, key, limit in (('step_p99_1', 1, 'p99', 1.0), ('step_p50_5', 5, 'median', 1.0),
                               ('step_p99_5', 5, 'p99', 2.0), ('step_p99_20', 20, 'p99', 5.0)):
        r = by_obst.get(n)
        v = r['step_ms'][key] if r else None
        put(tid, v, limit, 'ms', None if v is None else v <= limit, '' if r else ctrl.get('reason', 'not measured'))
    v = lock.get('sim_s_per_wall_s')
    put('lockstep_4x', v, 4.0, 'x', None if v is None else v >= 4.0, '' if v is not None else reason)
    v = at_sim.get('cmd_latency_max_ms')
    put('realtime_max', v, 10.0, 'ms', None if v is None else v <= 10.0, 'at the simulator' if v is not None else reason)
    v = at_sim.get('zero_torque_timeouts')
    put('realtime_zero_torque', v, 0, '', None if v is None else v == 0, 'at the simulator' if v is not None else reason)
    rrt = graph.get('realtime_rt') or {}
    v = (rrt.get('at_sim') or {}).get('cmd_latency_max_ms') if rrt.get('rt_permitted') else None
    note = ('at the simulator, SCHED_FIFO + one CPU each for the simulator and the controller' if v is not None
            else 'not permitted on this machine: ' + '; '.join(rrt.get('rt_report') or []) if rrt
            else 'not run' if graph.get('available') else reason)
    put('realtime_rt_max', v, 5.0, 'ms', None if v is None else v <= 5.0, note)
    al = graph.get('alignment') or {}
    if 'within_one_period' in al:
        cw = al['cf_windows']
        put('realtime_alignment', al['max_abs_periods'], 1.0, 'periods', al['within_one_period'],
            f"largest abs(realtime - lockstep) over {cw['lockstep']} / {cw['realtime']} CF windows (start, end, "
            f"detection) and {len(al['obstacle_shift_periods'])} obstacle(s), first {al['span_s']:g} s")
    else:
        put('realtime_alignment', None, 1.0, 'periods', None, al.get('reason', reason))
    return out


# --------------------------------------------------------------------------------------------
# driver

def run_benchmarks(opts: BenchOptions, log: Log = print, command: str = '') -> dict[str, Any]:
    """Run every benchmark selected in ``opts`` and return the result dict (see docs/benchmarks.md)."""
    from ffsm_model.model import default_model
    t_start = time.perf_counter()
    model = default_model()
    res: dict[str, Any] = {
        'schema': SCHEMA, 'command': command, 'quick': opts.quick,
        'date': _dt.datetime.now(_dt.timezone.utc).astimezone().isoformat(timespec='seconds'),
        'machine': machine_info(), 'options': _jsonable(dataclasses.asdict(opts)),
        'task': {'reference': 'x = cos t, y = sin t [m]', 'h_s': opts.h, 'tau_max_Nm': 10.0,
                 'initial_theta_rad': initial_theta_on_circle(model).tolist(),
                 'plant': f'ffsm_sim.plant.Plant, full dynamics, RK4 {opts.substeps} substeps per period'},
    }

    section_s: dict[str, float] = {}
    res['section_wall_s'] = section_s

    def guarded(key: str, fn: Callable[[], dict[str, Any]]) -> None:
        log(f'[{key}]')
        t_sec = time.perf_counter()
        try:
            res[key] = fn()
        except ImportError as exc:
            res[key] = {'available': False, 'reason': f'not available yet: {exc}'}
            log(f'  {key}: not available ({exc})')
        except Exception as exc:  # a benchmark failing must not hide the others; the error is recorded
            res[key] = {'available': False, 'reason': f'error: {type(exc).__name__}: {exc}',
                        'traceback': traceback.format_exc(limit=6)}
            log(f'  {key}: FAILED {type(exc).__name__}: {exc}')
        section_s[key] = time.perf_counter() - t_sec

    guarded('plant', lambda: bench_plant(model, opts, log))
    guarded('controller', lambda: bench_controller_grid(model, opts, log))
    guarded('closed_loop', lambda: bench_tracking(model, opts, log))
    if opts.peer:
        guarded('peer', lambda: bench_peer(model, opts, log))
    else:
        res['peer'] = {'available': False, 'reason': 'skipped (--no-peer)'}
    if opts.graph:
        guarded('graph', lambda: bench_graph(opts, log))
    else:
        res['graph'] = {'available': False, 'reason': 'skipped (--no-graph)'}
    ours, peer = res.get('closed_loop', {}), res.get('peer', {})
    if 'rms_mm' in ours and peer.get('available'):
        res['comparison'] = {
            'ours_step_ms_median': ours['step_ms']['median'], 'peer_step_ms_median': peer['step_ms']['median'],
            'ours_step_ms_p99': ours['step_ms']['p99'], 'peer_step_ms_p99': peer['step_ms']['p99'],
            'step_ratio_median': peer['step_ms']['median'] / ours['step_ms']['median'],
            'step_ratio_p99': peer['step_ms']['p99'] / ours['step_ms']['p99'],
            'ours_rms_mm': ours['rms_mm'], 'peer_rms_mm': peer['rms_mm'],
            'rms_ratio': ours['rms_mm'] / peer['rms_mm'] if peer['rms_mm'] > 0 else None,
            'rms_window_s': ours['rms_window_s'],
            'note': 'same task, same plant, same initial state, Np = 20 for both; ours with Nc = 10 (= Np / 2, '
                    f"as in the grid; the peer has all Np inputs free), T = {opts.track_T:g} and OSQP eps "
                    f"{opts.track_eps:g} (bench_tracking) "
                    'and the other defaults; step ratio = '
                    'peer / ours, rms ratio = ours / peer',
        }
    else:
        res['comparison'] = {'reason': 'needs both our closed loop and the peer'}
    if opts.profile and res.get('controller', {}).get('available'):
        log('[profile]')
        t_sec = time.perf_counter()
        try:
            res['profile'] = profile_controller(model, opts, steps=int(opts.profile_steps))
        except Exception as exc:
            res['profile'] = {'available': False, 'reason': f'error: {type(exc).__name__}: {exc}'}
        section_s['profile'] = time.perf_counter() - t_sec
    res['targets'] = evaluate_targets(res)
    res['duration_s'] = time.perf_counter() - t_start
    try:
        import os
        res['machine']['load_average_end'] = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        pass
    return _jsonable(res)


# --------------------------------------------------------------------------------------------
# output

def _f(v: Any, fmt: str = '.3f') -> str:
    if v is None:
        return '-'
    if isinstance(v, (int, float)):
        return format(v, fmt)
    return str(v)


def _table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> list[str]:
    cells = [[str(c) for c in row] for row in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h) for i, h in enumerate(headers)]
    line = '  '.join(h.rjust(w) for h, w in zip(headers, widths))
    out = [line, '  '.join('-' * w for w in widths)]
    out += ['  '.join(c.rjust(w) for c, w in zip(r, widths)) for r in cells]
    return out


def _sections(res: dict[str, Any]) -> list[tuple[str, list[str], list[list[Any]], list[str]]]:
    """(title, headers, rows, notes) of every table; shared by the text and the markdown output."""
    secs = []
    ctrl = res.get('controller', {})
    if ctrl.get('available'):
        rows = []
        for r in ctrl['configs']:
            rows.append([r.get('qp_solver') or '-', r['Np'], r['Nc'],
                         f"{r['obstacles']}" + ('' if r['obstacles_in_qp'] == r['obstacles']
                                                else f" ({r['obstacles_in_qp']} in QP)"),
                         _f(r['step_ms']['median']), _f(r['step_ms']['p99']), _f(r['step_ms']['max']),
                         _f(r['solve_ms'].get('median')), _f(r['build_share'], '.0%'),
                         _f(r['osqp_iterations'].get('median'), '.0f'), _f(r['osqp_iterations'].get('max'), '.0f'),
                         _f(r['active_dampers_mean'], '.1f'), r['fallback_steps']])
        g = ctrl['growth']
        notes = [f"growth exponent of the median step: Np {_f(g['Np_exponent'], '.2f')}, "
                 f"obstacles {_f(g['obstacle_exponent'], '.2f')} ({g['method']})",
                 f"build vs solve: {ctrl['configs'][0]['breakdown_source']}"]
        if g.get('obstacle_cap_in_qp') is not None:
            notes.append(f"the controller keeps at most {g['obstacle_cap_in_qp']:.0f} obstacles in the QP "
                         "(NmpcConfig.max_obstacles range); extra ones are dropped by distance")
        secs.append(('Controller step (single thread, closed loop on the paper circle, obstacles on a 1.3 m ring)',
                     ['solver', 'Np', 'Nc', 'obst', 'p50 ms', 'p99 ms', 'max ms', 'solve p50', 'build', 'iter p50',
                      'iter max', 'dampers', 'fallbacks'], rows, notes))
    else:
        secs.append(('Controller step', [], [], [ctrl.get('reason', 'not run')]))
    pl = res.get('plant', {})
    cl = res.get('closed_loop', {})
    rows = []
    if 'step_ms' in pl:
        rows.append([f"plant step (one 10 ms period), kernel {pl.get('kernel', 'numpy')}", _f(pl['step_ms']['median']),
                     _f(pl['step_ms']['p99']), f"{pl['substeps']} RK4 substeps (ffsm_sim.plant_kernel when numba)"])
        if 'numpy_step_ms' in pl:
            rows.append(['plant step, numpy reference', _f(pl['numpy_step_ms']['median']), _f(pl['numpy_step_ms']['p99']),
                         f"forward_dynamics p50 {_f(pl['forward_dynamics_ms']['median'])} ms"])
        rows.append(['plant alone, sim s / wall s', _f(pl['plant_only_sim_s_per_wall_s'], '.2f'), '', ''])
    if 'sim_s_per_wall_s' in cl:
        rows.append(['closed loop (ours + plant), sim s / wall s', _f(cl['sim_s_per_wall_s'], '.2f'), '',
                     f"{cl['steps']} steps, controller p50 {_f(cl['step_ms']['median'])} ms, "
                     f"plant p50 {_f(cl['plant_step_ms']['median'])} ms"])
    notes = [v.get('reason', '') for v in (pl, cl) if not ('step_ms' in v)]
    secs.append(('Plant and pure-Python closed loop', ['quantity', 'value / p50 ms', 'p99 ms', 'detail'], rows,
                 [n for n in notes if n]))
    peer = res.get('peer', {})
    cmp_ = res.get('comparison', {})
    if peer.get('available') and 'rms_mm' in cl:
        rows = [['ours (QP NMPC)', _f(cl['step_ms']['median']), _f(cl['step_ms']['p99']),
                 _f(cl['rms_mm'], '.5f'), _f(cl['max_err_mm'], '.5f'), '-'],
                ['peer (CasADi + IPOPT)', _f(peer['step_ms']['median'], '.2f'), _f(peer['step_ms']['p99'], '.2f'),
                 _f(peer['rms_mm'], '.5f'), _f(peer['max_err_mm'], '.5f'),
                 f"{_f(peer['ipopt_iterations']['median'], '.0f')} / {_f(peer['ipopt_iterations']['max'], '.0f')}"],
                ['ratio', f"peer/ours {_f(cmp_.get('step_ratio_median'), '.0f')}x",
                 f"{_f(cmp_.get('step_ratio_p99'), '.0f')}x", f"ours/peer {_f(cmp_.get('rms_ratio'), '.2f')}x",
                 '', '']]
        o = peer.get('one_obstacle', {})
        notes = [f"RMS window t in [{cl['rms_window_s'][0]:.3f}, {cl['rms_window_s'][1]:.3f}) s; "
                 f"peer plant: {peer['plant']}; peer NLP build {peer['build_s']:.2f} s; success "
                 f"{peer['success_rate']:.1%}",
                 f"peer options: {peer['options']}"]
        if o:
            notes.append(f"peer with one obstacle near the arm ({o['steps']} steps): p50 "
                         f"{_f(o['step_ms']['median'], '.2f')} ms, p99 {_f(o['step_ms']['p99'], '.2f')} ms, "
                         f"min clearance {_f(o['min_clearance_m'], '.3f')} m")
        ob = peer.get('ours_one_obstacle', {})
        if o and ob and 'rms_mm' in o:
            rows += [['ours, one obstacle near the arm', _f(ob['step_ms']['median']), _f(ob['step_ms']['p99']),
                      _f(ob['rms_mm'], '.5f'), _f(ob['max_err_mm'], '.5f'), '-'],
                     ['peer, one obstacle near the arm', _f(o['step_ms']['median'], '.2f'),
                      _f(o['step_ms']['p99'], '.2f'), _f(o['rms_mm'], '.5f'), _f(o['max_err_mm'], '.5f'),
                      f"{_f(o['ipopt_iterations']['median'], '.0f')} / {_f(o['ipopt_iterations']['max'], '.0f')}"],
                     ['ratio, one obstacle',
                      f"peer/ours {_f(o['step_ms']['median'] / ob['step_ms']['median'], '.0f')}x",
                      f"{_f(o['step_ms']['p99'] / ob['step_ms']['p99'], '.0f')}x",
                      f"ours/peer {_f(ob['rms_mm'] / o['rms_mm'] if o['rms_mm'] > 0 else None, '.2f')}x", '', '']]
            notes.append(f"one obstacle: {o['steps']} steps from the start at rest (the error over the whole run, "
                         f"start transient included); min clearance ours {_f(ob['min_clearance_m'], '.3f')} m, "
                         f"peer {_f(o['min_clearance_m'], '.3f')} m; our fallbacks {ob['fallback_steps']}")
        secs.append(('Side by side with the IPOPT peer (Np = 20, same task, plant, initial state)',
                     ['controller', 'step p50 ms', 'step p99 ms', 'RMS mm', 'max mm', 'IPOPT iter p50/max'],
                     rows, notes))
    else:
        secs.append(('Side by side with the IPOPT peer', [], [],
                     [peer.get('reason', '') or cmp_.get('reason', 'not run')]))
    graph = res.get('graph', {})
    if graph.get('available'):
        lock, rt = graph.get('lockstep', {}), graph.get('realtime', {})
        lat = rt.get('latency_ms', {})
        at = rt.get('at_sim') or {}
        rows = [['lockstep, sim s / wall s', _f(lock.get('sim_s_per_wall_s'), '.2f')],
                ['realtime at the simulator: missed periods / commands later than a period',
                 f"{_f(at.get('missed_periods'), '.0f')} / {_f(at.get('commands_late'), '.0f')}"],
                ['realtime at the simulator: latency state stamp -> command arrival p50 / p99 / max ms',
                 f"{_f(at.get('cmd_latency_p50_ms'))} / {_f(at.get('cmd_latency_p99_ms'))} / "
                 f"{_f(at.get('cmd_latency_max_ms'))}"],
                ['realtime at the simulator: timer ticks late (> 1.5 periods), tick interval p99 ms',
                 f"{_f(at.get('late_ticks'), '.0f')}, {_f(at.get('tick_p99_ms'))}"],
                ['realtime, recorder view: missed periods', _f(rt.get('missed_periods'), 'd')],
                ['realtime, recorder view: latency p50 / p99 / max ms',
                 f"{_f(lat.get('p50'))} / {_f(lat.get('p99'))} / {_f(lat.get('max'))}"]]
        al = graph.get('alignment') or {}
        if 'cf' in al:
            rows.append(['realtime vs lockstep (time from the common start): CF windows start / end / detection, '
                         'periods', '; '.join(f"{c['start_periods']:+.2f} / {c['end_periods']:+.2f} / "
                                              f"{c['detected_periods']:+.2f}" for c in al['cf']) or 'none'])
            rows.append(['realtime vs lockstep: obstacle time shift, periods',
                         ', '.join(f"{k}: {_f(v, '+.3f')}" for k, v in al['obstacle_shift_periods'].items()) or 'none'])
            rows.append(['realtime vs lockstep: avoidance starts (closed loop, not judged), periods',
                         ', '.join(f'{v:+.1f}' for v in al['avoidance_start_periods']) or 'none'])
        rrt = graph.get('realtime_rt')
        if rrt:
            a = rrt.get('at_sim') or {}
            rows.append(['realtime with --rt scheduling, at the simulator: missed periods, latency p50 / p99 / max ms',
                         (f"{_f(a.get('missed_periods'), '.0f')}, {_f(a.get('cmd_latency_p50_ms'))} / "
                          f"{_f(a.get('cmd_latency_p99_ms'))} / {_f(a.get('cmd_latency_max_ms'))}")
                         if rrt.get('rt_permitted') else 'not permitted: ' + '; '.join(rrt.get('rt_report') or [])])
        lc, rc = lock.get('cpu_ms_per_tick') or {}, rt.get('cpu_ms_per_tick') or {}
        for name in sorted(set(lc) | set(rc), key=lambda n: (n == 'total', n)):
            rows.append([f'CPU budget per tick, {name}: lockstep / realtime ms',
                         f"{_f(lc.get(name))} / {_f(rc.get(name))}"])
        secs.append(('Node graph', ['quantity', 'value'], rows, graph.get('notes', [])))
    else:
        secs.append(('Node graph', [], [], [graph.get('reason', 'not run')]))
    rows = [[t['target'], _f(t['value'], '.3g') + (f" {t['unit']}" if t['value'] is not None and t['unit'] else ''),
             t['status'].upper() if t['status'] != 'n/a' else 'n/a', t['note']] for t in res.get('targets', [])]
    secs.append(('Targets (issues 7, 13, 16)', ['target', 'measured', 'status', 'note'], rows, []))
    prof = res.get('profile', {})
    if prof.get('top_self'):
        tot = sum(r['self_ms_per_step'] for r in prof['top_self']) or 1.0
        rows = [[r['function'], _f(r['self_ms_per_step'], '.4f'), _f(r['cum_ms_per_step'], '.4f'),
                 _f(r.get('self_share', r['self_ms_per_step'] / prof['profiled_ms_per_step']), '.0%')]
                for r in prof['top_self'][:12]]
        del tot
        secs.append((f"Profile of the controller step ({prof['tool']}, Np = {prof['Np']}, {prof['obstacles']} obstacle, "
                     f"{prof['profiled_ms_per_step']:.3f} ms/step under the profiler)",
                     ['function (top by self time)', 'self ms/step', 'cum ms/step', 'self share'], rows,
                     [f"unprofiled {prof['unprofiled_ms_per_step']:.3f} ms/step on the same replayed states"
                      if prof.get('unprofiled_ms_per_step') else '']))
    return secs


def format_report(res: dict[str, Any]) -> str:
    """The human-readable tables."""
    lines = [f"ffsm bench ({'quick' if res.get('quick') else 'full'}) {res.get('date', '')}",
             format_machine(res['machine']), '']
    for title, headers, rows, notes in _sections(res):
        lines.append(f'== {title}')
        if headers:
            lines += _table(headers, rows)
        lines += [f'  {n}' for n in notes if n]
        lines.append('')
    lines.append(f"total {res.get('duration_s', 0.0):.1f} s")
    return '\n'.join(lines)


def render_markdown(res: dict[str, Any], json_path: str = '') -> str:
    """BENCHMARKS.md from a result dict (generated; never edit by hand)."""
    m = res['machine']
    lines = ['# Benchmarks', '',
             '<!-- generated by `./ffsm bench` from its JSON (ffsm_bench/ffsm_bench/bench.py); do not edit -->', '',
             f"- command: `{res.get('command') or './ffsm bench'}`" + (' (quick variant)' if res.get('quick') else ''),
             f"- date: {res.get('date')}, total {res.get('duration_s', 0):.0f} s",
             f"- machine: {m['cpu_model']}, {m['cpus_usable']} usable cores of {m['cpu_count']}, load average "
             f"at start {m.get('load_average_1_5_15')}, {m['platform']}",
             f"- software: Python {m['python']}, numpy {m['numpy']} ({m['numpy_blas']}), scipy {m['scipy']}, "
             f"osqp {m['osqp']}, casadi {m['casadi'] or 'not installed'}; BLAS threads pinned to 1: "
             f"{m.get('blas_thread_env') or 'no'}",
             f"- task: {res['task']['reference']}, h = {res['task']['h_s']} s, |tau| <= {res['task']['tau_max_Nm']} N m, "
             f"start at rest with the EE on r(0), plant: {res['task']['plant']}"]
    if json_path:
        lines.append(f'- raw figures: `{json_path}`')
    lines.append('')
    for title, headers, rows, notes in _sections(res):
        lines += [f'## {title}', '']
        if headers:
            lines.append('| ' + ' | '.join(headers) + ' |')
            lines.append('|' + '|'.join('---' for _ in headers) + '|')
            for r in rows:
                lines.append('| ' + ' | '.join(str(c).replace('|', '/') for c in r) + ' |')
            lines.append('')
        for n in notes:
            if n:
                lines.append(f'- {n}')
        if notes:
            lines.append('')
    return '\n'.join(lines) + '\n'
