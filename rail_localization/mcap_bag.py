"""Bulk writer of rosbag2 MCAP bags from the published formats (no rosbags internals).

Writes ``<dir>/<dir name>.mcap`` after the MCAP specification (https://mcap.dev/spec: header,
``ros2msg`` schemas and ``cdr`` channels, zstd chunks with message indexes, a summary of
schemas, channels, statistics and chunk indexes, summary offsets and footer) and the rosbag2
``metadata.yaml`` (version 9) beside it. Chunks are built with numpy from fixed-size rows of
already serialised CDR messages (`McapBagWriter.write_columns`), which is what makes the
post-processor's output fast; single messages go through `McapBagWriter.write`. The message
definitions and type hashes come from rosbags' public typestore API (``generate_msgdef``,
``hash_rihs01``). CRC fields are written as 0 ("not computed"), as the specification allows.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

import numpy as np
import yaml
import zstandard
from numpy.typing import ArrayLike, NDArray

from rail_localization.errors import RailLocalizationError

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
OP_CHUNK, OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_STATISTICS = 0x06, 0x07, 0x08, 0x0B
OP_SUMMARY_OFFSET, OP_DATA_END = 0x0E, 0x0F
CHUNK_BYTES = 1 << 20  # uncompressed records per chunk (as rosbags and the mcap library)
ZSTD_LEVEL = -1  # zstd fast mode: 0.17 s for the 185 MB of a 10-minute run (level 1: 0.28 s), 7x

_MSG_HEADER = np.dtype(
    [("op", "u1"), ("len", "<u8"), ("cid", "<u2"), ("seq", "<u4"), ("log", "<u8"), ("pub", "<u8")]
)


class McapBagError(RailLocalizationError):
    """An MCAP bag cannot be written (unknown topic, stamps out of order, bad rows)."""


def _str(s: str) -> bytes:
    b = s.encode()
    return struct.pack("<I", len(b)) + b


def _record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


@dataclass
class _Channel:
    cid: int
    topic: str
    msgtype: str
    count: int = 0


class McapBagWriter:
    """Context manager writing a rosbag2 (MCAP storage, zstd chunks) into directory ``path``.

    ``path`` must not exist (the caller writes into a temporary directory and renames it).
    ``typestore``: a rosbags typestore (message definitions, RIHS01 hashes). The messages of
    one call are in non-decreasing receive time (ns); separate calls may overlap in time
    (each call makes its own chunks, each sorted, and MCAP readers merge the chunks by time
    through the chunk index, as rosbags' reader and ``ros2 bag play`` do).
    """

    def __init__(self, path: str | Path, typestore: Any) -> None:
        self.path = Path(path)
        self.typestore = typestore
        self._fh: BinaryIO | None = None
        self._channels: dict[str, _Channel] = {}
        self._schemas: dict[str, int] = {}
        self._summary_records: list[bytes] = []  # schemas then channels, repeated in the summary
        self._chunk_index: list[bytes] = []
        self._start: int | None = None
        self._end = 0
        self._zstd = zstandard.ZstdCompressor(level=ZSTD_LEVEL)

    def __enter__(self) -> McapBagWriter:
        if self.path.exists():
            raise McapBagError(f"{self.path} exists already")
        self.path.mkdir(parents=True)
        self._fh = (self.path / f"{self.path.name}.mcap").open("wb")
        self._fh.write(MAGIC + _record(OP_HEADER, _str("ros2") + _str("rail_localization")))
        return self

    # ------------------------------------------------------------ declarations

    def add_topic(self, topic: str, msgtype: str) -> None:
        """Declare ``topic`` with ``msgtype`` (e.g. ``nav_msgs/msg/Odometry``), CDR encoded."""
        fh = self._open()
        if topic in self._channels:
            raise McapBagError(f"topic {topic} added twice")
        if msgtype not in self.typestore.types:
            raise McapBagError(f"unknown message type {msgtype!r}")
        sid = self._schemas.get(msgtype)
        records = []
        if sid is None:
            sid = self._schemas[msgtype] = len(self._schemas) + 1
            text, _ = self.typestore.generate_msgdef(msgtype, ros_version=2)
            data = text.encode()
            body = struct.pack("<H", sid) + _str(msgtype) + _str("ros2msg")
            records.append(_record(OP_SCHEMA, body + struct.pack("<I", len(data)) + data))
        cid = len(self._channels) + 1
        meta = _str("offered_qos_profiles") + _str("")
        body = (
            struct.pack("<HH", cid, sid)
            + _str(topic)
            + _str("cdr")
            + struct.pack("<I", len(meta))
            + meta
        )
        records.append(_record(OP_CHANNEL, body))
        for r in records:
            fh.write(r)
        self._summary_records += records
        self._channels[topic] = _Channel(cid, topic, msgtype)

    # ------------------------------------------------------------ messages

    def write(self, topic: str, t_ns: int, data: bytes) -> None:
        """One serialised CDR message (with its encapsulation header) at receive time ``t_ns``."""
        row = np.frombuffer(bytes(data), dtype=np.uint8)[None, :]
        self.write_columns([topic], np.array([int(t_ns)], dtype=np.int64), [row])

    def write_raw(self, topic: str, t_ns: int, data: bytes) -> None:
        """`write` under the name `bag_io.BagWriter` uses (for `map_messages`)."""
        self.write(topic, t_ns, data)

    def write_raw_columns(
        self, topics: Sequence[str], t_ns: ArrayLike, rows: Sequence[ArrayLike]
    ) -> None:
        """`write_columns` under the name `bag_io.BagWriter` uses (for `map_messages`)."""
        self.write_columns(topics, t_ns, rows)

    def write_columns(
        self, topics: Sequence[str], t_ns: ArrayLike, rows: Sequence[ArrayLike]
    ) -> None:
        """Many messages at once: at each receive time ``t_ns[i]`` (ns, non-decreasing),
        ``rows[k][i]`` on ``topics[k]`` for every k; ``rows[k]`` is (N, L_k) uint8 CDR bytes."""
        self._open()
        chans = []
        for topic in topics:
            if topic not in self._channels:
                raise McapBagError(f"topic {topic} was not added")
            chans.append(self._channels[topic])
        t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
        n = len(t)
        mats = [np.ascontiguousarray(np.asarray(r, dtype=np.uint8).reshape(n, -1)) for r in rows]
        if n == 0 or not chans:
            return
        if int(t.min()) < 0 or bool(np.any(t[1:] < t[:-1])):
            raise McapBagError("message receive times must be non-negative and non-decreasing")
        rec_len = [_MSG_HEADER.itemsize + m.shape[1] for m in mats]
        row_len = sum(rec_len)
        per_chunk = max(1, CHUNK_BYTES // row_len)
        for a in range(0, n, per_chunk):
            self._chunk(chans, t[a : a + per_chunk], [m[a : a + per_chunk] for m in mats], rec_len)
        for c in chans:
            c.count += n
        self._start = int(t[0]) if self._start is None else min(self._start, int(t[0]))
        self._end = max(self._end, int(t[-1]))

    def _chunk(
        self,
        chans: list[_Channel],
        ts: NDArray[np.int64],
        mats: list[NDArray[np.uint8]],
        rec_len: list[int],
    ) -> None:
        fh = self._open()
        m = len(ts)
        row_len = sum(rec_len)
        buf = np.empty((m, row_len), dtype=np.uint8)
        col = 0
        offsets = []
        for c, mat, length in zip(chans, mats, rec_len, strict=True):
            head = np.zeros(m, dtype=_MSG_HEADER)
            head["op"], head["len"], head["cid"] = OP_MESSAGE, length - 9, c.cid
            head["seq"] = (c.count + np.arange(m)) % 2**32
            head["log"] = head["pub"] = ts
            buf[:, col : col + _MSG_HEADER.itemsize] = head.view(np.uint8).reshape(m, -1)
            buf[:, col + _MSG_HEADER.itemsize : col + length] = mat
            offsets.append(col + np.arange(m, dtype=np.uint64) * row_len)
            col += length
        raw = buf.tobytes() if len(buf) * row_len < 4096 else memoryview(buf.data).cast("B")
        packed = self._zstd.compress(raw)
        start, end = int(ts[0]), int(ts[-1])
        body = struct.pack("<QQQI", start, end, len(raw), 0) + _str("zstd")
        body += struct.pack("<Q", len(packed))
        chunk_start = fh.tell()
        fh.write(struct.pack("<BQ", OP_CHUNK, len(body) + len(packed)) + body)
        fh.write(packed)
        chunk_end = fh.tell()
        index_offsets = []
        for c, off in zip(chans, offsets, strict=True):
            entries = np.empty((m, 2), dtype="<u8")
            entries[:, 0] = ts
            entries[:, 1] = off
            index_offsets.append((c.cid, fh.tell()))
            rec = struct.pack("<HI", c.cid, 16 * m) + entries.tobytes()
            fh.write(_record(OP_MESSAGE_INDEX, rec))
        offs = b"".join(struct.pack("<HQ", cid, o) for cid, o in index_offsets)
        idx = struct.pack("<QQQQ", start, end, chunk_start, chunk_end - chunk_start)
        idx += struct.pack("<I", len(offs)) + offs
        idx += struct.pack("<Q", fh.tell() - chunk_end) + _str("zstd")
        idx += struct.pack("<QQ", len(packed), len(raw))
        self._chunk_index.append(_record(OP_CHUNK_INDEX, idx))

    # ------------------------------------------------------------ closing

    def _open(self) -> BinaryIO:
        if self._fh is None:
            raise McapBagError("McapBagWriter is not open (use it as a context manager)")
        return self._fh

    def _close_file(self) -> None:
        fh = self._open()
        fh.write(_record(OP_DATA_END, struct.pack("<I", 0)))
        summary_start = fh.tell()
        groups: list[tuple[int, int, int]] = []

        def group(op: int, records: list[bytes]) -> None:
            if records:
                at = fh.tell()
                for r in records:
                    fh.write(r)
                groups.append((op, at, fh.tell() - at))

        group(OP_SCHEMA, [r for r in self._summary_records if r[0] == OP_SCHEMA])
        group(OP_CHANNEL, [r for r in self._summary_records if r[0] == OP_CHANNEL])
        counts = b"".join(struct.pack("<HQ", c.cid, c.count) for c in self._channels.values())
        stats = struct.pack(
            "<QHIIIIQQ",
            sum(c.count for c in self._channels.values()),
            len(self._schemas),
            len(self._channels),
            0,
            0,
            len(self._chunk_index),
            self._start or 0,
            self._end,
        )
        group(
            OP_STATISTICS, [_record(OP_STATISTICS, stats + struct.pack("<I", len(counts)) + counts)]
        )
        group(OP_CHUNK_INDEX, self._chunk_index)
        offset_start = fh.tell()
        for op, at, length in groups:
            fh.write(_record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", op, at, length)))
        fh.write(_record(OP_FOOTER, struct.pack("<QQI", summary_start, offset_start, 0)))
        fh.write(MAGIC)
        fh.close()
        self._fh = None

    def _metadata(self) -> dict[str, Any]:
        start = self._start or 0
        duration = max(0, self._end - start)
        total = sum(c.count for c in self._channels.values())
        name = f"{self.path.name}.mcap"
        return {
            "rosbag2_bagfile_information": {
                "version": 9,
                "storage_identifier": "mcap",
                "relative_file_paths": [name],
                "duration": {"nanoseconds": duration},
                "starting_time": {"nanoseconds_since_epoch": start},
                "message_count": total,
                "topics_with_message_count": [
                    {
                        "topic_metadata": {
                            "name": c.topic,
                            "type": c.msgtype,
                            "serialization_format": "cdr",
                            "offered_qos_profiles": [],
                            "type_description_hash": self.typestore.hash_rihs01(c.msgtype),
                        },
                        "message_count": c.count,
                    }
                    for c in self._channels.values()
                ],
                "compression_format": "",
                "compression_mode": "",
                "files": [
                    {
                        "path": name,
                        "starting_time": {"nanoseconds_since_epoch": start},
                        "duration": {"nanoseconds": duration},
                        "message_count": total,
                    }
                ],
                "custom_data": None,
                "ros_distro": "jazzy",
            }
        }

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._fh is None:
            return
        if exc_type is not None:  # the caller removes the temporary directory
            self._fh.close()
            self._fh = None
            return
        self._close_file()
        text = yaml.safe_dump(self._metadata(), default_flow_style=False, sort_keys=False)
        (self.path / "metadata.yaml").write_text(text, encoding="utf8")
