"""A bag turned into pipeline calls: the offline replay of a rosbag2 (no rclpy).

`replay_bag` reads a bag (`bag_reader.read_raw`), decodes the encoder stream with the fast
CDR codec (`cdr`), applies the live node's message checks and feeds the messages in the
bag's order to a recording ``Pipeline`` with the calls the live node makes.
Offline it does better than live where that is safe, and says so: encoder messages out of
stamp order within `REORDER_WINDOW_NS` are put back in order, exact duplicates are dropped,
and every dropped or repaired message is counted in `ReplayResult.report`.
`replay_checked` checks the wheel radius against the fixes themselves (`wheel_check`).

The other names here (decoders, `RawBag`, the methods, the writers, `process_bag`) are
re-exported from `cdr`, `bag_reader`, `methods`, `outputs` and `offline` for existing callers.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rail_localization import adapter, bag_io, inputs, smoothing
from rail_localization.bag_reader import (  # noqa: F401  (re-exported)
    ENCODER_TOPICS,
    GROUND_TRUTH,
    IMU,
    INPUT_TYPES,
    POSE_COV,
    GroundTruth,
    RawBag,
    ReplayError,
    _line,
    bag_name,
    check_topics,
    chunk_size,
    open_bag,
    read_encoders,
    read_ground_truth,
    read_raw,
)
from rail_localization.cdr import (  # noqa: F401  (re-exported)
    CdrError,
    JointStates,
    OdometryEncoder,
    _path_msg,
    decode_int32,
    decode_joint_states,
    decode_odometry,
    deserialize,
    path_bytes,
)
from rail_localization.errors import RailLocalizationError
from rail_localization.pipeline import Pipeline, PipelineConfig, Recording
from rail_localization.track import TrackModel
from rail_localization.wheel_check import (  # noqa: F401  (re-exported)
    RERUN_REJECTED,
    SCALE_MIN_BASE_M,
    SCALE_SEARCH,
    SCALE_WARN,
    ScaleEstimate,
    associate_detections,
    body_detections,
    estimate_encoder_scale,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

REORDER_WINDOW_NS = 10_000_000_000  # encoder messages up to 10 s out of order are reordered
TICKS_GAP_S = 0.1  # one wheel counter starting later / stopping earlier than the other: warn


class _Feeder:
    """The bag's fix, landmark, initial-pose and IMU messages (rosbags messages) → pipeline
    calls through `adapter`, exactly as the live node makes them, and the counts of dropped
    messages."""

    def __init__(self, pipeline: Pipeline, settings: Any) -> None:
        self.p = pipeline
        self.s = settings
        self.dropped: Counter[str] = Counter()

    def _apply(self, decision: adapter.Rejected | adapter.Call) -> Any:
        if isinstance(decision, adapter.Rejected):
            self.dropped[decision.reason] += 1
            return None
        try:
            return adapter.apply(self.p, decision)
        except RailLocalizationError:  # the pipeline refused the message
            self.dropped[decision.refused] += 1
        return None

    def landmark(self, msg: Any, t_ns: int) -> None:
        stamp = adapter.stamp_ns(msg, t_ns)
        self._apply(adapter.landmark(msg, stamp, frame_id=self.s.frame_id))

    def navsat(self, msg: Any, t_ns: int) -> None:
        self._apply(adapter.navsat(msg, adapter.stamp_ns(msg, t_ns)))

    def initial_pose(self, msg: Any, t_ns: int) -> None:
        stamp = adapter.stamp_ns(msg, t_ns)
        self._apply(adapter.initial_pose(msg, stamp, frame_id=self.s.frame_id))

    def imu(self, msg: Any, t_ns: int) -> None:
        if self._apply(adapter.imu(msg, adapter.stamp_ns(msg, t_ns))) is None:
            rejection = self.p.take_rejection()  # e.g. a non-finite rate, counted as live
            if rejection is not None:
                self.dropped[rejection[0]] += 1


@dataclass
class ReplayResult:
    """What one bag gave: the pipeline's recording, its live outputs and the diagnostics."""

    bag: Path
    recording: Recording
    stamps_ns: NDArray[np.int64]  # (N,) encoder stamp of each increment, exact ns
    filtered_s: FloatArray  # (N,) live filter s, m
    filtered_sigma: FloatArray  # (N,) m
    filtered_speed: FloatArray  # (N,) m/s
    messages: int
    encoder_messages: int
    dropped: Counter[str] = field(default_factory=Counter)
    repaired: Counter[str] = field(default_factory=Counter)  # "reordered", "duplicate"
    fix_rejections: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    pipeline: Pipeline | None = None
    applied_scale: float = 1.0  # encoder scale the replay applied to the wheel radii

    def report(self) -> dict[str, Any]:
        """The diagnostics of the replay (summary.json key "replay")."""
        fixes = [f for f in self.recording.fixes if f.source != "initialpose"]
        return {
            "messages": int(self.messages),
            "encoder_messages": int(self.encoder_messages),
            "poses": len(self.stamps_ns),
            "dropped_messages": {k: int(v) for k, v in sorted(self.dropped.items())},
            "repaired_messages": {k: int(v) for k, v in sorted(self.repaired.items())},
            "fixes_offered": len(fixes),
            "fixes_accepted": sum(1 for f in fixes if f.accepted),
            "fixes_rejected": {k: int(v) for k, v in sorted(self.fix_rejections.items())},
            "encoder_scale_applied": float(self.applied_scale),
            "warnings": list(self.warnings),
        }


