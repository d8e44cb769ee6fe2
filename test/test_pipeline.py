"""The whole pipeline: encoders → s → pose, fixes, initialisation, ends, recording."""

from __future__ import annotations

import math

import numpy as np
import pytest
from analytic import Curve
from scipy.spatial.transform import Rotation
from test_pose import CURVES, FRAME, GAUGE, WHEELBASE, angle_between, assert_psd, truth

from rail_localization.geodesy import ecef_to_lla
from rail_localization.odometry import dead_reckon
from rail_localization.pipeline import (
    InitialPoseError,
    Pipeline,
    PipelineConfig,
    PoseEstimate,
    Recording,
    TrackSample,
)
from rail_localization.pose import pose_at
from rail_localization.reasons import Reason
from rail_localization.stamps import from_seconds as ns
from rail_localization.track import Landmark, TrackModel, track_from_points

R_WHEEL = 0.1
TPR = 16000
TICK = 2 * math.pi * R_WHEEL / TPR


def js(pl: Pipeline, *args):
    """``on_joint_state``, then the pose stage (as the live node runs them)."""
    sample = pl.on_joint_state(*args)
    return None if sample is None else pl.poses.build(sample)


def tk(pl: Pipeline, *args):
    """``on_ticks``, then the pose stage."""
    sample = pl.on_ticks(*args)
    return None if sample is None else pl.poses.build(sample)


def build(curve: Curve, landmark_every: float | None = None) -> TrackModel:
    s, left = curve.samples(1.0)
    right = curve.offset(s, -GAUGE)
    lms = []
    if landmark_every:
        for k, sl in enumerate(np.arange(landmark_every, curve.length - 5.0, landmark_every)):
            side = 3.0 if k % 2 else -2.0 - GAUGE  # beside the track, alternating sides
            p = curve.offset(sl, side, 1.5)[0]
            lms.append(Landmark(f"T{k}", FRAME.to_ecef(p)))
    return track_from_points(FRAME.to_ecef(left), FRAME.to_ecef(right), landmarks=lms)


def right_length(curve: Curve):
    """Right-rail arc length as a function of left-rail s (fine chord sum of the analytic rail)."""
    s = np.linspace(0.0, curve.length, int(curve.length / 0.005) + 1)
    p = curve.offset(s, -GAUGE)
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    return lambda x: np.interp(x, s, cum)


def out_and_back(s0: float, out: float, period: float, dt: float):
    t = np.arange(0.0, 2 * period + dt / 2, dt)
    return t, s0 + 0.5 * out * (1 - np.cos(np.pi * t / period))


@pytest.fixture(scope="module")
def helix():
    curve = CURVES["helix"]
    return curve, build(curve, landmark_every=40.0), right_length(curve)


@pytest.mark.parametrize("name", ["circle", "helix"])
@pytest.mark.slow
def test_drive_out_and_back_matches_truth(name):
    curve = CURVES[name]
    track = build(curve)
    rlen = right_length(curve)
    t, s_true = out_and_back(20.0, 220.0, 60.0, 0.02)  # paper-like: 220 m out and back
    pl = Pipeline(track, PipelineConfig(wheel_radius=R_WHEEL, wheelbase=WHEELBASE))
    assert js(pl, ns(0.0), 0.0, 0.0) is None  # not initialised yet
    assert pl.initialise(s=20.0, sigma=0.0) == 20.0
    worst_s = worst_p = worst_a = 0.0
    sig = []
    r0 = float(rlen(20.0))
    for k in range(1, len(t)):
        est = js(
            pl, ns(t[k]), (s_true[k] - 20.0) / R_WHEEL, (float(rlen(s_true[k])) - r0) / R_WHEEL
        )
        assert est is not None and not est.slip and not est.at_end
        sig.append(est.s_sigma)
        worst_s = max(worst_s, abs(est.s - s_true[k]))
        if k % 25 == 0:
            p, R = truth(curve, float(s_true[k]))
            worst_p = max(worst_p, float(np.linalg.norm(est.position - p)))
            worst_a = max(worst_a, angle_between(Rotation.from_quat(est.quaternion).as_matrix(), R))
            assert_psd(est.covariance)
            assert est.covariance[0, 0] > 0
    assert worst_s < 1e-6
    assert worst_p < 1e-6
    assert math.degrees(worst_a) < 0.01
    # no fixes: uncertainty grows all the way out; on the way back the scale-error part shrinks
    # with the net displacement (a scale error cancels out and back) but the random walk does not
    half = len(sig) // 2
    assert np.all(np.diff(sig[:half]) > 0)
    assert sig[-1] ** 2 >= pl.config.random_walk**2 * 440.0 * 0.999
    assert pl.diagnostics.slip_events == 0 and pl.diagnostics.glitches == 0
    # speed: positive out, negative back
    assert est.speed < 0 or abs(est.speed) < 0.1


