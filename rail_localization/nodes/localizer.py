"""The live `localizer` node: encoders, landmarks and fixes in; 6-DoF pose on the rail out.

Thin glue over `rail_localization.pipeline.Pipeline`: messages are checked, converted to
plain values and handed to the pipeline; its estimates are published as `odom`, `pose` and
`track_distance` at every encoder update once initialised; `/diagnostics` on a timer.

The node is composed of parts in their own modules: the shared state (`localizer_base`),
/diagnostics and the encoder watchdog (`localizer_diagnostics`), the map frame
(`localizer_map`), network mode (`localizer_network`) and the input policy under load
(`localizer_inbox`). This module: the encoder/fix/landmark handlers, the published
messages, the executor loop and the executable.
"""

# ruff: noqa: E402 - the start-up signal handlers go in before the heavy imports
from __future__ import annotations

import os
import signal
import sys
from pathlib import Path
from types import FrameType


def _quiet_exit(signum: int, frame: FrameType | None) -> None:
    """SIGINT/SIGTERM while the executable is still importing: exit 0, no traceback.

    ``os._exit``, not ``SystemExit``: the signal may land inside a C extension's module
    initialisation (rclpy's), which turns an exception into ImportError and a traceback;
    nothing is open yet that would need cleaning up."""
    os._exit(0)


# Run as the console script: Ctrl-C during the imports below (about a second of numpy,
# scipy, pyproj and rclpy) exits quietly like Ctrl-C later. Not when imported by tests.
if Path(sys.argv[0]).name == "localizer":
    for _sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(_sig, _quiet_exit)

import argparse
import contextlib
import gc
import math
import threading
import time
from collections import deque
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
import rclpy
from geometry_msgs.msg import PointStamped, PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import Imu, JointState, NavSatFix
from std_msgs.msg import Float64, Int32

from rail_localization import adapter, inputs, reasons, stamps
from rail_localization import ros_conversions as rc
from rail_localization.geodesy import ecef_to_lla
from rail_localization.nodes.localizer_base import FIX_DEPTH, NODE_NAME
from rail_localization.nodes.localizer_diagnostics import DiagnosticsMixin, names_text
from rail_localization.nodes.localizer_inbox import Inbox
from rail_localization.nodes.localizer_map import MapMode
from rail_localization.nodes.localizer_network import NetworkMode, NetworkPoseMode
from rail_localization.params import declare_parameters, load_track_for
from rail_localization.pipeline import Pipeline
from rail_localization.pose import quaternion_from_rows

USAGE = """\
localizer: live rail localization on a georeferenced track model (ROS 2 node `localizer`).

usage: localizer [-h] --ros-args --params-file LINE.yaml [-p name:=value ...]

Subscribes joint_states (or front_left/ticks, front_right/ticks), landmarks, fix, initialpose;
publishes odom, pose, track_distance and /diagnostics. Parameters (see README): track_file
(required), wheel_radius, right_wheel_radius, ticks_per_revolution, encoder_input, left_wheel_joint,
right_wheel_joint, wheelbase, initial_track_distance, frame_id, child_frame_id, base_link_offset,
max_speed, slip_threshold, scale_sigma, scale_random_walk, random_walk, landmark_sigma,
gnss_sigma, gate_probability, landmark_match_radius, cross_track_sigma, orientation_sigma, fuse,
diagnostics_period; design alignments: alignment, crs, geoid_undulation, rail_head_distance,
cant_pivot; map frame: map_datum, map_frame_id (map/odom, rails); networks: initial_track
(a network track_file publishes track_id).
"""

