"""The along-track Kalman filter: model functions, scale estimation, gating."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from rail_localization.fusion import AlongTrackFilter, process_noise, transition
from rail_localization.odometry import dead_reckon


@dataclass(frozen=True)
class Params:
    random_walk: float = 1e-3
    scale_random_walk: float = 1e-5
    scale_sigma: float = 0.01
    gate_probability: float = 0.999


def test_predict_matches_transition_and_process_noise():
    p = Params()
    f = AlongTrackFilter(p, length=1e4)
    f.initialise(100.0, 0.1)
    f.c = 1.002
    P = f.P.copy()
    x = np.array([f.s, f.c])
    for d in (0.05, -0.03, 0.0, 0.4):
        f.predict(d)
        F, Q = transition(d), process_noise(d, p)
        x = F @ x
        P = F @ P @ F.T + Q
        np.testing.assert_allclose([f.s, f.c], x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(f.P, P, rtol=1e-12, atol=1e-18)
    # vectorised forms for the smoother
    assert transition(np.zeros(5)).shape == (5, 2, 2)
    assert process_noise(np.array([1.0, -2.0]), p)[1, 0, 0] == pytest.approx(2e-6)


def simulate(scale_error: float, fix_every: float, *, fuse: bool, seed: int = 1):
    """Drive 2 km; encoder reads (1 - scale_error) of the truth; exact-ish fixes."""
    rng = np.random.default_rng(seed)
    d_true = np.full(20000, 0.1)
    d_meas = d_true / (1.0 + scale_error)
    s_true = 5.0 + np.cumsum(d_true)
    f = AlongTrackFilter(Params(), length=1e5)
    f.initialise(5.0, 0.02)
    sigma_fix = 0.02
    next_fix = fix_every
    last_fix_index = -1
    var_hist = []
    for k, d in enumerate(d_meas):
        f.predict(float(d))
        if s_true[k] >= next_fix and s_true[k] < 1500.0:
            out = f.update(s_true[k] + rng.normal(0, sigma_fix), sigma_fix**2, apply=fuse)
            assert out.accepted, out.reason
            next_fix += fix_every
            last_fix_index = k
        var_hist.append(f.s_variance)
    return f, s_true, np.array(var_hist), last_fix_index


def test_scale_error_is_estimated_and_error_after_last_fix_shrinks():
    eps = 0.005
    f, s_true, var, last = simulate(eps, 100.0, fuse=True)
    assert f.c == pytest.approx(1.0 + eps, abs=2e-4)
    assert np.sqrt(f.P[1, 1]) < 5e-4  # prior 1e-2; 500 m of scale random walk since the last fix
    err_fused = abs(f.s - s_true[-1])
    f0, _, _, _ = simulate(eps, 100.0, fuse=False)
    err_dr = abs(f0.s - s_true[-1])
    assert err_dr == pytest.approx(eps / (1 + eps) * (s_true[-1] - 5.0), rel=1e-3)
    assert err_fused < 0.1 * err_dr
    # the error after the last fix stays within the filter's own 3σ
    assert err_fused < 3 * np.sqrt(f.s_variance)
    # variance grows between fixes and drops at them
    assert np.all(np.diff(var[last + 1 :]) > 0)
    assert var[last] < var[last - 1]


def test_fix_10m_off_is_rejected_and_not_applied():
    f = AlongTrackFilter(Params(), length=1e4)
    f.initialise(100.0, 0.05)
    for _ in range(500):
        f.predict(0.1)  # 50 m
    s_before, P_before = f.s, f.P.copy()
    out = f.update(f.s + 10.0, 0.02**2)
    assert not out.accepted and out.innovation == pytest.approx(10.0)
    assert out.nis > f.gate
    assert f.s == s_before
    np.testing.assert_array_equal(f.P, P_before)
    ok = f.update(f.s + 0.3, 0.02**2)
    assert ok.accepted and f.s == pytest.approx(s_before + 0.3, abs=0.05)
    assert f.s_variance < P_before[0, 0]


def test_filter_clamps_at_ends_and_matches_dead_reckon():
    f = AlongTrackFilter(Params(), length=50.0, s_min=1.0)
    f.initialise(10.0, 0.1)
    d = np.array([10.0, 20.0, 20.0, -5.0, -100.0, 3.0])
    ours = []
    for x in d:
        f.predict(float(x))
        ours.append((f.s, f.at_end))
    s, at_end = dead_reckon(10.0, d, 50.0, s_min=1.0)
    np.testing.assert_array_equal([o[0] for o in ours], s)
    np.testing.assert_array_equal([o[1] for o in ours], at_end)
    assert at_end[2] and at_end[4] and not at_end[5]


def test_covariance_stays_psd_through_many_fixes():
    rng = np.random.default_rng(11)
    f = AlongTrackFilter(Params(), length=1e5)
    f.initialise(0.0, 1.0)
    for k in range(5000):
        f.predict(float(rng.uniform(-0.05, 0.2)))
        if k % 50 == 0:
            f.update(f.s + rng.normal(0, 0.01), 1e-8)
        P = f.P
        assert P[0, 0] >= 0 and P[1, 1] >= 0 and P[0, 0] * P[1, 1] >= P[0, 1] ** 2 - 1e-30


def test_reacquirer_fits_fixes_that_agree_and_refuses_those_that_do_not():
    from rail_localization.fusion import Reacquirer
    from rail_localization.pipeline import PipelineConfig

    cfg = PipelineConfig()
    rq = Reacquirer(cfg, after=3)
    # true s = 100 + 1.1 m per measured metre; fixes σ 2 cm at m = 300, 600, 900 m
    rng = np.random.default_rng(2)
    m = np.array([300.0, 600.0, 900.0])
    s_obs = 100.0 + 1.1 * m + rng.normal(0.0, 0.02, 3)
    assert rq.offer(m[0], s_obs[0], 4e-4, 1.0) is None
    assert rq.offer(m[1], s_obs[1], 4e-4, 1.0) is None
    got = rq.offer(m[2], s_obs[2], 4e-4, 1.0)
    assert got is not None and got.count == 3
    assert got.c == pytest.approx(1.1, abs=1e-4) and got.s == pytest.approx(1090.0, abs=0.05)
    assert got.P[0, 0] > 0 and got.P[1, 1] > 0
    # three fixes that do not lie on one line (one 5 m off): no re-acquisition
    rq = Reacquirer(cfg, after=3)
    for mi, si in zip(m, [430.0, 765.0, 1090.0], strict=True):
        assert rq.offer(mi, si, 4e-4, 1.0) is None
    # within a few metres of travel only s is fitted, the scale kept
    rq = Reacquirer(cfg, after=3)
    for mi in (10.0, 11.0, 12.0):
        got = rq.offer(mi, 50.0 + 1.02 * mi, 4e-4, 1.02)
    assert got is not None and got.c == 1.02 and got.s == pytest.approx(50.0 + 1.02 * 12.0)
