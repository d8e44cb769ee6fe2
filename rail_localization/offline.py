"""The whole offline job of one bag: read, replay, compute the methods, evaluate, write.

`process_bag` checks the output (`outputs.check_output`), removes stale temporary outputs of
the same bag, reads the ground truth and its model floor on the second core
(`background.Background`) while it replays the bag (`replay.replay_checked`: with the
wheel-radius check), computes the methods (`methods.compute_methods`; their poses spilled
to ``.npy`` files in the output's temporary directory, `spill`), evaluates and plots them on
the second core while it writes the bag and CSV (`outputs.write_outputs`). Every failure
is a `bag_reader.ReplayError` with a one-line message.
"""

from __future__ import annotations

import contextlib
import dataclasses
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rail_localization import evaluation
from rail_localization.background import Background, BackgroundError, Job, Prepared
from rail_localization.bag_reader import (
    GroundTruth,
    ReplayError,
    SpilledGroundTruth,
    _line,
    read_ground_truth,
    read_ground_truth_spilled,
)
from rail_localization.errors import RailLocalizationError
from rail_localization.heap import release_heap
from rail_localization.mapframe import default_datum
from rail_localization.methods import MethodTrajectory, compute_methods, lazy_poses
from rail_localization.network import TrackNetwork
from rail_localization.outputs import (
    check_output,
    output_dir,
    remove_stale_temporaries,
    temporary_output,
    write_outputs,
)
from rail_localization.prefetch import EncoderPrefetch
from rail_localization.replay import read_encoders, replay_checked
from rail_localization.spill import SpilledArray
from rail_localization.track import TrackModel

SPILL_DIR = "spill"  # in the output's temporary directory: the methods' poses (`spill`)


@dataclass(frozen=True)
class BagReport:
    """Outcome of one processed bag (``summary``: the summary.json written)."""

    bag: str
    output: str
    messages: int
    encoder_messages: int
    increments: int
    fixes_accepted: int
    summary: dict[str, Any] | None
    warnings: tuple[str, ...] = ()


def _evaluate(directory: Path, methods: Any, truth: Any, track: Any, *, errors: bool) -> Any:
    """`plots.evaluate_plot_errors` (``errors``) or `plots.evaluate_and_plot`, in the
    process that draws (the second core: a `background.Prepared` worker that imported
    matplotlib while the parent replayed, or a worker forked from the parent)."""
    from rail_localization import plots

    fn = plots.evaluate_plot_errors if errors else plots.evaluate_and_plot
    return fn(directory, methods, truth, track)


def _plan_view(path: Path, tracks: Any, datum: Any, smoothed: Any, **kw: Any) -> Path:
    """`plots.write_plan_view`; ``fixes`` (`pipeline.FixRecord`s) placed on the rail here
    (`plan_view.fix_positions`), in the process that draws."""
    from rail_localization.plan_view import fix_positions
    from rail_localization.plots import write_plan_view

    fixes = kw.pop("fixes", None)
    if fixes is not None:
        kw["fixes_accepted"], kw["fixes_rejected"] = fix_positions(tracks, fixes)
    return write_plan_view(path, tracks, datum, smoothed, **kw)


def _import_plotting() -> None:
    """What a prepared plotting worker does while the parent replays: import matplotlib
    and the plotting modules (~0.35 s, on the second core instead of the parent's path)."""
    import rail_localization.plan_view
    import rail_localization.plots  # noqa: F401


def _plots(
    track: Any,
    plots_dir: Path,
    methods: Any,
    truth: Any,
    plan_args: tuple[Any, ...],
    plan_kw: dict[str, Any],
    *,
    errors: bool | None,
) -> tuple[Any, Path]:
    """In the prepared plotting worker (``track``: its copy from the fork): the plan view
    (`_plan_view` of ``plan_args``, ``plan_kw``, the track put in) in a worker forked from
    this one, which shares its matplotlib, and meanwhile here the evaluation and its plots
    (`_evaluate`; ``errors`` None: no ground truth, no evaluation). (evaluation, plan path)."""
    path, datum, smoothed = plan_args
    plan = Background(partial(_plan_view, **plan_kw), path, track, datum, smoothed)
    try:
        ev = None if errors is None else _evaluate(plots_dir, methods, truth, track, errors=errors)
        return ev, plan.result()
    finally:
        plan.cancel()