# sensor-data QoS (best effort, the newest 5, as a bare relay's): readings are cumulative, so
# only the newest matter; under overload a deeper queue (100) let the p99 reach 40 ms where
# the relay's stayed at 10-20 ms (docs/ARCHITECTURE.md, "Backlog policy")
ENCODER_DEPTH = qos_profile_sensor_data.depth
MAX_CACHED_LAYOUT = 64  # JointStates with more names are not cached by name layout
MAX_LAYOUTS = 64  # distinct name layouts cached
FIX_HOLD = 0.5  # s, longest a fix waits for the encoders to reach its stamp
MAX_HELD = 32  # fixes held at most
SPIN_TIMEOUT = 0.1  # s, executor wake-up: Ctrl-C / SIGTERM are seen within this
IDLE_GAP = 250e-6  # s: an encoder message this soon after the last handler may have queued


def body_rate(
    q0: Sequence[float] | np.ndarray, q1: Sequence[float] | np.ndarray, dt: float
) -> np.ndarray:
    """Body angular velocity (rad/s, in the frame of q1's body) rotating xyzw q0 into q1 in dt s."""
    return np.array(body_rate_floats(q0, q1, dt))


def body_rate_floats(
    q0: Sequence[float] | np.ndarray, q1: Sequence[float] | np.ndarray, dt: float
) -> tuple[float, float, float]:
    """`body_rate` as three floats (no array: the live node's path at 1 kHz)."""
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
        return (0.0, 0.0, 0.0)
    k = 2.0 * math.atan2(n, w) / (n * dt)
    return (float(x * k), float(y * k), float(z * k))


class Published(NamedTuple):
    """What the node keeps of the last published estimate (body rates, /diagnostics)."""

    stamp_ns: int  # the encoder message's stamp
    s: float  # m, track distance published
    quaternion: tuple[float, float, float, float]  # xyzw, base_link -> earth
    at_end: bool
    slip: bool


