"""Reading rosbag2 bags for the replay (rosbags ``AnyReader``; sqlite3 or MCAP, no rclpy).

`open_bag` opens and checks a bag, `read_raw` reads the raw CDR bytes of the topics the
post-processor uses in the bag's (receive time) order, `read_ground_truth` reads and decodes
``/ground_truth/odom`` on its own. Every failure is a `ReplayError` with a one-line message.
"""

from __future__ import annotations

import contextlib
import os
from array import array
from collections.abc import Callable, Generator, Iterator, Mapping
from dataclasses import dataclass, field, fields
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rosbags.highlevel import AnyReader, AnyReaderError

from rail_localization import bag_io, cdr
from rail_localization.errors import RailLocalizationError
from rail_localization.spill import SpilledArray, SpillWriter

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

POSE_COV = "geometry_msgs/msg/PoseWithCovarianceStamped"
IMU = "sensor_msgs/msg/Imu"
INPUT_TYPES = {
    "/joint_states": bag_io.JOINT_STATE,
    "/front_left/ticks": bag_io.INT32,
    "/front_right/ticks": bag_io.INT32,
    "/landmarks": bag_io.POINT_STAMPED,
    "/fix": bag_io.NAVSAT_FIX,
    "/initialpose": POSE_COV,
    "/imu": IMU,
    "/ground_truth/odom": bag_io.ODOMETRY,
}
ENCODER_TOPICS = {
    "joint_state": ("/joint_states",),
    "ticks": ("/front_left/ticks", "/front_right/ticks"),
}
GROUND_TRUTH = "/ground_truth/odom"
CHUNK_ENV = "RAIL_LOCALIZATION_CHUNK"  # environment: samples handled at a time (tests: small)
DEFAULT_CHUNK = 8192  # samples per chunk: ~6 MB of output messages per method


class ReplayError(RailLocalizationError):
    """A bag cannot be replayed or its outputs cannot be written; one-line message."""


def _line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def chunk_size(chunk: int | None = None) -> int:
    """Samples (messages, poses, output rows) the post-processor handles at a time: ``chunk``
    if given, else the ``RAIL_LOCALIZATION_CHUNK`` environment variable, else
    `DEFAULT_CHUNK`. Only memory depends on it, never a result. ValueError below 1."""
    if chunk is None:
        text = os.environ.get(CHUNK_ENV, "").strip()
        try:
            chunk = int(text) if text else DEFAULT_CHUNK
        except ValueError:
            raise ValueError(f"{CHUNK_ENV}={text!r}: expected a positive integer") from None
    if chunk < 1:
        raise ValueError(f"chunk size {chunk}: expected a positive integer")
    return int(chunk)


BAD_NAMES = ("", ".", "..")


def bag_name(path: str | Path) -> str:
    """Name of a bag from its resolved path: its directory name, or a storage file's stem.

    ReplayError for a name that cannot name an output directory ("", ".", ".." or one with
    a path separator), e.g. a bag file named ``..mcap``.
    """
    p = Path(path).resolve()
    name = p.stem if p.is_file() else p.name
    if name in BAD_NAMES or "/" in name or "\\" in name:
        raise ReplayError(f"{path}: bag name {name!r} cannot name an output directory")
    return name


@contextlib.contextmanager
def open_bag(path: str | Path) -> Iterator[AnyReader]:
    """An open ``AnyReader`` on a rosbag2 directory or storage file; ReplayError if unreadable."""
    p = Path(path)
    if not p.exists():
        raise ReplayError(f"{p}: no such bag")
    reader = AnyReader([p], default_typestore=bag_io.TYPESTORE)
    try:
        reader.open()
    except (AnyReaderError, OSError) as exc:  # rosbags' documented error for unreadable bags
        raise ReplayError(f"{p}: cannot read bag ({_line(exc)})") from None
    try:
        yield reader
    finally:
        with contextlib.suppress(AnyReaderError, OSError):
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
class RawBag:
    """A bag's messages as read: per topic the receive times (ns) and raw CDR bytes, and the
    read (time) order of all messages as (topic code, index within the topic).

    ``decoded``: topic code -> the encoder stream decoded while reading (`cdr.JointStates`
    or the Int32 counters), chunk by chunk; ``raws`` of such a topic then holds only its
    first `KEPT_RAWS` messages (for error messages)."""

    path: Path
    topics: list[str]
    times: list[IntArray]
    raws: list[list[bytes]]
    order_code: NDArray[np.int8]
    order_index: NDArray[np.int64]
    decoded: dict[int, Any] = field(default_factory=dict)
    joints: tuple[str, str] | None = None  # the wheel joints the JointStates were decoded for

    def topic(self, name: str) -> int | None:
        """Code of ``name`` (None when the bag has no such topic to replay)."""
        return self.topics.index(name) if name in self.topics else None


