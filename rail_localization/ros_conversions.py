"""PoseEstimate and diagnostics to rclpy messages; float-second stamps ⇄ builtin_interfaces/Time.

Frames: the pose is in ``frame_id`` (``earth``, ECEF EPSG:4978), the twist in
``child_frame_id`` (``base_link``, REP 103 body axes). Covariances are 6×6 row-major in
REP 103 order (x, y, z, roll, pitch, yaw).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from numpy.typing import ArrayLike, NDArray
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64

from rail_localization import stamps

LEVELS = {
    "OK": DiagnosticStatus.OK,
    "WARN": DiagnosticStatus.WARN,
    "ERROR": DiagnosticStatus.ERROR,
    "STALE": DiagnosticStatus.STALE,
}

# Smallest variance put on the diagonal so that a covariance stays positive definite.
_VAR_FLOOR = 1e-12


def to_time(t: float) -> Time:
    """Float seconds to a builtin_interfaces/Time (exact to the nanosecond)."""
    sec, nsec = divmod(round(float(t) * 1e9), 1_000_000_000)
    return Time(sec=int(sec), nanosec=int(nsec))


def time_from_ns(ns: int) -> Time:
    """Integer nanoseconds to a builtin_interfaces/Time (exact)."""
    sec, nsec = stamps.split(ns)
    return Time(sec=sec, nanosec=nsec)


def from_time(stamp: Any) -> float:
    """A builtin_interfaces/Time (or a message with ``header.stamp``) to float seconds."""
    if hasattr(stamp, "header"):
        stamp = stamp.header.stamp
    return stamp.sec + stamp.nanosec * 1e-9


def is_zero(stamp: Any) -> bool:
    """True for the unset stamp 0 s 0 ns."""
    return stamp.sec == 0 and stamp.nanosec == 0


def stamp_or_now(msg_stamp: Any, clock: Any) -> float:
    """The message stamp in float seconds, or the clock's now when the stamp is zero."""
    return from_time(stamp_msg_or_now(msg_stamp, clock))


def stamp_msg_or_now(msg_stamp: Any, clock: Any) -> Time:
    """The message stamp as a builtin_interfaces/Time (exact), or the clock's now when zero."""
    if is_zero(msg_stamp):
        return clock.now().to_msg()
    return Time(sec=msg_stamp.sec, nanosec=msg_stamp.nanosec)


def twist_variances(
    speed: float,
    wx: float,
    wy: float,
    wz: float,
    *,
    speed_sigma: float,
    orientation_sigma: float,
) -> tuple[float, float, float, float, float, float]:
    """The diagonal of `twist_covariance` (REP 103 order: vx, vy, vz, roll, pitch, yaw
    rates; m²/s², rad²/s²) from float arguments: plain float arithmetic, for the live node
    at 1 kHz."""
    v = abs(speed)
    rel = min(speed_sigma / v if v > 1e-9 else 1.0, 1.0)
    lateral = max((v * orientation_sigma) ** 2, _VAR_FLOOR)
    return (
        max(speed_sigma**2, _VAR_FLOOR),
        lateral,
        lateral,
        max((abs(wx) * rel) ** 2, _VAR_FLOOR),
        max((abs(wy) * rel) ** 2, _VAR_FLOOR),
        max((abs(wz) * rel) ** 2, _VAR_FLOOR),
    )


def set_stamp(stamp: Time, ns: int) -> None:
    """Set a builtin_interfaces/Time in place to integer nanoseconds ``ns`` (exact)."""
    stamp.sec, stamp.nanosec = divmod(ns, stamps.NS_PER_S)


def fill_pose(pose: Any, position: Sequence[float], quaternion: Sequence[float]) -> None:
    """Set a geometry_msgs/Pose in place: ``position`` (3 floats, m), ``quaternion`` (xyzw)."""
    p = pose.position
    p.x, p.y, p.z = position[0], position[1], position[2]
    o = pose.orientation
    o.x, o.y, o.z, o.w = quaternion


def fill_twist(
    twist: Any, speed: float, angular: Sequence[float], variances: Sequence[float]
) -> None:
    """Set a geometry_msgs/TwistWithCovariance in place: forward ``speed`` (m/s, body x),
    body ``angular`` rates (rad/s) and the covariance diagonal ``variances`` (6; the
    off-diagonal entries are set to 0)."""
    t = twist.twist
    t.linear.x = speed
    a = t.angular
    a.x, a.y, a.z = angular
    cov = twist.covariance
    cov.fill(0.0)
    cov[0], cov[7], cov[14], cov[21], cov[28], cov[35] = variances


