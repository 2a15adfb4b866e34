"""virtual_leader.dropouts: windows to the tick, seeded reproducibility, statistical drop rates, noise."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ffsm_model.errors import ConfigError
from virtual_leader.dropouts import (BLOCK, DropoutSchedule, dropouts_from_dict, dropouts_to_dict,
                                     noise_offsets)
from virtual_leader.params import LeaderCore, leader_config, to_params

DT = 0.01


def test_window_is_respected_to_the_tick():
    s = dropouts_from_dict({'windows': [[0.30, 0.50], [1.0, 1.005]]})
    k = np.arange(200)
    t = k * DT                               # 0.30 is 0.30000000000000004 in floating point
    dropped = k[~s.link_up(k, t)]
    expected = np.r_[30:50, 100]             # [0.30, 0.50): first missing 0.30, last 0.49; 0.50 delivered
    np.testing.assert_array_equal(dropped, expected)
    assert s.decide(29, 0.29).link_up and s.decide(50, 0.5).link_up
    assert s.decide(30, 0.3) .reason == 'window' and s.decide(49, 0.49).reason == 'window'


def test_window_edges_between_ticks():
    s = dropouts_from_dict({'windows': [[0.305, 0.4901]]})
    k = np.arange(100)
    np.testing.assert_array_equal(k[s.in_window(k * DT)], np.r_[31:50])


def test_window_through_the_leader_core():
    """The first and the last withheld pose are the ticks at start and just before end."""
    core = LeaderCore(leader_config(to_params({'dropouts': {'windows': [[0.05, 0.12]]}})))
    ticks = [core.tick(k * 10_000_000) for k in range(20)]
    withheld = [round(tk.t_ns * 1e-9, 9) for tk in ticks if not tk.publish]
    assert withheld == [0.05, 0.06, 0.07, 0.08, 0.09, 0.1, 0.11]
    assert [tk.truth[5] for tk in ticks] == [0.0 if 5 <= k < 12 else 1.0 for k in range(20)]
    assert [tk.truth[6] for tk in ticks] == [tk.truth[5] for tk in ticks]
    assert core.counters == {'ticks': 20, 'published': 13, 'dropped_window': 7, 'dropped_random': 0}


@pytest.mark.parametrize('rnd', [{'model': 'bernoulli', 'p': 0.2},
                                 {'model': 'gilbert_elliott', 'p_gb': 0.05, 'p_bg': 0.3, 'loss_good': 0.02,
                                  'loss_bad': 0.9}])
def test_seeded_schedule_reproduces_exactly(rnd):
    n = 3 * BLOCK + 17
    k = np.arange(n)
    a = dropouts_from_dict({'random': rnd, 'seed': 42}).random_drop(k)
    b = dropouts_from_dict({'random': rnd, 'seed': 42}).random_drop(k)
    np.testing.assert_array_equal(a, b)
    # order of the questions does not matter (a late joiner asks for tick 10000 first)
    s = dropouts_from_dict({'random': rnd, 'seed': 42})
    rng = np.random.default_rng(0)
    order = rng.permutation(n)[:500]
    np.testing.assert_array_equal([s.random_drop(int(i)) for i in order], a[order])
    c = dropouts_from_dict({'random': rnd, 'seed': 43}).random_drop(k)
    assert (a != c).any()


def test_bernoulli_rate_within_4_sigma():
    p, n = 0.1, 200_000
    d = dropouts_from_dict({'random': {'model': 'bernoulli', 'p': p}, 'seed': 7}).random_drop(np.arange(n))
    sigma = math.sqrt(p * (1 - p) / n)
    assert abs(d.mean() - p) < 4 * sigma
    # independent: the lag-1 correlation of the drops is ~0
    x = d.astype(float) - d.mean()
    assert abs((x[1:] * x[:-1]).mean() / x.var()) < 4 / math.sqrt(n)


def test_gilbert_elliott_stationary_rate_within_4_sigma():
    p_gb, p_bg, lg, lb, n = 0.02, 0.2, 0.01, 0.8, 400_000
    s = dropouts_from_dict({'random': {'model': 'gilbert_elliott', 'p_gb': p_gb, 'p_bg': p_bg,
                                       'loss_good': lg, 'loss_bad': lb}, 'seed': 11})
    pi = p_gb / (p_gb + p_bg)
    rate = (1 - pi) * lg + pi * lb
    assert s.stationary_loss_rate == pytest.approx(rate)
    d = s.random_drop(np.arange(n))
    # variance of the mean of a Markov-modulated Bernoulli sequence: rho = 1 - p_gb - p_bg
    rho = 1 - p_gb - p_bg
    var = (rate * (1 - rate) + 2 * (lb - lg) ** 2 * pi * (1 - pi) * rho / (1 - rho)) / n
    assert abs(d.mean() - rate) < 4 * math.sqrt(var)


def test_gilbert_elliott_bursts():
    """With loss 0 / 1 the drops are the bad state: mean burst length 1 / p_bg, mean gap 1 / p_gb."""
    p_gb, p_bg, n = 0.01, 0.1, 400_000
    d = dropouts_from_dict({'random': {'model': 'gilbert_elliott', 'p_gb': p_gb, 'p_bg': p_bg}, 'seed': 3}
                           ).random_drop(np.arange(n)).astype(int)
    edges = np.diff(np.r_[0, d, 0])
    lengths = np.nonzero(edges == -1)[0] - np.nonzero(edges == 1)[0]
    m = len(lengths)
    assert m > 1000
    # burst lengths are geometric(p_bg): mean 1/p_bg, std sqrt(1-p_bg)/p_bg
    assert abs(lengths.mean() - 1 / p_bg) < 4 * math.sqrt(1 - p_bg) / p_bg / math.sqrt(m)
    bern = dropouts_from_dict({'random': {'model': 'bernoulli', 'p': d.mean()}, 'seed': 3}
                              ).random_drop(np.arange(n)).astype(int)
    e2 = np.diff(np.r_[0, bern, 0])
    assert (np.nonzero(e2 == -1)[0] - np.nonzero(e2 == 1)[0]).mean() < 1.2     # not bursty


def test_negative_ticks_and_no_model():
    s = dropouts_from_dict({'random': {'model': 'bernoulli', 'p': 1.0}})
    assert not s.random_drop(-1) and s.random_drop(0)
    assert not DropoutSchedule().random_drop(np.arange(10)).any()


def test_noise_seeded_and_scaled():
    a = noise_offsets(5, 123, 0.02, (41, 2))
    np.testing.assert_array_equal(a, noise_offsets(5, 123, 0.02, (41, 2)))
    assert not np.array_equal(a, noise_offsets(5, 124, 0.02, (41, 2)))
    big = np.concatenate([noise_offsets(5, k, 0.02, (41, 2)).ravel() for k in range(500)])
    assert abs(big.std() - 0.02) < 4 * 0.02 / math.sqrt(2 * len(big))
    assert not noise_offsets(5, 1, 0.0, (3, 2)).any()


def test_noise_only_on_published_poses():
    core = LeaderCore(leader_config(to_params({'noise': {'std': 0.05, 'seed': 1}})))
    tk = core.tick(250_000_000)
    assert tk.publish and np.abs(tk.pose - tk.position).max() > 0
    np.testing.assert_allclose(tk.truth[1:3], [math.cos(0.25), math.sin(0.25)])   # truth is exact
    core2 = LeaderCore(leader_config(to_params({'noise': {'std': 0.05, 'seed': 1}})))
    np.testing.assert_array_equal(core2.tick(250_000_000).preview, tk.preview)


@pytest.mark.parametrize('d, name', [
    ({'windows': [[2.0, 1.0]]}, 'dropouts.windows[0]'),
    ({'windows': [[1.0, 1.0]]}, 'dropouts.windows[0]'),
    ({'windows': [1.0, 2.0]}, 'dropouts.windows[0]'),
    ({'windows': [[0, float('inf')]]}, 'dropouts.windows[0]'),
    ({'windows': 'soon'}, 'dropouts.windows'),
    ({'random': {'model': 'markov'}}, 'dropouts.random.model'),
    ({'random': {'model': 'bernoulli', 'p': 1.5}}, 'dropouts.random.p'),
    ({'random': {'model': 'bernoulli', 'q': 0.5}}, 'dropouts.random.q'),
    ({'random': {'model': 'gilbert_elliott', 'p_bg': -0.1}}, 'dropouts.random.p_bg'),
    ({'seed': -1}, 'dropouts.seed'),
    ({'seed': 1.5}, 'dropouts.seed'),
    ({'window': [[0, 1]]}, 'dropouts.window'),
])
def test_validation_names_the_key(d, name):
    with pytest.raises(ConfigError) as exc:
        dropouts_from_dict(d)
    assert exc.value.name == name


def test_canonical_form():
    assert dropouts_to_dict(None) == {'windows': [], 'random': {'model': 'none'}, 'seed': 0}
    c = dropouts_to_dict({'windows': [[1, 2]], 'random': {'model': 'gilbert_elliott'}})
    assert c['random'] == {'model': 'gilbert_elliott', 'p_gb': 0.01, 'p_bg': 0.2, 'loss_good': 0.0,
                           'loss_bad': 1.0}
    assert dropouts_to_dict(c) == c


def test_far_ticks_and_huge_times_are_answered():
    """A /clock jump to a huge time needs one block of work, not a walk from tick 0."""
    rnd = {'model': 'gilbert_elliott', 'p_gb': 0.05, 'p_bg': 0.3}
    a = dropouts_from_dict({'random': rnd, 'windows': [[1.0, 2.0]], 'seed': 5})
    b = dropouts_from_dict({'random': rnd, 'windows': [[1.0, 2.0]], 'seed': 5})
    k = 2 ** 40 + np.arange(100)
    np.testing.assert_array_equal(a.random_drop(k), b.random_drop(k[::-1])[::-1])
    assert a.in_window(1.5) and not a.in_window(1e300) and not a.in_window(-1e300)
