"""obstacle_node.motions: analytic values, 5-point finite differences, the paper preset, validation."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ffsm_model.errors import ConfigError
from obstacle_node.motions import (PAPER_DEFAULTS, PAPER_T1, circle_crossings, motion_from_dict, obstacle_states,
                                   obstacles_from_list, obstacles_to_list)
from obstacle_node.params import ObstacleCore, from_params, obstacle_config, to_params

H = 1e-4
T = np.linspace(-2.0, 12.0, 41)


def fd(f, t, h=H):
    return (f(t - 2 * h) - 8 * f(t - h) + 8 * f(t + h) - f(t + 2 * h)) / (12 * h)


def check(m, t):
    np.testing.assert_allclose(m.velocity(t), fd(m.position, t), atol=1e-7)
    np.testing.assert_allclose(m.acceleration(t), fd(m.velocity, t), atol=1e-6)


def test_constant_velocity():
    m = motion_from_dict({'type': 'constant_velocity', 'start': [1, 2], 'velocity': [0.3, -0.1], 't0': 2.0})
    np.testing.assert_allclose(m.position(T), np.c_[1 + 0.3 * (T - 2), 2 - 0.1 * (T - 2)], atol=1e-14)
    np.testing.assert_allclose(m.velocity(T), np.tile([0.3, -0.1], (len(T), 1)))
    check(m, T)


def test_circular():
    m = motion_from_dict({'type': 'circular', 'center': [0.5, 0], 'radius': 0.7, 'omega': -1.3, 'phase': 1.0})
    a = -1.3 * T + 1.0
    np.testing.assert_allclose(m.position(T), np.c_[0.5 + 0.7 * np.cos(a), 0.7 * np.sin(a)], atol=1e-14)
    np.testing.assert_allclose(m.velocity(T), np.c_[0.91 * np.sin(a), -0.91 * np.cos(a)], atol=1e-14)
    check(m, T)


def test_waypoints():
    m = motion_from_dict({'type': 'waypoints', 'times': [1, 2, 4], 'points': [[0, 0], [1, 1], [1, 3]]})
    np.testing.assert_allclose(m.position([0, 1, 1.5, 3, 4, 9]), [[0, 0], [0, 0], [0.5, 0.5], [1, 2], [1, 3], [1, 3]])
    np.testing.assert_allclose(m.velocity([0, 1.5, 2, 3, 4, 9]), [[0, 0], [1, 1], [0, 1], [0, 1], [0, 0], [0, 0]])
    check(m, np.array([1.2, 1.8, 2.5, 3.7]))
    one = motion_from_dict({'type': 'waypoints', 'times': [0], 'points': [[2, 3]]})      # a fixed obstacle
    np.testing.assert_allclose(one.position([-1, 5]), [[2, 3], [2, 3]])
    np.testing.assert_allclose(one.velocity([-1, 5]), 0.0)


def test_paper_preset_meets_the_reference_at_t1_and_t2():
    m = motion_from_dict({'type': 'paper'})
    t = np.linspace(0, 2 * math.pi, 20001)[:-1]             # one revolution (clockwise at 1 rad/s)
    r = np.linalg.norm(m.position(t), axis=-1)
    # the centre's orbit touches the reference circle from outside; the disc (radius 0.1 m) crosses it
    # twice per revolution (enters and leaves)
    assert r.min() == pytest.approx(1.0, abs=1e-6)
    inside = np.nonzero(np.diff(np.sign(r - 0.1 - 1.0)))[0]
    assert len(inside) == 2
    # at T1 = 3 + 2 pi and T2 = T1 + 2 pi it sits on the reference point r(T) = (cos T, sin T)
    for T in (PAPER_T1, PAPER_T1 + 2 * math.pi):
        np.testing.assert_allclose(m.position(T), [math.cos(T), math.sin(T)], atol=1e-12)
    assert np.linalg.norm(m.velocity(0.0)) == pytest.approx(0.4)
    check(m, np.array([0.3, 4.0, 9.0]))
    # parameters are tunable
    m2 = motion_from_dict({'type': 'paper', 'center': [0.0, 0.0], 'radius': 2.0, 'omega': 1.0, 'phase': 0.0})
    np.testing.assert_allclose(m2.position(0.0), [2.0, 0.0])


def test_circle_crossings_of_a_miss():
    assert circle_crossings([-2, 1.5], [1, 0]) == ()
    assert circle_crossings([0, 0], [0, 0]) == ()


def test_obstacle_list_defaults_and_states():
    assert obstacles_to_list(None) == [{'id': 0, 'radius': 0.1, 'motion': dict(type='paper', **PAPER_DEFAULTS)}]
    obs = obstacles_from_list([{'radius': 0.2, 'motion': {'type': 'constant_velocity', 'start': [1, 1]}},
                               {'id': 7, 'radius': 0.3, 'motion': {'type': 'circular', 'radius': 1, 'omega': 1}}])
    states, ids = obstacle_states(obs, 0.0)
    np.testing.assert_allclose(states, [[1, 1, 0, 0, 0.2], [1, 0, 0, 1, 0.3]], atol=1e-15)
    np.testing.assert_array_equal(ids, [0, 7])
    s0, i0 = obstacle_states([], 1.0)
    assert s0.shape == (0, 5) and i0.shape == (0,)


@pytest.mark.parametrize('lst, name', [
    ([{'radius': -0.1}], 'obstacles[0].radius'),
    ([{'radius': 0.0}], 'obstacles[0].radius'),
    ([{'motion': {'type': 'teleport'}}], 'obstacles[0].motion.type'),
    ([{'motion': {}}], 'obstacles[0].motion.type'),
    ([{'motion': {'type': 'waypoints', 'times': [], 'points': []}}], 'obstacles[0].motion.points'),
    ([{'motion': {'type': 'waypoints', 'times': [0]}}], 'obstacles[0].motion.points'),
    ([{'motion': {'type': 'waypoints', 'times': [], 'points': [[0, 0]]}}], 'obstacles[0].motion.times'),
    ([{'motion': {'type': 'waypoints', 'times': [0, 1], 'points': [[0, 0]]}}], 'obstacles[0].motion.points'),
    ([{'motion': {'type': 'waypoints', 'times': [1, 0], 'points': [[0, 0], [1, 1]]}}],
     'obstacles[0].motion.times'),
    ([{}, {'motion': {'type': 'circular', 'radius': 1}}], 'obstacles[1].motion.omega'),
    ([{'motion': {'type': 'circular', 'radius': -1, 'omega': 1}}], 'obstacles[0].motion.radius'),
    ([{'motion': {'type': 'constant_velocity'}}], 'obstacles[0].motion.start'),
    ([{'motion': {'type': 'paper', 'speed': 2}}], 'obstacles[0].motion.speed'),
    ([{'id': 1}, {'id': 1}], 'obstacles[1].id'),
    ([{'size': 1}], 'obstacles[0].size'),
    ({'radius': 1}, 'obstacles'),
    (['x'], 'obstacles[0]'),
])
def test_validation_names_the_parameter(lst, name):
    with pytest.raises(ConfigError) as exc:
        obstacles_from_list(lst)
    assert exc.value.name == name


def test_params_round_trip_and_core():
    lst = [{'radius': 0.15, 'motion': {'type': 'circular', 'radius': 1.2, 'omega': 0.5}}]
    p = to_params(lst, {'markers_rate_hz': 5.0})
    assert isinstance(p['obstacles_yaml'], str)
    obs, sec = from_params(p)
    assert obs == obstacles_to_list(lst)
    assert sec['markers_rate_hz'] == 5.0
    assert to_params(obs, sec) == p
    with pytest.raises(ConfigError, match=r'^obstacle_node\.rate_hz:'):
        to_params(None, {'rate_hz': 0})
    with pytest.raises(ConfigError, match=r'^obstacles_yaml:.*YAML'):
        obstacle_config(dict(p, obstacles_yaml='[{'))
    with pytest.raises(ConfigError, match=r'^obstacles_yaml\[0\]\.radius:'):
        obstacle_config(dict(p, obstacles_yaml='[{radius: -1}]'))
    assert obstacle_config(dict(p, obstacles_yaml='[]')).obstacles == ()
    core = ObstacleCore(obstacle_config(p))
    marks = []
    for k in range(50):
        states, ids, due = core.tick(k * 10_000_000)
        marks.append(due)
        np.testing.assert_allclose(states[0, :2], [1.2 * math.cos(0.5 * k * 0.01), 1.2 * math.sin(0.5 * k * 0.01)])
    assert [k for k, d in enumerate(marks) if d] == [0, 20, 40]        # 5 Hz markers on a 100 Hz clock
