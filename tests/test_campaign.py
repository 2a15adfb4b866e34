"""Scenario campaigns (ffsm_graph.campaign*): draws, the independent clearance, the pure and graph
modes, the process pool against Dask, resume."""
from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from ffsm_graph.campaign import evaluate_index, run_campaign
from ffsm_eval.campaign_metrics import Trace, scenario_metrics, screen
from ffsm_model.clearance import body_clearances
from ffsm_graph.campaign_spec import draw_scenario, load_spec, scenario_dict, spec_from_dict
from ffsm_graph.scenario import load_scenario, scenario_from_dict
from ffsm_model import model as fm

ROOT = Path(__file__).resolve().parents[1]
QUICK = ROOT / 'campaigns' / 'quick.yaml'
STANDARD = ROOT / 'campaigns' / 'standard.yaml'
TIMING = {'step_ms_p50', 'step_ms_p99', 'step_ms_max', 'wall_s'}


def tiny_spec(count: int = 3, duration: float = 2.0) -> dict:
    d = yaml.safe_load(QUICK.read_text())
    d.update(name='tiny', count=count, duration_s=duration)
    d['obstacles']['encounter_s'] = [1.0, 1.8]
    d['cf']['start_after_s'] = 0.5
    d['cf']['length_s'] = [0.3, 0.8]
    return d


def straight_arm(x0: float = 0.0, y0: float = 0.0) -> np.ndarray:
    return np.array([x0, y0, 0.0, 0.0, 0.0])


# ------------------------------------------------------------------------------ independent geometry
def test_body_clearance_against_a_hand_made_case():
    """Arm straight along +x from a base at the origin (psi 0): base [-0.5, 0.5]^2, shoulder (0.5, 0),
    elbow (1.5, 0), EE (2.5, 0). A disc of radius 0.1 at (1.0, 0.3): link 1 at 0.3 - 0.1, the
    base's right edge at 0.5 - 0.1, the elbow at sqrt(0.5^2 + 0.3^2) - 0.1 for link 2."""
    model = fm.default_model()
    q = straight_arm()
    pts = fm.joint_positions(model, q)
    assert np.allclose(pts, [[0.5, 0.0], [1.5, 0.0], [2.5, 0.0]])
    obs = np.array([[[1.0, 0.3, 0.0, 0.0, 0.1]]])
    d = body_clearances(model, q[None, :], obs)[0, 0]
    assert d == pytest.approx([0.4, 0.2, math.hypot(0.5, 0.3) - 0.1], abs=1e-12)
    # inside the base: negative (penetration), the depth to the nearest edge plus the radius
    d_in = body_clearances(model, q[None, :], np.array([[[0.3, 0.0, 0.0, 0.0, 0.1]]]))[0, 0, 0]
    assert d_in < 0


def _synthetic_trace(model, obstacle_x: np.ndarray, radius: float = 0.1) -> Trace:
    K = obstacle_x.size
    q = np.tile(straight_arm(), (K, 1))
    t = 0.01 * np.arange(K)
    ee = fm.end_effector_position(model, q)
    obs = np.zeros((K, 1, 5))
    obs[:, 0, 0] = obstacle_x
    obs[:, 0, 1] = 0.25          # 0.25 above the arm's axis: contact when radius > 0.25 ... never
    obs[:, 0, 4] = radius
    return Trace(t=t, q=q, ref=ee, tau=np.zeros((K, 2)), obstacles=obs, link_up=np.ones(K, bool),
                 cf=np.zeros(K, bool), status=np.zeros(K), fallback=np.zeros(K), step_ms=np.full(K, 1.0),
                 status_names={0: 'solved'}, fallback_names={0: 'none'})


def test_metrics_count_contacts_and_time_below_d_uf():
    """A disc passing 0.25 m above the straight arm: with radius 0.1 the clearance is 0.15 (safe);
    with radius 0.3 it touches link 1 and link 2 along one pass: one contact interval; the time
    below d_uf is the number of ticks with clearance < d_uf times the period."""
    model = fm.default_model()
    x = np.linspace(3.5, 0.8, 271)
    safe = scenario_metrics(model, _synthetic_trace(model, x, 0.1), d_uf=0.05, d_if=0.3,
                            tau_max=np.array([10.0, 10.0]), settle_s=0.0, cf_timeout_s=0.05)
    assert safe['min_clearance_m'] == pytest.approx(0.15, abs=1e-12)
    assert safe['collisions'] == 0 and safe['time_below_d_uf_s'] == 0.0
    assert safe['min_clearance_body'] in ('link1', 'link2')
    hit = scenario_metrics(model, _synthetic_trace(model, x, 0.3), d_uf=0.05, d_if=0.3,
                           tau_max=np.array([10.0, 10.0]), settle_s=0.0, cf_timeout_s=0.05)
    assert hit['min_clearance_m'] == pytest.approx(-0.05, abs=1e-12)
    assert hit['collisions'] == 1
    # below d_uf wherever the disc is over the arm (x in [0.5, 2.5] plus the rounded ends)
    over = np.sum((x >= 0.5) & (x <= 2.5 + math.sqrt(0.35 ** 2 - 0.25 ** 2)))
    assert hit['time_below_d_uf_s'] == pytest.approx(0.01 * over, abs=0.011)