def _count(counter: Counter[str], reason: str, mask: NDArray[np.bool_]) -> None:
    n = int(np.count_nonzero(mask))
    if n:
        counter[reason] += n


def in_stamp_order(
    ns: IntArray, *, window_ns: int = REORDER_WINDOW_NS
) -> tuple[IntArray, int, int]:
    """The messages to feed, in stamp order: indices into ``ns`` (stamps in arrival order),
    the count of reordered messages, and of dropped ones (always 0: see below).

    The stream is cut where consecutive stamps differ by more than ``window_ns``; within each
    piece the messages are sorted by stamp (stable), so a block of reversed stamps is put back
    in order, and the pieces keep their arrival order. A stamp outlier or a new time base (a
    driver restarting with another clock) is therefore left to the pipeline's stamp gate, as
    live: it drops the outlier and re-baselines on a new time base. ``window_ns`` 0: arrival
    order unchanged.
    """
    n = len(ns)
    if n == 0 or window_ns <= 0:
        return np.arange(n, dtype=np.int64), 0, 0
    piece = np.concatenate([[0], np.cumsum(np.abs(np.diff(ns)) > window_ns)])
    order = np.lexsort((ns, piece))  # stable: by piece (arrival), then by stamp
    return order, int(np.count_nonzero(order != np.arange(n))), 0


def _drop_duplicates(order: IntArray, ns: IntArray, *values: FloatArray | IntArray) -> IntArray:
    """``order`` (stamp-sorted indices) without messages equal in stamp and values to the
    message before them."""
    if len(order) < 2:
        return order
    dup = ns[order[1:]] == ns[order[:-1]]
    for v in values:
        a, b = v[order[1:]], v[order[:-1]]
        dup &= (a == b) | (np.isnan(a) & np.isnan(b)) if a.dtype.kind == "f" else a == b
    return order[np.concatenate([[True], ~dup])]


