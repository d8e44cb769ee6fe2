"""Simulator: ground truth on the true rails, survey noise, encoders, detections, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rail_localization.simulation import (
    SimulatedRun,
    SimulationConfig,
    simulate,
)


@pytest.fixture(scope="module")
def run() -> SimulatedRun:
    return simulate(SimulationConfig())


def _dist_to_rail(r: SimulatedRun, points_ecef: np.ndarray, side: str) -> np.ndarray:
    a = r.alignment
    p = a.ecef_to_enu(points_ecef)
    _, q = a.closest_enu(p, side=side)
    return np.linalg.norm(q - p, axis=1)


def test_default_run_is_the_papers(run):
    c, t = run.config, run.truth
    assert t.s[0] == pytest.approx(c.start_distance)
    assert t.s.max() == pytest.approx(c.start_distance + 220.0, abs=1e-9)
    assert t.s[-1] == pytest.approx(c.start_distance, abs=1e-9)
    np.testing.assert_allclose(np.diff(t.stamps), 0.01, atol=1e-6)
    assert 40_000 < len(t.stamps) < 50_000
    assert run.survey.left.shape == (10, 3)  # ~10 points every 30 m over the ~300 m line
    speed = np.diff(t.s) / np.diff(t.stamps)
    assert speed.max() == pytest.approx(c.speed, abs=1e-6)
    assert speed.min() == pytest.approx(-c.speed, abs=1e-6)


def test_ground_truth_lies_on_the_true_rails(run):
    t, c = run.truth, run.config
    k = slice(None, None, 97)
    assert _dist_to_rail(run, t.positions[k], "left").max() < 1e-8
    assert _dist_to_rail(run, t.rear_left[k], "left").max() < 1e-8
    assert _dist_to_rail(run, t.front_right[k], "right").max() < 1e-8
    np.testing.assert_allclose(
        np.linalg.norm(t.positions - t.rear_left, axis=1), c.wheelbase, atol=1e-9
    )
    # the front-left is at true left-rail arc length s
    u = run.alignment.u_of_s_left(t.s[k])
    np.testing.assert_allclose(run.alignment.rails_ecef(u)[0], t.positions[k], atol=1e-8)
    # the rear wheel is behind: the trolley faces increasing s
    rear_s = run.alignment.s_left(
        run.alignment.closest_enu(run.alignment.ecef_to_enu(t.rear_left[k]), side="left")[0]
    )
    np.testing.assert_allclose(t.s[k] - rear_s, c.wheelbase, atol=2e-4)


def test_ground_truth_orientation_is_the_three_wheel_frame(run):
    t = run.truth
    R = Rotation.from_quat(t.quaternions).as_matrix()
    x, y, z = R[:, :, 0], R[:, :, 1], R[:, :, 2]
    chord = t.positions - t.rear_left
    np.testing.assert_allclose(x, chord / np.linalg.norm(chord, axis=1)[:, None], atol=1e-9)
    across = t.positions - t.front_right
    np.testing.assert_allclose(np.einsum("ij,ij->i", z, across), 0.0, atol=1e-8)  # ECEF rounding
    assert np.all(np.einsum("ij,ij->i", y, across) > 1.49)  # y points left, to the left rail
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    # z is roughly the geodetic up at the origin (grades ≤ 2 %, cant ≤ 80 mm)
    up = run.alignment.enu_to_ecef_rotation[:, 2]
    assert np.degrees(np.arccos(np.clip(z @ up, -1, 1))).max() < 5.0


def test_ground_truth_velocity_in_base_link(run):
    t = run.truth
    v_num = np.gradient(t.positions, t.stamps, axis=0)
    v_body = Rotation.from_quat(t.quaternions).inv().apply(v_num)
    k = slice(1, -1, 50)
    np.testing.assert_allclose(t.linear_velocity[k], v_body[k], atol=2e-3)


def test_survey_points_deviate_by_the_asked_noise():
    sigma = 0.05
    r = simulate(
        SimulationConfig(
            seed=11, survey_spacing=1.0, survey_sigma=sigma, landmarks=60, landmark_sigma=0.03
        )
    )
    a, sv = r.alignment, r.survey
    true_left, true_right = a.rails_ecef(a.u_of_s_left(sv.left_s_true))
    res = np.concatenate([sv.left - true_left, sv.right - true_right]).ravel()
    assert len(res) > 1500
    assert res.std() == pytest.approx(sigma, rel=0.1)  # 1/sqrt(2n) ≈ 1.7 % per σ
    assert abs(res.mean()) < 5 * sigma / math.sqrt(len(res))
    lm = (sv.landmarks - sv.landmarks_true).ravel()
    assert lm.std() == pytest.approx(0.03, rel=0.3)
    # targets are beside the track, not on it
    assert _dist_to_rail(r, sv.landmarks_true, "left").min() > 2.0


def test_encoder_distance_is_true_distance_over_the_radius_error(run):
    c, e = run.config, run.encoders
    quantum = 2 * math.pi * c.wheel_radius * 1.01 / c.ticks_per_revolution
    scale = 1.0 + c.radius_error
    for angle, true, slip in (
        (e.left_angle, e.left_true_distance, e.left_slip),
        (e.right_angle, e.right_true_distance, e.right_slip),
    ):
        measured = (angle - angle[0]) * c.wheel_radius
        np.testing.assert_allclose(measured * scale, true + slip, atol=2 * quantum)
        travelled = np.abs(np.diff(true)).sum()
        assert np.abs(slip).max() <= c.slip_max * travelled
    assert run.encoders.slip_windows  # default run has slip episodes
    assert np.abs(e.left_slip).max() + np.abs(e.right_slip).max() > 1e-3
    # ticks and angles are the same quantised counter
    np.testing.assert_array_equal(
        e.left_ticks - c.tick_offset, np.rint(e.left_angle * c.ticks_per_revolution / (2 * math.pi))
    )
    # the right wheel rolls on the right rail: longer on this line's left-hand curve
    assert e.right_true_distance.max() > e.left_true_distance.max()


def test_without_slip_the_encoder_is_exact_up_to_quantisation():
    c = SimulationConfig(seed=3, slip_episodes=0, radius_error=-0.002, forward_distance=60.0)
    r = simulate(c)
    e = r.encoders
    assert not e.slip_windows
    measured = (e.left_ticks - e.left_ticks[0]) * (
        2 * math.pi * c.wheel_radius / c.ticks_per_revolution
    )
    np.testing.assert_allclose(measured * (1 + c.radius_error), e.left_true_distance, atol=1e-4)
    assert abs(measured.max() - 60.0 / (1 + c.radius_error)) < 1e-4


def test_each_target_is_detected_once_per_pass(run):
    d, c = run.detections, run.config
    assert sorted(d.ids) == sorted(2 * list(run.survey.landmark_ids))
    t_stop = run.truth.stamps[np.argmax(run.truth.s)]
    for lid in run.survey.landmark_ids:
        ts = d.stamps[[i for i, x in enumerate(d.ids) if x == lid]]
        assert (ts < t_stop).sum() == 1 and (ts > t_stop).sum() == 1
    # abeam: body x ≈ 0 (one sample's travel), points near truth within noise
    assert np.abs(d.points_true[:, 0]).max() <= c.speed / c.rate + 1e-9
    err = np.linalg.norm(d.points - d.points_true, axis=1)
    assert err.max() < 6 * math.hypot(c.range_sigma, 4 * c.angle_sigma * 4.0)
    assert err.max() > 0.0


def test_fix_at_the_start_near_the_true_position(run):
    from rail_localization.geodesy import lla_to_ecef

    f, c = run.fixes, run.config
    assert len(f.stamps) == c.fixes == 1
    assert f.stamps[0] - run.truth.stamps[0] == pytest.approx(c.fix_time, abs=1e-6)
    p = lla_to_ecef(*f.lla[0])
    assert np.linalg.norm(p - run.truth.positions[0]) < 5 * c.fix_sigma_vertical
    np.testing.assert_allclose(np.diag(f.covariance), [0.02**2, 0.02**2, 0.04**2])


def test_same_seed_same_run_different_seed_different_run():
    c = SimulationConfig(seed=5, forward_distance=40.0)
    a, b = simulate(c), simulate(c)
    for x, y in (
        (a.survey.left, b.survey.left),
        (a.encoders.left_ticks, b.encoders.left_ticks),
        (a.encoders.right_ticks, b.encoders.right_ticks),
        (a.detections.points, b.detections.points),
        (a.truth.quaternions, b.truth.quaternions),
        (a.fixes.lla, b.fixes.lla),
    ):
        np.testing.assert_array_equal(x, y)
    d = simulate(SimulationConfig(seed=6, forward_distance=40.0))
    assert not np.array_equal(a.survey.left, d.survey.left)
    assert not np.array_equal(a.detections.points, d.detections.points)
    assert not np.array_equal(a.encoders.right_ticks, d.encoders.right_ticks)
    # the survey is its own random stream: run options do not change it
    e = simulate(SimulationConfig(seed=5, forward_distance=50.0, slip_episodes=1))
    np.testing.assert_array_equal(a.survey.left, e.survey.left)


@pytest.mark.parametrize(
    "kw",
    [
        {"start_distance": 1.0},
        {"forward_distance": 400.0},
        {"speed": 0.0},
        {"survey_spacing": 200.0},
        {"radius_error": 0.9},
        {"fixes": 20},
        {"gauge": 0.2},
    ],
)
def test_bad_configs_raise_one_named_error(kw):
    with pytest.raises(ValueError, match=next(iter(kw)).split("_")[0]):
        simulate(SimulationConfig(**kw))