def test_outage_figures_with_the_dropout_free_twin():
    """One outage: link down over ticks [80, 125), the controller in CF over [85, 130); the run's
    reference is 50 mm off the arm over [100, 150). With a twin that shows the same error the
    reference is not trackable (the outage is not the predictor's); with an exact twin it is."""
    model = fm.default_model()
    K = 400
    tr = _synthetic_trace(model, np.full(K, 9.0))
    tr.obstacles = np.zeros((K, 0, 5))
    twin = _synthetic_trace(model, np.full(K, 9.0))
    tr.link_up[80:125] = False
    tr.cf[85:130] = True
    tr.ref = tr.ref.copy()
    tr.ref[100:150, 0] += 0.05
    kw = dict(d_uf=0.05, d_if=0.3, tau_max=np.array([10.0, 10.0]), settle_s=0.0, cf_timeout_s=0.05)
    m = scenario_metrics(model, tr, nocf=twin, **kw)
    (o,) = m['outages']
    assert o['start_s'] == pytest.approx(0.80) and o['length_s'] == pytest.approx(0.50)
    assert o['max_error_m'] == pytest.approx(0.05, abs=1e-12)
    assert o['recovery_s'] == pytest.approx(0.20)            # under 10 mm from tick 150, 130 + 20
    assert o['window_s'] == pytest.approx(2.70)              # to the end of the run
    assert o['twin_max_error_m'] == 0.0 and o['reference_trackable']
    twin.ref = tr.ref
    (o,) = scenario_metrics(model, tr, nocf=twin, **kw)['outages']
    assert o['twin_max_error_m'] == pytest.approx(0.05, abs=1e-12) and not o['reference_trackable']
    (o,) = scenario_metrics(model, tr, **kw)['outages']
    assert 'reference_trackable' not in o


def test_outage_recovery_is_judged_against_the_twin_and_censored_at_the_end():
    """Recovery is "back within 10 mm of the dropout-free twin, for good up to the next outage": an
    error that the twin has too, long after the outage (the reference leaves what the arm can follow),
    is not the outage's (recovery_s 0.0, while the absolute figure recovery_abs_s stays 'never'); the
    same late error without it in the twin is (recovery 'never'); an outage still on at the end of the
    run has no recovery to measure and is flagged, not counted as unrecovered."""
    model = fm.default_model()
    K = 400
    kw = dict(d_uf=0.05, d_if=0.3, tau_max=np.array([10.0, 10.0]), settle_s=0.0, cf_timeout_s=0.05)

    def run(twin_has_it: bool, cf_to_end: bool = False):
        tr = _synthetic_trace(model, np.full(K, 9.0))
        tr.obstacles = np.zeros((K, 0, 5))
        twin = _synthetic_trace(model, np.full(K, 9.0))
        tr.link_up[80:125] = False
        tr.cf[85:130] = True
        if cf_to_end:
            tr.link_up[80:] = False
            tr.cf[85:] = True
        tr.ref = tr.ref.copy()
        tr.ref[350:, 1] += 0.03                                  # 30 mm off late in the run
        if twin_has_it:
            twin.ref = tr.ref
        (o,) = scenario_metrics(model, tr, nocf=twin, **kw)['outages']
        return o

    o = run(twin_has_it=True)
    assert o['recovery_s'] == 0.0 and o['recovered'] and math.isinf(o['recovery_abs_s'])
    o = run(twin_has_it=False)
    assert math.isinf(o['recovery_s']) and not o['recovered']
    o = run(twin_has_it=True, cf_to_end=True)
    assert o['ongoing_at_end'] and math.isinf(o['recovery_s'])


