"""6-DoF pose against analytic rails (circle, helix, clothoid), quaternions, covariance."""

from __future__ import annotations

import math

import numpy as np
import pytest
from analytic import Circle, Clothoid, Curve, Frame, Helix
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation

from rail_localization.errors import TrackRangeError
from rail_localization.pose import (
    CovarianceBuilder,
    ModelSigmas,
    PoseSolver,
    body_axes,
    model_sigmas,
    pose_at,
    pose_covariance,
    poses_at,
    quaternion_from_matrix,
    quaternions_from_matrices,
    rear_s_min,
)
from rail_localization.track import TrackModel, track_from_points

GAUGE = 1.435 + 0.07  # m between the rails' running lines
WHEELBASE = 1.0
FRAME = Frame()
CURVES = {
    "circle": Circle(radius=150.0, length=400.0),
    "helix": Helix(radius=120.0, rise=4.0, length=500.0),
    "clothoid": Clothoid(a=150.0, length=300.0),
}


def make_track(curve: Curve, spacing: float = 1.0) -> TrackModel:
    """Dense survey of both rails of an analytic curve (left rail = the curve)."""
    s, left = curve.samples(spacing)
    right = curve.offset(s, -GAUGE)
    return track_from_points(FRAME.to_ecef(left), FRAME.to_ecef(right))


