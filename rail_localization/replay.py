"""Replay a rosbag2 through the pipeline and write the offline methods' outputs (no rclpy).

`replay_bag` opens a bag (sqlite3 or MCAP) with rosbags' ``AnyReader``, checks it, reads the
raw messages, decodes the encoder and ground-truth streams with numpy (`decode`: checked
against rosbags' own deserialisation, which every other message goes through) and feeds them
in time order to a recording ``Pipeline`` with the calls the live node makes.
`compute_methods` turns the recording into the offline trajectories (`smoothing`) and batch
poses (`pose.PoseSolver.solve_batch`); `write_outputs` writes ``DIR/<bag name>/``: a rosbag2
(MCAP) with ``trajectory.csv`` and, with ground truth, ``summary.json`` and plots beside its
files, under a temporary name renamed when complete (the evaluation runs in a forked child
process while the parent writes the bag and the CSV). `process_bag` does all three; every
failure is a `ReplayError` with a one-line message.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import pickle
import shutil
import tempfile
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rosbags.highlevel import AnyReader

from rail_localization import bag_io, inputs, smoothing, stamps
from rail_localization.errors import RailLocalizationError
from rail_localization.pipeline import Pipeline, PipelineConfig, Recording
from rail_localization.pose import PoseSolver, TrackSample, model_sigmas, pose_covariance
from rail_localization.track import TrackModel, load_track

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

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
PATH_SPACING = 0.1  # m of travel between the poses of /smoothed/path
CSV_HEADER = "method,stamp,s,x,y,z,qx,qy,qz,qw,s_sigma"
CSV_DECIMALS = (6, 4, 4, 4, 9, 9, 9, 9, 9)  # s, x, y, z, qx, qy, qz, qw, s_sigma
PLOT_BINS = 3000  # time bins of the error plots (min and max of every series kept per bin)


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


# ---------------------------------------------------------------- fast CDR decoding

_LE = b"\x00\x01\x00\x00"  # CDR little-endian encapsulation header


def _align(off: int, n: int) -> int:
    """CDR alignment: offsets count from the end of the 4-byte encapsulation header."""
    return 4 + ((off - 4 + n - 1) & ~(n - 1))


def _skip_string(raw: bytes, off: int) -> int:
    off = _align(off, 4)
    return off + 4 + int.from_bytes(raw[off : off + 4], "little")


def _joint_state_layout(raw: bytes) -> tuple[int, int]:
    """(offset of the position doubles, their count) of a little-endian JointState."""
    off = _skip_string(raw, 12)  # header stamp, frame_id
    off = _align(off, 4)
    names = int.from_bytes(raw[off : off + 4], "little")
    off += 4
    for _ in range(names):
        off = _skip_string(raw, off)
    off = _align(off, 4)
    count = int.from_bytes(raw[off : off + 4], "little")
    return _align(off + 4, 8), count


def _odometry_layout(raw: bytes) -> int:
    """Offset of the pose's 7 doubles (position, orientation) of a little-endian Odometry."""
    return _align(_skip_string(raw, _skip_string(raw, 12)), 8)


def _deserialize(data: bytes, msgtype: str) -> Any:
    """rosbags' own CDR deserialisation (the reference and the fallback of the fast paths)."""
    return bag_io.TYPESTORE.deserialize_cdr(data, msgtype)


def _stack(raws: Sequence[bytes], length: int, idx: IntArray) -> NDArray[np.uint8]:
    return np.frombuffer(b"".join([raws[i] for i in idx]), dtype=np.uint8).reshape(-1, length)


def _template_rows(
    raws: Sequence[bytes], lengths: IntArray, template: bytes, fixed_end: int
) -> tuple[IntArray, NDArray[np.uint8]]:
    """Indices and bytes (M, L) of the messages laid out exactly as ``template``: same length,
    same encapsulation header and the same bytes from offset 12 to ``fixed_end`` (frame ids,
    names, sequence lengths); only stamps and values differ."""
    idx = np.flatnonzero(lengths == len(template))
    if idx.size == 0:
        return idx, np.zeros((0, len(template)), dtype=np.uint8)
    rows = _stack(raws, len(template), idx)
    ref = np.frombuffer(template, dtype=np.uint8)
    same = np.all(rows[:, :4] == ref[:4], axis=1) & np.all(
        rows[:, 12:fixed_end] == ref[12:fixed_end], axis=1
    )
    if same.all():
        return idx, rows
    return idx[same], rows[same]


def _stamps(rows: NDArray[np.uint8]) -> tuple[IntArray, IntArray]:
    sec = np.ascontiguousarray(rows[:, 4:8]).view("<i4").ravel().astype(np.int64)
    nsec = np.ascontiguousarray(rows[:, 8:12]).view("<u4").ravel().astype(np.int64)
    return sec, nsec


def _doubles(rows: NDArray[np.uint8], off: int, count: int) -> FloatArray:
    return np.ascontiguousarray(rows[:, off : off + 8 * count]).view("<f8").reshape(-1, count)


@dataclass
class JointStates:
    """Decoded ``sensor_msgs/JointState`` stream (N,): stamps, the two wheel angles (rad;
    NaN where a message has none), the name and position counts and whether both wheel
    joints are named."""

    sec: IntArray
    nsec: IntArray
    left: FloatArray
    right: FloatArray
    n_names: IntArray
    n_positions: IntArray
    found: NDArray[np.bool_]

    @property
    def reason_codes(self) -> NDArray[np.int8]:
        """The live node's drop reason per message (`inputs.joint_state_reasons`; 0 = usable)."""
        return inputs.joint_state_reasons(
            self.n_names, self.n_positions, self.found, self.left, self.right)

    @property
    def reason(self) -> NDArray[np.str_]:
        """The drop reason names per message ('' = usable)."""
        return inputs.names(self.reason_codes)


