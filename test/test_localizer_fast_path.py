"""The live node's per-message path (issue 19): messages filled in place from floats.

The node publishes from `PoseSolver.solve` floats into messages it reuses; these tests check
that every published number equals what the reference path gives: ``pipeline.poses.build``
(a `PoseEstimate`), `rc.odometry_msg`, `body_rate` and `rc.twist_covariance`, run on a
second pipeline fed the same messages. And the ROS-free pieces against their array
versions: `CovarianceBuilder.fill` vs `build`, `twist_variances` vs `twist_covariance`,
`body_rate_floats` vs `body_rate`.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from localizer_harness import WHEEL_RADIUS
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message, serialize_message
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import JointState

from rail_localization import inputs, stamps
from rail_localization import ros_conversions as rc
from rail_localization.nodes.localizer import LocalizerNode, body_rate, body_rate_floats
from rail_localization.pipeline import Pipeline
from rail_localization.pose_covariance import CovarianceBuilder
from rail_localization.track import load_track

JOINTS = ["front_left_wheel_joint", "front_right_wheel_joint"]
T0 = 1_700_000_000_000_000_000  # ns


# ---------------------------------------------------------------- ROS-free pieces


@pytest.mark.parametrize(
    ("orientation_sigma", "offset"),
    [(0.01, (0.0, 0.0, 0.0)), ((0.02, 0.005, 0.001), (0.0, 0.0, 0.0)), (0.01, (0.3, -0.1, 0.5))],
)
def test_covariance_fill_is_build(orientation_sigma: Any, offset: tuple[float, ...]) -> None:
    rng = np.random.default_rng(7)
    cov = CovarianceBuilder(
        cross_track_sigma=0.02, orientation_sigma=orientation_sigma, base_link_offset=offset
    )
    out = np.full(36, np.nan)  # every entry must be written
    for _ in range(50):
        rows = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
        tangent = rng.normal(size=3)
        tangent /= np.linalg.norm(tangent)
        pose = (*rng.normal(size=3) * 1e6, *rows.ravel(), *tangent)
        var = float(rng.uniform(-1e-4, 0.5))  # a negative variance is clipped at 0
        cov.fill(pose, var, out)
        np.testing.assert_array_equal(out, cov.build(pose, var).reshape(36))


def test_twist_variances_and_body_rate_floats() -> None:
    rng = np.random.default_rng(11)
    for _ in range(200):
        speed = float(rng.normal() * 3.0) if rng.uniform() > 0.1 else 0.0
        w = rng.normal(size=3) * 0.1
        sigma, o_sigma = float(rng.uniform(0.0, 0.1)), float(rng.uniform(0.0, 0.01))
        var = rc.twist_variances(
            speed, *map(float, w), speed_sigma=sigma, orientation_sigma=o_sigma
        )
        full = rc.twist_covariance(speed, w, speed_sigma=sigma, orientation_sigma=o_sigma)
        np.testing.assert_array_equal(np.diag(full), var)
        assert np.count_nonzero(full - np.diag(np.diag(full))) == 0
        q0, q1 = Rotation.random(2, random_state=int(rng.integers(1 << 30))).as_quat()
        dt = float(rng.uniform(1e-4, 0.1))
        np.testing.assert_array_equal(body_rate(q0, q1, dt), body_rate_floats(q0, q1, dt))
        # the rate turns q0 into q1 over dt (body frame: q1 = q0 ⊗ exp(w dt))
        rate = np.asarray(body_rate_floats(q0, q1, dt))
        turned = Rotation.from_quat(q0) * Rotation.from_rotvec(rate * dt)
        assert (turned.inv() * Rotation.from_quat(q1)).magnitude() < 1e-9
    assert body_rate_floats((0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0), 0.01) == (0.0, 0.0, 0.0)


def test_in_place_fills_set_every_field() -> None:
    msg = Odometry()
    msg.twist.covariance[:] = 5.0  # left over from a previous update: cleared
    rc.set_stamp(msg.header.stamp, 12 * stamps.NS_PER_S + 345)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 345)
    rc.fill_pose(msg.pose.pose, (1.0, 2.0, 3.0, 9.0), (0.0, 0.6, 0.0, 0.8))
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    assert (p.x, p.y, p.z, o.x, o.y, o.z, o.w) == (1.0, 2.0, 3.0, 0.0, 0.6, 0.0, 0.8)
    rc.fill_twist(msg.twist, -1.5, (0.1, 0.2, 0.3), (1.0, 2.0, 3.0, 4.0, 5.0, 6.0))
    assert msg.twist.twist.linear.x == -1.5
    a = msg.twist.twist.angular
    assert (a.x, a.y, a.z) == (0.1, 0.2, 0.3)
    np.testing.assert_array_equal(
        np.asarray(msg.twist.covariance).reshape(6, 6), np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    )


def test_odometry_bytes_are_the_middlewares_serialisation() -> None:
    """Filled in place, the bytes are rclpy's serialisation of the same message (up to
    the padding), field for field, however often the buffer is refilled."""
    rng = np.random.default_rng(3)
    raw = rc.OdometryBytes("earth", "base_link")
    for _ in range(20):
        ns = int(rng.integers(0, 2**31 - 1)) * stamps.NS_PER_S + int(rng.integers(0, 10**9))
        pos, quat = rng.normal(size=3) * 1e6, Rotation.random(random_state=rng).as_quat()
        speed, w, var = float(rng.normal()), rng.normal(size=3), rng.uniform(size=6)
        cov = rng.normal(size=36)
        raw.fill(ns, pos.tolist(), quat.tolist(), speed, w.tolist(), var.tolist())
        raw.pose_covariance[:] = cov
        msg = Odometry()
        rc.set_stamp(msg.header.stamp, ns)
        msg.header.frame_id, msg.child_frame_id = "earth", "base_link"
        rc.fill_pose(msg.pose.pose, pos.tolist(), quat.tolist())
        msg.pose.covariance = cov
        rc.fill_twist(msg.twist, speed, w.tolist(), var.tolist())
        data, want = raw.data(), serialize_message(msg)
        off = raw.offset  # the alignment padding before the doubles is left unspecified
        assert len(data) == len(want)
        assert data[:12] == want[:12] and data[off:] == want[off:]
        assert deserialize_message(raw.data(), Odometry) == msg


# ---------------------------------------------------------------- the node's messages


class Recorder:
    """Stands in for a publisher: keeps a copy of each message (the node reuses its own)."""

    def __init__(self) -> None:
        self.msgs: list[Any] = []

    def publish(self, msg: Any) -> None:
        if isinstance(msg, bytes):  # the node's serialised Odometry
            msg = deserialize_message(msg, Odometry)
        self.msgs.append(copy.deepcopy(msg))


def _joint_state(k: int, left: float, right: float, dt_ns: int = 1_000_000) -> JointState:
    ns = T0 + k * dt_ns
    msg = JointState(name=JOINTS, position=[left, right])
    msg.header.stamp = Time(sec=ns // stamps.NS_PER_S, nanosec=ns % stamps.NS_PER_S)
    return msg


def _drive(n: int) -> list[JointState]:
    """Wheel angles (rad) of a drive: speeding up, a right-wheel slip, a stop, reversing;
    stamps 1 ms apart with one 5 ms gap."""
    msgs, left, right, k = [], 0.0, 0.0, 0
    for i in range(n):
        v = 0.5 + 2.0 * i / n if i < 0.6 * n else 1.0 - 4.0 * (i - 0.6 * n) / n  # m/s
        step = v * 1e-3 / WHEEL_RADIUS
        left += step
        right += step * (1.00287 if not 100 <= i < 110 else 1.4)
        k += 5 if i == 50 else 1
        msgs.append(_joint_state(k, left, right))
    return msgs


@pytest.mark.parametrize(
    "extra",
    [{}, {"base_link_offset": [0.4, 0.0, 0.6]}],
    ids=["plain", "offset"],
)
def test_published_messages_equal_the_reference_path(
    context: Any, track_file: Path, extra: dict[str, Any]
) -> None:
    params = {
        "track_file": str(track_file),
        "wheel_radius": WHEEL_RADIUS,
        "wheelbase": 1.2,
        "initial_track_distance": 10.0,
        **extra,
    }
    node = LocalizerNode(
        context=context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()]
    )
    try:
        odom, pose, dist = Recorder(), Recorder(), Recorder()
        node.pub_odom, node.pub_pose, node.pub_s = odom, pose, dist  # type: ignore[assignment]
        node._heard = {"pose": 1, "track_distance": 1}  # as if both were subscribed
        callback = node._encoder_subs["joint_states"].callback
        msgs = _drive(400)
        bad = [
            JointState(name=JOINTS, position=[math.nan, 0.0]),
            JointState(name=["a", "b"], position=[0.0, 0.0]),
            JointState(name=JOINTS, position=[0.0]),
        ]
        for i, msg in enumerate(msgs):
            callback(msg)
            node._on_wake()  # the inbox's round ends, as the executor would run it
            if i == 200:
                for b in bad:
                    callback(b)
                    node._on_wake()
        assert node.dropped[inputs.NON_FINITE] == 1
        assert node.dropped[inputs.MISSING_JOINT] == 1
        assert node.dropped[inputs.MISMATCHED_LENGTHS] == 1

        # the reference: the same messages through a pipeline of its own, the array path
        ref = Pipeline(load_track(track_file), node.config)
        ref.initialise(s=10.0)
        cfg = node.config
        resolution = (
            2.0
            * math.pi
            * max(cfg.wheel_radius, cfg.right_wheel_radius or 0.0)
            / cfg.ticks_per_revolution
        )
        sigma = max(ref.model_sigmas.orientation[1:])
        expected, prev = [], None
        for msg in msgs:
            sample = ref.on_joint_state(
                stamps.of_time(msg.header.stamp), msg.position[0], msg.position[1]
            )
            if sample is None:
                continue
            est = ref.poses.build(sample)
            dt = stamps.to_seconds(est.stamp_ns - prev.stamp_ns) if prev is not None else 0.0
            w = body_rate(prev.quaternion, est.quaternion, dt) if dt > 0 else np.zeros(3)
            prev = est
            speed_sigma = cfg.scale_sigma * abs(est.speed) + (resolution / dt if dt > 0 else 0)
            tcov = rc.twist_covariance(
                est.speed, w, speed_sigma=speed_sigma, orientation_sigma=sigma
            )
            out = rc.odometry_msg(
                est, frame_id="earth", child_frame_id="base_link", angular=w, twist_cov=tcov
            )
            expected.append((out, rc.pose_stamped_msg(est, frame_id="earth"), est.s))
        assert len(expected) == len(msgs)  # one sample per message
        assert len(odom.msgs) == len(pose.msgs) == len(dist.msgs) == len(expected)
        assert any(m.twist.twist.linear.x < 0 for m in odom.msgs)  # the drive reversed
        for got, got_pose, got_s, (want, want_pose, want_s) in zip(
            odom.msgs, pose.msgs, dist.msgs, expected, strict=True
        ):
            assert got == want  # every field, covariances included, exactly
            assert got_pose == want_pose
            assert got_s.data == want_s
    finally:
        node.destroy_node()
