"""The campaign's avoidable failures (issue 13, docs/avoidance_failures.md): the braking-curve damper
rows carry the hard exact-penalty weight (``braking_rows_hard``), with known answers. No ROS."""
from __future__ import annotations

import numpy as np
import pytest

from ffsm_model import model as fm
from ffsm_model.ik import initial_configuration
from ffsm_nmpc_node.config import NmpcConfig
from ffsm_nmpc_node.mpc import NmpcController, row_weights, swing_approach_speed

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


# --- stopping_swing: a link swinging onto an obstacle beside it stops from the closing speed it reaches
# (docs/avoidance_failures.md, 2026-12-18 afternoon)

def _swinging_arm(w=3.0, side=0.9, at=0.3):
    """The arm at rest on (1, 0) with joint rates (w, -w); a disc (r = 0.1 m) ``side`` m off link 1
    beside the point ``at`` of its length (``side`` > 0: the side link 1 turns towards when w > 0; the
    base's reaction moves the shoulder the other way). With ``at`` 0.3 the nearest point is inside the
    segment near the shoulder: the closing speed (0.35 m/s) is small while the link swings onto the disc
    at up to ``omega |o - shoulder|`` (2 m/s)."""
    q0 = initial_configuration(MODEL, (1.0, 0.0))
    jp = fm.joint_positions(MODEL, q0)
    u1 = (jp[1] - jp[0]) / np.linalg.norm(jp[1] - jp[0])
    o = jp[0] + at * (jp[1] - jp[0]) + side * np.array([-u1[1], u1[0]])
    obs = np.array([[o[0], o[1], 0.0, 0.0, 0.1]])
    qd = np.zeros(MODEL.dof)
    qd[3:] = [w, -w]
    qd[:3] = fm.base_velocity(MODEL, q0, qd[3:])
    return q0, qd, obs


def _independent(q, qd, obs, body):
    """From ffsm_model alone: the closing speed by central differences of the clearance along the
    motion, the link's absolute rate, and the distance to the obstacle centre."""
    from ffsm_model.clearance import body_clearances
    eps = 1e-6
    cl = lambda s: body_clearances(MODEL, (q + s * qd)[None], (obs + s * np.c_[obs[:, 2:4], 0 * obs[:, 2:]])[None])[0, 0, body]
    d_dot = (cl(eps) - cl(-eps)) / (2 * eps)
    omega = qd[2] + np.sum(qd[3:3 + body])
    return d_dot, omega, cl(0.0) + obs[0, 4]


def _swing_speed(q, qd, obs):
    from ffsm_nmpc_node.dampers import clearances, rotate
    ctrl = NmpcController(MODEL, NmpcConfig(), kernels='numpy')
    th, thd = q[3:], qd[3:]
    ev = ctrl.bm.evaluate(th[None], thd[None], np.zeros(1), dynamics=True)
    offset = q[0:2] - rotate(q[2], ev['points'][0, 0])
    ob = np.concatenate([obs[:, 0:2] - offset, obs[:, 4:5]], axis=1)[None]
    cl = clearances({k: ev[k] for k in ('points', 'dpoints', 'corners', 'a')}, np.array([q[2]]), ob)
    return swing_approach_speed(cl.normal[0], cl.jg[0], cl.d[0], ev['points'][0], q[2], ev['a'][0], thd, obs)


@pytest.mark.parametrize('w, side, at', [(3.0, 0.9, 0.3), (3.0, 0.6, 0.3), (1.5, 0.4, 0.6), (-2.0, -0.6, 0.3)])
def test_swing_speed_known_answer_inside_the_segment(w, side, at):
    """Link 1's nearest point inside the segment, closing in: sqrt(v^2 + (omega (d + r))^2) with v,
    omega and d + r from ffsm_model's kinematics and clearance (finite differences), to 1e-6 m/s."""
    q, qd, obs = _swinging_arm(w, side, at)
    d_dot, omega, dist = _independent(q, qd, obs, 1)
    assert d_dot < 0
    v = _swing_speed(q, qd, obs)
    assert v[0, 0] == pytest.approx(np.hypot(-d_dot, omega * dist), abs=1e-6)


@pytest.mark.parametrize('case', ['opening', 'segment_end', 'base'])
def test_swing_speed_is_the_closing_speed_elsewhere(case):
    """Moving away (the same disc, the arm turning the other way: 0), a nearest point at a segment end
    (a disc behind the shoulder, closing in at 0.40 m/s) and the base (turning at 0.77 rad/s by
    reaction): the closing speed max(-d_dot, 0) alone."""
    if case == 'opening':
        q, qd, obs = _swinging_arm(-3.0, 0.9, 0.3)
        body, b = 1, 0
    elif case == 'segment_end':
        q, qd, obs = _swinging_arm(-3.0, 0.9, -0.3)
        body, b = 1, 0
    else:
        q, qd, obs = _swinging_arm(3.0, 0.9, -0.3)
        body, b = 0, MODEL.n
    d_dot, _, _ = _independent(q, qd, obs, body)
    v = _swing_speed(q, qd, obs)
    assert v[0, b] == pytest.approx(max(-d_dot, 0.0), abs=1e-6)


def test_swing_switches_the_rows_of_a_swinging_link_on():
    """Link 1 turns at 2.2 rad/s towards a disc 0.8 m beside it near the shoulder: its closing speed
    (0.35 m/s) gives a stopping distance far below the gap, no row of link 1; the speed it reaches as
    it swings onto the disc (2.0 m/s) one beyond it: link 1's rows are on at every damper step."""
    q, qd, obs = _swinging_arm()
    damp = {}
    for on in (False, True):
        ctrl = NmpcController(MODEL, NmpcConfig(stopping_swing=on))
        ctrl.record_qp = True
        ee = fm.end_effector_position(MODEL, q)
        ctrl.step(0.0, q, qd, np.tile(ee, (ctrl.config.Np, 1)), obs)
        damp[on] = ctrl.last_qp['damp']
    link1 = 0                                                      # pair index o * B + b, o = 0, b = link 1
    assert not np.any(damp[False].pairs == link1)
    assert np.sum(damp[True].pairs == link1) == NmpcConfig().Np
