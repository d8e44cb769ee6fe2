"""Replay a rosbag2 through the pipeline and write the offline methods' outputs (no rclpy).

`replay_bag` opens a bag (sqlite3 or MCAP) with rosbags' ``AnyReader``, checks it, and feeds
its messages in time order to a recording `Pipeline` with the calls the live node makes.
`compute_methods` turns the recording into the offline trajectories (`smoothing`) and
`pose.poses_at` poses; `write_outputs` writes ``DIR/<bag name>/`` (an MCAP bag, the CSV,
and with ground truth ``summary.json`` and plots) under a temporary name, renamed when
complete. `process_bag` does all three; every failure is a `ReplayError` with a one-line
message.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import shutil
import tempfile
from collections import Counter
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rosbags.highlevel import AnyReader
from scipy.spatial.transform import Rotation

from rail_localization import bag_io, smoothing
from rail_localization.errors import RailLocalizationError
from rail_localization.pipeline import Pipeline, PipelineConfig, Recording
from rail_localization.pose import pose_covariance, poses_at
from rail_localization.track import TrackModel, load_track

FloatArray = NDArray[np.float64]

POSE_COV = "geometry_msgs/msg/PoseWithCovarianceStamped"
INPUT_TYPES = {
    "/joint_states": bag_io.JOINT_STATE,
    "/front_left/ticks": bag_io.INT32,
    "/front_right/ticks": bag_io.INT32,
    "/landmarks": bag_io.POINT_STAMPED,
    "/fix": bag_io.NAVSAT_FIX,
    "/initialpose": POSE_COV,
    "/ground_truth/odom": bag_io.ODOMETRY,
}
ENCODER_TOPICS = {
    "joint_state": ("/joint_states",),
    "ticks": ("/front_left/ticks", "/front_right/ticks"),
}
GROUND_TRUTH = "/ground_truth/odom"
METHODS = ("dead_reckoning", "smoothed", "rts", "filtered", "calibrated")
BAG_NAME = "postprocessed"  # DIR/<bag name>/postprocessed/: the output rosbag2
PATH_SPACING = 0.1  # m of travel between the poses of /smoothed/path
CSV_HEADER = "method,stamp,s,x,y,z,qx,qy,qz,qw,s_sigma"


class ReplayError(RailLocalizationError):
    """A bag cannot be replayed or its outputs cannot be written; one-line message."""


def _line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def bag_name(path: str | Path) -> str:
    """Name of a bag: its directory name, or a storage file's stem."""
    p = Path(path)
    return p.stem if p.is_file() else p.name


# ---------------------------------------------------------------- reading


@contextlib.contextmanager
def open_bag(path: str | Path) -> Iterator[AnyReader]:
    """An open ``AnyReader`` on a rosbag2 directory or storage file; ReplayError if unreadable."""
    p = Path(path)
    if not p.exists():
        raise ReplayError(f"{p}: no such bag")
    reader = AnyReader([p], default_typestore=bag_io.TYPESTORE)
    try:
        reader.open()
    except Exception as exc:  # rosbags raises several types for unreadable files
        raise ReplayError(f"{p}: cannot read bag ({_line(exc)})") from None
    try:
        yield reader
    finally:
        with contextlib.suppress(Exception):
            reader.close()


def check_topics(path: str | Path, topics: Mapping[str, str], encoder_input: str) -> None:
    """Refuse a bag without the encoder topic(s) or with a known topic of the wrong type."""
    needed = ENCODER_TOPICS[encoder_input]
    missing = [t for t in needed if t not in topics]
    if missing:
        have = ", ".join(f"{t} ({m})" for t, m in sorted(topics.items())) or "no topics"
        raise ReplayError(
            f"{path}: no encoder topic {', '.join(missing)} (encoder_input: {encoder_input}); "
            f"the bag has: {have}"
        )
    for topic, msgtype in sorted(topics.items()):
        want = INPUT_TYPES.get(topic)
        if want is not None and msgtype != want:
            raise ReplayError(f"{path}: topic {topic} has type {msgtype}, expected {want}")


