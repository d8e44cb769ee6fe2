"""The `localizer` on its own executor (rclpy's EventsExecutor, as `localizer.spin` runs it)
with a backlog: a burst of JointStates queued before the node runs. The middleware keeps the
newest ENCODER_DEPTH, the node coalesces those (`localizer_inbox`), and no travel is lost:
the last odom is the core Pipeline's estimate after every message of the burst."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from localizer_harness import (
    BASE,
    RIGHT_RATE,
    WHEEL_RADIUS,
    Harness,
    reference_pipeline,
    ros_time,
)
from rclpy.experimental import EventsExecutor
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import JointState

from rail_localization import stamps
from rail_localization.nodes.localizer import ENCODER_DEPTH
from rail_localization.nodes.localizer_inbox import COALESCED

BURST = 80  # JointStates, more than the node's encoder queue depth: DDS keeps the newest


def test_a_burst_is_coalesced_and_loses_no_travel(context: Any, track_file: Path) -> None:
    h = Harness(
        context,
        {"track_file": str(track_file), **BASE, "initial_track_distance": 20.0},
        executor=EventsExecutor,
    )
    # a round from the first message on (the node's idle_gap would start one only for a
    # message right after a handler: timing this test does not control)
    h.node.inbox.idle_gap = None
    try:
        burst_qos = QoSProfile(
            history=qos_profile_sensor_data.history,
            depth=1000,  # the publisher keeps the whole burst until it is sent
            reliability=qos_profile_sensor_data.reliability,
            durability=qos_profile_sensor_data.durability,
        )
        pub = h.test.create_publisher(JointState, "joint_states", burst_qos)
        h.spin_until(lambda: pub.get_subscription_count() > 0, "discovery of the burst")
        ref = reference_pipeline(h.params)
        t = 1_750_000_000.0 + np.arange(BURST) * 0.005  # 200 Hz stamps
        travel = 2.0 * (t - t[0])  # m, 2 m/s
        expected = None
        for k in range(BURST):
            left, right = travel[k] / WHEEL_RADIUS, travel[k] * RIGHT_RATE / WHEEL_RADIUS
            pub.publish(h.joint_state(float(t[k]), float(left), float(right)))
            est = ref.on_joint_state(stamps.of_time(ros_time(float(t[k]))), left, right)
            if est is not None:
                expected = ref.poses.build(est)
            if k == 0:  # the stream's first reading (the baseline) is taken before the burst
                h.spin_until(lambda: len(h.odom) == 1, "the odom of the first message")
        assert expected is not None
        time.sleep(0.5)  # the whole burst reaches the node's queue before it runs
        last_ns = stamps.of_time(ros_time(float(t[-1])))
        h.spin_until(
            lambda: bool(h.odom) and stamps.of_time(h.odom[-1].header.stamp) == last_ns,
            "the odom of the burst's last message",
            timeout=20.0,
        )
        h.spin_until(lambda: len(h.s) == len(h.odom), "track_distance of every odom")
        got = [stamps.of_time(m.header.stamp) for m in h.odom]
        assert np.all(np.diff(got) > 0)  # handled in arrival order, none twice
        coalesced = h.node.counts[COALESCED]
        assert coalesced > 0  # there was a backlog, and it was cut short
        assert len(h.odom) - 1 + coalesced <= ENCODER_DEPTH  # the rest dropped in DDS
        p = h.odom[-1].pose.pose.position
        np.testing.assert_allclose([p.x, p.y, p.z], expected.position, atol=1e-6)
        assert h.s[-1] == pytest.approx(expected.s, abs=1e-9)
    finally:
        h.close()