class _Part:
    """Item ``k`` of a `Prepared` job's pair of results, as `outputs.write_outputs` takes a
    job (`result` once per part, `cancel`); the job's result is taken once for both."""

    def __init__(self, job: Prepared, store: dict[str, Any], k: int) -> None:
        self.job, self.store, self.k = job, store, k

    def result(self) -> Any:
        if "value" not in self.store:
            self.store["value"] = self.job.result()
        return self.store["value"][self.k]

    def cancel(self) -> None:
        self.job.cancel()


def _portable(m: MethodTrajectory) -> MethodTrajectory | None:
    """``m`` as sent (pickled) to a prepared plotting worker: without its covariances (no
    plot uses them; they hold the pose solver, hence the track); None when its poses are
    `methods.LazyPoses` (they would pickle the track: such methods go to a worker forked
    from this process instead)."""
    kinds = (np.ndarray, SpilledArray)
    if not (isinstance(m.positions, kinds) and isinstance(m.quaternions, kinds)):
        return None
    return dataclasses.replace(m, covariances=None)


def truth_and_floor(
    bag: str | Path, track: TrackModel, config: Any, spill: Path | None = None
) -> tuple[GroundTruth | SpilledGroundTruth | None, float | None]:
    """The ground truth of a bag and its model floor RMS (m; None below two samples);
    with ``spill`` (a directory) the truth is returned written there
    (`bag_reader.GroundTruth.spill`: nothing per sample sent back or kept in RAM)."""
    if spill is None:
        truth: GroundTruth | SpilledGroundTruth | None = read_ground_truth(bag)
    else:  # written there as it is decoded (`bag_reader.read_ground_truth_spilled`)
        truth = read_ground_truth_spilled(bag, spill)
    if truth is None or len(truth) < 2:
        return truth, None
    floor = evaluation.model_floor_rms(truth.arrays(), track, config)
    if spill is not None and isinstance(truth, GroundTruth):  # (one read whole)
        truth = truth.spill(spill)
    return truth, floor


def process_bag(
    bag: str | Path,
    output: str | Path,
    settings: Any,
    *,
    track: TrackModel | TrackNetwork | None = None,
    calibration_scale: float | None = None,
    overwrite: bool = False,
    progress: bool = False,
    position: int = 0,
    map_datum: Sequence[float] | None = None,
    map_frame_id: str = "map",
    chunk: int | None = None,
    encoders: EncoderPrefetch | None = None,
) -> BagReport:
    """Replay one bag and write ``output/<bag name>/``; ReplayError on any failure.

    ``track``: a `TrackModel` (default: ``settings.track_path``) or a `network.TrackNetwork`
    (GNSS-only bags: `process_network_bag`). ``map_datum`` ([lat deg, lon deg, h m]): also
    write the map-frame topics (`outputs.write_bag`); ``plan_view.png`` is written always
    (in the frame at ``map_datum``, else at `mapframe.default_datum`). ``chunk``: samples
    handled at a time (`bag_reader.chunk_size`: memory only, never a result). ``encoders``:
    this bag's encoder stream being read already (`prefetch.EncoderPrefetch`; taken or
    cancelled here), else it is read here."""
    try:
        return _process_bag(
            bag,
            output,
            settings,
            track=track,
            calibration_scale=calibration_scale,
            overwrite=overwrite,
            progress=progress,
            position=position,
            map_datum=map_datum,
            map_frame_id=map_frame_id,
            chunk=chunk,
            encoders=encoders,
        )
    finally:
        if encoders is not None:
            encoders.cancel()


