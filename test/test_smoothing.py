"""Offline methods on synthetic recordings with known truth (no ROS)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rail_localization import smoothing as sm
from rail_localization.fusion import AlongTrackFilter
from rail_localization.pipeline import FixRecord, PipelineConfig, Recording

LENGTH = 1000.0
SIGMA_FIX = 0.02


@dataclass(frozen=True)
class _Line:
    length: float = LENGTH


TRACK = _Line()


def _recording(
    s0: float, d: np.ndarray, fixes: list[tuple[int, float]], *, var: float = SIGMA_FIX**2
):
    stamps = 10_000_000 * np.arange(1, len(d) + 1)  # ns
    recs = [
        FixRecord(
            stamp_ns=int(stamps[i - 1]) if i > 0 else 0,
            index=int(i),
            s_obs=float(s),
            variance=float(var),
            source="landmark",
            accepted=True,
            landmark_id=f"T{k}",
        )
        for k, (i, s) in enumerate(fixes)
    ]
    return Recording(
        s0=float(s0),
        init_stamp_ns=0,
        stamps_ns=stamps,
        increments=np.asarray(d, float),
        fixes=recs,
        s0_variance=float(var),
    )


def _profile(legs: list[tuple[float, float]], step: float = 0.02) -> np.ndarray:
    """True track distance at each state: straight legs (from, to) at ``step`` m per sample."""
    parts = [np.array([legs[0][0]])]
    for a, b in legs:
        n = max(1, round(abs(b - a) / step))
        parts.append(np.linspace(a, b, n + 1)[1:])
    return np.concatenate(parts)


def _run(
    truth: np.ndarray,
    *,
    scale: float,
    landmarks: tuple[float, ...],
    rng: np.random.Generator,
    walk: float = 0.0,
    fix_sigma: float = 0.0,
):
    """Measured increments of a wheel whose true increment is ``scale × measured`` (+ walk)."""
    dtrue = np.diff(truth)
    d = dtrue / scale + walk * np.sqrt(np.abs(dtrue)) * rng.standard_normal(len(dtrue))
    fixes = []
    for j in range(1, len(truth)):  # a landmark is seen when the wheel crosses it
        for lm in landmarks:
            if (truth[j - 1] - lm) * (truth[j] - lm) < 0 or truth[j] == lm != truth[j - 1]:
                fixes.append((j, truth[j] + fix_sigma * rng.standard_normal()))
    return _recording(truth[0], d, fixes, var=max(fix_sigma, 1e-3) ** 2)


def _literal_eq13(rec) -> np.ndarray:
    """The paper's one-direction equation as printed: prop = d_err / ds, enc += enc·prop."""
    d = np.asarray(rec.increments)
    idx, s = sm.anchors(rec)
    out = np.empty(len(d))
    prop = 0.0
    for k in range(len(idx)):
        a = int(idx[k])
        b = int(idx[k + 1]) if k + 1 < len(idx) else len(d)
        seg = d[a:b]
        if k + 1 < len(idx):
            ds = seg.sum()
            prop = (s[k + 1] - s[k] - ds) / ds
        out[a:b] = s[k] + np.cumsum(seg * (1 + prop))
    return out


def _rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(e))))


# ---------------------------------------------------------------- paper smoothing


def test_dead_reckoning_is_the_cumulative_sum_clamped_at_the_ends():
    rec = _recording(995.0, np.full(10, 1.0), [])
    s = sm.dead_reckoning(rec, TRACK)
    np.testing.assert_allclose(s[:5], [996, 997, 998, 999, 1000])
    assert np.all(s[5:] == LENGTH)


def test_paper_smoothing_recovers_a_known_scale_error():
    truth = _profile([(10.0, 400.0)])
    rec = _run(truth, scale=1.02, landmarks=(60.0, 160.0, 250.0), rng=np.random.default_rng(0))
    assert len(rec.fixes) == 3
    dr = sm.dead_reckoning(rec, TRACK)
    smoothed = sm.paper_smoothing(rec, TRACK)
    assert np.abs(dr - truth[1:]).max() > 7.0  # 2 % of 390 m
    # noise-free: every interval (and the extrapolation after the last fix) is exact
    np.testing.assert_allclose(smoothed, truth[1:], atol=1e-8)
    _, scale = sm.paper_increments(np.asarray(rec.increments[:100]), 0.0, 2.0)
    assert scale == pytest.approx(1.02)


