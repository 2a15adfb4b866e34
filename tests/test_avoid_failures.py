"""The campaign's avoidable failures (issue 13, docs/avoidance_failures.md): the braking-curve damper
rows carry the hard exact-penalty weight (``braking_rows_hard``), with known answers. No ROS."""
from __future__ import annotations

import numpy as np
import pytest

from ffsm_model import model as fm
from ffsm_model.ik import initial_configuration
from ffsm_nmpc_node.config import NmpcConfig
from ffsm_nmpc_node.mpc import NmpcController, rigid_approach_speed, row_weights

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


# --- stopping_rigid_speed: the activation's stopping distance from the obstacle's speed relative to the
# body's rigid motion (docs/avoidance_failures.md, 2026-12-18 afternoon)

def _rotating_arm_and_side_obstacle(w=3.0, side=0.9):
    """The arm at rest on (1, 0), joint rates (w, -w); a disc (r = 0.1 m) beside and behind the shoulder,
    ``side`` m off link 1 on the side it turns towards: link 1's nearest point is the shoulder (the
    clamped end), which hardly moves, so the closing speed is small while the link sweeps towards the
    disc at ``omega |o - shoulder|``."""
    q0 = initial_configuration(MODEL, (1.0, 0.0))
    jp = fm.joint_positions(MODEL, q0)
    u1 = (jp[1] - jp[0]) / np.linalg.norm(jp[1] - jp[0])
    o = jp[0] - 0.2 * u1 + side * np.array([-u1[1], u1[0]])
    obs = np.array([[o[0], o[1], 0.0, 0.0, 0.1]])
    qd = np.zeros(MODEL.dof)
    qd[3:] = [w, -w]
    qd[:3] = fm.base_velocity(MODEL, q0, qd[3:])
    return q0, qd, obs


def _body_frame_speed(q, qd, obs, body):
    """Independent answer: the obstacle centre seen from link ``body`` (1-based) in that link's own frame
    (origin at its joint, axis along it), differentiated by central differences, back in world axes;
    then its closing part along the nearest-point normal and its tangential part."""
    eps = 1e-6
    o, vo = obs[0, 0:2], obs[0, 2:4]

    def local(s):
        qs = q + s * qd
        jp = fm.joint_positions(MODEL, qs)
        phi = qs[2] + np.cumsum(qs[3:])[body - 1]
        c, sn = np.cos(phi), np.sin(phi)
        rel = o + s * vo - jp[body - 1]
        return np.array([c * rel[0] + sn * rel[1], -sn * rel[0] + c * rel[1]]), phi
    (lp, _), (lm, _), (_, phi) = local(eps), local(-eps), local(0.0)
    wl = (lp - lm) / (2 * eps)
    c, sn = np.cos(phi), np.sin(phi)
    w = np.array([c * wl[0] - sn * wl[1], sn * wl[0] + c * wl[1]])
    jp = fm.joint_positions(MODEL, q)
    a, b = jp[body - 1], jp[body]
    t = np.clip((o - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    nv = (o - (a + t * (b - a)))
    nv /= np.linalg.norm(nv)
    tv = np.array([-nv[1], nv[0]])
    return float(np.hypot(max(-(w @ nv), 0.0), w @ tv))


@pytest.mark.parametrize('w, side', [(3.0, 0.9), (-2.0, 0.6), (1.5, -0.7)])
def test_rigid_approach_speed_known_answer(w, side):
    """rigid_approach_speed against the obstacle's velocity in each link's own frame (finite
    differences of ffsm_model's kinematics), closing and tangential parts, to 1e-6 m/s."""
    from ffsm_nmpc_node.dampers import clearances, rotate
    q, qd, obs = _rotating_arm_and_side_obstacle(w, side)
    obs[0, 2:4] = [0.15, -0.25]                                    # a moving disc too
    ctrl = NmpcController(MODEL, NmpcConfig(), kernels='numpy')
    th, thd = q[3:], qd[3:]
    ev = ctrl.bm.evaluate(th[None], thd[None], np.zeros(1), dynamics=True)
    offset = q[0:2] - rotate(q[2], ev['points'][0, 0])
    ob = np.concatenate([obs[:, 0:2] - offset, obs[:, 4:5]], axis=1)[None]
    cl = clearances({k: ev[k] for k in ('points', 'dpoints', 'corners', 'a')}, np.array([q[2]]), ob)
    v = rigid_approach_speed(cl.normal[0], cl.jg[0], cl.d[0], ev['a'][0], thd, obs)
    for body in (1, 2):
        assert v[0, body - 1] == pytest.approx(_body_frame_speed(q, qd, obs, body), abs=1e-6)


def test_rigid_speed_switches_the_rows_of_a_swinging_link_on():
    """Link 1 turns at 3 rad/s towards a disc 0.82 m from it beside the shoulder (its nearest point):
    the closing speed alone gives a stopping distance far below the gap (no row of link 1), the
    rigid-motion speed (~2.8 m/s) one beyond it, so link 1's rows are on; the other pairs' rows are on
    in both (link 2's own closing speed)."""
    q, qd, obs = _rotating_arm_and_side_obstacle()
    damp = {}
    for on in (False, True):
        ctrl = NmpcController(MODEL, NmpcConfig(stopping_rigid_speed=on))
        ctrl.record_qp = True
        ee = fm.end_effector_position(MODEL, q)
        ctrl.step(0.0, q, qd, np.tile(ee, (ctrl.config.Np, 1)), obs)
        damp[on] = ctrl.last_qp['damp']
    link1 = 0                                                      # pair index o * B + b, o = 0, b = link 1
    assert not np.any(damp[False].pairs == link1)
    assert np.sum(damp[True].pairs == link1) == NmpcConfig().Np    # every damper step
    assert set(damp[False].pairs.tolist()) < set(damp[True].pairs.tolist())