@dataclass
class ReplayResult:
    """What one bag gave: the pipeline's recording, its live outputs, the ground truth."""

    bag: Path
    recording: Recording
    stamps_ns: NDArray[np.int64]  # (N,) encoder stamp of each increment, exact ns
    filtered_s: FloatArray  # (N,) live filter s, m
    filtered_sigma: FloatArray  # (N,) m
    filtered_positions: FloatArray  # (N, 3) ECEF m
    filtered_quaternions: FloatArray  # (N, 4) xyzw
    filtered_covariances: FloatArray  # (N, 6, 6)
    filtered_speed: FloatArray  # (N,) m/s
    truth: tuple[FloatArray, FloatArray, FloatArray] | None  # stamps, positions, quaternions
    messages: int
    encoder_messages: int
    dropped: Counter[str] = field(default_factory=Counter)
    pipeline: Pipeline | None = None


class _Feeder:
    """The live node's message → pipeline calls (checks, stamps, order), on rosbags messages."""

    def __init__(self, pipeline: Pipeline, settings: Any) -> None:
        self.p = pipeline
        self.s = settings
        self.dropped: Counter[str] = Counter()
        self.last: dict[str, float] = {}
        self.joint_index: dict[tuple[str, ...], tuple[int, int] | None] = {}
        self.ns_of: dict[float, int] = {}
        self.est: list[Any] = []

    def _call(self, reason: str, fn: Callable[..., Any], *args: Any, **kw: Any) -> Any:
        try:
            return fn(*args, **kw)
        except ValueError:
            self.dropped[reason] += 1
        return None

    def _ordered(self, key: str, stamp: float) -> bool:
        last = self.last.get(key)
        if last is not None and stamp <= last:
            self.dropped["stamp_backwards"] += 1
            return False
        self.last[key] = stamp
        return True

    def _keep(self, est: Any, stamp: float, ns: int) -> None:
        if est is not None and self.p.initialised:
            self.ns_of[stamp] = ns
            self.est.append(est)

    def joint_state(self, msg: Any, t_ns: int) -> None:
        names = tuple(msg.name)
        if len(msg.position) != len(names):
            self.dropped["joint_state_mismatched_lengths"] += 1
            return
        if names not in self.joint_index:
            lj, rj = self.s.left_wheel_joint, self.s.right_wheel_joint
            found = lj in names and rj in names
            self.joint_index[names] = (names.index(lj), names.index(rj)) if found else None
        idx = self.joint_index[names]
        if idx is None:
            self.dropped["joint_state_missing_joint"] += 1
            return
        left, right = float(msg.position[idx[0]]), float(msg.position[idx[1]])
        if not (math.isfinite(left) and math.isfinite(right)):
            self.dropped["non_finite"] += 1
            return
        st = msg.header.stamp
        ns = int(st.sec) * 1_000_000_000 + int(st.nanosec) if (st.sec or st.nanosec) else t_ns
        stamp = (
            bag_io.from_time(st) if (st.sec or st.nanosec) else t_ns * 1e-9
        )  # the live node's float stamp
        if not self._ordered("joint_states", stamp):
            return
        self._keep(
            self._call("encoder_rejected", self.p.on_joint_state, stamp, left, right), stamp, ns
        )

    def ticks(self, wheel: str, msg: Any, t_ns: int) -> None:
        stamp = t_ns * 1e-9  # Int32 carries no stamp: the receive time, as live
        if not self._ordered(f"{wheel}_ticks", stamp):
            return
        est = self._call("encoder_rejected", self.p.on_ticks, stamp, wheel, int(msg.data))
        if wheel == "left":
            self._keep(est, stamp, t_ns)

    def _stamp(self, msg: Any, t_ns: int) -> float:
        st = msg.header.stamp
        return bag_io.from_time(st) if (st.sec or st.nanosec) else t_ns * 1e-9

    def landmark(self, msg: Any, t_ns: int) -> None:
        pt = np.array([msg.point.x, msg.point.y, msg.point.z], dtype=float)
        if not np.all(np.isfinite(pt)):
            self.dropped["non_finite"] += 1
            return
        stamp = self._stamp(msg, t_ns)
        if msg.header.frame_id == self.s.frame_id:
            self._call("landmark_rejected", self.p.on_landmark_earth, stamp, pt)
        else:
            self._call("landmark_rejected", self.p.on_landmark_body, stamp, pt)

    def navsat(self, msg: Any, t_ns: int) -> None:
        if msg.status.status <= -1:  # STATUS_NO_FIX
            self.dropped["navsat_no_fix"] += 1
            return
        vals = (msg.latitude, msg.longitude, msg.altitude)
        if not all(math.isfinite(v) for v in vals):
            self.dropped["non_finite"] += 1
            return
        cov = None
        if msg.position_covariance_type != 0:  # COVARIANCE_TYPE_UNKNOWN
            cov = np.asarray(msg.position_covariance, dtype=float).reshape(3, 3)
            if not np.all(np.isfinite(cov)):
                self.dropped["non_finite"] += 1
                return
        self._call(
            "fix_rejected",
            self.p.on_navsat,
            self._stamp(msg, t_ns),
            *vals,
            covariance=cov,
            valid=True,
        )

    def initial_pose(self, msg: Any, t_ns: int) -> None:
        if msg.header.frame_id and msg.header.frame_id != self.s.frame_id:
            self.dropped["initialpose_wrong_frame"] += 1
            return
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        pos = np.array([p.x, p.y, p.z], dtype=float)
        quat = np.array([q.x, q.y, q.z, q.w], dtype=float)
        cov = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)
        if not (
            np.all(np.isfinite(pos)) and np.all(np.isfinite(quat)) and np.all(np.isfinite(cov))
        ):
            self.dropped["non_finite"] += 1
            return
        qn = float(np.linalg.norm(quat))
        if qn < 1e-6:
            self.dropped["initialpose_bad_quaternion"] += 1
            return
        self._call(
            "initialpose_rejected",
            self.p.on_initial_pose,
            self._stamp(msg, t_ns),
            pos,
            quat / qn,
            covariance=cov if np.any(cov) else None,
        )


