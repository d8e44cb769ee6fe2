"""The `localizer` node's `imu` subscription (shape matching with the gyro): a published
sensor_msgs/Imu reaches `Pipeline.on_imu` and its yaw the shape matcher."""

from __future__ import annotations

import math

import pytest
from localizer_harness import ros_time
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Imu


def _imu(stamp: float, rate: float) -> Imu:
    msg = Imu()
    msg.header.stamp = ros_time(stamp)
    msg.header.frame_id = "base_link"
    msg.angular_velocity.z = rate
    return msg


def test_imu_reaches_the_pipeline_and_the_matcher(make) -> None:
    h = make(initial_track_distance=50.0, shape_matching=True, use_imu=True)
    pub = h.test.create_publisher(Imu, "imu", qos_profile_sensor_data)
    h.spin_until(lambda: pub.get_subscription_count() > 0, "imu discovery")
    h.spin_for(0.1)
    pipe = h.node.pipeline
    bias = 1e-3  # rad/s: standing still, the gyro reads its bias
    t0 = 1_750_000_000.0
    n = 80  # 1.6 s of readings at 50 Hz
    for k in range(n):
        t = t0 + 0.02 * k
        pub.publish(_imu(t, bias))
        h.spin_until(lambda k=k: pipe.diagnostics.imu_messages > k, f"imu {k}")
        h.pub_js.publish(h.joint_state(t, 1.0, 1.0))  # standstill
        h.spin_until(lambda k=k: len(h.odom) >= k, f"odom {k}")
    assert h.node.counts["imu_messages"] == n
    assert pipe.diagnostics.imu_messages == n
    # the integrated yaw reached the matcher: at standstill it estimates the bias from it
    # (prior 2e-4 rad/s, 1 s of readings with arw 4.4e-5 rad/√s: gain 0.95)
    assert pipe.shape is not None
    assert pipe.shape.bias.x == pytest.approx(bias * 0.954, rel=0.02)
    pub.publish(_imu(t0 + 0.02 * n, math.nan))
    h.spin_until(lambda: h.node.dropped["imu_non_finite"] == 1, "non-finite imu dropped")
    assert pipe.diagnostics.imu_messages == n
    values = h.diagnostics_after(0)
    assert float(values["gyro_bias"]) == pytest.approx(pipe.shape.bias.x, rel=1e-4)
    assert values["dropped.imu_non_finite"] == "1"


def test_no_imu_subscription_unless_enabled(make) -> None:
    h = make(initial_track_distance=50.0, shape_matching=True)
    h.spin_for(0.2)
    assert h.test.count_subscribers("imu") == 0
    assert h.node.pipeline.on_imu(1, 0.1) is False  # use_imu off: the pipeline ignores it
