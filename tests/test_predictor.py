"""Reference predictors (Eq. 23-25) and the CF tracker (Section 4.3)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ffsm_nmpc_node import predictor as P
from ffsm_nmpc_node.config import NmpcConfig
from ffsm_nmpc_node.obstacles import ObstacleTracker
from ffsm_nmpc_node.reference import ReferenceTracker


def _circle(t):
    return np.column_stack([np.cos(t), np.sin(t)])


def test_cramer_equals_determinant_definition_and_solve():
    rng = np.random.default_rng(0)
    M = rng.normal(size=(4, 4)) + 4 * np.eye(4)
    b = rng.normal(size=(4, 2))
    a = P.cramer_solve(M, b)
    assert np.allclose(a, np.linalg.solve(M, b), atol=1e-12)
    Mi = M.copy(); Mi[:, 2] = b[:, 1]
    assert a[2, 1] == pytest.approx(np.linalg.det(Mi) / np.linalg.det(M), rel=1e-12)


@pytest.mark.parametrize('N', [10, 40])
def test_cramer_fit_equals_least_squares_at_K5_with_scaled_time(N):
    t = 3.0 + 0.01 * np.arange(N)
    r = _circle(t)
    coef, t0, scale, cond = P.fit_polynomial(t, r, 5)
    tau = (t - t0) / scale
    assert tau[0] == 0.0 and tau[-1] == pytest.approx(1.0)
    V = tau[:, None] ** np.arange(6)
    ls = np.linalg.lstsq(V, r, rcond=None)[0]
    assert np.isfinite(cond) and cond > 1.0
    # normal equations + Cramer: forward error ~ cond(M) eps (the lstsq reference is far better,
    # ~ sqrt(cond(M)) eps). Measured on two machines: at most 0.1 cond(M) eps |.|, N = 10..100;
    # the bound allows (K + 1) cond(M) eps |.| (a machine- and BLAS-independent margin of ~50x)
    eps = np.finfo(float).eps
    assert np.max(np.abs(V @ coef - V @ ls)) <= 6 * cond * eps * np.max(np.abs(V @ ls))
    assert np.max(np.abs(coef - ls)) <= 6 * cond * eps * np.max(np.abs(ls))


def test_raw_seconds_would_be_singular_the_scaled_fit_is_not():
    t = 100.0 + 0.01 * np.arange(40)
    M_raw, _ = P.normal_equations(t, _circle(t), 3)
    assert np.linalg.cond(M_raw) > 1e15
    assert P.fit_polynomial(t, _circle(t), 3)[3] < 1e6


def test_normal_equation_rhs_is_sum_r_t_power():
    t = np.array([0.0, 0.5, 1.0]); r = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    _, b = P.normal_equations(t, r, 2)
    assert np.allclose(b[:, 0], [9.0, 0.5 * 3 + 5, 0.25 * 3 + 5])


def test_predictors_on_a_circle():
    t = 2.0 + 0.01 * np.arange(40)
    tq = t[-1] + 0.01 * np.arange(1, 201)               # 2 s ahead
    truth = _circle(tq)
    err = {k: np.linalg.norm(P.predict(k, t, _circle(t), tq, K=5).xy - truth, axis=1).max()
           for k in ('hold', 'poly', 'circle')}
    assert err['circle'] < 1e-9
    assert err['poly'] < 0.5 and err['hold'] > 1.0
    # a straight line: the circle fit falls back to a line, exactly
    line = np.column_stack([0.3 * t, 1.0 - 0.2 * t])
    p = P.predict('circle', t, line, tq)
    assert p.code == P.PREDICTOR_CODES['circle_line_fallback']
    assert np.allclose(p.xy, np.column_stack([0.3 * tq, 1.0 - 0.2 * tq]), atol=1e-9)


def test_cf_detection_hysteresis_and_degradation():
    cfg = NmpcConfig(cf_timeout=0.05, cf_clear_count=3, max_prediction_horizon=1.0, predictor='circle')
    tr = ReferenceTracker(cfg)
    h = 0.01
    horizon = lambda t: t + h * np.arange(1, 21)  # noqa: E731
    for k in range(100):
        t = k * h
        tr.on_pose(t, _circle(t)[0])
        tr.on_preview(horizon(t), _circle(horizon(t)))
        R, lam, info = tr.horizon(t, horizon(t))
        assert lam == 0.0 and not info.cf
    assert np.allclose(R, _circle(horizon(t)), atol=1e-12)
    t_last = t
    # link down: CF once older than the timeout
    seen_cf = None
    for k in range(100, 250):
        t = k * h
        R, lam, info = tr.horizon(t, horizon(t))
        if info.cf and seen_cf is None:
            seen_cf = t
    assert seen_cf == pytest.approx(t_last + 0.06)
    assert lam == 1.0 and info.predictor == P.PREDICTOR_CODES['circle'] and info.degraded
    assert np.max(np.linalg.norm(R - _circle(horizon(t)), axis=1)) < 1e-6
    # back: CF cleared only after cf_clear_count fresh messages
    flags = []
    for k in range(250, 255):
        t = k * h
        tr.on_pose(t, _circle(t)[0])
        flags.append(tr.horizon(t, horizon(t))[2].cf)
    assert flags == [True, True, False, False, False]
    assert tr.cf_events == 1


def test_obstacle_tracker_extrapolates_with_a_growing_margin():
    cfg = NmpcConfig(obstacle_timeout=0.05, obstacle_margin_rate=0.2)
    ot = ObstacleTracker(cfg)
    assert ot.current(0.0).shape == (0, 5)
    ot.update(1.0, [[0.0, 0.0, 0.4, 0.0, 0.1]])
    assert np.allclose(ot.current(1.02), [[0.008, 0.0, 0.4, 0.0, 0.1]])
    assert np.allclose(ot.current(1.55), [[0.22, 0.0, 0.4, 0.0, 0.1 + 0.2 * 0.5]])
    assert not ot.update(1.1, [[0.0, 0.0, math.nan, 0.0, 0.1]])
    assert not ot.update(1.1, [[0.0, 0.0, 0.1]])
    assert ot.rejected == {'bad_shape': 1, 'non_finite': 1}


# ------------------------------------------------------------------ model-selecting predictor
from virtual_leader import trajectories as tj  # noqa: E402

H = 0.01
T_HIST = 3.0 + H * np.arange(600)                      # 6 s of history at 100 Hz
TQ = T_HIST[-1] + H * np.arange(1, 301)                # 3 s ahead
FAMILIES = {
    'line': (lambda t: np.column_stack([0.3 + 0.2 * t, -0.1 * t]), ('cv',)),
    'parabola': (lambda t: np.column_stack([0.3 + 0.2 * t, 0.05 * t ** 2 - 0.4 * t]), ('ca',)),
    'circle': (lambda t: tj.circle(center=(0.2, -0.1), radius=0.9, omega=0.8, phase=0.3).position(t),
               ('circle',)),
    'ellipse': (lambda t: tj.ellipse(center=(0.1, 0.2), a=1.1, b=0.7, omega=0.6, rotation=0.4).position(t),
                ('harmonic', 'conic')),
    'lissajous': (lambda t: tj.lissajous(center=(0.9, 0.0), amplitude=(0.3, 0.4), omega=(0.4, 0.6),
                                         phase=(0.0, 0.5)).position(t),
                  ('lissajous', 'fourier1', 'fourier2')),
    'figure_eight': (lambda t: tj.figure_eight(center=(1.1, 0.0), amplitude=(0.4, 0.3), omega=0.5).position(t),
                     ('lissajous', 'fourier1', 'fourier2')),
}
OWN = {'cv': ['line'], 'ca': ['line', 'parabola'], 'circle': ['circle', 'line'],   # (line fallback)
       'conic': ['circle', 'ellipse'], 'harmonic': ['circle', 'ellipse'],
       'lissajous': ['lissajous', 'figure_eight'],
       'fourier': ['circle', 'ellipse', 'lissajous', 'figure_eight']}


def _err(kind, fam, t=T_HIST, tq=TQ, noise=0.0, seed=0):
    f = FAMILIES[fam][0]
    r = f(t) + np.random.default_rng(seed).normal(0.0, noise, (len(t), 2))
    m = P.fit_model(kind, t, r)
    return np.linalg.norm(m.xy(tq) - f(tq), axis=1), m


@pytest.mark.parametrize('kind', list(OWN))
def test_each_model_is_exact_on_its_family_and_bounded_elsewhere(kind):
    for fam in FAMILIES:
        e, m = _err(kind, fam)
        assert np.all(np.isfinite(e))
        if fam in OWN[kind]:
            # exact up to rounding (the Fourier / harmonic fits: up to their frequency search, measured 5e-6 m)
            exact = 2e-5 if kind in ('fourier', 'harmonic', 'lissajous') else 1e-6
            assert e.max() < exact, (kind, fam, e.max())
        else:
            assert 1e-4 < e.max() < 50.0, (kind, fam, e.max())   # wrong model: off, but finite


@pytest.mark.parametrize('fam', list(FAMILIES))
def test_selection_picks_the_family_and_predicts_3_s(fam):
    e, m = _err('auto', fam)
    assert m.name in FAMILIES[fam][1], (fam, m.name, m.scores)
    assert e.max() < 1e-5
    assert np.all(m.bound(TQ) < 1e-3)                  # exact fit: a tight bound
    assert min(m.scores.values()) == m.scores[m.name] or \
        m.scores[m.name] <= 1.15 * min(m.scores.values()) + 1e-6


@pytest.mark.parametrize('fam', ['circle', 'ellipse', 'lissajous', 'figure_eight'])
def test_selection_with_2_mm_noise(fam):
    """2 mm pose noise on every sample: the right family (or an equivalent exact one), a few mm
    after 2 s and 3 s, and the trust bound above the actual error."""
    for seed in range(3):
        e, m = _err('auto', fam, noise=0.002, seed=seed)
        assert m.name in ('circle', 'harmonic', 'conic', 'lissajous', 'fourier1', 'fourier2'), \
            (fam, m.name, m.scores)
        assert e[199] < 0.010 and e.max() < 0.020, (fam, seed, e[199], e.max())
        assert np.all(m.bound(TQ) >= e), (fam, seed)


def test_error_growth_orders():
    # a degree-k polynomial misses the Taylor term of degree k + 1; the periodic models drift in phase
    assert [P.error_growth(n) for n in ('cv', 'ca', 'circle', 'harmonic', 'conic', 'lissajous', 'fourier1',
                                        'fourier2')] == [2, 3, 1, 1, 1, 1, 1, 1]
    assert P.error_growth('poly', K=5) == 6 and P.error_growth('poly', K=3) == 4


T_SHORT = H * np.arange(241)     # 2.4 s: an outage early in a run (1.5 s of poses + the 0.4 s preview)
TQ_SHORT = T_SHORT[-1] + np.array([1.0, 2.0, 3.0])
SHORT = {'figure_eight': tj.figure_eight(center=(1.1, 0.0), amplitude=(0.4, 0.3), omega=0.7),
         'lissajous': tj.lissajous(center=(1.1, 0.0), amplitude=(0.35, 0.4), omega=(1.2, 0.8), phase=(0.3, 1.0)),
         'ellipse': tj.ellipse(a=1.2, b=0.9, omega=0.6, phase=1.0),
         'circle': tj.circle(radius=1.1, omega=0.6, phase=0.5)}


@pytest.mark.parametrize('fam', list(SHORT))
def test_short_history_selects_by_the_extrapolated_error(fam):
    """2.4 s of exact history: ranked by the held-out error alone, the paper's polynomial won on
    the figure-eight and the Lissajous curve (it matches the 0.6 s holdout and is 1.5 m / 0.44 m off
    3 s later, measured); ranked by that error extrapolated to a 2 s lead with each model's growth
    order, a periodic model wins and is exact."""
    tr = SHORT[fam]
    m = P.select_model(T_SHORT, tr.position(T_SHORT))
    assert m.growth == 1 and m.name in ('circle', 'harmonic', 'conic', 'lissajous', 'fourier1', 'fourier2'), \
        (m.name, m.lead_scores)
    e = np.linalg.norm(m.xy(TQ_SHORT) - tr.position(TQ_SHORT), axis=1)
    assert e.max() < 2e-5, e          # the Fourier fit's frequency search: measured 5e-6 m on 6 s
    assert np.all(m.bound(TQ_SHORT) < 1e-3)


@pytest.mark.parametrize('fam,at_2s', [('figure_eight', 0.04), ('circle', 0.01), ('ellipse', 0.05)])
def test_short_history_with_2_mm_noise(fam, at_2s):
    """2.4 s of history with 2 mm noise (4 draws): a periodic model, never a polynomial; the error
    2 s ahead measured 22 mm (figure-eight), 4 mm (circle) and 25 mm (ellipse: 314 mm while the
    harmonic fit searched only rates with a quarter period over the 2.4 s, above the ellipse's
    0.6 rad/s; 561 mm with the constant-acceleration model chosen before that). Limits about 2x
    the measured values."""
    tr = SHORT[fam]
    for seed in range(4):
        r = tr.position(T_SHORT) + np.random.default_rng(seed).normal(0.0, 0.002, (len(T_SHORT), 2))
        m = P.select_model(T_SHORT, r)
        assert m.growth == 1, (seed, m.name, m.lead_scores)
        e = np.linalg.norm(m.xy(TQ_SHORT) - tr.position(TQ_SHORT), axis=1)
        assert e[1] < at_2s, (seed, m.name, e)


def test_harmonic_fit_shares_one_rate():
    tr = tj.ellipse(center=(0.2, -0.1), a=1.0, b=0.6, omega=0.9, rotation=1.1)
    m = P.fit_model('harmonic', T_HIST, tr.position(T_HIST))
    assert m.name == 'harmonic' and m.code == P.PREDICTOR_CODES['harmonic']
    assert np.linalg.norm(m.xy(TQ) - tr.position(TQ), axis=1).max() < 2e-5
    # a 2:3 Lissajous curve has two rates: one shared rate cannot follow it
    liss = FAMILIES['lissajous'][0]
    m = P.fit_model('harmonic', T_HIST, liss(T_HIST))
    assert np.linalg.norm(m.xy(TQ) - liss(TQ), axis=1).max() > 0.01


def test_harmonic_finds_a_slow_ellipse_on_a_short_arc():
    """0.32 rad/s over 2.6 s (0.83 rad of the ellipse, exact samples): the shared rate is searched
    down to an eighth of a period over the span; with the per-axis quarter period (0.60 rad/s and
    up) the fit was 483 mm off 2 s later (measured)."""
    tr = tj.ellipse(a=1.2, b=0.9, omega=0.32, phase=1.0)
    t = H * np.arange(261)
    tq = t[-1] + np.array([2.0, 3.0])
    m = P.fit_model('harmonic', t, tr.position(t))
    assert m.name == 'harmonic'
    assert np.linalg.norm(m.xy(tq) - tr.position(tq), axis=1).max() < 2e-5


def test_lissajous_fit_shares_one_fundamental():
    """``lissajous``: x at p w0, y at q w0 with one w0. Exact on a 2 : 3 Lissajous curve and a
    figure-eight; not applicable to an ellipse (1 : 1, that is ``harmonic``: hold fallback)."""
    for fam in ('lissajous', 'figure_eight'):
        e, m = _err('lissajous', fam)
        assert m.name == 'lissajous' and m.code == P.PREDICTOR_CODES['lissajous'], m.name
        assert e.max() < 2e-5, (fam, e.max())
    _, m = _err('lissajous', 'ellipse')
    assert m.name == 'hold'


def test_lissajous_fast_axis_fixes_the_slow_axis_rate_under_noise():
    """A figure-eight at 0.9 rad/s with 3.1 s of history (x covers 0.44 of its period, y 0.89) and
    2 mm noise, 8 draws: the per-axis rate of x is loose and ``fourier1`` (a rate per axis) was up
    to 34 mm off 2 s later (the error the open-loop table showed, 29.7 mm); with the rate from both
    axes ``lissajous`` measured at most 3.4 / 3.9 mm at 2 / 3 s. Limit 10 mm."""
    tr = tj.figure_eight(center=(1.1, 0.0), amplitude=(0.45, 0.3), omega=0.9)
    t = H * np.arange(311)
    tq = t[-1] + np.array([2.0, 3.0])
    for seed in range(8):
        r = tr.position(t) + np.random.default_rng(seed).normal(0.0, 0.002, (len(t), 2))
        m = P.fit_model('lissajous', t, r)
        assert m.name == 'lissajous'
        assert np.linalg.norm(m.xy(tq) - tr.position(tq), axis=1).max() < 0.01, seed


def test_lissajous_with_the_slow_axis_below_the_searched_rates():
    """A figure-eight at 0.5 rad/s with 1.9 s of history: x covers 0.95 rad, less than the quarter
    period the per-axis search needs (``fourier1`` measured 169 mm off at 2 s, exact samples); the
    rate from y alone, the ratio 1 : 2 by the least residual: exact, and with 1 mm noise (4 draws,
    measured at most 4.1 mm at 2 s) under 10 mm; ``auto`` picks it."""
    tr = tj.figure_eight(center=(1.1, 0.0), amplitude=(0.4, 0.3), omega=0.5)
    t = H * np.arange(191)
    tq = t[-1] + np.array([2.0, 3.0])
    m = P.fit_model('lissajous', t, tr.position(t))
    assert np.linalg.norm(m.xy(tq) - tr.position(tq), axis=1).max() < 2e-5
    per_axis = P.fit_model('fourier1', t, tr.position(t))
    assert np.linalg.norm(per_axis.xy(tq) - tr.position(tq), axis=1).max() > 0.05
    for seed in range(4):
        r = tr.position(t) + np.random.default_rng(seed).normal(0.0, 0.001, (len(t), 2))
        m = P.select_model(t, r)
        assert m.name == 'lissajous', (seed, m.lead_scores)
        assert np.linalg.norm(m.xy(tq[:1]) - tr.position(tq[:1]), axis=1).max() < 0.01, seed


def test_huber_weights_ignore_a_glitch():
    f = FAMILIES['ellipse'][0]
    r = f(T_HIST)
    r[450] += [0.5, -0.3]                              # one wild pose
    for kind in ('conic', 'fourier', 'auto'):
        m = P.fit_model(kind, T_HIST, r)
        assert np.linalg.norm(m.xy(TQ) - f(TQ), axis=1).max() < 0.01, kind


def test_too_little_history_falls_back_and_stays_finite():
    t = np.array([0.0, 0.01, 0.02])
    r = np.array([[0.0, 0.0], [0.01, 0.0], [0.02, 0.0]])
    m = P.select_model(t, r)
    assert m.name == 'cv' and np.allclose(m.xy([1.0]), [[1.0, 0.0]])
    assert np.all(np.isnan(m.bound([1.0])))
    assert np.allclose(P.fit_model('auto', t[:1], r[:1]).xy([5.0]), r[:1])   # one sample: held


def _feed(tr, f, k0, k1, with_preview=True):
    for k in range(k0, k1):
        t = k * H
        tr.on_pose(t, f(np.array([t]))[0])
        if with_preview:
            tp = t + H * np.arange(1, 21)
            tr.on_preview(tp, f(tp))
        tr.horizon(t, t + H * np.arange(1, 21))


def test_tracker_uses_the_last_preview_first_then_the_prediction():
    f = FAMILIES['figure_eight'][0]
    tr = ReferenceTracker(NmpcConfig(predictor='hold'))     # a poor predictor: the preview must show
    _feed(tr, f, 0, 300)
    t_last = 2.99
    t = t_last + 0.1                                        # in CF, 0.1 s after the last message
    times = t + H * np.arange(1, 21)
    R, lam, info = tr.horizon(t, times)
    assert info.cf and lam == 1.0
    inside = times <= t_last + 0.2 + 1e-9
    assert np.allclose(R[inside], f(times[inside]), atol=1e-12)
    assert info.predictor == P.PREDICTOR_CODES['hold']
    # beyond the preview: the predictor, shifted to meet the preview's end continuously
    assert np.linalg.norm(R[inside][-1] - R[~inside][0]) < 0.02


def test_tracker_auto_bridges_a_long_outage_and_brakes_on_the_trust_bound():
    cfg = NmpcConfig(predictor='auto', prediction_trust_max=0.05)
    f = FAMILIES['ellipse'][0]
    tr = ReferenceTracker(cfg)
    _feed(tr, f, 0, 800)
    for k in range(800, 1400):                             # 6 s outage: exact model, tight bound
        t = k * H
        R, lam, info = tr.horizon(t, t + H * np.arange(1, 21))
        assert not info.degraded, (t, info)
    assert np.max(np.linalg.norm(R - f(t + H * np.arange(1, 21)), axis=1)) < 1e-5
    assert info.predictor == P.PREDICTOR_CODES['conic'] and info.bound < 1e-3
    # a random walk: no model extrapolates it, the bound grows past prediction_trust_max -> brake
    rng = np.random.default_rng(1)
    walk = np.cumsum(rng.normal(0.0, 0.01, (800, 2)), axis=0)
    tr = ReferenceTracker(cfg)
    for k in range(800):
        tr.on_pose(k * H, walk[k])
    deg = [tr.horizon(k * H, k * H + H * np.arange(1, 21))[2] for k in range(800, 1100)]
    first = next(i for i, d in enumerate(deg) if d.degraded)
    assert deg[first].bound > 0.05 and first * H < cfg.max_prediction_horizon


@pytest.mark.parametrize('rejoin', [False, True])
def test_fit_ahead_gives_the_reference_of_the_synchronous_fit(rejoin):
    """ReferenceTracker(background=True) (the node's): the outage's auto fit starts on the worker
    when the CF is declared, is only waited for when the horizon first reaches past the preview,
    and every reference (and info) through two outages, the link's return and the rejoin is the
    one of the synchronous tracker, bit for bit."""
    cfg = NmpcConfig(predictor='auto', cf_timeout=0.05, cf_clear_count=3, rejoin=rejoin)
    h = 0.01
    horizon = lambda t: t + h * np.arange(1, 21)  # noqa: E731
    preview = lambda t: t + h * np.arange(1, 41)  # noqa: E731
    sync, ahead = ReferenceTracker(cfg), ReferenceTracker(cfg, background=True)
    rng = np.random.default_rng(5)
    outages = ((2.0, 3.5), (5.0, 6.2))
    started_at = None
    try:
        for k in range(800):
            t = k * h
            if not any(a <= t < b for a, b in outages):
                xy = _circle(t)[0] + rng.normal(scale=0.001, size=2)
                for tr in (sync, ahead):
                    tr.on_pose(t, xy)
                    tr.on_preview(preview(t), _circle(preview(t)))
            ee = (_circle(t)[0] + 0.05, np.array([0.0, 1.0]))
            a = sync.horizon(t, horizon(t), ee=ee)
            b = ahead.horizon(t, horizon(t), ee=ee)
            if ahead._ahead is not None and started_at is None:
                started_at = t
                assert b[2].cf and b[2].predictor == P.PREDICTOR_CODES['preview']   # still on the preview
            assert a[0].tobytes() == b[0].tobytes(), t
            assert a[1] == b[1] and a[2][:3] == b[2][:3] and a[2].degraded == b[2].degraded, t
            assert a[2].bound == b[2].bound or (math.isnan(a[2].bound) and math.isnan(b[2].bound)), t
        assert sync.cf_events == ahead.cf_events == 2
        assert ahead.fits_ahead == 2 and sync.fits_ahead == 0     # each outage's fit came from the worker
        assert started_at == pytest.approx(outages[0][0] - h + 0.06)      # at the CF declaration
    finally:
        ahead.close()
