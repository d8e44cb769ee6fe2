"""The branch at a turnout from the two wheel encoders inside NetworkPipeline (issue 15):
turnout networks (`turnout.turnout_layout(...).network()`), passages simulated by
`turnout_sim.simulate_passage` (radius error, slip, quantised counters, rail-path noise),
fed as cumulative wheel angles through `NetworkPipeline.on_joint_state`; encoders only."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_network_tracker import y_network

from rail_localization.network.pipeline import NetworkPipeline, NetworkSample
from rail_localization.network.tracker import NetworkTracker, TrackerConfig
from rail_localization.network.turnout import STANDARD_TURNOUTS, Layout, turnout_layout
from rail_localization.network.turnout_sim import (
    Passage,
    PassageConfig,
    facing_route,
    simulate_passage,
    trailing_route,
)
from rail_localization.pipeline import PipelineConfig

R_WHEEL = PassageConfig().wheel_radius
CFG = PipelineConfig(wheel_radius=R_WHEEL, wheelbase=1.0)
APPROACH = 120.0  # m on the approach before the toe (the scale ratio is learnt there)
AFTER = 60.0  # m on the leg after the toe
LAYOUTS = {
    (n, h): turnout_layout(n, h, approach=APPROACH + 5.0, leg=AFTER + 10.0)
    for n in STANDARD_TURNOUTS
    for h in ("left", "right")
}
SEEDS = {
    (*k, t): i
    for i, (k, t) in enumerate((k, t) for k in sorted(LAYOUTS) for t in ("straight", "diverging"))
}


def run(
    lay: Layout, p: Passage, *, track: str, s: float, sigma: float = 0.05
) -> tuple[NetworkPipeline, list[NetworkSample]]:
    """Feed a passage (raw per-step wheel distances, nominal radius) as cumulative wheel
    angles at 1/dt, starting on ``track`` at track s ``s`` facing +1; one sample per step."""
    pipe = NetworkPipeline(lay.network(), CFG)
    pipe.initialise(track=track, s=s, sigma=sigma, facing=1, stamp_ns=0)
    dt_ns = round(p.dt * 1e9)
    pipe.on_joint_state(0, 0.0, 0.0)  # the first sample: no motion
    left = np.cumsum(p.d_left) / R_WHEEL
    right = np.cumsum(p.d_right) / R_WHEEL
    out = []
    for i in range(len(left)):
        sample = pipe.on_joint_state((i + 1) * dt_ns, float(left[i]), float(right[i]))
        assert sample is not None
        out.append(sample)
    return pipe, out


def limit_for(lay: Layout) -> float:
    """Issue 15's decision distance: 15 m for R ≤ 300 m, 30 m for R ≥ 500 m."""
    return 15.0 if lay.kind.radius <= 300 else 30.0


def facing(
    key: tuple[str, str], truth: str, cfg: PassageConfig, seed: int
) -> tuple[Passage, NetworkPipeline, list[NetworkSample]]:
    lay = LAYOUTS[key]
    models = lay.models()
    p = simulate_passage(
        models, facing_route(models, truth, before=APPROACH, after=AFTER), cfg, seed=seed
    )
    a = models["approach"].length
    pipe, samples = run(lay, p, track="approach", s=a - APPROACH)
    return p, pipe, samples


def check_facing(lay: Layout, truth: str, p: Passage, samples: list[NetworkSample]) -> None:
    """Past the issue's distance the best track is the true leg at every sample, and the leg
    probabilities were reported while undecided."""
    past = p.route_distance - APPROACH  # m past the true toe
    lim = limit_for(lay)
    tracks = [x.track for x in samples]
    wrong = [
        (round(float(d), 2), t)
        for d, t in zip(past, tracks, strict=True)
        if d >= lim and t != truth
    ]
    assert not wrong, wrong[:3]
    assert samples[-1].probability > 0.999
    undecided = [x.leg_probabilities for x in samples if x.leg_probabilities]
    assert undecided, "no leg probabilities reported at the toe"
    assert set(undecided[0]) == {"straight", "diverging"}
    assert math.isclose(sum(undecided[0].values()), 1.0, rel_tol=1e-9)
    # before the toe there is no turnout open
    assert all(not x.leg_probabilities for x, d in zip(samples, past, strict=True) if d < -1.0)