class LocalizerNode(NetworkPoseMode, DiagnosticsMixin, MapMode, NetworkMode):
    """ROS 2 node `localizer`; raises ParameterError / TrackFileError on bad configuration."""

    def __init__(
        self, node_name: str = NODE_NAME, *, argv: Sequence[str] | None = None, **kwargs: Any
    ) -> None:
        """``argv``: the process's command line, to check its ``--ros-args`` rules
        (`params.declare_parameters`); ``kwargs`` go to rclpy's Node."""
        super().__init__(node_name, **kwargs)
        self.settings = declare_parameters(self, argv)
        s = self.settings
        self.track = load_track_for(s)  # a TrackModel, or a TrackNetwork
        self.config = s.pipeline
        self.map = None
        self.network = None
        self._scale_warning = None
        on_network = hasattr(self.track, "tracks")
        if on_network and not self.track.is_3d:  # GeoJSON: GNSS only (localizer_network)
            self._start_network()
            self._start_map()
            return
        self.pipeline = (
            self._network_pipeline() if on_network else Pipeline(self.track, self.config)
        )
        self._init_counters()
        self._prev = None  # last published estimate, for the body rates
        self._period_counts = (0, 0, 0)
        self._joint_index: dict[tuple[str, ...], tuple[int, int] | None] = {}
        self._names_seen = {}
        self._started = time.monotonic()
        self._last_usable = {key: math.nan for key in self._encoder_keys()}
        self._encoder_alarm = ""
        self._last_encoder_stamp: dict[str, int] = {}  # ns of the newest taken encoder message
        self._held: deque[tuple[int, float, Any, Any]] = deque()  # see _hold
        radius = max(self.config.wheel_radius, self.config.right_wheel_radius or 0.0)
        self._resolution = 2.0 * math.pi * radius / self.config.ticks_per_revolution
        # the input policy under load (localizer_inbox): a zero-period timer on the steady
        # clock, reset to wake the node once the messages waiting now have been taken
        self._wake = self.create_timer(
            0.0, self._on_wake, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )
        self._wake.cancel()
        self.inbox = Inbox(self._wake.reset, self.counts, idle_gap=IDLE_GAP)

        self.pub_odom = self.create_publisher(Odometry, "odom", 10)
        # the published messages, filled in place per update (publish serialises them)
        self._odom_msg = Odometry()
        self._odom_bytes: rc.OdometryBytes | None = None
        # another middleware's layout (ValueError): publish the message itself
        with contextlib.suppress(ValueError):
            self._odom_bytes = rc.OdometryBytes(s.frame_id, s.child_frame_id)
        self._pose_msg = PoseStamped()
        self._s_msg = Float64()
        self._twist_sigma = max(self.pipeline.model_sigmas.orientation[1:])  # pitch, yaw
        # subscribers of the derived topics, kept by matched events (a count query per
        # message cost more than the pose it would skip)
        self._heard = {"pose": 0, "track_distance": 0}
        self.pub_pose = self.create_publisher(
            PoseStamped, "pose", 10, event_callbacks=self._matched("pose")
        )
        self.pub_s = self.create_publisher(
            Float64, "track_distance", 10, event_callbacks=self._matched("track_distance")
        )

        sensor = QoSProfile(
            history=qos_profile_sensor_data.history,
            depth=ENCODER_DEPTH,
            reliability=qos_profile_sensor_data.reliability,
            durability=qos_profile_sensor_data.durability,
        )
        box = self.inbox
        self._encoder_subs = {}
        if s.encoder_input == "joint_state":
            self._encoder_subs["joint_states"] = self.create_subscription(
                JointState,
                "joint_states",
                lambda m: box.encoder("joint_states", self._on_joint_state, m),
                sensor,
            )
        else:
            # right first: a wait-set executor (the tests') takes ready subscriptions in this
            # order, and the core combines a left sample best once the right one is in; the
            # events executor and the inbox keep arrival order
            self._encoder_subs["right_ticks"] = self.create_subscription(
                Int32,
                "front_right/ticks",
                lambda m: box.encoder("right", self._on_right, m),
                sensor,
            )
            self._encoder_subs["left_ticks"] = self.create_subscription(
                Int32, "front_left/ticks", lambda m: box.encoder("left", self._on_left, m), sensor
            )
        self.create_subscription(
            PointStamped, "landmarks", lambda m: box.other(self._on_landmark, m), FIX_DEPTH
        )
        self.create_subscription(NavSatFix, "fix", lambda m: box.other(self._on_fix, m), FIX_DEPTH)
        self.create_subscription(
            PoseWithCovarianceStamped,
            "initialpose",
            lambda m: box.other(self._on_initial_pose, m),
            FIX_DEPTH,
        )
        # ---- shape matching: the optional z gyro (issue 17), forwarded to the pipeline
        self._imu_sub = None
        if self.config.shape_matching and self.config.use_imu and not self.network_pose:
            self._imu_sub = self.create_subscription(
                Imu, "imu", lambda m: box.other(self._on_imu, m), sensor
            )
        # ---- end of the gyro

        self._start_diagnostics()
        self._log_startup()
        self._start_map()
        if self.network_pose:
            self._start_network_pose()
        elif s.initial_track_distance is not None:
            self.pipeline.initialise(s=s.initial_track_distance)
            self.get_logger().info(
                f"initialised at s = {s.initial_track_distance:.3f} m on {s.track_path.name}"
            )
        else:
            self.get_logger().info("waiting for fix or initialpose")

    def _matched(self, topic: str) -> PublisherEventCallbacks:
        return PublisherEventCallbacks(matched=lambda info: self._on_matched(topic, info))

    def _on_wake(self) -> None:
        """The inbox's wake-up (once per round, see `localizer_inbox`)."""
        self._wake.cancel()
        self.inbox.wake()

    def _diag_callback(self) -> Any:
        """The /diagnostics timer callback of this node's mode."""
        if self.network is not None and not self.network_pose:
            return self.publish_network_diagnostics
        return self.publish_diagnostics

    def publish_diagnostics(self) -> None:
        """Publish one DiagnosticArray on /diagnostics (and handle fixes held too long)."""
        if self._held:
            self._release()
        super().publish_diagnostics()

    def _encoder_keys(self) -> tuple[str, ...]:
        if self.settings.encoder_input == "joint_state":
            return ("joint_states",)
        return ("left_ticks", "right_ticks")

    def startup_lines(self) -> list[str]:
        """What the start-up log says: track file, CRS, length, first point, landmarks,
        encoder mode and topics (one item per line)."""
        s, track = self.settings, self.track
        if self.network is not None:
            lines = self._network_lines()
            if not self.network_pose:
                return lines
        else:
            lat, lon, h = (float(v) for v in ecef_to_lla(track.position(0.0)))
            crs = getattr(track, "crs", None) or "not reported by the track model"
            lines = [
                f"track file {s.track_path}",
                f"track CRS {crs}; length {track.length:.3f} m; first left-rail point "
                f"lat {lat:.7f} deg, lon {lon:.7f} deg, h {h:.2f} m; "
                f"{len(track.landmarks)} landmarks",
            ]
            lines += [f"track warning: {w}" for w in getattr(track, "warnings", ()) or ()]
            lines += self._station_lines()
        if s.encoder_input == "joint_state":
            sub = self._encoder_subs["joint_states"]
            lines.append(
                f"encoder input joint_state: {sub.topic_name} (sensor_msgs/msg/JointState), "
                f"joints {s.left_wheel_joint!r} (left), {s.right_wheel_joint!r} (right)"
            )
        else:
            topics = ", ".join(
                self._encoder_subs[k].topic_name for k in ("left_ticks", "right_ticks")
            )
            lines.append(
                f"encoder input ticks: {topics} (std_msgs/msg/Int32), "
                f"{self.config.ticks_per_revolution} ticks per revolution"
            )
        return lines

    def _log_startup(self) -> None:
        for line in self.startup_lines():
            if line.startswith("track warning:"):
                self.get_logger().warning(line)
            else:
                self.get_logger().info(line)

    # ------------------------------------------------------------ helpers

    def _encoder_seen(self, key: str, stamp_ns: int, sample: Any) -> None:
        """Note an encoder message the pipeline took (for the watchdog and held fixes)."""
        self._last_usable[key] = time.monotonic()
        if sample is not None:
            prev = self._last_encoder_stamp.get(key, stamp_ns)
            self._last_encoder_stamp[key] = max(prev, stamp_ns)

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
            warning = p.scale_warning()
            for event in p.take_events():
                if event == warning:  # the scale warning: once per change (`_check_scale`)
                    if event == self._scale_warning:
                        continue
                    self._scale_warning = warning
                self.get_logger().warning(event)
        return out

    def _outcome(self, kind: str, outcome: Any) -> None:
        self._check_scale()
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

    def _on_joint_state(self, msg: Any) -> None:
        self.counts["encoder_messages"] += 1
        names, positions = msg.name, msg.position
        key = tuple(names) if len(names) <= MAX_CACHED_LAYOUT else None
        if key is not None and key in self._joint_index:
            idx = self._joint_index[key]
        else:
            s = self.settings
            idx = inputs.joint_indices(names, s.left_wheel_joint, s.right_wheel_joint)
            if key is not None and len(self._joint_index) < MAX_LAYOUTS:
                self._joint_index[key] = idx
            if idx is None:
                self._remember_names(names)
        ok = idx is not None and len(positions) == len(names)
        left = float(positions[idx[0]]) if ok and idx is not None else math.nan
        right = float(positions[idx[1]]) if ok and idx is not None else math.nan
        # a usable message skips the (array) checks: they only name what is wrong
        usable = ok and math.isfinite(left) and math.isfinite(right)
        reason = (
            None
            if usable
            else inputs.first(
                inputs.joint_state_reasons(len(names), len(positions), idx is not None, left, right)
            )
        )
        if reason is not None:
            detail = {
                inputs.MISMATCHED_LENGTHS: f"{len(names)} names but {len(positions)} positions",
                inputs.MISSING_JOINT: f"names {names_text(names)} lack "
                f"{self.settings.left_wheel_joint!r} or {self.settings.right_wheel_joint!r}",
            }.get(reason, f"wheel angles {left}, {right}")
            self._reject(reason, detail)
            return
        stamp = self._stamp(msg.header.stamp)
        est = self._call("encoder_rejected", self.pipeline.on_joint_state, stamp, left, right)
        self._encoder_seen("joint_states", stamp, est)
        if self._held:
            self._release()
        self._publish(est)

    def _on_right(self, msg: Any) -> None:
        self._on_ticks("right", msg)

    def _on_left(self, msg: Any) -> None:
        self._on_ticks("left", msg)

    def _on_ticks(self, wheel: str, msg: Any) -> None:
        self.counts["encoder_messages"] += 1
        stamp = int(self.get_clock().now().nanoseconds)  # Int32 carries no stamp
        est = self._call("encoder_rejected", self.pipeline.on_ticks, stamp, wheel, int(msg.data))
        self._encoder_seen(f"{wheel}_ticks", stamp, est)
        if self._held:
            self._release()
        if wheel == "left":
            self._publish(est)

    def _publish(self, sample: Any) -> None:
        """Publish odom (and pose, track_distance when heard) of a track-distance sample,
        stamped exactly with its encoder message's stamp.

        The messages are built once and filled in place from floats (the pose stage's
        `PoseSolver.solve` tuple): at 1 kHz, building an Odometry and the arrays of a
        `PoseEstimate` cost more than the pipeline. Same numbers as `rc.odometry_msg` of
        ``pipeline.poses.build(sample)`` (test_localizer_fast_path)."""
        if sample is None or not self.pipeline.initialised:
            return
        # a facing turnout's undecided legs: their weighted pose and mixture covariance
        blended = self.pipeline.poses.blended() if self.network_pose else None
        if blended is not None:
            p = tuple(float(v) for v in blended[0])  # the position only: q, covariance below
            qx, qy, qz, qw = (float(v) for v in blended[1])
            q = (qx, qy, qz, qw)
        else:
            if self.network_pose:
                p = self._network_pose_tuple(sample)
            else:
                p = self.pipeline.poses.pose_tuple(sample)
            q = quaternion_from_rows(p[3], p[4], p[5], p[6], p[7], p[8], p[9], p[10], p[11])
        if self.network_pose:
            s_out = sample.track_s
            self._network_sample(sample)  # track_id on a change of track
        else:
            s_out = sample.s
        stamp_ns = sample.stamp_ns
        speed = sample.speed
        prev = self._prev
        est = self._prev = Published(stamp_ns, s_out, q, sample.at_end, sample.slip)
        dt = (stamp_ns - prev.stamp_ns) / stamps.NS_PER_S if prev is not None else 0.0
        angular = body_rate_floats(prev.quaternion, q, dt) if dt > 0 else (0.0, 0.0, 0.0)
        speed_sigma = self.config.scale_sigma * abs(speed) + (
            self._resolution / dt if dt > 0 else 0.0
        )
        variances = rc.twist_variances(
            speed, *angular, speed_sigma=speed_sigma, orientation_sigma=self._twist_sigma
        )
        s, raw = self.settings, self._odom_bytes
        if raw is not None and self.map is None:  # serialised in place
            raw.fill(stamp_ns, p, q, speed, angular, variances)
            self._fill_pose_covariance(p, sample.variance, blended, raw.pose_covariance)
            self.pub_odom.publish(raw.data())
        else:  # the message (map/odom is derived from it)
            msg = self._odom_msg
            header = msg.header
            rc.set_stamp(header.stamp, stamp_ns)
            header.frame_id = s.frame_id
            msg.child_frame_id = s.child_frame_id
            rc.fill_pose(msg.pose.pose, p, q)
            self._fill_pose_covariance(p, sample.variance, blended, msg.pose.covariance)
            rc.fill_twist(msg.twist, speed, angular, variances)
            self.pub_odom.publish(msg)
            self._publish_map_odom(msg)
        # the derived topics only when heard (`_on_matched`: no count query per message)
        if self._heard["pose"]:
            pose = self._pose_msg
            rc.set_stamp(pose.header.stamp, stamp_ns)
            pose.header.frame_id = s.frame_id
            rc.fill_pose(pose.pose, p, q)
            self.pub_pose.publish(pose)
        if self._heard["track_distance"]:
            self._s_msg.data = float(s_out)
            self.pub_s.publish(self._s_msg)
        counts = self.counts
        counts["published"] += 1
        if est.at_end:
            counts["end_of_model"] += 1
        if est.slip:
            counts["slip_events"] += 1

    def _fill_pose_covariance(
        self, p: tuple[float, ...], s_variance: float, blended: Any, out: Any
    ) -> None:
        """The pose covariance (36, row-major) into ``out``: the pose stage's, or while a
        facing turnout is undecided the legs' mixture covariance (`weighted_pose`)."""
        if blended is None:
            self.pipeline.poses.covariance.fill(p, s_variance, out)
        else:
            out[:] = blended[2].reshape(36)

    def _on_matched(self, topic: str, info: Any) -> None:
        """A subscription to ``topic`` (pose, track_distance) matched or went away."""
        self._heard[topic] = info.current_count

    # ------------------------------------------------------------ gyro (shape matching)

    def _on_imu(self, msg: Any) -> None:
        """sensor_msgs/Imu: ``angular_velocity.z`` (rad/s about base_link z) to the pipeline,
        which integrates it between encoder updates (`Pipeline.on_imu`)."""
        self.counts["imu_messages"] += 1
        self._apply(adapter.imu(msg, self._stamp_of(msg)))

    # ------------------------------------------------------------ fixes

    def _hold(self, msg: Any, handler: Any) -> bool:
        """Hold a fix stamped after the newest encoder sample until the encoders reach its
        stamp (at most FIX_HOLD s, MAX_HELD fixes): under load the encoder queue lags, and a
        fix handled before the encoder samples of its time would be placed at an old s."""
        if not self.pipeline.initialised or rc.is_zero(msg.header.stamp):
            return False
        latest = max(self._last_encoder_stamp.values(), default=None)
        if latest is None or stamps.of_time(msg.header.stamp) <= latest:
            return False
        last_rx = max((t for t in self._last_usable.values() if math.isfinite(t)), default=None)
        now = time.monotonic()
        if last_rx is None or now - last_rx > FIX_HOLD:
            return False  # no encoder stream to wait for
        if len(self._held) >= MAX_HELD:
            self._release(force_one=True)
        self._held.append((stamps.of_time(msg.header.stamp), now, msg, handler))
        return True

    def _release(self, force_one: bool = False) -> None:
        """Handle the held fixes the encoders have reached (or that waited FIX_HOLD s)."""
        latest = max(self._last_encoder_stamp.values(), default=None)
        now = time.monotonic()
        while self._held:
            stamp, held_at, msg, handler = self._held[0]
            reached = latest is not None and stamp <= latest
            if not (force_one or reached or now - held_at > FIX_HOLD):
                return
            self._held.popleft()
            force_one = False
            handler(msg)

    def _on_landmark(self, msg: Any) -> None:
        if not self._hold(msg, self._handle_landmark):
            self._handle_landmark(msg)

    def _handle_landmark(self, msg: Any) -> None:
        self.counts["landmark_messages"] += 1
        out = self._apply(
            adapter.landmark(msg, self._stamp_of(msg), frame_id=self.settings.frame_id)
        )
        self._outcome("landmark", out)

    def _apply(self, decision: adapter.Rejected | adapter.Call) -> Any:
        """Make the adapter's pipeline call, or count and log its rejection (None)."""
        if isinstance(decision, adapter.Rejected):
            self._reject(decision.reason, decision.detail)
            return None
        call = decision
        return self._call(
            call.refused, getattr(self.pipeline, call.method), *call.args, **call.kwargs
        )

    def _stamp_of(self, msg: Any) -> int:
        """A message's header stamp in int ns, or the receive time where it is zero."""
        return adapter.stamp_ns(msg, int(self.get_clock().now().nanoseconds))

    def _on_fix(self, msg: Any) -> None:
        if not self._hold(msg, self._handle_fix):
            self._handle_fix(msg)

    def _handle_fix(self, msg: Any) -> None:
        self.counts["fix_messages"] += 1
        was = self.pipeline.initialised
        self._outcome("fix", self._apply(adapter.navsat(msg, self._stamp_of(msg))))
        if not was and self.pipeline.initialised:
            self.get_logger().info("initialised from fix")

    def _on_initial_pose(self, msg: Any) -> None:
        self.counts["initialpose_messages"] += 1
        call = adapter.initial_pose(msg, self._stamp_of(msg), frame_id=self.settings.frame_id)
        s = self._apply(call)
        if s is not None:
            self._prev = None
            self.counts["initialisations"] += 1
            self.get_logger().info(f"initialised from initialpose at s = {float(s):.3f} m")


