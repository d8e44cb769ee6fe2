"""``postprocess`` of an encoder bag on a 3-D track network: the methods along the path.

The bag is read in time order (`bag_io.read_bag`), its messages go through `adapter` into a
:class:`~rail_localization.network.pipeline.NetworkPipeline` as the live node would, and:

- ``filtered``: the causal output after every encoder update, as the live node published it:
  the best hypothesis, except while a facing turnout is undecided: then the pose is the
  legs' probability-weighted pose (:meth:`NetworkPoseBuilder.blended`) and the ``track``
  column stays on the track before the toe (:attr:`NetworkPipeline.track_id`) until the
  decision;
- ``smoothed``: the final best hypothesis' lineage is the most likely whole path (a choice
  that used every fix, also those after a switch). Along it the path coordinate ``u`` (m,
  ``u += c·d`` whatever the track) makes one line; the fixes the hypotheses on that path
  took are mapped onto ``u`` and the existing RTS smoother (`smoothing.rts_smoother`) runs
  on it; ``u`` is mapped back to (track, s) per update;
- ``dead_reckoning``: the increments integrated along that same path from the start.

Outputs as for a GNSS-only network bag: the methods' odometry, trajectory.csv with a
``track`` column, ``track_path.json``; with ``/ground_truth/track`` in the bag the found
paths are scored (`network.evaluation.score_path`) into summary.json's ``track_evaluation``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rail_localization import adapter, bag_io, inputs
from rail_localization.bag_reader import ENCODER_TOPICS, ReplayError, _line
from rail_localization.errors import RailLocalizationError
from rail_localization.methods import MethodTrajectory
from rail_localization.network.evaluation import score_path
from rail_localization.network.model import TrackNetwork
from rail_localization.network.pipeline import NetworkPipeline, NetworkRecording
from rail_localization.network.tracker import Entry, NetworkTracker, TrackerConfig, TrackView
from rail_localization.pipeline import FixRecord, PipelineConfig, Recording
from rail_localization.pose import CovarianceBuilder, quaternion_from_rows
from rail_localization.smoothing import SmoothingError, rts_smoother

FloatArray = NDArray[np.float64]
GROUND_TRUTH_TRACK = "/ground_truth/track"
_FAR = 1e12  # m: the path coordinate is not clamped


@dataclass
class PathTrajectory:
    """One method on a network at the encoder stamps (N,): track id, facing ±1, view s (m,
    the rail under the left wheel), track s (m, the track's left rail), 1σ (m or None), and
    the previous track of the path (for the pose across a joint); ``track_id``: the track
    as published, when it differs from ``track`` (``filtered``: held on the track before
    the toe while a facing turnout is undecided; None: ``track``)."""

    method: str
    stamps_ns: NDArray[np.int64]
    track: list[str]
    facing: list[int]
    s: FloatArray
    track_s: FloatArray
    sigma: FloatArray | None
    came_from: list[str | None]
    track_id: list[str] | None = None

    @property
    def published(self) -> list[str]:
        """The track column of the outputs: ``track_id`` when set, else ``track``."""
        return self.track if self.track_id is None else self.track_id

    def track_path(self) -> list[dict[str, Any]]:
        """Stretches on one track (the published one), in order: ``{"track", "first_stamp",
        "last_stamp"}`` (s)."""
        return stretches(self.published, self.stamps_ns)


def stretches(tracks: Sequence[str], stamps_ns: NDArray[np.int64]) -> list[dict[str, Any]]:
    """Runs of one track id: ``[{"track", "first_stamp", "last_stamp"}]`` (stamps in s)."""
    out: list[dict[str, Any]] = []
    t = np.asarray(stamps_ns, dtype=np.int64).astype(np.float64) * 1e-9
    for tid, ti in zip(tracks, t.tolist(), strict=True):
        if out and out[-1]["track"] == tid:
            out[-1]["last_stamp"] = ti
        else:
            out.append({"track": tid, "first_stamp": ti, "last_stamp": ti})
    return out


def path_bases(tracker: NetworkTracker, lineage: Sequence[Entry]) -> list[float]:
    """Path coordinate ``u`` (m) at the entry of every stretch of ``lineage``: ``u`` = the
    first entry's s on the first stretch, then continuous through every joint (entered at a
    view's start: the previous one was left at its end, moving forward; else at its start)."""
    bases = [float(lineage[0].s)]
    for k in range(1, len(lineage)):
        prev = tracker.view(lineage[k - 1].track, lineage[k - 1].facing)
        forward = lineage[k].s == 0.0
        exit_s = prev.length if forward else 0.0
        bases.append(bases[-1] + exit_s - float(lineage[k - 1].s))
    return bases


def _segments(lineage: Sequence[Entry], stamps_ns: NDArray[np.int64]) -> NDArray[np.intp]:
    entry_t = np.array([e.stamp_ns for e in lineage], dtype=np.int64)
    k = np.searchsorted(entry_t, stamps_ns, side="right") - 1
    return np.clip(k, 0, len(lineage) - 1).astype(np.intp)


def along_path(
    tracker: NetworkTracker,
    rec: NetworkRecording,
    config: PipelineConfig,
    *,
    fixes: bool,
    method: str,
) -> PathTrajectory:
    """``smoothed`` (``fixes``: RTS along the final best path) or ``dead_reckoning`` (no
    fixes, scale 1) along the final best path (see the module docstring)."""
    lineage = rec.final_lineage
    stamps = np.asarray(rec.stamps_ns, dtype=np.int64)
    d = np.asarray(rec.increments, dtype=float)
    bases = path_bases(tracker, lineage)
    u0 = bases[0]
    sigma: FloatArray | None = None
    if fixes:
        recs = []
        for index, stamp, f in rec.fixes:
            n = len(f.lineage)
            if n > len(lineage) or tuple(lineage[:n]) != f.lineage:
                continue  # taken by a hypothesis off the final path
            k = n - 1
            u_obs = bases[k] + (f.s_obs - float(lineage[k].s))
            recs.append(FixRecord(stamp, index, u_obs, f.variance, f.source, f.accepted))
        recording = Recording(
            s0=u0,
            init_stamp_ns=rec.init_stamp_ns,
            stamps_ns=stamps,
            increments=d,
            fixes=recs,
            s0_variance=rec.s0_variance,
            s_min=-_FAR,
            length=_FAR,
        )
        try:
            u, var = rts_smoother(recording, recording, config)
        except SmoothingError as exc:
            raise ReplayError(f"network smoother: {_line(exc)}") from None
        sigma = np.sqrt(np.maximum(np.asarray(var, dtype=float), 0.0))
    else:
        u = u0 + np.cumsum(d)
    seg = _segments(lineage, stamps)
    tracks, facing, s, track_s, came = [], [], [], [], []
    for i, k in enumerate(seg.tolist()):
        e = lineage[k]
        v = tracker.view(e.track, e.facing)
        sv = min(max(float(e.s) + float(u[i]) - bases[k], 0.0), v.length)
        tracks.append(e.track)
        facing.append(e.facing)
        s.append(sv)
        track_s.append(v.to_track_s(sv))
        came.append(lineage[k - 1].track if k > 0 else None)
    return PathTrajectory(
        method, stamps, tracks, facing, np.array(s), np.array(track_s), sigma, came
    )


def filtered(rec: NetworkRecording, tracker: NetworkTracker) -> PathTrajectory:
    """The causal best hypothesis after every encoder update, with the track as published
    (``track_id``: held while a facing turnout is undecided)."""
    b = rec.best
    views = [tracker.view(x.track, x.facing) for x in b]
    return PathTrajectory(
        "filtered",
        np.asarray(rec.stamps_ns, dtype=np.int64),
        [x.track for x in b],
        [x.facing for x in b],
        np.array([x.s for x in b], dtype=float),
        np.array([v.to_track_s(x.s) for v, x in zip(views, b, strict=True)], dtype=float),
        np.sqrt(np.maximum(np.array([x.variance for x in b], dtype=float), 0.0)),
        [x.came_from for x in b],
        list(rec.track_id) if len(rec.track_id) == len(b) else None,
    )


def with_blended(m: MethodTrajectory, rec: NetworkRecording) -> MethodTrajectory:
    """``m`` (the ``filtered`` poses of the best hypothesis) with the pose the live node
    published while a facing turnout was undecided (``rec.blended``: the legs' weighted
    pose and its covariance, :func:`~rail_localization.network.pipeline.weighted_pose`)."""
    if not rec.blended:
        return m
    pos = np.array(m.positions, dtype=float)
    quat = np.array(m.quaternions, dtype=float)
    covs = None if m.covariances is None else np.array(m.covariances, dtype=float)
    for i, (p, q, c) in rec.blended.items():
        pos[i], quat[i] = p, q
        if covs is not None:
            covs[i] = c
    return dataclasses.replace(m, positions=pos, quaternions=quat, covariances=covs)


def method_trajectory(
    tracker: NetworkTracker, path: PathTrajectory, cov: CovarianceBuilder
) -> MethodTrajectory:
    """Poses (base_link in earth, continuous across joints: `NetworkTracker.pose_on`) of a
    path trajectory, covariances from its σ, speed from the along-path travel."""
    n = len(path.s)
    pos = np.empty((n, 3))
    quat = np.empty((n, 4))
    rot = np.empty((n, 3, 3))
    tan = np.empty((n, 3))
    groups: dict[tuple[str, int], list[int]] = {}
    for i, key in enumerate(zip(path.track, path.facing, strict=True)):
        groups.setdefault(key, []).append(i)
    for key, members in groups.items():
        v: TrackView = tracker.view(*key)
        idx = np.asarray(members, dtype=np.intp)
        s = np.asarray(path.s, dtype=float)[idx]
        fast = s >= v.solver.s_min  # the rear wheel on this track: batch poses
        if np.any(fast):
            bp = v.solver.solve_batch(s[fast], clamp=True)
            j = idx[fast]
            pos[j], quat[j], rot[j], tan[j] = (
                bp.positions,
                bp.quaternions,
                bp.rotations,
                bp.tangents,
            )
        for i in idx[~fast].tolist():  # within a wheelbase after a joint
            p = tracker.pose_on(v, float(path.s[i]), path.came_from[i])
            pos[i] = p[:3]
            quat[i] = quaternion_from_rows(*p[3:12])
            rot[i] = np.array(p[3:12]).reshape(3, 3)
            tan[i] = p[12:15]
    covs = None
    if path.sigma is not None:
        covs = np.empty((n, 6, 6))
        for i in range(n):
            p = (*pos[i].tolist(), *rot[i].reshape(9).tolist(), *tan[i].tolist())
            covs[i] = cov.build(p, float(path.sigma[i]) ** 2)
    t = (path.stamps_ns - path.stamps_ns[0]).astype(np.float64) * 1e-9 if n else np.zeros(0)
    travel = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pos, axis=0), axis=1))])
    speed = np.gradient(travel, t) if n >= 2 and np.all(np.diff(t) > 0) else np.zeros(n)
    return MethodTrajectory(
        path.method,
        path.stamps_ns,
        path.track_s.copy(),
        None if path.sigma is None else path.sigma.copy(),
        pos,
        quat,
        covs,
        np.asarray(speed, dtype=float),
    )