@pytest.mark.parametrize("key", sorted(LAYOUTS), ids=lambda k: f"{k[0]}-{k[1]}")
@pytest.mark.parametrize("truth", ["straight", "diverging"])
def test_facing_every_turnout_both_legs(key: tuple[str, str], truth: str) -> None:
    """The simulator's radius error (0.3 %, equal wheels), its slips and noise, 2 m/s."""
    cfg = PassageConfig(speed=2.0, rate=25.0)
    p, _, samples = facing(key, truth, cfg, seed=SEEDS[(*key, truth)])
    check_facing(LAYOUTS[key], truth, p, samples)


@pytest.mark.parametrize("key", sorted(LAYOUTS), ids=lambda k: f"{k[0]}-{k[1]}")
@pytest.mark.parametrize("truth", ["straight", "diverging"])
def test_trailing_every_turnout_both_legs(key: tuple[str, str], truth: str) -> None:
    """Backing from a leg through the toe onto the approach: one successor, certain; no
    evidence opened, no leg probabilities."""
    lay = LAYOUTS[key]
    models = lay.models()
    cfg = PassageConfig(speed=2.0, rate=25.0)
    p = simulate_passage(models, trailing_route(models, truth, before=40.0, after=30.0), cfg)
    _, samples = run(lay, p, track=truth, s=40.0)
    assert all(x.hypotheses == 1 and x.probability == 1.0 for x in samples)
    assert all(not x.leg_probabilities for x in samples)
    past = p.route_distance - 40.0
    assert [x.track for x, d in zip(samples, past, strict=True) if d > 1.5] == ["approach"] * int(
        np.sum(past > 1.5)
    )
    assert abs(samples[-1].track_s - float(p.s[-1])) < 0.5


def test_slip_episode_at_the_toe() -> None:
    """A 5 % right-wheel slip over 2 s starting at the toe: the pipeline still takes the
    true leg within the issue's distance, on an R 190 and an R 760 turnout."""
    for name in ("190-1:9", "760-1:14"):
        for truth in ("straight", "diverging"):
            cfg = PassageConfig(
                speed=2.0, rate=25.0, slip_per_m=0.0, forced_slips=((APPROACH, 2.0, "right", 0.05),)
            )
            p, _, samples = facing((name, "right"), truth, cfg, seed=3)
            past = p.route_distance - APPROACH
            assert p.slipping[(past > 0.5) & (past < 3.5)].all()
            check_facing(LAYOUTS[(name, "right")], truth, p, samples)
            assert any(x.slip for x, d in zip(samples, past, strict=True) if 0.0 < d < 4.0)


def test_calibration_from_a_03_percent_mismatch_on_the_approach() -> None:
    """Right wheel 0.3 % larger than the left: the ratio is learnt on the approach
    (≤ 0.05 %), and the diverging leg of an R 190 turnout is then found in 15 m; the same
    the ratio error is the size of the R 190 signal over 25 m."""
    key = ("190-1:9", "left")
    for truth, speed in (("straight", 2.0), ("diverging", 2.0), ("diverging", 4.0)):
        # at 4 m/s the uncalibrated 0.3 % (12 mm/s) is above the 10 mm/s slip threshold
        cfg = PassageConfig(speed=speed, rate=25.0, radius_error=0.003, right_radius_error=0.006)
        p, pipe, samples = facing(key, truth, cfg, seed=7)
        assert pipe.branch is not None
        q = 1.003 / 1.006  # measured right/left: counts scale as 1/radius
        assert abs(pipe.branch.scale.ratio - q) <= 5e-4
        check_facing(LAYOUTS[key], truth, p, samples)


def test_wheel_term_excluded_for_scored_hypotheses() -> None:
    """`NetworkTracker.predict(exclude=)`: the tracker's own wheel-difference term is not
    added to the ids the branch stage scores (not counted twice)."""
    tr = NetworkTracker(y_network(), CFG, TrackerConfig(encoder_sigma_m=0.001), wheelbase=1.0)
    tr.initialise("trunk", 95.0, 0.05, facing=1)
    tr.predict(0, 10.0)  # 5 m into both legs
    ids = {h.track: h.id for h in tr.hypotheses}
    rate = float(tr.view("left", 1).right_rate(5.0))
    tr.predict(1, 0.5, d_left=0.5, d_right=0.5 * rate, exclude={ids["right"], ids["left"]})
    assert {h.track: h.probability for h in tr.hypotheses} == {
        "left": pytest.approx(0.5),
        "right": pytest.approx(0.5),
    }
    tr.predict(2, 0.5, d_left=0.5, d_right=0.5 * rate, exclude={ids["left"]})  # right: scored
    assert tr.best.track == "left" and tr.best.probability > 0.99