def replay_bag(
    path: str | Path,
    track: TrackModel,
    settings: Any,
    *,
    progress: bool = False,
    position: int = 0,
    raw: RawBag | None = None,
    chunk: int | None = None,
) -> ReplayResult:
    """Replay ``path`` through ``Pipeline(track, settings.pipeline, record=True)``.

    ``settings`` is a `params.NodeSettings`. Initialises from ``initial_track_distance``
    when set, else waits for ``/fix`` or ``/initialpose`` as the live node does. Raises
    ReplayError (unreadable, truncated, corrupt message, no encoder topic, wrong types, wheel
    joints not in the JointStates, never initialised). ``raw``: the bag already read by
    `read_raw`. The ground truth is not read here (`bag_reader.read_ground_truth`).
    ``chunk``: messages handled at a time (`chunk_size`; the result does not depend on it).
    """
    p = Path(path)
    if raw is None:
        raw = read_encoders(p, settings, progress=progress, position=position, chunk=chunk)
    config: PipelineConfig = settings.pipeline
    pipeline = Pipeline(track, config, record=True)
    if settings.initial_track_distance is not None:
        pipeline.initialise(s=settings.initial_track_distance)
    feed = _Feeder(pipeline, settings)
    repaired: Counter[str] = Counter()
    warnings: list[str] = []
    try:
        calls, encoder_messages = _encoder_calls(
            raw, settings, feed, repaired, warnings, window_ns=REORDER_WINDOW_NS
        )
        others = _other_events(raw, feed)
    except CdrError as exc:
        raise ReplayError(f"{p}: {exc}") from None
    samples = _run(pipeline, feed, raw, calls, others, chunk=chunk)
    if encoder_messages == 0:
        names = ", ".join(sorted(ENCODER_TOPICS[settings.encoder_input]))
        raise ReplayError(f"{p}: the encoder topic(s) {names} are empty")
    if len(calls) == 0:
        reasons = ", ".join(f"{k} {v}" for k, v in sorted(feed.dropped.items()))
        raise ReplayError(f"{p}: no usable encoder message ({reasons})")
    if pipeline.recording is None or not samples:
        raise ReplayError(
            f"{p}: the pipeline was never initialised (no initial_track_distance, and no "
            "usable /fix or /initialpose before the encoder data ended)"
        )
    rec = pipeline.recording.freeze()
    pipeline.recording = rec  # the replay is over: its per-sample Python lists are freed
    if repaired["reordered"]:
        warnings.append(f"{repaired['reordered']} encoder messages put back in stamp order")
    if repaired["duplicate"]:
        warnings.append(f"{repaired['duplicate']} exact duplicates dropped")
    for reason, n in sorted(feed.dropped.items()):
        warnings.append(f"{n} messages dropped: {reason}")
    rejected = dict(pipeline.diagnostics.fix_rejections)
    if rejected:
        why = ", ".join(f"{v} {k}" for k, v in sorted(rejected.items()))
        warnings.append(f"{sum(rejected.values())} fixes rejected ({why})")
    return ReplayResult(
        bag=p,
        recording=rec,
        stamps_ns=np.asarray(rec.stamps_ns, dtype=np.int64),  # the encoder stamps, exact
        filtered_s=samples.s,
        filtered_sigma=np.sqrt(samples.variance),
        filtered_speed=samples.speed,
        messages=len(raw.order_code),
        encoder_messages=encoder_messages,
        dropped=feed.dropped,
        repaired=repaired,
        fix_rejections=rejected,
        warnings=warnings,
        pipeline=pipeline,
    )


@dataclass
class _Calls:
    """The encoder calls to make, in read order: position in the bag's order and the
    arguments as columns (turned into Python values chunk by chunk when called)."""

    order: IntArray  # (K,) positions in RawBag order
    fn: Callable[..., Any]
    columns: tuple[NDArray[Any], ...]  # (K,) each: the call's positional arguments
    labels: tuple[str, ...] | None = None  # column 1 holds indices into these (wheel names)

    def __len__(self) -> int:
        return len(self.order)

    def args(self, a: int, b: int) -> list[tuple[Any, ...]]:
        """The argument tuples of calls ``a:b``."""
        cols = [c[a:b].tolist() for c in self.columns]
        if self.labels is not None:
            cols[1] = [self.labels[i] for i in cols[1]]
        return list(zip(*cols, strict=True))