# ---------------------------------------------------------------- reading and replaying


@dataclass
class NetworkReplay:
    """The replayed bag: the pipeline (with its recording), message counts and warnings."""

    pipeline: NetworkPipeline
    messages: int
    encoder_messages: int
    dropped: dict[str, int]
    warnings: list[str]
    truth: list[dict[str, Any]] | None


def replay_network_bag(
    bag: str | Path,
    network: TrackNetwork,
    settings: Any,
    *,
    max_hypotheses: int | None = None,
    tracker_config: TrackerConfig | None = None,
) -> NetworkReplay:
    """Feed every message of ``bag`` (time order) to a recording `NetworkPipeline`, through
    `adapter` as the live node does. Starts from ``initial_track`` + ``initial_track_distance``
    when set, else from the first usable /fix or /initialpose; ``tracker_config`` tunes the
    bank (``max_hypotheses``, when given, overrides its own). ReplayError on failure."""
    cfg: PipelineConfig = settings.pipeline
    tcfg = tracker_config or TrackerConfig()
    if max_hypotheses is not None:
        tcfg = dataclasses.replace(tcfg, max_hypotheses=max_hypotheses)
    pipe = NetworkPipeline(network, cfg, tracker_config=tcfg, record=True)
    if settings.initial_track_distance is not None and settings.initial_track:
        pipe.initialise(track=settings.initial_track, s=settings.initial_track_distance)
    enc_topics = ENCODER_TOPICS[settings.encoder_input]
    topics = [*enc_topics, "/landmarks", "/fix", "/initialpose", GROUND_TRUTH_TRACK]
    dropped: dict[str, int] = {}
    truth: list[tuple[int, str]] = []
    counts = {"messages": 0, "encoder": 0}

    def drop(reason: str) -> None:
        dropped[reason] = dropped.get(reason, 0) + 1

    def run(decision: adapter.Rejected | adapter.Call) -> None:
        if isinstance(decision, adapter.Rejected):
            drop(decision.reason)
            return
        try:
            adapter.apply(pipe, decision)
        except RailLocalizationError:
            drop(decision.refused)

    try:
        for topic, _, t_ns, msg in bag_io.read_bag(bag, topics):
            if topic == GROUND_TRUTH_TRACK:
                truth.append((t_ns, str(msg.data)))
                continue
            counts["messages"] += 1
            if topic == "/joint_states":
                counts["encoder"] += 1
                idx = inputs.joint_indices(
                    list(msg.name), settings.left_wheel_joint, settings.right_wheel_joint
                )
                if idx is None or len(msg.position) <= max(idx):
                    drop(inputs.MISSING_JOINT)
                    continue
                pipe.on_joint_state(
                    adapter.stamp_ns(msg, t_ns),
                    float(msg.position[idx[0]]),
                    float(msg.position[idx[1]]),
                )
            elif topic in ("/front_left/ticks", "/front_right/ticks"):
                counts["encoder"] += 1
                wheel = "left" if topic == "/front_left/ticks" else "right"
                pipe.on_ticks(t_ns, wheel, int(msg.data))
            elif topic == "/landmarks":
                stamp = adapter.stamp_ns(msg, t_ns)
                run(adapter.landmark(msg, stamp, frame_id=settings.frame_id))
            elif topic == "/fix":
                run(adapter.navsat(msg, adapter.stamp_ns(msg, t_ns)))
            elif topic == "/initialpose":
                stamp = adapter.stamp_ns(msg, t_ns)
                run(adapter.initial_pose(msg, stamp, frame_id=settings.frame_id))
    except (bag_io.BagError, OSError) as exc:
        raise ReplayError(f"{bag}: {_line(exc)}") from None
    except RailLocalizationError as exc:
        raise ReplayError(f"{bag}: {_line(exc)}") from None
    for k, v in pipe.diagnostics.rejected_messages.items():
        dropped[k] = dropped.get(k, 0) + v
    if counts["encoder"] == 0:
        raise ReplayError(f"{bag}: the encoder topic(s) {', '.join(enc_topics)} are empty")
    rec = pipe.recording
    if rec is None or not rec.increments:
        raise ReplayError(
            f"{bag}: the network pipeline was never initialised (no initial_track with "
            "initial_track_distance, and no usable /fix or /initialpose near a track before "
            "the encoder data ended)"
        )
    warnings = [f"{n} messages dropped: {r}" for r, n in sorted(dropped.items())]
    truth_path = None
    if truth:
        truth.sort()
        truth_path = stretches([x[1] for x in truth], np.array([x[0] for x in truth]))
    return NetworkReplay(pipe, counts["messages"], counts["encoder"], dropped, warnings, truth_path)


