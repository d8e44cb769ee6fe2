"""Issue 7 benchmark: `postprocess` end-to-end rate against rosbags' own read rate.

A one-hour simulated run at 100 Hz (~360 000 encoder messages plus as many ground-truth
messages; quick: ~2 minutes of run) is written as an MCAP bag. Baseline: rosbags'
``AnyReader`` reading and deserialising every message of that bag. Measured: the whole
per-bag job of `postprocess` (replay through the pipeline, smoothers, poses, output bag,
CSV, summary and plots), in messages of the input bag per second. Target: ratio >= 0.6.
Stages (measured again one after the other, for the breakdown): reading the raw messages,
the replay through the pipeline (decoding, per-message Pipeline without poses), the methods
(smoothers and batch poses), the writing (bag, CSV, summary and plots; the evaluation in a
child process). Also: on the default simulated run (the paper's 220 m out and back), the
position RMS of the paper's smoothing and of the RTS smoother (and whether RTS beats it).

Issue 19 (whole processes, `_whole_process`): the ``postprocess`` executable run as a
subprocess (Python start-up, imports, reading the parameters through rclpy, the job and
every output) against a plain rosbags read + deserialise of the same bag, also as a whole
``python`` process; input-bag messages per second of each and their ratio; and the peak
RSS of the process tree (psutil, sampled every 20 ms: the sum over the process and its
children, so pages a forked child shares are counted twice, and the largest single
process; also the summed PSS, which counts the pages a forked child shares with its
parent once), for a 10-minute and a 40-minute simulated bag, with the growth per minute of
run between them, extrapolated to a 10-hour run (the 40-minute peak plus the growth; no
10-hour bag is generated). Each size runs `REPEATS` times, the read process and
``postprocess`` alternating, and every figure is the median of its runs (a peak sums three
processes' short spikes, ~±20 MB from one run to the next). The times come from runs
nobody samples; the peaks from `REPEATS` more runs of each, sampled (the sampler reads
/proc for every process of the tree every 20 ms: ~1.2 ms for the tree and ~0.6 ms per
process here, CPU a 2-core machine's post-processor would otherwise share with it).
The PSS peak is also split at the moment the first grandchild appears (the plotting worker
forks the plan view's worker from itself when the writing starts): the replay phase's peak
and the writing phase's, each with its own growth and 10-hour figure, and the growth and
10-hour figure judged are the largest of the whole tree's and the two phases' (a 40-minute
peak in the writing can hide a replay that grows faster and takes over on a longer run).
A one-hour bag (the length the issue measured, 0.51× then) is timed too, without the
sampled runs. Targets: growth <= 1 MiB per minute, <= 1 GB at 10 hours, the one-hour
whole-process ratio >= 0.6 (the 10- and 40-minute ratios reported beside); also the user +
system CPU of each process tree (``getrusage`` of the finished children, in the unsampled
runs: the post-processor's workers included). Quick mode: one ~1-minute bag.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from rail_localization import evaluation, offline, outputs, params, replay
from rail_localization.nodes import simulate as sim_cli
from rail_localization.simulation import SimulationConfig, simulate
from rail_localization.track import TrackModel, load_track

TARGET_RATIO = 0.6
TARGET_GROWTH_MB_PER_MIN = 1.048576  # 1 MiB per minute of run (issue 19)
REPEATS = 3  # whole-process runs per bag size, alternating with the read process: medians
TARGET_10H_MB = 1000.0  # peak of the process tree for a 10-hour run (extrapolated)


def _prepare(d: Path, config: SimulationConfig, name: str) -> tuple[Path, Any, TrackModel]:
    run = simulate(config)
    track_path = sim_cli.write_track_file(run, d / f"{name}_track.yaml")
    s0 = sim_cli.initial_track_distance(run, track_path)
    sim_cli.write_bag(run, d / name, encoder_input="joint_state")
    settings = params.settings_from_values(
        sim_cli.parameter_values(track_file=track_path, initial_track_distance=s0, config=config)
    )
    return d / name, settings, load_track(track_path)


def _read_rate(bag: Path) -> tuple[float, int]:
    t0 = time.perf_counter()
    n = 0
    with replay.open_bag(bag) as reader:
        deserialize = reader.deserialize
        for conn, _, raw in reader.messages():
            deserialize(raw, conn.msgtype)
            n += 1
    return n / (time.perf_counter() - t0), n


def _accuracy(d: Path, quick: bool) -> dict[str, float]:
    config = SimulationConfig()  # the paper-like default run
    if quick:
        config = dataclasses.replace(config, forward_distance=40.0, stop_duration=2.0)
    bag, settings, track = _prepare(d, config, "default")
    res = replay.replay_bag(bag, track, settings)
    methods = replay.compute_methods(res, track, settings.pipeline)
    truth = replay.read_ground_truth(bag)
    assert truth is not None
    ref = evaluation.Trajectory.from_arrays(*truth.arrays())
    rms = {}
    for name in ("dead_reckoning", "smoothed", "rts", "filtered"):
        m = methods[name]
        est = evaluation.Trajectory.from_arrays(m.stamps, m.positions, m.quaternions)
        rms[name] = evaluation.trajectory_errors(est, ref).stats()["position_rms_m"]
    floor = evaluation.model_floor(track, ref).stats()["position_rms_m"]
    return {
        "postprocess_default_dead_reckoning_rms_m": rms["dead_reckoning"],
        "postprocess_default_smoothed_rms_m": rms["smoothed"],
        "postprocess_default_rts_rms_m": rms["rts"],
        "postprocess_default_filtered_rms_m": rms["filtered"],
        "postprocess_default_model_floor_rms_m": floor,
        "postprocess_rts_beats_smoothed": 1.0 if rms["rts"] < rms["smoothed"] else 0.0,
    }


READ_SCRIPT = """
import sys
from rosbags.highlevel import AnyReader
from rail_localization import bag_io
n = 0
with AnyReader([__import__("pathlib").Path(sys.argv[1])], default_typestore=bag_io.TYPESTORE) as r:
    for conn, _, raw in r.messages():
        r.deserialize(raw, conn.msgtype)
        n += 1