def test_paper_smoothing_hits_every_fix_and_ignores_rejected_fixes():
    rng = np.random.default_rng(3)
    truth = _profile([(0.0, 300.0)])
    rec = _run(truth, scale=0.99, landmarks=(50, 120, 200), rng=rng, walk=1e-3, fix_sigma=0.02)
    fixes = [*rec.fixes]
    bad = FixRecord(
        stamp_ns=1_000_000_000,
        index=fixes[1].index - 500,
        s_obs=0.0,
        variance=1e-4,
        source="landmark",
        accepted=False,
        landmark_id="X",
    )
    rec2 = Recording(
        s0=rec.s0,
        init_stamp_ns=0,
        stamps_ns=rec.stamps_ns,
        increments=rec.increments,
        fixes=[*fixes, bad],
    )
    s = sm.paper_smoothing(rec2, TRACK)
    np.testing.assert_allclose(s, sm.paper_smoothing(rec, TRACK))
    for f in fixes:
        assert s[f.index - 1] == pytest.approx(f.s_obs, abs=1e-9)


def test_forward_and_back_run_is_right_where_the_one_direction_equation_fails():
    """Forward past the last landmark, stop, reverse: that landmark is seen on both passes.

    Between its two sightings the net encoder displacement is ~0 (noise only), so eq. 13's
    prop = d_err / ds divides noise by noise; rescaling travelled distance stays right.
    """
    rng = np.random.default_rng(11)
    truth = _profile([(5.0, 230.0), (230.0, 230.0), (230.0, 20.0)])
    rec = _run(
        truth, scale=1.01, landmarks=(60.0, 130.0, 200.0), rng=rng, walk=2e-4, fix_sigma=0.01
    )
    idx = [f.index for f in rec.fixes]
    assert len(idx) == 6  # every landmark on both passes
    literal = _literal_eq13(rec)
    fixed = sm.paper_smoothing(rec, TRACK)
    dr = sm.dead_reckoning(rec, TRACK)
    err_literal = np.abs(literal - truth[1:]).max()
    err_fixed = np.abs(fixed - truth[1:]).max()
    err_dr = np.abs(dr - truth[1:]).max()
    assert err_literal > 5.0  # turnaround misplaced by metres
    assert err_fixed < 0.05
    assert err_fixed < err_dr / 20
    # the turnaround itself, where the two methods differ most
    top = int(np.argmax(truth[1:]))
    assert fixed[top] == pytest.approx(230.0, abs=0.05)
    for f in rec.fixes:  # both still hit every fix
        assert fixed[f.index - 1] == pytest.approx(f.s_obs, abs=1e-9)
        assert literal[f.index - 1] == pytest.approx(f.s_obs, abs=1e-6)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(-0.05, 0.05), min_size=1, max_size=40),
    st.floats(-2.0, 2.0),
    st.floats(0.9, 1.1),
)
def test_paper_increments_always_hit_the_fix_and_reduce_to_eq14_one_way(inc, target, base):
    d = np.asarray(inc)
    out, scale = sm.paper_increments(d, 3.0, 3.0 + target, base_scale=base)
    travel = np.abs(d).sum()
    if travel > 1e-9:
        assert out.sum() == pytest.approx(target, abs=1e-9)
        assert scale == pytest.approx(np.abs(out).sum() / travel)
    else:
        assert scale == base
    one_way = np.abs(d) + 1e-3
    out1, s1 = sm.paper_increments(one_way, 0.0, 0.5, base_scale=base)
    prop = (0.5 - one_way.sum()) / one_way.sum()  # eq. 13
    np.testing.assert_allclose(out1, one_way + one_way * prop, rtol=1e-9, atol=1e-15)  # eq. 14
    assert s1 == pytest.approx(1 + prop)