def test_an_avoidance_that_the_linked_twin_makes_too_is_not_the_outages():
    """The dropout-free twin keeps the obstacles: an excursion 40 mm off the reference right after
    the link returns that the twin makes as well (an avoidance the link would not have spared) does
    not delay the outage's recovery, while its absolute recovery waits for it; the outage's own
    error is what the run adds to the twin's during the outage (20 mm here, where the twin is 5 mm off)."""
    model = fm.default_model()
    K = 400
    kw = dict(d_uf=0.05, d_if=0.3, tau_max=np.array([10.0, 10.0]), settle_s=0.0, cf_timeout_s=0.05)
    tr = _synthetic_trace(model, np.full(K, 9.0))
    tr.obstacles = np.zeros((K, 0, 5))
    twin = _synthetic_trace(model, np.full(K, 9.0))
    tr.link_up[80:125] = False
    tr.cf[85:130] = True
    tr.ref, twin.ref = tr.ref.copy(), twin.ref.copy()
    tr.ref[100:110, 0] += 0.025                 # the run 25 mm off during the outage ...
    twin.ref[100:110, 0] += 0.005               # ... where the twin is 5 mm off
    for r in (tr.ref, twin.ref):
        r[140:200, 1] += 0.04                   # both 40 mm off after it, for 0.6 s
    (o,) = scenario_metrics(model, tr, nocf=twin, **kw)['outages']
    assert o['excess_max_error_m'] == pytest.approx(0.02, abs=1e-12)
    assert o['recovery_s'] == 0.0
    assert o['recovery_abs_s'] == pytest.approx(0.70)       # under 10 mm from tick 200 (130 + 70)
    assert not o['reference_trackable']
    twin.ref[140:200, 1] -= 0.04                # the twin without the excursion: it is the outage's
    (o,) = scenario_metrics(model, tr, nocf=twin, **kw)['outages']
    assert o['recovery_s'] == pytest.approx(0.70)


def test_screen_flags_start_in_conflict_and_a_pass_through_the_base():
    model = fm.default_model()
    q0 = straight_arm()
    near = np.array([[[1.0, 0.12, 0.0, 0.0, 0.1]]])         # 0.02 from link 1 at t = 0
    assert screen(model, q0, near, 0.05) == ['start_within_d_uf[0]']
    K = 50
    through = np.zeros((K, 1, 5))
    through[:, 0, 0] = np.linspace(-1.5, -0.4, K)            # enters the base from the left
    through[:, 0, 4] = 0.1
    assert screen(model, q0, through, 0.05, q_free=np.tile(q0, (K, 1))) == ['through_base[0]']
    far = through.copy()
    far[:, 0, 1] = 3.0
    assert screen(model, q0, far, 0.05, q_free=np.tile(q0, (K, 1))) == []


# ------------------------------------------------------------------------------------------- draws
def test_draws_are_reproducible_and_plain_scenarios(tmp_path):
    spec = load_spec(STANDARD)
    assert spec.count >= 200
    a, b = draw_scenario(spec, 17), draw_scenario(spec, 17)
    assert a == b
    assert draw_scenario(spec, 18) != a
    # the written YAML is a plain scenario that loads to the same canonical scenario
    f = tmp_path / 'one.yaml'
    f.write_text(yaml.safe_dump(scenario_dict(a), sort_keys=False))
    assert load_scenario(f).to_dict() == scenario_from_dict(scenario_dict(a)).to_dict()
    fams = {draw_scenario(spec, i)['leader']['trajectory']['type'] for i in range(40)}
    assert {'circle', 'ellipse', 'figure_eight'} <= fams


def test_spec_errors_name_the_key():
    d = yaml.safe_load(QUICK.read_text())
    d['obstacels'] = {}
    with pytest.raises(Exception, match='obstacels'):
        spec_from_dict(d)
    d = yaml.safe_load(QUICK.read_text())
    d['reference']['family'] = {'choice': ['spiral']}
    with pytest.raises(Exception, match='reference.family'):
        spec_from_dict(d)


def test_plant_mismatch_reaches_the_simulator_only():
    d = scenario_dict(draw_scenario(spec_from_dict(tiny_spec()), 0))
    d['sim'] = {'model': {'links': [{}, {'m': 3.45, 'I': 0.2875}]}}
    scn = scenario_from_dict(d)
    assert scn.plant_model['links'][1]['m'] == pytest.approx(3.45)
    assert scn.model['links'][1]['m'] == pytest.approx(3.0)
    from ffsm_graph.scenario_params import node_parameters
    p = node_parameters(scn)
    assert p['ffsm_sim']['link_m'] == [4.0, 3.45]
    assert p['ffsm_nmpc']['link_m'] == [4.0, 3.0]
    d['sim'] = {'model': {'links': [{}, {'m': -1.0}]}}
    with pytest.raises(Exception, match=r'sim\.model\.links\[1\]\.m'):
        scenario_from_dict(d)