def to_int32(n: int) -> int:
    return ((n + 2**31) % 2**32) - 2**31


def test_ticks_wrap_glitch_reset_and_right_lag(helix):
    _curve, track, rlen = helix
    dt = 0.01
    t = np.arange(0.0, 20.0, dt)
    s_true = 30.0 + 0.25 * t**2  # accelerating to 10 m/s: 100 m
    left_n = np.round((s_true - 30.0) / TICK).astype(np.int64) + (2**31 - 300_000)
    right_n = np.round((rlen(s_true) - rlen(30.0)) / TICK).astype(np.int64) - 2**31 + 1000
    left_raw = [to_int32(int(n)) for n in left_n]  # wraps +→- (forward through 2^31)
    right_raw = [to_int32(int(n)) for n in right_n]
    left_raw[700] = left_raw[700] + 7_000_000  # a spike glitch on the left
    pl = Pipeline(track, PipelineConfig(wheel_radius=R_WHEEL, ticks_per_revolution=TPR))
    pl.initialise(s=30.0, sigma=0.01)
    reset_at = 1200
    offset = 0
    for k in range(len(t)):
        if k >= reset_at:  # the left counter restarts from 0
            offset = int(left_n[reset_at])
        lr = to_int32(int(left_n[k]) - offset) if k >= reset_at else left_raw[k]
        # right arrives after the left on even steps, before it on odd steps
        if k % 2:
            tk(pl, ns(t[k]), "right", right_raw[k])
            est = tk(pl, ns(t[k]), "left", lr)
        else:
            est = tk(pl, ns(t[k]), "left", lr)
            tk(pl, ns(t[k]), "right", right_raw[k])
        assert est is not None
    d = pl.diagnostics
    assert d.glitches == 1 and d.resets == 1
    assert d.slip_events == 0
    assert abs(est.s - s_true[-1]) < 0.01  # 100 m through a wrap, a glitch and a reset
    assert tk(pl, ns(30.0), "middle", 5) is None
    assert d.rejected_messages["unknown_wheel"] == 1


TPR_4096 = 4096
TICK_4096 = 2 * math.pi * R_WHEEL / TPR_4096
RATE = 250.0  # Hz