def replay_bag(
    path: str | Path,
    track: TrackModel,
    settings: Any,
    *,
    progress: bool = False,
    position: int = 0,
) -> ReplayResult:
    """Replay ``path`` through ``Pipeline(track, settings.pipeline, record=True)``.

    ``settings`` is a `params.NodeSettings`. Initialises from ``initial_track_distance``
    when set, else waits for ``/fix`` or ``/initialpose`` as the live node does. Raises
    ReplayError (unreadable, truncated, no encoder topic, wrong types, never initialised).
    """
    p = Path(path)
    config: PipelineConfig = settings.pipeline
    pipeline = Pipeline(track, config, record=True)
    if settings.initial_track_distance is not None:
        pipeline.initialise(s=settings.initial_track_distance)
    feed = _Feeder(pipeline, settings)
    handlers: dict[str, Callable[[Any, int], None]] = {
        "/landmarks": feed.landmark,
        "/fix": feed.navsat,
        "/initialpose": feed.initial_pose,
    }
    if settings.encoder_input == "joint_state":
        handlers["/joint_states"] = feed.joint_state
    else:
        handlers["/front_left/ticks"] = lambda m, t: feed.ticks("left", m, t)
        handlers["/front_right/ticks"] = lambda m, t: feed.ticks("right", m, t)
    truth_t: list[float] = []
    truth_p: list[tuple[float, float, float]] = []
    truth_q: list[tuple[float, float, float, float]] = []
    messages = encoder_messages = 0
    encoder_topics = set(ENCODER_TOPICS[settings.encoder_input])
    with open_bag(p) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        check_topics(p, topics, settings.encoder_input)
        wanted = set(handlers) | {GROUND_TRUTH}
        conns = [c for c in reader.connections if c.topic in wanted]
        total = sum(int(c.msgcount) for c in conns)
        bar = _progress(total, bag_name(p), progress, position)
        deserialize = reader.deserialize
        try:
            for conn, t_ns, raw in reader.messages(connections=conns):
                msg: Any = deserialize(raw, conn.msgtype)
                messages += 1
                if bar is not None and messages % 2000 == 0:
                    bar.update(2000)
                topic = conn.topic
                if topic == GROUND_TRUTH:
                    pp, qq = msg.pose.pose.position, msg.pose.pose.orientation
                    truth_t.append(bag_io.from_time(msg))
                    truth_p.append((pp.x, pp.y, pp.z))
                    truth_q.append((qq.x, qq.y, qq.z, qq.w))
                    continue
                if topic in encoder_topics:
                    encoder_messages += 1
                handlers[topic](msg, int(t_ns))
        except ReplayError:
            raise
        except Exception as exc:  # truncated or corrupt storage, undecodable message
            raise ReplayError(
                f"{p}: truncated or corrupt bag after {messages} messages ({_line(exc)})"
            ) from None
        finally:
            if bar is not None:
                bar.update(messages % 2000)
                bar.close()
    if encoder_messages == 0:
        raise ReplayError(
            f"{p}: the encoder topic(s) {', '.join(sorted(encoder_topics))} are empty"
        )
    if pipeline.recording is None or not feed.est:
        raise ReplayError(
            f"{p}: the pipeline was never initialised (no initial_track_distance, and no "
            "usable /fix or /initialpose before the encoder data ended)"
        )
    rec = pipeline.recording.freeze()
    est = feed.est
    n = len(np.asarray(rec.increments))
    if n != len(est):  # one estimate per integrated increment, by construction
        raise ReplayError(f"{p}: internal: {n} increments but {len(est)} poses")
    stamps = np.asarray(rec.stamps, dtype=float)
    stamps_ns = np.array([feed.ns_of.get(float(t), round(float(t) * 1e9)) for t in stamps])
    truth = None
    if truth_t:
        order = np.argsort(np.asarray(truth_t), kind="stable")
        truth = (
            np.asarray(truth_t, dtype=float)[order],
            np.asarray(truth_p, dtype=float).reshape(-1, 3)[order],
            np.asarray(truth_q, dtype=float).reshape(-1, 4)[order],
        )
    return ReplayResult(
        bag=p,
        recording=rec,
        stamps_ns=stamps_ns.astype(np.int64),
        filtered_s=np.array([e.s for e in est], dtype=float),
        filtered_sigma=np.array([e.s_sigma for e in est], dtype=float),
        filtered_positions=np.array([e.position for e in est], dtype=float).reshape(-1, 3),
        filtered_quaternions=np.array([e.quaternion for e in est], dtype=float).reshape(-1, 4),
        filtered_covariances=np.array([e.covariance for e in est], dtype=float).reshape(-1, 6, 6),
        filtered_speed=np.array([e.speed for e in est], dtype=float),
        truth=truth,
        messages=messages,
        encoder_messages=encoder_messages,
        dropped=feed.dropped,
        pipeline=pipeline,
    )


