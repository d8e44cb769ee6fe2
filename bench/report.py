"""Render the README's results section from `bench_results.json` (and `demo_output/`).

``python -m bench.report`` prints markdown; ``--readme README.md`` replaces the text between
``<!-- results:begin -->`` and ``<!-- results:end -->`` (and the parameter table between
``<!-- params:begin -->`` and ``<!-- params:end -->``) in that file; ``--params`` prints
only the parameter table of ``rail_localization/params.py``.

Every speed figure is shown with the baseline measured in the same run and their ratio;
every target (a ``*_met`` key) is shown as met or missed. Rows whose keys are absent from
the JSON are left out, so a partial bench run renders what it measured.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

RESULTS_BEGIN = "<!-- results:begin -->"
RESULTS_END = "<!-- results:end -->"
PARAMS_BEGIN = "<!-- params:begin -->"
PARAMS_END = "<!-- params:end -->"

Results = Mapping[str, Any]


@dataclass(frozen=True)
class Speed:
    """One speed row: a measured key, optionally its same-run baseline and a target."""

    label: str
    key: str
    unit: str
    baseline: str | None = None
    baseline_label: str = ""
    target: str = ""
    met: str | None = None
    scale: float = 1.0
    faster: bool = (
        True  # the ratio shown is baseline / measured ("× faster"), else measured / baseline
    )


SPEED: tuple[Speed, ...] = (
    Speed(
        "scalar `position(s)` + tangent",
        "scalar_position_tangent_us",
        "µs",
        "reference_position_tangent_us",
        "the paper's way (λ iteration with `quad`)",
        "≥ 20× faster",
        "scalar_speedup_met",
    ),
    Speed(
        "single-point projection",
        "projection_single_us",
        "µs",
        "reference_projection_single_us",
        "the paper's quintic with `np.roots`",
    ),
    Speed(
        "batch `project`, 100 000-point line",
        "projection_points_per_s_long_line",
        "M points/s",
        None,
        "",
        "≥ 0.5 M/s",
        "projection_points_per_s_met",
        1e-6,
    ),
    Speed("load a 100 000-point line", "load_s", "s", None, "", "< 2 s", "load_met"),
    Speed(
        "load a 10⁶-point line (two threads, best of two loads)",
        "track_1e6_load_s",
        "s",
        "track_1e6_load_one_thread_s",
        "one thread, alternating in the same run",
        "≤ 5 s",
        "track_1e6_load_met",
    ),
    Speed(
        "load a 10⁶-point line, CPU time of the process",
        "track_1e6_load_cpu_s",
        "s",
        "track_1e6_load_s",
        "wall time of the same load",
        faster=False,
    ),
    Speed(
        "peak memory loading 10⁶ points",
        "track_1e6_peak_bytes_per_point",
        "B/point",
        None,
        "",
        "≤ 500 B/point",
        "track_1e6_bytes_per_point_met",
    ),
    Speed(
        "retained memory of a 10⁶-point model",
        "track_1e6_retained_bytes_per_point",
        "B/point",
    ),
    Speed(
        "single-point projection on a 10⁶-point line",
        "track_1e6_projection_us",
        "µs",
        "track_1e3_projection_us",
        "the same on a 10³-point line",
        "≤ 1.5× (every per-update call)",
        "track_per_update_independent_of_length_met",
        faster=False,
    ),
    Speed(
        "pose solve (every output) on a 10⁶-point line",
        "track_1e6_pose_solve_us",
        "µs",
        "track_1e3_pose_solve_us",
        "the same on a 10³-point line",
        "≤ 1.5× (every per-update call)",
        "track_per_update_independent_of_length_met",
        faster=False,
    ),
    Speed(
        "slowest per-update call on 10⁶ vs 10³ points (position, `right_s`, rate, projection,"
        " pose)",
        "track_per_update_worst_long_over_short",
        "×",
        None,
        "",
        "≤ 1.5×",
        "track_per_update_independent_of_length_met",
    ),
    Speed(
        "one full update: increment → `s` → pose + covariance",
        "pose_update_us",
        "µs",
        "reference_pose_update_us",
        "the paper's Algorithm 2 literally",
        "< 50 µs",
        "pose_update_under_50us_met",
    ),
    Speed(
        "speed-up of one full update over the paper's Algorithm 2",
        "pose_update_speedup",
        "×",
        target="≥ 20×",
        met="pose_update_20x_reference_met",
    ),
    Speed(
        "`localizer` at 1 kHz, messages answered (min over runs; the rest coalesced)",
        "node_processed_ratio",
        "%",
        "node_baseline_relay_processed_ratio",
        "bare rclpy relay",
        scale=100.0,
        faster=False,
    ),
    Speed(
        "`localizer` at 1 kHz, latency p99 to the first answer reflecting a message "
        "(median over runs)",
        "node_latency_p99_ms",
        "ms",
        "node_baseline_relay_latency_p99_ms",
        "bare rclpy relay",
        "≤ 1.5× relay",
        "node_latency_p99_within_1p5x_relay_met",
        faster=False,
    ),
    Speed(
        "`localizer` at 1 kHz, runs with p99 ≤ 1.5× the relay's",
        "node_runs_within_1p5x_relay",
        "runs",
        "node_runs",
        "runs measured",
        "every run",
        faster=False,
    ),
    Speed(
        "`localizer` at 1 kHz, latency p99 of the answered messages (median over runs)",
        "node_answered_latency_p99_ms",
        "ms",
        "node_baseline_relay_answered_latency_p99_ms",
        "bare rclpy relay",
        faster=False,
    ),
    Speed(
        "`localizer` at 1 kHz, latency p50",
        "node_latency_p50_ms",
        "ms",
        "node_baseline_relay_latency_p50_ms",
        "bare rclpy relay",
        "p99 < 2 ms",
        "node_latency_p99_under_2ms_met",
        faster=False,
    ),
    Speed(
        "`localizer` at 200 Hz, latency p99",
        "node_200hz_latency_p99_ms",
        "ms",
        "node_baseline_relay_200hz_latency_p99_ms",
        "bare rclpy relay",
        "every message answered",
        "node_all_answered_200hz_met",
        faster=False,
    ),
    Speed(
        "`localizer` at 1 kHz, CPU per message, whole process (user + system, median over runs)",
        "node_cpu_us_per_msg",
        "µs",
        "node_baseline_relay_cpu_us_per_msg",
        "bare rclpy relay",
        faster=False,
    ),
    Speed(
        "`localizer` encoder handler in-process, CPU per message",
        "node_callback_us_per_msg",
        "µs",
        "node_baseline_relay_callback_us_per_msg",
        "the relay's callback",
        faster=False,
    ),
    Speed(
        "`localizer` resident memory at the end",
        "node_rss_end_mb",
        "MB",
        "node_rss_start_mb",
        "at the start",
        "no growth",
        "node_rss_no_growth_met",
        faster=False,
    ),
    Speed(
        "`postprocess`, a one-hour run, end to end",
        "postprocess_msgs_per_s",
        "k msg/s",
        "bag_read_msgs_per_s",
        "rosbags read + deserialise",
        "≥ 0.6× the baseline",
        "postprocess_read_ratio_met",
        1e-3,
        faster=False,
    ),
    Speed(
        "`postprocess` as a whole process, a 10-minute run",
        "postprocess_process_10min_msgs_per_s",
        "k msg/s",
        "postprocess_process_10min_read_process_msgs_per_s",
        "a process that only reads the bag with rosbags",
        scale=1e-3,
        faster=False,
    ),
    Speed(
        "`postprocess` peak memory (process tree), a 10-minute run",
        "postprocess_process_10min_peak_rss_tree_mb",
        "MB",
        "postprocess_process_10min_read_process_peak_rss_mb",
        "the rosbags read process",
        faster=False,
    ),
    Speed(
        "`postprocess` as a whole process, a 40-minute run",
        "postprocess_process_40min_msgs_per_s",
        "k msg/s",
        "postprocess_process_40min_read_process_msgs_per_s",
        "a process that only reads the bag with rosbags",
        scale=1e-3,
        faster=False,
    ),
    Speed(
        "`postprocess` as a whole process, a one-hour run (the issue's measurement)",
        "postprocess_process_60min_msgs_per_s",
        "k msg/s",
        "postprocess_process_60min_read_process_msgs_per_s",
        "a process that only reads the bag with rosbags",
        "≥ 0.6× the baseline",
        "postprocess_process_60min_ratio_met",
        scale=1e-3,
        faster=False,
    ),
    Speed(
        "`postprocess` peak memory (process tree), a 40-minute run",
        "postprocess_process_40min_peak_rss_tree_mb",
        "MB",
        "postprocess_process_40min_read_process_peak_rss_mb",
        "the rosbags read process",
        faster=False,
    ),
    Speed(
        "`postprocess` peak memory growth with run length",
        "postprocess_process_peak_rss_growth_mb_per_min",
        "MB/min",
        target="≤ 1 MiB/min",
        met="postprocess_process_peak_rss_growth_met",
    ),
    Speed(
        "`postprocess` peak memory (process tree), a 10-hour run, extrapolated",
        "postprocess_process_peak_rss_10h_extrapolated_mb",
        "MB",
        target="≤ 1 GB",
        met="postprocess_process_peak_rss_10h_met",
    ),
    Speed(
        "`postprocess` peak memory growth, replay phase (process tree PSS)",
        "postprocess_process_peak_pss_replay_growth_mb_per_min",
        "MB/min",
    ),
    Speed(
        "`postprocess` peak memory growth, writing phase (process tree PSS)",
        "postprocess_process_peak_pss_writing_growth_mb_per_min",
        "MB/min",
    ),
    Speed(
        "`postprocess` peak memory growth with run length (process tree PSS; the largest of "
        "the whole run's and the two phases')",
        "postprocess_process_peak_pss_growth_mb_per_min",
        "MB/min",
        target="≤ 1 MiB/min",
        met="postprocess_process_peak_pss_growth_met",
    ),
    Speed(
        "`postprocess` peak memory (process tree PSS), a 10-hour run, extrapolated",
        "postprocess_process_peak_pss_10h_extrapolated_mb",
        "MB",
        target="≤ 1 GB",
        met="postprocess_process_peak_pss_10h_met",
    ),
    Speed(
        "`simulate`, bag writing per message",
        "simulation_write_us_per_msg",
        "µs",
        "simulation_baseline_int32_us_per_msg",
        "bare rosbags Int32 writing",
        faster=False,
    ),
    Speed(
        "`simulate`, the default run",
        "simulation_total_s",
        "s",
        None,
        "",
        "≤ 10 s",
        "simulation_generation_target_met",
    ),
    Speed(
        "design alignment: load a 22 km LandXML line",
        "design_load_s",
        "s",
        None,
        "",
        "≤ 2 s",
        "design_load_met",
    ),
    Speed(
        "design model: scalar position + tangent",
        "design_position_tangent_us",
        "µs",
        "survey_position_tangent_us",
        "a 5 m survey-point model of the same line",
        "≤ 1.5×",
        "design_update_cost_met",
        faster=False,
    ),
    Speed(
        "design model: single-point projection",
        "design_project_us",
        "µs",
        "survey_project_us",
        "a 5 m survey-point model of the same line",
        faster=False,
    ),
    Speed(
        "network: load the 74-track airport network",
        "network_load_s",
        "s",
        "reference_json_parse_s",
        "`json.loads` of the file",
        "≤ 1 s",
        "network_load_met",
        faster=False,
    ),
    Speed(
        "network: nearest-track projection",
        "network_projection_points_per_s",
        "k points/s",
        "reference_network_vertex_query_points_per_s",
        "a bare nearest-vertex k-d tree query",
        "≥ 200 k/s",
        "network_projection_rate_met",
        1e-3,
        faster=False,
    ),
)

METHOD_LABELS = (
    ("dead_reckoning", "dead reckoning"),
    ("live_filter", "live filter (`localizer` over DDS)"),
    ("filtered", "forward filter (replayed)"),
    ("calibrated", "paper's calibration"),
    ("smoothed", "paper's smoothing"),
    ("rts", "RTS smoother"),
)


def _num(value: Any, digits: int = 3) -> str:
    """A figure with `digits` significant digits; '–' when missing or not finite."""
    if value is None:
        return "–"
    x = float(value)
    if not math.isfinite(x):
        return "–"
    if abs(x) >= 10**digits:
        return f"{x:,.0f}".replace(",", " ")
    if x != 0 and abs(x) < 10 ** -(digits + 1):
        return f"{x:.{digits}g}"
    return f"{x:.{digits}g}" if abs(x) >= 1 else f"{x:.{digits}f}".rstrip("0").rstrip(".")


def _unit(number: str, unit: str) -> str:
    return f"{number}{unit}" if unit in ("×", "%") else f"{number} {unit}"


def _met(results: Results, key: str | None) -> str:
    if key is None or key not in results:
        return ""
    return "met" if float(results[key]) >= 1.0 else "**missed**"


def _table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


def speed_table(results: Results) -> list[str]:
    """Speed rows present in `results`, each with its same-run baseline and ratio."""
    rows = []
    for row in SPEED:
        if row.key not in results:
            continue
        value = float(results[row.key])
        base = ratio = "–"
        if row.baseline and row.baseline in results:
            b = float(results[row.baseline])
            base = f"{_unit(_num(b * row.scale), row.unit)}: {row.baseline_label}"
            if b > 0 and value > 0 and math.isfinite(b) and math.isfinite(value):
                ratio = (
                    f"{b / value:.1f}× faster" if row.faster else f"{value / b:.2f}× the baseline"
                )
        rows.append(
            [
                row.label,
                _unit(_num(value * row.scale), row.unit),
                base,
                ratio,
                row.target or "–",
                _met(results, row.met) or "–",
            ]
        )
    if not rows:
        return []
    return _table(["benchmark", "measured", "baseline, same run", "ratio", "target", ""], rows)


def accuracy_table(results: Results) -> list[str]:
    """`bench_accuracy`: per survey and model, gains over dead reckoning and the floor."""
    rows = []
    for survey, survey_label in (("default", "30 m, 2 cm"), ("dense", "10 m, 5 mm")):
        for variant, limit in (("interpolating", "1_0"), ("survey_sigma", "0_5")):
            p = f"accuracy_{survey}_{variant}"
            if f"{p}_best_gain" not in results:
                continue
            targets = [
                ("smoothing ≥ 10×", f"{p}_smoothing_10x_met"),
                ("best ≥ 20×", f"{p}_best_20x_met"),
                ("best ≤ 1.5× floor", f"{p}_best_within_1_5_floor_met"),
                (
                    f"orientation < {limit.replace('_', '.')}°",
                    f"{p}_orientation_under_{limit}_deg_met",
                ),
            ]
            rows.append(
                [
                    f"{survey} ({survey_label})",
                    f"`{variant}`",
                    f"{_num(results.get(f'{p}_dead_reckoning_position_rms_m'))} m",
                    f"{_num(results.get(f'{p}_model_floor_rms_m'))} m",
                    f"{_num(results[f'{p}_smoothing_gain'])}×",
                    f"{_num(results[f'{p}_best_gain'])}×",
                    f"{_num(results.get(f'{p}_best_over_floor'))}",
                    f"{_num(results.get(f'{p}_orientation_max_deg'))}°",
                    ", ".join(f"{t} {_met(results, k)}" for t, k in targets if k in results),
                ]
            )
    if not rows:
        return []
    return _table(
        [
            "survey",
            "model",
            "dead reckoning RMS",
            "model floor RMS",
            "paper's smoothing / DR",
            "best / DR",
            "best / floor",
            "orientation max (best)",
            "targets",
        ],
        rows,
    )


def _shape_row(results: Results, kind: str, label: str, p: str, dr: float | None) -> list[str]:
    err = results[f"{p}_error_2km_m"]
    gain = results.get(f"{p}_gain_2km")
    if gain is None and dr:
        gain = dr / max(float(err), 1e-9)
    inside = results.get(f"{p}_inside_3sigma")
    return [
        kind,
        label,
        f"{_num(err)} m",
        f"{_num(gain)}×",
        f"{_num(results.get(f'{p}_rms_m'))} m",
        f"{_num(100 * float(inside))} %" if inside is not None else "–",
        _num(results.get(f"{p}_fixes_per_run")),
    ]


def shape_table(results: Results) -> list[str]:
    """`bench_shape`: along-track error 2 km into a tunnel without landmarks, by the
    stand-alone harness and through the `Pipeline` (with RTS over its recording)."""
    rows = []
    for kind in ("curved", "straight"):
        dr_key = f"shape_{kind}_dead_reckoning_error_2km_m"
        dr = float(results[dr_key]) if dr_key in results else None
        for mode, label in (
            ("dead_reckoning", "dead reckoning"),
            ("encoders", "encoders-only shape matching"),
            ("imu", "encoders + gyro"),
        ):
            p = f"shape_{kind}_{mode}"
            if f"{p}_error_2km_m" in results:
                rows.append(_shape_row(results, kind, label, p, dr))
        for mode, label in (("encoders", "encoders only"), ("imu", "encoders + gyro")):
            p = f"shape_pipeline_{kind}_{mode}"
            if f"{p}_error_2km_m" in results:
                rows.append(_shape_row(results, kind, f"`Pipeline`, {label}", p, dr))
            if f"{p}_rts_error_2km_m" in results:
                rts = {
                    f"{p}_rts_error_2km_m": results[f"{p}_rts_error_2km_m"],
                    f"{p}_rts_rms_m": results.get(f"{p}_rts_rms_m"),
                }
                rows.append(_shape_row(rts, kind, "RTS over that recording", f"{p}_rts", dr))
    if not rows:
        return []
    lines = _table(
        [
            "tunnel",
            "method",
            "error 2 km in",
            "vs dead reckoning",
            "RMS in tunnel",
            "inside 3σ",
            "shape fixes per run",
        ],
        rows,
    )
    targets = [
        ("encoders-only ≥ 3×", "shape_curved_encoders_3x_met"),
        ("with gyro ≥ 5×", "shape_curved_imu_5x_met"),
        ("`Pipeline` encoders-only ≥ 3×", "shape_pipeline_curved_encoders_3x_met"),
        ("`Pipeline` with gyro ≥ 5×", "shape_pipeline_curved_imu_5x_met"),
        ("RTS no worse", "shape_pipeline_rts_no_worse_met"),
        ("straight tunnel no worse", "shape_straight_no_worse_met"),
        ("≥ 95 % inside 3σ", "shape_inside_3sigma_95_met"),
    ]
    seeds = results.get("shape_seeds")
    lines += ["", f"Mean over {_num(seeds)} seeds. Targets: " if seeds else "Targets: "]
    lines[-1] += "; ".join(f"{t} {_met(results, k)}" for t, k in targets if k in results) + "."
    return lines


TURNOUT_TYPES = (
    ("190_1_9", "190-1:9", 15),
    ("300_1_9", "300-1:9", 15),
    ("500_1_12", "500-1:12", 30),
    ("760_1_14", "760-1:14", 30),
)


def _share(results: Results, key: str) -> str:
    return f"{_num(100 * float(results[key]))} %" if key in results else "–"


def turnout_table(results: Results) -> list[str]:
    """`bench_turnout`: the branch at a facing turnout from the two encoders alone."""
    if "turnout_correct_within_d_share" not in results:
        return []
    rows = []
    for tag, name, d in TURNOUT_TYPES:
        p = f"turnout_{tag}"
        if f"{p}_correct_share" in results:
            rows.append(
                [
                    f"R {name}",
                    f"{d} m",
                    _share(results, f"{p}_correct_share"),
                    f"{_num(results.get(f'{p}_decision_median_m'))} m",
                    f"{_num(results.get(f'{p}_decision_max_m'))} m",
                ]
            )
    lines = _table(
        ["turnout", "D", "correct leg within D", "median distance to decision", "max"], rows
    )
    r = results
    lines += [
        "",
        f"{_num(r.get('turnout_passages'))} facing passages, half diverging, left and right"
        " hand, 1–4 m/s, default radius error and slip, a ±0.3 % right/left mismatch"
        " calibrated online (largest ratio error after calibration"
        f" {_num(1e2 * float(r.get('turnout_calibration_ratio_error_max', math.nan)))} %)."
        f" Wrong decisions {_num(r.get('turnout_wrong_decisions'))}"
        f" (uncorrected {_num(r.get('turnout_uncorrected'))}, largest distance to correction"
        f" {_num(r.get('turnout_correction_distance_max_m'))} m); distance on a wrong track"
        f" past the turnout {_share(r, 'turnout_wrong_track_share_outside')}; undecided"
        f" {_num(r.get('turnout_undecided'))}. Trailing moves certain from the topology:"
        f" {_share(r, 'turnout_trailing_certain_share')}. Without the per-wheel calibration"
        f" (same run): {_share(r, 'turnout_uncalibrated_correct_within_d_share')} correct"
        f" within D, {_num(r.get('turnout_uncalibrated_wrong_decisions'))} wrong decisions.",
    ]
    if "turnout_stress_passages" in r:
        lines[-1] += (
            f" Stress, {_num(r['turnout_stress_passages'])} passages at 5× the slip rate:"
            f" {_share(r, 'turnout_stress_correct_within_d_share')} correct within D,"
            f" wrong decisions {_num(r.get('turnout_stress_wrong_decisions'))} (uncorrected"
            f" {_num(r.get('turnout_stress_uncorrected'))}, largest distance to correction"
            f" {_num(r.get('turnout_stress_correction_distance_max_m'))} m)."
        )
    if "turnout_pipeline_passages" in r:

        def cell(tag: str, key: str, scale: float, unit: str) -> str:
            return f"{_num(scale * float(r.get(f'turnout_pose_{tag}_{key}', math.nan)))} {unit}"

        smoothed = "turnout_pose_smoothed_position_rms_ratio" in r
        pose = [
            [
                what,
                cell("net", key, scale, unit),
                cell("single", key, scale, unit),
                f"{_num(r.get(f'turnout_pose_{ratio}_rms_ratio'))}×",
            ]
            + (
                [
                    cell("smoothed", key, scale, unit),
                    cell("single_smoothed", key, scale, unit),
                    f"{_num(r.get(f'turnout_pose_smoothed_{ratio}_rms_ratio'))}×",
                ]
                if smoothed
                else []
            )
            for what, key, scale, unit, ratio in (
                ("position RMS", "position_rms_m", 1.0, "m", "position"),
                ("cross-track RMS", "cross_track_rms_m", 1e3, "mm", "cross_track"),
                ("orientation RMS", "orientation_rms_deg", 1.0, "°", "orientation"),
            )
        ]
        head = ["pose error", "network live", "single track live", "ratio"]
        if smoothed:
            head += ["network post-processed", "single track post-processed", "ratio"]
        pose_n = r.get("turnout_pipeline_pose_passages", r["turnout_pipeline_passages"])
        lines += [
            "",
            f"Through `NetworkPipeline` ({_num(r['turnout_pipeline_passages'])} facing passages,"
            " every type, half diverging, encoders only, the mismatch learnt on the approach):"
            f" correct leg {_share(r, 'turnout_pipeline_correct_share')} (the tracker's plain"
            " wheel-difference term alone, on"
            f" {_num(r.get('turnout_pipeline_tracker_term_passages'))}:"
            f" {_share(r, 'turnout_pipeline_tracker_term_correct_share')}), decided after"
            f" {_num(r.get('turnout_pipeline_decision_median_m'))} m (median),"
            f" {_num(r.get('turnout_pipeline_decision_max_m'))} m (max).",
        ]
        if "turnout_pipeline_r_le_300_correct_15m_share" in r:
            lines[-1] += (
                " R ≤ 300 m within 15 m"
                f" {_share(r, 'turnout_pipeline_r_le_300_correct_15m_share')}, R ≥ 500 m within"
                f" 30 m {_share(r, 'turnout_pipeline_r_ge_500_correct_30m_share')}; wrong"
                f" decisions {_num(r.get('turnout_pipeline_wrong_decisions'))} (uncorrected"
                f" {_num(r.get('turnout_pipeline_uncorrected'))}); distance on a wrong track"
                f" past the turnout {_share(r, 'turnout_pipeline_wrong_track_share_outside')}."
            )
        lines += [
            "",
            f"The 6-DoF pose through the turnout ({_num(pose_n)} of these passages, toe − 5 m"
            " … toe + 60 m) against a single-track `Pipeline` on the true leg fed the same"
            " encoder data: live (while undecided: weighted over the legs), and"
            " post-processed (the network's `smoothed` method along its final path against"
            " the single track's RTS smoother)"
            + (
                f"; the post-processed path on the true leg in"
                f" {_share(r, 'turnout_pose_smoothed_true_leg_share')} of the passages:"
                if smoothed
                else ":"
            ),
            "",
            *_table(head, pose),
        ]
        if "turnout_pose_best_leg_cross_track_rms_ratio" in r:
            lines += [
                "",
                "Cross-track RMS ratio of the alternatives in the same run: the best leg alone"
                f" {_num(r.get('turnout_pose_best_leg_cross_track_rms_ratio'))}×, equal weight"
                f" per leg {_num(r.get('turnout_pose_midway_cross_track_rms_ratio'))}×; the"
                f" weighted pose without the {_num(r.get('turnout_pose_toe_slip_passages'))}"
                " passages with a slip episode within D m of the toe"
                f" {_num(r.get('turnout_pose_no_toe_slip_cross_track_rms_ratio'))}×.",
            ]
    if "turnout_pipeline_fix_after_switch_passages" in r:
        lines += [
            "",
            f"With a fix within 100 m after the toe"
            f" ({_num(r['turnout_pipeline_fix_after_switch_passages'])} passages, half one"
            " landmark fix, half GNSS at 1 Hz): correct leg"
            f" {_share(r, 'turnout_pipeline_fix_after_switch_correct_share')}; with no"
            " wheel-difference evidence (the fix alone)"
            f" {_share(r, 'turnout_pipeline_fix_only_correct_share')}.",
        ]
    targets = [
        ("R ≤ 300 m ≥ 99.5 % within 15 m", "turnout_r_le_300_15m_met"),
        ("R ≥ 500 m ≥ 99.5 % within 30 m", "turnout_r_ge_500_30m_met"),
        ("wrong decisions corrected within 50 m", "turnout_corrected_50m_met"),
        ("wrong track ≤ 0.1 %", "turnout_wrong_track_met"),
        ("calibration ≤ 0.05 %", "turnout_calibration_met"),
        ("pose within 2× the single track", "turnout_pose_within_2x_met"),
        ("post-processed pose within 2× the single track", "turnout_pose_smoothed_within_2x_met"),
        ("NetworkPipeline R ≤ 300 m within 15 m", "turnout_pipeline_r_le_300_15m_met"),
        ("NetworkPipeline R ≥ 500 m within 30 m", "turnout_pipeline_r_ge_500_30m_met"),
        ("NetworkPipeline corrected within 50 m", "turnout_pipeline_corrected_50m_met"),
        ("NetworkPipeline wrong track ≤ 0.1 %", "turnout_pipeline_wrong_track_met"),
        (
            "with a fix within 100 m after the switch 100 %",
            "turnout_pipeline_fix_after_switch_correct_share_100_met",
        ),
    ]
    lines += [
        "",
        "Targets: "
        + "; ".join(f"{t} {_met(results, k)}" for t, k in targets if k in results)
        + ".",
    ]
    return lines


def design_lines(results: Results) -> list[str]:
    """`bench_design`: the bundled design line end to end."""
    keys = (
        "design_e2e_floor_mm",
        "design_e2e_best_mm",
        "design_e2e_survey_point_floor_mm",
        "design_e2e_best_precise_landmarks_mm",
        "design_rail_max_error_mm",
    )
    if not any(k in results for k in keys):
        return []
    rows: list[tuple[str, str, str | None]] = [
        ("model rails vs the design (max)", "design_rail_max_error_mm", "design_rails_1mm_met"),
        ("model floor, design model", "design_e2e_floor_mm", "design_e2e_floor_met"),
        ("best method, design model", "design_e2e_best_mm", None),
        (
            "model floor, 30 m survey-point model of the same run",
            "design_e2e_survey_point_floor_mm",
            None,
        ),
        ("best method, 10× more precise landmarks", "design_e2e_best_precise_landmarks_mm", None),
    ]
    return _table(
        ["design line (simulated trolley-survey run)", "mm", ""],
        [
            [label, _num(results[k]), _met(results, m) or "–"]
            for label, k, m in rows
            if k in results
        ],
    )


def network_lines(results: Results) -> list[str]:
    """`bench_network`: the GNSS logs matched on the airport network."""
    logs = sorted(
        {
            k[len("log_") : -len("_sequence_equal")]
            for k in results
            if k.startswith("log_")
            and k.endswith("_sequence_equal")
            and not k.endswith("_filtered_sequence_equal")
        }
    )
    if not logs:
        return []
    rows = []
    for log in logs:
        p = f"log_{log}"
        rows.append(
            [
                log,
                "yes" if float(results[f"{p}_sequence_equal"]) >= 1 else "**no**",
                f"{_num(100 * float(results.get(f'{p}_rtk_within_2m', math.nan)))} %",
                f"{_num(100 * float(results.get(f'{p}_rtk_within_2m_of_any_track', math.nan)))} %",
                f"{_num(results.get(f'{p}_rtk_median_distance_m'))} m",
                f"{_num(results.get(f'{p}_match_s'))} s",
            ]
        )
    lines = _table(
        [
            "GNSS log",
            "track sequence = expected",
            "RTK fixes within 2 m of the path",
            "… of any track (upper bound)",
            "RTK median distance",
            "matching time",
        ],
        rows,
    )
    targets = [
        ("every sequence", "logs_sequence_met"),
        ("95 % within 2 m", "logs_rtk_within_2m_met"),
    ]
    lines += [
        "",
        "Targets: "
        + "; ".join(f"{t} {_met(results, k)}" for t, k in targets if k in results)
        + ".",
    ]
    return lines


NETWORK_SIM_ROWS = (
    ("junction_gnss", "(a) junction, GNSS before and after the switch"),
    ("junction_landmarks", "(b) junction, landmarks only"),
    ("junction_tunnel", "(c) junction in a tunnel, GNSS on the approach only"),
    ("junction_tunnel_distance_only", "(c) the same, wheel difference off: distance alone"),
    ("double_track_gnss", "(d) double track, crossover, GNSS"),
    ("double_track_landmarks", "(d) double track, crossover, landmarks only"),
    ("station_gnss", "(e) station, siding, GNSS"),
    ("station_landmarks", "(e) station, siding, landmarks only"),
)


def network_sim_lines(results: Results) -> list[str]:
    """`bench_network_sim`: simulated runs through networks, post-processed on the network."""
    rows = []
    for key, label in NETWORK_SIM_ROWS:
        p = f"network_sim_{key}"
        if f"{p}_sequence_equal" not in results:
            continue
        met_key = next(
            (k for k in (f"{p}_switch_ways_100_met", f"{p}_branch_found_met") if k in results),
            None,
        )
        target = "branch found" if met_key and met_key.endswith("branch_found_met") else "100 %"
        rows.append(
            [
                label,
                _num(results.get(f"{p}_seeds")),
                f"{_num(100 * float(results.get(f'{p}_switch_ways_correct', math.nan)))} % "
                f"of {_num(results.get(f'{p}_switch_passages'))}",
                f"{_num(100 * float(results[f'{p}_sequence_equal']))} %",
                f"{_num(100 * float(results.get(f'{p}_filtered_sequence_equal', math.nan)))} %",
                f"{_num(100 * float(results.get(f'{p}_wrong_track_fraction', math.nan)))} %",
                f"{_num(100 * float(results.get(f'{p}_smoothed_position_rms_m', math.nan)))} cm",
                f"{_num(100 * float(results.get(f'{p}_filtered_position_rms_m', math.nan)))} cm",
                f"{target} {_met(results, met_key)}".strip(),
            ]
        )
    if not rows:
        return []
    return _table(
        [
            "scenario",
            "seeds",
            "switch passages with the correct way (smoothed)",
            "sequence = truth (smoothed)",
            "… (filtered)",
            "time on a wrong track (smoothed)",
            "position RMS smoothed",
            "position RMS filtered",
            "target",
        ],
        rows,
    )


def summary_table(summary: Mapping[str, Any]) -> list[str]:
    """A `summary.json` (`make demo`, `postprocess` with ground truth) as a table."""
    methods = summary.get("methods", {})
    dr = methods.get("dead_reckoning", {}).get("position_rms_m")
    rows = []
    for key, label in METHOD_LABELS:
        st = methods.get(key)
        if not st:
            continue
        rms = float(st["position_rms_m"])
        gain = f"{dr / rms:.1f}×" if dr and rms > 0 else "–"
        rows.append(
            [
                label,
                f"{rms:.4f}",
                f"{float(st['position_max_m']):.4f}",
                f"{float(st['orientation_max_deg']):.2f}",
                gain,
            ]
        )
    floor = summary.get("model_floor_rms_m")
    if floor is not None:
        rows.append(
            ["model floor (a perfect `s` on this model)", f"{float(floor):.4f}", "", "", ""]
        )
    return _table(
        ["method", "position RMS m", "position max m", "orientation max °", "vs dead reckoning"],
        rows,
    )


def design_demo_table(summary: Mapping[str, Any]) -> list[str]:
    """`demo_output/design_summary.json`: one run, post-processed with the design and with
    its survey points (or, in the `summary.json` shape, as `summary_table`)."""
    tracks = summary.get("tracks")
    if not isinstance(tracks, Mapping):
        return summary_table(summary)
    labels = {"design": "design alignment", "survey_points": "survey points"}
    run = summary.get("run", {})
    lines = []
    if run:
        text = f"One run on `{summary.get('design_file', 'the design')}`"
        if "forward_distance" in run:
            text += f", {_num(run['forward_distance'])} m out and back"
        if "speed" in run:
            text += f" at {_num(run['speed'])} m/s"
        lines += [text + ", survey-trolley errors, post-processed with each track model:", ""]
    rows = []
    for key, t in tracks.items():
        rows.append(
            [
                labels.get(str(key), str(key)),
                f"{1e3 * float(t['model_floor_rms_m']):.4f}",
                f"`{t.get('best_method', '–')}`",
                f"{1e3 * float(t['best_position_rms_m']):.1f}",
                f"{1e3 * float(t['best_position_max_m']):.1f}",
            ]
        )
    return lines + _table(
        ["track model", "model floor RMS mm", "best method", "RMS mm", "max mm"], rows
    )


def targets_line(results: Results) -> list[str]:
    """Every target (`*_met` key) of the run, missed ones first, by its key."""
    targets = sorted(k for k in results if k.endswith("_met"))
    if not targets:
        return []
    missed = [k for k in targets if float(results[k]) < 1.0]
    met = [k for k in targets if k not in missed]
    lines = [f"Targets met: {len(met)} of {len(targets)}."]
    if missed:
        lines.append("Missed: " + ", ".join(f"`{k}`" for k in missed) + ".")
    if met:
        lines.append("Met: " + ", ".join(f"`{k}`" for k in met) + ".")
    return [" ".join(lines)]


def render(
    results: Results | None,
    demo: Mapping[str, Any] | None = None,
    design_demo: Mapping[str, Any] | None = None,
) -> str:
    """The whole results section as markdown (without the markers)."""
    out: list[str] = []
    if demo:
        out += ["### Accuracy on the bundled line (`make demo`)", "", *summary_table(demo), ""]
    if design_demo:
        out += [
            "### Accuracy on the bundled design line (`make demo`)",
            "",
            *design_demo_table(design_demo),
            "",
        ]
    if results:
        meta = []
        if results.get("quick"):
            meta.append("**quick smoke run** (`--quick`): not representative")
        if "node_load_average_1min" in results:
            meta.append(
                f"load average during the node bench {_num(results['node_load_average_1min'])}"
            )
        if results.get("failed_parts"):
            meta.append("failed parts: " + ", ".join(results["failed_parts"]))
        if meta:
            out += ["Bench run: " + "; ".join(meta) + ".", ""]
        for title, lines in (
            ("### Accuracy targets (`make bench`, `bench_accuracy`)", accuracy_table(results)),
            ("### Speed (`make bench`)", speed_table(results)),
            ("### Tunnels without landmarks (`bench_shape`)", shape_table(results)),
            ("### Design alignment (`bench_design`)", design_lines(results)),
            ("### GNSS logs on a track network (`bench_network`)", network_lines(results)),
            ("### Simulated networks (`bench_network_sim`)", network_sim_lines(results)),
            (
                "### Turnouts: the branch from the two encoders (`bench_turnout`)",
                turnout_table(results),
            ),
        ):
            if lines:
                out += [title, "", *lines, ""]
        out += targets_line(results)
    if not out:
        out = [
            "No results yet: run `make demo` and `make bench`, then "
            "`python -m bench.report --readme README.md`."
        ]
    return "\n".join(out).rstrip() + "\n"


def params_table() -> str:
    """The parameter table of both nodes, from `rail_localization.params.PARAMETERS`."""
    from rail_localization import params

    rows = []
    for p in params.PARAMETERS:
        if p.required:
            default = "required"
        elif not p.has_default:
            default = "unset"
        elif p.type is tuple:
            default = "[" + ", ".join(_plain(v) for v in p.default) + "]"
        elif p.type is bool:
            default = "true" if p.default else "false"
        elif p.default == "":
            default = '""'
        else:
            default = _plain(p.default)
        kind = {bool: "bool", int: "int", float: "double", str: "string"}.get(p.type)
        if p.type is tuple:
            kind = f"double[{p.length}]"
        unit = p.unit if p.unit not in ("", "1") else "–"
        ro = "" if p.read_only else " (changeable at run time)"
        rows.append(
            [
                f"`{p.name}`",
                str(kind),
                unit,
                f"`{default}`" if default not in ("required", "unset") else default,
                f"{p.description}; {p.expected()}{ro}",
            ]
        )
    return (
        "\n".join(_table(["name", "type", "unit", "default", "meaning (valid values)"], rows))
        + "\n"
    )


def _plain(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)
    return str(value)


def replace_between(text: str, begin: str, end: str, body: str) -> str:
    """`text` with everything between the markers `begin` and `end` replaced by `body`."""
    i, j = text.find(begin), text.find(end)
    if i < 0 or j < 0 or j < i:
        raise ValueError(f"markers {begin} … {end} not found in order")
    return text[: i + len(begin)] + "\n" + body.rstrip("\n") + "\n" + text[j:]


def _read_json(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text()) if path.is_file() else None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m bench.report",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--results", type=Path, default=Path("bench_results.json"))
    ap.add_argument(
        "--demo",
        type=Path,
        default=Path("demo_output"),
        help="directory with summary.json and design_summary.json",
    )
    ap.add_argument("--readme", type=Path, help="replace the marked sections of this file")
    ap.add_argument("--params", action="store_true", help="print the parameter table only")
    args = ap.parse_args(argv)
    if args.params:
        sys.stdout.write(params_table())
        return 0
    body = render(
        _read_json(args.results),
        _read_json(args.demo / "summary.json"),
        _read_json(args.demo / "design_summary.json"),
    )
    if args.readme is None:
        sys.stdout.write(body)
        return 0
    text = args.readme.read_text()
    text = replace_between(text, RESULTS_BEGIN, RESULTS_END, body)
    text = replace_between(text, PARAMS_BEGIN, PARAMS_END, params_table())
    args.readme.write_text(text)
    print(f"updated {args.readme}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