def decode_joint_states(
    raws: Sequence[bytes], left_joint: str, right_joint: str
) -> JointStates:
    """Decode JointState CDR messages; the fast path reads the bytes of messages laid out as
    the first one (checked against rosbags' deserialisation of it), every other message is
    deserialised by rosbags."""
    n = len(raws)
    sec = np.zeros(n, dtype=np.int64)
    nsec = np.zeros(n, dtype=np.int64)
    left = np.full(n, np.nan)
    right = np.full(n, np.nan)
    n_names = np.zeros(n, dtype=np.int64)
    n_positions = np.zeros(n, dtype=np.int64)
    found = np.zeros(n, dtype=bool)
    done = np.zeros(n, dtype=bool)
    if n:
        first = raws[0]
        msg = _deserialize(first, bag_io.JOINT_STATE)
        names = tuple(msg.name)
        ij0 = inputs.joint_indices(names, left_joint, right_joint)
        if first[:4] == _LE and ij0 is not None:
            off, count = _joint_state_layout(first)
            il, ir = ij0
            pos = np.frombuffer(first, dtype="<f8", count=count, offset=off) if (
                off + 8 * count <= len(first)
            ) else None
            if (
                pos is not None
                and count == len(names)
                and np.array_equal(pos, np.asarray(msg.position, dtype=float), equal_nan=True)
            ):
                lengths = np.fromiter((len(r) for r in raws), dtype=np.int64, count=n)
                idx, rows = _template_rows(raws, lengths, first, off)
                vals = _doubles(rows, off, count)
                sec[idx], nsec[idx] = _stamps(rows)
                left[idx], right[idx] = vals[:, il], vals[:, ir]
                n_names[idx] = n_positions[idx] = count
                found[idx] = done[idx] = True
    index: dict[tuple[str, ...], tuple[int, int] | None] = {}
    for i in np.flatnonzero(~done):
        m = _deserialize(raws[int(i)], bag_io.JOINT_STATE)
        sec[i], nsec[i] = int(m.header.stamp.sec), int(m.header.stamp.nanosec)
        names = tuple(m.name)
        if names not in index:
            index[names] = inputs.joint_indices(names, left_joint, right_joint)
        ij = index[names]
        n_names[i], n_positions[i], found[i] = len(names), len(m.position), ij is not None
        if ij is not None and len(m.position) == len(names):
            left[i], right[i] = float(m.position[ij[0]]), float(m.position[ij[1]])
    return JointStates(sec, nsec, left, right, n_names, n_positions, found)


def decode_int32(raws: Sequence[bytes]) -> IntArray:
    """``std_msgs/Int32`` data of CDR messages (little-endian fast path, else rosbags)."""
    n = len(raws)
    out = np.zeros(n, dtype=np.int64)
    lengths = np.fromiter((len(r) for r in raws), dtype=np.int64, count=n)
    idx, rows = _template_rows(raws, lengths, _LE + bytes(4), 4)
    out[idx] = np.ascontiguousarray(rows[:, 4:8]).view("<i4").ravel()
    rest = np.ones(n, dtype=bool)
    rest[idx] = False
    for i in np.flatnonzero(rest):
        out[i] = int(_deserialize(raws[int(i)], bag_io.INT32).data)
    return out


def decode_odometry(raws: Sequence[bytes]) -> tuple[IntArray, FloatArray, FloatArray]:
    """Header stamps (N,) ns, positions (N, 3) and quaternions (N, 4) xyzw of Odometry CDR
    messages (fast path for the first message's layout, checked against rosbags)."""
    n = len(raws)
    ns = np.zeros(n, dtype=np.int64)
    pose = np.zeros((n, 7))
    done = np.zeros(n, dtype=bool)
    if n and raws[0][:4] == _LE:
        first = raws[0]
        off = _odometry_layout(first)
        msg = _deserialize(first, bag_io.ODOMETRY)
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        ref = np.array([p.x, p.y, p.z, q.x, q.y, q.z, q.w])
        if off + 56 <= len(first) and np.array_equal(
            np.frombuffer(first, dtype="<f8", count=7, offset=off), ref, equal_nan=True
        ):
            lengths = np.fromiter((len(r) for r in raws), dtype=np.int64, count=n)
            idx, rows = _template_rows(raws, lengths, first, off)
            sec, nsec = _stamps(rows)
            ns[idx] = sec * 1_000_000_000 + nsec
            pose[idx] = _doubles(rows, off, 7)
            done[idx] = True
    for i in np.flatnonzero(~done):
        m = _deserialize(raws[int(i)], bag_io.ODOMETRY)
        p, q = m.pose.pose.position, m.pose.pose.orientation
        ns[i] = bag_io.time_ns(m)
        pose[i] = (p.x, p.y, p.z, q.x, q.y, q.z, q.w)
    return ns, pose[:, :3].copy(), pose[:, 3:].copy()


class _Feeder:
    """The live node's message → pipeline calls for fixes and initial poses (rosbags
    messages), and the counts of dropped messages."""

    def __init__(self, pipeline: Pipeline, settings: Any) -> None:
        self.p = pipeline
        self.s = settings
        self.dropped: Counter[str] = Counter()

    def _call(self, reason: str, fn: Callable[..., Any], *args: Any, **kw: Any) -> Any:
        try:
            return fn(*args, **kw)
        except ValueError:
            self.dropped[reason] += 1
        return None

    def _stamp(self, msg: Any, t_ns: int) -> int:
        st = msg.header.stamp
        return t_ns if stamps.is_zero(st) else stamps.of_time(st)

    def landmark(self, msg: Any, t_ns: int) -> None:
        pt = np.array([msg.point.x, msg.point.y, msg.point.z], dtype=float)
        reason = inputs.first(inputs.landmark_reasons(pt))
        if reason is not None:
            self.dropped[reason] += 1
            return
        stamp = self._stamp(msg, t_ns)
        if inputs.landmark_in_earth(msg.header.frame_id, self.s.frame_id):
            self._call("landmark_rejected", self.p.on_landmark_earth, stamp, pt)
        else:
            self._call("landmark_rejected", self.p.on_landmark_body, stamp, pt)

    def navsat(self, msg: Any, t_ns: int) -> None:
        vals = (msg.latitude, msg.longitude, msg.altitude)
        cov9 = np.asarray(msg.position_covariance, dtype=float)
        reason = inputs.first(inputs.navsat_reasons(
            msg.status.status, *vals, msg.position_covariance_type, cov9))
        if reason is not None:
            self.dropped[reason] += 1
            return
        unknown = msg.position_covariance_type == inputs.COVARIANCE_TYPE_UNKNOWN
        cov = None if unknown else cov9.reshape(3, 3)
        self._call(
            "fix_rejected",
            self.p.on_navsat,
            self._stamp(msg, t_ns),
            *vals,
            covariance=cov,
            valid=True,
        )

    def initial_pose(self, msg: Any, t_ns: int) -> None:
        pos, quat, cov = inputs.pose_with_covariance_arrays(msg)
        reason = inputs.first(inputs.initial_pose_reasons(
            msg.header.frame_id, self.s.frame_id, pos, quat, cov))
        if reason is not None:
            self.dropped[reason] += 1
            return
        cov = cov.reshape(6, 6)
        qn = float(np.linalg.norm(quat))
        self._call(
            "initialpose_rejected",
            self.p.on_initial_pose,
            self._stamp(msg, t_ns),
            pos,
            quat / qn,
            covariance=cov if np.any(cov) else None,
        )