KEPT_RAWS = 50  # raw messages kept of a topic decoded while reading


class _Decoder:
    """The raw messages of one encoder topic decoded ``chunk`` at a time."""

    def __init__(self, fn: Callable[[list[bytes]], Any], chunk: int) -> None:
        self.fn, self.chunk = fn, chunk
        self.pending: list[bytes] = []
        self.parts: list[Any] = []
        self.first: list[bytes] = []

    def add(self, raw: bytes) -> None:
        if len(self.first) < KEPT_RAWS:
            self.first.append(raw)
        self.pending.append(raw)
        if len(self.pending) >= self.chunk:
            self.flush()

    def flush(self) -> None:
        if self.pending:
            self.parts.append(self.fn(self.pending))
            self.pending = []

    def result(self) -> Any:
        self.flush()
        parts = self.parts or [self.fn([])]
        if isinstance(parts[0], np.ndarray):
            return np.concatenate(parts)
        return type(parts[0])(
            *(np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(parts[0]))
        )


def read_raw(
    path: str | Path,
    encoder_input: str,
    *,
    progress: bool = False,
    position: int = 0,
    decode: bool = False,
    joints: tuple[str, str] | None = None,
    chunk: int | None = None,
) -> RawBag:
    """Read every message of the topics the replay uses (not the ground truth: see
    `read_ground_truth`), undecoded, in the bag's order. With ``decode`` the encoder topics
    are decoded while reading, ``chunk`` messages at a time (`chunk_size`), into
    `RawBag.decoded`: the Int32 counters, or with ``joints`` (left, right wheel joint names)
    the JointStates."""
    p = Path(path)
    step = chunk_size(chunk)
    with open_bag(p) as reader:
        have = {c.topic: c.msgtype for c in reader.connections}
        check_topics(p, have, encoder_input)
        wanted = [*ENCODER_TOPICS[encoder_input], "/landmarks", "/fix", "/initialpose", "/imu"]
        topics = [t for t in wanted if t in have]
        conns = [c for c in reader.connections if c.topic in topics]
        code_of = {c.id: topics.index(c.topic) for c in conns}
        total = sum(int(c.msgcount) for c in conns)
        times = [array("q") for _ in topics]
        raws: list[list[bytes]] = [[] for _ in topics]
        decoders: dict[int, _Decoder] = {}
        for k, topic in enumerate(topics):
            if not decode:
                break
            if encoder_input == "ticks" and topic in ENCODER_TOPICS["ticks"]:
                decoders[k] = _Decoder(cdr.decode_int32, step)
            elif joints is not None and topic == "/joint_states":
                left, right = joints
                fn = partial(cdr.decode_joint_states, left_joint=left, right_joint=right)
                decoders[k] = _Decoder(fn, step)
        codes = array("b")
        bar = _progress(total, bag_name(p), progress, position)
        count = 0
        try:
            for conn, t_ns, raw in reader.messages(connections=conns):
                k = code_of[conn.id]
                codes.append(k)
                times[k].append(t_ns)
                dec = decoders.get(k)
                if dec is None:
                    raws[k].append(raw)
                else:
                    dec.add(raw)
                count += 1
                if bar is not None and count % 20000 == 0:
                    bar.update(20000)
        except (AnyReaderError, OSError) as exc:  # truncated or corrupt storage
            raise ReplayError(
                f"{p}: truncated or corrupt bag after {count} messages ({_line(exc)})"
            ) from None
        except cdr.CdrError as exc:
            raise ReplayError(f"{p}: {exc}") from None
        finally:
            if bar is not None:
                bar.update(count % 20000)
                bar.close()
    try:
        decoded = {k: dec.result() for k, dec in decoders.items()}
    except cdr.CdrError as exc:
        raise ReplayError(f"{p}: {exc}") from None
    for k, dec in decoders.items():
        raws[k] = dec.first
    code = np.frombuffer(codes, dtype=np.int8).copy()
    index = np.zeros(len(code), dtype=np.int64)
    for k in range(len(topics)):
        sel = code == k
        index[sel] = np.arange(int(np.count_nonzero(sel)))
    stamps = [np.frombuffer(t, dtype=np.int64).copy() for t in times]
    return RawBag(p, topics, stamps, raws, code, index, decoded, joints)


