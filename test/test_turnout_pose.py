"""The pose and the published track while a facing turnout is undecided (issue 15): the
legs' probability-weighted pose (`network.pipeline.weighted_pose`, `NetworkPoseBuilder`),
the hold-until-decided track (`NetworkPipeline.track_id`), and the offline ``filtered``
output built from the same recording (`network.offline.filtered`, `with_blended`)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_network_turnout_pipeline import AFTER, APPROACH, CFG, LAYOUTS, R_WHEEL

from rail_localization.errors import RailLocalizationError
from rail_localization.methods import MethodTrajectory
from rail_localization.network.offline import filtered, stretches, with_blended
from rail_localization.network.pipeline import NetworkPipeline, NetworkSample, weighted_pose
from rail_localization.network.turnout_sim import (
    Passage,
    PassageConfig,
    facing_route,
    simulate_passage,
)
from rail_localization.pose import PoseEstimate, quaternion_from_rows

# the bench's pipeline passage 31: R 760 diverging, a 1.4 % left-wheel slip from 1.1 m to
# 6.4 m after the toe: the legs stay near 60/40 (the wrong one ahead) for metres
SLIP_AT_TOE = (("760-1:14", "right"), "diverging", 3.1206, 0.003 - 0.0021796, 31)


def test_weighted_pose_two_components_analytic() -> None:
    """Two poses: the mean position, the covariance Σ wᵢCᵢ + w₁w₂ΔΔᵀ (the spread), the
    rotation mean about the common axis between the two, nearer the heavier one."""
    w = np.array([0.3, 0.7])
    p = np.array([[1.0, 2.0, 3.0], [1.0, 2.4, 3.0]])
    yaw = np.radians([-2.0, 2.0])
    q = Rotation.from_euler("z", yaw[:, None]).as_quat()
    c1 = np.diag([1e-4, 2e-4, 3e-4, 1e-6, 1e-6, 1e-6])
    c2 = np.diag([4e-4, 1e-4, 1e-4, 2e-6, 2e-6, 2e-6])
    mean, qm, cov = weighted_pose(w, p, q, np.stack([c1, c2]))
    np.testing.assert_allclose(mean, [1.0, 2.0 + 0.7 * 0.4, 3.0], atol=1e-12)
    r = Rotation.from_quat(qm)
    rv = r.as_rotvec()
    assert abs(rv[0]) < 1e-12 and abs(rv[1]) < 1e-12
    assert 0.0 < rv[2] < math.radians(2.0)
    assert abs(rv[2] - math.radians(0.7 * 2.0 - 0.3 * 2.0)) < 1e-5  # ≈ the weighted angle
    d_pos = p[1] - p[0]
    d_rot = np.array([0.0, 0.0, yaw[1] - yaw[0]])
    d = np.concatenate([d_pos, d_rot])
    expected = 0.3 * c1 + 0.7 * c2 + 0.3 * 0.7 * np.outer(d, d)
    np.testing.assert_allclose(cov, expected, atol=1e-9)
    np.testing.assert_allclose(cov, cov.T, atol=0.0)


def test_weighted_pose_one_component_and_bad_weights() -> None:
    p = np.array([[4.0, 5.0, 6.0]])
    q = Rotation.from_euler("xyz", [0.1, -0.2, 0.3]).as_quat()[None, :]
    c = np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])[None, :, :]
    mean, qm, cov = weighted_pose([2.5], p, q, c)
    np.testing.assert_allclose(mean, p[0], atol=1e-12)
    assert Rotation.from_quat(qm).approx_equal(Rotation.from_quat(q[0]), atol=1e-12)
    np.testing.assert_allclose(cov, c[0], atol=1e-12)
    for bad in ([0.0], [-1.0, 2.0], []):
        with pytest.raises(RailLocalizationError, match="weights"):
            weighted_pose(
                bad,
                np.zeros((len(bad), 3)),
                np.tile([0, 0, 0, 1.0], (len(bad), 1)),
                np.zeros((len(bad), 6, 6)),
            )


def _passage(
    key: tuple[str, str], truth: str, speed: float, right_error: float, seed: int
) -> tuple[
    Passage,
    NetworkPipeline,
    list[tuple[NetworkSample, PoseEstimate, list[tuple[float, str, tuple[float, ...]]]]],
]:
    """Run a facing passage through a recording pipeline; per sample the sample, the
    published pose and (probability, track, pose tuple) of every leg hypothesis."""
    lay = LAYOUTS[key]
    models = lay.models()
    cfg = PassageConfig(speed=speed, rate=25.0, right_radius_error=right_error)
    p = simulate_passage(
        models, facing_route(models, truth, before=APPROACH, after=AFTER), cfg, seed=seed
    )
    pipe = NetworkPipeline(lay.network(), CFG, record=True)
    pipe.initialise(
        track="approach", s=models["approach"].length - APPROACH, sigma=0.05, facing=1, stamp_ns=0
    )
    left = np.concatenate([[0.0], np.cumsum(p.d_left) / R_WHEEL])
    right = np.concatenate([[0.0], np.cumsum(p.d_right) / R_WHEEL])
    dt = round(p.dt * 1e9)
    out = []
    for j in range(len(left)):
        x = pipe.on_joint_state(j * dt, float(left[j]), float(right[j]))
        if x is None:  # the first message: no increment
            continue
        assert pipe.branch is not None
        est = pipe.poses.build(x)
        legs = [
            (h.probability, h.track, pipe.tracker.pose_tuple(h))
            for h in pipe.branch.leg_hypotheses(pipe.tracker)
        ]
        out.append((x, est, legs))
    return p, pipe, out


@pytest.fixture(scope="module")
def slip_at_toe() -> tuple[Passage, NetworkPipeline, list]:  # type: ignore[type-arg]
    key, truth, speed, err, seed = SLIP_AT_TOE
    return _passage(key, truth, speed, err, seed)


def test_undecided_pose_is_the_legs_weighted_pose(slip_at_toe) -> None:  # type: ignore[no-untyped-def]
    """While undecided: the pose is nearer the more probable leg's pose than the other's
    (it never jumps onto the less likely leg), its position is the probability-weighted
    mean of the legs' hypotheses, and its covariance holds their spread; decided: the best
    hypothesis' pose exactly."""
    _, pipe, rows = slip_at_toe
    undecided = [r for r in rows if r[0].leg_probabilities]
    assert len(undecided) > 20
    wrong_best = 0
    for x, est, legs in undecided:
        assert {t for _, t, _ in legs} == {"straight", "diverging"}
        w = np.array([pr for pr, _, _ in legs])
        pos = np.array([tp[:3] for _, _, tp in legs])
        np.testing.assert_allclose(est.position, (w / w.sum()) @ pos, atol=1e-9)
        per_leg = {t: sum(pr for pr, tt, _ in legs if tt == t) for t in ("straight", "diverging")}
        likely = max(per_leg, key=per_leg.__getitem__)
        other = "straight" if likely == "diverging" else "diverging"
        top = {t: max((pr, tp) for pr, tt, tp in legs if tt == t)[1] for t in per_leg}
        a, b = np.array(top[likely][:3]), np.array(top[other][:3])
        assert np.linalg.norm(est.position - a) <= np.linalg.norm(est.position - b) + 1e-9
        sep = b - a
        if np.linalg.norm(sep) > 1e-3:  # the spread term: var along the legs' offset
            u = sep / np.linalg.norm(sep)
            f = per_leg[other] / sum(per_leg.values())
            assert u @ est.covariance[:3, :3] @ u >= 0.9 * f * (1 - f) * float(sep @ sep)
        wrong_best += x.track != "diverging"
    assert wrong_best > 10  # the best hypothesis was on the wrong leg for a while here
    x, est, legs = rows[-1]
    assert not x.leg_probabilities and not legs
    tp = pipe.tracker.pose_tuple(pipe.tracker.best)
    np.testing.assert_allclose(est.position, tp[:3], atol=1e-12)
    np.testing.assert_allclose(est.quaternion, quaternion_from_rows(*tp[3:12]), atol=1e-12)


