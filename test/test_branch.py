"""Branch evidence from the two encoders (network/branch.py) on simulated turnout passages."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rail_localization.network.branch import (
    BranchDecision,
    BranchError,
    BranchEvidence,
    BranchSlipCheck,
    WheelScaleEstimator,
    posterior,
)
from rail_localization.network.turnout import STANDARD_TURNOUTS, facing_legs, turnout_layout
from rail_localization.network.turnout_sim import (
    PassageConfig,
    facing_route,
    run_facing,
    simulate_passage,
    trailing_route,
)
from rail_localization.odometry import TwoWheelCombiner

RES = 2.0 * math.pi * 0.1 / 16000
LAYOUTS = {
    (n, h): turnout_layout(n, h, approach=40.0, leg=90.0)
    for n in STANDARD_TURNOUTS
    for h in ("left", "right")
}
MODELS = {k: v.models() for k, v in LAYOUTS.items()}


def _calibrated(models, config: PassageConfig, seed: int) -> WheelScaleEstimator:  # type: ignore[no-untyped-def]
    """A scale estimator after 4 × 90 m out and back on the straight leg (slip excluded)."""
    sc = WheelScaleEstimator()
    route = [("straight", 0.0, 90.0), ("straight", 90.0, 0.0)] * 2
    p = simulate_passage(models, route, config, seed=seed)
    comb = TwoWheelCombiner(slip_threshold=0.01, quantisation=2 * RES)
    for dl, dr in zip(p.d_left.tolist(), p.d_right.tolist(), strict=True):
        slip = comb.combine(dl, dr, p.dt)[1]
        sc.update(dl, dr, 1.0, usable=not slip)
    sc.close()
    return sc


def test_calibration_from_a_03_percent_mismatch() -> None:
    """Starting from q = 1 with a 0.3 % right/left radius mismatch, slips and curves on the
    way (the curve's ratio from the model), the ratio is within 0.05 % after 360 m."""
    models = MODELS[("190-1:9", "right")]
    for seed in range(3):
        cfg = PassageConfig(radius_error=0.003, right_radius_error=0.006, slip_per_m=0.02)
        true_q = (1.003) / (1.006)
        sc = WheelScaleEstimator()
        assert abs(sc.ratio - true_q) > 2.9e-3  # the start: 0.3 % off
        route = [("diverging", 0.0, 90.0), ("diverging", 90.0, 0.0)] * 2
        p = simulate_passage(models, route, cfg, seed=seed)
        comb = TwoWheelCombiner(slip_threshold=0.01, quantisation=2 * RES)
        m = models["diverging"]
        for dl, dr, s in zip(p.d_left.tolist(), p.d_right.tolist(), p.s.tolist(), strict=True):
            rate = m.right_rate(s)
            slip = comb.combine(dl, dr / rate, p.dt)[1]
            sc.update(dl, dr, rate, usable=not slip)
        assert 250.0 < sc.distance <= 360.0  # usable travel: slips and their guards left out
        assert abs(sc.ratio - true_q) <= 5e-4
        assert abs(sc.ratio - true_q) <= 4.0 * sc.ratio_sigma
        assert sc.ratio_sigma < 5e-4


def test_evidence_exact_increments_favour_the_true_leg() -> None:
    """Noise-free increments along the diverging arc: its residual is 0, the straight leg's
    is the rail-length difference (b/R·L, analytic), and the posterior picks the arc; a
    slip closes the chain (a new one starts)."""
    r, b = 190.0, 1.5
    rate = (r - b / 2) / (r + b / 2)  # right-hand arc: right rail inner
    ev = BranchEvidence(floor_sigma=1e-3, path_sigma=0.0, guard=0.0)
    ev.start(0)
    ev.start(1)
    for _ in range(100):
        dl = 0.1
        ev.add(0, dl, rate * dl, dl, slip=False)
        ev.add(1, dl, rate * dl, rate * dl, slip=False)
    assert ev.residual(1) == pytest.approx(0.0, abs=1e-12)
    assert ev.residual(0) == pytest.approx(-10.0 * b / (r + b / 2), rel=1e-9)
    assert ev.variance(0) == pytest.approx(1e-6 + RES**2 / 3, rel=1e-9)
    p = posterior({k: ev.log_likelihood(k) for k in (0, 1)})
    assert p[1] > 0.999 and sum(p.values()) == pytest.approx(1.0)
    # a slipping step carries no evidence and breaks the quantisation chain
    before = ev.residual(0)
    ev.add(0, 0.1, 0.2, 0.1, slip=True)
    ev.add(0, 0.1, 0.1, 0.1, slip=False)
    assert ev.residual(0) == pytest.approx(before)
    assert ev.variance(0) == pytest.approx(1e-6 + RES**2 / 3, rel=1e-9)  # the new chain's
    # the closed chain keeps its score: leg 1 (no residual anywhere) still wins
    ev.add(1, 0.1, 0.2, 0.1, slip=True)
    ev.add(1, 0.1, 0.1, 0.1, slip=False)
    assert posterior({k: ev.log_likelihood(k) for k in (0, 1)})[1] > 0.999
    with pytest.raises(BranchError, match="unknown key 7"):
        ev.add(7, 0.1, 0.1, 0.1, slip=False)
    ev.drop(0)
    assert 0 not in ev and ev.keys == (1,)


def test_a_spoilt_chain_does_not_decide_the_passage() -> None:
    """Chain 1: a 5 cm undetected slip against leg 0's prediction; chains 2–3: clean 6σ for
    leg 0. Summed per chain with the outlier component, leg 0 wins; one cumulative residual
    would have kept the 5 cm and lost it."""
    ev = BranchEvidence(floor_sigma=1e-3, path_sigma=0.0, guard=0.0)
    for k in (0, 1):
        ev.start(k)
    ev.add(0, 1.0, 1.05, 1.0, slip=False)  # leg 0 off by 5 cm (a missed slip)
    ev.add(1, 1.0, 1.05, 1.006, slip=False)  # leg 1 off by 4.4 cm
    for _ in range(2):
        ev.add(0, 0.1, 0.1, 0.1, slip=True)
        ev.add(1, 0.1, 0.1, 0.1, slip=True)
        ev.add(0, 1.0, 1.0, 1.0, slip=False)  # leg 0 exact
        ev.add(1, 1.0, 1.0, 1.006, slip=False)  # leg 1 6σ off
    p = posterior({k: ev.log_likelihood(k) for k in (0, 1)})
    assert p[0] > 0.999
    assert ev.residual(0) == pytest.approx(0.05)
    assert ev.residual(1) == pytest.approx(0.044 - 2 * 0.006)


def test_outlier_component_bounds_the_evidence() -> None:
    """A residual far outside V scores by the broad component, not −E²/2V."""
    ev = BranchEvidence(floor_sigma=1e-3, outlier_share=0.01, outlier_sigma=0.1, guard=0.0)
    ev.start(0)
    ev.add(0, 1.0, 1.05, 1.0, slip=False)  # 5 cm off with σ ≈ 1 mm
    gauss = -0.5 * (0.05**2 / ev.variance(0))
    assert ev.log_likelihood(0) > gauss + 100.0


def test_guard_drops_the_travel_around_a_slip() -> None:
    """With a 1 m guard: the 1 m before a slip is dropped, the 1 m after it skipped."""
    ev = BranchEvidence(guard=1.0)
    ev.start(0)
    for _ in range(30):  # 3 m; the last 1 m still pending
        ev.add(0, 0.1, 0.101, 0.1, slip=False)
    assert ev.residual(0) == pytest.approx(20 * 0.001)
    ev.add(0, 0.1, 0.2, 0.1, slip=True)
    for _ in range(10):  # skipped
        ev.add(0, 0.1, 0.5, 0.1, slip=False)
    for _ in range(30):
        ev.add(0, 0.1, 0.102, 0.1, slip=False)
    assert ev.residual(0) == pytest.approx(20 * 0.001 + 20 * 0.002)


def test_provisional_steps_count_now_and_a_slip_takes_them_back() -> None:
    """The steps within the guard count at once (the log-likelihood equals that of a
    guard-free evidence fed the same steps, one chain), and a slip flagged within the guard
    takes them back out (then it equals one fed only the committed steps); without
    ``provisional`` the evidence lags by the guard."""

    def fed(n: int, **kw: float | bool) -> BranchEvidence:
        ev = BranchEvidence(**kw)  # type: ignore[arg-type]
        ev.start(0)
        for _ in range(n):
            ev.add(0, 0.1, 0.1001, 0.1, slip=False)  # 0.1 mm per step against leg 0
        return ev

    now, lagging = fed(30, guard=1.0), fed(30, guard=1.0, provisional=False)
    assert now.log_likelihood(0) == pytest.approx(fed(30, guard=0.0).log_likelihood(0), rel=1e-12)
    assert lagging.log_likelihood(0) == pytest.approx(
        fed(20, guard=0.0).log_likelihood(0), rel=1e-12
    )
    assert now.log_likelihood(0) < lagging.log_likelihood(0) - 0.3  # the last metre counts
    for ev in (now, lagging):
        ev.add(0, 0.1, 0.2, 0.1, slip=True)  # the pending metre was the slip's leading edge
    committed = fed(20, guard=0.0).log_likelihood(0)
    assert now.log_likelihood(0) == pytest.approx(committed, rel=1e-12)
    assert lagging.log_likelihood(0) == pytest.approx(committed, rel=1e-12)


def test_slip_check_flags_only_what_no_leg_explains() -> None:
    r = (190.0 - 0.75) / (190.0 + 0.75)
    check = BranchSlipCheck(slip_threshold=0.01, quantisation=2 * RES)
    # 5 m/s on the arc: the straight leg's mapping alone would flag every step
    alone = TwoWheelCombiner(slip_threshold=0.01, quantisation=2 * RES)
    flags, alone_flags = [], []
    for _ in range(50):
        flags.append(check.verdict(0.1, 0.1 * r, {0: 1.0, 1: r}, 0.02))
        alone_flags.append(alone.combine(0.1, 0.1 * r, 0.02)[1])
    assert not any(flags) and all(alone_flags[1:])
    assert check.verdict(0.1, 0.11, {0: 1.0, 1: r}, 0.02)  # 10 %: no leg explains it


def test_decision_records_a_correction() -> None:
    """4.5σ for leg 0 decides it; one more step moves the residual onto leg 1: a correction."""
    ev = BranchEvidence(floor_sigma=1e-3, guard=0.0)
    dec = BranchDecision([0, 1])
    ev.start(0)
    ev.start(1)
    ev.add(0, 1.0, 1.0, 1.0, slip=False)
    ev.add(1, 1.0, 1.0, 0.995, slip=False)
    assert dec.update(ev, 1.0) is not None and dec.decided == 0
    assert dec.update(ev, 1.5) is None  # nothing new
    ev.add(0, 1.0, 0.995, 1.0, slip=False)
    ev.add(1, 1.0, 0.995, 1.0, slip=False)
    d = dec.update(ev, 2.0)
    assert d is not None and d.key == 1 and d.distance == 2.0 and d.probability >= 0.999
    assert [x.key for x in dec.decisions] == [0, 1]
    with pytest.raises(BranchError):
        BranchDecision([0])


@pytest.mark.parametrize("key", sorted(LAYOUTS), ids=lambda k: f"{k[0]}-{k[1]}")
def test_every_turnout_both_legs_facing_and_trailing(key: tuple[str, str]) -> None:
    """Facing: the true leg decided within 15 m (R ≤ 300 m) / 30 m, no wrong decision, with
    the simulator's radius error, a 0.3 % mismatch calibrated beforehand, slip and noise.
    Trailing: one successor, certain."""
    lay, models = LAYOUTS[key], MODELS[key]
    limit = 15.0 if lay.kind.radius <= 300 else 30.0
    for i, truth in enumerate(("straight", "diverging")):
        for direction in ("facing", "trailing"):
            cfg = PassageConfig(speed=1.0 + 1.5 * i, right_radius_error=0.006)
            if direction == "trailing":
                p = simulate_passage(
                    models, trailing_route(models, truth, before=40, after=20), cfg, seed=5
                )
                assert np.all(p.d_left < 0) and p.track[0] == truth and p.track[-1] == "approach"
                assert facing_legs(lay.network(), truth, "first") == ["approach"]
                continue
            sc = _calibrated(models, cfg, seed=11 + i)
            p = simulate_passage(
                models, facing_route(models, truth, before=20, after=70), cfg, seed=i
            )
            out = run_facing(
                p,
                models,
                truth,
                toe_route=20.0,
                turnout_length=lay.kind.length,
                toe_error=0.2,
                s_sigma=0.3,
                scale=sc,
            )
            assert out.correct_within(limit), out.decisions
            assert out.wrong_decisions == [] and out.wrong_outside == 0.0
            assert out.final[truth] > 0.99


def test_slip_episode_right_at_the_toe() -> None:
    """A 5 % right-wheel slip over 2 s starting at the toe: flagged, left out, the leg still
    decided correctly (and the evidence's quantisation chain was broken)."""
    for name in ("190-1:9", "760-1:14"):
        models = MODELS[(name, "right")]
        lay = LAYOUTS[(name, "right")]
        for truth in ("straight", "diverging"):
            cfg = PassageConfig(
                speed=2.0,
                right_radius_error=0.006,
                slip_per_m=0.0,
                forced_slips=((20.0, 2.0, "right", 0.05),),
            )
            p = simulate_passage(models, facing_route(models, truth, before=20, after=70), cfg)
            assert p.slipping[(p.route_distance > 20.5) & (p.route_distance < 23.5)].all()
            sc = _calibrated(models, cfg, seed=3)
            out = run_facing(
                p, models, truth, toe_route=20.0, turnout_length=lay.kind.length, scale=sc
            )
            assert out.correct_within(15.0 if name == "190-1:9" else 30.0), out.decisions
            assert out.wrong_decisions == []
            # without the slip verdicts the same passage is misled or slower
            blind = run_facing(
                p,
                models,
                truth,
                toe_route=20.0,
                scale=_calibrated(models, cfg, seed=3),
                slip_threshold=1e9,
            )
            assert blind.first is None or blind.first != out.first


def test_no_drift_where_both_legs_predict_the_same() -> None:
    """Past the arc both legs have rate 1: identical data give identical chain scores, the
    toe-position term (s_sigma·Δrate) only where the rate changed."""
    r = 1.0 - 1.5 / 190.0
    ev = BranchEvidence(guard=0.0)
    ev.start(0, s_sigma=0.5, rate_before=1.0)
    ev.start(1, s_sigma=0.5, rate_before=1.0)
    for _ in range(100):  # 10 m: straight vs arc
        ev.add(0, 0.1, 0.1 * r, 0.1, slip=False)
        ev.add(1, 0.1, 0.1 * r, 0.1 * r, slip=False)
    gap = ev.log_likelihood(1) - ev.log_likelihood(0)
    assert gap > 10.0
    for _ in range(500):  # 50 m of tail: both rate 1
        ev.add(0, 0.1, 0.1, 0.1, slip=False)
        ev.add(1, 0.1, 0.1, 0.1, slip=False)
    assert ev.log_likelihood(1) - ev.log_likelihood(0) == pytest.approx(gap, abs=1.0)


def test_crossover_first_toe_facing() -> None:
    """A crossover's first toe, facing (+x on track a): stay on a or cross over to b."""
    from rail_localization.network.turnout import crossover_layout

    lay = crossover_layout("300-1:9", "right", approach=40.0, leg=60.0)
    models = lay.models()
    for i, truth in enumerate(("a_after", "crossover")):
        cfg = PassageConfig(speed=2.0, right_radius_error=0.005)
        route = facing_route(models, truth, before=20, after=40, stem="a_before")
        p = simulate_passage(models, route, cfg, seed=20 + i)
        sc = WheelScaleEstimator()
        cal = simulate_passage(models, [("a_after", 0.0, 90.0), ("a_after", 90.0, 0.0)], cfg)
        for dl, dr in zip(cal.d_left.tolist(), cal.d_right.tolist(), strict=True):
            sc.update(dl, dr, 1.0, usable=True)
        out = run_facing(
            p,
            models,
            truth,
            toe_route=20.0,
            legs=("a_after", "crossover"),
            stem="a_before",
            turnout_length=lay.kind.length,
            scale=sc,
        )
        assert out.correct_within(15.0), out.decisions
        assert out.wrong_decisions == []