def _process_bag(
    bag: str | Path,
    output: str | Path,
    settings: Any,
    *,
    track: TrackModel | TrackNetwork | None,
    calibration_scale: float | None,
    overwrite: bool,
    progress: bool,
    position: int,
    map_datum: Sequence[float] | None,
    map_frame_id: str,
    chunk: int | None,
    encoders: EncoderPrefetch | None,
) -> BagReport:
    if track is None:
        from rail_localization.params import load_track_for

        track = load_track_for(settings)  # the design options of the parameters included
    if isinstance(track, TrackNetwork):
        return process_network_bag(
            bag,
            output,
            settings,
            track,
            overwrite=overwrite,
            map_datum=map_datum,
            map_frame_id=map_frame_id,
        )
    out = output_dir(output, bag)
    check_output(bag, out, overwrite=overwrite)
    jobs: list[Background] = []
    work: list[Path] = []
    try:
        remove_stale_temporaries(out)
        tmp = temporary_output(out)
        work.append(tmp.parent)
        spill = None if lazy_poses() else tmp.parent / SPILL_DIR
        truth_job = Background(truth_and_floor, bag, track, settings.pipeline, spill)
        jobs.append(truth_job)
        # the plotting worker forks now and imports matplotlib on the second core while this
        # process replays; it gets its call (pickled: the methods are on disk) once the
        # methods are known, and forks the plan view's worker from itself
        plotter = Prepared(_import_plotting, track)
        jobs.append(plotter)
        if encoders is not None and chunk is None and encoders.bag == str(bag):
            raw = encoders.result()
        else:
            raw = read_encoders(bag, settings, progress=progress, position=position, chunk=chunk)
        result, scale = replay_checked(bag, track, settings, raw=raw, chunk=chunk)
        del raw
        release_heap()  # the raw messages' pages, before the pose worker forks
        methods = compute_methods(
            result,
            track,
            settings.pipeline,
            calibration_scale=calibration_scale,
            chunk=chunk,
            spill=spill,
        )
        # what is kept of the replay: its report and counts, not its whole-run arrays (the
        # live filter's are the `filtered` method's now, on disk with a spill directory)
        report = result.report()
        warnings = result.warnings
        fixes = result.recording.fixes
        counts = (result.messages, result.encoder_messages, len(result.recording.increments))
        del result
        truth, floor = truth_job.result()
        release_heap()  # before the evaluation and plan workers fork
        if scale is not None:
            report["encoder_scale_measured"] = scale.scale
        if truth is not None and truth.duplicates:
            warnings.append(
                f"{truth.duplicates} ground-truth samples repeat a stamp; the first one is used"
            )
            report["warnings"] = list(warnings)
        evaluation_job: Job | None = None
        has_truth = truth is not None and len(truth) >= 2
        # one (stamps s, positions, quaternions) for both workers: one float stamp array
        truth_arrays = truth.arrays() if truth is not None and has_truth else None
        errors = None if truth_arrays is None else map_datum is not None
        plots_dir = tmp.parent / "plots"
        plan_kw: dict[str, Any] = {
            "truth": truth_arrays,
            "others": {"dead reckoning": methods["dead_reckoning"].positions},
            "fixes": fixes,
        }
        plan_path = plots_dir / "plan_view.png"
        datum = map_datum if map_datum is not None else default_datum(track)
        portable = {name: _portable(m) for name, m in methods.items()}
        sent = {name: m for name, m in portable.items() if m is not None}
        plan_job: Job
        if len(sent) == len(portable):
            plotter.start(
                partial(_plots, errors=errors),
                plots_dir,
                sent,
                truth_arrays,
                (plan_path, datum, sent["smoothed"]),
                plan_kw,
            )
            store: dict[str, Any] = {}
            evaluation_job = None if errors is None else _Part(plotter, store, 0)
            plan_job = _Part(plotter, store, 1)
        else:  # (`LazyPoses`) forked from here: they import matplotlib themselves
            plotter.cancel()
            if errors is not None:
                evaluate = partial(_evaluate, errors=errors)
                evaluation_job = Background(evaluate, plots_dir, methods, truth_arrays, track)
                jobs.append(evaluation_job)
            plan_job = Background(
                partial(_plan_view, **plan_kw), plan_path, track, datum, methods["smoothed"]
            )
            jobs.append(plan_job)
        if truth is not None and not has_truth:
            warnings.append("fewer than two ground-truth samples: no evaluation")
            report["warnings"] = list(warnings)
        summary = write_outputs(
            out,
            methods,
            settings,
            replay_report=report,
            tmp=tmp,
            evaluation_job=evaluation_job,
            floor=floor,
            overwrite=overwrite,
            track=track,
            map_datum=map_datum,
            map_frame_id=map_frame_id,
            plan_view_job=plan_job,
            chunk=chunk,
        )
    except ReplayError:
        raise
    except (RailLocalizationError, BackgroundError, OSError) as exc:
        raise ReplayError(f"{bag}: {_line(exc)}") from None
    finally:
        for job in jobs:
            job.cancel()
        for w in work:  # (write_outputs removes it; this is for a failure before that)
            shutil.rmtree(w, ignore_errors=True)
        with contextlib.suppress(OSError):  # one interrupted before it was in ``work``
            remove_stale_temporaries(out)
    return BagReport(
        bag=str(bag),
        output=str(out),
        messages=counts[0],
        encoder_messages=counts[1],
        increments=counts[2],
        fixes_accepted=sum(1 for f in fixes if f.accepted),
        summary=summary,
        warnings=tuple(warnings),
    )