def ticks_run(rlen, *, order: str, seed: int = 0, slipping: str | None = None):
    """250 Hz counters (4096 ticks/rev, truncated like a real encoder) of a 0 → 4 m/s → stop
    drive, received in ``order``: "left_first"/"right_first" (µs apart, receive stamps) or
    "jitter" (random order per sample, bursty common latency up to 2 periods). Returns the
    events (receive stamp, wheel, raw), true final s, and the slip interval (receive s)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 12.0, 1.0 / RATE)
    v = 4.0 * np.clip(np.minimum(t / 2.0, (9.0 - t) / 2.0), 0.0, 1.0)  # stop from 9 s
    s_true = 30.0 + np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
    left_d, right_d = s_true - 30.0, rlen(s_true) - rlen(30.0)
    slip = (t > 3.0) & (t < 5.0)
    if slipping == "left":  # spinning 25 % fast
        left_d = left_d + 0.25 * np.cumsum(np.where(slip, np.diff(left_d, prepend=0.0), 0.0))
    elif slipping == "right":  # sliding 20 % slow
        right_d = right_d - 0.2 * np.cumsum(np.where(slip, np.diff(right_d, prepend=0.0), 0.0))
    left_n = np.floor(left_d / TICK_4096).astype(np.int64) + 12345
    right_n = np.floor(right_d / TICK_4096).astype(np.int64) - 777
    if order == "jitter":
        recv = np.maximum.accumulate(t + rng.uniform(0.0, 2.0 / RATE, t.size))
        latency = recv + 1e-5 * np.arange(t.size) - t  # a burst is still in order
        right_first = rng.random(t.size) < 0.5
    else:
        latency = np.full(t.size, 1e-3)
        right_first = np.full(t.size, order == "right_first")
    events = []
    for k in range(t.size):
        recv = t[k] + latency[k]
        first, second = ("right", "left") if right_first[k] else ("left", "right")
        raw = {"left": int(left_n[k]), "right": int(right_n[k])}
        events.append((recv + 2e-6, first, raw[first]))
        events.append((recv + 4e-6, second, raw[second]))
    return events, float(s_true[-1]), (3.0, 5.0 + 2.0 / RATE)


def feed_ticks(track, events):
    cfg = PipelineConfig(wheel_radius=R_WHEEL, ticks_per_revolution=TPR_4096)
    pl = Pipeline(track, cfg)
    pl.initialise(s=30.0, sigma=0.01)
    out = [(st, est) for st, w, raw in events if (est := tk(pl, ns(st), w, raw)) is not None]
    return pl, out


@pytest.mark.parametrize("order", ["left_first", "right_first", "jitter"])
def test_ticks_any_arrival_order_gives_the_distance_without_false_slip(helix, order):
    """Receive-time stamps µs apart or bursty: the right counter is never extrapolated, so
    the distance is exact within a count and one count of disagreement at 4096 ticks/rev and
    250 Hz (0.15 mm per 4 ms) is not slip."""
    _curve, track, rlen = helix
    events, s_end, _ = ticks_run(rlen, order=order, seed=5)
    pl, out = feed_ticks(track, events)
    assert len(out) == len(events) // 2  # a pose on every left message
    assert not any(est.slip for _, est in out)
    assert pl.diagnostics.slip_events == 0 and pl.diagnostics.slip_updates == 0
    assert abs(out[-1][1].s - s_end) < 2 * TICK_4096  # 24 m, stopped at the end


@pytest.mark.parametrize("order", ["left_first", "jitter"])
@pytest.mark.parametrize("slipping", ["left", "right"])
def test_ticks_real_slip_is_flagged_and_the_other_wheel_carries(helix, order, slipping):
    _curve, track, rlen = helix
    events, s_end, (a, b) = ticks_run(rlen, order=order, seed=8, slipping=slipping)
    pl, out = feed_ticks(track, events)
    st = np.array([s for s, _ in out])
    flags = np.array([est.slip for _, est in out])
    inside = (st > a + 0.05) & (st < b - 0.05)
    assert flags[inside].mean() > 0.9
    assert not flags[(st < a) | (st > b + 0.05)].any()
    assert pl.diagnostics.slip_events <= 3
    assert abs(out[-1][1].s - s_end) < 3e-3  # the slip itself is 0.2–0.25 × 8 m


@pytest.mark.parametrize("slipping", ["left", "right"])
def test_one_wheel_slipping(helix, slipping):
    _curve, track, rlen = helix
    dt = 0.01
    t = np.arange(0.0, 30.0, dt)
    s_true = 10.0 + 3.0 * t + 0.05 * t**2
    ld = np.diff(s_true, prepend=s_true[0])
    rd = np.diff(rlen(s_true), prepend=float(rlen(s_true[0])))
    slip = (t > 8) & (t < 14)
    if slipping == "left":
        ld = np.where(slip, ld * 1.25, ld)  # spinning
    else:
        rd = np.where(slip, rd * 0.8, rd)  # sliding
    la, ra = np.cumsum(ld) / R_WHEEL, np.cumsum(rd) / R_WHEEL
    pl = Pipeline(track, PipelineConfig(wheel_radius=R_WHEEL))
    pl.initialise(s=10.0, sigma=0.01)
    flags = [js(pl, ns(t[k]), la[k], ra[k]).slip for k in range(len(t))]
    assert np.array(flags)[slip].mean() > 0.95 and not np.array(flags)[~slip].any()
    assert pl.diagnostics.slip_events == 1
    assert abs(pl.s - s_true[-1]) < 1e-4  # the other wheel (exact here) carried the distance


def fuse_run(helix, *, fuse: bool, extra_fix=None):
    """2 m/s over 420 m with a 0.4 % radius error; landmarks every 40 m seen from the body."""
    curve, track, rlen = helix
    dt = 0.02
    t = np.arange(0.0, 210.0, dt)
    s_true = 30.0 + 2.0 * t
    true_r = R_WHEEL * 1.004  # the real wheels are larger than configured
    la = (s_true - 30.0) / true_r
    ra = (rlen(s_true) - rlen(30.0)) / true_r
    cfg = PipelineConfig(wheel_radius=R_WHEEL, fuse=fuse)
    pl = Pipeline(track, cfg, record=True)
    pl.initialise(s=30.0, sigma=0.02, stamp_ns=0)
    lm_pos = np.array([lm.position for lm in track.landmarks])
    # each landmark is detected once, when the trolley passes 0.5 m before it (no fixes in
    # the last ~70 m)
    detect = {
        int(np.searchsorted(s_true, s_lm - 0.5)): j
        for j, s_lm in enumerate(track.landmark_s)
        if s_lm < 390.0
    }
    sig, outcomes = [], []
    last_fix_s = None
    for k in range(len(t)):
        est = js(pl, ns(t[k]), la[k], ra[k])
        sig.append(est.s_sigma)
        if k % 10 == 0:
            assert_psd(est.covariance)
        if k in detect:
            j = detect[k]
            p, R = truth(curve, float(s_true[k]))
            outcomes.append(pl.on_landmark_body(ns(t[k]), R.T @ (lm_pos[j] - p)))
            last_fix_s = s_true[k]
        if extra_fix is not None and k == extra_fix[0]:
            outcomes.append(extra_fix[1](pl, s_true[k], t[k]))
    return pl, s_true, np.array(sig), outcomes, last_fix_s


@pytest.mark.slow
def test_fusion_estimates_scale_and_beats_dead_reckoning(helix):
    pl, s_true, sig, outcomes, _last_fix_s = fuse_run(helix, fuse=True)
    assert len(outcomes) >= 8 and all(o.accepted for o in outcomes), outcomes
    assert pl.filter.c == pytest.approx(1.004, abs=5e-4)
    err = abs(pl.s - s_true[-1])
    dr, s_true2, _, out_dr, _ = fuse_run(helix, fuse=False)
    err_dr = abs(dr.s - s_true2[-1])
    assert err_dr == pytest.approx(0.004 / 1.004 * 420.0, rel=0.01)
    assert err < 0.05 * err_dr and err < 3 * pl.filter.s_variance**0.5 + 0.01
    assert not any(o.accepted for o in out_dr)  # fuse=False: offered, never applied
    assert out_dr[0].code == Reason.FUSION_DISABLED
    # s_sigma: shrinks at each fix, grows between them
    step = np.diff(sig)
    drops = np.flatnonzero(step < 0)
    assert len(drops) == len(outcomes)
    # every other update (the trolley moves on each) grows σ: no step is flat or a drop
    # without a fix
    assert np.count_nonzero(step <= 0) == len(outcomes)
    d = pl.diagnostics
    assert d.fixes_accepted == len(outcomes) and d.fixes_rejected == 0
    # the recording holds what the offline methods need, and replays to the online DR
    rec = dr.recording.freeze()
    assert isinstance(rec, Recording) and rec.s0 == 30.0
    assert rec.stamps.shape == rec.increments.shape == (len(s_true),)
    assert [f.source for f in rec.fixes] == ["landmark"] * len(out_dr)
    assert all(f.accepted and f.landmark_id for f in rec.fixes)
    assert rec.fixes[0].index > 0 and np.all(np.diff([f.index for f in rec.fixes]) > 0)
    s_rep, _ = dead_reckon(rec.s0, rec.increments, rec.length, s_min=rec.s_min)
    assert s_rep[-1] == pytest.approx(dr.s, abs=1e-9)
    # a fix's s_obs matches the truth at its index (landmark geometry is right)
    f0 = rec.fixes[0]
    assert f0.s_obs == pytest.approx(s_true[f0.index - 1], abs=0.01)


@pytest.mark.slow
def test_fix_10m_off_is_rejected(helix):
    _curve, track, _ = helix

    def bad_fix(pl, s, stamp):
        return pl.on_landmark_earth(ns(stamp), track.position(s + 10.0))

    pl, s_true, _, outcomes, _ = fuse_run(helix, fuse=True, extra_fix=(5000, bad_fix))
    bad = [o for o in outcomes if not o.accepted]
    assert len(bad) == 1 and bad[0].innovation == pytest.approx(10.0, abs=0.1)
    assert bad[0].code == Reason.GATED and bad[0].reason.startswith("gated: NIS ")
    assert pl.diagnostics.fixes_rejected == 1 and pl.diagnostics.fix_rejections["gated"] == 1
    assert abs(pl.s - s_true[-1]) < 0.2  # the bad fix was not applied
    assert [f.accepted for f in pl.recording.fixes].count(False) == 1


def test_delayed_and_unmatched_landmarks(helix):
    curve, track, rlen = helix
    pl = Pipeline(track, PipelineConfig(wheel_radius=R_WHEEL))
    assert not pl.on_landmark_body(ns(0.0), [1.0, 2.0, 0.0]).accepted  # not initialised
    pl.initialise(s=35.0, sigma=0.05)
    t = np.arange(0.0, 6.0, 0.01)
    s_true = 35.0 + 5.0 * t
    for k in range(len(t)):
        js(pl, ns(t[k]), (s_true[k] - 35.0) / R_WHEEL, (rlen(s_true[k]) - rlen(35.0)) / R_WHEEL)
    # a detection of T0 (s = 40 m) made at t = 0.9 s (s = 39.5 m), delivered now
    lm = track.landmarks[0]
    p, R = truth(curve, 39.5)
    out = pl.on_landmark_body(ns(0.9), R.T @ (lm.position - p))
    assert out.accepted and abs(out.innovation) < 1e-3  # referred to its own stamp
    far = pl.on_landmark_body(ns(t[-1]), [0.0, 30.0, 0.0])
    assert not far.accepted and far.reason.startswith("no_landmark_near: nearest T")
    off_track = pl.on_landmark_earth(ns(t[-1]), track.position(60.0) + 50.0)
    assert not off_track.accepted and off_track.code == Reason.FAR_FROM_TRACK
    d = pl.diagnostics
    assert d.fix_rejections == {"not_initialised": 1, "no_landmark_near": 1, "far_from_track": 1}
    assert all(k in set(Reason) for k in d.fix_rejections)  # one vocabulary


def test_navsat_init_update_and_invalid(helix):
    curve, track, _rlen = helix
    pl = Pipeline(track, PipelineConfig(wheel_radius=R_WHEEL), record=True)
    assert js(pl, ns(0.0), 0.0, 0.0) is None
    assert not pl.on_navsat(ns(0.0), 41.0, -8.0, 0.0, valid=False).accepted
    assert not pl.initialised
    lat, lon, h = ecef_to_lla(track.position(100.0))
    out = pl.on_navsat(ns(0.1), lat, lon, h, covariance=np.diag([0.04, 0.04, 0.09]).ravel())
    assert out.accepted and pl.initialised and pl.s == pytest.approx(100.0, abs=1e-6)
    assert pl.recording.s0 == pytest.approx(100.0, abs=1e-6)
    est = js(pl, ns(0.2), 0.0, 0.0)
    # ENU σ (0.2, 0.2, 0.3) m along the tangent of a graded track
    sin2 = curve.rise**2 / (curve.radius**2 + curve.rise**2)
    assert est.s_sigma == pytest.approx(math.sqrt(0.04 * (1 - sin2) + 0.09 * sin2), rel=1e-6)
    assert est.s == pytest.approx(100.0, abs=1e-6)
    lat, lon, h = ecef_to_lla(track.position(100.3))
    upd = pl.on_navsat(ns(0.3), lat, lon, h)  # no covariance: gnss_sigma
    assert upd.accepted and upd.variance == pytest.approx(0.05**2)
    assert pl.s == pytest.approx(100.0 + 0.3 * 0.2**2 / (0.2**2 + 0.05**2), abs=1e-3)
    # re-initialisation from a pose
    s_new = pl.on_initial_pose(ns(0.4), track.position(150.0), [0, 0, 0, 1])
    assert s_new == pytest.approx(150.0, abs=1e-6) and pl.s == s_new
    assert pl.recording.fixes[-1].source == "initialpose"


def test_end_of_model_clamps_and_flags(helix):
    curve, track, _rlen = helix
    pl = Pipeline(track, PipelineConfig(wheel_radius=R_WHEEL))
    pl.initialise(s=track.length - 2.0, sigma=0.01)
    c = curve
    rate = math.hypot(c.radius + GAUGE, c.rise) / math.hypot(c.radius, c.rise)  # right/left
    ests = [js(pl, ns(0.1 * k), 0.5 * k / R_WHEEL, rate * 0.5 * k / R_WHEEL) for k in range(10)]
    assert ests[3].at_end is False and ests[5].at_end and ests[-1].at_end
    assert ests[-1].s == track.length
    assert np.all(np.isfinite(ests[-1].position))
    # reverse: leaves the end at once (no extrapolated overshoot to unwind)
    back = js(pl, ns(1.0), 4.0 / R_WHEEL, rate * 4.0 / R_WHEEL)
    assert back.s == pytest.approx(track.length - 0.5) and not back.at_end
    assert pl.diagnostics.end_of_model_events == 1
    # start of the model: the rear wheel must stay on it, so s stops at s_min ≈ wheelbase
    pl.initialise(s=0.0, sigma=0.01)
    assert pl.s == pl.s_min == pytest.approx(WHEELBASE, abs=1e-4)
    e = pl.pose()
    assert e is not None and e.at_end
    assert pl.diagnostics.end_of_model_events == 2


def test_config_validation():
    with pytest.raises(ValueError):
        PipelineConfig(wheel_radius=0.0)
    with pytest.raises(ValueError):
        PipelineConfig(gate_probability=1.0)
    with pytest.raises(ValueError):
        PipelineConfig(base_link_offset=(0.0, 0.0))  # type: ignore[arg-type]


def test_base_link_offset_init_and_body_landmark(helix):
    curve, track, _rlen = helix
    off = (0.6, 0.4, 1.2)
    pl = Pipeline(track, PipelineConfig(wheel_radius=R_WHEEL, base_link_offset=off))
    p80, R80 = truth(curve, 80.0, off)
    assert pl.initialise(position=p80) == pytest.approx(80.0, abs=1e-6)
    est = js(pl, ns(0.0), 0.0, 0.0)
    np.testing.assert_allclose(est.position, p80, atol=1e-6)
    # a landmark seen from base_link (not from the wheel) gives s back exactly
    lm = track.landmarks[1]  # T1 at s = 80 m, 3 m left, 1.5 m up
    out = pl.on_landmark_body(ns(0.0), R80.T @ (lm.position - p80))
    assert out.accepted and abs(out.innovation) < 1e-6
    assert_psd(est.covariance)
    # initialise from a pose and from a (lat, lon, h) tuple
    assert pl.initialise(pose=(truth(curve, 120.0, off)[0], [0, 0, 0, 1])) == pytest.approx(
        120.0, abs=1e-6
    )
    lat, lon, h = ecef_to_lla(truth(curve, 150.0, off)[0])
    assert pl.initialise(navsat=(lat, lon, h), sigma=0.5) == pytest.approx(150.0, abs=1e-5)
    assert pl.filter.s_variance == pytest.approx(0.25)
    with pytest.raises(ValueError):
        pl.initialise(s=1.0, position=p80)


def test_non_finite_and_stale_encoder_messages(helix):
    _, track, _ = helix
    pl = Pipeline(track, PipelineConfig(wheel_radius=R_WHEEL))
    pl.initialise(s=50.0, sigma=0.01)
    rate = float(track.right_rate(50.0))
    assert js(pl, ns(0.0), 0.0, 0.0) is not None
    assert js(pl, ns(0.1), math.nan, 1.0) is None
    assert js(pl, ns(0.2), 1.0, 1.0 * rate).s == pytest.approx(50.1, abs=1e-6)
    assert js(pl, ns(0.15), 0.5, 0.5) is None  # stamp went backwards
    est = js(pl, ns(0.3), 2.0, 2.0 * rate)
    assert est.s == pytest.approx(50.2, abs=1e-6) and not est.slip
    assert pl.diagnostics.rejected_messages == {
        "non_finite": 1,
        "stamp_backwards": 1,
    }


def test_stamps_in_are_stamps_out_exactly(helix):
    """Integer ns end to end: every pose, recorded increment and fix carries its input's
    stamp to the nanosecond at today's epoch (a float of seconds there has ~240 ns steps)."""
    _, track, _ = helix
    pl = Pipeline(track, PipelineConfig(wheel_radius=R_WHEEL), record=True)
    t0 = 1_750_000_000_005_000_000
    pl.initialise(s=50.0, sigma=0.01, stamp_ns=t0 - 1)
    rate = float(track.right_rate(50.0))
    ins = [t0 + k * 10_000_001 for k in range(50)]  # 10 ms + 1 ns steps
    outs = [js(pl, t, 0.02 * k, 0.02 * k * rate) for k, t in enumerate(ins)]
    assert [e.stamp_ns for e in outs] == ins
    assert all(type(e.stamp_ns) is int for e in outs)
    assert outs[0].stamp == 1_750_000_000.005  # the float view (nearest double), for readers
    fix = pl.on_landmark_earth(ins[-1] + 7, track.position(pl.s))
    rec = pl.recording.freeze()
    assert rec.init_stamp_ns == t0 - 1
    assert rec.stamps_ns.dtype == np.int64 and rec.stamps_ns.tolist() == ins
    assert fix.accepted and rec.fixes[-1].stamp_ns == ins[-1] + 7
    assert pl.pose().stamp_ns == ins[-1] and pl.pose(t0 + 3).stamp_ns == t0 + 3
    with pytest.raises(TypeError):
        js(pl, 1.5, 0.0, 0.0)  # type: ignore[arg-type]  # float seconds: refused


