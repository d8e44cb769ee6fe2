"""Live map-frame publishers: latched rails over real DDS (loopback), map/odom, and the
earth → map static transform with and without tf2_msgs (the PyPI set-up has none)."""

from __future__ import annotations

import importlib
import time
import types
from typing import Any

import numpy as np
import pytest
import rclpy
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from scipy.spatial.transform import Rotation
from visualization_msgs.msg import Marker, MarkerArray

from rail_localization import ros_map
from rail_localization.mapframe import MapFrame, default_datum
from rail_localization.simulation import SimulationConfig, simulate
from rail_localization.track import TrackModel, track_from_points


@pytest.fixture(scope="module")
def track() -> TrackModel:
    run = simulate(SimulationConfig(forward_distance=20.0, landmarks=2, fixes=0, rate=20.0))
    s = run.survey
    lms = [{"id": i, "position": p} for i, p in zip(s.landmark_ids, s.landmarks, strict=True)]
    return track_from_points(s.left, s.right, landmarks=lms)


class FakePublisher:
    def __init__(self, msg_type: Any, topic: str, qos: Any) -> None:
        self.msg_type, self.topic, self.qos = msg_type, topic, qos
        self.sent: list[Any] = []

    def publish(self, msg: Any) -> None:
        self.sent.append(msg)

    def get_subscription_count(self) -> int:
        return 1


class FakeNode:
    """Records publishers; enough of rclpy.Node for MapPublishers without DDS."""

    def __init__(self) -> None:
        self.pubs: dict[str, FakePublisher] = {}

    def create_publisher(self, msg_type: Any, topic: str, qos: Any) -> FakePublisher:
        self.pubs[topic] = FakePublisher(msg_type, topic, qos)
        return self.pubs[topic]


class FakeTFMessage:
    def __init__(self) -> None:
        self.transforms: list[Any] = []


def _import_without_tf2(monkeypatch: pytest.MonkeyPatch, fake: Any | None) -> None:
    real = importlib.import_module

    def patched(name: str, *args: Any, **kwargs: Any) -> Any:
        if name.startswith("tf2_msgs"):
            if fake is None:
                raise ModuleNotFoundError(f"No module named {name!r}")
            return fake
        return real(name, *args, **kwargs)

    monkeypatch.setattr(ros_map.importlib, "import_module", patched)


def test_tf_static_only_when_tf2_msgs_is_importable(
    monkeypatch: pytest.MonkeyPatch, track: TrackModel
) -> None:
    frame = MapFrame(default_datum(track))
    stamp = rclpy.time.Time(seconds=5).to_msg()
    # missing (the PyPI set-up): no /tf_static publisher, the rails still latched
    _import_without_tf2(monkeypatch, None)
    assert ros_map.tf_message_class() is None
    node = FakeNode()
    pubs = ros_map.MapPublishers(node, frame, tracks=track)
    assert not pubs.tf_available and set(node.pubs) == {"map/odom", "rails"}
    pubs.publish_static(stamp)
    assert len(node.pubs["rails"].sent) == 1
    assert node.pubs["rails"].qos == ros_map.LATCHED_QOS
    # present (a ROS install): a latched /tf_static with earth -> map
    _import_without_tf2(monkeypatch, types.SimpleNamespace(TFMessage=FakeTFMessage))
    node = FakeNode()
    pubs = ros_map.MapPublishers(node, frame, tracks=track, map_frame_id="site")
    assert pubs.tf_available and node.pubs["/tf_static"].msg_type is FakeTFMessage
    assert node.pubs["/tf_static"].qos.durability == rclpy.qos.DurabilityPolicy.TRANSIENT_LOCAL
    pubs.publish_static(stamp)
    (msg,) = node.pubs["/tf_static"].sent
    (tf,) = msg.transforms
    assert (tf.header.frame_id, tf.child_frame_id) == ("earth", "site")
    assert (tf.header.stamp.sec, tf.header.stamp.nanosec) == (5, 0)
    t = tf.transform.translation
    assert np.array_equal([t.x, t.y, t.z], frame.origin)
    r = tf.transform.rotation
    assert np.allclose(Rotation.from_quat([r.x, r.y, r.z, r.w]).as_matrix(), frame.rotation.T)


