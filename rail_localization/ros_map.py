"""Map-frame outputs of the live node (rclpy messages): ``map/odom``, latched ``rails``, and
the static ``earth → map`` transform on ``/tf_static`` when ``tf2_msgs`` is importable.

A ROS 2 install has ``tf2_msgs``; the PyPI set-up (``ros-jazzy-rclpy`` +
``ros-jazzy-common-interfaces`` wheels) does not, so there the transform is not published
live (output bags still carry it: rosbags has the type). Numerics in ``mapframe`` /
``visualization``; this module only fills messages.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterable
from typing import Any

from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Point, TransformStamped
from nav_msgs.msg import Odometry
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from rail_localization.mapframe import MapFrame
from rail_localization.visualization import (
    LANDMARK_COLOUR,
    RAIL_COLOURS,
    LandmarkPoint,
    RailPolyline,
    Tracks,
    landmark_points,
    rail_polylines,
)

# Latched: a subscriber that joins later still gets the last message (rails, static tf).
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
LINE_WIDTH = 0.05  # m
LANDMARK_DIAMETER = 0.3  # m
TEXT_HEIGHT = 0.4  # m


def tf_message_class() -> Any | None:
    """``tf2_msgs.msg.TFMessage`` if importable (a ROS install), else None (PyPI set-up)."""
    try:
        return importlib.import_module("tf2_msgs.msg").TFMessage
    except (ImportError, AttributeError):
        return None


def _colour(rgba: Iterable[float]) -> ColorRGBA:
    r, g, b, a = (float(v) for v in rgba)
    return ColorRGBA(r=r, g=g, b=b, a=a)


def _marker(
    stamp: Time, frame_id: str, ns: str, mid: int, mtype: int, colour: Iterable[float]
) -> Marker:
    m = Marker()
    m.header.stamp = stamp
    m.header.frame_id = frame_id
    m.ns = ns
    m.id = int(mid)
    m.type = int(mtype)
    m.action = Marker.ADD
    m.pose.orientation.w = 1.0
    m.color = _colour(colour)
    m.lifetime = Duration(sec=0, nanosec=0)  # forever
    m.frame_locked = True
    return m


def rails_marker_array(
    polylines: Iterable[RailPolyline],
    landmarks: Iterable[LandmarkPoint] = (),
    *,
    frame_id: str = "map",
    stamp: Time | None = None,
) -> MarkerArray:
    """visualization_msgs/MarkerArray: the same markers as ``map_messages.rails_marker_array``
    (ns ``rails/<track>`` LINE_STRIP id 0 left / 1 right; ``landmarks`` SPHERE and
    ``landmark_ids`` TEXT_VIEW_FACING), as rclpy messages."""
    t = stamp if stamp is not None else Time()
    out = MarkerArray()
    for p in polylines:
        m = _marker(
            t,
            frame_id,
            f"rails/{p.track_id}",
            0 if p.rail == "left" else 1,
            Marker.LINE_STRIP,
            RAIL_COLOURS.get(p.rail, (0.5, 0.5, 0.5, 1.0)),
        )
        m.scale.x = LINE_WIDTH
        m.points = [Point(x=float(a), y=float(b), z=float(c)) for a, b, c in p.points]
        out.markers.append(m)
    for i, lm in enumerate(landmarks):
        x, y, z = (float(v) for v in lm.position)
        s = _marker(t, frame_id, "landmarks", i, Marker.SPHERE, LANDMARK_COLOUR)
        s.pose.position.x, s.pose.position.y, s.pose.position.z = x, y, z
        s.scale.x = s.scale.y = s.scale.z = LANDMARK_DIAMETER
        txt = _marker(t, frame_id, "landmark_ids", i, Marker.TEXT_VIEW_FACING, (1.0, 1.0, 1.0, 1.0))
        txt.pose.position.x, txt.pose.position.y, txt.pose.position.z = x, y, z + 0.5
        txt.scale.z = TEXT_HEIGHT
        txt.text = lm.id
        out.markers += [s, txt]
    return out


def transform_stamped(
    frame: MapFrame,
    *,
    stamp: Time | None = None,
    parent_frame_id: str = "earth",
    map_frame_id: str = "map",
) -> TransformStamped:
    """geometry_msgs/TransformStamped ``parent_frame_id → map_frame_id`` (the map's pose in
    ``earth``)."""
    t, q = frame.earth_to_map_transform()
    tf = TransformStamped()
    tf.header.stamp = stamp if stamp is not None else Time()
    tf.header.frame_id = parent_frame_id
    tf.child_frame_id = map_frame_id
    tf.transform.translation.x, tf.transform.translation.y, tf.transform.translation.z = (
        float(t[0]),
        float(t[1]),
        float(t[2]),
    )
    r = tf.transform.rotation
    r.x, r.y, r.z, r.w = (float(v) for v in q)
    return tf


def odometry_to_map(
    frame: MapFrame, msg: Odometry, *, map_frame_id: str = "map", out: Odometry | None = None
) -> Odometry:
    """``msg`` (nav_msgs/Odometry in ``earth``) in ``map``: same stamp and child frame, pose
    and 6×6 pose covariance rotated, twist (in ``child_frame_id``) unchanged. Written into
    ``out`` when given (the live node reuses one message: building one costs ~20 µs)."""
    if out is None:
        out = Odometry()
    out.header.stamp = msg.header.stamp
    out.header.frame_id = map_frame_id
    out.child_frame_id = msg.child_frame_id
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    pp, pq = out.pose.pose.position, out.pose.pose.orientation
    pp.x, pp.y, pp.z = frame.point_to_map(p.x, p.y, p.z)
    pq.x, pq.y, pq.z, pq.w = frame.quat_to_map(q.x, q.y, q.z, q.w)
    B = frame.pose_rotation
    out.pose.covariance = (B @ msg.pose.covariance.reshape(6, 6) @ B.T).reshape(36)
    out.twist = msg.twist
    return out


class MapPublishers:
    """The live node's map-frame publishers on ``node``.

    ``map/odom`` (reliable, depth 10), ``rails`` (latched), and ``/tf_static`` (latched,
    only when ``tf2_msgs`` is importable: ``tf_available``). Call :meth:`publish_static` once
    after start and :meth:`publish_odom` with every ``earth`` Odometry.
    """

    def __init__(
        self,
        node: Any,
        frame: MapFrame,
        *,
        tracks: Tracks | None = None,
        landmarks: Iterable[Any] | None = None,
        map_frame_id: str = "map",
        earth_frame_id: str = "earth",
        odom_topic: str = "map/odom",
        rails_topic: str = "rails",
    ) -> None:
        self.node = node
        self.frame = frame
        self.map_frame_id = map_frame_id
        self.earth_frame_id = earth_frame_id
        self.polylines = rail_polylines(tracks, frame) if tracks is not None else []
        self.landmarks = landmark_points(tracks, frame, landmarks=landmarks)
        self.odom_pub = node.create_publisher(Odometry, odom_topic, 10)
        self._out: Odometry | None = None
        self.rails_pub = node.create_publisher(MarkerArray, rails_topic, LATCHED_QOS)
        self.tf_cls = tf_message_class()
        self.tf_available = self.tf_cls is not None
        self.tf_pub = (
            node.create_publisher(self.tf_cls, "/tf_static", LATCHED_QOS)
            if self.tf_cls is not None
            else None
        )

    def publish_static(self, stamp: Time | None = None) -> None:
        """Publish the rails MarkerArray and (when available) the ``earth → map`` transform."""
        t = stamp if stamp is not None else self.node.get_clock().now().to_msg()
        self.rails_pub.publish(
            rails_marker_array(self.polylines, self.landmarks, frame_id=self.map_frame_id, stamp=t)
        )
        if self.tf_pub is not None and self.tf_cls is not None:
            msg = self.tf_cls()
            msg.transforms = [
                transform_stamped(
                    self.frame,
                    stamp=t,
                    parent_frame_id=self.earth_frame_id,
                    map_frame_id=self.map_frame_id,
                )
            ]
            self.tf_pub.publish(msg)

    def publish_odom(self, msg: Odometry) -> bool:
        """Publish ``msg`` (in ``earth``) on ``map/odom`` if anyone subscribes; True if sent."""
        if self.odom_pub.get_subscription_count() == 0:
            return False
        self._out = odometry_to_map(self.frame, msg, map_frame_id=self.map_frame_id, out=self._out)
        self.odom_pub.publish(self._out)
        return True