@dataclass
class ReplayResult:
    """What one bag gave: the pipeline's recording, its live outputs, the ground truth."""

    bag: Path
    recording: Recording
    stamps_ns: NDArray[np.int64]  # (N,) encoder stamp of each increment, exact ns
    filtered_s: FloatArray  # (N,) live filter s, m
    filtered_sigma: FloatArray  # (N,) m
    filtered_speed: FloatArray  # (N,) m/s
    truth: tuple[FloatArray, FloatArray, FloatArray] | None  # stamps, positions, quaternions
    messages: int
    encoder_messages: int
    dropped: Counter[str] = field(default_factory=Counter)
    pipeline: Pipeline | None = None
    truth_ns: NDArray[np.int64] | None = None  # (M,) ground-truth stamps, exact ns


@dataclass
class RawBag:
    """A bag's messages as read: per topic the receive times (ns) and raw CDR bytes, and the
    read (time) order of all messages as (topic code, index within the topic)."""

    path: Path
    topics: list[str]
    times: list[list[int]]
    raws: list[list[bytes]]
    order_code: NDArray[np.int8]
    order_index: NDArray[np.int64]

    def topic(self, name: str) -> int | None:
        """Code of ``name`` (None when the bag has no such topic to replay)."""
        return self.topics.index(name) if name in self.topics else None


def read_raw(path: str | Path, encoder_input: str, *, progress: bool = False,
             position: int = 0, ground_truth: bool = True) -> RawBag:
    """Read every message of the topics postprocess uses, undecoded, in time order
    (``ground_truth=False``: without ``/ground_truth/odom``)."""
    p = Path(path)
    with open_bag(p) as reader:
        have = {c.topic: c.msgtype for c in reader.connections}
        check_topics(p, have, encoder_input)
        wanted = [*ENCODER_TOPICS[encoder_input], "/landmarks", "/fix", "/initialpose"]
        if ground_truth:
            wanted.append(GROUND_TRUTH)
        topics = [t for t in wanted if t in have]
        conns = [c for c in reader.connections if c.topic in topics]
        code_of = {c.id: topics.index(c.topic) for c in conns}
        total = sum(int(c.msgcount) for c in conns)
        times: list[list[int]] = [[] for _ in topics]
        raws: list[list[bytes]] = [[] for _ in topics]
        codes: list[int] = []
        bar = _progress(total, bag_name(p), progress, position)
        count = 0
        try:
            for conn, t_ns, raw in reader.messages(connections=conns):
                k = code_of[conn.id]
                codes.append(k)
                times[k].append(t_ns)
                raws[k].append(raw)
                count += 1
                if bar is not None and count % 20000 == 0:
                    bar.update(20000)
        except Exception as exc:  # truncated or corrupt storage
            raise ReplayError(
                f"{p}: truncated or corrupt bag after {count} messages ({_line(exc)})"
            ) from None
        finally:
            if bar is not None:
                bar.update(count % 20000)
                bar.close()
    code = np.asarray(codes, dtype=np.int8)
    index = np.zeros(len(code), dtype=np.int64)
    for k in range(len(topics)):
        sel = code == k
        index[sel] = np.arange(int(np.count_nonzero(sel)))
    return RawBag(p, topics, times, raws, code, index)


def _header_stamps(sec: IntArray, nsec: IntArray, t_ns: IntArray) -> IntArray:
    """The live node's stamps, int ns: the header stamp, or the receive time where it is 0."""
    has = (sec != 0) | (nsec != 0)
    return np.where(has, stamps.join_array(sec, nsec), np.asarray(t_ns, dtype=np.int64))


def replay_bag(
    path: str | Path,
    track: TrackModel,
    settings: Any,
    *,
    progress: bool = False,
    position: int = 0,
    raw: RawBag | None = None,
) -> ReplayResult:
    """Replay ``path`` through ``Pipeline(track, settings.pipeline, record=True)``.

    ``settings`` is a `params.NodeSettings`. Initialises from ``initial_track_distance``
    when set, else waits for ``/fix`` or ``/initialpose`` as the live node does. Raises
    ReplayError (unreadable, truncated, no encoder topic, wrong types, never initialised).
    ``raw``: the bag already read by `read_raw`.
    """
    p = Path(path)
    if raw is None:
        raw = read_raw(p, settings.encoder_input, progress=progress, position=position)
    config: PipelineConfig = settings.pipeline
    pipeline = Pipeline(track, config, record=True)
    if settings.initial_track_distance is not None:
        pipeline.initialise(s=settings.initial_track_distance)
    feed = _Feeder(pipeline, settings)
    try:
        calls, encoder_messages = _encoder_calls(raw, settings, feed)
        others = _other_events(raw, feed)
        samples = _run(pipeline, feed, raw, calls, others)
        truth_ns, truth = _truth(raw)
    except ReplayError:
        raise
    except Exception as exc:  # an undecodable message
        raise ReplayError(f"{p}: corrupt message ({_line(exc)})") from None
    if encoder_messages == 0:
        names = ", ".join(sorted(ENCODER_TOPICS[settings.encoder_input]))
        raise ReplayError(f"{p}: the encoder topic(s) {names} are empty")
    if pipeline.recording is None or not samples:
        raise ReplayError(
            f"{p}: the pipeline was never initialised (no initial_track_distance, and no "
            "usable /fix or /initialpose before the encoder data ended)"
        )
    rec = pipeline.recording.freeze()
    return ReplayResult(
        bag=p,
        recording=rec,
        stamps_ns=np.asarray(rec.stamps_ns, dtype=np.int64),  # the encoder stamps, exact
        filtered_s=np.array([x.s for x in samples], dtype=float),
        filtered_sigma=np.sqrt(np.array([x.variance for x in samples], dtype=float)),
        filtered_speed=np.array([x.speed for x in samples], dtype=float),
        truth=truth,
        messages=len(raw.order_code),
        encoder_messages=encoder_messages,
        dropped=feed.dropped,
        pipeline=pipeline,
        truth_ns=truth_ns,
    )