# ---------------------------------------------------------------- networks, GNSS only

NETWORK_ENCODER_ERROR = (
    "encoder localisation on a 2-D (GeoJSON) network is not supported: it needs a YAML "
    "network with rails or centrelines; use a GNSS-only bag (/fix) with this network"
)


@dataclass(frozen=True)
class FixLog:
    """The ``/fix`` messages of a bag: header stamps (ns, strictly increasing), WGS84 lat /
    lon (deg), horizontal 1σ (m) and NavSatStatus status (-1: no fix)."""

    stamp_ns: NDArray[np.int64]
    latitude: NDArray[np.float64]
    longitude: NDArray[np.float64]
    sigma_h: NDArray[np.float64]
    status: NDArray[np.int64]
    duplicates: int = 0


def read_fixes(bag: str | Path, default_sigma: float) -> FixLog:
    """The bag's ``/fix`` (sensor_msgs/NavSatFix). σ_h = √max(cov[0], cov[4]) where the
    covariance type is known (> 0), else ``default_sigma`` (m, the ``gnss_sigma`` parameter).
    Messages are put in header-stamp order; a repeated stamp keeps its first message."""
    from rail_localization import bag_io

    rows: list[tuple[int, float, float, float, int]] = []
    for _, _, _, msg in bag_io.read_bag(bag, ["/fix"]):
        cov = np.asarray(msg.position_covariance, dtype=float)
        known = int(msg.position_covariance_type) > 0
        sig = float(np.sqrt(max(cov[0], cov[4]))) if known else float(default_sigma)
        rows.append(
            (
                bag_io.time_ns(msg),
                float(msg.latitude),
                float(msg.longitude),
                sig,
                int(msg.status.status),
            )
        )
    if not rows:
        raise ReplayError(f"{bag}: no /fix messages (a network needs a GNSS-only bag)")
    rows.sort(key=lambda r: r[0])
    t = np.array([r[0] for r in rows], dtype=np.int64)
    keep = np.concatenate([[True], t[1:] != t[:-1]])
    a = np.array([r[1:] for r in rows], dtype=float)[keep]
    return FixLog(t[keep], a[:, 0], a[:, 1], a[:, 2], a[:, 3].astype(np.int64), int(np.sum(~keep)))


def _orientation(positions: NDArray[np.float64], heading: NDArray[np.float64]) -> Any:
    """Quaternions (N, 4) xyzw base_link → earth: x along ``heading`` (ECEF unit vectors)
    made horizontal, z up along the WGS84 ellipsoid normal (roll = pitch = 0)."""
    from scipy.spatial.transform import Rotation

    from rail_localization.geodesy import ecef_to_lla

    lla = np.atleast_2d(ecef_to_lla(positions))
    lat, lon = np.radians(lla[:, 0]), np.radians(lla[:, 1])
    up = np.stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)], axis=1)
    x = heading - np.sum(heading * up, axis=1, keepdims=True) * up
    norm = np.linalg.norm(x, axis=1, keepdims=True)
    east = np.stack([-np.sin(lon), np.cos(lon), np.zeros(len(lon))], axis=1)
    x = np.where(norm > 1e-9, x / np.maximum(norm, 1e-12), east)  # no heading: face east
    y = np.cross(up, x)
    return Rotation.from_matrix(np.stack([x, y, up], axis=2)).as_quat()