def _check_joints(raws: list[bytes], settings: Any, js: JointStates) -> None:
    """ReplayError naming the missing wheel joint when no JointState names both."""
    if len(js.found) == 0 or js.found.any():
        return
    seen: list[str] = []
    for data in raws[:50]:
        for name in deserialize(data, bag_io.JOINT_STATE).name:
            if name not in seen:
                seen.append(name)
    missing = [j for j in (settings.left_wheel_joint, settings.right_wheel_joint) if j not in seen]
    shown = ", ".join(seen[:20]) + (", ..." if len(seen) > 20 else "") if seen else "none"
    raise ReplayError(
        f"joint {missing[0] if missing else settings.left_wheel_joint} not in /joint_states; "
        f"names seen: {shown} (parameters left_wheel_joint, right_wheel_joint)"
    )


def _encoder_calls(
    raw: RawBag,
    settings: Any,
    feed: _Feeder,
    repaired: Counter[str] | None = None,
    warnings: list[str] | None = None,
    *,
    window_ns: int = 0,
) -> tuple[_Calls, int]:
    """Decode the encoder stream, apply the live node's message checks (vectorised), reorder
    within ``window_ns`` (0: keep the bag's order; the pipeline's stamp gate then treats what
    goes back as live) and drop exact duplicates; returns the calls (stamps int ns) and the
    number of encoder messages."""
    drop = feed.dropped
    repaired = Counter() if repaired is None else repaired
    warnings = [] if warnings is None else warnings
    if settings.encoder_input == "joint_state":
        k = raw.topic("/joint_states")
        assert k is not None
        joints = (settings.left_wheel_joint, settings.right_wheel_joint)
        if k in raw.decoded:  # decoded while reading (`read_encoders`)
            if raw.joints != joints:
                raise ValueError(f"{raw.path}: read for joints {raw.joints}, not {joints}")
            js = raw.decoded[k]
        else:
            js = decode_joint_states(raw.raws[k], *joints)
        _check_joints(raw.raws[k], settings, js)
        n = len(js.sec)
        t_ns = np.asarray(raw.times[k], dtype=np.int64)
        reason = js.reason_codes
        drop.update(inputs.count(reason))
        ok = np.flatnonzero(reason == inputs.USABLE)
        has = (js.sec != 0) | (js.nsec != 0)
        ns_all = np.where(has, js.sec * 1_000_000_000 + js.nsec, t_ns)
        order, reordered, late = in_stamp_order(ns_all[ok], window_ns=window_ns)
        idx = _drop_duplicates(ok[order], ns_all, js.left, js.right)
        _count_repairs(drop, repaired, reordered, late, len(order) - len(idx))
        ns = ns_all[idx]
        slots = np.sort(np.flatnonzero(raw.order_code == k)[idx])  # in arrival slots
        return _Calls(slots, feed.p.on_joint_state, (ns, js.left[idx], js.right[idx])), n
    orders, stamp_cols, tick_cols = [], [], []
    total = 0
    spans = {}
    for topic in ("/front_left/ticks", "/front_right/ticks"):  # wheel code 0 left, 1 right
        k = raw.topic(topic)
        assert k is not None
        ticks = raw.decoded[k] if k in raw.decoded else decode_int32(raw.raws[k])
        total += len(ticks)
        t_ns = np.asarray(raw.times[k], dtype=np.int64)  # Int32 has no stamp: receive time
        order, reordered, late = in_stamp_order(t_ns, window_ns=window_ns)
        idx = _drop_duplicates(order, t_ns, ticks)
        _count_repairs(drop, repaired, reordered, late, len(order) - len(idx))
        if len(idx):
            spans[topic] = (int(t_ns[idx[0]]), int(t_ns[idx[-1]]))
        stamp = t_ns[idx]  # int ns, as the live node's receive time
        orders.append(np.sort(np.flatnonzero(raw.order_code == k)[idx]))
        stamp_cols.append(stamp)
        tick_cols.append(ticks[idx])
    _ticks_spans(spans, warnings)
    order = np.concatenate(orders)
    merged = np.argsort(order, kind="stable")
    wheel_code = np.repeat(np.arange(2, dtype=np.int64), [len(c) for c in stamp_cols])
    columns = (
        np.concatenate(stamp_cols)[merged],
        wheel_code[merged],
        np.concatenate(tick_cols)[merged],
    )
    calls = _Calls(order[merged], feed.p.on_ticks, columns, labels=("left", "right"))
    return calls, total