@dataclass
class _Calls:
    """The encoder calls to make, in read order: position in the bag's order and arguments."""

    order: IntArray  # (K,) positions in RawBag order
    fn: Callable[..., Any]
    args: list[tuple[Any, ...]]


def _encoder_calls(raw: RawBag, settings: Any, feed: _Feeder) -> tuple[_Calls, int]:
    """Decode the encoder stream and apply the live node's message checks (vectorised);
    returns the calls (stamps int ns) and the number of encoder messages."""
    drop = feed.dropped
    if settings.encoder_input == "joint_state":
        k = raw.topic("/joint_states")
        assert k is not None
        js = decode_joint_states(raw.raws[k], settings.left_wheel_joint, settings.right_wheel_joint)
        n = len(js.sec)
        t_ns = np.asarray(raw.times[k], dtype=np.int64)
        reason = js.reason_codes
        drop.update(inputs.count(reason))
        ok = reason == inputs.USABLE
        stamp = _header_stamps(js.sec, js.nsec, t_ns)
        idx = np.flatnonzero(ok)  # stamp order: the pipeline's StampGate, as live
        pos = np.flatnonzero(raw.order_code == k)[idx]
        args = list(zip(stamp[idx].tolist(), js.left[idx].tolist(), js.right[idx].tolist(),
                        strict=True))  # fmt: skip
        calls = _Calls(pos, feed.p.on_joint_state, args)
        return calls, n
    orders, arglists = [], []
    total = 0
    for wheel, topic in (("left", "/front_left/ticks"), ("right", "/front_right/ticks")):
        k = raw.topic(topic)
        assert k is not None
        ticks = decode_int32(raw.raws[k])
        total += len(ticks)
        t_ns = np.asarray(raw.times[k], dtype=np.int64)
        stamp = t_ns  # Int32 carries no stamp: the receive time, as live
        idx = np.arange(len(stamp))  # stamp order: the pipeline's StampGate, as live
        orders.append(np.flatnonzero(raw.order_code == k)[idx])
        arglists.append([(t, wheel, d) for t, d in zip(stamp[idx].tolist(),
                                                       ticks[idx].tolist(), strict=True)])
    order = np.concatenate(orders)
    merged = np.argsort(order, kind="stable")
    args_all = arglists[0] + arglists[1]
    calls = _Calls(order[merged], feed.p.on_ticks, [args_all[i] for i in merged])
    return calls, total


def _other_events(raw: RawBag, feed: _Feeder) -> list[tuple[int, Callable[[Any, int], None],
                                                             Any, int]]:
    """The fix / landmark / initialpose messages (rosbags-deserialised), in read order."""
    handlers: dict[str, tuple[str, Callable[[Any, int], None]]] = {
        "/landmarks": (bag_io.POINT_STAMPED, feed.landmark),
        "/fix": (bag_io.NAVSAT_FIX, feed.navsat),
        "/initialpose": (POSE_COV, feed.initial_pose),
    }
    events = []
    for topic, (msgtype, fn) in handlers.items():
        k = raw.topic(topic)
        if k is None:
            continue
        pos = np.flatnonzero(raw.order_code == k)
        for j, data in enumerate(raw.raws[k]):
            msg = _deserialize(data, msgtype)
            events.append((int(pos[j]), fn, msg, int(raw.times[k][j])))
    events.sort(key=lambda e: e[0])
    return events


def _run(pipeline: Pipeline, feed: _Feeder, raw: RawBag, calls: _Calls,
         others: list[tuple[int, Callable[[Any, int], None], Any, int]]) -> list[TrackSample]:
    """Drive the pipeline message by message in the bag's order; returns its along-track
    samples (one per encoder update once initialised; poses come in batch from them)."""
    fn, args = calls.fn, calls.args
    samples: list[TrackSample] = []
    keep = samples.append
    bounds = np.searchsorted(calls.order, [e[0] for e in others] + [len(raw.order_code)])
    start = 0
    rejected = 0
    for b, event in zip(bounds.tolist(), [*others, None], strict=True):
        for a in args[start:b]:
            try:
                out = fn(*a)
            except ValueError:
                rejected += 1
            else:
                if out is not None:
                    keep(out)
        start = b
        if event is not None:
            event[1](event[2], event[3])
    if rejected:
        feed.dropped["encoder_rejected"] += rejected
    # encoder messages the pipeline dropped (stamp outliers, ...), as the live node counts them
    feed.dropped.update(pipeline.diagnostics.rejected_messages)
    return samples


