"""Time stamps as integer nanoseconds: the one place that converts them (ROS-free).

Every stamp the core takes or returns is an ``int`` of nanoseconds since the epoch of its
clock (a ``builtin_interfaces/Time`` is ``sec * 10⁹ + nanosec``), so that an output carries
its input's stamp exactly; a float of seconds has ~240 ns steps at today's epoch. Durations
(Δt) are computed from integer differences and only then turned into float seconds.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

NS_PER_S = 1_000_000_000


def to_seconds(ns: int) -> float:
    """Integer nanoseconds (a stamp or a duration) to float seconds."""
    return int(ns) / NS_PER_S


def to_seconds_array(ns: ArrayLike) -> NDArray[np.float64]:
    """Integer nanoseconds (array) to float seconds."""
    return np.asarray(ns, dtype=np.int64).astype(np.float64) / NS_PER_S


def from_seconds(t: float) -> int:
    """Float seconds to the nearest integer nanosecond."""
    return round(float(t) * NS_PER_S)


def from_seconds_array(t: ArrayLike) -> NDArray[np.int64]:
    """Float seconds (array) to the nearest integer nanoseconds (int64)."""
    return np.rint(np.asarray(t, dtype=np.float64) * NS_PER_S).astype(np.int64)


def split(ns: int) -> tuple[int, int]:
    """(sec, nanosec) of a stamp, nanosec in [0, 10⁹) (the fields of a ROS Time)."""
    sec, nsec = divmod(int(ns), NS_PER_S)
    return sec, nsec


def join(sec: int, nanosec: int) -> int:
    """Integer nanoseconds of (sec, nanosec)."""
    return int(sec) * NS_PER_S + int(nanosec)


def join_array(sec: ArrayLike, nanosec: ArrayLike) -> NDArray[np.int64]:
    """Integer nanoseconds (int64) of arrays of sec and nanosec."""
    return np.asarray(sec, dtype=np.int64) * NS_PER_S + np.asarray(nanosec, dtype=np.int64)


def of_time(stamp: Any) -> int:
    """Integer nanoseconds of anything with ``sec`` and ``nanosec`` (rclpy or rosbags Time),
    or of a message with ``header.stamp``."""
    if hasattr(stamp, "header"):
        stamp = stamp.header.stamp
    return join(stamp.sec, stamp.nanosec)


def is_zero(stamp: Any) -> bool:
    """True for the unset stamp 0 s 0 ns (anything with ``sec`` and ``nanosec``)."""
    return int(stamp.sec) == 0 and int(stamp.nanosec) == 0
