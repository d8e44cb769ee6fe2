"""Shape matching through the one `Pipeline` (issue 17): the tunnel runs of `tunnel.py`
driven by ``on_joint_state`` (int-ns stamps) and ``on_imu``; fixes fused like landmark
fixes, recorded for the smoothers, slip excluded; off by default and inert when off."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from test_shape_matching import _run, s_curve_run, straight_run

from rail_localization.alignment import Straight
from rail_localization.pipeline import Pipeline, PipelineConfig
from rail_localization.smoothing import rts_smoother
from rail_localization.tunnel import (
    TunnelConfig,
    TunnelRun,
    localize_tunnel,
    pipeline_config,
    run_pipeline,
    simulate_tunnel,
    stamps_ns,
)


def _fix_errors(run: TunnelRun, fixes: tuple) -> list[tuple[float, float]]:
    return [(s - run.s_model[k], sig) for k, s, sig, _ in fixes]


@pytest.fixture(scope="module")
def s_curve() -> TunnelRun:
    return s_curve_run()  # (shared with test_shape_matching)


def test_off_by_default_and_no_matcher() -> None:
    assert PipelineConfig().shape_matching is False
    assert PipelineConfig().use_imu is False
    run = _run([Straight(300.0)], seed=0, end_distance=250.0, tunnel=(60.0, 240.0))
    pipe = Pipeline(run.track, PipelineConfig())
    assert pipe.shape is None
    assert pipe.on_imu(1, 0.1) is False


@pytest.mark.slow
def test_pipeline_matches_the_harness_and_records_shape_fixes(s_curve: TunnelRun) -> None:
    for mode in ("encoders", "imu"):
        got = run_pipeline(s_curve, mode)
        ref = localize_tunnel(s_curve, mode)
        # the same filter, combiner and matcher: the same estimate (the pipeline maps the
        # right wheel onto the left rail at its own sample; µm-level differences)
        ok = np.isfinite(ref.s)
        np.testing.assert_allclose(got.s[ok], ref.s[ok], rtol=0, atol=1e-4)
        assert len(got.fixes) == len(ref.fixes) >= 1
        errs = _fix_errors(s_curve, got.fixes)
        assert all(abs(e) <= 3 * sg for e, sg in errs)
        pipe = got.pipeline
        d = pipe.diagnostics
        assert d.shape_fixes_accepted == sum(f[3] for f in got.fixes) >= 1
        assert d.fixes_accepted >= d.shape_fixes_accepted
        assert d.shape_attempts > 0 and d.shape_last_reason
        assert d.shape_last_sigma == pytest.approx(got.fixes[-1][2])
        assert 0.0 < d.shape_last_cost_per_dof <= 1.5  # the matcher's own guard
        rec = pipe.recording.freeze()
        shape = [f for f in rec.fixes if f.source == "shape"]
        assert len(shape) == len(got.fixes)
        for fx, (k, s, sg, acc) in zip(shape, got.fixes, strict=True):
            assert fx.stamp_ns == int(got.stamps_ns[k])  # at the encoder update's stamp
            assert rec.stamps_ns[fx.index - 1] == fx.stamp_ns  # after its increment
            assert (fx.s_obs, math.sqrt(fx.variance), fx.accepted) == (s, sg, acc)


@pytest.mark.slow
def test_straight_line_shape_matching_changes_nothing() -> None:
    run = straight_run()  # (shared with test_shape_matching)
    off = run_pipeline(run, "dead_reckoning")
    for mode in ("encoders", "imu"):
        on = run_pipeline(run, mode)
        assert on.fixes == ()
        assert on.pipeline.diagnostics.shape_last_reason == "flat signature"
        np.testing.assert_array_equal(on.s, off.s)  # to the bit: it knows it knows nothing
        np.testing.assert_array_equal(on.sigma, off.sigma)


def test_slip_inside_the_window_is_excluded_by_the_pipeline(s_curve: TunnelRun) -> None:
    run = s_curve
    # 5 cm of right-wheel slip over ~1.5 m at s ≈ 200 m, inside the first fix's window
    extra = 0.05 * np.clip((run.s_true - 200.0) / 1.5, 0.0, 1.0)
    slipped = dataclasses.replace(run, right_distance=run.right_distance + extra)
    got = run_pipeline(slipped, "encoders")
    assert got.pipeline.diagnostics.slip_events >= 1  # the pipeline's own slip test saw it
    errs = _fix_errors(slipped, got.fixes)
    assert errs and all(abs(e) <= 3 * sg for e, sg in errs)
    # the same fixes as without the slip, within their σ: the slipped interval is excluded
    clean = _fix_errors(run, run_pipeline(run, "encoders").fixes)
    assert abs(errs[0][0] - clean[0][0]) < errs[0][1]


def test_reinitialisation_restarts_the_window(s_curve: TunnelRun) -> None:
    cfg = pipeline_config(s_curve, "encoders")
    got = run_pipeline(s_curve, "encoders", config=cfg)
    k_fix = got.fixes[0][0]
    # the same run, re-initialised (to the truth) 50 m of travel before the first fix
    k_re = int(np.searchsorted(s_curve.s_true, s_curve.s_true[k_fix] - 50.0))
    pipe = Pipeline(s_curve.track, cfg, record=True)
    ns = stamps_ns(s_curve)
    r = s_curve.config.wheel_radius
    first = None
    for k in range(len(ns)):
        pipe.on_joint_state(int(ns[k]), s_curve.left_distance[k] / r, s_curve.right_distance[k] / r)
        if k == s_curve.gnss_index[0]:
            pipe.initialise(s=s_curve.gnss_s[0], sigma=s_curve.gnss_sigma, stamp_ns=int(ns[k]))
        if k == k_re:
            pipe.initialise(s=float(s_curve.s_model[k]), sigma=0.5, stamp_ns=int(ns[k]))
            assert pipe.shape is not None and pipe.shape.last_reason != "collecting"
        rec = pipe.recording
        if first is None and rec is not None and any(f.source == "shape" for f in rec.fixes):
            first = k
    # a fix needs min_window (100 m) of travel after the restart
    assert first is not None and s_curve.s_true[first] - s_curve.s_true[k_re] >= 100.0


def test_imu_integration_between_encoder_updates() -> None:
    run = _run([Straight(300.0)], seed=0, end_distance=250.0, tunnel=(60.0, 240.0))
    pipe = Pipeline(run.track, PipelineConfig(shape_matching=True, use_imu=True))
    t0 = 1_750_000_000 * 10**9
    ms = 1_000_000
    assert pipe._take_imu(t0) is None  # no gyro yet
    # 100 Hz readings (each the mean rate since the previous one), cut at 50 Hz + 5 ms
    for k in range(11):
        assert pipe.on_imu(t0 + 10 * ms * k, 0.1 * k) is True
    assert pipe._take_imu(t0 + 5 * ms) is None  # the first cut only starts the integration
    inc = pipe._take_imu(t0 + 25 * ms)  # (5, 25] ms: half of reading 1, all of 2, half of 3
    assert inc is not None
    assert inc.dt == pytest.approx(0.020, abs=1e-12)
    assert inc.yaw == pytest.approx(0.1 * 0.005 + 0.2 * 0.010 + 0.3 * 0.005, rel=1e-12)
    inc = pipe._take_imu(t0 + 200 * ms)  # the gyro only reached 100 ms: cut there
    assert inc is not None and inc.dt == pytest.approx(0.075, abs=1e-12)
    assert inc.yaw == pytest.approx(0.3 * 0.005 + sum(0.1 * k * 0.01 for k in range(4, 11)))
    # bad readings are dropped with a reason; a gap leaves a hole (no yaw across it)
    assert pipe.on_imu(t0 + 100 * ms, 0.0) is None
    assert pipe.take_rejection() is not None
    assert pipe.on_imu(t0 + 110 * ms, math.inf) is None
    assert pipe.diagnostics.rejected_messages["imu_non_finite"] == 1
    assert pipe.diagnostics.rejected_messages["imu_stamp_backwards"] == 1
    assert pipe.on_imu(t0 + 900 * ms, 0.5) is True  # 0.8 s after the previous reading
    assert pipe.on_imu(t0 + 910 * ms, 0.5) is True
    assert pipe._take_imu(t0 + 905 * ms) is None  # across the hole
    inc = pipe._take_imu(t0 + 910 * ms)
    assert inc is not None and inc.yaw == pytest.approx(0.5 * 0.005)


@pytest.fixture(scope="module")
def curved() -> TunnelRun:
    return simulate_tunnel(TunnelConfig(seed=0, kind="curved"))


def _error_2km(run: TunnelRun, s: np.ndarray) -> float:
    k2 = int(np.searchsorted(run.s_model, run.tunnel_model[0] + 2000.0))
    return abs(float(s[k2] - run.s_model[k2]))


@pytest.mark.slow
def test_curved_tunnel_through_the_pipeline(curved: TunnelRun) -> None:
    run = curved
    dr = _error_2km(run, run_pipeline(run, "dead_reckoning", record=False).s)
    assert dr > 3.0  # 0.25 % of ~2 km: the dead-reckoning error the matcher must beat
    entry, exit_ = run.tunnel_model
    inside = (run.s_model >= entry) & (run.s_model <= exit_)
    for mode, gain in (("encoders", 3.0), ("imu", 5.0)):
        got = run_pipeline(run, mode)
        assert _error_2km(run, got.s) * gain <= dr, mode
        e = got.s - run.s_model
        assert np.mean(np.abs(e[inside]) <= 3 * got.sigma[inside]) >= 0.95
        errs = _fix_errors(run, got.fixes)
        assert len(errs) >= 3 and all(abs(x) <= 3 * sg for x, sg in errs)
        # the recording carries the shape fixes: the RTS smoother over it is no worse
        rec = got.pipeline.recording.freeze()
        assert sum(f.source == "shape" and f.accepted for f in rec.fixes) == len(errs)
        s_rts, _ = rts_smoother(rec, got.pipeline.solver, got.pipeline.config)
        live = got.s[np.isin(got.stamps_ns, rec.stamps_ns)]
        truth = run.s_model[np.isin(got.stamps_ns, rec.stamps_ns)]
        sel = inside[np.isin(got.stamps_ns, rec.stamps_ns)]
        rms_live = float(np.sqrt(np.mean((live - truth)[sel] ** 2)))
        rms_rts = float(np.sqrt(np.mean((s_rts - truth)[sel] ** 2)))
        assert rms_rts <= rms_live, (mode, rms_rts, rms_live)


@pytest.mark.slow
def test_straight_tunnel_through_the_pipeline_no_worse_than_dead_reckoning() -> None:
    run = simulate_tunnel(TunnelConfig(seed=0, kind="straight"))
    dr = run_pipeline(run, "dead_reckoning", record=False)
    for mode in ("encoders", "imu"):
        got = run_pipeline(run, mode, record=False)
        assert got.pipeline.diagnostics.shape_fixes_accepted == 0
        assert _error_2km(run, got.s) <= _error_2km(run, dr.s)


def test_ticks_input_gives_the_same_shape_fixes(s_curve: TunnelRun) -> None:
    run = s_curve
    cfg = pipeline_config(run, "encoders")
    ref = run_pipeline(run, "encoders", config=cfg)
    per_tick = 2 * math.pi * cfg.wheel_radius / cfg.ticks_per_revolution
    left = np.round(run.left_distance / per_tick).astype(int).tolist()
    right = np.round(run.right_distance / per_tick).astype(int).tolist()
    pipe = Pipeline(run.track, cfg, record=True)
    ns = stamps_ns(run)
    s = np.full(len(ns), np.nan)
    for k in range(len(ns)):
        t = int(ns[k])
        pipe.on_ticks(t, "right", right[k])  # the right counter first, as the node takes them
        pipe.on_ticks(t, "left", left[k])
        if k == run.gnss_index[0]:
            pipe.initialise(s=run.gnss_s[0], sigma=run.gnss_sigma, stamp_ns=t)
        if pipe.initialised:
            s[k] = pipe.filter.s
    assert pipe.recording is not None
    shape = [f for f in pipe.recording.fixes if f.source == "shape"]
    assert len(shape) == len(ref.fixes) >= 1
    for fx, (_, s_ref, _, _) in zip(shape, ref.fixes, strict=True):
        assert fx.s_obs == pytest.approx(s_ref, abs=1e-4)
    ok = np.isfinite(ref.s) & (np.arange(len(ns)) < run.gnss_index[-1])  # (no exit GNSS here)
    np.testing.assert_allclose(s[ok], ref.s[ok], rtol=0, atol=1e-4)
