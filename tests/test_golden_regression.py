"""Bag-based regression against the committed golden run of the paper scenario (bags/golden/paper).

- the committed bag is a standard rosbag2/MCAP bag: the independent reader (mcap + mcap-ros2-support)
  opens it, decodes every message and finds the counts of metadata.yaml;
- a fresh lockstep run of the same scenario reproduces the golden metrics and the golden
  end-effector / joint trajectory within ffsm_graph.golden's stated tolerances;
- the comparison itself rejects a degraded run (known answers on perturbed copies);
- the tolerances are wide enough for any CPU / BLAS (a 1e-12 rad perturbation of the initial state,
  pure loop, stays 100x inside them) and narrow enough for a degraded controller (pure loop).

Update the golden run on purpose with ``./ffsm golden update`` (README, "Regression").
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from ffsm_graph import golden

GOLDEN = golden.GOLDEN_DIR / 'paper'
needs_golden = pytest.mark.skipif(not (GOLDEN / 'metrics.json').exists(),
                                  reason='no golden run committed (./ffsm golden update)')


@needs_golden
def test_golden_bag_opens_with_the_independent_mcap_reader():
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    meta = yaml.safe_load((GOLDEN / 'bag' / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    # (a topic recorded without messages, e.g. realtime's /ffsm/start_at in a lockstep run, has no
    # message for the reader to count)
    expected = {t['topic_metadata']['name']: t['message_count'] for t in meta['topics_with_message_count']
                if t['message_count'] > 0}
    assert meta['storage_identifier'] == 'mcap'
    counts: dict[str, int] = {}
    names = set()
    for f in sorted((GOLDEN / 'bag').glob('*.mcap')):
        with open(f, 'rb') as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for schema, channel, message, decoded in reader.iter_decoded_messages():
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                assert schema.encoding == 'ros2msg'
                if channel.topic == '/ffsm/joint_states':
                    names.add(tuple(decoded.name))
    assert counts == expected
    assert names == {('joint1', 'joint2')}
    for topic in ('/ffsm/joint_states', '/ffsm/torque_cmd', '/leader/ground_truth', '/obstacles/states',
                  '/nmpc/step_info'):
        assert counts.get(topic, 0) > 1000, topic


@needs_golden
def test_golden_metrics_have_the_documented_keys():
    m = json.loads((GOLDEN / 'metrics.json').read_text())
    for key in ('rms_error_m', 'max_error_m', 'settled_rms_error_m', 'second_lap_rms_error_m', 'cf_events',
                'min_clearance_m', 'collisions', 'torque_saturation_fraction', 'solve_ms', 'missed_periods',
                'fallbacks'):
        assert key in m, key
    assert len(m['cf_events']) == 2 and m['collisions'] == 0


def _golden_copy():
    return (json.loads((GOLDEN / 'metrics.json').read_text()),
            golden.load_trajectory(GOLDEN / 'trajectory.npz'))


@needs_golden
def test_comparison_accepts_the_golden_run_and_rejects_degraded_copies():
    m, traj = _golden_copy()
    assert golden.compare_metrics(m, m) == [] and golden.compare_trajectories(traj, traj) == []
    worse = dict(m, settled_rms_error_m=m['settled_rms_error_m'] * 1.5 + 1e-3)
    assert [x.what for x in golden.compare_metrics(m, worse)] == ['settled_rms_error_m']
    avoid = golden.avoidance_intervals(m)
    assert avoid, 'the golden paper run has avoidance events'
    t = traj['t']
    # a tick of free tracking: at least 1 s from every avoidance interval (the last one may end
    # with the run)
    free = next(i for i, ti in enumerate(t) if all(ti < a - 1.0 or ti > b + 1.0 for a, b in avoid))
    near = int(np.flatnonzero(t >= avoid[0][0])[0])               # a tick inside an avoidance interval
    bumped = {k: v.copy() for k, v in traj.items()}
    bumped['ee'][free] += [5e-6, 0.0]                              # 5 um off while tracking freely
    assert [x.what.split(' (')[0] for x in golden.compare_trajectories(traj, bumped, avoid)] == \
        ['end-effector path, free tracking']
    bumped = {k: v.copy() for k, v in traj.items()}
    bumped['ee'][near] += [5e-6, 0.0]                              # 5 um during avoidance: allowed
    assert golden.compare_trajectories(traj, bumped, avoid) == []
    bumped['ee'][near] += [2e-5, 0.0]                              # 25 um: not
    assert len(golden.compare_trajectories(traj, bumped, avoid)) == 1
    cf = json.loads(json.dumps(m))
    cf['cf_events'][0]['max_error_m'] += 0.01
    assert [x.what for x in golden.compare_metrics(m, cf)] == ['cf_events[0].max_error_m']


@pytest.fixture(scope='module')
def pure_paper():
    return golden.pure_loop_trajectory('paper')


@pytest.mark.slow
@needs_golden
def test_a_1e_12_perturbation_stays_within_the_golden_tolerances(pure_paper):
    """The tolerances cover what the last bits of a CPU / BLAS can do: every initial joint angle
    moved by 1e-12 rad (far more than a rounding difference) stays within them, by a wide margin."""
    m, _ = _golden_copy()
    avoid = golden.avoidance_intervals(m)
    for eps in (1e-12, -1e-12):
        other = golden.pure_loop_trajectory('paper', perturb=eps)
        assert golden.compare_trajectories(pure_paper, other, avoid) == []
        d = np.linalg.norm(pure_paper['ee'] - other['ee'], axis=1).max()
        print(f'\n[golden] initial state {eps:+g} rad: EE path moves by at most {d:.2e} m')
        assert d < 0.01 * golden.TRAJECTORY_EE_TOL_M


@pytest.mark.slow
@needs_golden
def test_the_golden_tolerances_reject_a_degraded_controller(pure_paper):
    """A controller change (the input weight T doubled; the predictor of the CF windows switched to
    hold) is caught by the same comparison."""
    m, _ = _golden_copy()
    avoid = golden.avoidance_intervals(m)
    for change in ({'T': 2.0e-2}, {'predictor': 'hold'}):
        bad = golden.compare_trajectories(pure_paper, golden.pure_loop_trajectory('paper', controller=change),
                                          avoid)
        assert bad and bad[0].what.startswith('end-effector path'), change


@pytest.mark.ros
@pytest.mark.slow
@needs_golden
def test_lockstep_rerun_reproduces_the_golden_run(tmp_path: Path):
    metrics = golden.record('paper', tmp_path / 'run')
    assert metrics['collisions'] == 0
    bad = golden.check(GOLDEN, tmp_path / 'run')
    assert not bad, '\n'.join(str(b) for b in bad)
    assert np.isfinite(golden.load_trajectory(tmp_path / 'run' / 'trajectory.npz')['ee']).all()
