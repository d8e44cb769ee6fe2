"""Fast CDR codec of the message types the post-processor reads and writes (numpy, no rclpy).

Decoding: ``sensor_msgs/JointState``, ``std_msgs/Int32`` and ``nav_msgs/Odometry`` streams are
read straight from the bytes of messages laid out as the first one (checked against rosbags'
own deserialisation of it); any other message is deserialised by rosbags. Encoding: rows of
``nav_msgs/Odometry`` (`OdometryEncoder`) and one ``nav_msgs/Path`` (`path_bytes`) filled into
the byte layout rosbags gives probe messages, so the bytes are exactly ``serialize_cdr``'s.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from rosbags.serde import SerdeError

from rail_localization import bag_io, inputs
from rail_localization.errors import RailLocalizationError

if TYPE_CHECKING:
    from rail_localization.methods import MethodTrajectory

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


class CdrError(RailLocalizationError):
    """A message cannot be decoded or encoded (corrupt bytes, unexpected layout)."""


def deserialize(data: bytes, msgtype: str) -> Any:
    """rosbags' CDR deserialisation; CdrError (one line) where rosbags calls it corrupt."""
    try:
        return bag_io.TYPESTORE.deserialize_cdr(data, msgtype)
    except SerdeError as exc:
        text = " ".join(str(exc).split()) or type(exc).__name__
        raise CdrError(f"corrupt {msgtype} message ({text})") from None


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
            self.n_names, self.n_positions, self.found, self.left, self.right
        )

    @property
    def reason(self) -> NDArray[np.str_]:
        """The drop reason names per message ('' = usable)."""
        return inputs.names(self.reason_codes)


def decode_joint_states(raws: Sequence[bytes], left_joint: str, right_joint: str) -> JointStates:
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
        msg = deserialize(first, bag_io.JOINT_STATE)
        names = tuple(msg.name)
        ij0 = inputs.joint_indices(names, left_joint, right_joint)
        if first[:4] == _LE and ij0 is not None:
            off, count = _joint_state_layout(first)
            il, ir = ij0
            pos = (
                np.frombuffer(first, dtype="<f8", count=count, offset=off)
                if (off + 8 * count <= len(first))
                else None
            )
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
        m = deserialize(raws[int(i)], bag_io.JOINT_STATE)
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
        out[i] = int(deserialize(raws[int(i)], bag_io.INT32).data)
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
        msg = deserialize(first, bag_io.ODOMETRY)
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
        m = deserialize(raws[int(i)], bag_io.ODOMETRY)
        p, q = m.pose.pose.position, m.pose.pose.orientation
        ns[i] = bag_io.time_ns(m)
        pose[i] = (p.x, p.y, p.z, q.x, q.y, q.z, q.w)
    return ns, pose[:, :3].copy(), pose[:, 3:].copy()


class OdometryEncoder:
    """Vectorised CDR encoding of ``nav_msgs/Odometry`` for fixed frame ids.

    The layout (stamp, two strings, then 85 contiguous float64: pose, pose covariance,
    twist, twist covariance) is read off a rosbags-serialised probe message, so the bytes
    are exactly ``TYPESTORE.serialize_cdr``'s; `encode_trajectory` fills many at once.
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
            raise CdrError("nav_msgs/Odometry CDR layout not as expected")
        self.offset = off

    def encode_trajectory(self, m: MethodTrajectory) -> NDArray[np.uint8]:
        """(N, L) message bytes of a trajectory: pose, pose covariance (zero without one), body-x
        speed; the twist covariance is zero. Stamps are the trajectory's exact ns."""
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


def _path_msg(
    frame: str, stamps_ns: IntArray, positions: FloatArray, quaternions: FloatArray, stamp_ns: int
) -> Any:
    msg = bag_io.path_msg(
        stamp=0.0,
        frame_id=frame,
        stamps=np.zeros(len(stamps_ns)),
        positions=positions,
        quaternions=quaternions,
    )
    msg.header.stamp = bag_io.time_from_ns(stamp_ns)
    for t, pose in zip(stamps_ns.tolist(), msg.poses, strict=True):
        pose.header.stamp = bag_io.time_from_ns(t)
    return msg


def path_bytes(
    frame: str,
    stamps_ns: IntArray,
    positions: FloatArray,
    quaternions: FloatArray,
    *,
    stamp_ns: int,
) -> bytes:
    """CDR of a ``nav_msgs/Path`` (header stamp ``stamp_ns``, one PoseStamped per row, all in
    ``frame``). The poses are filled into the byte layout rosbags gives a 1-, 2- and 3-pose
    probe (a constant stride); any other layout is serialised by rosbags message by message."""
    n = len(stamps_ns)
    probes = [
        bytes(
            bag_io.TYPESTORE.serialize_cdr(
                _path_msg(frame, np.zeros(k, np.int64), np.ones((k, 3)), np.ones((k, 4)), 0),
                bag_io.PATH,
            )
        )
        for k in (1, 2, 3)
    ]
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