def _truth(raw: RawBag) -> tuple[IntArray | None, tuple[FloatArray, FloatArray, FloatArray] | None]:
    k = raw.topic(GROUND_TRUTH)
    if k is None or not raw.raws[k]:
        return None, None
    ns, pos, quat = decode_odometry(raw.raws[k])
    order = np.argsort(ns, kind="stable")
    ns = ns[order]
    sec, nsec = np.divmod(ns, 1_000_000_000)
    stamps = sec.astype(float) + nsec.astype(float) * 1e-9  # as bag_io.from_time
    return ns, (stamps, pos[order], quat[order])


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
    s_arrays: dict[str, tuple[FloatArray, FloatArray | None, FloatArray | None]] = {
        "dead_reckoning": (smoothing.dead_reckoning(rec, track), None, None),
        "smoothed": (smoothing.paper_smoothing(rec, track), None, None),
    }
    s_rts, var_rts = smoothing.rts_smoother(rec, track, config)
    s_arrays["rts"] = (s_rts, np.sqrt(np.maximum(var_rts, 0.0)), None)
    s_arrays["filtered"] = (result.filtered_s, result.filtered_sigma, result.filtered_speed)
    if calibration_scale is not None:
        s_arrays["calibrated"] = (smoothing.calibrated(rec, track, calibration_scale), None, None)
    off = tuple(float(v) for v in config.base_link_offset)
    solver = PoseSolver(track, wheelbase=config.wheelbase, base_link_offset=off)
    # the second core takes the methods without covariances (nothing big to send back)
    mine = [k for k, v in s_arrays.items() if v[1] is not None]
    theirs = [k for k in s_arrays if k not in mine]
    child = _Background(_method_poses, solver, config, {k: s_arrays[k][:2] for k in theirs})
    try:
        poses = _method_poses(solver, config, {k: s_arrays[k][:2] for k in mine})
        poses.update(child.result())
    finally:
        child.cancel()
    out: dict[str, MethodTrajectory] = {}
    for name, (s, sigma, speed) in s_arrays.items():
        pos, quat, cov = poses[name]
        out[name] = MethodTrajectory(
            name, result.stamps_ns, s, sigma, pos, quat, cov,
            _speed(s, result.stamps_ns) if speed is None else speed,
        )  # fmt: skip
    return {m: out[m] for m in METHODS if m in out}


def _method_poses(
    solver: PoseSolver,
    config: PipelineConfig,
    items: Mapping[str, tuple[FloatArray, FloatArray | None]],
) -> dict[str, tuple[FloatArray, FloatArray, FloatArray | None]]:
    """Per method (s, 1σ or None): positions, quaternions and (with σ) pose covariances."""
    off = np.asarray(solver.offset, dtype=float)
    # The model's sigmas as the live pipeline uses them (derived from survey_sigma if given).
    ms = model_sigmas(solver.track, cross_track_sigma=config.cross_track_sigma,
                      orientation_sigma=config.orientation_sigma)
    out: dict[str, tuple[FloatArray, FloatArray, FloatArray | None]] = {}
    for name, (s, sigma) in items.items():
        poses = solver.solve_batch(s, clamp=True)
        cov = None
        if sigma is not None:
            cov = pose_covariance(
                poses.tangents,
                sigma**2,
                cross_track_sigma=ms.cross_track,
                orientation_sigma=ms.orientation,
                rotation=poses.rotations,
                offset_world=poses.rotations @ off if solver.has_offset else None,
            )
        out[name] = (poses.positions, poses.quaternions, cov)
    return out


# ---------------------------------------------------------------- writing: CSV

_PAD = 0  # byte dropped from the formatted text (left padding of numbers)


def _digits(v: IntArray, width: int) -> NDArray[np.uint8]:
    """(N, width) ASCII digits of non-negative ints, zero-padded on the left."""
    out = np.empty((width, len(v)), dtype=np.uint8)  # digit-major: contiguous rows
    x = v.copy()
    for j in range(width - 1, -1, -1):
        x, d = np.divmod(x, 10)
        out[j] = d
    out += 48
    return out.T


def _fixed(v: FloatArray, decimals: int) -> NDArray[np.uint8]:
    """(N, W) ASCII of ``v`` in fixed point with ``decimals`` digits ("%.{d}f"; "nan" for
    non-finite values); left padding bytes are `_PAD`."""
    finite = np.isfinite(v)
    a = np.where(finite, np.abs(v), 0.0)
    scaled = np.rint(a * 10.0**decimals).astype(np.int64)
    ip, fp = np.divmod(scaled, 10**decimals)
    wi = max(1, len(str(int(ip.max())))) if len(ip) else 1
    ichars = np.ascontiguousarray(_digits(ip, wi))
    for j in range(wi - 1):  # leading zeros (the units digit stays)
        ichars[ip < 10 ** (wi - 1 - j), j] = _PAD
    neg = finite & (np.signbit(v)) & (scaled > 0)
    sign = np.where(neg, 45, _PAD).astype(np.uint8)[:, None]
    parts = [sign, ichars]
    if decimals:
        parts += [np.full((len(v), 1), 46, dtype=np.uint8), _digits(fp, decimals)]
    out = np.concatenate(parts, axis=1)
    if not finite.all():
        bad = np.flatnonzero(~finite)
        out[bad] = _PAD
        if out.shape[1] < 3:
            out = np.concatenate([np.full((len(v), 3 - out.shape[1]), _PAD, np.uint8), out], 1)
        out[bad, -3:] = np.frombuffer(b"nan", dtype=np.uint8)
    return out


def _stamp_chars(t_ns: IntArray) -> NDArray[np.uint8]:
    """(N, W) ASCII of exact stamps "sec.nanosec" (9 digits)."""
    sec, nsec = np.divmod(np.asarray(t_ns, dtype=np.int64), 1_000_000_000)
    return np.concatenate([_fixed(sec.astype(float), 0), np.full((len(sec), 1), 46, np.uint8),
                           _digits(nsec, 9)], axis=1)  # fmt: skip


def csv_bytes(m: MethodTrajectory) -> bytes:
    """The CSV rows (no header) of one method: ``CSV_HEADER`` columns."""
    n = len(m.s)
    sigma = m.s_sigma if m.s_sigma is not None else np.full(n, np.nan)
    cols = [m.s, *m.positions.T, *m.quaternions.T, sigma]
    comma = np.full((n, 1), 44, dtype=np.uint8)
    parts = [np.frombuffer(m.method.encode() + b",", np.uint8)[None, :].repeat(n, 0),
             _stamp_chars(m.stamps_ns)]  # fmt: skip
    for c, d in zip(cols, CSV_DECIMALS, strict=True):
        parts += [comma, _fixed(np.asarray(c, dtype=float), d)]
    parts.append(np.full((n, 1), 10, dtype=np.uint8))
    text = np.concatenate(parts, axis=1).ravel()
    return text[text != _PAD].tobytes()