def _progress(total: int, name: str, enabled: bool, position: int) -> Any:
    if not enabled or total < 20_000:  # a bar only on long bags
        return None
    from tqdm import tqdm

    return tqdm(
        total=total,
        desc=name,
        unit="msg",
        unit_scale=True,
        position=position,
        leave=False,
        mininterval=0.5,
        dynamic_ncols=True,
    )


# ---------------------------------------------------------------- methods


@dataclass(frozen=True)
class MethodTrajectory:
    """One method's trajectory at the encoder stamps (N,): s (m), poses in earth."""

    method: str
    stamps_ns: NDArray[np.int64]
    s: FloatArray
    s_sigma: FloatArray | None  # m, 1σ (None: the method has no variance)
    positions: FloatArray  # (N, 3) ECEF m
    quaternions: FloatArray  # (N, 4) xyzw, base_link -> earth
    covariances: FloatArray | None  # (N, 6, 6) or None
    speed: FloatArray  # (N,) m/s along body x

    @property
    def stamps(self) -> FloatArray:
        """Stamps in float seconds."""
        return np.asarray(self.stamps_ns, dtype=np.float64) * 1e-9


def _speed(s: FloatArray, t_ns: NDArray[np.int64]) -> FloatArray:
    if len(s) < 2:
        return np.zeros(len(s))
    t = (t_ns - t_ns[0]).astype(np.float64) * 1e-9
    return np.asarray(np.gradient(s, t), dtype=np.float64)


