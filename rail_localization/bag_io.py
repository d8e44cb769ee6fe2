"""rosbag2 reading and writing with rosbags (no rclpy): message builders, stamps, BagWriter.

Messages are rosbags message objects of the ROS 2 Jazzy typestore ``TYPESTORE``;
stamps are float seconds in the core and ``builtin_interfaces/Time`` in messages.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import Stores, get_typestore

from rail_localization.errors import RailLocalizationError

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
_T = TYPESTORE.types

Time = _T["builtin_interfaces/msg/Time"]
Header = _T["std_msgs/msg/Header"]
Point = _T["geometry_msgs/msg/Point"]
Quaternion = _T["geometry_msgs/msg/Quaternion"]
Vector3 = _T["geometry_msgs/msg/Vector3"]
Pose = _T["geometry_msgs/msg/Pose"]
PoseStamped = _T["geometry_msgs/msg/PoseStamped"]
PoseWithCovariance = _T["geometry_msgs/msg/PoseWithCovariance"]
Twist = _T["geometry_msgs/msg/Twist"]
TwistWithCovariance = _T["geometry_msgs/msg/TwistWithCovariance"]
PointStamped = _T["geometry_msgs/msg/PointStamped"]
Odometry = _T["nav_msgs/msg/Odometry"]
PathMsg = _T["nav_msgs/msg/Path"]
JointState = _T["sensor_msgs/msg/JointState"]
NavSatFix = _T["sensor_msgs/msg/NavSatFix"]
NavSatStatus = _T["sensor_msgs/msg/NavSatStatus"]
Int32 = _T["std_msgs/msg/Int32"]

ODOMETRY = "nav_msgs/msg/Odometry"
PATH = "nav_msgs/msg/Path"
JOINT_STATE = "sensor_msgs/msg/JointState"
NAVSAT_FIX = "sensor_msgs/msg/NavSatFix"
POINT_STAMPED = "geometry_msgs/msg/PointStamped"
INT32 = "std_msgs/msg/Int32"

STORAGE_PLUGINS = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}


class BagError(RailLocalizationError):
    """A bag cannot be written or read (exists already, unknown storage, bad topic)."""


# ---------------------------------------------------------------- stamps


def stamp_ns(t: float) -> int:
    """Float seconds to integer nanoseconds (rounded to the nearest ns)."""
    return round(float(t) * 1e9)


def to_time(t: float) -> Any:
    """Float seconds to a ``builtin_interfaces/Time`` (exact via integer nanoseconds)."""
    return time_from_ns(stamp_ns(t))


def time_from_ns(ns: int) -> Any:
    """Integer nanoseconds to a ``builtin_interfaces/Time``."""
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return Time(sec=int(sec), nanosec=int(nsec))


def from_time(msg: Any) -> float:
    """A ``builtin_interfaces/Time`` (or a message with ``header.stamp``) to float seconds."""
    if hasattr(msg, "header"):
        msg = msg.header.stamp
    return float(msg.sec) + float(msg.nanosec) * 1e-9


def time_ns(msg: Any) -> int:
    """A ``builtin_interfaces/Time`` (or a message with ``header.stamp``) to integer nanoseconds."""
    if hasattr(msg, "header"):
        msg = msg.header.stamp
    return int(msg.sec) * 1_000_000_000 + int(msg.nanosec)


# ---------------------------------------------------------------- message builders


def header(stamp: float | Any, frame_id: str) -> Any:
    """``std_msgs/Header``; ``stamp`` in float seconds or a ``builtin_interfaces/Time``.

    Every builder below takes ``stamp`` the same way; pass ``time_from_ns(ns)`` for exact ns.
    """
    t = stamp if hasattr(stamp, "nanosec") else to_time(stamp)
    return Header(stamp=t, frame_id=str(frame_id))


def _cov(c: ArrayLike | None, n: int) -> NDArray[np.float64]:
    if c is None:
        return np.zeros(n * n, dtype=np.float64)
    a = np.asarray(c, dtype=np.float64)
    if a.size != n * n:
        raise BagError(f"covariance must have {n * n} elements, got shape {a.shape}")
    return a.reshape(n * n).copy()


def _point(p: ArrayLike) -> Any:
    x, y, z = (float(v) for v in np.asarray(p, dtype=float).reshape(3))
    return Point(x=x, y=y, z=z)


def _quat(q: ArrayLike) -> Any:
    x, y, z, w = (float(v) for v in np.asarray(q, dtype=float).reshape(4))
    return Quaternion(x=x, y=y, z=z, w=w)


def _vec(v: ArrayLike | None) -> Any:
    if v is None:
        return Vector3(x=0.0, y=0.0, z=0.0)
    x, y, z = (float(c) for c in np.asarray(v, dtype=float).reshape(3))
    return Vector3(x=x, y=y, z=z)


def pose_msg(position: ArrayLike, quaternion: ArrayLike) -> Any:
    """``geometry_msgs/Pose`` from a position (3,) and a quaternion xyzw (4,)."""
    return Pose(position=_point(position), orientation=_quat(quaternion))


def odometry_msg(
    *,
    stamp: float | Any,
    frame_id: str,
    child_frame_id: str,
    position: ArrayLike,
    quaternion: ArrayLike,
    pose_covariance: ArrayLike | None = None,
    linear_velocity: ArrayLike | None = None,
    angular_velocity: ArrayLike | None = None,
    twist_covariance: ArrayLike | None = None,
) -> Any:
    """Odometry: pose in ``frame_id``, twist in ``child_frame_id``; (6, 6) covariances."""
    return Odometry(
        header=header(stamp, frame_id),
        child_frame_id=str(child_frame_id),
        pose=PoseWithCovariance(
            pose=pose_msg(position, quaternion), covariance=_cov(pose_covariance, 6)
        ),
        twist=TwistWithCovariance(
            twist=Twist(linear=_vec(linear_velocity), angular=_vec(angular_velocity)),
            covariance=_cov(twist_covariance, 6),
        ),
    )


def path_msg(
    *,
    stamp: float | Any,
    frame_id: str,
    stamps: ArrayLike,
    positions: ArrayLike,
    quaternions: ArrayLike,
) -> Any:
    """``nav_msgs/Path`` of poses (N,) stamps [s], (N, 3) positions, (N, 4) xyzw quaternions."""
    st = np.asarray(stamps, dtype=float).reshape(-1)
    p = np.asarray(positions, dtype=float).reshape(-1, 3)
    q = np.asarray(quaternions, dtype=float).reshape(-1, 4)
    if not (len(st) == len(p) == len(q)):
        raise BagError(f"path: {len(st)} stamps, {len(p)} positions, {len(q)} quaternions")
    poses = [
        PoseStamped(header=header(float(t), frame_id), pose=pose_msg(pi, qi))
        for t, pi, qi in zip(st, p, q, strict=True)
    ]
    return PathMsg(header=header(stamp, frame_id), poses=poses)


def joint_state_msg(
    *,
    stamp: float | Any,
    names: Sequence[str],
    positions: ArrayLike,
    velocities: ArrayLike | None = None,
    efforts: ArrayLike | None = None,
    frame_id: str = "",
) -> Any:
    """``sensor_msgs/JointState``: joint positions in rad, velocities in rad/s."""
    pos = np.asarray(positions, dtype=np.float64).reshape(-1).copy()
    if len(pos) != len(names):
        raise BagError(f"joint_state: {len(names)} names but {len(pos)} positions")
    vel = (
        np.zeros(0, dtype=np.float64)
        if velocities is None
        else np.asarray(velocities, dtype=np.float64).reshape(-1).copy()
    )
    eff = (
        np.zeros(0, dtype=np.float64)
        if efforts is None
        else np.asarray(efforts, dtype=np.float64).reshape(-1).copy()
    )
    return JointState(
        header=header(stamp, frame_id), name=list(names), position=pos, velocity=vel, effort=eff
    )


def int32_msg(v: int) -> Any:
    """``std_msgs/Int32``; ``v`` is wrapped to the signed 32-bit range."""
    w = (int(v) + 2**31) % 2**32 - 2**31
    return Int32(data=w)


def point_stamped_msg(*, stamp: float | Any, frame_id: str, point: ArrayLike) -> Any:
    """``geometry_msgs/PointStamped`` (m, in ``frame_id``)."""
    return PointStamped(header=header(stamp, frame_id), point=_point(point))


def navsat_msg(
    *,
    stamp: float | Any,
    latitude: float,
    longitude: float,
    altitude: float,
    covariance: ArrayLike | None = None,
    frame_id: str = "gnss",
    status: int = 0,
    service: int = 1,
) -> Any:
    """``sensor_msgs/NavSatFix``: degrees, ellipsoidal height in m, ENU covariance (3, 3) in m².

    ``covariance=None`` gives COVARIANCE_TYPE_UNKNOWN; else COVARIANCE_TYPE_KNOWN.
    ``status`` 0 = STATUS_FIX, -1 = STATUS_NO_FIX; ``service`` 1 = GPS.
    """
    cov_type = 0 if covariance is None else 3
    return NavSatFix(
        header=header(stamp, frame_id),
        status=NavSatStatus(status=int(status), service=int(service)),
        latitude=float(latitude),
        longitude=float(longitude),
        altitude=float(altitude),
        position_covariance=_cov(covariance, 3),
        position_covariance_type=cov_type,
    )


# ---------------------------------------------------------------- message -> arrays


def odometry_pose(msg: Any) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """(stamp s, position (3,), quaternion xyzw (4,)) of a ``nav_msgs/Odometry``."""
    p = msg.pose.pose.position
    q = msg.pose.pose.orientation
    return from_time(msg), np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w])


# ---------------------------------------------------------------- writing


class BagWriter:
    """Context manager writing a rosbag2 (MCAP or SQLite3) atomically.

    The bag is written inside a hidden temporary directory next to ``path`` and renamed
    into place only when the ``with`` block exits without an exception, so a failed
    write never leaves a half bag. An existing ``path`` is refused unless ``overwrite``.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        storage: str = "mcap",
        version: int = 9,
        overwrite: bool = False,
        compression: str | None = None,
    ) -> None:
        self.path = Path(path)
        if compression not in (None, "zstd") or (compression and storage != "mcap"):
            raise BagError(f"unsupported compression {compression!r} (MCAP: None or 'zstd')")
        self.compression = compression
        if storage not in STORAGE_PLUGINS:
            known = sorted(STORAGE_PLUGINS)
            raise BagError(f"unknown storage {storage!r}; expected one of {known}")
        if version not in (8, 9):
            raise BagError(f"unsupported rosbag2 version {version}; expected 8 or 9")
        if self.path.exists() and not overwrite:
            raise BagError(f"{self.path} exists already (use overwrite to replace it)")
        self.storage = storage
        self.version = version
        self.overwrite = overwrite
        self._tmpdir: Path | None = None
        self._writer: Writer | None = None
        self._connections: dict[str, Any] = {}
        self._types: dict[str, str] = {}

    def __enter__(self) -> BagWriter:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmpdir = Path(
            tempfile.mkdtemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent)
        )
        # Same base name inside the temporary directory: the storage file is named after it.
        self._writer = Writer(
            self._tmpdir / self.path.name,
            version=self.version,  # type: ignore[arg-type]
            storage_plugin=STORAGE_PLUGINS[self.storage],
        )
        if self.compression == "zstd":  # MCAP chunk compression (rosbags' STORAGE mode)
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._writer.open()
        return self

    def add_topic(self, name: str, msgtype: str) -> None:
        """Declare ``name`` with message type ``msgtype`` (e.g. ``nav_msgs/msg/Odometry``)."""
        if self._writer is None:
            raise BagError("BagWriter is not open (use it as a context manager)")
        if name in self._connections:
            if self._types[name] != msgtype:
                raise BagError(f"topic {name} already added with type {self._types[name]}")
            return
        if msgtype not in TYPESTORE.types:
            raise BagError(f"unknown message type {msgtype!r}")
        self._connections[name] = self._writer.add_connection(name, msgtype, typestore=TYPESTORE)
        self._types[name] = msgtype

    def write(self, topic: str, t_ns: int, msg: Any) -> None:
        """Serialise ``msg`` (CDR) and write it on ``topic`` with receive time ``t_ns`` (ns)."""
        if self._writer is None:
            raise BagError("BagWriter is not open (use it as a context manager)")
        conn = self._connections.get(topic)
        if conn is None:
            raise BagError(f"topic {topic} was not added")
        data = TYPESTORE.serialize_cdr(msg, self._types[topic])
        self._writer.write(conn, int(t_ns), data)

    def _open_connection(self, topic: str) -> tuple[Writer, Any]:
        if self._writer is None:
            raise BagError("BagWriter is not open (use it as a context manager)")
        conn = self._connections.get(topic)
        if conn is None:
            raise BagError(f"topic {topic} was not added")
        return self._writer, conn

    def write_raw(self, topic: str, t_ns: int, data: bytes) -> None:
        """Write already-serialised CDR bytes (``data``, with the encapsulation header) on
        ``topic`` with receive time ``t_ns`` (ns)."""
        writer, conn = self._open_connection(topic)
        writer.write(conn, int(t_ns), data)

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        tmpdir = self._tmpdir
        writer = self._writer
        self._writer = None
        self._tmpdir = None
        if tmpdir is None or writer is None:
            return
        try:
            writer.close()
            if exc_type is None:
                if self.path.exists():
                    if not self.overwrite:
                        raise BagError(f"{self.path} appeared while writing; not overwriting")
                    if self.path.is_dir():
                        shutil.rmtree(self.path)
                    else:
                        self.path.unlink()
                (tmpdir / self.path.name).rename(self.path)
        finally:
            shutil.rmtree(tmpdir, ignore_errors=True)