def _drive_with_stamps(track, stamps_ns, *, speed=2.0, rate_hz=100.0):
    """Joint states of a constant-speed drive from s = 50 m (sample k at k / rate_hz s of
    motion) stamped ``stamps_ns``; returns the pipeline and its outputs."""
    pl = Pipeline(track, PipelineConfig(wheel_radius=R_WHEEL), record=True)
    pl.initialise(s=50.0, sigma=0.01)
    rate = float(track.right_rate(50.0))
    out = []
    for k, t in enumerate(stamps_ns):
        d = speed * k / rate_hz
        out.append(js(pl, t, d / R_WHEEL, d * rate / R_WHEEL))
    return pl, out


def test_one_stamp_an_hour_ahead_drops_one_message_not_the_stream(helix):
    _, track, _ = helix
    t0 = 1_750_000_000_000_000_000
    ts = [t0 + k * 10_000_000 for k in range(300)]
    ts[100] += 3600 * 1_000_000_000
    pl, out = _drive_with_stamps(track, ts)
    assert out[100] is None and all(e is not None for i, e in enumerate(out) if i != 100)
    assert out[-1].s == pytest.approx(50.0 + 2.0 * 2.99, abs=1e-6)  # no motion lost
    assert out[-1].stamp_ns == ts[-1]
    assert pl.diagnostics.rejected_messages == {"stamp_jump": 1}
    assert pl.diagnostics.stamp_rebaselines == 0 and not pl.take_events()