def calibration_from_bag(path: str | Path, track: TrackModel, settings: Any) -> float:
    """Encoder scale from a short calibration bag with two global observations (paper §4).

    A bag with ``/fix`` or ``/initialpose`` messages is initialised from them (its start is
    not the main run's ``initial_track_distance``); otherwise from the parameter. The scale
    comes from the first and the last observation (`smoothing.calibration_scale`).
    """
    with open_bag(path) as reader:
        own = any(c.topic in ("/fix", "/initialpose") and c.msgcount for c in reader.connections)
    if own:
        settings = dataclasses.replace(settings, initial_track_distance=None)
    result = replay_bag(path, track, settings)
    try:
        return smoothing.calibration_scale(result.recording)
    except smoothing.SmoothingError as exc:
        raise ReplayError(f"{path}: {exc}") from None


def compute_methods(
    result: ReplayResult,
    track: TrackModel,
    config: PipelineConfig,
    *,
    calibration_scale: float | None = None,
) -> dict[str, MethodTrajectory]:
    """Every method's trajectory: dead_reckoning, smoothed, rts, filtered (+ calibrated)."""
    rec = result.recording
    s_arrays: dict[str, tuple[FloatArray, FloatArray | None]] = {
        "dead_reckoning": (smoothing.dead_reckoning(rec, track), None),
        "smoothed": (smoothing.paper_smoothing(rec, track), None),
    }
    s_rts, var_rts = smoothing.rts_smoother(rec, track, config)
    s_arrays["rts"] = (s_rts, np.sqrt(np.maximum(var_rts, 0.0)))
    if calibration_scale is not None:
        s_arrays["calibrated"] = (smoothing.calibrated(rec, track, calibration_scale), None)
    off = tuple(float(v) for v in config.base_link_offset)
    out: dict[str, MethodTrajectory] = {}
    for name, (s, sigma) in s_arrays.items():
        pos, quat = poses_at(track, s, wheelbase=config.wheelbase, base_link_offset=off, clamp=True)
        cov = None
        if sigma is not None:
            tangent = np.asarray(track.tangent(np.clip(s, 0.0, track.length)), dtype=float)
            offset_world = Rotation.from_quat(quat).apply(np.asarray(off)) if any(off) else None
            cov = pose_covariance(
                tangent.reshape(-1, 3),
                sigma**2,
                cross_track_sigma=config.cross_track_sigma,
                orientation_sigma=config.orientation_sigma,
                offset_world=offset_world,
            )
        out[name] = MethodTrajectory(
            name, result.stamps_ns, s, sigma, pos, quat, cov, _speed(s, result.stamps_ns)
        )
    out["filtered"] = MethodTrajectory(
        "filtered",
        result.stamps_ns,
        result.filtered_s,
        result.filtered_sigma,
        result.filtered_positions,
        result.filtered_quaternions,
        result.filtered_covariances,
        result.filtered_speed,
    )
    return {m: out[m] for m in METHODS if m in out}


