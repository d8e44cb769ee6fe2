"""The input-message checks of the live node and of the bag replay: one implementation.

Each rule takes the fields of one message (scalars) or of many (arrays with a leading
message axis) and returns, per message, the code of the reason to drop it: ``0`` = usable,
else ``REASONS[code]`` is its name (an int8 array; 0-d for one message). `first` gives one
message's name or None, `names` the names ("" = usable), `count` the counts per name. Codes,
not strings, so that a bag of 10⁵–10⁶ messages is checked in milliseconds. The names are
the counters the localizer reports in ``/diagnostics`` (``dropped.<name>``) and replay in
``ReplayResult.dropped``. ROS-free: message constants are mirrored here.
"""

from __future__ import annotations

import enum
from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rail_localization.reasons import Reason

FloatVec = NDArray[np.float64]

Reasons = NDArray[np.int8]
BoolArray = NDArray[np.bool_]

USABLE = 0

# the input-message reasons (`rail_localization.reasons.Reason` slugs), by their old names
MISMATCHED_LENGTHS = Reason.JOINT_STATE_MISMATCHED_LENGTHS.value
MISSING_JOINT = Reason.JOINT_STATE_MISSING_JOINT.value
NON_FINITE = Reason.NON_FINITE.value
STAMP_BACKWARDS = Reason.STAMP_BACKWARDS.value
STAMP_JUMP = Reason.STAMP_JUMP.value
NAVSAT_NO_FIX = Reason.NAVSAT_NO_FIX.value
NAVSAT_STATUS_UNKNOWN = Reason.NAVSAT_STATUS_UNKNOWN.value
INITIALPOSE_WRONG_FRAME = Reason.INITIALPOSE_WRONG_FRAME.value
INITIALPOSE_BAD_QUATERNION = Reason.INITIALPOSE_BAD_QUATERNION.value
REASONS = (
    "",
    MISMATCHED_LENGTHS,
    MISSING_JOINT,
    NON_FINITE,
    STAMP_BACKWARDS,
    NAVSAT_NO_FIX,
    NAVSAT_STATUS_UNKNOWN,
    INITIALPOSE_WRONG_FRAME,
    INITIALPOSE_BAD_QUATERNION,
    STAMP_JUMP,
)
"""Reason names by code (0 = usable)."""
CODE = {name: np.int8(i) for i, name in enumerate(REASONS)}
_NAMES = np.array(REASONS)

# sensor_msgs/NavSatStatus and NavSatFix constants
STATUS_UNKNOWN = -2
STATUS_NO_FIX = -1
STATUS_FIX = 0
COVARIANCE_TYPE_UNKNOWN = 0
MIN_QUATERNION_NORM = 1e-6


def _pick(conditions: Sequence[ArrayLike], names: Sequence[str]) -> Reasons:
    """Per message the code of the first true condition's name, 0 where none is true."""
    conds = [np.asarray(c, dtype=bool) for c in conditions]
    codes = [CODE[n] for n in names]
    if all(c.ndim == 0 for c in conds):  # one message: skip np.select's overhead
        return np.array(
            next((k for c, k in zip(conds, codes, strict=True) if c), USABLE), dtype=np.int8
        )
    return np.select(np.broadcast_arrays(*conds), codes, default=USABLE).astype(np.int8)


def first(reasons: ArrayLike) -> str | None:
    """The reason name of a single message (a 0-d or size-1 result), None when usable."""
    return REASONS[int(np.asarray(reasons).reshape(()))] or None


def names(reasons: ArrayLike) -> NDArray[np.str_]:
    """Reason names per message, ``""`` where usable."""
    return _NAMES[np.asarray(reasons, dtype=np.intp)]


def count(reasons: ArrayLike) -> Counter[str]:
    """How many messages each reason drops (usable messages are not counted)."""
    n = np.bincount(np.asarray(reasons, dtype=np.intp).ravel(), minlength=len(REASONS))
    return Counter({REASONS[k]: int(v) for k, v in enumerate(n) if k and v})


def _all_finite(values: ArrayLike, width: int) -> BoolArray:
    """Per message: are all ``width`` values of the last axis finite (NaN/inf -> False)."""
    v = np.asarray(values, dtype=float)
    return np.all(np.isfinite(v.reshape(*v.shape[:-1], width)), axis=-1)


def joint_indices(names: Sequence[str], left: str, right: str) -> tuple[int, int] | None:
    """Positions of the ``left`` and ``right`` joints in a JointState's ``name``, or None."""
    if left in names and right in names:
        return list(names).index(left), list(names).index(right)
    return None


def joint_state_reasons(
    n_names: ArrayLike,
    n_positions: ArrayLike,
    found: ArrayLike,
    left: ArrayLike,
    right: ArrayLike,
) -> Reasons:
    """JointState checks, in order: as many positions as names, both wheel joints named
    (``found``, from `joint_indices`), finite wheel angles ``left``/``right`` (rad)."""
    return _pick(
        [
            np.asarray(n_names) != np.asarray(n_positions),
            ~np.asarray(found, dtype=bool),
            ~(np.isfinite(left) & np.isfinite(right)),
        ],
        [MISMATCHED_LENGTHS, MISSING_JOINT, NON_FINITE],
    )


class StampVerdict(enum.Enum):
    """What `StampGate.check` says of one message's stamp."""

    ACCEPT = "accept"  # in order on the current time base
    REJECT = "reject"  # an outlier (or held as a possible new time base): drop the message
    REBASE = "rebase"  # the Nth consistent message on a new time base: use it, re-baseline


