"""One vocabulary of why an input message or a fix is not used (ROS-free).

Every rejection the input checks (:mod:`rail_localization.inputs`), the pipeline and the
filter give is a :class:`Reason`; its value is the slug the localizer reports on
``/diagnostics`` (``dropped.<slug>``, ``fix_rejections.<slug>``) and replay counts in
``ReplayResult.dropped``. A reason *text* is ``"<slug>: <detail>"`` (or the bare slug):
:func:`text` builds one, :func:`slug` gives a text's slug back.
"""

from __future__ import annotations

import enum
import re


class Reason(enum.StrEnum):
    """Reason codes; the value is the slug."""

    # input messages (inputs.py; the codes of its int8 tables)
    JOINT_STATE_MISMATCHED_LENGTHS = "joint_state_mismatched_lengths"
    JOINT_STATE_MISSING_JOINT = "joint_state_missing_joint"
    NON_FINITE = "non_finite"
    STAMP_BACKWARDS = "stamp_backwards"
    NAVSAT_NO_FIX = "navsat_no_fix"
    NAVSAT_STATUS_UNKNOWN = "navsat_status_unknown"
    INITIALPOSE_WRONG_FRAME = "initialpose_wrong_frame"
    INITIALPOSE_BAD_QUATERNION = "initialpose_bad_quaternion"
    STAMP_JUMP = "stamp_jump"  # an encoder stamp far ahead of its stream
    UNKNOWN_WHEEL = "unknown_wheel"
    # fixes and initial poses (pipeline.py, fusion.py)
    ACCEPTED = "accepted"
    INITIALISED = "initialised"  # the fix initialised s
    NOT_INITIALISED = "not_initialised"
    NO_SURVEYED_LANDMARKS = "no_surveyed_landmarks"
    NO_LANDMARK_NEAR = "no_landmark_near"
    FAR_FROM_TRACK = "far_from_track"
    GATED = "gated"  # innovation beyond the χ² gate
    INVALID_FIX = "invalid_fix"
    INVALID_GNSS_STATUS = "invalid_gnss_status"
    INVALID_GNSS_FIX = "invalid_gnss_fix"
    FUSION_DISABLED = "fusion_disabled"  # fuse=False: the fix passed the gate, not applied
    INITIALPOSE_FAR_FROM_TRACK = "initialpose_far_from_track"


def text(reason: Reason, detail: str = "") -> str:
    """A reason text: ``"<slug>: <detail>"``, or the bare slug without detail."""
    return f"{reason.value}: {detail}" if detail else reason.value


_KNOWN = frozenset(r.value for r in Reason)


def slug(reason_text: str) -> str:
    """The slug of a reason text (:func:`text`); of any other text (an exception message),
    its head before ``:`` or ``(`` in lower-case words without numbers ("rejected" when none),
    at most 40 characters."""
    head = reason_text.split(":", 1)[0].strip()
    if head in _KNOWN:
        return head
    head = re.split(r"[:(]", reason_text, maxsplit=1)[0]
    head = re.sub(r"[-+]?\d[\d.e+-]*", " ", head.lower())
    return "_".join(re.findall(r"[a-z]+", head))[:40] or "rejected"