# ---------------------------------------------------------------- writing


def _stamp_strings(t_ns: NDArray[np.int64]) -> NDArray[np.str_]:
    sec, nsec = np.divmod(t_ns, 1_000_000_000)
    return np.char.add(np.char.add(sec.astype(str), "."), np.char.zfill(nsec.astype(str), 9))


def write_csv(path: Path, methods: Mapping[str, MethodTrajectory]) -> None:
    """Long-format CSV: one row per method and stamp (``s_sigma`` nan without a variance)."""
    with path.open("w", encoding="utf-8", newline="\n") as fh:
        fh.write(CSV_HEADER + "\n")
        for name, m in methods.items():
            sigma = m.s_sigma if m.s_sigma is not None else np.full(len(m.s), np.nan)
            cols = np.column_stack([m.s, m.positions, m.quaternions, sigma])
            stamps = _stamp_strings(m.stamps_ns)
            for st, row in zip(stamps, cols, strict=True):
                fh.write(
                    f"{name},{st},{row[0]:.6f},{row[1]:.4f},{row[2]:.4f},{row[3]:.4f},"
                    f"{row[4]:.9f},{row[5]:.9f},{row[6]:.9f},{row[7]:.9f},{row[8]:.6g}\n"
                )


def _decimate(s: FloatArray, spacing: float) -> NDArray[np.intp]:
    """Indices of samples at least ``spacing`` m of travel apart (first and last kept)."""
    if len(s) == 0:
        return np.zeros(0, dtype=np.intp)
    travel = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(s)))])
    bins = np.floor(travel / spacing).astype(np.int64)
    keep = np.flatnonzero(np.concatenate([[True], bins[1:] != bins[:-1]]))
    if keep[-1] != len(s) - 1:
        keep = np.append(keep, len(s) - 1)
    return keep


class OdometryEncoder:
    """Vectorised CDR encoding of ``nav_msgs/Odometry`` for fixed frame ids.

    The layout (stamp, two strings, then 85 contiguous float64: pose, pose covariance,
    twist, twist covariance) is read off a rosbags-serialised probe message, so the bytes
    are exactly ``TYPESTORE.serialize_cdr``'s; `encode` fills many messages at once.
    """

    _SEC, _NSEC = 123_456_789, 987_654_321

    def __init__(self, frame_id: str, child_frame_id: str) -> None:
        marks = 1.0 + np.arange(85, dtype=np.float64) / 128.0  # exact, distinct doubles
        probe = bag_io.odometry_msg(
            stamp=0.0,
            frame_id=frame_id,
            child_frame_id=child_frame_id,
            position=marks[0:3],
            quaternion=marks[3:7],
            pose_covariance=marks[7:43],
            linear_velocity=marks[43:46],
            angular_velocity=marks[46:49],
            twist_covariance=marks[49:85],
        )
        probe.header.stamp = bag_io.Time(sec=self._SEC, nanosec=self._NSEC)
        raw = bytes(bag_io.TYPESTORE.serialize_cdr(probe, bag_io.ODOMETRY))
        self.template = np.frombuffer(raw, dtype=np.uint8).copy()
        off = raw.find(marks.astype("<f8").tobytes())
        stamp = np.array([self._SEC], "<i4").tobytes() + np.array([self._NSEC], "<u4").tobytes()
        if off < 0 or raw[4:12] != stamp or off + 85 * 8 != len(raw):
            raise ReplayError("nav_msgs/Odometry CDR layout not as expected")
        self.offset = off

    def encode(self, stamps_ns: NDArray[np.int64], values: FloatArray) -> NDArray[np.uint8]:
        """(N, L) message bytes for stamps (N,) ns and values (N, 85) in message order."""
        n = len(stamps_ns)
        buf = np.tile(self.template, (n, 1))
        sec, nsec = np.divmod(np.asarray(stamps_ns, dtype=np.int64), 1_000_000_000)
        buf[:, 4:8] = sec.astype("<i4").view(np.uint8).reshape(n, 4)
        buf[:, 8:12] = nsec.astype("<u4").view(np.uint8).reshape(n, 4)
        block = np.ascontiguousarray(values, dtype="<f8").view(np.uint8).reshape(n, 85 * 8)
        buf[:, self.offset :] = block
        return buf