def write_csv(path: Path, methods: Mapping[str, MethodTrajectory]) -> None:
    """Long-format CSV: one row per method and stamp (``s_sigma`` nan without a variance)."""
    with path.open("wb") as fh:
        fh.write((CSV_HEADER + "\n").encode())
        for m in methods.values():
            for a in range(0, len(m.s), 100_000):  # bounded temporaries
                fh.write(csv_bytes(_slice(m, a, a + 100_000)))


def _slice(m: MethodTrajectory, a: int, b: int) -> MethodTrajectory:
    cut = None if m.covariances is None else m.covariances[a:b]
    sig = None if m.s_sigma is None else m.s_sigma[a:b]
    return MethodTrajectory(m.method, m.stamps_ns[a:b], m.s[a:b], sig, m.positions[a:b],
                            m.quaternions[a:b], cut, m.speed[a:b])  # fmt: skip


# ---------------------------------------------------------------- writing: bag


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
        buf = np.empty((n, len(self.template)), dtype=np.uint8)
        buf[:, : self.offset] = self.template[: self.offset]
        sec, nsec = np.divmod(np.asarray(stamps_ns, dtype=np.int64), 1_000_000_000)
        buf[:, 4:8] = sec.astype("<i4").view(np.uint8).reshape(n, 4)
        buf[:, 8:12] = nsec.astype("<u4").view(np.uint8).reshape(n, 4)
        block = np.ascontiguousarray(values, dtype="<f8").view(np.uint8).reshape(n, 85 * 8)
        buf[:, self.offset :] = block
        return buf


    def encode_trajectory(self, m: MethodTrajectory) -> NDArray[np.uint8]:
        """(N, L) message bytes of a trajectory: `odometry_values` written in place."""
        n = len(m.s)
        buf = np.empty((n, len(self.template)), dtype=np.uint8)
        buf[:, : self.offset] = self.template[: self.offset]
        sec, nsec = np.divmod(np.asarray(m.stamps_ns, dtype=np.int64), 1_000_000_000)
        buf[:, 4:8] = sec.astype("<i4").view(np.uint8).reshape(n, 4)
        buf[:, 8:12] = nsec.astype("<u4").view(np.uint8).reshape(n, 4)
        v = buf[:, self.offset :].view("<f8")  # (N, 85), the message's doubles
        v[:, 0:3] = m.positions
        v[:, 3:7] = m.quaternions
        if m.covariances is not None:
            v[:, 7:43] = m.covariances.reshape(n, 36)
        else:
            v[:, 7:43] = 0.0
        v[:, 43] = m.speed
        v[:, 44:] = 0.0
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


def write_bag(path: Path, methods: Mapping[str, MethodTrajectory], settings: Any) -> None:
    """The output rosbag2 (MCAP) at ``path``: ``/<method>/odom`` per method, ``/smoothed/path``.

    Messages are written in stamp order (all methods of one stamp together); receive time =
    header stamp = the encoder message's stamp.
    """
    frame, child = settings.frame_id, settings.child_frame_id
    enc = OdometryEncoder(frame, child)
    with bag_io.BagWriter(path, storage="mcap", compression="zstd") as w:
        topics = [f"/{name}/odom" for name in methods]
        for topic in topics:
            w.add_topic(topic, bag_io.ODOMETRY)
        w.add_topic("/smoothed/path", bag_io.PATH)
        first = next(iter(methods.values()))
        n = len(first.stamps_ns)
        for a in range(0, n, 20_000):  # bounded memory: ~15 MB of messages per method
            parts = [_slice(m, a, a + 20_000) for m in methods.values()]
            blobs = [enc.encode_trajectory(m) for m in parts]
            w.write_raw_columns(topics, parts[0].stamps_ns, blobs)
        sm = methods["smoothed"]
        keep = _decimate(sm.s, PATH_SPACING)
        data = path_bytes(frame, sm.stamps_ns[keep], sm.positions[keep], sm.quaternions[keep],
                          stamp_ns=int(sm.stamps_ns[-1]))  # fmt: skip
        w.write_raw("/smoothed/path", int(sm.stamps_ns[-1]), data)


def _path_msg(frame: str, stamps_ns: IntArray, positions: FloatArray, quaternions: FloatArray,
              stamp_ns: int) -> Any:  # fmt: skip
    msg = bag_io.path_msg(stamp=0.0, frame_id=frame, stamps=np.zeros(len(stamps_ns)),
                          positions=positions, quaternions=quaternions)  # fmt: skip
    msg.header.stamp = bag_io.time_from_ns(stamp_ns)
    for t, pose in zip(stamps_ns.tolist(), msg.poses, strict=True):
        pose.header.stamp = bag_io.time_from_ns(t)
    return msg


def path_bytes(
    frame: str, stamps_ns: IntArray, positions: FloatArray, quaternions: FloatArray, *,
    stamp_ns: int,
) -> bytes:
    """CDR of a ``nav_msgs/Path`` (header stamp ``stamp_ns``, one PoseStamped per row, all in
    ``frame``). The poses are filled into the byte layout rosbags gives a 1-, 2- and 3-pose
    probe (a constant stride); any other layout is serialised by rosbags message by message."""
    n = len(stamps_ns)
    probes = [
        bytes(bag_io.TYPESTORE.serialize_cdr(
            _path_msg(frame, np.zeros(k, np.int64), np.ones((k, 3)), np.ones((k, 4)), 0),
            bag_io.PATH))
        for k in (1, 2, 3)
    ]  # fmt: skip
    stride = len(probes[1]) - len(probes[0])
    base = len(probes[0]) - stride
    elem_bytes = probes[0][base:]
    regular = (
        n > 0
        and stride % 8 == 0
        and len(probes[2]) - len(probes[1]) == stride
        and all(pr[: base - 4] == probes[0][: base - 4] for pr in probes)
        and all(
            pr[base + j * stride : base + (j + 1) * stride] == elem_bytes
            for k, pr in enumerate(probes)
            for j in range(k + 1)
        )
    )
    if not regular:
        msg = _path_msg(frame, stamps_ns, positions, quaternions, stamp_ns)
        return bytes(bag_io.TYPESTORE.serialize_cdr(msg, bag_io.PATH))
    elem = np.frombuffer(probes[0][base:], dtype=np.uint8)
    ones = np.ones(7, dtype="<f8").tobytes()
    pose_off = probes[0].rfind(ones) - base  # the 7 doubles end the element
    if pose_off + 56 != stride:
        msg = _path_msg(frame, stamps_ns, positions, quaternions, stamp_ns)
        return bytes(bag_io.TYPESTORE.serialize_cdr(msg, bag_io.PATH))
    head = bytearray(probes[0][:base])
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    head[4:12] = int(sec).to_bytes(4, "little", signed=True) + int(nsec).to_bytes(4, "little")
    head[base - 4 : base] = n.to_bytes(4, "little")  # the sequence length precedes the poses
    body = np.tile(elem, (n, 1))
    s, ns = np.divmod(np.asarray(stamps_ns, dtype=np.int64), 1_000_000_000)
    body[:, 0:4] = s.astype("<i4").view(np.uint8).reshape(n, 4)
    body[:, 4:8] = ns.astype("<u4").view(np.uint8).reshape(n, 4)
    v = body[:, pose_off:].view("<f8")
    v[:, 0:3] = positions
    v[:, 3:7] = quaternions
    return bytes(head) + body.tobytes()


