"""Golden runs: a committed bag of the paper scenario, its metrics and trajectory, and the comparison
that the regression tests apply to a fresh run (pure; no rclpy).

    ./ffsm golden update [--scenario paper]    # re-record bags/golden/<scenario>/ on purpose
    ./ffsm golden check  [--scenario paper]    # re-run the scenario in lockstep and compare

``bags/golden/<name>/`` holds ``bag/`` (rosbag2, MCAP), ``scenario.yaml`` (what ran),
``metrics.json`` (``./ffsm eval`` output) and ``trajectory.npz`` (per control tick: ``t`` [s],
``q`` (K, 3+n) [m, m, rad, rad...], ``ee`` (K, 2) [m], from the simulator's topics).

Tolerances (``TOLERANCES``, ``TRAJECTORY_*``), derived from the measured sensitivity of the loop
(pure loop of the paper scenario, ``pure_loop_trajectory``; DAQP solves every QP exactly, so the loop
is no longer chaotic): moving every initial joint angle by 1e-12 rad moves the end-effector path by at
most 4.8e-12 m in free tracking and 2.5e-11 m during avoidance (a gain of about 25); by 1e-9 rad, at
most 1.3e-9 m (linear). The largest discontinuity an exact active-set solve adds is its primal
tolerance (1e-9): with that gain, 2.5e-8 m. A different CPU / BLAS changes the last bits
(1e-16 relative), far below that. The trajectory tolerances are 1e-6 m in free tracking (40x the
solver-tolerance response) and 1e-5 m inside the avoidance intervals (the golden run's
``avoidance_events``, padded by 0.5 s: near-degenerate active sets); ``tests/test_golden_regression.py``
checks that a 1e-12 perturbation stays within them and that a degraded controller does not. Before
(OSQP at its iteration cap in the avoidance) a last-bit difference grew to 2 mm in free tracking
and 18 mm during avoidance on another CPU.
"""
from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ['GOLDEN_DIR', 'TOLERANCES', 'trajectory_from_bag', 'save_trajectory', 'load_trajectory',
           'compare_metrics', 'compare_trajectories', 'avoidance_intervals', 'pure_loop_trajectory', 'Mismatch',
           'add_arguments', 'main']

ROOT = Path(__file__).resolve().parents[2]
GOLDEN_DIR = ROOT / 'bags' / 'golden'

#: metric key -> (absolute tolerance, relative tolerance); compared when both runs have a value
TOLERANCES: dict[str, tuple[float, float]] = {
    'rms_error_m': (2e-4, 0.02),
    'max_error_m': (5e-4, 0.02),
    'settled_rms_error_m': (2e-4, 0.02),
    'second_lap_rms_error_m': (2e-4, 0.02),
    'min_clearance_m': (5e-4, 0.0),
    'collisions': (0.0, 0.0),
    'torque_saturation_fraction': (0.01, 0.0),
}
#: per-tick end-effector deviation allowed [m]: free tracking / inside an avoidance interval
TRAJECTORY_EE_TOL_M = 1e-6
TRAJECTORY_EE_AVOID_TOL_M = 1e-5
#: avoidance intervals of the golden run are padded by this much on both sides [s]
AVOIDANCE_PAD_S = 0.5
CF_MAX_ERROR_TOL = (5e-4, 0.02)


@dataclass(frozen=True)
class Mismatch:
    what: str
    golden: Any
    actual: Any
    tolerance: str

    def __str__(self) -> str:
        return f'{self.what}: golden {self.golden!r}, now {self.actual!r} (tolerance {self.tolerance})'


def trajectory_from_bag(bag_dir: Path | str, model: Any = None) -> dict[str, np.ndarray]:
    """``{'t', 'q', 'ee'}`` per simulator tick, from the bag's joint states + base odometry."""
    from ffsm_eval.evaluation import load_run
    from ffsm_model import model as fm
    run = load_run(bag_dir, model=model)
    m = run.model if run.model is not None else fm.default_model()
    q = np.asarray(run.q, float)
    ee = fm.end_effector_position(m, q) if q.size else np.zeros((0, 2))
    return {'t': np.asarray(run.state_t, float), 'q': q, 'ee': np.asarray(ee, float)}


def save_trajectory(path: Path | str, traj: dict[str, np.ndarray]) -> None:
    np.savez_compressed(path, **traj)


def load_trajectory(path: Path | str) -> dict[str, np.ndarray]:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def _close(a: float, b: float, atol: float, rtol: float) -> bool:
    return abs(a - b) <= atol + rtol * abs(b)


