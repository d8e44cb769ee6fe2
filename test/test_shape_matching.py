"""Shape matching: the ambiguity rule, slip exclusion, fixes within their σ, consistency."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from rail_localization.alignment import Alignment, Arc, Clothoid, Straight
from rail_localization.shape_matching import (
    ShapeConfig,
    ShapeMatcher,
    ShapeMatchingError,
    shape_fixes,
)
from rail_localization.tunnel import TunnelConfig, TunnelRun, localize_tunnel, simulate_tunnel

S_CURVE = [
    Straight(150.0),
    Clothoid(60.0, 0.0, 1 / 500),
    Arc(80.0, 500.0, 0.08),
    Clothoid(120.0, 1 / 500, -1 / 500),
    Arc(80.0, -500.0, 0.08),
    Clothoid(60.0, -1 / 500, 0.0),
    Straight(250.0),
]


def _cfg(**kw: object) -> TunnelConfig:
    base = dict(rate=20.0, speed=2.0, start_distance=20.0, tunnel=(100.0, 700.0))
    base.update(kw)
    return TunnelConfig(**base)  # type: ignore[arg-type]


def _run(elements: list, **kw: object) -> TunnelRun:
    return simulate_tunnel(_cfg(**kw), alignment=Alignment(elements))


def _fix_errors(run: TunnelRun, fixes: tuple) -> list[tuple[float, float]]:
    return [(s - run.s_model[k], sig) for k, s, sig, _ in fixes]


def _frozen(run: TunnelRun) -> TunnelRun:
    """``run`` with its arrays read-only: a run shared by several tests cannot be changed
    in place by one of them (they derive changed runs with `dataclasses.replace`)."""
    for f in dataclasses.fields(run):
        value = getattr(run, f.name)
        if isinstance(value, np.ndarray):
            value.flags.writeable = False
    return run


@functools.cache
def s_curve_run() -> TunnelRun:
    """The clean S-curve run, simulated once for this module and test_pipeline_shape."""
    return _frozen(_run(S_CURVE, seed=1, slip_episodes=0, end_distance=720.0))


@functools.cache
def straight_run() -> TunnelRun:
    """The 900 m straight, simulated once for this module and test_pipeline_shape."""
    return _frozen(_run([Straight(900.0)], seed=0, end_distance=850.0))


@pytest.fixture(scope="module")
def s_curve_clean() -> TunnelRun:
    return s_curve_run()


def test_no_fix_on_a_straight():
    run = straight_run()
    for mode in ("encoders", "imu"):
        loc = localize_tunnel(run, mode)
        assert loc.fixes == ()
        assert loc.matcher is not None and loc.matcher.last_reason == "flat signature"
        assert loc.matcher.attempts > 50
    dr = localize_tunnel(run, "dead_reckoning")
    np.testing.assert_array_equal(loc.s, dr.s)  # knows when it knows nothing


@pytest.mark.slow
def test_no_fix_inside_a_long_constant_radius_arc():
    line = [
        Straight(60.0),
        Clothoid(40.0, 0.0, 1 / 700),
        Arc(1400.0, 700.0, 0.06),
        Clothoid(40.0, 1 / 700, 0.0),
        Straight(60.0),
    ]
    # start 200 m into the arc, stop 100 m before its end: the signature is flat
    run = _run(line, seed=2, start_distance=300.0, end_distance=1400.0, tunnel=(300.0, 1400.0))
    for mode in ("encoders", "imu"):
        loc = localize_tunnel(run, mode)
        assert loc.fixes == (), mode
        assert loc.matcher is not None and loc.matcher.attempts > 50


@pytest.mark.slow
def test_ambiguous_periodic_signature_gives_no_fix():
    period = [Clothoid(30.0, 0.0, 1 / 400), Clothoid(30.0, 1 / 400, 0.0), Straight(40.0)]
    line = [Straight(100.0), *period * 9, Straight(100.0)]
    # starting inside the periodic part with a wide prior, the search spans several
    # identical curves: no fix, and it says why
    kw = dict(seed=4, slip_episodes=0, start_distance=400.0, end_distance=950.0)
    wide = _run(line, gnss_sigma=40.0, **kw)
    seen: list[str] = []
    orig = ShapeMatcher.match

    def spy(self: ShapeMatcher, *a: float, **k: float) -> object:
        out = orig(self, *a, **k)
        seen.append(self.last_reason)
        return out

    ShapeMatcher.match = spy  # type: ignore[method-assign]
    try:
        loc = localize_tunnel(wide, "imu")
    finally:
        ShapeMatcher.match = orig  # type: ignore[method-assign]
    assert loc.fixes == ()
    assert any(r.startswith("ambiguous") for r in seen)
    # the same signature with a tight prior is unambiguous: fixes, within 3σ
    tight = _run(line, gnss_sigma=0.03, **kw)
    loc = localize_tunnel(tight, "imu")
    errs = _fix_errors(tight, loc.fixes)
    assert errs and all(abs(e) <= 3 * s for e, s in errs)


def test_fix_on_an_s_curve_within_its_sigma(s_curve_clean):
    run = s_curve_clean
    for mode in ("encoders", "imu"):
        loc = localize_tunnel(run, mode)
        errs = _fix_errors(run, loc.fixes)
        assert errs, mode
        assert all(abs(e) <= 3 * s for e, s in errs), (mode, errs)
        assert all(acc for *_, acc in loc.fixes)
        k = loc.fixes[0][0]
        assert loc.fixes[0][2] < 0.7 * localize_tunnel(run, "dead_reckoning").sigma[k]
    # the wheel-ratio estimate: (1 + e_left) / (1 + e_right) − 1
    m = localize_tunnel(run, "encoders").matcher
    assert m is not None
    c = run.config
    true_alpha = (1 + c.radius_error) / (1 + c.right_radius_error) - 1
    assert abs(m.ratio.alpha - true_alpha) < max(3 * m.ratio.variance**0.5, 2e-5)


def test_slip_inside_the_window_is_excluded(s_curve_clean):
    run = s_curve_clean
    # 5 cm of right-wheel slip over ~1.5 m at s ≈ 200 m: at the first curve's entry,
    # inside the window of the first fix (at 252 m without the slip)
    extra = 0.05 * np.clip((run.s_true - 200.0) / 1.5, 0.0, 1.0)
    slipped = dataclasses.replace(run, right_distance=run.right_distance + extra)
    excl = localize_tunnel(slipped, "encoders")
    errs = _fix_errors(slipped, excl.fixes)
    assert errs and all(abs(e) <= 3 * s for e, s in errs)
    assert excl.matcher is not None and excl.matcher.fixes == len(errs)

    # told nothing about the slip, the matcher would take the 5 cm for curvature: without
    # the cost-per-dof check a fix metres off and outside its 3σ; with it, no bad fix
    def blind(cfg: ShapeConfig) -> list[tuple[float, float]]:
        loc = localize_tunnel(slipped, "encoders", shape=cfg, exclude_slip=False)
        return _fix_errors(slipped, loc.fixes)

    fooled = blind(ShapeConfig(max_cost_per_dof=1e9))
    assert fooled and abs(fooled[0][0]) > 3 * fooled[0][1]
    assert abs(errs[0][0]) < 0.2 * abs(fooled[0][0])
    assert all(abs(e) <= 3 * s for e, s in blind(ShapeConfig()))


@pytest.mark.slow
def test_covariance_consistency_on_short_runs():
    inside: list[bool] = []
    fixes = 0
    for seed in range(3):
        run = _run(S_CURVE, seed=10 + seed, end_distance=720.0)
        for mode in ("encoders", "imu"):
            loc = localize_tunnel(run, mode)
            e = loc.s - run.s_model
            ok = np.isfinite(loc.s)
            inside += list(np.abs(e[ok]) <= 3 * loc.sigma[ok])
            fixes += len(loc.fixes)
    assert fixes >= 6
    assert np.mean(inside) >= 0.95


def test_offline_form_matches_around_a_given_trajectory(s_curve_clean):
    run = s_curve_clean
    dr = localize_tunnel(run, "dead_reckoning")
    dl, dr_inc = run.increments
    ok = np.isfinite(dr.s)
    out = shape_fixes(
        run.track,
        np.where(ok, dr.s, 0.0),
        np.where(ok, dr.sigma, 1.0),
        np.where(ok, dl, 0.0),
        np.where(ok, dr_inc, 0.0),
        np.zeros(len(dl), bool),
        sigma_scale=0.01,
    )
    assert out
    for k, fix in out:
        assert abs(fix.s - run.s_model[k]) <= 3 * fix.sigma
    with pytest.raises(ShapeMatchingError, match="d_right"):
        shape_fixes(run.track, [1.0, 2.0], [1.0, 1.0], [0.1, 0.1], [0.1], [False, False])


def test_config_validation():
    with pytest.raises(ShapeMatchingError, match="window"):
        ShapeConfig(window=50.0, min_window=100.0).validate()
    with pytest.raises(ShapeMatchingError, match="gap"):
        ShapeConfig(gap=0.0).validate()


def test_encoder_curvature_follows_the_model(s_curve_clean):
    run = s_curve_clean
    m = ShapeMatcher(run.track, ShapeConfig(use_imu=False, min_window=1000.0, window=1000.0))
    dl, dr = run.increments
    rates: list[tuple[float, float]] = []
    for k in range(1, len(dl)):
        before = m.intervals
        m.update(float(run.s_model[k]), 0.05, float(dl[k]), float(dr[k]))
        if m.intervals > before and np.isfinite(m.measured_rate):
            s = float(run.s_model[k])
            # the interval's mean model rate − 1 over the last 10 m
            g = m.model_difference([s - 10.0, s])
            rates.append((m.measured_rate, (g[1] - g[0]) / 10.0))
    meas, model = np.array(rates).T
    on_curve = np.abs(model) > 1e-3  # arcs of 500 m: b·κ = 3e-3
    assert on_curve.sum() > 10
    # 2 mm differential noise over 10 m nodes: ≈ 3e-4 per node
    assert np.sqrt(np.mean((meas - model) ** 2)) < 6e-4
    assert np.all(np.sign(meas[on_curve]) == np.sign(model[on_curve]))