# ---------------------------------------------------------------- evaluation


def method_errors(
    methods: Mapping[str, MethodTrajectory], ref: Any
) -> dict[str, Any]:
    """`evaluation.trajectory_errors` of every method against the truth ``ref``; the truth is
    interpolated once, as all methods share the encoder stamps."""
    from rail_localization import evaluation

    out: dict[str, Any] = {}
    shared: tuple[FloatArray, NDArray[np.bool_], Any, int] | None = None
    for name, m in methods.items():
        est = evaluation.Trajectory.from_arrays(m.stamps, m.positions, m.quaternions, name=name)
        if shared is None or not np.array_equal(est.stamps, shared[0]):
            inside = (est.stamps >= ref.stamps[0]) & (est.stamps <= ref.stamps[-1])
            _, ref_at, dropped = evaluation.align(est, ref)
            shared = (est.stamps, inside, ref_at, dropped)
        _, inside, ref_at, dropped = shared
        dp = est.positions[inside] - ref_at.positions
        rpy, ang = evaluation.rotation_errors(ref_at.quaternions, est.quaternions[inside])
        out[name] = evaluation.TrajectoryErrors(
            est.stamps[inside], dp, np.linalg.norm(dp, axis=1), rpy, ang, dropped
        )
    return out


def _plot_subset(e: Any, bins: int) -> Any:
    """The samples of an errors series that a plot at ~``bins`` pixels shows: per time bin,
    the first, last, smallest and largest of every plotted component."""
    from rail_localization import evaluation

    n = len(e.stamps)
    if n <= 4 * bins:
        return e
    series = np.column_stack([e.position, e.euclidean, e.rpy_deg])
    b = np.minimum(((e.stamps - e.stamps[0]) / max(e.stamps[-1] - e.stamps[0], 1e-300)
                    * bins).astype(np.int64), bins - 1)  # fmt: skip
    starts = np.flatnonzero(np.concatenate([[True], b[1:] != b[:-1]]))
    counts = np.diff(np.append(starts, n))
    keep = [starts, np.append(starts[1:] - 1, n - 1)]
    for col in series.T:
        for extreme in (np.minimum, np.maximum):
            keep.append(np.flatnonzero(col == np.repeat(extreme.reduceat(col, starts), counts)))
    idx = np.unique(np.concatenate(keep))
    return evaluation.TrajectoryErrors(
        e.stamps[idx], e.position[idx], e.euclidean[idx], e.rpy_deg[idx], e.angle_deg[idx],
        e.dropped,
    )


