"""The whole offline job of one bag: read, replay, compute the methods, evaluate, write.

`process_bag` checks the output (`outputs.check_output`), removes stale temporary outputs of
the same bag, reads the ground truth and its model floor on the second core
(`background.Background`) while it replays the bag (`replay.replay_checked`: with the
wheel-radius check), computes the methods (`methods.compute_methods`), evaluates and plots
them on the second core while it writes the bag and CSV (`outputs.write_outputs`). Every
failure is a `bag_reader.ReplayError` with a one-line message.
"""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from functools import partial
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rail_localization import evaluation
from rail_localization.background import Background, BackgroundError
from rail_localization.bag_reader import GroundTruth, ReplayError, _line, read_ground_truth
from rail_localization.errors import RailLocalizationError
from rail_localization.methods import compute_methods
from rail_localization.outputs import (
    check_output,
    output_dir,
    remove_stale_temporaries,
    temporary_output,
    write_outputs,
)
from rail_localization.plots import evaluate_and_plot, evaluate_plot_errors, write_plan_view
from rail_localization.replay import read_raw, replay_checked
from rail_localization.mapframe import default_datum
from rail_localization.network import TrackNetwork
from rail_localization.plan_view import fix_positions
from rail_localization.track import TrackModel, load_track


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


def truth_and_floor(
    bag: str | Path, track: TrackModel, config: Any
) -> tuple[GroundTruth | None, float | None]:
    """The ground truth of a bag and its model floor RMS (m; None below two samples)."""
    truth = read_ground_truth(bag)
    if truth is None or len(truth.stamps_ns) < 2:
        return truth, None
    return truth, evaluation.model_floor_rms(truth.arrays(), track, config)


def process_bag(
    bag: str | Path,
    output: str | Path,
    settings: Any,
    *,
    track: TrackModel | None = None,
    calibration_scale: float | None = None,
    overwrite: bool = False,
    progress: bool = False,
    position: int = 0,
    map_datum: Sequence[float] | None = None,
    map_frame_id: str = "map",
) -> BagReport:
    """Replay one bag and write ``output/<bag name>/``; ReplayError on any failure.

    ``track``: a `TrackModel` (default: ``settings.track_path``) or a `network.TrackNetwork`
    (GNSS-only bags: `process_network_bag`). ``map_datum`` ([lat deg, lon deg, h m]): also
    write the map-frame topics (`outputs.write_bag`); ``plan_view.png`` is written always
    (in the frame at ``map_datum``, else at `mapframe.default_datum`)."""
    if track is not None and isinstance(track, TrackNetwork):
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
    if track is None:
        track = load_track(settings.track_path)
    jobs: list[Background] = []
    work: list[Path] = []
    try:
        remove_stale_temporaries(out)
        truth_job = Background(truth_and_floor, bag, track, settings.pipeline)
        jobs.append(truth_job)
        raw = read_raw(bag, settings.encoder_input, progress=progress, position=position)
        result, scale = replay_checked(bag, track, settings, raw=raw)
        del raw
        methods = compute_methods(
            result, track, settings.pipeline, calibration_scale=calibration_scale
        )
        truth, floor = truth_job.result()
        report = result.report()
        if scale is not None:
            report["encoder_scale_measured"] = scale.scale
        if truth is not None and truth.duplicates:
            result.warnings.append(
                f"{truth.duplicates} ground-truth samples repeat a stamp; the first one is used"
            )
            report["warnings"] = list(result.warnings)
        tmp = temporary_output(out)
        work.append(tmp.parent)
        evaluation_job = None
        has_truth = truth is not None and len(truth.stamps_ns) >= 2
        if truth is not None and has_truth:
            evaluate = evaluate_plot_errors if map_datum is not None else evaluate_and_plot
            evaluation_job = Background(
                evaluate, tmp.parent / "plots", methods, truth.arrays(), track
            )
            jobs.append(evaluation_job)
        acc, rej = fix_positions(track, result.recording.fixes)
        plan = partial(
            write_plan_view,
            truth=truth.arrays() if truth is not None and has_truth else None,
            others={"dead reckoning": methods["dead_reckoning"].positions},
            fixes_accepted=acc,
            fixes_rejected=rej,
        )
        plan_job = Background(
            plan,
            tmp.parent / "plots" / "plan_view.png",
            track,
            map_datum if map_datum is not None else default_datum(track),
            methods["smoothed"],
        )
        jobs.append(plan_job)
        if truth is not None and not has_truth:
            result.warnings.append("fewer than two ground-truth samples: no evaluation")
            report["warnings"] = list(result.warnings)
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
    rec = result.recording
    return BagReport(
        bag=str(bag),
        output=str(out),
        messages=result.messages,
        encoder_messages=result.encoder_messages,
        increments=len(np.asarray(rec.increments)),
        fixes_accepted=sum(1 for f in rec.fixes if f.accepted),
        summary=summary,
        warnings=tuple(result.warnings),
    )