def test_driver_restart_two_hours_behind_rebaselines_and_says_so(helix):
    _, track, _ = helix
    t0 = 1_750_000_000_000_000_000
    restart = t0 - 7200 * 1_000_000_000
    ts = [t0 + k * 10_000_000 for k in range(150)]
    ts += [restart + k * 10_000_000 for k in range(150)]
    pl, out = _drive_with_stamps(track, ts)
    n = pl.config.rebaseline_after
    assert all(e is None for e in out[150 : 150 + n - 1])  # held as a candidate new base
    assert all(e is not None for e in out[150 + n - 1 :])
    assert pl.diagnostics.stamp_rebaselines == 1
    assert pl.diagnostics.rejected_messages == {"stamp_backwards": n - 1}
    events = pl.take_events()
    step = f"{(ts[150 + n - 1] - ts[149]) / 1e9:+.3f} s"  # from the last old stamp
    assert len(events) == 1 and "joint_states" in events[0] and step in events[0]
    assert pl.take_events() == []
    # the motion across the held messages is kept: s follows the drive to the end
    assert out[-1].s == pytest.approx(50.0 + 2.0 * 2.99, abs=1e-6)
    assert out[-1].stamp_ns == ts[-1]
    # fixes are placed on the new time base (its stamps within the recent history)
    fix = pl.on_landmark_earth(ts[-50], track.position(out[-50].s))
    assert fix.accepted and abs(fix.innovation) < 1e-3