def test_the_dropout_free_twin_publishes_every_tick_and_keeps_the_rest():
    d = scenario_dict(draw_scenario(spec_from_dict(tiny_spec(duration=1.2)), 0))
    d['obstacles'] = []
    d['leader']['dropouts'] = {'windows': [[0.5, 0.9]], 'seed': 3}
    scn = scenario_from_dict(d)
    from ffsm_graph.scenario_loop import run_scenario_pure
    run = run_scenario_pure(scn)
    twin = run_scenario_pure(scn, dropouts=False)
    assert not run.link_up[55:85].any() and run.cf[60:85].all()
    assert twin.link_up.all() and not twin.cf.any()
    assert np.array_equal(twin.ref, run.ref) and np.array_equal(twin.q[:50], run.q[:50])


# ---------------------------------------------------------------------------------------- campaigns
def _table(out: Path) -> list[dict]:
    with open(out / 'results.csv') as fh:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(fh)]


def test_quick_campaign_runs_end_to_end_and_resumes(tmp_path):
    spec = load_spec(QUICK)
    out = tmp_path / 'quick'
    s = run_campaign(spec, out, workers=1, say=lambda _: None)
    assert s['scenarios'] == spec.count
    rows = _table(out)
    assert len(rows) == spec.count
    for r in rows:
        assert r['class'] in ('safe', 'below_d_uf', 'collision', 'unavoidable', 'invalid'), r
        scn = load_scenario(out / r['scenario'])
        assert scn.name == r['name']
        if r['class'] == 'collision':
            assert int(r['collisions']) > 0
        if r['class'] == 'safe':
            assert float(r['min_clearance_m']) >= 0.05 and int(r['non_finite']) == 0
    assert (out / 'report.md').read_text().startswith('# Campaign quick')
    for p in ('clearance_hist.png', 'success_by_obstacles.png', 'detour_vs_needed.png', 'cf_error_vs_length.png',
              'step_time.png'):
        assert (out / 'plots' / p).stat().st_size > 1000
    summary = json.loads((out / 'summary.json').read_text())
    assert sum(summary['classes'].values()) == spec.count
    # resume: a lost result is recomputed, the others are kept as they are
    victim = sorted((out / 'results').glob('*.json'))[0]
    kept = sorted((out / 'results').glob('*.json'))[1].read_text()
    victim.unlink()
    run_campaign(spec, out, workers=1, resume=True, say=lambda _: None)
    assert victim.exists()
    assert sorted((out / 'results').glob('*.json'))[1].read_text() == kept
    assert _table(out) == rows
    with pytest.raises(Exception, match='--resume'):
        run_campaign(spec, out, workers=1, say=lambda _: None)


def test_dask_local_cluster_gives_the_table_of_the_process_pool(tmp_path):
    """`./ffsm campaign --workers 2` (process pool) and `--scheduler local --workers 2` (a Dask
    LocalCluster of 2 worker processes): the same table. Run as the CLI, in its own process."""
    spec = tmp_path / 'tiny.yaml'
    spec.write_text(yaml.safe_dump(tiny_spec(count=3)))
    for name, extra in (('pool', []), ('dask', ['--scheduler', 'local'])):
        p = subprocess.run([sys.executable, '-m', 'ffsm_graph.cli', 'campaign', str(spec), '--out',
                            str(tmp_path / name), '--workers', '2', *extra], capture_output=True, text=True,
                           timeout=600)
        assert p.returncode == 0, p.stderr[-3000:]
        assert '[3/3]' in p.stderr and 'ETA' in p.stderr          # progress lines
    assert _table(tmp_path / 'pool') == _table(tmp_path / 'dask')


@pytest.mark.ros
def test_graph_mode_gives_the_figures_of_the_pure_mode(tmp_path, ros_domain):
    """One scenario on the real node graph against the pure loop: the same class and counts, the
    same figures to what the float32 obstacle messages (PointCloud2) and the chaotic QP let through."""
    spec = spec_from_dict(tiny_spec(count=2, duration=2.0))
    idx = next(i for i in range(spec.count)
               if evaluate_index(spec.data, '', i, 'pure', False)['row']['class'] not in ('invalid', 'unavoidable'))
    pure = evaluate_index(spec.data, '', idx, 'pure', False)['row']
    graph = evaluate_index(spec.data, '', idx, 'graph', False, str(tmp_path))['row']
    assert graph['class'] == pure['class']
    for k in ('collisions', 'cf_events', 'dropped_messages', 'obstacles'):
        assert graph[k] == pure[k], k
    for k in ('qp_solved', 'fallbacks'):
        assert abs(graph[k] - pure[k]) <= 3, (k, graph[k], pure[k])
    if pure['obstacles']:
        assert graph['min_clearance_m'] == pytest.approx(pure['min_clearance_m'], abs=2e-3)
    assert graph['rms_error_m'] == pytest.approx(pure['rms_error_m'], rel=0.05, abs=1e-4)