def test_no_travel_between_fixes_is_a_jump_not_a_division_by_zero():
    d = np.concatenate([np.full(100, 0.1), np.zeros(50), np.full(100, 0.1)])
    rec = _recording(0.0, d, [(100, 10.0), (125, 10.3), (150, 10.3), (150, 10.5)])
    s = sm.paper_smoothing(rec, TRACK)
    assert np.all(np.isfinite(s))
    assert s[99] == pytest.approx(10.0)
    assert s[124] == pytest.approx(10.0)  # stationary: held until the next anchor
    assert s[149] == pytest.approx(10.3)
    assert s[150] == pytest.approx(10.4 + 0.1)  # same-state fixes averaged (10.4), then on
    assert s[-1] == pytest.approx(20.4)


# ---------------------------------------------------------------- calibration


def test_calibration_scale_from_a_short_run_and_its_place_between_the_others():
    rng = np.random.default_rng(5)
    cal_truth = _profile([(0.0, 40.0)])
    cal = _run(cal_truth, scale=1.015, landmarks=(), rng=rng, walk=2e-4)
    cal = _recording(0.0, np.asarray(cal.increments), [(len(cal.increments), 40.0)])
    scale = sm.calibration_scale(cal)
    assert scale == pytest.approx(1.015, abs=5e-4)
    truth = _profile([(0.0, 500.0), (500.0, 100.0)])
    rec = _run(
        truth, scale=1.015, landmarks=(100, 200, 300, 400), rng=rng, walk=1e-3, fix_sigma=0.01
    )
    e_dr = _rms(sm.dead_reckoning(rec, TRACK) - truth[1:])
    e_cal = _rms(sm.calibrated(rec, TRACK, scale) - truth[1:])
    e_sm = _rms(sm.paper_smoothing(rec, TRACK) - truth[1:])
    assert e_sm < e_cal < e_dr
    assert sm.calibration_scale(rec, first_two=True) == pytest.approx(1.015, abs=2e-3)


def test_calibration_refuses_unobservable_scales():
    d = np.full(100, 0.1)
    with pytest.raises(sm.SmoothingError, match="two global observations"):
        sm.calibration_scale(_recording(0.0, d, []))
    back = np.concatenate([d, -d])
    with pytest.raises(sm.SmoothingError, match="not observable"):
        sm.calibration_scale(_recording(0.0, back, [(200, 0.01)]))


# ---------------------------------------------------------------- RTS


CONFIG = PipelineConfig(random_walk=1e-3, scale_random_walk=1e-5, scale_sigma=0.02)


def _noisy_case(seed: int):
    rng = np.random.default_rng(seed)
    truth = _profile([(2.0, 420.0), (420.0, 420.0), (420.0, 30.0)], step=0.01)
    landmarks = tuple(np.sort(rng.uniform(20.0, 400.0, 5)))
    scale = 1.0 + 0.02 * rng.uniform(-1, 1)
    rec = _run(truth, scale=scale, landmarks=landmarks, rng=rng, walk=1e-3, fix_sigma=SIGMA_FIX)
    rec = Recording(
        s0=rec.s0 + SIGMA_FIX * rng.standard_normal(),
        init_stamp_ns=0,
        stamps_ns=rec.stamps_ns,
        increments=rec.increments,
        fixes=rec.fixes,
        s0_variance=SIGMA_FIX**2,
    )
    return truth, rec