# ---------------------------------------------------------------- reading


def read_bag(
    path: str | Path, topics: Iterable[str] | None = None
) -> Iterator[tuple[str, str, int, Any]]:
    """Yield ``(topic, msgtype, receive time ns, message)`` of a rosbag2 in time order."""
    p = Path(path)
    if not p.exists():
        raise BagError(f"{p}: no such bag")
    wanted = None if topics is None else set(topics)
    with AnyReader([p], default_typestore=TYPESTORE) as reader:
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        for conn, t_ns, raw in reader.messages(connections=conns):
            yield conn.topic, conn.msgtype, int(t_ns), reader.deserialize(raw, conn.msgtype)


def bag_topics(path: str | Path) -> dict[str, str]:
    """Topic name -> message type of a rosbag2."""
    p = Path(path)
    if not p.exists():
        raise BagError(f"{p}: no such bag")
    with AnyReader([p], default_typestore=TYPESTORE) as reader:
        return {c.topic: c.msgtype for c in reader.connections}


def read_odometry(
    path: str | Path, topic: str
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Header stamps (N,) s, positions (N, 3) and quaternions (N, 4) xyzw of an Odometry topic."""
    st: list[float] = []
    ps: list[NDArray[np.float64]] = []
    qs: list[NDArray[np.float64]] = []
    for _, _, _, msg in read_bag(path, [topic]):
        t, p, q = odometry_pose(msg)
        st.append(t)
        ps.append(p)
        qs.append(q)
    return (
        np.asarray(st, dtype=float),
        np.asarray(ps, dtype=float).reshape(-1, 3),
        np.asarray(qs, dtype=float).reshape(-1, 4),
    )
