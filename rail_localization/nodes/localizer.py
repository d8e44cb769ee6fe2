"""The live `localizer` node: encoders, landmarks and fixes in; 6-DoF pose on the rail out.

Thin glue over `rail_localization.pipeline.Pipeline`: messages are checked, converted to
plain values and handed to the pipeline; its estimates are published as `odom`, `pose` and
`track_distance` at every encoder update once initialised; `/diagnostics` on a timer.
"""

# ruff: noqa: E402 - the start-up signal handlers go in before the heavy imports
from __future__ import annotations

import signal
import sys
from pathlib import Path
from types import FrameType


def _quiet_exit(signum: int, frame: FrameType | None) -> None:
    """SIGINT/SIGTERM while the executable is still importing: exit 0, no traceback."""
    raise SystemExit(0)


# Run as the console script: Ctrl-C during the imports below (about a second of numpy,
# scipy, pyproj and rclpy) exits quietly like Ctrl-C later. Not when imported by tests.
if Path(sys.argv[0]).name == "localizer":
    for _sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(_sig, _quiet_exit)

import argparse
import contextlib
import dataclasses
import math
import sys
import threading
import time
from collections import Counter, deque
from collections.abc import Sequence
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import Imu, JointState, NavSatFix
from std_msgs.msg import Float64, Int32, String

from rail_localization import adapter, inputs, reasons, stamps
from rail_localization import ros_conversions as rc
from rail_localization.geodesy import ecef_to_lla
from rail_localization.mapframe import MapFrame, datum_hint
from rail_localization.params import (
    SPECS,
    declare_parameters,
    load_track_for,
    validate_value,
)
from rail_localization.pipeline import Pipeline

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

NODE_NAME = "localizer"
DIAGNOSTIC_NAME = "rail_localization: localizer"
ENCODER_DEPTH = 100  # sensor-data QoS (best effort) with room for bursts at 1 kHz
LOG_PERIOD = 1.0  # s, at most one log line per rejection reason per period
ENCODER_WARN_AFTER = 1.0  # s without a usable encoder message: /diagnostics WARN
ENCODER_ERROR_AFTER = 5.0  # s: ERROR
MAX_CACHED_LAYOUT = 64  # JointStates with more names are not cached by name layout
MAX_LAYOUTS = 64  # distinct name layouts cached
MAX_NAMES_SEEN = 16  # joint names remembered for "names seen" (diagnostics, log)
MAX_NAME_CHARS = 64  # of one joint name, in diagnostics and log lines
FIX_HOLD = 0.5  # s, longest a fix waits for the encoders to reach its stamp
MAX_HELD = 32  # fixes held at most
SPIN_TIMEOUT = 0.1  # s, executor wake-up: Ctrl-C / SIGTERM are seen within this
TRACK_ID_PERIOD = 1.0  # s, track_id is also published on every change (network mode)


def body_rate(
    q0: Sequence[float] | np.ndarray, q1: Sequence[float] | np.ndarray, dt: float
) -> np.ndarray:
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


def _short(name: str) -> str:
    """A joint name as logged: at most MAX_NAME_CHARS characters."""
    return name if len(name) <= MAX_NAME_CHARS else name[: MAX_NAME_CHARS - 1] + "…"