def test_branch_evidence_keeps_the_mass_of_hypotheses_elsewhere() -> None:
    """The legs' evidence is normalised within their split: a hypothesis elsewhere (here on
    the straight leg from the start, with the tracker's own wheel term made negligible by a
    1 km sigma) keeps its share,
    while within the split the true leg wins."""
    lay = LAYOUTS[("190-1:9", "right")]
    models = lay.models()
    cfg = PassageConfig(speed=2.0, rate=25.0, slip_per_m=0.0)
    p = simulate_passage(models, facing_route(models, "diverging", before=20.0, after=30.0), cfg)
    pipe = NetworkPipeline(lay.network(), CFG, tracker_config=TrackerConfig(encoder_sigma_m=1e3))
    a = models["approach"].length
    pipe.tracker.initialise_hypotheses(
        [("approach", 1, a - 20.0, 0.05, 0.5), ("straight", 1, 0.0, 0.05, 0.5)], stamp_ns=0
    )
    pipe.on_joint_state(0, 0.0, 0.0)
    left, right = np.cumsum(p.d_left) / R_WHEEL, np.cumsum(p.d_right) / R_WHEEL
    elsewhere = []
    legs = []
    for i in range(len(left)):
        pipe.on_joint_state((i + 1) * round(p.dt * 1e9), float(left[i]), float(right[i]))
        hs = pipe.tracker.hypotheses
        far = [h for h in hs if h.parent is None and h.track == "straight"]
        assert len(far) == 1
        elsewhere.append(far[0].probability)
        legs.append({h.track: h.probability for h in hs if h.parent is not None})
    assert pipe.branch is not None and pipe.branch.open
    assert np.allclose(elsewhere, 0.5, atol=1e-5)
    # no calibration here (the best is at 0.5): the ratio prior (±0.5 %) widens the evidence
    assert legs[-1]["diverging"] > 0.95 * 0.5


def test_wheel_difference_off_turns_the_branch_stage_off() -> None:
    """`TrackerConfig(wheel_difference=False)`: no wheel evidence at all (the distance alone)."""
    lay = LAYOUTS[("190-1:9", "right")]
    pipe = NetworkPipeline(lay.network(), CFG, tracker_config=TrackerConfig(wheel_difference=False))
    assert pipe.branch is None and NetworkPipeline(lay.network(), CFG).branch is not None


def test_scale_learnt_on_the_approach_only_while_no_turnout_is_open() -> None:
    """The right/left ratio learns from the approach (known geometry, p = 1), not from the
    steps while the legs are being scored."""
    lay = LAYOUTS[("300-1:9", "left")]
    models = lay.models()
    cfg = PassageConfig(speed=2.0, rate=25.0, slip_per_m=0.0)
    p = simulate_passage(
        models, facing_route(models, "diverging", before=APPROACH, after=AFTER), cfg
    )
    pipe = NetworkPipeline(lay.network(), CFG)
    pipe.initialise(track="approach", s=models["approach"].length - APPROACH, facing=1, stamp_ns=0)
    pipe.on_joint_state(0, 0.0, 0.0)
    br = pipe.branch
    assert br is not None
    left, right = np.cumsum(p.d_left) / R_WHEEL, np.cumsum(p.d_right) / R_WHEEL
    learnt, was_open = [], []
    for i in range(len(left)):
        pipe.on_joint_state((i + 1) * round(p.dt * 1e9), float(left[i]), float(right[i]))
        learnt.append(br.scale.distance)
        was_open.append(br.open)
    opened = was_open.index(True)
    assert APPROACH - 10.0 < learnt[opened] <= APPROACH  # the approach (minus the guards)
    assert all(was_open[opened:])  # the passage ends < 100 m past the toe
    assert learnt[-1] == learnt[opened]