def test_initial_pose_far_from_the_track_is_refused_with_a_reason(helix):
    """18.7: an initialpose 976 m off the track or 425 km away is gated like a fix (distance
    against its covariance, plus a hard cap) and changes nothing."""
    curve, track, _ = helix
    pl = Pipeline(track, PipelineConfig(wheel_radius=R_WHEEL), record=True)
    pl.initialise(s=60.0, sigma=0.01)
    p100, R100 = truth(curve, 100.0)
    side = R100[:, 1]  # body y: across the track, horizontal
    q = [0.0, 0.0, 0.0, 1.0]
    cov_1m = np.diag([1.0, 1.0, 1.0, 0.1, 0.1, 0.1])  # σ 1 m: gate 2 m + 3 m
    for offset, cov, gate in [(976.0, None, 2.3), (425e3, None, 2.3), (976.0, cov_1m, 5.0)]:
        with pytest.raises(InitialPoseError, match="initialpose_far_from_track") as err:
            pl.on_initial_pose(ns(1.0), p100 + offset * side, q, covariance=cov)
        dist = float(np.ravel(track.left.closest(p100 + offset * side).distance)[0])
        assert f"{dist:.1f} m from the track, beyond {gate:.2f} m" in str(err.value)
        assert pl.s == 60.0 and len(pl.recording.fixes) == 0  # nothing changed
    # a wide covariance does not open the hard cap (50 m): 100 km of σ, 60 m off
    huge = np.diag([1e10, 1e10, 1e10, 0.1, 0.1, 0.1])
    with pytest.raises(InitialPoseError, match=r"beyond 50\.00 m"):
        pl.on_initial_pose(ns(1.0), p100 + 60.0 * side, q, covariance=huge)
    assert pl.diagnostics.fix_rejections == {"initialpose_far_from_track": 4}
    # within its covariance: accepted (4 m off with σ 1 m: gate 5 m)
    assert pl.on_initial_pose(ns(2.0), p100 + 4.0 * side, q, covariance=cov_1m) == pytest.approx(
        100.0, abs=0.05
    )
    with pytest.raises(InitialPoseError):  # 4 m off without covariance: σ 0.1 m, gate 2.3 m
        pl.on_initial_pose(ns(3.0), p100 + 4.0 * side, q)
    # the same gate for initialise(position=...), a plain ValueError subclass
    with pytest.raises(ValueError, match="initialpose_far_from_track"):
        pl.initialise(position=p100 + 976.0 * side)