def truth(curve: Curve, s: float, offset=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Analytic base_link position (ECEF) and rotation body→ECEF at true arc length s.

    Front-right = the horizontal offset point at the same s (the closest right-rail point for
    these curves); rear-left by root-finding the chord length on the analytic curve.
    """
    fl = curve.position(s)
    fr = curve.offset(s, -GAUGE)[0]
    chord = lambda u: np.linalg.norm(curve.position(u) - fl) - WHEELBASE  # noqa: E731
    rl = curve.position(brentq(chord, s - 1.2 * WHEELBASE, s - WHEELBASE + 1e-12, xtol=1e-14))
    x = (fl - rl) / np.linalg.norm(fl - rl)
    z = np.cross(x, fl - fr)
    z /= np.linalg.norm(z)
    R_local = np.column_stack([x, np.cross(z, x), z])
    R = FRAME.basis.T @ R_local  # local ENU → ECEF
    return FRAME.to_ecef(fl) + R @ np.asarray(offset), R


def angle_between(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(Rotation.from_matrix(Ra.T @ Rb).magnitude())


@pytest.fixture(scope="module", params=list(CURVES))
def curve_track(request):
    curve = CURVES[request.param]
    return request.param, curve, make_track(curve)


def test_circle_closed_form_truth():
    # independent check of the truth helper: on a flat circle the body x is the chord direction,
    # yaw = θ − φ/2 with φ = 2 asin(L / 2R), z = local up.
    c = CURVES["circle"]
    for s in (10.0, 123.4, 399.0):
        _, R = truth(c, s)
        th, phi = s / c.radius, 2 * math.asin(WHEELBASE / (2 * c.radius))
        yaw = th - phi / 2
        R_enu = Rotation.from_euler("z", yaw).as_matrix()
        assert angle_between(R, FRAME.basis.T @ R_enu) < 1e-9


@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (0.4, -0.7, 0.3)])
def test_poses_match_analytic_truth_forward_and_back(curve_track, offset):
    name, curve, track = curve_track
    s_min = rear_s_min(track, WHEELBASE)
    # the model's arc length agrees with the analytic one
    assert track.length == pytest.approx(curve.length, abs=1e-6)
    fwd = np.linspace(s_min, track.length, 157)
    s = np.concatenate([fwd, fwd[::-1]])  # out and back
    pos, quat = poses_at(track, s, wheelbase=WHEELBASE, base_link_offset=offset)
    solver = PoseSolver(track, wheelbase=WHEELBASE, base_link_offset=offset)
    worst_pos = worst_ang = worst_fast = 0.0
    for k, sk in enumerate(s):
        p_true, R_true = truth(curve, float(sk), offset)
        worst_pos = max(worst_pos, float(np.linalg.norm(pos[k] - p_true)))
        worst_ang = max(worst_ang, angle_between(Rotation.from_quat(quat[k]).as_matrix(), R_true))
        p_fast, R_fast, _ = solver.pose(float(sk))
        worst_fast = max(
            worst_fast, float(np.linalg.norm(p_fast - p_true)), angle_between(R_fast, R_true)
        )
    assert worst_pos < 1e-6, name
    assert math.degrees(worst_ang) < 0.01, name
    assert math.degrees(worst_ang) < 1e-4, name  # in fact far better on a 1 m survey
    assert worst_fast < 1e-6, name


def test_pose_at_is_poses_at_and_range_is_checked(curve_track):
    _, _, track = curve_track
    s_min = rear_s_min(track, WHEELBASE)
    assert s_min == pytest.approx(WHEELBASE, abs=1e-4)
    p, q = pose_at(track, 50.0, wheelbase=WHEELBASE)
    P, Q = poses_at(track, [50.0], wheelbase=WHEELBASE)
    np.testing.assert_array_equal(p, P[0])
    np.testing.assert_array_equal(q, Q[0])
    with pytest.raises(TrackRangeError):
        poses_at(track, [0.5 * s_min], wheelbase=WHEELBASE)
    with pytest.raises(TrackRangeError):
        pose_at(track, track.length + 1.0, wheelbase=WHEELBASE)
    Pc, _ = poses_at(track, [0.0, track.length + 5.0], wheelbase=WHEELBASE, clamp=True)
    P2, _ = poses_at(track, [s_min, track.length], wheelbase=WHEELBASE)
    np.testing.assert_allclose(Pc, P2)


def test_quaternion_from_matrix_matches_scipy():
    rng = np.random.default_rng(42)
    rots = Rotation.random(500, random_state=rng)
    extra = Rotation.from_rotvec(
        [
            [math.pi, 0, 0],
            [0, math.pi, 0],
            [0, 0, math.pi],
            [math.pi / math.sqrt(2), math.pi / math.sqrt(2), 0],
            [0, 0, 0],
            [0, 0, 1e-9],
        ]
    )
    for R in np.concatenate([rots.as_matrix(), extra.as_matrix()]):
        q = np.array(quaternion_from_matrix(R))
        ref = Rotation.from_matrix(R).as_quat()
        assert q[3] >= 0.0
        assert min(np.abs(q - ref).max(), np.abs(q + ref).max()) < 1e-12
        np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), R, atol=1e-12)


def test_body_axes_is_rep103():
    # wheels on a flat track heading east: x east, y north (left), z up
    R = body_axes([1.0, 0.0, 0.0], [1.0, -1.5, 0.0], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(R, np.eye(3), atol=1e-15)
    assert np.linalg.det(R) == pytest.approx(1.0)


def assert_psd(C: np.ndarray) -> None:
    np.testing.assert_array_equal(C, C.T)
    w = np.linalg.eigvalsh(C)
    assert w.min() >= -1e-12 * max(w.max(), 1e-30)


def test_pose_covariance_structure_and_psd():
    rng = np.random.default_rng(5)
    for _ in range(50):
        t = rng.normal(size=3)
        t /= np.linalg.norm(t)
        var = float(rng.uniform(0, 4))
        C = pose_covariance(t, var, cross_track_sigma=0.005, orientation_sigma=0.002)
        assert_psd(C)
        assert t @ C[:3, :3] @ t == pytest.approx(var, rel=1e-12, abs=1e-15)
        n = np.cross(t, rng.normal(size=3))
        n /= np.linalg.norm(n)
        assert n @ C[:3, :3] @ n == pytest.approx(0.005**2, rel=1e-9)
        np.testing.assert_allclose(C[3:, 3:], 0.002**2 * np.eye(3))
        r = rng.normal(size=3)
        Co = pose_covariance(
            t, var, cross_track_sigma=0.005, orientation_sigma=0.002, offset_world=r
        )
        assert_psd(Co)
        # lever arm: a small rotation δθ moves the offset point by δθ × r
        J = np.hstack(
            [np.eye(3), -np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]])]
        )
        np.testing.assert_allclose(Co[:3, :3], J @ C @ J.T, atol=1e-15)
    # negative variance (rounding upstream) is clipped, batch shapes work
    assert_psd(pose_covariance([1, 0, 0], -1e-9, cross_track_sigma=0.01, orientation_sigma=0.0))
    Cb = pose_covariance(
        np.eye(3), np.array([1.0, 2.0, 3.0]), cross_track_sigma=0.01, orientation_sigma=0.001
    )
    assert Cb.shape == (3, 6, 6) and Cb[2, 2, 2] == pytest.approx(3.0)


@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (0.3, 0.2, -0.5)])
def test_covariance_builder_matches_pose_covariance(offset):
    track = make_track(CURVES["helix"], spacing=2.0)
    solver = PoseSolver(track, wheelbase=WHEELBASE, base_link_offset=offset)
    b = CovarianceBuilder(cross_track_sigma=0.005, orientation_sigma=0.002, base_link_offset=offset)
    for s in (20.0, 250.0):
        sol = solver.solve(s)
        _, R, T = solver.pose(s)
        C = b.build(sol, 0.3)
        ref = pose_covariance(
            T,
            0.3,
            cross_track_sigma=0.005,
            orientation_sigma=0.002,
            offset_world=R @ np.asarray(offset),
        )
        np.testing.assert_allclose(C, ref, atol=1e-18)
        assert_psd(C)


@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (0.3, 0.2, -0.5)])
def test_per_axis_orientation_sigma_is_rotated_into_earth(offset):
    # body-axis σ (roll, pitch, yaw) -> earth-axis block R diag(σ²) Rᵀ; scalar path = batch
    track = make_track(CURVES["helix"], spacing=2.0)
    solver = PoseSolver(track, wheelbase=WHEELBASE, base_link_offset=offset)
    sig = (0.02, 0.001, 0.003)
    b = CovarianceBuilder(cross_track_sigma=0.02, orientation_sigma=sig, base_link_offset=offset)
    s = np.array([20.0, 133.3, 250.0])
    batch = solver.solve_batch(s)
    off_w = batch.rotations @ np.asarray(offset) if any(offset) else None
    Cb = pose_covariance(
        batch.tangents,
        0.3,
        cross_track_sigma=0.02,
        orientation_sigma=sig,
        rotation=batch.rotations,
        offset_world=off_w,
    )
    for i, si in enumerate(s):
        sol = solver.solve(float(si))
        _, R, _ = solver.pose(float(si))
        C = b.build(sol, 0.3)
        assert_psd(C)
        np.testing.assert_allclose(C, Cb[i], rtol=1e-13, atol=1e-18)
        # variance of a rotation δθ_body about body axis k is σ_k²
        Rb = R.T @ C[3:, 3:] @ R
        np.testing.assert_allclose(Rb, np.diag(np.square(sig)), rtol=0, atol=1e-15)
    # three equal σ are exactly the scalar σ
    one = pose_covariance(batch.tangents, 0.3, cross_track_sigma=0.005, orientation_sigma=0.002)
    three = pose_covariance(
        batch.tangents, 0.3, cross_track_sigma=0.005, orientation_sigma=(0.002,) * 3
    )
    np.testing.assert_array_equal(one, three)


def _covered(err: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Per sample: every earth-axis component of err (N, 3) within 3σ of cov (N, 3, 3)."""
    sd = np.sqrt(np.einsum("nii->ni", cov))
    return np.all(np.abs(err) <= 3.0 * sd, axis=1)


@pytest.mark.slow
def test_covariance_covers_the_model_error_of_a_simulated_survey():
    from rail_localization.pipeline import Pipeline, PipelineConfig
    from rail_localization.simulation import SimulationConfig, simulate

    run = simulate(SimulationConfig())  # seeded; survey every 30 m per rail, 2 cm per axis
    track = track_from_points(run.survey.left, run.survey.right, survey_sigma=0.02)
    config = PipelineConfig()
    derived = model_sigmas(
        track,
        cross_track_sigma=config.cross_track_sigma,
        orientation_sigma=config.orientation_sigma,
    )
    a = math.sqrt(2.0) * 0.02
    assert derived.cross_track == 0.02
    assert derived.orientation[0] == pytest.approx(a / 1.5, rel=0.02)  # simulated gauge 1.5 m
    assert derived.orientation[1:] == (0.002, 0.002)  # √2·σ / 30 m ≈ 0.94 mrad < configured
    spacing = np.mean(np.diff(track.left.s_knots))
    assert 29.0 < spacing < 31.0
    low = model_sigmas(track, cross_track_sigma=0.001, orientation_sigma=1e-4)
    assert low.cross_track == 0.02 and low.orientation[0] == derived.orientation[0]
    assert low.orientation[1] == low.orientation[2] == pytest.approx(a / spacing, rel=1e-12)
    assert Pipeline(track, config).model_sigmas == derived
    # the best s: the true positions projected on the model (evaluation.model_floor)
    s = np.asarray(track.project(run.truth.positions), dtype=float)
    solver = PoseSolver(track, wheelbase=config.wheelbase)
    est = solver.solve_batch(s, clamp=True)
    pos_err = est.positions - run.truth.positions
    R_true = Rotation.from_quat(run.truth.quaternions)
    rot_err = (Rotation.from_matrix(est.rotations) * R_true.inv()).as_rotvec()  # earth axes
    # sanity: the brief's numbers (cm-level position, roll ~ 0.5°)
    assert 0.01 < np.sqrt(np.mean(np.sum(pos_err**2, axis=1))) < 0.05
    assert 0.1 < np.degrees(np.sqrt(np.mean(rot_err**2) * 3)) < 2.0

    def coverage(sig: ModelSigmas) -> tuple[float, float]:
        cov = pose_covariance(
            est.tangents,
            0.0,
            cross_track_sigma=sig.cross_track,
            orientation_sigma=sig.orientation,
            rotation=est.rotations,
        )
        return (
            float(np.mean(_covered(pos_err, cov[:, :3, :3]))),
            float(np.mean(_covered(rot_err, cov[:, 3:, 3:]))),
        )

    pos_ok, rot_ok = coverage(derived)
    assert pos_ok >= 0.95 and rot_ok >= 0.95, (pos_ok, rot_ok)
    old = ModelSigmas(config.cross_track_sigma, (config.orientation_sigma,) * 3)
    old_pos, old_rot = coverage(old)
    assert old_pos < 0.95 and old_rot < 0.95, (old_pos, old_rot)


@pytest.mark.slow
def test_without_survey_sigma_the_configured_sigmas_are_used():
    track = make_track(CURVES["clothoid"], spacing=2.0)
    assert track.survey_sigma is None
    assert model_sigmas(track, cross_track_sigma=0.005, orientation_sigma=0.002) == ModelSigmas(
        0.005, (0.002, 0.002, 0.002)
    )
    # and a survey_sigma too small to matter keeps them as well
    noisy = track_from_points(
        track.left.position(track.left.s_knots),
        track.right.position(track.right.s_knots),
        survey_sigma=1e-4,
    )
    assert model_sigmas(noisy, cross_track_sigma=0.005, orientation_sigma=0.002) == ModelSigmas(
        0.005, (0.002, 0.002, 0.002)
    )


@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (0.4, -0.7, 0.3)])
def test_batch_poses_equal_the_scalar_path(curve_track, offset):
    # the vectorised path (poses_at / solve_batch) against PoseSolver.solve, sample by sample
    name, _, track = curve_track
    solver = PoseSolver(track, wheelbase=WHEELBASE, base_link_offset=offset)
    rng = np.random.default_rng(17)
    s = np.concatenate([[solver.s_min, track.length], rng.uniform(solver.s_min, track.length, 400)])
    s = np.concatenate([s, s[::-1]])
    batch = solver.solve_batch(s)
    pos, quat = poses_at(track, s, wheelbase=WHEELBASE, base_link_offset=offset)
    np.testing.assert_array_equal(pos, batch.positions)
    np.testing.assert_array_equal(quat, batch.quaternions)
    worst_p = worst_a = worst_t = 0.0
    for k, sk in enumerate(s):
        p, R, T = solver.pose(float(sk))
        worst_p = max(worst_p, float(np.linalg.norm(batch.positions[k] - p)))
        R_q = Rotation.from_quat(batch.quaternions[k]).as_matrix()
        worst_a = max(worst_a, angle_between(R_q, R), angle_between(batch.rotations[k], R))
        worst_t = max(worst_t, float(np.linalg.norm(batch.tangents[k] - T)))
        assert batch.quaternions[k][3] >= 0.0
    assert worst_p <= 1e-9, name
    assert math.degrees(worst_a) <= 1e-7, name
    assert worst_t <= 1e-9, name
    # clamping and the range check as poses_at
    with pytest.raises(TrackRangeError):
        solver.solve_batch([track.length + 1.0])
    Pc = solver.solve_batch([0.0, track.length + 5.0], clamp=True).positions
    np.testing.assert_array_equal(Pc, solver.solve_batch([solver.s_min, track.length]).positions)
    assert solver.solve_batch([]).positions.shape == (0, 3)


def test_quaternions_from_matrices_is_the_scalar_formula():
    rng = np.random.default_rng(3)
    extra = Rotation.from_rotvec([[math.pi, 0, 0], [0, math.pi, 0], [0, 0, math.pi], [0, 0, 0]])
    R = np.concatenate([Rotation.random(300, random_state=rng).as_matrix(), extra.as_matrix()])
    q = quaternions_from_matrices(R)
    ref = np.array([quaternion_from_matrix(r) for r in R])
    np.testing.assert_allclose(q, ref, atol=1e-15)
    assert np.all(q[:, 3] >= 0.0)