def compare_metrics(golden: dict[str, Any], actual: dict[str, Any]) -> list[Mismatch]:
    """Every metric of ``TOLERANCES`` and every CF event's max error, within tolerance."""
    out = []
    for key, (atol, rtol) in TOLERANCES.items():
        g, a = golden.get(key), actual.get(key)
        if g is None and a is None:
            continue
        if g is None or a is None or not _close(float(a), float(g), atol, rtol):
            out.append(Mismatch(key, g, a, f'{atol:g} + {rtol:g} x golden'))
    gcf, acf = golden.get('cf_events') or [], actual.get('cf_events') or []
    if len(gcf) != len(acf):
        out.append(Mismatch('cf_events (count)', len(gcf), len(acf), 'equal'))
    else:
        atol, rtol = CF_MAX_ERROR_TOL
        for i, (g, a) in enumerate(zip(gcf, acf)):
            for k in ('start_s', 'end_s'):
                if abs(g[k] - a[k]) > 1e-6:
                    out.append(Mismatch(f'cf_events[{i}].{k}', g[k], a[k], '1e-6 s'))
            if not _close(a['max_error_m'], g['max_error_m'], atol, rtol):
                out.append(Mismatch(f'cf_events[{i}].max_error_m', g['max_error_m'], a['max_error_m'],
                                    f'{atol:g} + {rtol:g} x golden'))
    return out


def compare_trajectories(golden: dict[str, np.ndarray], actual: dict[str, np.ndarray],
                         avoidance: list[tuple[float, float]] = ()) -> list[Mismatch]:
    """Tick by tick: the same ticks; the EE within ``TRAJECTORY_EE_TOL_M`` outside the ``avoidance``
    intervals [s] (padded by ``AVOIDANCE_PAD_S``) and within ``TRAJECTORY_EE_AVOID_TOL_M`` inside."""
    gt, at = np.round(golden['t'] * 1e9).astype(np.int64), np.round(actual['t'] * 1e9).astype(np.int64)
    common, gi, ai = np.intersect1d(gt, at, return_indices=True)
    out = []
    if len(common) < 0.99 * len(gt):
        out.append(Mismatch('ticks in common', len(gt), len(common), '>= 99 % of the golden ticks'))
    if not len(common):
        return out
    t = common * 1e-9
    d = np.linalg.norm(golden['ee'][gi] - actual['ee'][ai], axis=1)
    inside = np.zeros(len(t), bool)
    for lo, hi in avoidance:
        inside |= (t >= lo - AVOIDANCE_PAD_S) & (t <= hi + AVOIDANCE_PAD_S)
    for mask, tol, what in ((~inside, TRAJECTORY_EE_TOL_M, 'free tracking'),
                            (inside, TRAJECTORY_EE_AVOID_TOL_M, 'obstacle avoidance')):
        if mask.any() and not d[mask].max() <= tol:
            k = int(np.flatnonzero(mask)[np.argmax(d[mask])])
            out.append(Mismatch(f'end-effector path, {what} (worst at t = {t[k]:.2f} s)', 0.0, float(d[k]),
                                f'{tol:g} m'))
    return out


def pure_loop_trajectory(scenario: str = 'paper', perturb: float = 0.0,
                         controller: dict[str, Any] | None = None) -> dict[str, np.ndarray]:
    """``{'t', 'ee'}`` of the scenario in the pure closed loop (controller core + RK4 plant, no ROS;
    ``tools/nmpc_scenarios.py`` runs the same loop), with every joint angle of the initial state moved
    by ``perturb`` [rad] and the ``controller`` parameters overridden (sensitivity and degraded-run
    checks of the golden tolerances)."""
    from ffsm_graph.scenario import load_scenario, resolve_scenario
    from ffsm_graph.scenario_params import initial_theta, initial_theta_dot
    from ffsm_model import model as fm
    from ffsm_eval.closed_loop import run_closed_loop
    from ffsm_nmpc_node.config import config_from_dict
    from obstacle_node.motions import obstacle_states, obstacles_from_list
    from virtual_leader.dropouts import dropouts_from_dict, noise_offsets
    from virtual_leader.trajectories import trajectory_from_dict
    sc = load_scenario(resolve_scenario(scenario))
    model = fm.model_from_dict(sc.model)
    cfg = config_from_dict({**sc.controller, **(controller or {})})
    traj = trajectory_from_dict(sc.leader['trajectory'], base_dir=sc.base_dir or None)
    drop = dropouts_from_dict(sc.leader.get('dropouts'))
    std, seed = float(sc.leader.get('noise_std', 0.0)), int(sc.leader.get('noise_seed', 0))
    obs = obstacles_from_list(sc.obstacles)
    h = cfg.h
    theta0 = np.asarray(initial_theta(sc), float) + perturb
    thd0 = initial_theta_dot(sc, theta0)
    q0 = fm.configuration_at_rest(model, theta0, float(sc.initial_state['psi0']))
    qd0 = np.concatenate([fm.base_velocity(model, q0, np.asarray(thd0)), thd0])
    log = run_closed_loop(model, cfg, float(sc.run['duration_s']),
                          reference=lambda t: np.asarray(traj.position(t), float),
                          obstacles=(lambda t: obstacle_states(obs, t)[0]) if obs else None,
                          link_up=lambda t: bool(drop.link_up(int(round(t / h)), t)), q0=q0, qd0=qd0,
                          noise=(lambda k: noise_offsets(seed, k, std, (cfg.Np + 1, 2))) if std > 0 else None)
    return {'t': np.asarray(log.t, float), 'ee': np.asarray(log.ee, float)}