def odometry_values(m: MethodTrajectory) -> FloatArray:
    """(N, 85) Odometry floats of a trajectory: pose, its covariance, twist (speed on x)."""
    n = len(m.s)
    v = np.zeros((n, 85))
    v[:, 0:3] = m.positions
    v[:, 3:7] = m.quaternions
    if m.covariances is not None:
        v[:, 7:43] = m.covariances.reshape(n, 36)
    v[:, 43] = m.speed
    return v


def _raw_write(w: bag_io.BagWriter) -> Callable[[str, int, bytes], None]:
    """Write already-serialised CDR bytes through a BagWriter."""
    fn = getattr(w, "write_raw", None)
    if fn is not None:
        return fn  # type: ignore[no-any-return,unused-ignore]
    writer, conns = w._writer, w._connections  # until BagWriter.write_raw exists
    assert writer is not None

    def write(topic: str, t_ns: int, data: bytes) -> None:
        writer.write(conns[topic], t_ns, data)

    return write


def write_bag(path: Path, methods: Mapping[str, MethodTrajectory], settings: Any) -> None:
    """The output rosbag2 (MCAP): ``/<method>/odom`` per method and ``/smoothed/path``.

    Messages are written in stamp order (all methods of one stamp together); receive time =
    header stamp = the encoder message's stamp.
    """
    frame, child = settings.frame_id, settings.child_frame_id
    enc = OdometryEncoder(frame, child)
    with bag_io.BagWriter(path, storage="mcap") as w:
        topics = [f"/{name}/odom" for name in methods]
        for topic in topics:
            w.add_topic(topic, bag_io.ODOMETRY)
        w.add_topic("/smoothed/path", bag_io.PATH)
        write = _raw_write(w)
        first = next(iter(methods.values()))
        t_ns = first.stamps_ns
        blobs = [enc.encode(m.stamps_ns, odometry_values(m)) for m in methods.values()]
        for i in range(len(t_ns)):
            t = int(t_ns[i])
            for topic, blob in zip(topics, blobs, strict=True):
                write(topic, t, blob[i].tobytes())
        sm = methods["smoothed"]
        keep = _decimate(sm.s, PATH_SPACING)
        path_msg = bag_io.path_msg(
            stamp=0.0,
            frame_id=frame,
            stamps=sm.stamps[keep],
            positions=sm.positions[keep],
            quaternions=sm.quaternions[keep],
        )
        path_msg.header.stamp = bag_io.time_from_ns(int(sm.stamps_ns[-1]))
        for k, pose in zip(keep, path_msg.poses, strict=True):
            pose.header.stamp = bag_io.time_from_ns(int(sm.stamps_ns[k]))
        w.write("/smoothed/path", int(sm.stamps_ns[-1]), path_msg)


def write_evaluation(
    directory: Path,
    methods: Mapping[str, MethodTrajectory],
    truth: tuple[FloatArray, FloatArray, FloatArray],
    track: TrackModel,
    config: PipelineConfig,
) -> dict[str, Any]:
    """summary.json and the error plots against the ground truth; returns the summary."""
    from rail_localization import evaluation, plots

    ref = evaluation.Trajectory.from_arrays(*truth, name="ground truth")
    est = {
        name: evaluation.Trajectory.from_arrays(m.stamps, m.positions, m.quaternions, name=name)
        for name, m in methods.items()
    }
    errors = {name: evaluation.trajectory_errors(e, ref) for name, e in est.items()}
    floor = evaluation.model_floor(
        track, ref, wheelbase=config.wheelbase, base_link_offset=config.base_link_offset
    )
    evaluation.write_summary(directory / "summary.json", errors, floor)
    plots.write_plots(directory, errors, truth=ref, estimates=est, track=track)
    return evaluation.summary_dict(errors, floor)


