"""Fix, landmark, initial-pose and IMU messages → pipeline calls: the one translation.

Both the live node (rclpy messages) and the bag replay (rosbags messages) hand their
messages here; the two message kinds have the same field names. Each function applies the
input checks of `inputs` and returns either a `Rejected` (reason slug of
`rail_localization.reasons`, and a short, bounded detail for the log) or a `Call` that the
caller makes on its `Pipeline` with `apply`, counting a refusal by the pipeline under
``Call.refused``. The encoder streams have their own vectorised path (`inputs`, `cdr`).
ROS-free.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rail_localization import inputs, stamps

DETAIL_CHARS = 160  # longest detail text of a rejection (the log line stays bounded)


@dataclass(frozen=True)
class Rejected:
    """A message dropped by the input checks: its reason slug and a log detail."""

    reason: str
    detail: str


@dataclass(frozen=True)
class Call:
    """A pipeline call to make: ``getattr(pipeline, method)(*args, **kwargs)``; ``refused``
    is the reason slug to count when the pipeline refuses it (raises its input error)."""

    method: str
    args: tuple[Any, ...]
    kwargs: dict[str, Any] = field(default_factory=dict)
    refused: str = "rejected"


def apply(pipeline: Any, call: Call) -> Any:
    """Make ``call`` on ``pipeline``; its result (the pipeline's input errors propagate)."""
    return getattr(pipeline, call.method)(*call.args, **call.kwargs)


def stamp_ns(msg: Any, fallback_ns: int) -> int:
    """A message's ``header.stamp`` in int ns, or ``fallback_ns`` (the receive time) where the
    stamp is zero, as the contract says for outputs."""
    st = msg.header.stamp
    return int(fallback_ns) if stamps.is_zero(st) else stamps.of_time(st)


def _detail(text: str) -> str:
    return text if len(text) <= DETAIL_CHARS else text[: DETAIL_CHARS - 1] + "…"


def landmark(msg: Any, t_ns: int, *, frame_id: str) -> Rejected | Call:
    """geometry_msgs/PointStamped: in ``frame_id`` (earth) an observed vehicle position, in any
    other frame a detected target in base_link."""
    p = msg.point
    point = np.array([p.x, p.y, p.z], dtype=float)
    reason = inputs.first(inputs.landmark_reasons(point))
    if reason is not None:
        return Rejected(reason, _detail(f"landmark point {p.x}, {p.y}, {p.z}"))
    method = (
        "on_landmark_earth"
        if inputs.landmark_in_earth(msg.header.frame_id, frame_id)
        else "on_landmark_body"
    )
    return Call(method, (t_ns, point), refused="landmark_rejected")


def navsat(msg: Any, t_ns: int) -> Rejected | Call:
    """sensor_msgs/NavSatFix: a valid fix (status, finite values, covariance) → on_navsat."""
    cov9 = np.asarray(msg.position_covariance, dtype=float)
    vals = (float(msg.latitude), float(msg.longitude), float(msg.altitude))
    reason = inputs.first(
        inputs.navsat_reasons(msg.status.status, *vals, msg.position_covariance_type, cov9)
    )
    if reason is not None:
        return Rejected(
            reason,
            _detail(f"NavSatFix status {msg.status.status}, {vals[0]}, {vals[1]}, {vals[2]}"),
        )
    unknown = msg.position_covariance_type == inputs.COVARIANCE_TYPE_UNKNOWN
    cov = None if unknown else cov9.reshape(3, 3)
    return Call("on_navsat", (t_ns, *vals), {"covariance": cov, "valid": True}, "fix_rejected")


def initial_pose(msg: Any, t_ns: int, *, frame_id: str) -> Rejected | Call:
    """geometry_msgs/PoseWithCovarianceStamped in ``frame_id`` → on_initial_pose."""
    pos, quat, cov = inputs.pose_with_covariance_arrays(msg)
    reason = inputs.first(
        inputs.initial_pose_reasons(msg.header.frame_id, frame_id, pos, quat, cov)
    )
    if reason is not None:
        return Rejected(
            reason,
            _detail(
                f"initialpose in frame {str(msg.header.frame_id)!r} (expected {frame_id!r}),"
                f" position {pos}, quaternion {quat}"
            ),
        )
    cov6 = cov.reshape(6, 6)
    return Call(
        "on_initial_pose",
        (t_ns, pos, quat / float(np.linalg.norm(quat))),
        {"covariance": cov6 if np.any(cov6) else None},
        "initialpose_rejected",
    )


def imu(msg: Any, t_ns: int) -> Call:
    """sensor_msgs/Imu: the yaw rate (``angular_velocity.z``, rad/s about base_link z) →
    on_imu (the pipeline checks and integrates it between encoder updates)."""
    return Call("on_imu", (t_ns, float(msg.angular_velocity.z)), refused="imu_rejected")
