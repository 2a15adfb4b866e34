"""virtual_leader.trajectories: analytic values, 5-point finite-difference derivatives, validation."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ffsm_model.errors import ConfigError
from virtual_leader.trajectories import (TRAJECTORY_TYPES, load_csv, trajectory_from_dict,
                                         trajectory_to_dict)

H = 1e-4


def fd(f, t, h=H):
    """5-point central difference of f at t (array)."""
    return (f(t - 2 * h) - 8 * f(t - h) + 8 * f(t + h) - f(t + 2 * h)) / (12 * h)


def check_derivatives(traj, t, tol_v=1e-7, tol_a=1e-6):
    np.testing.assert_allclose(traj.velocity(t), fd(traj.position, t), atol=tol_v)
    np.testing.assert_allclose(traj.acceleration(t), fd(traj.velocity, t), atol=tol_a)


T = np.linspace(-3.0, 13.0, 57)


def test_default_is_the_paper_circle():
    for d in (None, {}, {'type': 'paper'}, {'type': 'circle'}):
        tr = trajectory_from_dict(d)
        np.testing.assert_allclose(tr.position(T), np.c_[np.cos(T), np.sin(T)], atol=1e-15)
        np.testing.assert_allclose(tr.velocity(T), np.c_[-np.sin(T), np.cos(T)], atol=1e-15)
        np.testing.assert_allclose(tr.acceleration(T), np.c_[-np.cos(T), -np.sin(T)], atol=1e-15)


def test_circle_parameters():
    tr = trajectory_from_dict({'type': 'circle', 'center': [0.5, -1], 'radius': 2.0, 'omega': -0.7, 'phase': 0.3})
    a = -0.7 * T + 0.3
    np.testing.assert_allclose(tr.position(T), np.c_[0.5 + 2 * np.cos(a), -1 + 2 * np.sin(a)], atol=1e-14)
    np.testing.assert_allclose(tr.velocity(T), np.c_[1.4 * np.sin(a), -1.4 * np.cos(a)], atol=1e-14)
    check_derivatives(tr, T)


def test_ellipse_rotated():
    tr = trajectory_from_dict({'type': 'ellipse', 'center': [1, 2], 'a': 1.5, 'b': 0.4, 'omega': 2.0,
                               'phase': 0.1, 'rotation': 0.6})
    th = 2.0 * T + 0.1
    local = np.c_[1.5 * np.cos(th), 0.4 * np.sin(th)]
    c, s = math.cos(0.6), math.sin(0.6)
    expect = np.c_[1 + c * local[:, 0] - s * local[:, 1], 2 + s * local[:, 0] + c * local[:, 1]]
    np.testing.assert_allclose(tr.position(T), expect, atol=1e-14)
    check_derivatives(tr, T)


def test_lissajous_and_figure_eight():
    tr = trajectory_from_dict({'type': 'lissajous', 'center': [0.1, 0.2], 'amplitude': [0.8, 0.3],
                               'omega': [1.5, 0.5], 'phase': [0.2, -0.4]})
    np.testing.assert_allclose(tr.position(T), np.c_[0.1 + 0.8 * np.sin(1.5 * T + 0.2),
                                                     0.2 + 0.3 * np.sin(0.5 * T - 0.4)], atol=1e-14)
    check_derivatives(tr, T)
    f8 = trajectory_from_dict({'type': 'figure_eight', 'amplitude': [1.0, 0.5], 'omega': 0.5})
    np.testing.assert_allclose(f8.position(T), np.c_[np.sin(0.5 * T), 0.5 * np.sin(T)], atol=1e-14)
    np.testing.assert_allclose(f8.position(0.0), [0.0, 0.0], atol=1e-15)
    check_derivatives(f8, T)


def test_vectorised_shapes():
    for kind in TRAJECTORY_TYPES:
        if kind in ('csv',):
            continue
        d = {'type': kind}
        if kind == 'waypoints':
            d.update(times=[0, 1, 2], points=[[0, 0], [1, 0], [1, 1]])
        tr = trajectory_from_dict(d)
        t = np.linspace(0, 2, 12).reshape(3, 4)
        for f in (tr.position, tr.velocity, tr.acceleration):
            assert f(t).shape == (3, 4, 2)
            assert f(0.5).shape == (2,)
            np.testing.assert_allclose(f(t)[1, 2], f(t[1, 2]))


def test_piecewise_linear():
    tr = trajectory_from_dict({'type': 'waypoints', 'times': [0, 1, 3], 'points': [[0, 0], [2, 0], [2, 4]]})
    np.testing.assert_allclose(tr.position([0, 0.5, 1, 2, 3]), [[0, 0], [1, 0], [2, 0], [2, 2], [2, 4]])
    np.testing.assert_allclose(tr.position([-1, 5]), [[0, 0], [2, 4]])          # held outside
    np.testing.assert_allclose(tr.velocity([0.5, 2.0, -1, 5]), [[2, 0], [0, 2], [0, 0], [0, 0]])
    np.testing.assert_allclose(tr.velocity(1.0), [0, 2])                           # right-continuous
    inner = np.array([0.2, 0.7, 1.5, 2.9])
    check_derivatives(tr, inner)
    rep = trajectory_from_dict({'type': 'waypoints', 'times': [0, 1, 3], 'points': [[0, 0], [2, 0], [2, 4]],
                                'repeat': True})
    np.testing.assert_allclose(rep.position(3.5), tr.position(0.5))
    np.testing.assert_allclose(rep.velocity(-2.5), tr.velocity(0.5))


def test_cubic_spline_reproduces_a_cubic():
    # not-a-knot reproduces any cubic polynomial exactly: an independent answer
    times = np.array([0.0, 0.7, 1.5, 2.0, 3.1])
    px = lambda t: 1 - 2 * t + 0.5 * t ** 2 - 0.3 * t ** 3
    py = lambda t: 0.2 * t ** 3 + t
    pts = np.c_[px(times), py(times)]
    tr = trajectory_from_dict({'type': 'waypoints', 'times': times.tolist(), 'points': pts.tolist(),
                               'interpolation': 'cubic', 'bc': 'not-a-knot'})
    t = np.linspace(0, 3.1, 23)
    np.testing.assert_allclose(tr.position(t), np.c_[px(t), py(t)], atol=1e-12)
    np.testing.assert_allclose(tr.velocity(t), np.c_[-2 + t - 0.9 * t ** 2, 0.6 * t ** 2 + 1], atol=1e-11)
    np.testing.assert_allclose(tr.acceleration(t), np.c_[1 - 1.8 * t, 1.2 * t], atol=1e-10)
    check_derivatives(tr, np.array([0.3, 1.0, 1.5, 2.5]), tol_a=1e-5)


def test_cubic_boundary_conditions():
    base = {'type': 'waypoints', 'times': [0, 1, 2, 4], 'points': [[0, 0], [1, 2], [3, 1], [4, 4]],
            'interpolation': 'cubic'}
    nat = trajectory_from_dict(dict(base, bc='natural'))
    np.testing.assert_allclose(nat.acceleration([0.0, 4.0]), 0.0, atol=1e-12)
    np.testing.assert_allclose(nat.position([0, 1, 2, 4]), base['points'], atol=1e-12)
    cl = trajectory_from_dict(dict(base, bc='clamped'))
    np.testing.assert_allclose(cl.velocity([0.0, 4.0]), 0.0, atol=1e-12)
    np.testing.assert_allclose(cl.position([-1.0, 9.0]), [[0, 0], [4, 4]])
    np.testing.assert_allclose(cl.velocity([-1.0, 9.0]), 0.0)
    check_derivatives(cl, np.array([0.5, 1.3, 2.2, 3.9]), tol_a=1e-5)   # knots: jerk jumps
    with pytest.raises(ConfigError, match=r'^trajectory\.bc: periodic'):
        trajectory_from_dict(dict(base, bc='periodic'))
    per = trajectory_from_dict(dict(base, bc='periodic', points=[[0, 0], [1, 2], [3, 1], [0, 0]], repeat=True))
    np.testing.assert_allclose(per.position(5.0), per.position(1.0), atol=1e-12)
    np.testing.assert_allclose(per.velocity(4.0 - 1e-9), per.velocity(0.0), atol=1e-6)


def test_csv(tmp_path):
    f = tmp_path / 'ref.csv'
    f.write_text('# my reference\nt,x,y\n0,0,0\n1,1,0\n\n2,1,1\n')
    tr = trajectory_from_dict({'type': 'csv', 'file': str(f)})
    assert tr.kind == 'csv'
    np.testing.assert_allclose(tr.position([0.5, 1.5]), [[0.5, 0], [1, 0.5]])
    rel = trajectory_from_dict({'type': 'csv', 'file': 'ref.csv', 'interpolation': 'cubic'}, base_dir=tmp_path)
    np.testing.assert_allclose(rel.position([0, 1, 2]), [[0, 0], [1, 0], [1, 1]], atol=1e-12)


@pytest.mark.parametrize('text, match', [
    ('0,0,0\n1,1,0\n1,2,0\n', r'line 3: time 1\.0 is not after 1\.0 \(line 2\)'),
    ('0,0,0\n2,1,0\n1,2,0\n', r'line 3: .*strictly increasing'),
    ('0,0,0\n1,1\n', r'line 2: expected 3 columns'),
    ('0,0,0\n1,a,0\n', r'line 2: expected three numbers'),
    ('0,0,0\n1,nan,0\n', r'line 2: values must be finite'),
    ('t,x,y\n0,0,0\n', r'needs at least 2 samples, found 1'),
])
def test_csv_errors_name_file_and_line(tmp_path, text, match):
    f = tmp_path / 'bad.csv'
    f.write_text(text)
    with pytest.raises(ConfigError, match=r'^trajectory\.file: .*bad\.csv.*' + match) as exc:
        trajectory_from_dict({'type': 'csv', 'file': str(f)})
    assert exc.value.name == 'trajectory.file'


def test_csv_missing_file(tmp_path):
    with pytest.raises(ConfigError, match=r'^trajectory\.file: cannot read .*nope\.csv'):
        load_csv(tmp_path / 'nope.csv')


@pytest.mark.parametrize('d, name', [
    ({'type': 'spiral'}, 'trajectory.type'),
    ({'type': 'circle', 'radius': -1.0}, 'trajectory.radius'),
    ({'type': 'circle', 'radius': 0.0}, 'trajectory.radius'),
    ({'type': 'circle', 'radus': 1.0}, 'trajectory.radus'),
    ({'type': 'circle', 'center': [0.0]}, 'trajectory.center'),
    ({'type': 'circle', 'omega': float('nan')}, 'trajectory.omega'),
    ({'type': 'ellipse', 'b': -0.1}, 'trajectory.b'),
    ({'type': 'lissajous', 'amplitude': [1, -1]}, 'trajectory.amplitude[1]'),
    ({'type': 'paper', 'radius': 2.0}, 'trajectory.radius'),
    ({'type': 'waypoints', 'times': [0, 1]}, 'trajectory.points'),
    ({'type': 'waypoints', 'times': [0, 1], 'points': []}, 'trajectory.points'),
    ({'type': 'waypoints', 'times': [0, 1], 'points': [[0, 0], [1]]}, 'trajectory.points[1]'),
    ({'type': 'waypoints', 'times': [0, 1, 2], 'points': [[0, 0], [1, 1]]}, 'trajectory.points'),
    ({'type': 'waypoints', 'times': [0, 1, 1], 'points': [[0, 0], [1, 1], [2, 2]]}, 'trajectory.times'),
    ({'type': 'waypoints', 'times': [0, 1], 'points': [[0, 0], [1, 1]], 'interpolation': 'quintic'},
     'trajectory.interpolation'),
    ({'type': 'csv'}, 'trajectory.file'),
    ([1, 2], 'trajectory'),
])
def test_validation_names_the_key(d, name):
    with pytest.raises(ConfigError) as exc:
        trajectory_from_dict(d)
    assert exc.value.name == name
    assert str(exc.value).startswith(name + ':')


def test_canonical_dict_round_trip():
    d = {'type': 'waypoints', 'times': [0, 1], 'points': [[0, 0], [1, 1]], 'interpolation': 'cubic'}
    c = trajectory_to_dict(d)
    assert c == {'type': 'waypoints', 'times': [0.0, 1.0], 'points': [[0.0, 0.0], [1.0, 1.0]],
                 'interpolation': 'cubic', 'bc': 'natural', 'repeat': False}
    assert trajectory_to_dict(c) == c
    assert trajectory_to_dict(None) == {'type': 'circle', 'center': [0.0, 0.0], 'radius': 1.0, 'omega': 1.0,
                                        'phase': 0.0}