def network_encoder_methods(
    replay: NetworkReplay, config: PipelineConfig
) -> tuple[dict[str, MethodTrajectory], dict[str, PathTrajectory]]:
    """The ``dead_reckoning``, ``filtered`` and ``smoothed`` methods of a replayed bag."""
    pipe = replay.pipeline
    rec = pipe.recording
    assert rec is not None
    tr = pipe.tracker
    paths = {
        "dead_reckoning": along_path(tr, rec, config, fixes=False, method="dead_reckoning"),
        "filtered": filtered(rec, tr),
        "smoothed": along_path(tr, rec, config, fixes=True, method="smoothed"),
    }
    cov = CovarianceBuilder(
        cross_track_sigma=config.cross_track_sigma,
        orientation_sigma=config.orientation_sigma,
        base_link_offset=config.base_link_offset,
    )
    methods = {k: method_trajectory(tr, p, cov) for k, p in paths.items()}
    methods["filtered"] = with_blended(methods["filtered"], rec)
    return methods, paths


def position_errors(
    methods: Mapping[str, MethodTrajectory], truth: Any
) -> dict[str, dict[str, float | int]]:
    """Per method, against ``/ground_truth/odom`` (a `bag_reader.GroundTruth`) linearly
    interpolated at the method's stamps inside the truth's span: 3-D position error RMS,
    95th percentile and max (m), orientation error RMS (deg), and the sample count."""
    from scipy.spatial.transform import Rotation

    from rail_localization.evaluation import compose_quaternions, slerp

    t_ns = np.asarray(truth.stamps_ns, dtype=np.int64)
    tt = (t_ns - t_ns[0]).astype(np.float64) * 1e-9
    out: dict[str, dict[str, float | int]] = {}
    for name, m in methods.items():
        t = (np.asarray(m.stamps_ns, dtype=np.int64) - t_ns[0]).astype(np.float64) * 1e-9
        ok = (t >= tt[0]) & (t <= tt[-1])
        if not np.any(ok):
            continue
        p_true = np.column_stack([np.interp(t[ok], tt, truth.positions[:, k]) for k in range(3)])
        err = np.linalg.norm(m.positions[ok] - p_true, axis=1)
        q_est = Rotation.from_quat(m.quaternions[ok]).as_quat()
        q_ref = Rotation.from_quat(slerp(tt, truth.quaternions, t[ok])).inv().as_quat()
        ang = np.degrees(Rotation.from_quat(compose_quaternions(q_est, q_ref)).magnitude())
        out[name] = {
            "position_rms_m": float(np.sqrt(np.mean(err**2))),
            "position_p95_m": float(np.percentile(err, 95)),
            "position_max_m": float(np.max(err)),
            "orientation_rms_deg": float(np.sqrt(np.mean(ang**2))),
            "samples": int(np.count_nonzero(ok)),
        }
    return out