def _count_repairs(
    drop: Counter[str], repaired: Counter[str], reordered: int, late: int, duplicates: int
) -> None:
    if late:
        drop[inputs.STAMP_BACKWARDS] += late
    if reordered:
        repaired["reordered"] += reordered
    if duplicates:
        repaired["duplicate"] += duplicates


def _ticks_spans(spans: dict[str, tuple[int, int]], warnings: list[str]) -> None:
    """Warn where one wheel counter starts later or stops earlier than the other (the
    pipeline integrates only while both count)."""
    if len(spans) != 2:
        return
    (ta, (a0, a1)), (tb, (b0, b1)) = spans.items()
    gap = TICKS_GAP_S * 1e9
    if abs(a0 - b0) > gap:
        late, other = (ta, tb) if a0 > b0 else (tb, ta)
        warnings.append(f"{late} starts {abs(a0 - b0) * 1e-9:.2f} s after {other}")
    if abs(a1 - b1) > gap:
        early, other = (ta, tb) if a1 < b1 else (tb, ta)
        warnings.append(f"{early} stops {abs(a1 - b1) * 1e-9:.2f} s before {other}")


def _other_events(
    raw: RawBag, feed: _Feeder
) -> list[tuple[int, Callable[[Any, int], None], Any, int]]:
    """The fix / landmark / initialpose / imu messages (rosbags-deserialised), in read order."""
    handlers: dict[str, tuple[str, Callable[[Any, int], None]]] = {
        "/landmarks": (bag_io.POINT_STAMPED, feed.landmark),
        "/fix": (bag_io.NAVSAT_FIX, feed.navsat),
        "/initialpose": (POSE_COV, feed.initial_pose),
        "/imu": (IMU, feed.imu),
    }
    events = []
    for topic, (msgtype, fn) in handlers.items():
        k = raw.topic(topic)
        if k is None:
            continue
        pos = np.flatnonzero(raw.order_code == k)
        for j, data in enumerate(raw.raws[k]):
            msg = deserialize(data, msgtype)
            events.append((int(pos[j]), fn, msg, int(raw.times[k][j])))
    events.sort(key=lambda e: e[0])
    return events


@dataclass
class _Samples:
    """The pipeline's along-track samples as arrays (N,): s m, variance m², speed m/s."""

    s: FloatArray
    variance: FloatArray
    speed: FloatArray

    def __len__(self) -> int:
        return len(self.s)


def _run(
    pipeline: Pipeline,
    feed: _Feeder,
    raw: RawBag,
    calls: _Calls,
    others: list[tuple[int, Callable[[Any, int], None], Any, int]],
    *,
    chunk: int | None = None,
) -> _Samples:
    """Drive the pipeline message by message in the bag's order; returns its along-track
    samples (one per encoder update once initialised; poses come in batch from them).

    The encoder calls' arguments become Python values ``chunk`` calls at a time
    (`chunk_size`); only three floats per sample are kept."""
    step = chunk_size(chunk)
    fn = calls.fn
    n = len(calls)
    s_out = np.empty(n)
    var_out = np.empty(n)
    speed_out = np.empty(n)
    k = 0
    bounds = np.searchsorted(calls.order, [e[0] for e in others] + [len(raw.order_code)])
    start = 0
    rejected = 0
    for b, event in zip(bounds.tolist(), [*others, None], strict=True):
        for a in range(start, b, step):
            for args in calls.args(a, min(a + step, b)):
                try:
                    out = fn(*args)
                except RailLocalizationError:  # the pipeline refused the message
                    rejected += 1
                else:
                    if out is not None:
                        s_out[k], var_out[k], speed_out[k] = out.s, out.variance, out.speed
                        k += 1
        start = max(start, b)
        if event is not None:
            event[1](event[2], event[3])
    if rejected:
        feed.dropped["encoder_rejected"] += rejected
    # encoder messages the pipeline dropped (stamp outliers, ...), as the live node counts them
    feed.dropped.update(pipeline.diagnostics.rejected_messages)
    return _Samples(s_out[:k].copy(), var_out[:k].copy(), speed_out[:k].copy())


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


