"""What the `localizer` node tests share: a helix track, the in-process harness (the node
and a test node with publishers and recorders on one executor), the core pipeline the node
must match, and a `Spinner` for any test object that spins an executor until a condition.

The pytest fixtures over these (``context``, ``track_file``, ``make``) are in conftest.py.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState, NavSatFix
from std_msgs.msg import Float64, Int32

from rail_localization.geodesy import enu_basis, lla_to_ecef
from rail_localization.nodes.localizer import LocalizerNode
from rail_localization.params import settings_from_values
from rail_localization.pipeline import Pipeline
from rail_localization.ros_conversions import diagnostics_values
from rail_localization.track import load_track, write_track

RADIUS = 150.0  # m, left rail
GAUGE = 1.435  # m, rail centre to rail centre (close enough for a model)
GRADE = 0.01
LENGTH = 250.0  # m of left rail surveyed
WHEEL_RADIUS = 0.1
ORIGIN_LLA = (48.1, 11.5, 520.0)
TARGET_OFFSET = 3.0  # m, surveyed targets this far to the right of the left rail
TIMEOUT = 5.0  # s, any single wait


def helix_at(radius: float, theta: np.ndarray) -> np.ndarray:
    """ECEF points at angles theta (rad) of a counter-clockwise circle of ``radius`` in the
    local ENU plane at ORIGIN_LLA, rising GRADE × RADIUS per radian (both rails alike)."""
    theta = np.asarray(theta, dtype=float)
    enu = np.stack(
        [radius * np.sin(theta), RADIUS - radius * np.cos(theta), GRADE * RADIUS * theta], axis=-1
    )
    origin = lla_to_ecef(*ORIGIN_LLA)
    return origin + enu @ enu_basis(origin)


def arc_per_radian(radius: float) -> float:
    """Helix arc length per radian (m) at ``radius``."""
    return math.hypot(radius, GRADE * RADIUS)


def write_helix_track(path: Path) -> Path:
    """Track file: left rail inside (radius RADIUS), right rail GAUGE outside, two targets
    TARGET_OFFSET right of the left rail at s = 60 m and 140 m."""
    theta = np.arange(0.0, LENGTH / arc_per_radian(RADIUS), 1.0 / RADIUS)
    targets = [
        {
            "id": f"T{i}",
            "position": helix_at(RADIUS + TARGET_OFFSET, s / arc_per_radian(RADIUS)).tolist(),
        }
        for i, s in enumerate((60.0, 140.0), start=1)
    ]
    write_track(
        path, left=helix_at(RADIUS, theta), right=helix_at(RADIUS + GAUGE, theta), landmarks=targets
    )
    return path


RIGHT_RATE = arc_per_radian(RADIUS + GAUGE) / arc_per_radian(RADIUS)
"""Right-rail travel per left-rail travel: the right wheel rolls on the outer rail."""


class Spinner:
    """Spins ``self.executor`` (set by the subclass) until a condition or for a while;
    ``timeout``: the default longest single wait (s)."""

    executor: Any
    timeout: float = TIMEOUT

    def spin_until(self, cond: Callable[[], bool], what: str, timeout: float | None = None) -> None:
        """Spin until ``cond()``; AssertionError naming ``what`` after ``timeout`` s."""
        end = time.monotonic() + (self.timeout if timeout is None else timeout)
        while not cond():
            if time.monotonic() > end:
                raise AssertionError(f"timed out waiting for {what}")
            self.executor.spin_once(timeout_sec=0.01)

    def spin_for(self, seconds: float) -> None:
        """Spin for ``seconds`` (s) of wall time."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)


BASE = {"wheel_radius": WHEEL_RADIUS, "wheelbase": 1.2, "diagnostics_period": 0.2}


class Harness(Spinner):
    """The node under test, a test node with publishers and recorders, one executor."""

    def __init__(
        self, context: Any, params: dict[str, Any], executor: Any = SingleThreadedExecutor
    ) -> None:
        """``executor``: the executor class both nodes run on."""
        self.params = params
        self.node = LocalizerNode(
            context=context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()]
        )
        self.test = rclpy.create_node("localizer_test_driver", context=context)
        self.executor = executor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.test)
        t = self.test
        self.pub_js = t.create_publisher(JointState, "joint_states", qos_profile_sensor_data)
        self.pub_left = t.create_publisher(Int32, "front_left/ticks", qos_profile_sensor_data)
        self.pub_right = t.create_publisher(Int32, "front_right/ticks", qos_profile_sensor_data)
        self.pub_landmark = t.create_publisher(PointStamped, "landmarks", 10)
        self.pub_fix = t.create_publisher(NavSatFix, "fix", 10)
        self.pub_initial = t.create_publisher(PoseWithCovarianceStamped, "initialpose", 10)
        self.odom: list[Odometry] = []
        self.pose: list[PoseStamped] = []
        self.s: list[float] = []
        self.diag: list[DiagnosticArray] = []
        t.create_subscription(Odometry, "odom", self.odom.append, 100)
        t.create_subscription(PoseStamped, "pose", self.pose.append, 100)
        t.create_subscription(Float64, "track_distance", lambda m: self.s.append(m.data), 100)
        t.create_subscription(DiagnosticArray, "/diagnostics", self.diag.append, 10)
        encoders = (
            [self.pub_js]
            if params.get("encoder_input", "joint_state") == "joint_state"
            else [self.pub_left, self.pub_right]
        )
        pubs = [*encoders, self.pub_landmark, self.pub_fix, self.pub_initial]
        self.spin_until(
            lambda: (
                all(p.get_subscription_count() > 0 for p in pubs)
                and self.test.count_publishers("odom") > 0
                and self.test.count_publishers("/diagnostics") > 0
            ),
            "discovery",
        )
        # matched subscriptions on both sides: give the reverse direction a moment too
        self.spin_for(0.1)

    def joint_state(
        self,
        stamp: float,
        left: float,
        right: float,
        names: tuple[str, ...] = ("front_left_wheel_joint", "front_right_wheel_joint"),
    ) -> JointState:
        msg = JointState(name=list(names), position=[left, right][: len(names)])
        msg.header.stamp = ros_time(stamp)
        return msg

    def diagnostics_after(self, count_before: int) -> dict[str, str]:
        """Values of a /diagnostics message published after all that was sent so far."""
        n = len(self.diag)
        self.spin_until(lambda: len(self.diag) > n + 1, "diagnostics")
        return diagnostics_values(self.diag[-1])

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.test.destroy_node()


def ros_time(t: float) -> Time:
    """builtin_interfaces/Time of ``t`` (s since the epoch)."""
    sec = math.floor(t)
    return Time(sec=int(sec), nanosec=round((t - sec) * 1e9))


def reference_pipeline(params: dict[str, Any]) -> Pipeline:
    """The core pipeline the node of these ``params`` runs, initialised as the node is."""
    settings = settings_from_values(params)
    pipe = Pipeline(load_track(settings.track_path), settings.pipeline)
    if settings.initial_track_distance is not None:
        pipe.initialise(s=settings.initial_track_distance)
    return pipe
