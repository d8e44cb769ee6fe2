"""The numpy quaternion product and slerp in `evaluation` against scipy's Rotation/Slerp."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from rail_localization.evaluation import compose_quaternions, rotation_errors, slerp


def _scipy_rotation_errors(q_truth: np.ndarray, q_est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = Rotation.from_quat(np.atleast_2d(q_truth)).inv() * Rotation.from_quat(np.atleast_2d(q_est))
    return np.degrees(d.as_euler("ZYX")[:, ::-1]), np.degrees(d.magnitude())


def test_compose_matches_scipy_bit_for_bit() -> None:
    rng = np.random.default_rng(19)
    a = Rotation.random(5000, rng=rng)
    b = Rotation.random(5000, rng=rng)
    got = Rotation.from_quat(compose_quaternions(a.as_quat(), b.as_quat())).as_quat()
    np.testing.assert_array_equal(got, (a * b).as_quat())
    # one rotation against many broadcasts, as Rotation.__mul__ does
    one = compose_quaternions(a[0].as_quat(), b.as_quat())
    np.testing.assert_array_equal(Rotation.from_quat(one).as_quat(), (a[0] * b).as_quat())


def test_compose_known_rotations() -> None:
    """90° about z then 90° about x: the product is the analytic one."""
    h = np.sqrt(0.5)
    z90 = np.array([0.0, 0.0, h, h])
    x90 = np.array([h, 0.0, 0.0, h])
    got = compose_quaternions(z90, x90)[0]
    np.testing.assert_allclose(got, [0.5, 0.5, 0.5, 0.5], atol=1e-15)
    # angles add about one axis
    for a, b in [(0.1, 0.2), (1.0, -2.5), (3.0, 3.0)]:
        qa = [0.0, np.sin(a / 2), 0.0, np.cos(a / 2)]
        qb = [0.0, np.sin(b / 2), 0.0, np.cos(b / 2)]
        want = [0.0, np.sin((a + b) / 2), 0.0, np.cos((a + b) / 2)]
        np.testing.assert_allclose(compose_quaternions(qa, qb)[0], want, atol=1e-15)


def test_rotation_errors_equal_scipy_and_analytic() -> None:
    rng = np.random.default_rng(7)
    qt = Rotation.random(3000, rng=rng).as_quat()
    qe = (Rotation.from_quat(qt) * Rotation.from_rotvec(rng.normal(0.0, 0.3, (3000, 3)))).as_quat()
    rpy, ang = rotation_errors(qt, qe)
    want_rpy, want_ang = _scipy_rotation_errors(qt, qe)
    np.testing.assert_array_equal(rpy, want_rpy)
    np.testing.assert_array_equal(ang, want_ang)
    # known error: yaw of 0.3 rad on top of the truth
    yaw = Rotation.from_euler("z", 0.3).as_quat()
    qe2 = (Rotation.from_quat(qt) * Rotation.from_quat(yaw)).as_quat()
    rpy2, ang2 = rotation_errors(qt, qe2)
    np.testing.assert_allclose(np.radians(rpy2), np.tile([0.0, 0.0, 0.3], (3000, 1)), atol=1e-12)
    np.testing.assert_allclose(np.radians(ang2), 0.3, atol=1e-12, rtol=0.0)


def test_slerp_matches_scipy_bit_for_bit() -> None:
    rng = np.random.default_rng(3)
    knots = np.cumsum(rng.uniform(0.01, 0.2, 400))
    q = Rotation.random(400, rng=rng).as_quat()
    at = np.concatenate([[knots[0], knots[-1]], knots[5:9], rng.uniform(knots[0], knots[-1], 5000)])
    want = Slerp(knots, Rotation.from_quat(q))(at).as_quat()
    np.testing.assert_array_equal(slerp(knots, q, at), want)


def test_slerp_known_rotation() -> None:
    """Halfway between identity and 2 rad about x is 1 rad about x; the knots are kept."""
    q = np.array([[0.0, 0.0, 0.0, 1.0], [np.sin(1.0), 0.0, 0.0, np.cos(1.0)]])
    got = slerp([10.0, 12.0], q, [10.0, 10.5, 11.0, 12.0])
    want = [
        [0.0, 0.0, 0.0, 1.0],
        [np.sin(0.25), 0, 0, np.cos(0.25)],
        [np.sin(0.5), 0, 0, np.cos(0.5)],
        q[1],
    ]
    np.testing.assert_allclose(got, want, atol=1e-15)


def test_slerp_rejects_stamps_outside_the_knots() -> None:
    import pytest

    from rail_localization.evaluation import EvaluationError

    q = Rotation.random(3, rng=np.random.default_rng(1)).as_quat()
    with pytest.raises(EvaluationError, match="outside"):
        slerp([0.0, 1.0, 2.0], q, [2.5])