def evaluate_and_plot(
    directory: Path,
    methods: Mapping[str, MethodTrajectory],
    truth: tuple[FloatArray, FloatArray, FloatArray],
    track: TrackModel,
) -> dict[str, dict[str, float]]:
    """Errors of every method against the truth (statistics per method) and the plots."""
    from rail_localization import evaluation, plots

    ref = evaluation.Trajectory.from_arrays(*truth, name="ground truth")
    errors = method_errors(methods, ref)
    stats = {name: e.stats() for name, e in errors.items()}
    shown = {name: _plot_subset(e, PLOT_BINS) for name, e in errors.items()}
    est = {}
    for name, m in methods.items():
        keep = _decimate(m.s, 0.02)  # the plan view: a point every 2 cm of travel
        est[name] = evaluation.Trajectory.from_arrays(
            m.stamps[keep], m.positions[keep], m.quaternions[keep], name=name
        )
    tk = _decimate(track.project(truth[1][:: max(1, len(truth[0]) // 200_000)]), 0.02)
    step = max(1, len(truth[0]) // 200_000)
    ref_shown = evaluation.Trajectory(ref.stamps[::step][tk], ref.positions[::step][tk],
                                      ref.quaternions[::step][tk])  # fmt: skip
    plots.write_plots(directory, shown, truth=ref_shown, estimates=est, track=track)
    return stats


def model_floor_rms(
    truth: tuple[FloatArray, FloatArray, FloatArray], track: TrackModel, config: PipelineConfig
) -> float:
    """`evaluation.model_floor` position RMS (m) of the ground truth on ``track``."""
    from rail_localization import evaluation

    ref = evaluation.Trajectory.from_arrays(*truth, name="ground truth")
    floor = evaluation.model_floor(
        track, ref, wheelbase=config.wheelbase, base_link_offset=config.base_link_offset
    )
    return float(floor.stats()["position_rms_m"])


def write_evaluation(
    directory: Path,
    methods: Mapping[str, MethodTrajectory],
    truth: tuple[FloatArray, FloatArray, FloatArray],
    track: TrackModel,
    config: PipelineConfig,
) -> dict[str, Any]:
    """summary.json and the error plots against the ground truth; returns the summary."""
    from rail_localization import evaluation

    stats = evaluate_and_plot(directory, methods, truth, track)
    floor = model_floor_rms(truth, track, config)
    evaluation.write_summary(directory / "summary.json", stats, floor)
    return evaluation.summary_dict(stats, floor)


class _Background:
    """``fn(*args)`` in a forked child process (the second core); `result` waits for it.

    Where fork is unavailable it runs at `result` time in this process. Exceptions in the
    child come back as a ReplayError with their one-line message.
    """

    def __init__(self, fn: Callable[..., Any], *args: Any) -> None:
        self.fn, self.args = fn, args
        self.pid: int | None = None
        self.fd: int | None = None
        if hasattr(os, "fork"):
            r, w = os.pipe()
            pid = os.fork()
            if pid == 0:  # child: compute, send, exit without running the parent's cleanups
                os.close(r)
                try:
                    payload = pickle.dumps((True, fn(*args)))
                except BaseException as exc:  # reported to the parent
                    payload = pickle.dumps((False, _line(exc)))
                with os.fdopen(w, "wb") as fh:
                    fh.write(payload)
                os._exit(0)
            os.close(w)
            self.pid, self.fd = pid, r

    def result(self) -> Any:
        """The value of ``fn(*args)``; ReplayError if it failed."""
        if self.pid is None:
            return self.fn(*self.args)
        assert self.fd is not None
        with os.fdopen(self.fd, "rb") as fh:
            data = fh.read()
        os.waitpid(self.pid, 0)
        self.pid = None
        if not data:
            raise ReplayError("evaluation process died")
        ok, value = pickle.loads(data)
        if not ok:
            raise ReplayError(str(value))
        return value

    def cancel(self) -> None:
        """Stop and reap the child (after a failure in the parent)."""
        if self.pid is not None:
            with contextlib.suppress(OSError):
                os.kill(self.pid, 9)
                os.waitpid(self.pid, 0)
            self.pid = None
        if self.fd is not None:
            with contextlib.suppress(OSError):
                os.close(self.fd)
            self.fd = None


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
    """``DIR/<bag name>``: the output rosbag2, with the CSV, summary and plots beside it."""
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
    floor: float | _Background | None = None,
) -> dict[str, Any] | None:
    """Write ``out`` (the bag, with the CSV, summary and plots beside its files) via a
    temporary directory; the summary. The evaluation runs in a child process meanwhile.
    ``floor``: the model floor RMS (m), or a `_Background` computing it."""
    from rail_localization import evaluation

    out.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    tmp = work / out.name  # the bag's storage file is named after its directory
    truth = result.truth if result.truth is not None and len(result.truth[0]) >= 2 else None
    jobs: list[_Background] = [floor] if isinstance(floor, _Background) else []
    try:
        plots_dir = work / "plots"  # the child's figures, moved in beside the bag
        plots_dir.mkdir()
        evaluation_job = None
        if truth is not None:
            evaluation_job = _Background(evaluate_and_plot, plots_dir, methods, truth, track)
            jobs.append(evaluation_job)
        write_bag(tmp, methods, settings)
        umask = os.umask(0)
        os.umask(umask)
        tmp.chmod(0o777 & ~umask)  # an ordinary directory, whatever the temporary one was
        write_csv(tmp / "trajectory.csv", methods)
        summary = None
        if evaluation_job is not None:
            assert truth is not None
            stats = evaluation_job.result()
            if isinstance(floor, _Background):
                floor_rms = floor.result()
            elif floor is None:
                floor_rms = model_floor_rms(truth, track, settings.pipeline)
            else:
                floor_rms = float(floor)
            evaluation.write_summary(tmp / "summary.json", stats, floor_rms)
            summary = evaluation.summary_dict(stats, floor_rms)
            for png in sorted(plots_dir.glob("*.png")):
                os.replace(png, tmp / png.name)
        _install(tmp, out, overwrite=overwrite)
    finally:
        for job in jobs:
            job.cancel()
        shutil.rmtree(work, ignore_errors=True)
    return summary


def _truth_and_floor(
    bag: str | Path, track: TrackModel, settings: Any
) -> tuple[IntArray | None, tuple[FloatArray, FloatArray, FloatArray] | None, float | None]:
    """The ground truth of a bag (stamps ns, and stamps s / positions / quaternions) and the
    model floor RMS (m); None where the bag has fewer than two truth samples."""
    p = Path(bag)
    with open_bag(p) as reader:
        conns = [c for c in reader.connections if c.topic == GROUND_TRUTH]
        try:
            raws = [raw for _, _, raw in reader.messages(connections=conns)]
        except Exception as exc:  # truncated or corrupt storage
            raise ReplayError(f"{p}: truncated or corrupt bag ({_line(exc)})") from None
    raw = RawBag(p, [GROUND_TRUTH], [[0] * len(raws)], [raws], np.zeros(0, np.int8),
                 np.zeros(0, np.int64))  # fmt: skip
    truth_ns, truth = _truth(raw)
    if truth is None or len(truth[0]) < 2:
        return truth_ns, truth, None
    return truth_ns, truth, model_floor_rms(truth, track, settings.pipeline)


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
    truth_job: _Background | None = None
    try:
        with open_bag(bag) as reader:
            has_truth = any(c.topic == GROUND_TRUTH and c.msgcount for c in reader.connections)
        if has_truth:  # the second core reads and scores the ground truth meanwhile
            truth_job = _Background(_truth_and_floor, bag, track, settings)
        raw = read_raw(bag, settings.encoder_input, progress=progress, position=position,
                       ground_truth=not has_truth)  # fmt: skip
        result = replay_bag(bag, track, settings, raw=raw)
        del raw
        methods = compute_methods(
            result, track, settings.pipeline, calibration_scale=calibration_scale
        )
        floor = None
        if truth_job is not None:
            truth_ns, truth, floor = truth_job.result()
            result = dataclasses.replace(result, truth=truth, truth_ns=truth_ns)
        summary = write_outputs(
            out, result, methods, track, settings, overwrite=overwrite, floor=floor
        )
    except ReplayError:
        raise
    except (RailLocalizationError, OSError) as exc:
        raise ReplayError(f"{bag}: {_line(exc)}") from None
    finally:
        if truth_job is not None:
            truth_job.cancel()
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