def names_text(names: Sequence[str], limit: int = 8) -> str:
    """At most ``limit`` names (each shortened) and how many there are: bounded log text."""
    shown = ", ".join(repr(_short(n)) for n in list(names[:limit]))
    more = f", … ({len(names)} names)" if len(names) > limit else ""
    return f"[{shown}{more}]"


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
        self.map: Any = None  # ros_map.MapPublishers when map_datum is set
        self.network: Any = None  # network.TrackNetwork in network mode
        self._scale_warning: str | None = None  # last logged Pipeline.scale_warning()
        if hasattr(self.track, "tracks"):
            self._start_network()
            return
        self.pipeline = Pipeline(self.track, self.config)
        self.dropped: Counter[str] = Counter()
        self.counts: Counter[str] = Counter()
        self._last_log: dict[str, float] = {}
        self._prev: Any = None  # last published estimate, for the body rates
        self._period_counts = (0, 0, 0)  # encoder messages, rejected, published: last report
        self._joint_index: dict[tuple[str, ...], tuple[int, int] | None] = {}
        self._names_seen: dict[str, None] = {}  # insertion-ordered, bounded set
        self._started = time.monotonic()
        self._last_usable = {key: math.nan for key in self._encoder_keys()}
        self._encoder_alarm = ""  # level of the last logged encoder alarm, "" = none
        self._last_encoder_stamp: dict[str, int] = {}  # ns of the newest taken encoder message
        self._held: deque[tuple[int, float, Any, Any]] = deque()  # see _hold
        radius = max(self.config.wheel_radius, self.config.right_wheel_radius or 0.0)
        self._resolution = 2.0 * math.pi * radius / self.config.ticks_per_revolution

        self.pub_odom = self.create_publisher(Odometry, "odom", 10)
        self._odom_msg = Odometry()  # filled in place per update; publish serialises it
        self.pub_pose = self.create_publisher(PoseStamped, "pose", 10)
        self.pub_s = self.create_publisher(Float64, "track_distance", 10)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)

        sensor = QoSProfile(
            history=qos_profile_sensor_data.history,
            depth=ENCODER_DEPTH,
            reliability=qos_profile_sensor_data.reliability,
            durability=qos_profile_sensor_data.durability,
        )
        self._encoder_subs: dict[str, Any] = {}
        if s.encoder_input == "joint_state":
            self._encoder_subs["joint_states"] = self.create_subscription(
                JointState, "joint_states", self._on_joint_state, sensor
            )
        else:
            # right first: when both counters are waiting, the executor takes them in this
            # order, and the core combines a left sample best once the right one is in
            self._encoder_subs["right_ticks"] = self.create_subscription(
                Int32, "front_right/ticks", lambda m: self._on_ticks("right", m), sensor
            )
            self._encoder_subs["left_ticks"] = self.create_subscription(
                Int32, "front_left/ticks", lambda m: self._on_ticks("left", m), sensor
            )
        self.create_subscription(PointStamped, "landmarks", self._on_landmark, 10)
        self.create_subscription(NavSatFix, "fix", self._on_fix, 10)
        self.create_subscription(
            PoseWithCovarianceStamped, "initialpose", self._on_initial_pose, 10
        )
        # ---- shape matching: the optional z gyro (issue 17), forwarded to the pipeline
        self._imu_sub = None
        if self.config.shape_matching and self.config.use_imu:
            self._imu_sub = self.create_subscription(Imu, "imu", self._on_imu, sensor)
        # ---- end of the gyro

        self._diag_timer = self.create_timer(s.diagnostics_period, self._diag_callback())
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._log_startup()
        self._start_map()
        if s.initial_track_distance is not None:
            self.pipeline.initialise(s=s.initial_track_distance)
            self.get_logger().info(
                f"initialised at s = {s.initial_track_distance:.3f} m on {s.track_path.name}"
            )
        else:
            self.get_logger().info("waiting for fix or initialpose")

    def _encoder_keys(self) -> tuple[str, ...]:
        if self.settings.encoder_input == "joint_state":
            return ("joint_states",)
        return ("left_ticks", "right_ticks")

    def startup_lines(self) -> list[str]:
        """What the start-up log says: track file, CRS, length, first point, landmarks,
        encoder mode and topics (one item per line)."""
        if self.network is not None:
            return self._network_lines()
        s, track = self.settings, self.track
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

    def _reject(self, reason: str, detail: str) -> None:
        self.dropped[reason] += 1
        now = time.monotonic()
        if now - self._last_log.get(reason, -math.inf) >= LOG_PERIOD:
            self._last_log[reason] = now
            self.get_logger().warning(
                f"dropped message ({reason}): {detail} [{self.dropped[reason]} so far]"
            )

    def _stamp(self, stamp_msg: Any) -> int:
        """The message stamp in int ns, or the clock's now when the stamp is zero."""
        if stamps.is_zero(stamp_msg):
            return int(self.get_clock().now().nanoseconds)
        return stamps.of_time(stamp_msg)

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
        reason = inputs.first(
            inputs.joint_state_reasons(len(names), len(positions), idx is not None, left, right)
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

    def _remember_names(self, names: Sequence[str]) -> None:
        """Keep a few joint names seen (bounded however many a message carries)."""
        for name in names[:MAX_NAMES_SEEN]:
            if len(self._names_seen) >= MAX_NAMES_SEEN:
                return
            self._names_seen.setdefault(_short(str(name)), None)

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
        stamped exactly with its encoder message's stamp."""
        if sample is None or not self.pipeline.initialised:
            return
        est = self.pipeline.poses.build(sample)  # the pose stage, per sample
        s = self.settings
        prev, self._prev = self._prev, est
        dt = stamps.to_seconds(est.stamp_ns - prev.stamp_ns) if prev is not None else 0.0
        angular = body_rate(prev.quaternion, est.quaternion, dt) if dt > 0 else np.zeros(3)
        speed_sigma = self.config.scale_sigma * abs(est.speed) + (
            self._resolution / dt if dt > 0 else 0.0
        )
        twist_cov = rc.twist_covariance(
            est.speed,
            angular,
            speed_sigma=speed_sigma,
            orientation_sigma=max(self.pipeline.model_sigmas.orientation[1:]),
        )  # pitch, yaw
        self.pub_odom.publish(
            rc.odometry_msg(
                est,
                frame_id=s.frame_id,
                child_frame_id=s.child_frame_id,
                angular=angular,
                twist_cov=twist_cov,
                out=self._odom_msg,
            )
        )
        if self.map is not None:
            self.map.publish_odom(self._odom_msg)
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

    # ------------------------------------------------------------ diagnostics

    def diagnostics_values(self) -> dict[str, Any]:
        """Everything /diagnostics reports: the pipeline's counters and the node's."""
        values: dict[str, Any] = {"initialised": bool(self.pipeline.initialised)}
        values.update(_scalars(getattr(self.pipeline, "diagnostics", None)))
        values.update(self.counts)
        values["dropped_messages"] = sum(self.dropped.values())
        values.update({f"dropped.{k}": v for k, v in sorted(self.dropped.items())})
        values.update(self._feature_values())
        return values

    def encoder_alarm(self, now: float | None = None) -> tuple[str, str] | None:
        """(level, text) when no usable encoder message arrived for ENCODER_WARN_AFTER s
        (WARN) or ENCODER_ERROR_AFTER s (ERROR) on some encoder topic, else None. ``now`` is
        monotonic s. The text names the topic, the expected type, the publishers seen on it
        and, for JointState, the configured joints against the names seen."""
        now = time.monotonic() if now is None else now
        since = {
            k: now - (t if math.isfinite(t) else self._started)
            for k, t in self._last_usable.items()
        }
        key = max(since, key=lambda k: since[k])
        if since[key] < ENCODER_WARN_AFTER:
            return None
        level = "ERROR" if since[key] >= ENCODER_ERROR_AFTER else "WARN"
        topic = self._encoder_subs[key].topic_name
        expected = "sensor_msgs/msg/JointState" if key == "joint_states" else "std_msgs/msg/Int32"
        types = sorted({i.topic_type for i in self.get_publishers_info_by_topic(topic)})
        pubs = f"publishers of {', '.join(types)}" if types else "no publisher"
        text = (
            f"no usable encoder message for {since[key]:.1f} s on {topic} (expected "
            f"{expected}; {pubs}"
        )
        if key == "joint_states":
            s = self.settings
            text += f"; joints configured {s.left_wheel_joint!r}, {s.right_wheel_joint!r}"
            if self._names_seen:
                text += f", names seen {names_text(list(self._names_seen))}"
        return level, text + ")"

    def publish_diagnostics(self) -> None:
        """Publish one DiagnosticArray on /diagnostics (and handle fixes held too long)."""
        if self._held:
            self._release()
        values = self.diagnostics_values()
        now = (
            self.counts["encoder_messages"],
            sum(self.dropped.values()),
            self.counts["published"],
        )
        d_enc, d_rej, d_pub = (a - b for a, b in zip(now, self._period_counts, strict=True))
        self._period_counts = now
        problems: list[tuple[str, str]] = []
        alarm = self.encoder_alarm()
        if alarm is not None:
            problems.append(alarm)
            if not self._encoder_alarm:
                self.get_logger().warning(alarm[1])
            self._encoder_alarm = alarm[0]
        elif self._encoder_alarm:
            self._encoder_alarm = ""
            self.get_logger().info("encoder messages arrive again")
        if not self.pipeline.initialised:
            problems.append(("WARN", "waiting for initialisation (fix or initialpose)"))
        elif d_enc > 0 and d_pub == 0:
            problems.append(("ERROR", "encoder messages arrive but none is usable"))
        elif self._prev is not None and self._prev.at_end:
            problems.append(("WARN", "at the end of the track model"))
        elif d_rej > 0:
            problems.append(("WARN", f"{d_rej} messages dropped in the last period"))
        elif self._prev is not None and self._prev.slip:
            problems.append(("WARN", "wheel slip"))
        level, message = "OK", "tracking"
        if problems:
            rank = {"OK": 0, "WARN": 1, "ERROR": 2}
            level = max((p[0] for p in problems), key=rank.__getitem__)
            message = "; ".join(p[1] for p in problems)
        values["encoder_alarm"] = alarm[1] if alarm is not None else "none"
        values["joint_names_seen"] = names_text(list(self._names_seen))
        self.pub_diag.publish(
            rc.diagnostics_msg(
                stamp=self.get_clock().now().nanoseconds * 1e-9,
                name=DIAGNOSTIC_NAME,
                level=level,
                message=message,
                values=values,
                hardware_id=self.get_name(),
            )
        )

    # ------------------------------------------------------------ stationing, map frame,
    # scale warning (single track); network mode. See README "Track networks".

    def _diag_callback(self) -> Any:
        """The /diagnostics timer callback of this node's mode."""
        if self.network is not None:
            return self.publish_network_diagnostics
        return self.publish_diagnostics

    def _station_lines(self) -> list[str]:
        """Start-up line with the design station range (tracks with stationing only)."""
        track = self.track
        if not getattr(track, "has_stationing", False):
            return []
        first, last = (float(v) for v in track.station(np.array([0.0, track.length])))
        n_eq = len(getattr(track.stationing, "equations", ()) or ())
        return [
            f"stationing: station {first:.3f} m at s = 0 m to {last:.3f} m at s = "
            f"{track.length:.3f} m ({n_eq} station equation{'s' if n_eq != 1 else ''})"
        ]

    def _feature_values(self) -> dict[str, Any]:
        """/diagnostics keys of the single-track features: ``station`` (m, design station of
        the last published pose; tracks with stationing only) and ``scale_warning``."""
        out: dict[str, Any] = {}
        if getattr(self.track, "has_stationing", False):
            station: Any = "none"
            if self._prev is not None:
                # TrackRangeError (a ValueError): s outside the stationed range
                with contextlib.suppress(ValueError):
                    station = float(self.track.station(self._prev.s))
            out["station"] = station
        out["scale_warning"] = self._scale_warning or "none"
        return out

    def _check_scale(self) -> None:
        """Log `Pipeline.scale_warning()` when its text changes (and when it clears)."""
        warning = self.pipeline.scale_warning()
        if warning == self._scale_warning:
            return
        if warning is not None:
            self.get_logger().warning(warning)
        else:
            self.get_logger().info("encoder scale back within 1 % of the configured wheel radius")
        self._scale_warning = warning

    def _map_tracks(self) -> Any:
        """The rails to draw: the TrackModel, or (id, left, right) per network track (a 2-D
        track's centreline, at ellipsoidal height 0, as its only rail)."""
        if self.network is None:
            return self.track
        net = self.network
        items: list[tuple[str, Any, Any]] = []
        for k, t in enumerate(net.tracks):
            if t.model is not None:
                items.append((t.id, t.model.left, t.model.right))
            else:
                items.append((t.id, net.ecef(k, t.s), None))
        return items

    def _datum_hint(self) -> str:
        if self.network is None:
            return datum_hint(self.track)
        lat, lon, h = (float(v) for v in ecef_to_lla(self.network.ecef(0, 0.0)[0]))
        return f"map_datum not set; e.g. map_datum: [{lat:.7f}, {lon:.7f}, {h:.3f}]"

    def _start_map(self) -> None:
        """With ``map_datum``: the map-frame publishers (``map/odom``, latched ``rails``,
        ``/tf_static`` where tf2_msgs is importable). Without: one line suggesting a datum."""
        s, log = self.settings, self.get_logger()
        if s.map_datum is None:
            log.info(self._datum_hint())
            return
        from rail_localization.ros_map import MapPublishers

        landmarks = self.network.landmarks if self.network is not None else None
        self.map = MapPublishers(
            self,
            MapFrame(s.map_datum),
            tracks=self._map_tracks(),
            landmarks=landmarks,
            map_frame_id=s.map_frame_id,
            earth_frame_id=s.frame_id,
        )
        self.map.publish_static()
        lat, lon, h = s.map_datum
        log.info(
            f"map frame {s.map_frame_id!r}: ENU at lat {lat:.7f} deg, lon {lon:.7f} deg, "
            f"h {h:.3f} m; publishing {self.map.odom_pub.topic_name}"
            + (" (not on a network)" if self.network is not None else "")
            + f" and latched {self.map.rails_pub.topic_name} ({len(self.map.polylines)} rails, "
            f"{len(self.map.landmarks)} landmarks)"
        )
        if self.map.tf_available:
            log.info(f"publishing /tf_static {s.frame_id} -> {s.map_frame_id}")
        else:
            log.info(
                f"tf2_msgs is not importable (PyPI set-up): /tf_static {s.frame_id} -> "
                f"{s.map_frame_id} is not published; map/odom and rails are in "
                f"{s.map_frame_id} already"
            )

    # ---- network mode: which track from GNSS fixes (NetworkFilter); no encoder pose

    def _start_network(self) -> None:
        """Network mode: ``fix`` → `network.NetworkFilter` → ``track_id``; /diagnostics."""
        from rail_localization.network import NetworkFilter

        s, log = self.settings, self.get_logger()
        self.network = self.track
        self.dropped = Counter()
        self.counts = Counter()
        self._last_log = {}
        self._period_rejected = 0
        self._net_est: Any = None  # network.FilterEstimate of the last fix
        self._track_sent: str | None = None
        self.pub_track = self.create_publisher(String, "track_id", 10)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_subscription(NavSatFix, "fix", self._on_network_fix, 10)
        for line in self.startup_lines():
            log.info(line)
        t0 = time.monotonic()
        self.network_filter = NetworkFilter(self.network)
        lat_ = self.network_filter.lattice
        log.info(
            f"track filter: {lat_.n_states} states ({lat_.n_cells} cells x 2 directions), "
            f"built in {time.monotonic() - t0:.2f} s"
        )
        if s.initial_track is not None:
            self._network_prior(s.initial_track, s.initial_track_distance)
            where = (
                "anywhere on it"
                if s.initial_track_distance is None
                else f"at s = {s.initial_track_distance:.3f} m"
            )
            log.info(f"starting on track {s.initial_track} {where}")
        else:
            log.info("waiting for fix (no initial_track: every track equally likely)")
        self._diag_timer = self.create_timer(s.diagnostics_period, self._diag_callback())
        self._track_timer = self.create_timer(TRACK_ID_PERIOD, self._publish_track_id)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._start_map()

    def _network_lines(self) -> list[str]:
        net = self.network
        length = sum(t.length for t in net.tracks)
        kind = (
            "3-D rails" if net.is_3d else "2-D centrelines (GeoJSON: fixes compared horizontally)"
        )
        return [
            f"track file {self.settings.track_path}",
            f"track network: {len(net.tracks)} tracks, {len(net.connections)} connections, "
            f"{length / 1000.0:.3f} km of track, {kind}; {len(net.landmarks)} landmarks",
            "network mode: the track from GNSS fixes on fix (sensor_msgs/msg/NavSatFix) -> "
            "track_id (std_msgs/msg/String); encoders and landmarks are not used and odom, "
            "pose, track_distance are not published on a network (not built yet)",
        ]

    def _network_prior(self, track_id: str, s: float | None) -> None:
        """Start the filter on ``track_id`` (near ``s`` m when given, both directions): 99 %
        of the probability there, 1 % spread over the network so a wrong start recovers."""
        f, net = self.network_filter, self.network
        lat_ = f.lattice
        k = net.index(track_id)
        lo, hi = int(lat_.track_first[k]), int(lat_.track_first[k + 1])
        if s is None:
            cells = np.arange(lo, hi)
        else:
            cells = np.array([lo + int(np.argmin(np.abs(lat_.cell_s[lo:hi] - s)))])
        prior = np.full(lat_.n_states, 0.01 / lat_.n_states)
        share = 0.99 / (2 * len(cells))
        prior[2 * cells] += share
        prior[2 * cells + 1] += share
        f.alpha = prior / prior.sum()

    def _on_network_fix(self, msg: Any) -> None:
        self.counts["fix_messages"] += 1
        cov9 = np.asarray(msg.position_covariance, dtype=float)
        status = int(msg.status.status)
        reason = inputs.first(
            inputs.navsat_reasons(
                status,
                msg.latitude,
                msg.longitude,
                msg.altitude,
                msg.position_covariance_type,
                cov9,
            )
        )
        if reason is not None and reason != inputs.NAVSAT_NO_FIX:
            self._reject(
                reason,
                f"NavSatFix status {status}, {msg.latitude}, {msg.longitude}, {msg.altitude}",
            )
            return
        sigma_h = self.config.gnss_sigma
        if msg.position_covariance_type != NavSatFix.COVARIANCE_TYPE_UNKNOWN:
            var = max(float(cov9[0]), float(cov9[4]))
            if math.isfinite(var) and var > 0.0:
                sigma_h = math.sqrt(var)
        stamp = self._stamp(msg.header.stamp)
        lat, lon = float(msg.latitude), float(msg.longitude)
        if reason is not None:  # NO_FIX: no position, but the motion model still advances
            status = -1
            if not (math.isfinite(lat) and math.isfinite(lon)):  # a placeholder, not used
                lon, lat = (float(v) for v in self.network.lonlat(0, 0.0).reshape(-1)[:2])
        try:
            est = self.network_filter.update(stamp, lat, lon, sigma_h, status)
        except ValueError as exc:  # e.g. a stamp not after the last one
            self._reject("fix_rejected", str(exc))
            return
        self.counts["fix_used" if reason is None else "fix_without_position"] += 1
        self._net_est = est
        if est.track != self._track_sent:
            if self._track_sent is not None:
                self.counts["track_changes"] += 1
            self.get_logger().info(
                f"on track {est.track} (probability {est.probability:.3f}, "
                f"{est.hypotheses} hypotheses)"
            )
            self._publish_track_id()

    def _publish_track_id(self) -> None:
        """Publish the current best track on ``track_id`` (on change and at 1 Hz)."""
        if self._net_est is None:
            return
        self.pub_track.publish(String(data=self._net_est.track))
        self._track_sent = self._net_est.track

    def network_diagnostics_values(self) -> dict[str, Any]:
        """/diagnostics of network mode: ``track``, ``hypotheses``, ``track_probability``,
        ``track_distance`` (m), the fix counters and drops."""
        est = self._net_est
        values: dict[str, Any] = {
            "initialised": est is not None,
            "track": est.track if est is not None else "none",
            "hypotheses": est.hypotheses if est is not None else 0,
            "track_probability": float(est.probability) if est is not None else 0.0,
            "track_distance": float(est.s) if est is not None else "none",
        }
        values.update(self.counts)
        values["dropped_messages"] = sum(self.dropped.values())
        values.update({f"dropped.{k}": v for k, v in sorted(self.dropped.items())})
        return values

    def publish_network_diagnostics(self) -> None:
        """Publish one DiagnosticArray on /diagnostics (network mode)."""
        values = self.network_diagnostics_values()
        rejected = sum(self.dropped.values())
        d_rej, self._period_rejected = rejected - self._period_rejected, rejected
        est = self._net_est
        level, message = "OK", f"on track {est.track}" if est is not None else ""
        if est is None:
            level, message = "WARN", "waiting for a fix (network mode)"
        elif d_rej > 0:
            level, message = "WARN", f"{message}; {d_rej} messages dropped in the last period"
        self.pub_diag.publish(
            rc.diagnostics_msg(
                stamp=self.get_clock().now().nanoseconds * 1e-9,
                name=DIAGNOSTIC_NAME,
                level=level,
                message=message,
                values=values,
                hardware_id=self.get_name(),
            )
        )

    def _on_set_parameters(self, params: list[Any]) -> Any:
        for p in params:
            if p.name == "diagnostics_period":
                try:
                    period = validate_value(SPECS[p.name], p.value)
                except ValueError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
                self._diag_timer.cancel()
                self.destroy_timer(self._diag_timer)
                self._diag_timer = self.create_timer(period, self._diag_callback())
        return SetParametersResult(successful=True)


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
    """Run ``node`` on a SingleThreadedExecutor until ``stop`` is set or its context shuts
    down, seen within SPIN_TIMEOUT s (``spin_once`` loop).

    Not rclpy's EventsExecutor: it runs one callback per message arrival in arrival order,
    so when encoders arrive faster than the node handles them its event queue grows without
    bound and a landmark or fix waits seconds behind it (measured: 3.6 s behind a 4 kHz
    flood; the demo's 20x replay then rejects 7-8 of 11 landmarks). The wait-set executor
    serves every ready subscription each round, and the encoder queue (best effort, depth
    ENCODER_DEPTH) bounds the lag; fixes ahead of the encoders are held (`_hold`).
    """
    executor = SingleThreadedExecutor(context=node.context)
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