def test_published_track_held_until_decided_and_offline_filtered(slip_at_toe) -> None:  # type: ignore[no-untyped-def]
    """The best hypothesis flips between the legs here; the published track (live
    ``track_id`` = offline ``filtered`` track column) goes approach → diverging once, at the
    decision; the offline ``filtered`` poses are the live ones (the same blended poses while
    undecided)."""
    _, pipe, rows = slip_at_toe
    stamps = np.array([x.stamp_ns for x, _, _ in rows], dtype=np.int64)
    best = [x.track for x, _, _ in rows]
    flips = [e["track"] for e in stretches(best, stamps)]
    assert flips[0] == "approach" and flips[-1] == "diverging" and len(flips) >= 4, flips
    pub = [x.track_id for x, _, _ in rows]
    assert [e["track"] for e in stretches(pub, stamps)] == ["approach", "diverging"]
    first = pub.index("diverging")
    assert not rows[first][0].leg_probabilities  # switched when decided, not before
    assert all(
        pt == "approach" for pt, (x, _, _) in zip(pub, rows, strict=True) if x.leg_probabilities
    )
    rec = pipe.recording
    assert rec is not None and rec.track_id == pub
    path = filtered(rec, pipe.tracker)
    assert path.published == pub and path.track == best
    assert [e["track"] for e in path.track_path()] == ["approach", "diverging"]
    n = len(rows)
    base = MethodTrajectory(
        "filtered",
        stamps,
        path.track_s,
        path.sigma,
        np.zeros((n, 3)),
        np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)),
        np.zeros((n, 6, 6)),
        np.zeros(n),
    )
    m = with_blended(base, rec)
    undecided = [i for i, (x, _, _) in enumerate(rows) if x.leg_probabilities]
    assert sorted(rec.blended) == undecided
    for i in undecided:
        est = rows[i][1]
        np.testing.assert_allclose(m.positions[i], est.position, atol=1e-12)
        np.testing.assert_allclose(m.quaternions[i], est.quaternion, atol=1e-12)
        np.testing.assert_allclose(np.asarray(m.covariances)[i], est.covariance, atol=1e-15)
    rest = np.setdiff1d(np.arange(n), undecided)
    assert np.all(np.asarray(m.positions)[rest] == 0.0)


