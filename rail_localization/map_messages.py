"""Map-frame messages for output bags (rosbags, ROS 2 Jazzy typestore; no rclpy).

Builders: ``rails_marker_array`` (visualization_msgs/MarkerArray: one LINE_STRIP per rail per
track, landmarks as SPHERE + TEXT_VIEW_FACING), ``tf_static_msg`` (tf2_msgs/TFMessage
``earth → map``), ``map_odometry_bytes`` (nav_msgs/Odometry in ``map``), ``map_path_msg``
(nav_msgs/Path in ``map``), ``navsat_fix_msgs`` (sensor_msgs/NavSatFix for Foxglove's Map
panel). ``write_map_topics`` writes all of them into an open rosbags ``Writer`` or a
``bag_io.BagWriter``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rail_localization import bag_io
from rail_localization.bag_io import TYPESTORE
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

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

_T = TYPESTORE.types
Marker = _T["visualization_msgs/msg/Marker"]
MarkerArray = _T["visualization_msgs/msg/MarkerArray"]
ColorRGBA = _T["std_msgs/msg/ColorRGBA"]
Duration = _T["builtin_interfaces/msg/Duration"]
Transform = _T["geometry_msgs/msg/Transform"]
TransformStamped = _T["geometry_msgs/msg/TransformStamped"]
TFMessage = _T["tf2_msgs/msg/TFMessage"]
Float64 = _T["std_msgs/msg/Float64"]

MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
FLOAT64 = "std_msgs/msg/Float64"

# visualization_msgs/Marker constants
ADD, SPHERE, LINE_STRIP, TEXT_VIEW_FACING = 0, 2, 4, 9

RAILS_TOPIC = "/rails"
TF_STATIC_TOPIC = "/tf_static"
LINE_WIDTH = 0.05  # m, drawn rail width
LANDMARK_DIAMETER = 0.3  # m
TEXT_HEIGHT = 0.4  # m
NAVSAT_PERIOD = 0.5  # s between NavSatFix / track-distance samples of a method
PATH_SPACING = 0.1  # m of travel between poses of the map-frame Path
CHUNK = 20_000  # odometry rows encoded at a time


class MapTrajectory(Protocol):
    """One method's poses (``replay.MethodTrajectory`` fits): stamps (N,) int ns, ECEF
    positions (N, 3), quaternions (N, 4) xyzw base_link → earth, covariances (N, 6, 6) or None,
    speed (N,) m/s; optional ``s`` (N,) m."""

    stamps_ns: Any
    positions: Any
    quaternions: Any
    covariances: Any
    speed: Any


# ---------------------------------------------------------------- builders


def _time(ns: int) -> Any:
    return bag_io.time_from_ns(int(ns))


def _point(p: ArrayLike) -> Any:
    x, y, z = (float(v) for v in np.asarray(p, dtype=float).reshape(3))
    return bag_io.Point(x=x, y=y, z=z)


def _vec3(v: ArrayLike) -> Any:
    x, y, z = (float(c) for c in np.asarray(v, dtype=float).reshape(3))
    return bag_io.Vector3(x=x, y=y, z=z)


def _quat(q: ArrayLike) -> Any:
    x, y, z, w = (float(c) for c in np.asarray(q, dtype=float).reshape(4))
    return bag_io.Quaternion(x=x, y=y, z=z, w=w)


def _colour(rgba: Sequence[float]) -> Any:
    r, g, b, a = (float(v) for v in rgba)
    return ColorRGBA(r=r, g=g, b=b, a=a)


def _marker(
    *,
    frame_id: str,
    stamp_ns: int,
    ns: str,
    mid: int,
    mtype: int,
    colour: Sequence[float],
    scale: Sequence[float],
    position: ArrayLike = (0.0, 0.0, 0.0),
    points: ArrayLike | None = None,
    text: str = "",
) -> Any:
    pts = [] if points is None else [_point(p) for p in np.asarray(points, dtype=float)]
    sx, sy, sz = (float(v) for v in scale)
    return Marker(
        header=bag_io.Header(stamp=_time(stamp_ns), frame_id=frame_id),
        ns=ns,
        id=int(mid),
        type=int(mtype),
        action=ADD,
        pose=bag_io.pose_msg(position, (0.0, 0.0, 0.0, 1.0)),
        scale=_vec3((sx, sy, sz)),
        color=_colour(colour),
        lifetime=Duration(sec=0, nanosec=0),  # 0 = forever: a latched topic
        frame_locked=True,  # re-transformed with its frame each time it is drawn
        points=pts,
        colors=[],
        texture_resource="",
        texture=_T["sensor_msgs/msg/CompressedImage"](
            header=bag_io.Header(stamp=_time(0), frame_id=""),
            format="",
            data=np.zeros(0, dtype=np.uint8),
        ),
        uv_coordinates=[],
        text=text,
        mesh_resource="",
        mesh_file=_T["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
        mesh_use_embedded_materials=False,
    )


def rails_marker_array(
    polylines: Iterable[RailPolyline],
    landmarks: Iterable[LandmarkPoint] = (),
    *,
    frame_id: str = "map",
    stamp_ns: int = 0,
    line_width: float = LINE_WIDTH,
    landmark_diameter: float = LANDMARK_DIAMETER,
    text_height: float = TEXT_HEIGHT,
) -> Any:
    """visualization_msgs/MarkerArray of rails (polyline points already in ``frame_id``).

    Rails: ns ``rails/<track_id>``, id 0 left / 1 right, LINE_STRIP, colour per rail
    (``RAIL_COLOURS``). Landmarks: ns ``landmarks`` SPHERE and ns ``landmark_ids``
    TEXT_VIEW_FACING (the id, 0.5 m above), ids 0.. in order. Lifetime 0 (forever),
    ``frame_locked``: meant for a latched topic.
    """
    markers = []
    for p in polylines:
        markers.append(
            _marker(
                frame_id=frame_id,
                stamp_ns=stamp_ns,
                ns=f"rails/{p.track_id}",
                mid=0 if p.rail == "left" else 1,
                mtype=LINE_STRIP,
                colour=RAIL_COLOURS.get(p.rail, (0.5, 0.5, 0.5, 1.0)),
                scale=(line_width, 0.0, 0.0),
                points=p.points,
            )
        )
    for i, lm in enumerate(landmarks):
        d = landmark_diameter
        markers.append(
            _marker(
                frame_id=frame_id,
                stamp_ns=stamp_ns,
                ns="landmarks",
                mid=i,
                mtype=SPHERE,
                colour=LANDMARK_COLOUR,
                scale=(d, d, d),
                position=lm.position,
            )
        )
        markers.append(
            _marker(
                frame_id=frame_id,
                stamp_ns=stamp_ns,
                ns="landmark_ids",
                mid=i,
                mtype=TEXT_VIEW_FACING,
                colour=(1.0, 1.0, 1.0, 1.0),
                scale=(0.0, 0.0, text_height),
                position=np.asarray(lm.position, dtype=float) + np.array([0.0, 0.0, 0.5]),
                text=lm.id,
            )
        )
    return MarkerArray(markers=markers)


def tf_static_msg(
    frame: MapFrame, *, stamp_ns: int = 0, parent_frame_id: str = "earth", map_frame_id: str = "map"
) -> Any:
    """tf2_msgs/TFMessage with the one static transform ``parent_frame_id → map_frame_id``."""
    t, q = frame.earth_to_map_transform()
    tf = TransformStamped(
        header=bag_io.Header(stamp=_time(stamp_ns), frame_id=parent_frame_id),
        child_frame_id=map_frame_id,
        transform=Transform(translation=_vec3(t), rotation=_quat(q)),
    )
    return TFMessage(transforms=[tf])


def map_odometry_values(frame: MapFrame, m: MapTrajectory) -> FloatArray:
    """(N, 85) nav_msgs/Odometry doubles in ``map``: pose, rotated 6×6 covariance (zeros
    without one), twist (speed on x; the twist is in ``base_link``, unchanged)."""
    p = np.asarray(m.positions, dtype=float)
    n = len(p)
    v = np.zeros((n, 85))
    v[:, 0:3] = frame.to_map(p)
    v[:, 3:7] = frame.quaternion_to_map(np.asarray(m.quaternions, dtype=float).reshape(n, 4))
    if m.covariances is not None:
        cov = np.asarray(m.covariances, dtype=float).reshape(n, 6, 6)
        v[:, 7:43] = frame.covariance_to_map(cov).reshape(n, 36)
    if m.speed is not None:
        v[:, 43] = np.asarray(m.speed, dtype=float)
    return v


def map_odometry_bytes(
    frame: MapFrame,
    m: MapTrajectory,
    *,
    map_frame_id: str = "map",
    child_frame_id: str = "base_link",
) -> NDArray[np.uint8]:
    """(N, L) CDR bytes of nav_msgs/Odometry in ``map_frame_id``, header stamps = ``stamps_ns``
    (byte-identical to rosbags' serialisation: ``replay.OdometryEncoder``)."""
    from rail_localization.replay import OdometryEncoder  # lazy: replay may import this module

    enc = OdometryEncoder(map_frame_id, child_frame_id)
    return enc.encode_trajectory(_MapRows(frame, m))  # type: ignore[arg-type]


class _MapRows:
    """A trajectory's rows in ``map``, with the fields ``OdometryEncoder.encode_trajectory``
    reads (``s`` only gives the row count there)."""

    def __init__(self, frame: MapFrame, m: MapTrajectory) -> None:
        p = np.asarray(m.positions, dtype=float).reshape(-1, 3)
        n = len(p)
        self.stamps_ns = np.asarray(m.stamps_ns, dtype=np.int64)
        self.s = np.zeros(n)
        self.positions = frame.to_map(p)
        self.quaternions = frame.quaternion_to_map(
            np.asarray(m.quaternions, dtype=float).reshape(n, 4)
        )
        self.covariances = (
            None
            if m.covariances is None
            else frame.covariance_to_map(np.asarray(m.covariances, dtype=float).reshape(n, 6, 6))
        )
        self.speed = np.zeros(n) if m.speed is None else np.asarray(m.speed, dtype=float)


def decimate_travel(positions: ArrayLike, spacing: float) -> NDArray[np.intp]:
    """Indices of the first sample in each ``spacing`` m bin of cumulative travel (and the
    last sample): one sample per ``spacing`` m, as the ``earth`` ``/smoothed/path``."""
    p = np.asarray(positions, dtype=float).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros(0, dtype=np.intp)
    travel = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    return _first_of_bins(np.floor(travel / spacing))


def decimate_time(stamps_ns: ArrayLike, period: float) -> NDArray[np.intp]:
    """Indices of the first sample of every ``period`` s bin (and the last sample)."""
    t = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
    if len(t) == 0:
        return np.zeros(0, dtype=np.intp)
    return _first_of_bins((t - t[0]) // max(1, round(period * 1e9)))


def _first_of_bins(bins: NDArray[Any]) -> NDArray[np.intp]:
    keep = np.flatnonzero(np.concatenate([[True], bins[1:] != bins[:-1]]))
    if keep[-1] != len(bins) - 1:
        keep = np.append(keep, len(bins) - 1)
    return keep.astype(np.intp)


def map_path_msg(
    frame: MapFrame, m: MapTrajectory, *, map_frame_id: str = "map", spacing: float = PATH_SPACING
) -> Any:
    """nav_msgs/Path in ``map_frame_id``: a pose per ``spacing`` m of travel, each with its own
    stamp; the path's header stamp is the last pose's."""
    keep = decimate_travel(m.positions, spacing)
    st = np.asarray(m.stamps_ns, dtype=np.int64)[keep]
    p = frame.to_map(np.asarray(m.positions, dtype=float)[keep])
    q = frame.quaternion_to_map(np.asarray(m.quaternions, dtype=float).reshape(-1, 4)[keep])
    poses = [
        bag_io.PoseStamped(
            header=bag_io.Header(stamp=_time(t), frame_id=map_frame_id),
            pose=bag_io.pose_msg(pi, qi),
        )
        for t, pi, qi in zip(st.tolist(), p, q, strict=True)
    ]
    last = int(st[-1]) if len(st) else 0
    return bag_io.PathMsg(
        header=bag_io.Header(stamp=_time(last), frame_id=map_frame_id), poses=poses
    )


def navsat_fix_msgs(
    frame: MapFrame,
    m: MapTrajectory,
    *,
    period: float = NAVSAT_PERIOD,
    frame_id: str = "base_link",
) -> tuple[IntArray, list[Any]]:
    """(stamps ns, sensor_msgs/NavSatFix list) of a method, one per ``period`` s: WGS84 lat/lon
    (deg), ellipsoidal height (m), the ENU position covariance (type KNOWN) when the method
    has one (else UNKNOWN), status FIX, service 0 (a model estimate, not a receiver)."""
    keep = decimate_time(m.stamps_ns, period)
    st = np.asarray(m.stamps_ns, dtype=np.int64)[keep]
    lla = np.atleast_2d(frame.to_lla(np.asarray(m.positions, dtype=float)[keep]))
    cov = None
    if m.covariances is not None:
        c = np.asarray(m.covariances, dtype=float).reshape(-1, 6, 6)[keep, :3, :3]
        cov = frame.position_covariance_to_map(c)
    msgs = [
        bag_io.navsat_msg(
            stamp=_time(int(t)),
            latitude=float(la),
            longitude=float(lo),
            altitude=float(h),
            covariance=None if cov is None else cov[i],
            frame_id=frame_id,
            status=0,
            service=0,
        )
        for i, (t, (la, lo, h)) in enumerate(zip(st.tolist(), lla, strict=True))
    ]
    return st, msgs


class FixedLayout:
    """CDR bytes of many messages of one fixed-size layout, built with numpy.

    A probe message (``build(marks)`` with k distinct marker doubles that must land
    contiguously in the CDR) is serialised by rosbags; its bytes are the template and the
    marks' position the offset of the doubles. ``encode`` writes header stamps (bytes 4:12,
    when ``stamped``) and the doubles: byte-identical to ``TYPESTORE.serialize_cdr``.
    """

    _SEC, _NSEC = 123_456_789, 987_654_321

    def __init__(
        self, msgtype: str, build: Callable[[FloatArray], Any], k: int, *, stamped: bool = True
    ) -> None:
        marks = 1.0 + np.arange(k, dtype=np.float64) / 128.0
        probe = build(marks)
        if stamped:
            probe.header.stamp = bag_io.Time(sec=self._SEC, nanosec=self._NSEC)
        raw = bytes(TYPESTORE.serialize_cdr(probe, msgtype))
        off = raw.find(marks.astype("<f8").tobytes())
        stamp = np.array([self._SEC], "<i4").tobytes() + np.array([self._NSEC], "<u4").tobytes()
        if off < 0 or (stamped and raw[4:12] != stamp):
            raise ValueError(f"{msgtype}: CDR layout not as expected")
        self.template = np.frombuffer(raw, dtype=np.uint8).copy()
        self.offset, self.k, self.stamped = off, k, stamped

    def encode(self, stamps_ns: ArrayLike, values: ArrayLike) -> NDArray[np.uint8]:
        """(N, L) message bytes for stamps (N,) ns and values (N, k) in message order."""
        v = np.ascontiguousarray(np.asarray(values, dtype="<f8").reshape(-1, self.k))
        n = len(v)
        buf = np.empty((n, len(self.template)), dtype=np.uint8)
        buf[:] = self.template
        if self.stamped:
            sec, nsec = np.divmod(np.asarray(stamps_ns, dtype=np.int64).reshape(n), 1_000_000_000)
            buf[:, 4:8] = sec.astype("<i4").view(np.uint8).reshape(n, 4)
            buf[:, 8:12] = nsec.astype("<u4").view(np.uint8).reshape(n, 4)
        buf[:, self.offset : self.offset + 8 * self.k] = v.view(np.uint8).reshape(n, 8 * self.k)
        return buf


def float64_layout() -> FixedLayout:
    """std_msgs/Float64 (no header: receive time is its only stamp)."""
    return FixedLayout(FLOAT64, lambda v: Float64(data=float(v[0])), 1, stamped=False)


def navsat_layout(*, frame_id: str = "base_link", known_covariance: bool = True) -> FixedLayout:
    """sensor_msgs/NavSatFix as ``navsat_fix_msgs`` builds it; values (N, 12): lat, lon, h,
    then the 3×3 ENU covariance row-major."""

    def build(v: FloatArray) -> Any:
        msg = bag_io.navsat_msg(
            stamp=0.0,
            latitude=v[0],
            longitude=v[1],
            altitude=v[2],
            covariance=v[3:12].reshape(3, 3),
            frame_id=frame_id,
            status=0,
            service=0,
        )
        msg.position_covariance_type = 3 if known_covariance else 0
        return msg

    return FixedLayout(bag_io.NAVSAT_FIX, build, 12)


def navsat_values(frame: MapFrame, m: MapTrajectory, keep: NDArray[np.intp]) -> FloatArray:
    """(K, 12) NavSatFix doubles at samples ``keep``: lat, lon (deg), h (m), ENU covariance."""
    lla = np.atleast_2d(frame.to_lla(np.asarray(m.positions, dtype=float)[keep]))
    v = np.zeros((len(keep), 12))
    v[:, :3] = lla
    if m.covariances is not None:
        c = np.asarray(m.covariances, dtype=float).reshape(-1, 6, 6)[keep, :3, :3]
        v[:, 3:] = frame.position_covariance_to_map(c).reshape(-1, 9)
    return v


# ---------------------------------------------------------------- writing


class _Slice:
    """Rows [a, b) of a MapTrajectory (the fields ``map_odometry_values`` reads)."""

    def __init__(self, m: MapTrajectory, a: int, b: int) -> None:
        self.stamps_ns = np.asarray(m.stamps_ns)[a:b]
        self.positions = np.asarray(m.positions)[a:b]
        self.quaternions = np.asarray(m.quaternions)[a:b]
        self.covariances = None if m.covariances is None else np.asarray(m.covariances)[a:b]
        self.speed = None if m.speed is None else np.asarray(m.speed)[a:b]


class _Sink:
    """The same few calls on a rosbags ``Writer`` (open) or a ``bag_io.BagWriter``."""

    def __init__(self, writer: Any) -> None:
        self.w = writer
        self.wrapped = hasattr(writer, "add_topic") and hasattr(writer, "write_raw")
        self.conns: dict[str, Any] = {}

    def add(self, topic: str, msgtype: str) -> None:
        if self.wrapped:
            self.w.add_topic(topic, msgtype)
        elif topic not in self.conns:
            self.conns[topic] = self.w.add_connection(topic, msgtype, typestore=TYPESTORE)

    def raw(self, topic: str, t_ns: int, data: bytes) -> None:
        if self.wrapped:
            self.w.write_raw(topic, int(t_ns), data)
        else:
            self.w.write(self.conns[topic], int(t_ns), data)

    def msg(self, topic: str, msgtype: str, t_ns: int, msg: Any) -> None:
        self.raw(topic, t_ns, bytes(TYPESTORE.serialize_cdr(msg, msgtype)))

    def columns(self, topic: str, t_ns: IntArray, blob: NDArray[np.uint8]) -> None:
        if self.wrapped and hasattr(self.w, "write_raw_columns"):
            self.w.write_raw_columns([topic], t_ns, [blob])
        else:
            for t, row in zip(t_ns.tolist(), blob, strict=True):
                self.raw(topic, t, row.tobytes())


def write_map_topics(
    writer: Any,
    frame: MapFrame,
    methods: Mapping[str, MapTrajectory],
    *,
    tracks: Tracks | None = None,
    landmarks: Iterable[Any] | None = None,
    path_method: str | None = "smoothed",
    errors: Mapping[str, tuple[ArrayLike, ArrayLike]] | None = None,
    earth_frame_id: str = "earth",
    map_frame_id: str = "map",
    child_frame_id: str = "base_link",
    navsat_period: float = NAVSAT_PERIOD,
    path_spacing: float = PATH_SPACING,
    stamp_ns: int | None = None,
) -> dict[str, int]:
    """Write the map-frame topics into ``writer`` (an open rosbags ``Writer`` or
    ``bag_io.BagWriter``); returns topic → number of messages written.

    - ``/tf_static`` (tf2_msgs/TFMessage, ``earth_frame_id → map_frame_id``) and ``/rails``
      (MarkerArray; with ``tracks`` or ``landmarks``), once, at ``stamp_ns`` (default: the
      earliest method stamp; receive time = header stamp);
    - ``/map/<method>/odom`` (nav_msgs/Odometry in ``map``, every sample);
    - ``/<path_method>/path`` (nav_msgs/Path in ``map``, one pose per ``path_spacing`` m of travel);
      written only if ``path_method`` is in ``methods`` — the caller must not also write an
      ``earth`` path on that topic;
    - ``/<method>/navsat`` (sensor_msgs/NavSatFix) and, for methods with ``s``,
      ``/<method>/track_distance`` (std_msgs/Float64, m), one per ``navsat_period`` s;
    - ``/<method>/position_error`` (std_msgs/Float64, m) from ``errors[method]`` =
      (stamps ns, Euclidean error m), one per ``navsat_period`` s.
    """
    sink = _Sink(writer)
    counts: dict[str, int] = {}
    firsts = [int(np.asarray(m.stamps_ns)[0]) for m in methods.values() if len(m.stamps_ns)]
    t0 = stamp_ns if stamp_ns is not None else (min(firsts) if firsts else 0)

    sink.add(TF_STATIC_TOPIC, TF_MESSAGE)
    tf = tf_static_msg(
        frame, stamp_ns=t0, parent_frame_id=earth_frame_id, map_frame_id=map_frame_id
    )
    sink.msg(TF_STATIC_TOPIC, TF_MESSAGE, t0, tf)
    counts[TF_STATIC_TOPIC] = 1
    if tracks is not None or landmarks is not None:
        polys = rail_polylines(tracks, frame) if tracks is not None else []
        lms = landmark_points(tracks, frame, landmarks=landmarks)
        sink.add(RAILS_TOPIC, MARKER_ARRAY)
        rails = rails_marker_array(polys, lms, frame_id=map_frame_id, stamp_ns=t0)
        sink.msg(RAILS_TOPIC, MARKER_ARRAY, t0, rails)
        counts[RAILS_TOPIC] = 1

    f64 = float64_layout()
    for name, m in methods.items():
        st = np.asarray(m.stamps_ns, dtype=np.int64)
        if len(st) == 0:
            continue
        topic = f"/map/{name}/odom"
        sink.add(topic, bag_io.ODOMETRY)
        for a in range(0, len(st), CHUNK):  # bounded memory: ~15 MB of messages at a time
            part = _Slice(m, a, a + CHUNK)
            blob = map_odometry_bytes(
                frame, part, map_frame_id=map_frame_id, child_frame_id=child_frame_id
            )
            sink.columns(topic, st[a : a + CHUNK], blob)
        counts[topic] = len(st)

        keep = decimate_time(st, navsat_period)
        topic = f"/{name}/navsat"
        sink.add(topic, bag_io.NAVSAT_FIX)
        lay = navsat_layout(frame_id=child_frame_id, known_covariance=m.covariances is not None)
        sink.columns(topic, st[keep], lay.encode(st[keep], navsat_values(frame, m, keep)))
        counts[topic] = len(keep)

        s = getattr(m, "s", None)
        if s is not None:
            topic = f"/{name}/track_distance"
            sink.add(topic, FLOAT64)
            sink.columns(topic, st[keep], f64.encode(st[keep], np.asarray(s, dtype=float)[keep]))
            counts[topic] = len(keep)
        if errors is not None and name in errors:
            et = np.asarray(errors[name][0], dtype=np.int64).reshape(-1)
            ev = np.asarray(errors[name][1], dtype=float).reshape(-1)
            ek = decimate_time(et, navsat_period)
            topic = f"/{name}/position_error"
            sink.add(topic, FLOAT64)
            sink.columns(topic, et[ek], f64.encode(et[ek], ev[ek]))
            counts[topic] = len(ek)

    if path_method is not None and path_method in methods:
        m = methods[path_method]
        if len(m.stamps_ns):
            topic = f"/{path_method}/path"
            sink.add(topic, bag_io.PATH)
            path = map_path_msg(frame, m, map_frame_id=map_frame_id, spacing=path_spacing)
            sink.msg(topic, bag_io.PATH, int(np.asarray(m.stamps_ns)[-1]), path)
            counts[topic] = 1
    return counts
