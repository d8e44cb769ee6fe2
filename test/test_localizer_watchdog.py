"""The live node does not fail silently: start-up log, missing encoder data, bounded cost of
huge JointStates, exact output stamps. In-process rclpy on loopback DDS (see
test_localizer_node)."""

from __future__ import annotations

import math
import re
import time
import tracemalloc
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
from localizer_harness import (
    BASE,
    ORIGIN_LLA,
    RIGHT_RATE,
    WHEEL_RADIUS,
    Harness,
    ros_time,
)
from std_msgs.msg import Float64

from rail_localization.nodes import localizer_diagnostics as L  # noqa: N812
from rail_localization.ros_conversions import diagnostics_values
from rail_localization.track import load_track

WARN_AFTER, ERROR_AFTER = 0.3, 0.9  # s, shortened watchdog thresholds for these tests


@pytest.fixture
def make(
    context: Any, track_file: Path, monkeypatch: pytest.MonkeyPatch
) -> Iterator[Callable[..., Harness]]:
    monkeypatch.setattr(L, "ENCODER_WARN_AFTER", WARN_AFTER)
    monkeypatch.setattr(L, "ENCODER_ERROR_AFTER", ERROR_AFTER)
    made: list[Harness] = []

    def factory(**params: Any) -> Harness:
        h = Harness(
            context, {"track_file": str(track_file), **BASE, "diagnostics_period": 0.1, **params}
        )
        made.append(h)
        return h

    yield factory
    for h in made:
        h.close()


def _level(h: Harness) -> int:
    return int.from_bytes(h.diag[-1].status[0].level, "little")


def _wait_level(h: Harness, level: int, what: str) -> dict[str, str]:
    h.spin_until(lambda: bool(h.diag) and _level(h) == level, what, timeout=5.0)
    return diagnostics_values(h.diag[-1])


def test_startup_log_names_track_crs_first_point_landmarks_and_topics(make, track_file):
    h = make(initial_track_distance=5.0)
    lines = h.node.startup_lines()
    text = "\n".join(lines)
    track = load_track(track_file)
    assert f"track file {track_file.resolve()}" in lines[0]
    assert f"length {track.length:.3f} m" in text
    found = re.search(r"lat (-?[\d.]+) deg, lon (-?[\d.]+) deg", text)
    assert found is not None, text
    lat, lon = float(found[1]), float(found[2])
    assert lat == pytest.approx(ORIGIN_LLA[0], abs=1e-6)  # the helix starts at the origin
    assert lon == pytest.approx(ORIGIN_LLA[1], abs=1e-6)
    assert f"{len(track.landmarks)} landmarks" in text and len(track.landmarks) == 2
    assert "/joint_states (sensor_msgs/msg/JointState)" in text
    assert "'front_left_wheel_joint' (left)" in text
    assert "CRS" in text
    ticks = make(initial_track_distance=5.0, encoder_input="ticks")
    text = "\n".join(ticks.node.startup_lines())
    assert "/front_left/ticks, /front_right/ticks (std_msgs/msg/Int32)" in text


def test_no_encoder_data_warns_then_errors_naming_topic_and_type(make, capfd) -> None:
    h = make(initial_track_distance=5.0)
    # a publisher of the wrong type on the encoder topic (a participant of its own: one
    # participant holds one type per topic): named in the alarm
    other = rclpy.Context()
    rclpy.init(context=other)
    wrong_node = rclpy.create_node("wrong_type_publisher", context=other)
    wrong_node.create_publisher(Float64, "joint_states", 10)
    d = _wait_level(h, 1, "WARN without encoder data")
    message = h.diag[-1].status[0].message
    assert "no usable encoder message" in message and "/joint_states" in message
    assert "expected sensor_msgs/msg/JointState" in message
    assert d["encoder_alarm"].startswith("no usable encoder message")
    _wait_level(h, 1, "still WARN")
    d = _wait_level(h, 2, "ERROR after longer without encoder data")
    message = h.diag[-1].status[0].message
    assert "std_msgs/msg/Float64" in message  # the publisher seen on the topic
    assert "'front_left_wheel_joint', 'front_right_wheel_joint'" in message
    h.spin_for(0.3)
    err = capfd.readouterr().err
    assert err.count("no usable encoder message") == 1  # logged once, not every period
    # data arrives: the alarm clears, the log says so
    for k in range(3):
        h.pub_js.publish(h.joint_state(100.0 + 0.01 * k, 0.01 * k, 0.01 * k * RIGHT_RATE))
    h.spin_until(lambda: diagnostics_values(h.diag[-1])["encoder_alarm"] == "none", "alarm cleared")
    assert _level(h) in (0, 1)
    h.spin_for(0.2)
    assert "encoder messages arrive again" in capfd.readouterr().err
    wrong_node.destroy_node()
    rclpy.try_shutdown(context=other)


def test_wrong_joint_names_are_named_in_the_alarm(make) -> None:
    h = make(initial_track_distance=5.0, left_wheel_joint="fl", right_wheel_joint="fr")
    for k in range(30):
        h.pub_js.publish(h.joint_state(200.0 + 0.01 * k, 0.01 * k, 0.01 * k))
        h.spin_for(0.02)
    _wait_level(h, 2, "ERROR with unusable encoder messages")
    message = h.diag[-1].status[0].message
    assert "joints configured 'fl', 'fr'" in message
    assert "names seen ['front_left_wheel_joint', 'front_right_wheel_joint']" in message