class StampGate:
    """Order check of one encoder stream's stamps (int ns) that rejects an outlier, not the
    stream.

    A stamp is in order when it lies in ``[last, last + max_jump_ns]`` (``last`` = latest
    accepted stamp; equal stamps pass). Any other stamp (backwards, or jumping more than
    ``max_jump_ns`` ahead) is rejected and held as the start of a possible new time base;
    each further out-of-order stamp that is itself in order after the previous held one
    extends the candidate. On the ``rebase_after``-th consecutive such message the stream has
    moved (a driver restarted with another clock, an NTP step): that message is accepted with
    `StampVerdict.REBASE`, the base moves to it and `rebases` counts it. A message in order on
    the old base drops the candidate (the held ones were outliers: one JointState stamped an
    hour ahead costs one message, not an hour of data).
    """

    def __init__(self, *, max_jump_ns: int, rebase_after: int) -> None:
        if max_jump_ns <= 0 or rebase_after < 1:
            raise ValueError("StampGate needs max_jump_ns > 0 and rebase_after >= 1")
        self.max_jump_ns = int(max_jump_ns)
        self.rebase_after = int(rebase_after)
        self.last: int | None = None
        self.rebases = 0
        self.last_offset_ns = 0  # new - old base of the last re-baseline
        self._held: list[int] = []

    @property
    def held(self) -> int:
        """Messages held (rejected) so far as a candidate new time base."""
        return len(self._held)

    def check(self, stamp_ns: int) -> tuple[StampVerdict, str]:
        """Verdict on one stamp (int ns) and, for a rejection, its reason (`STAMP_BACKWARDS`
        or `STAMP_JUMP`; ``""`` otherwise)."""
        t = stamp_ns
        last = self.last
        if last is None or last <= t <= last + self.max_jump_ns:
            self.last = t
            if self._held:
                self._held.clear()
            return StampVerdict.ACCEPT, ""
        held = self._held
        if held and held[-1] <= t <= held[-1] + self.max_jump_ns:
            held.append(t)
        else:
            held[:] = [t]
        if len(held) >= self.rebase_after:
            self.last_offset_ns = t - last
            self.last = t
            held.clear()
            self.rebases += 1
            return StampVerdict.REBASE, ""
        return StampVerdict.REJECT, STAMP_BACKWARDS if t < last else STAMP_JUMP


def navsat_reasons(
    status: ArrayLike,
    latitude: ArrayLike,
    longitude: ArrayLike,
    altitude: ArrayLike,
    covariance_type: ArrayLike = COVARIANCE_TYPE_UNKNOWN,
    covariance: ArrayLike | None = None,
) -> Reasons:
    """NavSatFix checks, in order: a fix (status >= STATUS_FIX; STATUS_NO_FIX and anything
    below, e.g. STATUS_UNKNOWN, the message default, are told apart), finite lat/lon (deg) and
    altitude (m), and a finite ``covariance`` (9 values per message, m²) unless its type is
    COVARIANCE_TYPE_UNKNOWN."""
    st = np.asarray(status)
    finite = np.isfinite(latitude) & np.isfinite(longitude) & np.isfinite(altitude)
    if covariance is not None:
        known = np.asarray(covariance_type) != COVARIANCE_TYPE_UNKNOWN
        finite = finite & (~known | _all_finite(covariance, 9))
    return _pick(
        [st == STATUS_NO_FIX, st < STATUS_FIX, ~finite],
        [NAVSAT_NO_FIX, NAVSAT_STATUS_UNKNOWN, NON_FINITE],
    )


def frame_is(frame_id: ArrayLike, frame: str) -> BoolArray:
    """Per message: is ``frame_id`` exactly ``frame``."""
    return np.asarray(np.asarray(frame_id) == frame, dtype=bool)


def pose_with_covariance_arrays(msg: Any) -> tuple[FloatVec, FloatVec, FloatVec]:
    """(position (3,), quaternion xyzw (4,), covariance (36,)) of a PoseWithCovarianceStamped.

    Duck-typed: works on rclpy and rosbags messages alike (same field names).
    """
    pose = msg.pose
    p, q = pose.pose.position, pose.pose.orientation
    return (
        np.array([p.x, p.y, p.z], dtype=float),
        np.array([q.x, q.y, q.z, q.w], dtype=float),
        np.asarray(pose.covariance, dtype=float),
    )


def initial_pose_reasons(
    frame_id: ArrayLike,
    frame: str,
    position: ArrayLike,
    quaternion: ArrayLike,
    covariance: ArrayLike,
) -> Reasons:
    """PoseWithCovarianceStamped checks, in order: header frame empty or ``frame`` (the
    node's ``frame_id``, earth), finite position (m, (…, 3)), quaternion ((…, 4) xyzw) and
    covariance ((…, 36)), and a quaternion norm of at least `MIN_QUATERNION_NORM`."""
    q = np.asarray(quaternion, dtype=float)
    wrong = ~(frame_is(frame_id, "") | frame_is(frame_id, frame))
    finite = _all_finite(position, 3) & _all_finite(q, 4) & _all_finite(covariance, 36)
    with np.errstate(invalid="ignore", over="ignore"):
        small = ~(np.linalg.norm(q, axis=-1) >= MIN_QUATERNION_NORM)
    return _pick(
        [wrong, ~finite, small],
        [INITIALPOSE_WRONG_FRAME, NON_FINITE, INITIALPOSE_BAD_QUATERNION],
    )


def landmark_reasons(point: ArrayLike) -> Reasons:
    """PointStamped landmark check: a finite point (m, (…, 3))."""
    return _pick([~_all_finite(point, 3)], [NON_FINITE])


def landmark_in_earth(frame_id: ArrayLike, frame: str) -> BoolArray:
    """Routing of a landmark: True = an ECEF position (header frame is ``frame``, the node's
    ``frame_id``), False = a detection in ``base_link`` (any other frame; no tf2 here)."""
    return frame_is(frame_id, frame)
