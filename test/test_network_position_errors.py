"""`network.offline.position_errors`: per-method errors against an interpolated ground truth,
checked on an analytic case (a known offset and a known yaw error) and against scipy's own
``Slerp`` and rotation product."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from rail_localization.methods import MethodTrajectory
from rail_localization.network.offline import position_errors


def _truth(n: int = 41) -> SimpleNamespace:
    """A straight drive along x at 2 m/s, yawing at 0.1 rad/s, sampled every 0.5 s."""
    t_ns = 1_000_000_000 + np.arange(n, dtype=np.int64) * 500_000_000
    t = (t_ns - t_ns[0]) * 1e-9
    pos = np.column_stack([2.0 * t, np.zeros(n), np.zeros(n)])
    quat = Rotation.from_euler("z", (0.1 * t)[:, None]).as_quat()
    return SimpleNamespace(stamps_ns=t_ns, positions=pos, quaternions=quat)


def _method(stamps_ns: np.ndarray, pos: np.ndarray, quat: np.ndarray) -> MethodTrajectory:
    n = len(stamps_ns)
    return MethodTrajectory("m", stamps_ns, np.zeros(n), None, pos, quat, None, np.zeros(n))


def test_known_offset_and_yaw_error_between_truth_samples() -> None:
    truth = _truth()
    # between the truth samples, and two stamps outside its span (not counted)
    stamps = np.concatenate([[0], 1_000_000_000 + np.arange(1, 79) * 250_000_000, [10**11]])
    t = (stamps - truth.stamps_ns[0]) * 1e-9
    offset = np.array([0.03, -0.04, 0.0])  # 5 cm
    pos = np.column_stack([2.0 * t, np.zeros(len(t)), np.zeros(len(t))]) + offset
    yaw_error = math.radians(0.5)
    quat = Rotation.from_euler("z", (0.1 * t + yaw_error)[:, None]).as_quat()
    got = position_errors({"m": _method(stamps, pos, quat)}, truth)["m"]
    assert got["samples"] == 78
    assert got["position_rms_m"] == pytest.approx(0.05, abs=1e-12)
    assert got["position_max_m"] == pytest.approx(0.05, abs=1e-12)
    assert got["orientation_rms_deg"] == pytest.approx(0.5, abs=1e-9)


def test_equals_scipy_slerp_and_product() -> None:
    rng = np.random.default_rng(7)
    truth = _truth()
    truth.quaternions = Rotation.random(len(truth.stamps_ns), random_state=rng).as_quat()
    stamps = np.sort(rng.integers(truth.stamps_ns[0], truth.stamps_ns[-1], 200))
    pos = rng.normal(size=(200, 3))
    quat = Rotation.random(200, random_state=rng).as_quat()
    got = position_errors({"m": _method(stamps, pos, quat)}, truth)["m"]
    tt = (truth.stamps_ns - truth.stamps_ns[0]) * 1e-9
    t = (stamps - truth.stamps_ns[0]) * 1e-9
    ref = Rotation.from_quat(quat) * Slerp(tt, Rotation.from_quat(truth.quaternions))(t).inv()
    want = math.sqrt(np.mean(np.degrees(ref.magnitude()) ** 2))
    assert got["orientation_rms_deg"] == want  # bit for bit