def test_forward_pass_is_the_live_filter():
    _, rec = _noisy_case(1)
    fw, _ = sm.rts_pass(rec, TRACK, CONFIG)
    live = AlongTrackFilter(CONFIG, length=LENGTH)
    live.initialise(rec.s0, float(np.sqrt(sm.init_variance(rec, CONFIG))))
    by_index = {f.index: f for f in rec.fixes}
    s, var = [], []
    for i, d in enumerate(np.asarray(rec.increments)):
        live.predict(float(d))
        f = by_index.get(i + 1)
        if f is not None:
            assert live.update(f.s_obs, f.variance).accepted
        s.append(live.s)
        var.append(live.s_variance)
    np.testing.assert_allclose(fw.s, s, atol=1e-9)
    np.testing.assert_allclose(fw.variance, var, rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("seed", range(6))
def test_rts_beats_or_matches_the_paper_smoothing(seed):
    truth, rec = _noisy_case(seed)
    s_rts, _ = sm.rts_smoother(rec, TRACK, CONFIG)
    e_rts = _rms(s_rts - truth[1:])
    e_paper = _rms(sm.paper_smoothing(rec, TRACK) - truth[1:])
    e_dr = _rms(sm.dead_reckoning(rec, TRACK) - truth[1:])
    assert e_rts <= 1.05 * e_paper
    assert e_paper < e_dr / 5


def test_rts_covariance_is_psd_and_below_the_forward_filter():
    truth, rec = _noisy_case(2)
    fw, smo = sm.rts_pass(rec, TRACK, CONFIG)
    eig = np.linalg.eigvalsh(smo.covariance)
    assert eig.min() > -1e-12
    assert np.all(smo.variance <= fw.variance * (1 + 1e-9) + 1e-15)
    last = max(f.index for f in rec.fixes)
    assert np.all(smo.variance[last - 1 :] == fw.variance[last - 1 :])  # no data after
    assert np.median(smo.variance[: last - 1] / fw.variance[: last - 1]) < 0.7
    # consistent: the normalised error of the smoothed s is ~N(0, 1)
    z = (smo.s - truth[1:]) / np.sqrt(smo.variance)
    assert 0.2 < np.sqrt(np.mean(z**2)) < 3.0


def test_rts_equals_a_step_by_step_reference():
    """Vectorised closed form = the textbook per-step Kalman filter + RTS recursion."""
    rng = np.random.default_rng(7)
    truth = _profile([(1.0, 30.0), (30.0, 12.0)], step=0.05)
    rec = _run(truth, scale=1.01, landmarks=(8.0, 20.0, 25.0), rng=rng, walk=1e-3, fix_sigma=0.02)
    fw, smo = sm.rts_pass(rec, TRACK, CONFIG)
    F = lambda d: np.array([[1.0, d], [0.0, 1.0]])  # noqa: E731
    q = np.diag([CONFIG.random_walk**2, CONFIG.scale_random_walk**2])
    x = np.array([rec.s0, 1.0])
    P = np.diag([sm.init_variance(rec, CONFIG), CONFIG.scale_sigma**2])
    fixes = {f.index: f for f in rec.fixes}
    xf, Pf, xp, Pp = [x], [P], [x], [P]
    for i, d in enumerate(rec.increments):
        x, P = F(d) @ x, F(d) @ P @ F(d).T + q * abs(d)
        xp.append(x)
        Pp.append(P)
        if i + 1 in fixes:
            S = P[0, 0] + fixes[i + 1].variance
            K = P[:, 0] / S
            x, P = x + K * (fixes[i + 1].s_obs - x[0]), P - np.outer(K, K) * S
        xf.append(x)
        Pf.append(P)
    xs, Ps = [None] * len(xf), [None] * len(xf)
    xs[-1], Ps[-1] = xf[-1], Pf[-1]
    for k in range(len(xf) - 2, -1, -1):
        G = Pf[k] @ F(rec.increments[k]).T @ np.linalg.inv(Pp[k + 1])
        xs[k] = xf[k] + G @ (xs[k + 1] - xp[k + 1])
        Ps[k] = Pf[k] + G @ (Ps[k + 1] - Pp[k + 1]) @ G.T
    np.testing.assert_allclose(fw.s, np.array(xf)[1:, 0], atol=1e-10)
    np.testing.assert_allclose(smo.s, np.array(xs)[1:, 0], atol=1e-9)
    np.testing.assert_allclose(smo.scale, np.array(xs)[1:, 1], atol=1e-12)
    np.testing.assert_allclose(smo.covariance, np.array(Ps)[1:], rtol=1e-6, atol=1e-14)
