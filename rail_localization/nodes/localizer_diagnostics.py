"""/diagnostics of the `localizer` node on one track: values, level, the encoder watchdog.

One `DiagnosticStatus` (`DIAGNOSTIC_NAME`) every ``diagnostics_period``: the pipeline's
counters, the node's message counters and drops, ``station`` and ``scale_warning``; the level
from the encoder watchdog, initialisation, end of model, drops and slip (README
"/diagnostics").
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from rail_localization import ros_conversions as rc
from rail_localization.nodes.localizer_base import DIAGNOSTIC_NAME, LocalizerBase

ENCODER_WARN_AFTER = 1.0  # s without a usable encoder message: /diagnostics WARN
ENCODER_ERROR_AFTER = 5.0  # s: ERROR
MAX_NAMES_SEEN = 16  # joint names remembered for "names seen" (diagnostics, log)
MAX_NAME_CHARS = 64  # of one joint name, in diagnostics and log lines


def _short(name: str) -> str:
    """A joint name as logged: at most MAX_NAME_CHARS characters."""
    return name if len(name) <= MAX_NAME_CHARS else name[: MAX_NAME_CHARS - 1] + "…"


def names_text(names: Sequence[str], limit: int = 8) -> str:
    """At most ``limit`` names (each shortened) and how many there are: bounded log text."""
    shown = ", ".join(repr(_short(n)) for n in list(names[:limit]))
    more = f", … ({len(names)} names)" if len(names) > limit else ""
    return f"[{shown}{more}]"


def _scalars(obj: Any) -> dict[str, Any]:
    """The scalar fields of a diagnostics object (dataclass, plain object or mapping)."""
    if obj is None:
        return {}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        items = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    elif isinstance(obj, dict):
        items = dict(obj)
    else:
        items = {k: v for k, v in vars(obj).items() if not k.startswith("_")}
    out: dict[str, Any] = {}
    for k, v in items.items():
        if isinstance(v, (bool, int, float, str, np.integer, np.floating)) or v is None:
            out[k] = "none" if v is None else v
        elif isinstance(v, dict):
            out.update({f"{k}.{kk}": vv for kk, vv in v.items()})
    return out


class DiagnosticsMixin(LocalizerBase):
    """/diagnostics, the encoder watchdog and the scale warning of single-track mode."""

    pipeline: Any  # pipeline.Pipeline
    _prev: Any  # the last published pose estimate, or None
    _started: float  # monotonic s at start-up
    _last_usable: dict[str, float]  # monotonic s of the last usable message per encoder key
    _encoder_subs: dict[str, Any]  # Subscription per encoder key
    _names_seen: dict[str, None]  # insertion-ordered, bounded set of joint names
    _encoder_alarm: str  # level of the last logged encoder alarm, "" = none
    _period_counts: tuple[int, int, int]  # encoder messages, rejected, published: last report
    _scale_warning: str | None  # last logged Pipeline.scale_warning()

    def _remember_names(self, names: Sequence[str]) -> None:
        """Keep a few joint names seen (bounded however many a message carries)."""
        for name in names[:MAX_NAMES_SEEN]:
            if len(self._names_seen) >= MAX_NAMES_SEEN:
                return
            self._names_seen.setdefault(_short(str(name)), None)

    def diagnostics_values(self) -> dict[str, Any]:
        """Everything /diagnostics reports: the pipeline's counters and the node's."""
        values: dict[str, Any] = {"initialised": bool(self.pipeline.initialised)}
        values.update(_scalars(getattr(self.pipeline, "diagnostics", None)))
        values.update(self.counts)
        values["dropped_messages"] = sum(self.dropped.values())
        values.update({f"dropped.{k}": v for k, v in sorted(self.dropped.items())})
        values.update(self._feature_values())
        return values

    def encoder_alarm(self, now: float | None = None) -> tuple[str, str] | None:
        """(level, text) when no usable encoder message arrived for ENCODER_WARN_AFTER s
        (WARN) or ENCODER_ERROR_AFTER s (ERROR) on some encoder topic, else None. ``now`` is
        monotonic s. The text names the topic, the expected type, the publishers seen on it
        and, for JointState, the configured joints against the names seen."""
        now = time.monotonic() if now is None else now
        since = {
            k: now - (t if math.isfinite(t) else self._started)
            for k, t in self._last_usable.items()
        }
        key = max(since, key=lambda k: since[k])
        if since[key] < ENCODER_WARN_AFTER:
            return None
        level = "ERROR" if since[key] >= ENCODER_ERROR_AFTER else "WARN"
        topic = self._encoder_subs[key].topic_name
        expected = "sensor_msgs/msg/JointState" if key == "joint_states" else "std_msgs/msg/Int32"
        types = sorted({i.topic_type for i in self.get_publishers_info_by_topic(topic)})
        pubs = f"publishers of {', '.join(types)}" if types else "no publisher"
        text = (
            f"no usable encoder message for {since[key]:.1f} s on {topic} (expected "
            f"{expected}; {pubs}"
        )
        if key == "joint_states":
            s = self.settings
            text += f"; joints configured {s.left_wheel_joint!r}, {s.right_wheel_joint!r}"
            if self._names_seen:
                text += f", names seen {names_text(list(self._names_seen))}"
        return level, text + ")"

    def publish_diagnostics(self) -> None:
        """Publish one DiagnosticArray on /diagnostics."""
        values = self.diagnostics_values()
        now = (
            self.counts["encoder_messages"],
            sum(self.dropped.values()),
            self.counts["published"],
        )
        d_enc, d_rej, d_pub = (a - b for a, b in zip(now, self._period_counts, strict=True))
        self._period_counts = now
        problems: list[tuple[str, str]] = []
        alarm = self.encoder_alarm()
        if alarm is not None:
            problems.append(alarm)
            if not self._encoder_alarm:
                self.get_logger().warning(alarm[1])
            self._encoder_alarm = alarm[0]
        elif self._encoder_alarm:
            self._encoder_alarm = ""
            self.get_logger().info("encoder messages arrive again")
        if not self.pipeline.initialised:
            problems.append(("WARN", "waiting for initialisation (fix or initialpose)"))
        elif d_enc > 0 and d_pub == 0:
            problems.append(("ERROR", "encoder messages arrive but none is usable"))
        elif self._prev is not None and self._prev.at_end:
            problems.append(("WARN", "at the end of the track model"))
        elif d_rej > 0:
            problems.append(("WARN", f"{d_rej} messages dropped in the last period"))
        elif self._prev is not None and self._prev.slip:
            problems.append(("WARN", "wheel slip"))
        level, message = "OK", "tracking"
        if problems:
            rank = {"OK": 0, "WARN": 1, "ERROR": 2}
            level = max((p[0] for p in problems), key=rank.__getitem__)
            message = "; ".join(p[1] for p in problems)
        values["encoder_alarm"] = alarm[1] if alarm is not None else "none"
        values["joint_names_seen"] = names_text(list(self._names_seen))
        self.pub_diag.publish(
            rc.diagnostics_msg(
                stamp=self.get_clock().now().nanoseconds * 1e-9,
                name=DIAGNOSTIC_NAME,
                level=level,
                message=message,
                values=values,
                hardware_id=self.get_name(),
            )
        )

    def _station_lines(self) -> list[str]:
        """Start-up line with the design station range (tracks with stationing only)."""
        track = self.track
        if not getattr(track, "has_stationing", False):
            return []
        first, last = (float(v) for v in track.station(np.array([0.0, track.length])))
        n_eq = len(getattr(track.stationing, "equations", ()) or ())
        return [
            f"stationing: station {first:.3f} m at s = 0 m to {last:.3f} m at s = "
            f"{track.length:.3f} m ({n_eq} station equation{'s' if n_eq != 1 else ''})"
        ]

    def _feature_values(self) -> dict[str, Any]:
        """/diagnostics keys of the single-track features: ``station`` (m, design station of
        the last published pose; tracks with stationing only) and ``scale_warning``."""
        out: dict[str, Any] = {}
        if getattr(self.track, "has_stationing", False):
            station: Any = "none"
            if self._prev is not None:
                # TrackRangeError (a ValueError): s outside the stationed range
                with contextlib.suppress(ValueError):
                    station = float(self.track.station(self._prev.s))
            out["station"] = station
        out["scale_warning"] = self._scale_warning or "none"
        return out

    def _check_scale(self) -> None:
        """Log `Pipeline.scale_warning()` when its text changes (and when it clears)."""
        warning = self.pipeline.scale_warning()
        if warning == self._scale_warning:
            return
        if warning is not None:
            self.get_logger().warning(warning)
        else:
            self.get_logger().info("encoder scale back within 1 % of the configured wheel radius")
        self._scale_warning = warning