def network_methods(
    network: TrackNetwork, fixes: FixLog, config: Any = None
) -> tuple[dict[str, MethodTrajectory], dict[str, Any]]:
    """The ``filtered`` and ``smoothed`` methods of `network.match_gnss` at the fix stamps:
    `MethodTrajectory`s in earth (`network.trajectory_ecef`, roll = pitch = 0, speed from
    the travelled distance; no covariance: the matcher gives no σ of s), and the
    `NetworkTrajectory`s themselves."""
    from rail_localization.network import match_gnss, trajectory_ecef

    res = match_gnss(
        network,
        fixes.stamp_ns,
        fixes.latitude,
        fixes.longitude,
        fixes.sigma_h,
        fixes.status,
        config=config,
    )
    out: dict[str, MethodTrajectory] = {}
    for name in ("filtered", "smoothed"):
        traj = res[name]
        pos, head = trajectory_ecef(network, traj)
        travel = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pos, axis=0), axis=1))])
        t = (traj.stamps_ns - traj.stamps_ns[0]).astype(float) * 1e-9
        speed = np.gradient(travel, t) if len(t) >= 2 else np.zeros(len(t))
        out[name] = MethodTrajectory(
            name,
            np.asarray(traj.stamps_ns, dtype=np.int64),
            np.asarray(traj.s, dtype=float),
            None,
            pos,
            _orientation(pos, head),
            None,
            np.asarray(speed, dtype=float),
        )
    return out, res


def process_network_bag(
    bag: str | Path,
    output: str | Path,
    settings: Any,
    network: TrackNetwork,
    *,
    overwrite: bool = False,
    map_datum: Sequence[float] | None = None,
    map_frame_id: str = "map",
) -> BagReport:
    """A GNSS-only bag on a track network: ``output/<bag name>/`` with ``/filtered/odom`` and
    ``/smoothed/odom`` (`network_methods`), trajectory.csv with a ``track`` column,
    ``track_path.json`` (the contract's shape), summary.json and plan_view.png.

    ReplayError on any failure, and for a bag with encoder topics (`NETWORK_ENCODER_ERROR`).
    """
    import json

    from rail_localization import bag_io
    from rail_localization.bag_reader import ENCODER_TOPICS
    from rail_localization.network import track_path_json
    from rail_localization.outputs import _rail_tracks

    out = output_dir(output, bag)
    check_output(bag, out, overwrite=overwrite)
    work: list[Path] = []
    jobs: list[Background] = []
    try:
        topics = bag_io.bag_topics(bag)
        encoders = sorted(t for ts in ENCODER_TOPICS.values() for t in ts if t in topics)
        if encoders and network.is_3d:  # encoders on a 3-D network: network.offline
            from rail_localization.network.offline import process_network_encoder_bag

            return process_network_encoder_bag(
                bag,
                output,
                settings,
                network,
                overwrite=overwrite,
                map_datum=map_datum,
                map_frame_id=map_frame_id,
            )
        if encoders:
            raise ReplayError(f"{bag}: {', '.join(encoders)}: {NETWORK_ENCODER_ERROR}")
        remove_stale_temporaries(out)
        fixes = read_fixes(bag, float(getattr(settings.pipeline, "gnss_sigma", 5.0)))
        methods, res = network_methods(network, fixes)
        warnings: list[str] = []
        if fixes.duplicates:
            warnings.append(f"{fixes.duplicates} /fix messages repeat a stamp; the first is used")
        tmp = temporary_output(out)
        work.append(tmp.parent)
        valid = fixes.status >= 0
        from rail_localization.geodesy import lla_to_ecef

        fix_ecef = np.atleast_2d(
            lla_to_ecef(fixes.latitude, fixes.longitude, np.zeros(len(fixes.latitude)))
        )
        sm = methods["smoothed"]
        datum = map_datum
        if datum is None:
            first = int(np.flatnonzero(valid)[0]) if valid.any() else 0
            datum = (float(fixes.latitude[first]), float(fixes.longitude[first]), 0.0)
        tracks = _rail_tracks(network)
        plan = partial(
            _plan_view,
            others={"filtered": methods["filtered"].positions},
            fixes_accepted=fix_ecef[valid],
            fixes_rejected=fix_ecef[~valid],
            track_path=res["smoothed"].sequence(),
        )
        plan_job = Background(plan, tmp.parent / "plots" / "plan_view.png", tracks, datum, sm)
        jobs.append(plan_job)
        report = {
            "mode": "network_gnss",
            "network": str(network.source),
            "fixes": len(fixes.stamp_ns),
            "fixes_without_position": int(np.sum(~valid)),
            "track_path_smoothed": res["smoothed"].sequence(),
            "warnings": warnings,
        }
        doc = track_path_json(res)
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
            plan_view_job=plan_job,
            track_ids={name: res[name].track for name in methods},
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
        messages=len(fixes.stamp_ns),
        encoder_messages=0,
        increments=len(sm.s),
        fixes_accepted=int(np.sum(valid)),
        summary=summary,
        warnings=tuple(warnings),
    )
