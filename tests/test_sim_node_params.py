"""ffsm_sim.params (parameter table, config, torque-command checks) and the message converters it uses."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from ffsm_interfaces import convert
from ffsm_model.paramspec import defaults
from ffsm_model import model as fm
from ffsm_model.errors import ConfigError
from ffsm_sim.params import REJECT_REASONS, SIM_SPECS, check_torque_command, sim_config

ROOT = Path(__file__).resolve().parents[1]
NAMES = ['joint1', 'joint2']
TMAX = np.array([2.0, 3.0])


def test_defaults_are_the_default_model_and_params_file_matches():
    cfg = sim_config({})
    assert cfg.model == fm.default_model()
    assert cfg.period_ns == 10_000_000 and cfg.substeps == 10 and cfg.dt_substep == pytest.approx(1e-3)
    np.testing.assert_array_equal(cfg.tau_max, [10.0, 10.0])
    data = yaml.safe_load((ROOT / 'ros2_ws/params/ffsm_sim.yaml').read_text())
    values = data['ffsm_sim']['ros__parameters']
    assert set(values) == {s.name for s in SIM_SPECS}
    assert values == defaults(SIM_SPECS)
    sim_config(values)


@pytest.mark.parametrize('values, name', [
    ({'link_b': [0.5]}, 'link_b'),
    ({'initial_theta': [0.0, 0.0, 0.0]}, 'initial_theta'),
    ({'tau_max': [1.0, 2.0, 3.0]}, 'tau_max'),
    ({'tau_max': [0.0]}, r'tau_max\[0\]'),
    ({'link_a': [0.0, 0.5], 'link_b': [0.0, 0.5]}, r'link_a\[0\]'),
    ({'model_base_size': [1.0]}, 'model_base_size'),
    ({'model_m0': -1.0}, 'model_m0'),
    ({'lockstep_wait_for': ['leader', 'leader']}, 'lockstep_wait_for'),
    ({'lockstep_wait_for': ['radar']}, r'lockstep_wait_for\[0\]'),
    ({'control_period_s': 0.0}, 'control_period_s'),
    ({'substeps': 2.5}, 'substeps'),
    ({'mode': 'fast'}, 'mode'),
    ({'bogus': 1}, 'bogus'),
])
def test_invalid_values_name_the_parameter(values, name):
    with pytest.raises(ConfigError, match=rf'^{name}:'):
        sim_config(values)


def test_three_links_from_params():
    cfg = sim_config({'link_a': [.5, .4, .3], 'link_b': [.5, .4, .3], 'link_m': [4, 3, 2],
                      'link_I': [.3, .2, .1], 'initial_theta': [0, 0, 0], 'tau_max': [1, 2, 3]})
    assert cfg.n == 3 and cfg.model.links[2] == fm.LinkParams(.3, .3, 2, .1)
    np.testing.assert_array_equal(cfg.tau_max, [1, 2, 3])


def test_torque_command_checks():
    ok = check_torque_command([], [1.0, -1.0], NAMES, TMAX)
    assert ok.accepted and not ok.clamped and ok.tau.tolist() == [1.0, -1.0]
    reordered = check_torque_command(['joint2', 'joint1'], [0.5, 1.5], NAMES, TMAX)
    assert reordered.tau.tolist() == [1.5, 0.5]
    clamped = check_torque_command(NAMES, [5.0, -7.0], NAMES, TMAX)
    assert clamped.accepted and clamped.clamped and clamped.tau.tolist() == [2.0, -3.0]
    cases = {
        'non_finite': ([], [np.nan, 0.0]), 'wrong_length': ([], [1.0]),
        'unknown_joint': (['joint1', 'wrist'], [1.0, 1.0]), 'missing_joint': (['joint1'], [1.0]),
    }
    for reason, (names, eff) in cases.items():
        assert check_torque_command(names, eff, NAMES, TMAX).reason == reason
        assert reason in REJECT_REASONS
    assert check_torque_command([], [np.inf, 0.0], NAMES, TMAX).reason == 'non_finite'
    assert check_torque_command(['joint1', 'joint1'], [1.0, 1.0], NAMES, TMAX).reason == 'missing_joint'
    assert check_torque_command(['joint1', 'joint2'], [1.0], NAMES, TMAX).reason == 'wrong_length'


def test_state_message_round_trips():
    pytest.importorskip('nav_msgs.msg')
    pose, twist = (0.3, -0.2, 2.5), (0.1, -0.4, 0.7)
    msg = convert.odometry_msg(1_500_000_000, pose, twist)
    assert msg.header.frame_id == 'world' and msg.child_frame_id == 'base_link'
    # the twist is in base_link: rotate the world velocity by -psi0
    c, s = np.cos(2.5), np.sin(2.5)
    assert msg.twist.twist.linear.x == pytest.approx(c * 0.1 + s * -0.4)
    p, t = convert.odometry_to_base(msg)
    np.testing.assert_allclose(p, pose, atol=1e-15)
    np.testing.assert_allclose(t, twist, atol=1e-15)
    js = convert.joint_state_msg(7, ['joint2', 'joint1'], [2.0, 1.0], [20.0, 10.0], [0.2, 0.1])
    pos, vel, eff = convert.joint_state_arrays(js, NAMES)
    assert pos.tolist() == [1.0, 2.0] and vel.tolist() == [10.0, 20.0] and eff.tolist() == [0.1, 0.2]
    with pytest.raises(convert.InvalidMessage, match='unknown_joint'):
        convert.joint_state_arrays(convert.joint_state_msg(0, ['a', 'b'], [1, 2]), NAMES)
    ps = convert.pose_stamped_msg(3, [1.0, 2.0], -3.0)
    xy, yaw = convert.pose_to_xy_yaw(ps.pose)
    assert xy.tolist() == [1.0, 2.0] and yaw == pytest.approx(-3.0)
