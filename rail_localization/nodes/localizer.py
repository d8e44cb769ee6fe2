"""The live `localizer` node: encoders, landmarks and fixes in; 6-DoF pose on the rail out.

Thin glue over `rail_localization.pipeline.Pipeline`: messages are checked, converted to
plain values and handed to the pipeline; its estimates are published as `odom`, `pose` and
`track_distance` at every encoder update once initialised; `/diagnostics` on a timer.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import JointState, NavSatFix
from std_msgs.msg import Float64, Int32

from rail_localization import inputs, reasons, stamps
from rail_localization import ros_conversions as rc
from rail_localization.params import (
    SPECS,
    check_initial_track_distance,
    declare_parameters,
    validate_value,
)
from rail_localization.pipeline import Pipeline
from rail_localization.track import load_track

USAGE = """\
localizer: live rail localization on a georeferenced track model (ROS 2 node `localizer`).

usage: localizer [-h] --ros-args --params-file LINE.yaml [-p name:=value ...]

Subscribes joint_states (or front_left/ticks, front_right/ticks), landmarks, fix, initialpose;
publishes odom, pose, track_distance and /diagnostics. Parameters (see README): track_file
(required), wheel_radius, right_wheel_radius, ticks_per_revolution, encoder_input, left_wheel_joint,
right_wheel_joint, wheelbase, initial_track_distance, frame_id, child_frame_id, base_link_offset,
max_speed, slip_threshold, scale_sigma, scale_random_walk, random_walk, landmark_sigma,
gnss_sigma, gate_probability, landmark_match_radius, cross_track_sigma, orientation_sigma, fuse,
diagnostics_period.
"""

NODE_NAME = "localizer"
DIAGNOSTIC_NAME = "rail_localization: localizer"
ENCODER_DEPTH = 100  # sensor-data QoS (best effort) with room for bursts at 1 kHz
DRAIN_MAX = 50  # queued JointStates handled per executor wake
LOG_PERIOD = 1.0  # s, at most one log line per rejection reason per period


def body_rate(q0: Sequence[float], q1: Sequence[float], dt: float) -> np.ndarray:
    """Body angular velocity (rad/s, in the frame of q1's body) rotating xyzw q0 into q1 in dt s."""
    x0, y0, z0, w0 = (-q0[0], -q0[1], -q0[2], q0[3])  # conjugate of q0
    x1, y1, z1, w1 = q1
    # q = conj(q0) ⊗ q1: the rotation from the old body to the new body.
    w = w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1
    x = w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1
    y = w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1
    z = w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-15 or dt <= 0.0:
        return np.zeros(3)
    angle = 2.0 * math.atan2(n, w)
    return np.array([x, y, z]) * (angle / (n * dt))


def _scalars(obj: Any) -> dict[str, Any]:
    """The scalar fields of a diagnostics object (dataclass, plain object or mapping)."""
    if obj is None:
        return {}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        items = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    elif isinstance(obj, dict):
        items = dict(obj)
    else:
        items = {k: v for k, v in vars(obj).items() if not k.startswith("_")}
    out: dict[str, Any] = {}
    for k, v in items.items():
        if isinstance(v, (bool, int, float, str, np.integer, np.floating)) or v is None:
            out[k] = "none" if v is None else v
        elif isinstance(v, dict):
            out.update({f"{k}.{kk}": vv for kk, vv in v.items()})
    return out


class LocalizerNode(Node):
    """ROS 2 node `localizer`; raises ParameterError / TrackFileError on bad configuration."""

    def __init__(self, node_name: str = NODE_NAME, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self.settings = declare_parameters(self)
        s = self.settings
        self.track = load_track(s.track_path)
        check_initial_track_distance(s.initial_track_distance, self.track.length)
        self.config = s.pipeline
        self.pipeline = Pipeline(self.track, self.config)
        self.dropped: Counter[str] = Counter()
        self.counts: Counter[str] = Counter()
        self._last_log: dict[str, float] = {}
        self._prev: Any = None  # last published estimate, for the body rates
        self._period_counts = (0, 0, 0)  # encoder messages, rejected, published: last report
        self._joint_index: dict[tuple[str, ...], tuple[int, int] | None] = {}
        radius = max(self.config.wheel_radius, self.config.right_wheel_radius or 0.0)
        self._resolution = 2.0 * math.pi * radius / self.config.ticks_per_revolution

        self.pub_odom = self.create_publisher(Odometry, "odom", 10)
        self.pub_pose = self.create_publisher(PoseStamped, "pose", 10)
        self.pub_s = self.create_publisher(Float64, "track_distance", 10)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)

        sensor = QoSProfile(
            history=qos_profile_sensor_data.history,
            depth=ENCODER_DEPTH,
            reliability=qos_profile_sensor_data.reliability,
            durability=qos_profile_sensor_data.durability,
        )
        if s.encoder_input == "joint_state":
            self._js_sub = self.create_subscription(
                JointState, "joint_states", self._on_joint_states, sensor)
        else:
            # right first: when both counters are waiting, the executor takes them in this
            # order, and the core combines a left sample best once the right one is in
            self.create_subscription(
                Int32, "front_right/ticks", lambda m: self._on_ticks("right", m), sensor)
            self.create_subscription(
                Int32, "front_left/ticks", lambda m: self._on_ticks("left", m), sensor)
        self.create_subscription(PointStamped, "landmarks", self._on_landmark, 10)
        self.create_subscription(NavSatFix, "fix", self._on_fix, 10)
        self.create_subscription(
            PoseWithCovarianceStamped, "initialpose", self._on_initial_pose, 10)

        self._diag_timer = self.create_timer(s.diagnostics_period, self.publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        if s.initial_track_distance is not None:
            self.pipeline.initialise(s=s.initial_track_distance)
            self.get_logger().info(
                f"initialised at s = {s.initial_track_distance:.3f} m on {s.track_path.name}")
        else:
            self.get_logger().info(
                f"track {s.track_path.name} ({self.track.length:.1f} m) loaded; waiting for "
                "fix or initialpose")

    # ------------------------------------------------------------ helpers

    def _reject(self, reason: str, detail: str) -> None:
        self.dropped[reason] += 1
        now = time.monotonic()
        if now - self._last_log.get(reason, -math.inf) >= LOG_PERIOD:
            self._last_log[reason] = now
            self.get_logger().warning(
                f"dropped message ({reason}): {detail} [{self.dropped[reason]} so far]")

    def _stamp(self, stamp_msg: Any) -> int:
        """The message stamp in int ns, or the clock's now when the stamp is zero."""
        if stamps.is_zero(stamp_msg):
            return int(self.get_clock().now().nanoseconds)
        return stamps.of_time(stamp_msg)

    def _call(self, reason: str, fn: Any, *args: Any, **kw: Any) -> Any:
        """Call the pipeline; a ValueError (bad input) or any other error drops the message."""
        out = None
        try:
            out = fn(*args, **kw)
        except ValueError as exc:
            self._reject(reason, str(exc))
        except Exception as exc:  # a trolley node keeps running; the error is logged
            self._reject("internal_error", f"{type(exc).__name__}: {exc}")
        p = self.pipeline
        if out is None and (rej := p.take_rejection()) is not None:  # e.g. a stamp outlier
            self._reject(*rej)
        if p.diagnostics.events:  # e.g. a re-baselined stamp stream
            for event in p.take_events():
                self.get_logger().warning(event)
        return out

    def _outcome(self, kind: str, outcome: Any) -> None:
        if outcome is None:
            return
        accepted = getattr(outcome, "accepted", None)
        if accepted is None and isinstance(outcome, bool):
            accepted = outcome
        if accepted:
            self.counts[f"{kind}_accepted"] += 1
        elif not self.config.fuse:
            self.counts[f"{kind}_not_fused"] += 1
        else:
            why = str(getattr(outcome, "reason", None) or "rejected")
            self._reject(f"{kind}_{reasons.slug(why)}", f"{kind} fix not used: {why}")


    # ------------------------------------------------------------ encoders

    def _on_joint_states(self, msg: Any) -> None:
        """Handle one JointState, then the ones already queued behind it: one executor wake
        per burst instead of one per message keeps up with 1 kHz encoders."""
        self._on_joint_state(msg)
        sub = self._js_sub
        for _ in range(DRAIN_MAX):
            try:
                with sub.handle:
                    taken = sub.handle.take_message(sub.msg_type, sub.raw)
            except Exception:  # an rclpy without this internal API: the executor takes them
                return
            if taken is None:
                return
            self._on_joint_state(taken[0])

    def _on_joint_state(self, msg: Any) -> None:
        self.counts["encoder_messages"] += 1
        names, positions = tuple(msg.name), msg.position
        if names in self._joint_index:
            idx = self._joint_index[names]
        else:
            s = self.settings
            idx = inputs.joint_indices(names, s.left_wheel_joint, s.right_wheel_joint)
            if len(self._joint_index) < 64:  # a few name layouts, cached
                self._joint_index[names] = idx
        ok = idx is not None and len(positions) == len(names)
        left = float(positions[idx[0]]) if ok and idx is not None else math.nan
        right = float(positions[idx[1]]) if ok and idx is not None else math.nan
        reason = inputs.first(inputs.joint_state_reasons(
            len(names), len(positions), idx is not None, left, right))
        if reason is not None:
            detail = {
                inputs.MISMATCHED_LENGTHS: f"{len(names)} names but {len(positions)} positions",
                inputs.MISSING_JOINT: f"names {list(names)} lack "
                f"{self.settings.left_wheel_joint!r} or {self.settings.right_wheel_joint!r}",
            }.get(reason, f"wheel angles {left}, {right}")
            self._reject(reason, detail)
            return
        stamp = self._stamp(msg.header.stamp)
        est = self._call("encoder_rejected", self.pipeline.on_joint_state, stamp, left, right)
        self._publish(est)

    def _on_ticks(self, wheel: str, msg: Any) -> None:
        self.counts["encoder_messages"] += 1
        stamp = int(self.get_clock().now().nanoseconds)  # Int32 carries no stamp
        est = self._call("encoder_rejected", self.pipeline.on_ticks, stamp, wheel,
                         int(msg.data))
        if wheel == "left":
            self._publish(est)

    def _publish(self, sample: Any) -> None:
        if sample is None or not self.pipeline.initialised:
            return
        est = self.pipeline.poses.build(sample)  # the pose stage, per sample
        s = self.settings
        prev, self._prev = self._prev, est
        dt = stamps.to_seconds(est.stamp_ns - prev.stamp_ns) if prev is not None else 0.0
        angular = body_rate(prev.quaternion, est.quaternion, dt) if dt > 0 else np.zeros(3)
        speed_sigma = self.config.scale_sigma * abs(est.speed) + (
            self._resolution / dt if dt > 0 else 0.0)
        twist_cov = rc.twist_covariance(
            est.speed, angular, speed_sigma=speed_sigma,
            orientation_sigma=max(self.pipeline.model_sigmas.orientation[1:]))  # pitch, yaw
        self.pub_odom.publish(rc.odometry_msg(
            est, frame_id=s.frame_id, child_frame_id=s.child_frame_id, angular=angular,
            twist_cov=twist_cov))
        # Building a message costs tens of µs at 1 kHz: the derived topics only when heard.
        if self.pub_pose.get_subscription_count():
            self.pub_pose.publish(rc.pose_stamped_msg(est, frame_id=s.frame_id))
        if self.pub_s.get_subscription_count():
            self.pub_s.publish(rc.float64_msg(est.s))
        self.counts["published"] += 1
        if est.at_end:
            self.counts["end_of_model"] += 1
        if est.slip:
            self.counts["slip_events"] += 1

    # ------------------------------------------------------------ fixes

    def _on_landmark(self, msg: Any) -> None:
        self.counts["landmark_messages"] += 1
        p = msg.point
        point = np.array([p.x, p.y, p.z])
        reason = inputs.first(inputs.landmark_reasons(point))
        if reason is not None:
            self._reject(reason, f"landmark point {p.x}, {p.y}, {p.z}")
            return
        stamp = self._stamp(msg.header.stamp)
        if inputs.landmark_in_earth(msg.header.frame_id, self.settings.frame_id):
            out = self._call("landmark_rejected", self.pipeline.on_landmark_earth,
                             stamp, point)
        else:
            out = self._call("landmark_rejected", self.pipeline.on_landmark_body,
                             stamp, point)
        self._outcome("landmark", out)

    def _on_fix(self, msg: Any) -> None:
        self.counts["fix_messages"] += 1
        cov9 = np.asarray(msg.position_covariance, dtype=float)
        reason = inputs.first(inputs.navsat_reasons(
            msg.status.status, msg.latitude, msg.longitude, msg.altitude,
            msg.position_covariance_type, cov9))
        if reason is not None:
            self._reject(reason, f"NavSatFix status {msg.status.status}, {msg.latitude}, "
                         f"{msg.longitude}, {msg.altitude}")
            return
        cov = (None if msg.position_covariance_type == NavSatFix.COVARIANCE_TYPE_UNKNOWN
               else cov9.reshape(3, 3))
        stamp = self._stamp(msg.header.stamp)
        was = self.pipeline.initialised
        out = self._call("fix_rejected", self.pipeline.on_navsat, stamp, msg.latitude,
                         msg.longitude, msg.altitude, covariance=cov, valid=True)
        self._outcome("fix", out)
        if not was and self.pipeline.initialised:
            self.get_logger().info("initialised from fix")

    def _on_initial_pose(self, msg: Any) -> None:
        self.counts["initialpose_messages"] += 1
        pos, qv, cov = inputs.pose_with_covariance_arrays(msg)
        reason = inputs.first(inputs.initial_pose_reasons(
            msg.header.frame_id, self.settings.frame_id, pos, qv, cov))
        if reason is not None:
            self._reject(reason, f"initialpose in frame {msg.header.frame_id!r} (expected "
                         f"{self.settings.frame_id!r}), position {pos}, quaternion {qv}")
            return
        cov = cov.reshape(6, 6)
        stamp = self._stamp(msg.header.stamp)
        s = self._call("initialpose_rejected", self.pipeline.on_initial_pose, stamp,
                       pos, qv / float(np.linalg.norm(qv)),
                       covariance=cov if np.any(cov) else None)
        if s is not None:
            self._prev = None
            self.counts["initialisations"] += 1
            self.get_logger().info(f"initialised from initialpose at s = {float(s):.3f} m")

    # ------------------------------------------------------------ diagnostics

    def diagnostics_values(self) -> dict[str, Any]:
        """Everything /diagnostics reports: the pipeline's counters and the node's."""
        values: dict[str, Any] = {"initialised": bool(self.pipeline.initialised)}
        values.update(_scalars(getattr(self.pipeline, "diagnostics", None)))
        values.update(self.counts)
        values["dropped_messages"] = sum(self.dropped.values())
        values.update({f"dropped.{k}": v for k, v in sorted(self.dropped.items())})
        return values

    def publish_diagnostics(self) -> None:
        """Publish one DiagnosticArray on /diagnostics."""
        values = self.diagnostics_values()
        now = (self.counts["encoder_messages"], sum(self.dropped.values()),
               self.counts["published"])
        d_enc, d_rej, d_pub = (a - b for a, b in zip(now, self._period_counts, strict=True))
        self._period_counts = now
        level, message = "OK", "tracking"
        if not self.pipeline.initialised:
            level, message = "WARN", "waiting for initialisation (fix or initialpose)"
        elif d_enc > 0 and d_pub == 0:
            level, message = "ERROR", "encoder messages arrive but none is usable"
        elif self._prev is not None and self._prev.at_end:
            level, message = "WARN", "at the end of the track model"
        elif d_rej > 0:
            level, message = "WARN", f"{d_rej} messages dropped in the last period"
        elif self._prev is not None and self._prev.slip:
            level, message = "WARN", "wheel slip"
        self.pub_diag.publish(rc.diagnostics_msg(
            stamp=self.get_clock().now().nanoseconds * 1e-9, name=DIAGNOSTIC_NAME,
            level=level, message=message, values=values, hardware_id=self.get_name()))

    def _on_set_parameters(self, params: list[Any]) -> Any:
        for p in params:
            if p.name == "diagnostics_period":
                try:
                    period = validate_value(SPECS[p.name], p.value)
                except ValueError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
                self._diag_timer.cancel()
                self.destroy_timer(self._diag_timer)
                self._diag_timer = self.create_timer(period, self.publish_diagnostics)
        return SetParametersResult(successful=True)



def _parse_args(argv: Sequence[str]) -> argparse.Namespace:
    plain = list(argv)
    if "--ros-args" in plain:
        plain = plain[: plain.index("--ros-args")]
    parser = argparse.ArgumentParser(
        prog="localizer", usage=argparse.SUPPRESS, description=USAGE,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    return parser.parse_args(plain)


def main(args: Sequence[str] | None = None) -> int:
    """Console script `localizer`: run the node until SIGINT/SIGTERM; returns the exit code."""
    argv = list(sys.argv[1:] if args is None else args)
    _parse_args(argv)  # --help exits here, before ROS starts
    rcl_error: type[Exception]
    try:
        from rclpy.impl.implementation_singleton import rclpy_implementation

        rcl_error = rclpy_implementation.RCLError
    except (ImportError, AttributeError):  # pragma: no cover - other rclpy builds
        rcl_error = RuntimeError

    node = None
    code = 0
    try:
        rclpy.init(args=["localizer", *argv])
        node = LocalizerNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, OSError, rcl_error) as exc:  # configuration: one line, no traceback
        text = str(exc).splitlines()[0] if str(exc) else repr(exc)
        print(f"localizer: error: {text}", file=sys.stderr)
        code = 1
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
