"""Evaluation: zero against itself, known offsets, time alignment, model floor, summary, plots."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rail_localization.evaluation import (
    EvaluationError,
    Trajectory,
    format_table,
    interpolate,
    model_floor,
    rotation_errors,
    summary_dict,
    trajectory_errors,
    write_summary,
)
from rail_localization.simulation import SimulationConfig, simulate

T0 = 1_700_000_000.0


def _helix(t: np.ndarray) -> Trajectory:
    """Analytic ECEF-sized helix; body x along the motion, rotating about a fixed up axis."""
    w, r = 0.05, 120.0
    base = np.array([4.75e6, -7.2e5, 4.17e6])
    tt = t - T0
    p = base + np.column_stack([r * np.cos(w * tt), r * np.sin(w * tt), 0.2 * tt])
    q = Rotation.from_rotvec(np.outer(w * tt + math.pi / 2, [0.0, 0.0, 1.0])).as_quat()
    return Trajectory.from_arrays(t, p, q)


@pytest.fixture(scope="module")
def truth() -> Trajectory:
    return _helix(T0 + np.arange(0.0, 60.0, 0.01))


def test_truth_against_itself_is_zero(truth):
    st = trajectory_errors(truth, truth).stats()
    assert st["position_rms_m"] == 0.0
    assert st["position_max_m"] == 0.0
    assert st["orientation_max_deg"] < 1e-6
    assert st["dropped_samples"] == 0.0


def test_known_position_offset_gives_the_known_error(truth):
    off = np.array([0.1, -0.2, 0.3])
    est = Trajectory.from_arrays(truth.stamps, truth.positions + off, truth.quaternions)
    e = trajectory_errors(est, truth)
    np.testing.assert_allclose(e.position, np.broadcast_to(off, e.position.shape), atol=1e-8)
    st = e.stats()
    assert st["position_rms_m"] == pytest.approx(np.linalg.norm(off), abs=1e-8)
    assert st["position_max_m"] == pytest.approx(np.linalg.norm(off), abs=1e-8)
    assert st["x_rms_m"] == pytest.approx(0.1, abs=1e-8)
    assert st["z_max_m"] == pytest.approx(0.3, abs=1e-8)


@pytest.mark.parametrize(("axis", "col"), [("x", 0), ("y", 1), ("z", 2)])
def test_known_body_rotation_gives_the_known_roll_pitch_yaw(truth, axis, col):
    delta = Rotation.from_euler(axis, 1.5, degrees=True)
    q = (Rotation.from_quat(truth.quaternions) * delta).as_quat()
    e = trajectory_errors(Trajectory.from_arrays(truth.stamps, truth.positions, q), truth)
    expect = np.zeros(3)
    expect[col] = 1.5
    np.testing.assert_allclose(e.rpy_deg, np.broadcast_to(expect, e.rpy_deg.shape), atol=1e-9)
    np.testing.assert_allclose(e.angle_deg, 1.5, atol=1e-9)
    assert e.stats()["orientation_max_deg"] == pytest.approx(1.5, abs=1e-9)


def test_combined_rpy_matches_rep103_order():
    rpy, ang = rotation_errors(
        [0, 0, 0, 1], Rotation.from_euler("ZYX", [3.0, 2.0, 1.0], degrees=True).as_quat()
    )
    np.testing.assert_allclose(rpy[0], [1.0, 2.0, 3.0], atol=1e-12)
    assert ang[0] > 3.0


def test_time_alignment_interpolates_truth_at_the_estimate_stamps():
    sparse = _helix(T0 + np.arange(0.0, 60.0, 0.5))
    t = T0 + np.array([0.25, 10.125, 33.3, 59.5])
    got = interpolate(sparse, t)
    exact = _helix(t)
    # slerp is exact for a rotation about a fixed axis at a constant rate
    assert rotation_errors(exact.quaternions, got.quaternions)[1].max() < 1e-7
    # linear in position: chord error of the circle, r (1 - cos(w dt / 2)) at most
    assert (
        np.abs(got.positions - exact.positions).max() <= 120.0 * (1 - math.cos(0.05 * 0.25)) + 1e-9
    )
    # an estimate offset in time by 0.2 s is scored at its own stamps: errors = distance moved
    est = _helix(T0 + np.arange(1.0, 50.0, 0.1))
    shifted = Trajectory(est.stamps - 0.2, est.positions, est.quaternions)
    e = trajectory_errors(shifted, _helix(T0 + np.arange(0.0, 60.0, 0.01)))
    speed = math.hypot(120.0 * 0.05, 0.2)
    assert e.euclidean.mean() == pytest.approx(speed * 0.2, rel=1e-3)


def test_samples_outside_the_truth_span_are_dropped_and_no_overlap_raises(truth):
    est = _helix(T0 + np.arange(-5.0, 70.0, 1.0))
    e = trajectory_errors(est, truth)
    assert e.dropped == 5 + 10  # -5..-1 and 60..69 (truth ends at 59.99)
    assert e.euclidean.max() < 1e-9
    with pytest.raises(EvaluationError, match="share no time span"):
        trajectory_errors(_helix(T0 + np.arange(100.0, 110.0)), truth)
    with pytest.raises(EvaluationError):
        Trajectory.from_arrays([1.0, 2.0], np.zeros((3, 3)), np.zeros((2, 4)))


def test_summary_has_the_contract_shape(tmp_path, truth):
    up = np.array([0.0, 0.0, 0.5])
    off = Trajectory.from_arrays(truth.stamps, truth.positions + up, truth.quaternions)
    methods = {
        "dead_reckoning": trajectory_errors(off, truth),
        "smoothed": trajectory_errors(truth, truth),
    }
    d = summary_dict(methods, 0.01)
    assert set(d) == {"methods", "model_floor_rms_m"}
    assert list(d["methods"]) == ["dead_reckoning", "smoothed"]
    for st in d["methods"].values():
        assert {"position_rms_m", "position_max_m", "orientation_max_deg"} <= set(st)
        assert all(isinstance(v, float) for v in st.values())
    assert d["methods"]["dead_reckoning"]["position_rms_m"] == pytest.approx(0.5)
    p = write_summary(tmp_path / "out" / "summary.json", methods, None)
    back = json.loads(p.read_text())
    assert back["model_floor_rms_m"] is None
    assert back["methods"]["smoothed"]["position_max_m"] == 0.0
    assert "dead_reckoning" in format_table(back)
    with pytest.raises(EvaluationError):
        summary_dict({"bad": {"position_rms_m": 1.0}}, None)


@pytest.fixture(scope="module")
def short_run():
    return simulate(SimulationConfig(seed=4, forward_distance=80.0, survey_spacing=10.0))


def _truth_of(run) -> Trajectory:
    return Trajectory.from_arrays(run.truth.stamps, run.truth.positions, run.truth.quaternions)


def test_model_floor_is_small_on_an_exact_dense_survey_and_grows_with_noise():
    from rail_localization.track import track_from_points

    exact = simulate(
        SimulationConfig(seed=4, forward_distance=80.0, survey_spacing=5.0, survey_sigma=0.0)
    )
    noisy = simulate(
        SimulationConfig(seed=4, forward_distance=80.0, survey_spacing=5.0, survey_sigma=0.03)
    )
    floors = []
    for r in (exact, noisy):
        track = track_from_points(r.survey.left, r.survey.right)
        floors.append(model_floor(track, _truth_of(r), wheelbase=r.config.wheelbase).stats())
    assert floors[0]["position_rms_m"] < 2e-3
    assert floors[0]["orientation_max_deg"] < 0.1
    assert floors[1]["position_rms_m"] > 5 * floors[0]["position_rms_m"]


@pytest.mark.slow
def test_plots_are_written_as_png(tmp_path, short_run):
    from rail_localization.plots import write_plots
    from rail_localization.track import Landmark, track_from_points

    sv = short_run.survey
    track = track_from_points(
        sv.left,
        sv.right,
        landmarks=[
            Landmark(id=i, position=p) for i, p in zip(sv.landmark_ids, sv.landmarks, strict=True)
        ],
    )
    truth = _truth_of(short_run)
    floor = model_floor(track, truth)
    est = Trajectory(truth.stamps[::10], truth.positions[::10] + 0.05, truth.quaternions[::10])
    files = write_plots(
        tmp_path,
        {"floor": floor, "offset": trajectory_errors(est, truth)},
        truth=truth,
        estimates={"offset": est},
        track=track,
    )
    assert [f.name for f in files] == [
        "position_errors.png",
        "orientation_errors.png",
        "trajectory.png",
    ]
    for f in files:
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f.stat().st_size > 10_000