def test_a_killed_campaign_keeps_its_results_leaves_no_worker_and_resumes(tmp_path):
    """SIGTERM to `./ffsm campaign --workers 2` once a scenario has landed: it stops at once (exit
    130), no worker process is left (the suite's leftover check would fail the test), the finished
    results are kept, and --resume runs only the rest to the same table as an uninterrupted run."""
    import signal
    import time
    spec = tmp_path / 'tiny.yaml'
    spec.write_text(yaml.safe_dump(tiny_spec(count=4)))
    out = tmp_path / 'killed'
    cmd = [sys.executable, '-m', 'ffsm_graph.cli', 'campaign', str(spec), '--out', str(out), '--workers', '2']
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while not list((out / 'results').glob('*.json')) and time.monotonic() - t0 < 300 and p.poll() is None:
        time.sleep(0.2)
    assert p.poll() is None, 'the campaign ended before it could be interrupted'
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err[-2000:]
    assert 'continue with --resume' in err
    kept = {f.name: f.read_text() for f in (out / 'results').glob('*.json')}
    assert 1 <= len(kept) < 4
    r = subprocess.run(cmd + ['--resume'], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert f'({len(kept)} done already, {4 - len(kept)} to run)' in r.stderr
    assert all((out / 'results' / name).read_text() == text for name, text in kept.items())
    full = tmp_path / 'full'
    assert subprocess.run(cmd[:-4] + ['--out', str(full), '--workers', '2'], capture_output=True,
                          timeout=600).returncode == 0
    assert _table(out) == _table(full)


def test_detour_yardstick_is_a_verified_motion_that_respects_the_geometry():
    """The detour yardstick (``--detour-yardstick``) on the paper encounter (obstacle at the EE at
    3 s): the optimiser's minimum deviation is finite and at least what the geometry forces -- the EE
    must stay r + d_uf from the disc centre c(t), so at every t of the window the deviation is at
    least r + d_uf - |ref(t) - c(t)| -- and the run's own deviation over the window is reported."""
    from ffsm_graph.campaign import _detour_yardstick
    from ffsm_graph.scenario_loop import run_scenario_pure, scenario_functions
    from ffsm_nmpc_node.config import config_from_dict
    d = load_scenario(ROOT / 'ros2_ws' / 'scenarios' / 'paper_no_cf.yaml').to_dict()
    d['run']['duration_s'] = 4.6
    scn = scenario_from_dict(d)
    cfg = config_from_dict(scn.controller)
    model = fm.model_from_dict(scn.model)
    tr, free = run_scenario_pure(scn, substep_clearance=False), run_scenario_pure(scn, obstacles=False)
    m = scenario_metrics(model, tr, d_uf=float(cfg.d_uf), d_if=float(cfg.d_if), tau_max=np.array([10.0, 10.0]),
                         settle_s=0.5, cf_timeout_s=float(cfg.cf_timeout), free=free)
    enc = [e for e in m['encounters'] if e['needed_m'] > 0]
    assert enc
    _detour_yardstick(scn, tr, free, enc, cfg)
    ref, obst = scenario_functions(scn)
    for e in enc:
        assert math.isfinite(e['yardstick_m']) and e['yardstick_window_s'] > 1.0
        ts = np.arange(e['yardstick_t0_s'], e['yardstick_t0_s'] + e['yardstick_window_s'], 0.01)
        forced = max(float(obst(t)[e['obstacle'], 4]) + float(cfg.d_uf)
                     - float(np.linalg.norm(np.asarray(ref(t))[:2] - obst(t)[e['obstacle'], :2])) for t in ts)
        assert forced > 0.0
        assert e['yardstick_m'] >= forced - 1e-3
        k0 = int(round(e['yardstick_t0_s'] / 0.01))
        err = np.linalg.norm(fm.end_effector_position(model, tr.q) - tr.ref, axis=1)
        assert e['detour_window_m'] == pytest.approx(err[k0:k0 + int(round(e['yardstick_window_s'] / 0.01)) + 1].max())
        assert e['yardstick_ratio'] == pytest.approx(e['detour_window_m'] / e['yardstick_m'])