def _parse_args(argv: Sequence[str]) -> argparse.Namespace:
    plain = list(argv)
    if "--ros-args" in plain:
        plain = plain[: plain.index("--ros-args")]
    parser = argparse.ArgumentParser(
        prog="localizer",
        usage=argparse.SUPPRESS,
        description=USAGE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    return parser.parse_args(plain)


class StopSignals:
    """SIGINT/SIGTERM handling of the executable (rclpy's own handlers are not installed).

    While starting (parameters, track file, node), a signal raises KeyboardInterrupt, which
    `main` turns into exit 0; once spinning, it only sets ``requested``, and `spin` returns
    within SPIN_TIMEOUT s.
    """

    def __init__(self) -> None:
        self.requested = threading.Event()
        self.spinning = False
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self.requested.set()
        if not self.spinning:
            raise KeyboardInterrupt


def spin(node: Node, stop: threading.Event | None = None) -> None:
    """Run ``node`` on rclpy's EventsExecutor until ``stop`` is set or its context shuts
    down, seen within SPIN_TIMEOUT s (a ``spin_once`` loop: the executor's ``spin`` does
    not return on Ctrl-C in rclpy 7.1).

    The events executor dispatches from C++, one callback per message in arrival order;
    at 1 kHz the wait-set SingleThreadedExecutor spent more time per message than the
    node's own work (README "The live node keeps up"). Its queue has no bound: the
    `LocalizerNode` keeps its backlog bounded itself (`localizer_inbox`), and fixes ahead
    of the encoders are held (`_hold`).
    """
    executor = EventsExecutor(context=node.context)
    executor.add_node(node)
    try:
        while node.context.ok() and not (stop is not None and stop.is_set()):
            executor.spin_once(timeout_sec=SPIN_TIMEOUT)
    finally:
        executor.shutdown(timeout_sec=1.0)


def main(args: Sequence[str] | None = None) -> int:
    """Console script `localizer`: run the node until SIGINT/SIGTERM; returns the exit code.

    Configuration errors: one line on stderr, exit 1. SIGINT/SIGTERM at any time, start-up
    included: exit 0 without a traceback.
    """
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
    stop = StopSignals()
    try:
        rclpy.init(args=["localizer", *argv], signal_handler_options=SignalHandlerOptions.NO)
        node = LocalizerNode(argv=argv)
        # The ~120 k objects of start-up (numpy, scipy, pyproj, rclpy, the track model) out
        # of the collector: a full collection scanning them took 0.19 s on a loaded machine,
        # a stall of the message stream; what the node allocates later is collected as usual.
        gc.freeze()
        stop.spinning = True
        if not stop.requested.is_set():
            spin(node, stop.requested)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, OSError, rcl_error) as exc:  # configuration: one line, no traceback
        text = str(exc).splitlines()[0] if str(exc) else repr(exc)
        print(f"localizer: error: {text}", file=sys.stderr)
        code = 1
    finally:
        stop.spinning = True  # no KeyboardInterrupt while cleaning up
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