def _wrong_radius_run(radius_error: float, *, reacquire_after: int = 3):
    """Issue 12: the simulator's wheels are ``radius_error`` larger than the configured 0.1 m;
    position fixes (σ 2 cm) every 300 m of travel, 1 800 m out and back at 10 m/s."""
    from rail_localization.simulation import SimulationConfig, simulate, start_track_distance
    from rail_localization.track import track_from_points

    run = simulate(
        SimulationConfig(
            seed=21,
            line_length=2000.0,
            start_distance=20.0,
            forward_distance=1800.0,
            speed=10.0,
            acceleration=1.0,
            radius_error=radius_error,
            slip_episodes=0,
        )
    )
    track = track_from_points(run.survey.left, run.survey.right)
    cfg = PipelineConfig(wheel_radius=0.1, wheelbase=1.0, reacquire_after=reacquire_after)
    pl = Pipeline(track, cfg)
    pl.initialise(s=start_track_distance(run), sigma=0.02, stamp_ns=int(run.stamps_ns[0]))
    # a position fix (σ 2 cm per ECEF axis, seeded) every 300 m of true travel
    rng = np.random.default_rng(4)
    travel = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(run.truth.s)))])
    fix_k = set(np.searchsorted(travel, np.arange(300.0, travel[-1], 300.0)).tolist())
    cov = np.eye(3) * 0.02**2
    enc = run.encoders
    outcomes, est = [], None
    for k, t in enumerate(run.stamps_ns.tolist()):
        est = js(pl, t, float(enc.left_angle[k]), float(enc.right_angle[k]))
        if k in fix_k:
            p = run.truth.positions[k] + rng.normal(0.0, 0.02, 3)
            outcomes.append(pl.on_landmark_earth(t, p, covariance=cov))
    err = float(np.linalg.norm(est.position - run.truth.positions[-1]))
    return pl, outcomes, err