def twist_covariance(
    speed: float,
    angular: ArrayLike,
    *,
    speed_sigma: float,
    orientation_sigma: float,
) -> NDArray[np.float64]:
    """6×6 twist covariance in base_link for a rail vehicle.

    ``speed_sigma`` (m/s) is the 1σ of the forward speed; the lateral and vertical
    velocities are zero by the rail constraint, up to the model's orientation error
    (``orientation_sigma``, rad) turning forward speed sideways; the angular rate (rad/s)
    follows the geometry, so its relative error is that of the speed.
    """
    w = np.asarray(angular, dtype=float).reshape(3)
    var = twist_variances(
        float(speed),
        float(w[0]),
        float(w[1]),
        float(w[2]),
        speed_sigma=speed_sigma,
        orientation_sigma=orientation_sigma,
    )
    out = np.zeros((6, 6))
    out.flat[::7] = var
    return out


class OdometryBytes:
    """One nav_msgs/Odometry serialised in place: a byte buffer of rclpy's own serialisation
    of it, its 85 float64 (pose, pose covariance, twist, twist covariance) a numpy view.

    For fixed frame ids the layout is fixed: stamp at bytes 4..12, the two strings, then the
    doubles. The layout is read off ``rclpy.serialization.serialize_message`` of a probe
    (so the bytes are those the middleware would make of the message); ValueError if it is
    not as expected. Publishing `data` skips the message's field-by-field conversion and
    serialisation (more than half of the live node's per-update time).
    """

    _SEC, _NSEC = 123_456_789, 987_654_321

    def __init__(self, frame_id: str, child_frame_id: str) -> None:
        marks = [1.0 + k / 128.0 for k in range(85)]  # exact, distinct doubles
        probe = Odometry()
        probe.header.stamp = Time(sec=self._SEC, nanosec=self._NSEC)
        probe.header.frame_id, probe.child_frame_id = frame_id, child_frame_id
        fill_pose(probe.pose.pose, marks[0:3], marks[3:7])
        probe.pose.covariance = np.array(marks[7:43])
        t = probe.twist.twist
        t.linear.x, t.linear.y, t.linear.z = marks[43:46]
        t.angular.x, t.angular.y, t.angular.z = marks[46:49]
        probe.twist.covariance = np.array(marks[49:85])
        raw = serialize_message(probe)
        off = raw.find(struct.pack("<85d", *marks))
        if (
            raw[:4] != b"\x00\x01\x00\x00"
            or raw[4:12] != struct.pack("<iI", self._SEC, self._NSEC)
            or off < 0
            or off + 85 * 8 != len(raw)
        ):
            raise ValueError("nav_msgs/Odometry serialisation: layout not as expected")
        self._buf = bytearray(raw)
        self.offset = off  # of the doubles, in bytes
        # the alignment padding after each string: zeros (the probe's is unspecified)
        end1 = 16 + int.from_bytes(raw[12:16], "little")  # CDR offsets count from byte 4
        start2 = 4 + ((end1 - 4 + 3) & ~3)
        end2 = start2 + 4 + int.from_bytes(raw[start2 : start2 + 4], "little")
        self._buf[end1:start2] = bytes(start2 - end1)
        self._buf[end2:off] = bytes(off - end2)
        self.doubles = np.frombuffer(self._buf, dtype="<f8", count=85, offset=off)
        self.doubles[:] = 0.0
        self.pose_covariance = self.doubles[7:43]  # views, filled in place
        self.twist_covariance = self.doubles[49:85]

    def fill(
        self,
        stamp_ns: int,
        position: Sequence[float],
        quaternion: Sequence[float],
        speed: float,
        angular: Sequence[float],
        twist_variances: Sequence[float],
    ) -> None:
        """Set the stamp (int ns), pose (ECEF m, xyzw), forward speed (m/s), body rates
        (rad/s) and the twist covariance diagonal; the pose covariance is `pose_covariance`
        (36, row-major), written by the caller."""
        sec, nsec = divmod(stamp_ns, stamps.NS_PER_S)
        struct.pack_into("<iI", self._buf, 4, sec, nsec)
        d = self.doubles
        d[0], d[1], d[2] = position[0], position[1], position[2]
        d[3], d[4], d[5], d[6] = quaternion
        d[43] = speed
        d[46], d[47], d[48] = angular
        c = self.twist_covariance
        c[0], c[7], c[14], c[21], c[28], c[35] = twist_variances

    def data(self) -> bytes:
        """The serialised message (a copy: publish it)."""
        return bytes(self._buf)