@dataclass(frozen=True)
class BagReport:
    """Outcome of one processed bag."""

    bag: str
    output: str
    messages: int
    encoder_messages: int
    increments: int
    fixes_accepted: int
    summary: dict[str, Any] | None


def output_dir(output: str | Path, bag: str | Path) -> Path:
    """``DIR/<bag name>``."""
    return Path(output) / bag_name(bag)


def check_output(bag: str | Path, out: Path, *, overwrite: bool) -> None:
    """Refuse an output that exists (without overwrite) or would touch the input bag."""
    b = Path(bag).resolve()
    o = out.resolve()
    if o == b or b.is_relative_to(o) or o.is_relative_to(b):
        raise ReplayError(f"{bag}: output {out} would overwrite or nest in the input bag")
    if out.exists() and not overwrite:
        raise ReplayError(f"{out} exists already (use --overwrite to replace it)")


def _install(tmp: Path, out: Path, *, overwrite: bool) -> None:
    """Rename the finished ``tmp`` to ``out``; the old ``out`` goes only once the new is in."""
    if not out.exists():
        os.rename(tmp, out)
        return
    if not overwrite:
        raise ReplayError(f"{out} appeared while processing; not overwriting")
    old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=out.parent))
    os.rename(out, old / out.name)
    os.rename(tmp, out)
    shutil.rmtree(old, ignore_errors=True)


def write_outputs(
    out: Path,
    result: ReplayResult,
    methods: Mapping[str, MethodTrajectory],
    track: TrackModel,
    settings: Any,
    *,
    overwrite: bool = False,
) -> dict[str, Any] | None:
    """Write ``out`` (bag, CSV, summary and plots) via a temporary directory; the summary."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    umask = os.umask(0)
    os.umask(umask)
    tmp.chmod(0o777 & ~umask)  # mkdtemp makes it 0700; the result is an ordinary directory
    try:
        write_bag(tmp / BAG_NAME, methods, settings)
        write_csv(tmp / "trajectory.csv", methods)
        summary = None
        if result.truth is not None and len(result.truth[0]) >= 2:
            summary = write_evaluation(tmp, methods, result.truth, track, settings.pipeline)
        _install(tmp, out, overwrite=overwrite)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return summary


def process_bag(
    bag: str | Path,
    output: str | Path,
    settings: Any,
    *,
    track: TrackModel | None = None,
    calibration_scale: float | None = None,
    overwrite: bool = False,
    progress: bool = False,
    position: int = 0,
) -> BagReport:
    """Replay one bag and write ``output/<bag name>/``; ReplayError on any failure."""
    out = output_dir(output, bag)
    check_output(bag, out, overwrite=overwrite)
    if track is None:
        track = load_track(settings.track_path)
    try:
        result = replay_bag(bag, track, settings, progress=progress, position=position)
        methods = compute_methods(
            result, track, settings.pipeline, calibration_scale=calibration_scale
        )
        summary = write_outputs(out, result, methods, track, settings, overwrite=overwrite)
    except ReplayError:
        raise
    except (RailLocalizationError, OSError) as exc:
        raise ReplayError(f"{bag}: {_line(exc)}") from None
    rec = result.recording
    return BagReport(
        bag=str(bag),
        output=str(out),
        messages=result.messages,
        encoder_messages=result.encoder_messages,
        increments=len(np.asarray(rec.increments)),
        fixes_accepted=sum(1 for f in rec.fixes if f.accepted),
        summary=summary,
    )