@pytest.mark.slow
@pytest.mark.parametrize("radius_error", [0.1, 0.2])
def test_wrong_wheel_radius_is_reacquired_online(radius_error):
    pl, outcomes, err = _wrong_radius_run(radius_error)
    true_scale = 1.0 + radius_error
    assert len(outcomes) >= 10
    n = pl.config.reacquire_after
    assert [o.accepted for o in outcomes[:n]] == [False] * n  # every fix fails the gate...
    assert all(o.accepted for o in outcomes[n:])  # ...until the fixes win
    d = pl.diagnostics
    assert d.reacquisitions == 1 and d.estimated_scale == pytest.approx(true_scale, rel=2e-3)
    assert err < 0.3  # m, back at the start after 3.6 km
    events = pl.take_events()
    assert any(e.startswith(f"re-acquired from {n} consecutive rejected fixes") for e in events)
    pct = round(radius_error * 100)
    warning = f"wheel radius looks {pct} % off: {0.1 * true_scale:.3f} m measured vs 0.100 m"
    assert pl.scale_warning() == warning + " configured"
    assert warning in events[-1]


@pytest.mark.slow
def test_wrong_wheel_radius_without_reacquisition_stays_lost():
    """The same run with re-acquisition off: every fix is gated (the failure of issue 12)
    until the drive back cancels the scale error at the start."""
    pl, outcomes, _ = _wrong_radius_run(0.1, reacquire_after=0)
    assert not any(o.accepted for o in outcomes[:-1])
    assert max(o.innovation for o in outcomes) > 150.0  # m, at the turnaround (1 800 m / 11)
    assert pl.diagnostics.reacquisitions == 0 and pl.scale_warning() is None


def test_the_pipeline_yields_track_samples_and_the_pose_stage_builds_poses(helix):
    """11.4: no mode flag: encoder updates give along-track samples; poses are a stage."""
    _, track, _ = helix
    pl = Pipeline(track, PipelineConfig(wheel_radius=R_WHEEL))
    pl.initialise(s=50.0, sigma=0.01)
    rate = float(track.right_rate(50.0))
    pl.on_joint_state(0, 0.0, 0.0)
    sample = pl.on_joint_state(ns(0.1), 1.0, rate)
    assert isinstance(sample, TrackSample) and sample.stamp_ns == ns(0.1)
    assert sample.s == pytest.approx(50.1, abs=1e-6) and sample.speed == pytest.approx(1.0)
    assert sample.variance == pl.filter.s_variance
    est = pl.poses.build(sample)
    assert isinstance(est, PoseEstimate) and est.s == sample.s
    assert est.s_sigma == math.sqrt(sample.variance) and est.stamp_ns == sample.stamp_ns
    p, q = pose_at(track, sample.s, wheelbase=pl.config.wheelbase)
    np.testing.assert_allclose(est.position, p, atol=1e-9)
    R_est = Rotation.from_quat(est.quaternion).as_matrix()
    assert angle_between(R_est, Rotation.from_quat(q).as_matrix()) < 1e-9
    # the pose now = the pose stage on the state now
    np.testing.assert_array_equal(pl.pose().position, est.position)
    assert pl.sample() == sample


def test_gated_fixes_stamped_after_the_encoder_history_do_not_reacquire(helix):
    """A fix stamped after the latest encoder sample (a lagging node) is referred to "now":
    its error is the lag, so it is no evidence for a re-acquisition; placed fixes are."""
    _, track, _ = helix
    pl = Pipeline(track, PipelineConfig(wheel_radius=R_WHEEL), record=True)
    pl.initialise(s=30.0, sigma=0.01)
    rate = float(track.right_rate(30.0))
    t_ns, true_s = [], []
    for k in range(3001):  # 4 m/s for 30 s, wheels 10 % larger than configured
        d = 0.04 * k
        t_ns.append(k * 10_000_000)
        true_s.append(30.0 + d)
        pl.on_joint_state(t_ns[-1], d / 1.1 / R_WHEEL, d * rate / 1.1 / R_WHEEL)
    cov = np.eye(3) * 1e-4
    for j in range(4):  # future-stamped: gated, never re-acquired
        out = pl.on_landmark_earth(t_ns[-1] + 1 + j, track.position(true_s[-1]), cov)
        assert not out.accepted
    assert pl.diagnostics.reacquisitions == 0
    for k in (2500, 2750, 3000):  # the same kind, placed within the (512-update) history
        out = pl.on_landmark_earth(t_ns[k], track.position(true_s[k]), cov)
        assert not out.accepted
    assert pl.diagnostics.reacquisitions == 1
    assert pl.s == pytest.approx(true_s[-1], abs=0.05)
    assert pl.diagnostics.estimated_scale == pytest.approx(1.1, rel=1e-3)