def test_fix_after_the_switch_decides_the_leg() -> None:
    """`bench_turnout.fix_passages` on four passages (R 190 and R 300, both hands, both legs,
    two with one landmark fix, two with GNSS at 1 Hz): the true leg at p ≥ 0.999 100 m
    after the toe and no wrong track after the fix, with the branch stage and with no
    wheel-difference evidence at all (the fix alone)."""
    from bench.bench_turnout import fix_passages

    out = fix_passages(n=4)
    assert out["turnout_pipeline_fix_after_switch_passages"] == 4.0
    assert out["turnout_pipeline_fix_after_switch_landmark_correct_share"] == 1.0
    assert out["turnout_pipeline_fix_after_switch_gnss_correct_share"] == 1.0
    assert out["turnout_pipeline_fix_only_correct_share"] == 1.0
    assert out["turnout_pipeline_fix_after_switch_correct_share_100_met"] == 1.0


@pytest.mark.parametrize("relearn", [True, False])
def test_ratio_learnt_from_a_slip_at_the_start_is_relearnt(relearn: bool) -> None:
    """A 1.3 % left-wheel slip in the first 5 m, inside the prior's 3σ, is taken as the
    right/left ratio (≈ 1.01); every later step then looks like a slip. The branch stage
    resets the ratio after 20 m of that and learns it again on the approach, and the R 760
    turnout is decided on the true leg; without the reset the legs stay 50/50 throughout."""
    key = ("760-1:14", "left")
    lay = LAYOUTS[key]
    models = lay.models()
    cfg = PassageConfig(
        speed=2.2,
        rate=25.0,
        right_radius_error=0.0039,
        slip_per_m=0.0,
        forced_slips=((0.5, 2.4, "left", -0.013),),
    )
    p = simulate_passage(
        models, facing_route(models, "straight", before=APPROACH, after=AFTER), cfg, seed=70
    )
    pipe = NetworkPipeline(lay.network(), CFG)
    assert pipe.branch is not None
    if not relearn:
        pipe.branch.relearn_distance = math.inf
    pipe.initialise(
        track="approach", s=models["approach"].length - APPROACH, sigma=0.05, facing=1, stamp_ns=0
    )
    pipe.on_joint_state(0, 0.0, 0.0)
    left = np.cumsum(p.d_left) / R_WHEEL
    right = np.cumsum(p.d_right) / R_WHEEL
    dt = round(p.dt * 1e9)
    past = p.route_distance - APPROACH
    decided = None
    for j in range(len(left)):
        x = pipe.on_joint_state((j + 1) * dt, float(left[j]), float(right[j]))
        assert x is not None
        if decided is None and x.track != "approach" and x.probability >= 0.999:
            decided = (x.track, float(past[j]))
    q = 1.003 / 1.0039
    if relearn:
        assert pipe.branch.relearned >= 1
        assert abs(pipe.branch.scale.ratio - q) <= 5e-4
        assert decided is not None and decided[0] == "straight" and decided[1] <= 30.0
    else:
        assert pipe.branch.relearned == 0
        assert abs(pipe.branch.scale.ratio - q) > 5e-3  # the slip, learnt as the ratio
        assert decided is None and dict(x.leg_probabilities) == {
            "straight": 0.5,
            "diverging": 0.5,
        }