def track_path_document(paths: Mapping[str, PathTrajectory]) -> dict[str, Any]:
    """``{"methods": {method: [{"track", "first_stamp", "last_stamp"}, ...]}}`` (contract)."""
    return {"methods": {k: p.track_path() for k, p in paths.items()}}


def process_network_encoder_bag(
    bag: str | Path,
    output: str | Path,
    settings: Any,
    network: TrackNetwork,
    *,
    overwrite: bool = False,
    map_datum: Sequence[float] | None = None,
    map_frame_id: str = "map",
) -> Any:
    """An encoder bag on a 3-D network: ``output/<bag name>/`` with the methods
    ``dead_reckoning``, ``filtered`` and ``smoothed``, trajectory.csv with a ``track``
    column, ``track_path.json`` and summary.json (``track_evaluation`` with
    ``/ground_truth/track``). Returns an `offline.BagReport`; ReplayError on any failure."""
    from rail_localization.background import Background, BackgroundError
    from rail_localization.offline import BagReport
    from rail_localization.outputs import (
        _rail_tracks,
        check_output,
        output_dir,
        remove_stale_temporaries,
        temporary_output,
        write_outputs,
    )
    from rail_localization.plots import write_plan_view

    out = output_dir(output, bag)
    check_output(bag, out, overwrite=overwrite)
    work: list[Path] = []
    jobs: list[Any] = []
    try:
        remove_stale_temporaries(out)
        replay = replay_network_bag(
            bag, network, settings, max_hypotheses=getattr(settings, "network_max_hypotheses", None)
        )
        methods, paths = network_encoder_methods(replay, settings.pipeline)
        doc = track_path_document(paths)
        pipe = replay.pipeline
        best = pipe.tracker.best
        report: dict[str, Any] = {
            "mode": "network_encoders",
            "network": str(network.source),
            "messages": replay.messages,
            "encoder_messages": replay.encoder_messages,
            "increments": len(methods["smoothed"].s),
            "fixes_accepted": pipe.diagnostics.fixes_accepted,
            "fixes_rejected": pipe.diagnostics.fixes_rejected,
            "hypotheses_at_end": len(pipe.tracker.hypotheses),
            "best_probability_at_end": best.probability,
            "track_path_smoothed": [e["track"] for e in doc["methods"]["smoothed"]],
            "warnings": list(replay.warnings),
        }
        if replay.truth is not None:
            ev = {}
            for name, entries in doc["methods"].items():
                sc = score_path(entries, replay.truth)
                wrong = sc.wrong_fraction
                ev[name] = {
                    "found": sc.found,
                    "expected": sc.expected,
                    "sequence_equal": sc.sequence_equal,
                    "wrong_track_fraction": None if math.isnan(wrong) else wrong,
                }
            report["track_evaluation"] = ev
        from rail_localization.bag_reader import GROUND_TRUTH, read_ground_truth

        # (only with the topic: read_ground_truth would decode every message of a bag
        # without it, rosbags taking an empty connection list as "all")
        has_gt = GROUND_TRUTH in bag_io.bag_topics(bag)
        gt = read_ground_truth(bag) if has_gt else None
        if gt is not None and len(gt.stamps_ns) >= 2:
            report["position_errors"] = position_errors(methods, gt)
        tmp = temporary_output(out)
        work.append(tmp.parent)
        sm = methods["smoothed"]
        from rail_localization.geodesy import ecef_to_lla

        datum = map_datum
        if datum is None:
            lla = np.atleast_2d(ecef_to_lla(sm.positions[:1]))
            datum = (float(lla[0, 0]), float(lla[0, 1]), 0.0)
        plan = Background(
            partial(
                write_plan_view,
                others={"dead reckoning": np.asarray(methods["dead_reckoning"].positions)},
                track_path=report["track_path_smoothed"],
            ),
            tmp.parent / "plots" / "plan_view.png",
            _rail_tracks(network),
            datum,
            sm,
        )
        jobs.append(plan)
        summary = write_outputs(
            out,
            methods,
            settings,
            replay_report=report,
            tmp=tmp,
            overwrite=overwrite,
            track=network,
            map_datum=map_datum,
            map_frame_id=map_frame_id,
            plan_view_job=plan,
            track_ids={name: paths[name].published for name in methods},
            extra_files={"track_path.json": (json.dumps(doc, indent=1) + "\n").encode()},
        )
    except ReplayError:
        raise
    except (RailLocalizationError, BackgroundError, OSError, ValueError) as exc:
        raise ReplayError(f"{bag}: {_line(exc)}") from None
    finally:
        for job in jobs:
            job.cancel()
        for w in work:
            shutil.rmtree(w, ignore_errors=True)
    return BagReport(
        bag=str(bag),
        output=str(out),
        messages=replay.messages,
        encoder_messages=replay.encoder_messages,
        increments=len(sm.s),
        fixes_accepted=pipe.diagnostics.fixes_accepted,
        summary=summary,
        warnings=tuple(replay.warnings),
    )
