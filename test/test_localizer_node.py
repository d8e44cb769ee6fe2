"""The `localizer` node in-process: real rclpy, real DDS on loopback, one executor.

The node and a test node share a SingleThreadedExecutor on a Context of this module
(`localizer_harness.Harness`, the ``make`` fixture of conftest.py).
A drive along a helix (left rail: circle of radius R with a constant grade) is
published as JointState; every `odom` must equal the core Pipeline's estimate for the
same input. Bad messages are published and must be survived and counted.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from geometry_msgs.msg import PointStamped, PoseWithCovarianceStamped
from localizer_harness import (
    RADIUS,
    RIGHT_RATE,
    WHEEL_RADIUS,
    reference_pipeline,
    ros_time,
)
from sensor_msgs.msg import JointState, NavSatFix, NavSatStatus
from std_msgs.msg import Int32

from rail_localization import stamps
from rail_localization.geodesy import ecef_to_lla
from rail_localization.track import load_track

# ---------------------------------------------------------------- tests


def test_drive_along_helix_matches_core_pipeline(make, track_file: Path) -> None:
    s0 = 10.0
    h = make(initial_track_distance=s0)
    ref = reference_pipeline(h.params)
    track = load_track(track_file)
    t = 1_750_000_000.005 + np.arange(120) * 0.02  # today's epoch: float s are ~240 ns coarse
    travel = 2.0 * (t - t[0]) + 0.3 * np.sin(t - t[0])  # m along the left rail, speeds ~2 m/s
    left = travel / WHEEL_RADIUS
    right = travel * RIGHT_RATE / WHEEL_RADIUS
    expected = []
    for k in range(len(t)):
        h.pub_js.publish(h.joint_state(float(t[k]), float(left[k]), float(right[k])))
        est = ref.on_joint_state(
            stamps.of_time(ros_time(float(t[k]))), float(left[k]), float(right[k])
        )
        if est is not None:
            est = ref.poses.build(est)  # the pose stage, as the node runs it
            expected.append(est)
            n = len(expected)
            h.spin_until(
                lambda n=n: len(h.odom) >= n and len(h.s) >= n and len(h.pose) >= n, f"odom {k}"
            )
        else:
            h.spin_for(0.005)
    assert len(expected) >= len(t) - 1
    assert len(h.odom) == len(expected)
    for est, odom, pose, s in zip(expected, h.odom, h.pose, h.s, strict=True):
        assert odom.header.frame_id == "earth" and odom.child_frame_id == "base_link"
        assert pose.header.frame_id == "earth"
        assert stamps.of_time(odom.header.stamp) == est.stamp_ns  # exactly the input stamp
        assert odom.header.stamp == pose.header.stamp
        p = odom.pose.pose.position
        np.testing.assert_allclose([p.x, p.y, p.z], est.position, rtol=0, atol=1e-6)
        q = odom.pose.pose.orientation
        np.testing.assert_allclose([q.x, q.y, q.z, q.w], est.quaternion, atol=1e-12)
        cov = np.asarray(odom.pose.covariance).reshape(6, 6)
        np.testing.assert_allclose(cov, est.covariance, rtol=1e-12, atol=1e-15)
        assert np.all(np.diag(cov) > 0) and np.allclose(cov, cov.T)
        assert odom.twist.twist.linear.x == pytest.approx(est.speed)
        tcov = np.asarray(odom.twist.covariance).reshape(6, 6)
        assert np.all(np.diag(tcov) > 0)
        assert s == pytest.approx(est.s)
    # the estimate followed the drive: s and position on the helix
    final = expected[-1]
    assert final.s == pytest.approx(s0 + travel[-1], abs=0.05)
    assert np.linalg.norm(final.position - track.position(final.s)) < 5.0
    # yaw rate of a circle of radius R at speed v is v / R about body z (up)
    w = [o.twist.twist.angular for o in h.odom[20:]]
    v = [o.twist.twist.linear.x for o in h.odom[20:]]
    np.testing.assert_allclose([a.z for a in w], np.array(v) / RADIUS, rtol=0.1, atol=2e-3)


def test_ticks_input_publishes_on_left_ticks(make, track_file: Path) -> None:
    h = make(initial_track_distance=20.0, encoder_input="ticks", ticks_per_revolution=16000)
    calls: list[tuple[int, str, int]] = []
    on_ticks = h.node.pipeline.on_ticks

    def recording(stamp: int, wheel: str, ticks: int) -> Any:
        calls.append((stamp, wheel, ticks))
        return on_ticks(stamp, wheel, ticks)

    h.node.pipeline.on_ticks = recording  # the node's input to the core, as it was stamped
    per_m = 16000 / (2 * math.pi * WHEEL_RADIUS)
    start = 2**31 - 2000  # the counters wrap at 32 bits during the drive
    for k in range(40):
        d = 0.02 * k
        left = (start + int(d * per_m) + 2**31) % 2**32 - 2**31
        right = (start + int(d * RIGHT_RATE * per_m) + 2**31) % 2**32 - 2**31
        h.pub_right.publish(Int32(data=right))
        h.pub_left.publish(Int32(data=left))
        h.spin_for(0.01)
    h.spin_until(lambda: len(h.s) >= 40 and len(h.odom) >= 40, "odom from ticks")
    ref = reference_pipeline(h.params)
    expected = [e.s for e in (ref.on_ticks(*c) for c in calls) if e is not None]
    np.testing.assert_allclose(h.s, expected, rtol=0, atol=1e-9)
    assert [c[1] for c in calls].count("left") == 40
    # Int32 carries no stamp: both wheels are stamped on receipt, so the right wheel's
    # interpolation to the left stamps jitters with the executor; the core then flags slip
    # and integrates one wheel. Hence a loose bound, not the tick resolution.
    assert h.s[0] == 20.0
    assert h.s[-1] - 20.0 == pytest.approx(0.02 * 39, rel=0.25)
    assert np.all(np.diff(h.s) > 0)
    diag = h.node.pipeline.diagnostics
    assert diag.glitches == 0 and diag.resets == 0  # the 32-bit wrap is no glitch
    assert all(o.child_frame_id == "base_link" for o in h.odom)


def test_nothing_published_before_initialisation_then_fix(make, track_file: Path) -> None:
    h = make()
    track = load_track(track_file)
    for k in range(10):
        h.pub_js.publish(h.joint_state(2000.0 + 0.01 * k, 0.01 * k, 0.01 * k * RIGHT_RATE))
    d = h.diagnostics_after(0)
    assert d["initialised"] == "false"
    assert h.diag[-1].status[0].level == b"\x01"  # WARN while waiting
    assert h.odom == [] and h.pose == [] and h.s == []
    lat, lon, alt = ecef_to_lla(track.position(50.0))
    fix = NavSatFix(latitude=float(lat), longitude=float(lon), altitude=float(alt))
    fix.status.status = NavSatStatus.STATUS_FIX
    fix.header.stamp = ros_time(2000.2)
    h.pub_fix.publish(fix)
    h.spin_until(lambda: h.node.pipeline.initialised, "initialisation from fix")
    h.pub_js.publish(h.joint_state(2000.3, 1.0, RIGHT_RATE))
    h.spin_until(lambda: len(h.s) >= 1, "odom after fix")
    assert h.s[0] == pytest.approx(50.0 + 0.91 * WHEEL_RADIUS, abs=0.2)
    assert h.diagnostics_after(0)["initialised"] == "true"


def test_initialpose_initialises(make, track_file: Path) -> None:
    h = make()
    track = load_track(track_file)
    msg = PoseWithCovarianceStamped()
    msg.header.frame_id = "earth"
    msg.header.stamp = ros_time(3000.0)
    x, y, z = track.position(80.0)
    msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = x, y, z
    msg.pose.pose.orientation.w = 1.0
    h.pub_initial.publish(msg)
    h.spin_until(lambda: h.node.pipeline.initialised, "initialisation from initialpose")
    h.pub_js.publish(h.joint_state(3000.1, 0.0, 0.0))
    h.pub_js.publish(h.joint_state(3000.2, 1.0, RIGHT_RATE))
    h.spin_until(lambda: len(h.s) >= 1, "odom after initialpose")
    assert h.s[-1] == pytest.approx(80.0, abs=0.3)


def test_bad_messages_are_survived_and_counted(make, track_file: Path) -> None:
    h = make(initial_track_distance=30.0)
    track = load_track(track_file)
    t0 = 4000.0
    h.pub_js.publish(h.joint_state(t0, 0.0, 0.0))
    h.pub_js.publish(h.joint_state(t0 + 0.01, 0.1, 0.1 * RIGHT_RATE))
    h.spin_until(lambda: len(h.odom) >= 2 and len(h.s) >= 2, "first odoms")
    bad = [
        h.joint_state(t0 + 0.02, math.nan, 0.2),  # non-finite
        h.joint_state(t0 + 0.03, math.inf, 0.2),  # non-finite
        h.joint_state(t0 + 0.04, 0.2, 0.2, names=("a", "b")),  # missing joints
        JointState(
            name=["front_left_wheel_joint", "front_right_wheel_joint"], position=[0.2]
        ),  # mismatched lengths
        h.joint_state(t0 - 1.0, 0.2, 0.2),  # stamp backwards
    ]
    for msg in bad:
        h.pub_js.publish(msg)
        h.spin_for(0.02)
    no_fix = NavSatFix(latitude=48.0, longitude=11.0, altitude=0.0)
    no_fix.status.status = NavSatStatus.STATUS_NO_FIX
    h.pub_fix.publish(no_fix)
    nan_fix = NavSatFix(latitude=math.nan, longitude=11.0, altitude=0.0)
    nan_fix.status.status = NavSatStatus.STATUS_FIX
    h.pub_fix.publish(nan_fix)
    h.pub_fix.publish(NavSatFix(latitude=48.0, longitude=11.0))  # status UNKNOWN by default
    far = PointStamped()
    far.header.frame_id = "base_link"
    far.header.stamp = ros_time(t0 + 0.05)
    far.point.x, far.point.y = 10.0, 40.0  # nowhere near a surveyed target
    h.pub_landmark.publish(far)
    nan_landmark = PointStamped()
    nan_landmark.header.frame_id = "earth"
    nan_landmark.point.x = math.nan
    h.pub_landmark.publish(nan_landmark)
    wrong = PoseWithCovarianceStamped()
    wrong.header.frame_id = "map"
    h.pub_initial.publish(wrong)
    h.spin_for(0.2)
    # still alive and still right: the next good message is used
    h.pub_js.publish(h.joint_state(t0 + 0.1, 1.0, RIGHT_RATE))
    h.spin_until(lambda: len(h.odom) >= 3 and len(h.s) >= 3, "odom after bad messages")
    assert h.s[-1] == pytest.approx(30.0 + WHEEL_RADIUS, abs=1e-6)
    assert len(h.odom) == 3
    d = h.diagnostics_after(0)
    assert int(d["dropped.non_finite"]) == 4
    assert int(d["dropped.joint_state_missing_joint"]) == 1
    assert int(d["dropped.joint_state_mismatched_lengths"]) == 1
    assert int(d["dropped.stamp_backwards"]) == 1
    assert int(d["dropped.navsat_no_fix"]) == 1
    assert int(d["dropped.initialpose_wrong_frame"]) == 1
    assert sum(int(v) for k, v in d.items() if k.startswith("dropped.landmark_")) == 1
    assert int(d["dropped.navsat_status_unknown"]) == 1
    assert int(d["dropped_messages"]) == 11
    assert h.diag[-1].status[0].level in (b"\x00", b"\x01")  # OK / WARN, never ERROR
    assert d["initialised"] == "true"
    assert track.contains(float(h.s[-1]))