def odometry_msg(
    est: Any,
    *,
    frame_id: str,
    child_frame_id: str,
    angular: ArrayLike = (0.0, 0.0, 0.0),
    twist_cov: NDArray[np.float64] | None = None,
    stamp: Time | None = None,
    out: Odometry | None = None,
) -> Odometry:
    """nav_msgs/Odometry of a PoseEstimate: pose in ``frame_id``, twist in ``child_frame_id``.

    ``angular`` is the body angular velocity (rad/s); ``twist_cov`` the 6×6 twist covariance
    (default: the speed and rates given a 1σ of 1 % plus a 1 mm/s floor). ``stamp``: the
    header stamp to carry exactly (the input message's), default ``est.stamp`` rounded to ns.
    ``out``: a message to fill in place and return (saves building one per update; every
    field set here is overwritten).
    """
    msg = Odometry() if out is None else out
    msg.header.stamp = time_from_ns(est.stamp_ns) if stamp is None else stamp
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    _fill_pose(msg.pose.pose, est)
    msg.pose.covariance = np.ascontiguousarray(est.covariance, dtype=float).reshape(36)
    w = np.asarray(angular, dtype=float).reshape(3)
    msg.twist.twist.linear.x = float(est.speed)
    msg.twist.twist.angular.x, msg.twist.twist.angular.y, msg.twist.twist.angular.z = (
        float(w[0]),
        float(w[1]),
        float(w[2]),
    )
    if twist_cov is None:
        twist_cov = twist_covariance(
            est.speed, w, speed_sigma=0.01 * abs(est.speed) + 1e-3, orientation_sigma=0.0
        )
    msg.twist.covariance = np.ascontiguousarray(twist_cov, dtype=float).reshape(36)
    return msg


def _fill_pose(pose: Any, est: Any) -> None:
    p = est.position
    q = est.quaternion
    pose.position.x, pose.position.y, pose.position.z = float(p[0]), float(p[1]), float(p[2])
    o = pose.orientation
    o.x, o.y, o.z, o.w = float(q[0]), float(q[1]), float(q[2]), float(q[3])


def pose_stamped_msg(est: Any, *, frame_id: str, stamp: Time | None = None) -> PoseStamped:
    """geometry_msgs/PoseStamped of a PoseEstimate (pose of base_link in ``frame_id``);
    ``stamp`` as in `odometry_msg`."""
    msg = PoseStamped()
    msg.header.stamp = time_from_ns(est.stamp_ns) if stamp is None else stamp
    msg.header.frame_id = frame_id
    _fill_pose(msg.pose, est)
    return msg


def float64_msg(value: float) -> Float64:
    """std_msgs/Float64 of a value (the track distance s, m)."""
    return Float64(data=float(value))


def _text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:.9g}"
    if isinstance(value, (np.floating, np.integer)):
        return _text(value.item())
    return str(value)


def diagnostics_msg(
    *,
    stamp: float,
    name: str,
    level: str,
    message: str,
    values: Mapping[str, Any] | Sequence[tuple[str, Any]],
    hardware_id: str = "",
) -> DiagnosticArray:
    """diagnostic_msgs/DiagnosticArray with one DiagnosticStatus.

    ``level`` is ``OK``, ``WARN``, ``ERROR`` or ``STALE``; ``values`` the key-value pairs
    (numbers printed in full precision, bools as true/false).
    """
    items = values.items() if isinstance(values, Mapping) else values
    status = DiagnosticStatus(
        level=LEVELS[level],
        name=name,
        message=message,
        hardware_id=hardware_id,
        values=[KeyValue(key=str(k), value=_text(v)) for k, v in items],
    )
    msg = DiagnosticArray(status=[status])
    msg.header.stamp = to_time(stamp)
    return msg


def diagnostics_values(msg: DiagnosticArray) -> dict[str, str]:
    """The key-value pairs of the first status of a DiagnosticArray (for tests and tools)."""
    return {kv.key: kv.value for kv in msg.status[0].values} if msg.status else {}