@pytest.mark.slow
def test_huge_joint_states_cost_bounded_memory_and_log(make, capfd) -> None:
    h = make(initial_track_distance=5.0)
    n = 100_000
    tracemalloc.start()
    try:
        baseline = None
        for k in range(6):
            # a new name layout every message (a cache keyed by layout would keep each)
            names = [f"j{k}_{i}" for i in range(n)]
            if k % 2 == 0:
                names[0], names[-1] = "front_left_wheel_joint", "front_right_wheel_joint"
            msg = h.joint_state(300.0 + 0.01 * k, 0.0, 0.0)
            msg.name = names
            del names
            msg.position = [0.01 * k] * n
            if k % 2 == 0:
                msg.position[-1] = 0.01 * k * RIGHT_RATE
            before = h.node.counts["encoder_messages"]
            h.pub_js.publish(msg)
            h.spin_until(lambda b=before: h.node.counts["encoder_messages"] > b, f"message {k}")
            if k == 1:
                baseline = tracemalloc.get_traced_memory()[0]
        h.spin_for(0.3)
        grown = tracemalloc.get_traced_memory()[0] - baseline
    finally:
        tracemalloc.stop()
    # one message's names alone are ~6 MB of str objects (10^5 x ~57 B): none may be kept
    assert grown < 2 * 2**20, f"{grown / 2**20:.1f} MiB kept"
    err = capfd.readouterr().err
    assert len(err) < 20_000, f"{len(err)} bytes of log"
    assert "(100000 names)" in err
    d = diagnostics_values(h.diag[-1])
    assert len(d["joint_names_seen"]) < 2000
    assert int(d["dropped.joint_state_missing_joint"]) == 3
    assert len(h.odom) >= 2  # the messages that name both wheels are used


def test_odom_and_pose_carry_the_input_stamp_exactly(make) -> None:
    h = make(initial_track_distance=5.0)
    stamps = [ros_time(1750000000.005 + 0.01 * k) for k in range(20)]
    for k, st in enumerate(stamps):
        msg = h.joint_state(0.0, 0.02 * k, 0.02 * k * RIGHT_RATE)
        msg.header.stamp = st
        h.pub_js.publish(msg)
        h.spin_for(0.01)
    h.spin_until(lambda: len(h.odom) >= 20 and len(h.pose) >= 20, "odom")
    # track_distance is a topic of its own: let it drain until it stops growing for 0.3 s
    # (bounded), so its last message is there before the value is compared
    end, seen = time.monotonic() + 10.0, -1
    while len(h.s) != seen and time.monotonic() < end:
        seen = len(h.s)
        h.spin_for(0.3)
    got = [(o.header.stamp.sec, o.header.stamp.nanosec) for o in h.odom]
    assert got == [(s.sec, s.nanosec) for s in stamps]
    assert [(p.header.stamp.sec, p.header.stamp.nanosec) for p in h.pose] == got
    assert h.odom[-1].pose.pose.position.x != 0.0
    assert math.isfinite(h.s[-1]) and h.s[-1] == pytest.approx(
        5.0 + 0.02 * 19 * WHEEL_RADIUS, abs=1e-6
    )
    assert np.all(np.diff(h.s) > 0)


def test_fix_ahead_of_the_encoders_waits_for_them(make, track_file: Path, monkeypatch) -> None:
    """A landmark stamped 0.5 s after the newest encoder sample (the encoder queue lags
    under load) is held until the encoders reach its stamp, then placed right."""
    from geometry_msgs.msg import PointStamped
    from localizer_harness import reference_pipeline

    from rail_localization.nodes import localizer

    # the wall-clock bound of the hold, raised so that a loaded machine publishing the 50
    # encoder samples slowly does not release the fix early (the rule is what is tested)
    monkeypatch.setattr(localizer, "FIX_HOLD", 10.0)
    h = make(initial_track_distance=30.0)
    ref = reference_pipeline(h.params)
    t0, speed = 500.0, 1.0  # s, m/s
    stamps = t0 + 0.02 * np.arange(51)
    travel = speed * (stamps - t0)
    est_at = {}
    for t, d in zip(stamps, travel, strict=True):
        t_ns = round(float(t) * 1e9)
        sample = ref.on_joint_state(t_ns, d / WHEEL_RADIUS, d * RIGHT_RATE / WHEEL_RADIUS)
        if sample is not None:
            est_at[round(float(t), 3)] = ref.poses.build(sample)
    seen = est_at[round(t0 + 0.5, 3)]  # base_link where the landmark sees the trolley
    msg = PointStamped()
    msg.header.frame_id = "earth"
    msg.header.stamp = ros_time(t0 + 0.5)
    msg.point.x, msg.point.y, msg.point.z = (float(v) for v in seen.position)
    h.pub_js.publish(h.joint_state(t0, 0.0, 0.0))
    h.spin_until(lambda: h.node.counts["encoder_messages"] >= 1, "first encoder message")
    h.pub_landmark.publish(msg)  # arrives before the encoder samples of its time
    h.spin_for(0.2)  # received, but held: not handled before the encoders reach it
    assert h.node.counts["landmark_messages"] == 0
    for t, d in zip(stamps[1:], travel[1:], strict=True):
        h.pub_js.publish(h.joint_state(float(t), d / WHEEL_RADIUS, d * RIGHT_RATE / WHEEL_RADIUS))
        h.spin_for(0.005)
    h.spin_until(lambda: h.node.counts["landmark_messages"] == 1, "landmark handled")
    diag = h.node.pipeline.diagnostics
    assert diag.fixes_accepted == 1 and diag.fixes_rejected == 0
    assert abs(diag.last_innovation) < 0.01  # m: placed at its own time, not 0.5 m later