def avoidance_intervals(metrics: dict[str, Any]) -> list[tuple[float, float]]:
    return [(float(e['start_s']), float(e['end_s'])) for e in metrics.get('avoidance_events') or []]


# ----------------------------------------------------------------------------------------- CLI

def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('action', choices=('update', 'check'), help='update: re-record the golden run on purpose; '
                   'check: re-run the scenario and compare with the golden run')
    p.add_argument('--scenario', default='paper', help='shipped scenario name or YAML path (default: paper)')
    p.add_argument('--out', help='check: where to write the fresh run (default: a temporary directory)')


def record(scenario: str, out: Path, echo: bool = False) -> dict[str, Any]:
    """Run ``scenario`` in lockstep into ``out`` and add ``trajectory.npz``; returns the metrics."""
    from ffsm_graph.cmd_run import run_scenario
    from ffsm_graph.scenario import load_scenario, resolve_scenario
    from ffsm_model.model import model_from_dict
    scn = load_scenario(resolve_scenario(scenario)).with_overrides(mode='lockstep')
    res = run_scenario(scn, out, echo=echo)
    if res['code'] != 0 or not res.get('metrics'):
        raise RuntimeError(f'the run of {scenario} failed (exit {res["code"]}); see {out}/logs')
    save_trajectory(out / 'trajectory.npz', trajectory_from_bag(out / 'bag', model_from_dict(scn.plant_model)))
    return res['metrics']


def check(golden_dir: Path, run_dir: Path) -> list[Mismatch]:
    """Compare the run in ``run_dir`` with the golden run in ``golden_dir``."""
    golden_m = json.loads((golden_dir / 'metrics.json').read_text())
    actual_m = json.loads((run_dir / 'metrics.json').read_text())
    return (compare_metrics(golden_m, actual_m)
            + compare_trajectories(load_trajectory(golden_dir / 'trajectory.npz'),
                                   load_trajectory(run_dir / 'trajectory.npz'), avoidance_intervals(golden_m)))


def main(args: argparse.Namespace) -> int:
    import tempfile
    from ffsm_graph.scenario import load_scenario, resolve_scenario
    name = load_scenario(resolve_scenario(args.scenario)).name
    golden_dir = GOLDEN_DIR / name
    if args.action == 'update':
        tmp = Path(tempfile.mkdtemp(prefix=f'ffsm-golden-{name}-'))
        print(f'ffsm golden: recording {name} in lockstep into {tmp}', file=sys.stderr)
        record(args.scenario, tmp / 'run')
        if golden_dir.exists():
            shutil.rmtree(golden_dir)
        golden_dir.mkdir(parents=True)
        for item in ('bag', 'scenario.yaml', 'metrics.json', 'trajectory.npz'):
            src = tmp / 'run' / item
            (shutil.copytree if src.is_dir() else shutil.copy2)(src, golden_dir / item)
        shutil.rmtree(tmp)
        size = sum(f.stat().st_size for f in golden_dir.rglob('*') if f.is_file())
        print(f'ffsm golden: wrote {golden_dir} ({size / 1e6:.1f} MB); review and commit it '
              f'(git add {golden_dir.relative_to(ROOT)})')
        return 0
    if not (golden_dir / 'metrics.json').exists():
        print(f'ffsm golden: error: no golden run in {golden_dir} (./ffsm golden update --scenario {name})',
              file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix=f'ffsm-check-{name}-')) / 'run'
    record(args.scenario, out)
    bad = check(golden_dir, out)
    for m in bad:
        print(f'ffsm golden: MISMATCH {m}')
    print(f'ffsm golden: {name}: {"matches" if not bad else f"{len(bad)} mismatch(es) with"} the golden run '
          f'({out})')
    return 0 if not bad else 1