def with_encoder_scale(settings: Any, scale: float) -> Any:
    """``settings`` with both wheel radii multiplied by ``scale``."""
    cfg = settings.pipeline
    right = None if cfg.right_wheel_radius is None else cfg.right_wheel_radius * scale
    cfg = dataclasses.replace(cfg, wheel_radius=cfg.wheel_radius * scale, right_wheel_radius=right)
    return dataclasses.replace(settings, pipeline=cfg)


def replay_checked(
    path: str | Path,
    track: TrackModel,
    settings: Any,
    *,
    raw: RawBag | None = None,
    progress: bool = False,
    position: int = 0,
    chunk: int | None = None,
) -> tuple[ReplayResult, ScaleEstimate | None]:
    """`replay_bag`; warns when the encoder scale the fixes measure differs from the
    configured wheel radius by more than `SCALE_WARN`, and then, if the gate rejected more
    than `RERUN_REJECTED` of the fixes, replays again with the measured scale (so that fixes
    that agree with each other win over a wrong radius)."""
    if raw is None:
        raw = read_encoders(path, settings, progress=progress, position=position, chunk=chunk)
    result = replay_bag(path, track, settings, raw=raw, chunk=chunk)
    cfg = settings.pipeline
    try:
        stamps, points = body_detections(raw, settings)
    except CdrError as exc:
        raise ReplayError(f"{path}: {exc}") from None
    found = associate_detections(
        result.recording,
        stamps,
        points,
        track,
        match_radius=float(cfg.landmark_match_radius),
        sigma=float(cfg.landmark_sigma),
    )
    est = estimate_encoder_scale(result.recording, found)
    if est is None or abs(est.scale - 1.0) <= SCALE_WARN:
        return result, est
    message = est.radius_message(float(cfg.wheel_radius))
    rejected = sum(result.fix_rejections.values())
    accepted = sum(1 for f in result.recording.fixes if f.accepted and f.source != "initialpose")
    offered = rejected + accepted
    if rejected <= RERUN_REJECTED * offered:
        result.warnings.insert(0, message)
        return result, est
    first = rejected
    result = replay_bag(path, track, with_encoder_scale(settings, est.scale), raw=raw, chunk=chunk)
    result.warnings.insert(
        0,
        f"{message}; {first} of {offered} fixes rejected with the configured radius: "
        "replayed with the measured scale (every method uses it)",
    )
    result.applied_scale = est.scale
    return result, est


_MOVED = {
    "methods": ("METHODS", "MethodTrajectory", "compute_methods", "decimate"),
    "outputs": (
        "CSV_HEADER",
        "CSV_DECIMALS",
        "PATH_SPACING",
        "csv_bytes",
        "write_csv",
        "write_bag",
        "output_dir",
        "check_output",
        "write_outputs",
        "_fixed",
        "_stamp_chars",
        "_slice",
    ),
    "offline": ("BagReport", "process_bag"),
    "evaluation": ("method_errors", "model_floor_rms"),
    "plots": ("evaluate_and_plot", "PLOT_BINS"),
}


def __getattr__(name: str) -> Any:
    """Names that moved to `methods`, `outputs`, `offline`, `evaluation`, `plots`."""
    import importlib

    for module, names in _MOVED.items():
        if name in names:
            return getattr(importlib.import_module(f"rail_localization.{module}"), name)
    if name == "_decimate":
        from rail_localization.methods import decimate

        return decimate
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