print(n)
"""


Measured = tuple[float, float, float, str, float, float, float]


def _measure(cmd: list[str], *, sample: bool = True) -> Measured:
    """Wall time (s), peak RSS of the process tree (MB, summed) and of its largest single
    process (MB) of ``cmd`` run to completion; its stdout; the peak of the tree's summed
    PSS (MB: each shared page divided among the processes sharing it, so the pages a forked
    child shares with its parent count once); that PSS peak before and from the moment a
    grandchild first appears (MB: the post-processor's replay and methods, and its writing,
    which starts as the plotting worker forks the plan view's worker from itself). Without
    ``sample`` only the time and stdout (the peaks 0: nothing reads /proc while it runs).
    RuntimeError if it fails."""
    import psutil

    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ps = psutil.Process(proc.pid)
    peak_sum = peak_one = peak_pss = 0.0
    peak_phase = [0.0, 0.0]  # (before, from) the first grandchild
    tail = False
    while sample and proc.poll() is None:
        try:
            procs = [ps, *ps.children(recursive=True)]
        except psutil.Error:
            break
        rss, pss = [], []
        for p in procs:
            with contextlib.suppress(psutil.Error):
                if not tail and p.pid != ps.pid and p.ppid() != ps.pid:
                    tail = True
                info = p.memory_full_info()
                rss.append(info.rss)
                pss.append(getattr(info, "pss", info.rss))
        if rss:
            peak_sum, peak_one = max(peak_sum, sum(rss)), max(peak_one, max(rss))
            peak_pss = max(peak_pss, sum(pss))
            peak_phase[tail] = max(peak_phase[tail], sum(pss))
        time.sleep(0.02)
    stdout, stderr = proc.communicate()
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{cmd[:3]} failed: {stderr.strip().splitlines()[-1:]}")
    head, tail_peak = (v / 1e6 for v in peak_phase)
    return wall, peak_sum / 1e6, peak_one / 1e6, stdout, peak_pss / 1e6, head, tail_peak


def _children_cpu_s() -> float:
    """User + system CPU (s) of this process's finished children (and theirs) so far."""
    import resource

    use = resource.getrusage(resource.RUSAGE_CHILDREN)
    return use.ru_utime + use.ru_stime


def _minutes_config(minutes: float) -> SimulationConfig:
    """A run of about ``minutes`` at 1 m/s: out and back on a line 60 m longer than the way."""
    forward = 0.5 * (60.0 * minutes - 20.0)
    return SimulationConfig(
        seed=19,
        line_length=max(forward + 60.0, 150.0),
        forward_distance=forward,
        speed=1.0,
        stop_duration=10.0,
        landmarks=max(5, int(forward / 50)),
        slip_episodes=max(2, int(minutes)),
    )


def _whole_process(d: Path, quick: bool) -> dict[str, float]:
    """Issue 19: the executables as whole processes (see the module docstring)."""
    out: dict[str, float] = {}
    # the one-hour bag (the issue's own measurement) is timed only: the ratio target
    sizes = {"quick": 0.5} if quick else {"10min": 10.0, "40min": 40.0, "60min": 60.0}
    peaks: dict[str, tuple[float, float]] = {}
    pss_peaks: dict[str, tuple[float, float]] = {}
    phase_peaks: dict[str, tuple[float, float, float]] = {}
    for label, minutes in sizes.items():
        config = _minutes_config(minutes)
        if quick:  # a few hundred messages: the start-up and outputs are what is measured
            config = dataclasses.replace(config, forward_distance=10.0, stop_duration=2.0)
        run = simulate(config)
        name = f"run_{label}"
        track_path = sim_cli.write_track_file(run, d / f"{name}_track.yaml")
        s0 = sim_cli.initial_track_distance(run, track_path)
        sim_cli.write_bag(run, d / name, encoder_input="joint_state")
        params_path = sim_cli.write_params_file(
            d / f"{name}_params.yaml",
            track_file=str(track_path),
            initial_track_distance=s0,
            config=config,
        )
        duration_min = float(run.info["duration_s"]) / 60.0
        del run
        reads: list[Measured] = []
        runs: list[Measured] = []
        read_cpu = pp_cpu = 0.0
        reps = 1 if quick else REPEATS
        read_cmd = [sys.executable, "-c", READ_SCRIPT, str(d / name)]

        def pp_cmd(out_dir: Path, params: Path = params_path, bag: Path = d / name) -> list[str]:
            return [
                sys.executable,
                "-m",
                "rail_localization.nodes.postprocess",
                str(bag),
                "--output",
                str(out_dir),
                "--no-progress",
                "--ros-args",
                "--params-file",
                str(params),
            ]

        for i in range(reps):  # alternating, in the same minutes, unsampled: the times
            cpu0 = _children_cpu_s()
            reads.append(_measure(read_cmd, sample=False))
            cpu1 = _children_cpu_s()
            runs.append(_measure(pp_cmd(d / f"out_{label}_{i}"), sample=False))
            read_cpu += cpu1 - cpu0
            pp_cpu += _children_cpu_s() - cpu1
            shutil.rmtree(d / f"out_{label}_{i}", ignore_errors=True)
        peaks_read: list[Measured] = []
        peaks_pp: list[Measured] = []
        for i in range(0 if label == "60min" else reps):  # the same, sampled: the peaks
            peaks_read.append(_measure(read_cmd))
            peaks_pp.append(_measure(pp_cmd(d / f"out_{label}_m{i}")))
            shutil.rmtree(d / f"out_{label}_m{i}", ignore_errors=True)
        n = int(reads[0][3].split()[-1])
        read_wall = float(np.median([r[0] for r in reads]))
        pp_wall = float(np.median([r[0] for r in runs]))
        key = f"postprocess_process_{label}"
        common = {
            # user + system CPU of the whole process tree (its reaped workers included)
            f"{key}_cpu_s": pp_cpu / reps,
            f"{key}_read_process_cpu_s": read_cpu / reps,
            f"{key}_repeats": float(reps),
            f"{key}_run_minutes": duration_min,
            f"{key}_bag_messages": float(n),
            f"{key}_wall_s": pp_wall,
            f"{key}_msgs_per_s": n / pp_wall,
            f"{key}_read_process_wall_s": read_wall,
            f"{key}_read_process_msgs_per_s": n / read_wall,
            f"{key}_ratio_to_read_process": read_wall / pp_wall,
        }
        out.update(common)
        if not peaks_pp:
            continue
        read_one = float(np.median([r[2] for r in peaks_read]))
        pp_sum, pp_one, pp_pss, pp_head, pp_tail = (
            float(np.median([r[k] for r in peaks_pp])) for k in (1, 2, 4, 5, 6)
        )
        out.update(
            {
                f"{key}_peak_rss_tree_mb": pp_sum,
                f"{key}_peak_rss_largest_mb": pp_one,
                f"{key}_peak_pss_tree_mb": pp_pss,
                f"{key}_peak_pss_replay_mb": pp_head,
                f"{key}_peak_pss_writing_mb": pp_tail,
                f"{key}_read_process_peak_rss_mb": read_one,
            }
        )
        peaks[label] = (duration_min, pp_sum)
        pss_peaks[label] = (duration_min, pp_pss)
        phase_peaks[label] = (duration_min, pp_head, pp_tail)
    if len(peaks) == 2:
        # the summed RSS, and the PSS (a forked child's shared pages counted once)
        for kind, by_size in (("rss", peaks), ("pss", pss_peaks)):
            (m1, r1), (m2, r2) = by_size["10min"], by_size["40min"]
            growth = (r2 - r1) / (m2 - m1)
            ten_h = r2 + max(growth, 0.0) * (600.0 - m2)
            key = f"postprocess_process_peak_{kind}"
            if kind == "pss":
                # the tree's peak is the larger of the two phases' peaks, and the phase that
                # grows faster takes over on a longer run: each phase's growth and 10-hour
                # figure, the larger ones judged (a 40-minute peak in the writing can hide
                # a replay that grows faster)
                (m1, h1, t1), (m2, h2, t2) = phase_peaks["10min"], phase_peaks["40min"]
                for phase, (p1, p2) in (("replay", (h1, h2)), ("writing", (t1, t2))):
                    g = (p2 - p1) / (m2 - m1)
                    out[f"{key}_{phase}_growth_mb_per_min"] = g
                    out[f"{key}_{phase}_10h_extrapolated_mb"] = p2 + max(g, 0.0) * (600.0 - m2)
                out[f"{key}_tree_growth_mb_per_min"] = growth
                growth = max(
                    growth, *(out[f"{key}_{p}_growth_mb_per_min"] for p in ("replay", "writing"))
                )
                ten_h = max(
                    ten_h, *(out[f"{key}_{p}_10h_extrapolated_mb"] for p in ("replay", "writing"))
                )
            out[f"{key}_growth_mb_per_min"] = growth
            out[f"{key}_growth_met"] = float(growth <= TARGET_GROWTH_MB_PER_MIN)
            # a 10-hour bag is not generated: the 40-minute peak plus the growth per minute
            out[f"{key}_10h_extrapolated_mb"] = ten_h
            out[f"{key}_10h_met"] = float(ten_h <= TARGET_10H_MB)
        # the target on the one-hour bag; on a 10-minute bag the start-up (imports,
        # rclpy's parameters, ~1 s) weighs more (its ratio is reported beside)
        ratio = out["postprocess_process_60min_ratio_to_read_process"]
        out["postprocess_process_60min_ratio_met"] = float(ratio >= TARGET_RATIO)
    return out


def run(*, quick: bool = False) -> dict[str, float]:
    """Metric name -> value (rates in messages/s, times in s, errors in m)."""
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="bench_postprocess_") as tmp:
        d = Path(tmp)
        length = 200.0 if quick else 1900.0
        config = SimulationConfig(
            seed=11,
            line_length=length,
            forward_distance=length - 60.0,
            speed=1.0,
            stop_duration=10.0,
            landmarks=max(5, int(length / 50)),
            slip_episodes=4 if quick else 40,
        )
        if quick:
            config = dataclasses.replace(config, forward_distance=50.0, line_length=120.0)
        bag, settings, track = _prepare(d, config, "hour")
        read_rate, n_msgs = _read_rate(bag)
        t0 = time.perf_counter()
        report = offline.process_bag(bag, d / "e2e", settings, track=track)
        total = time.perf_counter() - t0
        # the stages one after the other (the end-to-end run overlaps some of them)
        t0 = time.perf_counter()
        raw = replay.read_encoders(bag, settings)
        t1 = time.perf_counter()
        res = replay.replay_bag(bag, track, settings, raw=raw)
        del raw
        t2 = time.perf_counter()
        methods = replay.compute_methods(res, track, settings.pipeline)
        t3 = time.perf_counter()
        if not quick:  # (quick: the end-to-end run above wrote the same outputs)
            outputs.write_outputs(d / "out" / "hour", methods, settings, replay_report=res.report())
        t4 = time.perf_counter()
        rate = n_msgs / total
        out.update(
            {
                "postprocess_bag_messages": float(n_msgs),
                "postprocess_encoder_messages": float(report.encoder_messages),
                "bag_read_msgs_per_s": read_rate,
                "bag_read_s": n_msgs / read_rate,
                "postprocess_msgs_per_s": rate,
                "postprocess_read_ratio": rate / read_rate,
                "postprocess_read_ratio_met": 1.0 if rate / read_rate >= TARGET_RATIO else 0.0,
                "postprocess_time_s": total,
                "postprocess_stage_read_raw_s": t1 - t0,
                "postprocess_stage_replay_s": t2 - t1,
                "postprocess_pipeline_us_per_encoder_msg": 1e6
                * (t2 - t1)
                / max(res.encoder_messages, 1),
                "postprocess_stage_methods_s": t3 - t2,
                "postprocess_stage_write_s": t4 - t3 if not quick else math.nan,
                "postprocess_smoothers_per_increment_us": 1e6
                * _smoother_time(res, track, settings)
                / max(len(np.asarray(res.recording.increments)), 1),
            }
        )
        del res, methods
        out.update(_accuracy(d, quick))
        out.update(_whole_process(d, quick))
    return out


def _smoother_time(res: replay.ReplayResult, track: TrackModel, settings: Any) -> float:
    from rail_localization import smoothing

    t0 = time.perf_counter()
    rec = res.recording
    smoothing.dead_reckoning(rec, track)
    smoothing.paper_smoothing(rec, track)
    smoothing.rts_smoother(rec, track, settings.pipeline)
    return time.perf_counter() - t0


if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