def read_encoders(
    path: str | Path,
    settings: Any,
    *,
    progress: bool = False,
    position: int = 0,
    chunk: int | None = None,
) -> RawBag:
    """`read_raw` of ``path`` with the encoder stream decoded while reading,
    ``chunk`` messages at a time (for the wheel joints of ``settings``)."""
    return read_raw(
        path,
        settings.encoder_input,
        progress=progress,
        position=position,
        decode=True,
        joints=(settings.left_wheel_joint, settings.right_wheel_joint),
        chunk=chunk,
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


@dataclass(frozen=True)
class GroundTruth:
    """``/ground_truth/odom`` sorted by header stamp, exact duplicates of a stamp dropped."""

    stamps_ns: IntArray  # (M,) exact header stamps
    positions: FloatArray  # (M, 3) ECEF m
    quaternions: FloatArray  # (M, 4) xyzw
    duplicates: int  # samples dropped for repeating an earlier stamp

    @property
    def stamps(self) -> FloatArray:
        """Stamps in float seconds (as `bag_io.from_time`)."""
        return _seconds(self.stamps_ns)

    def arrays(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(stamps s, positions, quaternions), the form `evaluation.Trajectory` takes."""
        return self.stamps, self.positions, self.quaternions

    def __len__(self) -> int:
        return len(self.stamps_ns)

    def spill(self, directory: str | Path) -> SpilledGroundTruth:
        """This truth written to ``directory`` as ``.npy`` files (`spill`): the stamps in
        float seconds (`stamps`), positions and quaternions, the same numbers bit for bit."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        out = []
        for name, a in (
            ("stamps", self.stamps),
            ("positions", self.positions),
            ("quaternions", self.quaternions),
        ):
            path = d / f"ground_truth_{name}.npy"
            np.save(path, np.ascontiguousarray(a, dtype=np.float64))
            out.append(SpilledArray(path, a.shape))
        return SpilledGroundTruth(out[0], out[1], out[2], self.duplicates)


@dataclass(frozen=True)
class SpilledGroundTruth:
    """A `GroundTruth` kept on disk (`GroundTruth.spill`): stamps (M,) s, positions (M, 3)
    ECEF m and quaternions (M, 4) xyzw as `spill.SpilledArray` files read back chunk by
    chunk; it pickles as its paths (a worker process reads the same files)."""

    stamps_s: SpilledArray
    positions: SpilledArray
    quaternions: SpilledArray
    duplicates: int

    def __len__(self) -> int:
        return len(self.stamps_s)

    def arrays(self) -> tuple[SpilledArray, SpilledArray, SpilledArray]:
        """(stamps s, positions, quaternions) on disk; `evaluation.Trajectory.from_arrays`
        keeps the positions and quaternions there."""
        return self.stamps_s, self.positions, self.quaternions


def decode_ground_truth(raws: list[bytes]) -> GroundTruth | None:
    """Decode Odometry CDR messages into a `GroundTruth` (None when there are none)."""
    if not raws:
        return None
    return _ground_truth(*cdr.decode_odometry(raws))


def _ground_truth(ns: IntArray, pos: FloatArray, quat: FloatArray) -> GroundTruth:
    order = np.argsort(ns, kind="stable")
    ns, pos, quat = ns[order], pos[order], quat[order]
    keep = np.concatenate([[True], ns[1:] != ns[:-1]])
    return GroundTruth(ns[keep], pos[keep], quat[keep], int(np.count_nonzero(~keep)))


def _seconds(ns: IntArray) -> FloatArray:
    """Integer ns stamps in float seconds (as `bag_io.from_time`: whole seconds plus the
    nanoseconds, so each element's float does not depend on the others)."""
    sec, nsec = np.divmod(ns, 1_000_000_000)
    return np.asarray(sec.astype(float) + nsec.astype(float) * 1e-9, dtype=np.float64)


def read_ground_truth(path: str | Path) -> GroundTruth | None:
    """The bag's ``/ground_truth/odom`` (None without one); ReplayError on a corrupt bag."""
    p = Path(path)
    with open_bag(p) as reader:
        parts = list(_ground_truth_chunks(reader, p))
    if not parts:
        return None
    return _ground_truth(
        np.concatenate([a for a, _, _ in parts]),
        np.concatenate([b for _, b, _ in parts]),
        np.concatenate([c for _, _, c in parts]),
    )


def read_ground_truth_spilled(
    path: str | Path, directory: str | Path
) -> GroundTruth | SpilledGroundTruth | None:
    """`read_ground_truth` written to ``directory`` as it is decoded, a chunk at a time (as
    `GroundTruth.spill`; nothing per sample is held): the same floats. A ground truth out
    of stamp order or with a repeated stamp (to be sorted and thinned as a whole), or with
    fewer than two samples, is read whole instead and returned in memory."""
    p, d = Path(path), Path(directory)
    with open_bag(p) as reader:
        n = sum(int(c.msgcount) for c in reader.connections if c.topic == GROUND_TRUTH)
        if n < 2:
            return read_ground_truth(p)
        d.mkdir(parents=True, exist_ok=True)
        writers = [
            SpillWriter(d / f"ground_truth_{name}.npy", n, width)
            for name, width in (("stamps", None), ("positions", 3), ("quaternions", 4))
        ]
        row, last, ordered = 0, None, True
        chunks = _ground_truth_chunks(reader, p)
        try:
            for ns, pos, quat in chunks:
                ordered = row + len(ns) <= n and bool(np.all(np.diff(ns) > 0))
                ordered = ordered and (last is None or int(ns[0]) > last)
                if not ordered:
                    break
                last = int(ns[-1])
                for w, a in zip(writers, (_seconds(ns), pos, quat), strict=True):
                    w.write(row, a)
                row += len(ns)
        finally:
            chunks.close()
            spilled = [w.close() for w in writers]
    if not ordered or row != n:
        return read_ground_truth(p)
    return SpilledGroundTruth(spilled[0], spilled[1], spilled[2], duplicates=0)


def _ground_truth_chunks(
    reader: Any, p: Path
) -> Generator[tuple[IntArray, FloatArray, FloatArray]]:
    """The ``/ground_truth/odom`` of the open bag ``reader`` (at ``p``) decoded
    `chunk_size` messages at a time (stamps ns, positions, quaternions), in the bag's
    order; ReplayError on a corrupt bag."""
    conns = [c for c in reader.connections if c.topic == GROUND_TRUTH]
    if conns and conns[0].msgtype != bag_io.ODOMETRY:
        raise ReplayError(
            f"{p}: topic {GROUND_TRUTH} has type {conns[0].msgtype}, expected {bag_io.ODOMETRY}"
        )
    pending: list[bytes] = []
    step = chunk_size()
    try:
        for _, _, raw in reader.messages(connections=conns):
            pending.append(raw)
            if len(pending) >= step:  # decoded a chunk at a time: no raw message kept
                yield cdr.decode_odometry(pending)
                pending = []
        if pending:
            yield cdr.decode_odometry(pending)
    except (AnyReaderError, OSError) as exc:  # truncated or corrupt storage
        raise ReplayError(f"{p}: truncated or corrupt bag ({_line(exc)})") from None
    except cdr.CdrError as exc:
        raise ReplayError(f"{p}: {GROUND_TRUTH}: {exc}") from None