def test_real_import_matches_the_environment() -> None:
    have = importlib.util.find_spec("tf2_msgs") is not None
    assert (ros_map.tf_message_class() is not None) == have


def test_odometry_to_map(track: TrackModel) -> None:
    frame = MapFrame(default_datum(track))
    rng = np.random.default_rng(2)
    msg = Odometry()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1_700_000_000, 123_456_789
    msg.header.frame_id, msg.child_frame_id = "earth", "base_link"
    p = track.position(10.0)
    q = Rotation.random(random_state=rng).as_quat()
    msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = map(float, p)
    o = msg.pose.pose.orientation
    o.x, o.y, o.z, o.w = map(float, q)
    A = rng.normal(size=(6, 6))
    msg.pose.covariance = (A @ A.T).reshape(36)
    msg.twist.twist.linear.x = 1.25
    out = ros_map.odometry_to_map(frame, msg)
    assert out.header.frame_id == "map" and out.child_frame_id == "base_link"
    assert (out.header.stamp.sec, out.header.stamp.nanosec) == (1_700_000_000, 123_456_789)
    pp = out.pose.pose.position
    assert np.allclose([pp.x, pp.y, pp.z], frame.to_map(p), atol=1e-9)
    oq = out.pose.pose.orientation
    assert np.allclose([oq.x, oq.y, oq.z, oq.w], frame.quaternion_to_map(q), atol=1e-12)
    assert np.allclose(out.pose.covariance.reshape(6, 6), frame.covariance_to_map(A @ A.T))
    assert out.twist.twist.linear.x == 1.25
    reused = Odometry()
    assert ros_map.odometry_to_map(frame, msg, out=reused) is reused
    assert reused == out


def test_rails_are_latched_over_dds(context: Any, track: TrackModel) -> None:
    frame = MapFrame(default_datum(track))
    pub_node = rclpy.create_node("map_pub", context=context)
    sub_node = rclpy.create_node("map_sub", context=context)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(pub_node)
    ex.add_node(sub_node)
    try:
        pubs = ros_map.MapPublishers(pub_node, frame, tracks=track)
        pubs.publish_static()
        got: list[MarkerArray] = []
        odoms: list[Odometry] = []
        # subscribing after the publication: transient-local delivers the last message
        sub_node.create_subscription(MarkerArray, "rails", got.append, ros_map.LATCHED_QOS)
        sub_node.create_subscription(Odometry, "map/odom", odoms.append, 10)
        deadline = time.monotonic() + 10.0
        msg = Odometry()
        msg.header.frame_id = "earth"
        p = track.position(5.0)
        msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = map(float, p)
        msg.pose.pose.orientation.w = 1.0
        while (not got or not odoms) and time.monotonic() < deadline:
            pubs.publish_odom(msg)
            ex.spin_once(timeout_sec=0.05)
        assert got, "latched rails not received"
        strips = [m for m in got[0].markers if m.type == Marker.LINE_STRIP]
        assert [(m.ns, m.id) for m in strips] == [("rails/track", 0), ("rails/track", 1)]
        assert all(m.header.frame_id == "map" and m.frame_locked for m in got[0].markers)
        texts = [m.text for m in got[0].markers if m.type == Marker.TEXT_VIEW_FACING]
        assert texts == [lm.id for lm in track.landmarks]
        first = strips[0].points[0]
        assert np.allclose(
            frame.to_earth([first.x, first.y, first.z]), track.position(0.0), atol=1e-6
        )
        assert odoms and odoms[0].header.frame_id == "map"
        q = odoms[0].pose.pose.position
        assert np.allclose([q.x, q.y, q.z], frame.to_map(p), atol=1e-9)
    finally:
        ex.shutdown(timeout_sec=1.0)
        pub_node.destroy_node()
        sub_node.destroy_node()
