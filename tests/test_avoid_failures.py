"""The campaign's avoidable failures (issue 13, docs/avoidance_failures.md): the braking-curve damper
rows carry the hard exact-penalty weight (``braking_rows_hard``), with known answers. No ROS."""
from __future__ import annotations

import numpy as np
import pytest

from ffsm_model import model as fm
from ffsm_model.ik import initial_configuration
from ffsm_nmpc_node.config import NmpcConfig
from ffsm_nmpc_node.mpc import NmpcController, row_weights

MODEL = fm.default_model()


@pytest.mark.parametrize('on', [True, False])
def test_row_weights_known_answers(on):
    """Hard below d_sr always; above it hard exactly on the braking-curve rows when braking_rows_hard,
    else soft."""
    c = NmpcConfig(d_sr=0.1, slack_weight_soft=3.0, slack_weight_hard=7.0, braking_rows_hard=on)
    d = np.array([0.05, 0.1, 0.2, 0.2, 0.4, 0.09])
    braking = np.array([False, False, True, False, True, True])
    w = row_weights(d, braking, c)
    want = [7.0, 7.0, 7.0 if on else 3.0, 3.0, 7.0 if on else 3.0, 7.0]
    assert w.tolist() == want


def _step(**kw):
    cfg = NmpcConfig(Np=10, Nc=4, d_if=2.0, d_sr=0.1, xi=0.5, brake_accel=0.3, damper_braking=True, **kw)
    ctrl = NmpcController(MODEL, cfg)
    ctrl.record_qp = True
    q0 = initial_configuration(MODEL, (1.0, 0.0))
    qd0 = np.zeros(MODEL.dof)
    qd0[3:] = [0.3, -0.5]
    qd0[:3] = fm.base_velocity(MODEL, q0, qd0[3:])
    ee = fm.end_effector_position(MODEL, q0)
    obs = np.array([[ee[0] + 0.35, ee[1] + 0.1, -0.4, 0.0, 0.1]])
    res = ctrl.step(0.0, q0, qd0, np.tile(ee, (cfg.Np, 1)), obs)
    return ctrl.last_qp['damp'], res, cfg


def test_braking_rows_are_hard_in_the_qp_and_the_rows_themselves_unchanged():
    """Same state, same active rows (G, lb identical); the braking-gain rows beyond d_sr (here every
    row: brake_accel 0.3 m/s^2 makes the braking gain exceed xi_e / D_e, test_detour) carry
    slack_weight_hard with braking_rows_hard and slack_weight_soft without it."""
    on, _, c = _step(braking_rows_hard=True)
    off, _, _ = _step(braking_rows_hard=False)
    assert on.rows.size >= 6
    assert np.array_equal(on.rows, off.rows)
    assert np.array_equal(on.G, off.G) and np.array_equal(on.lb, off.lb)
    soft = off.weight == c.slack_weight_soft
    assert soft.any()                                # rows beyond d_sr exist in this state
    assert np.all(on.weight == c.slack_weight_hard)


def test_constant_gain_rows_keep_the_soft_weight():
    """damper_braking false: no row is a braking row, braking_rows_hard changes nothing."""
    cfg_kw = dict(Np=10, Nc=4, d_if=2.0, d_sr=0.1, xi=0.5, brake_accel=0.3, damper_braking=False)
    w = []
    for on in (True, False):
        ctrl = NmpcController(MODEL, NmpcConfig(braking_rows_hard=on, **cfg_kw))
        ctrl.record_qp = True
        q0 = initial_configuration(MODEL, (1.0, 0.0))
        ee = fm.end_effector_position(MODEL, q0)
        obs = np.array([[ee[0] + 0.35, ee[1] + 0.1, -0.4, 0.0, 0.1]])
        ctrl.step(0.0, q0, np.zeros(MODEL.dof), np.tile(ee, (10, 1)), obs)
        w.append(ctrl.last_qp['damp'].weight)
    assert w[0].size and np.array_equal(w[0], w[1])
    assert np.any(w[0] == NmpcConfig().slack_weight_soft)


def test_campaign_indices_parse_and_range(tmp_path):
    """--indices: comma-separated, each index inside the spec's count (checked before any run)."""
    from ffsm_graph.campaign import _parse_indices, run_campaign
    from ffsm_graph.campaign_spec import load_spec
    from ffsm_model.errors import ConfigError
    assert _parse_indices('17, 25,3') == [17, 25, 3]
    with pytest.raises(ConfigError):
        _parse_indices('1,x')
    spec = load_spec('campaigns/quick.yaml')
    with pytest.raises(ConfigError, match='--indices'):
        run_campaign(spec, tmp_path / 'c', indices=[0, spec.count], say=lambda s: None)
