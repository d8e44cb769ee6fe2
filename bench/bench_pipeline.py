"""Benchmark of one full pipeline update (encoders → s → pose with orientation and covariance).

Side by side with ``bench/reference_pose.py``, which follows the paper's Algorithm 2 literally,
on the same spline model of a line with a straight, clothoids, a 300 m arc and a 1 % grade,
surveyed every 2 m. Targets: median < 50 µs, ≥ 20× faster than the reference.
"""

from __future__ import annotations

import math
import time

import numpy as np
from numpy.typing import NDArray

from bench.reference_pose import ReferencePose, angle_deg
from rail_localization.geodesy import enu_basis, lla_to_ecef
from rail_localization.pipeline import Pipeline, PipelineConfig
from rail_localization.track import TrackModel, track_from_points

GAUGE = 1.505  # m
SPACING = 2.0  # m between surveyed points
S0 = 60.0  # m, start of the timed run
STEP = 0.02  # m per encoder update (2 m/s at 100 Hz)


def line_points() -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Left and right rail points (ECEF) of a 1.2 km line: straight, clothoid, arc, clothoid."""
    ds = 0.01
    s = np.arange(0.0, 1200.0 + ds / 2, ds)
    k_arc = 1.0 / 300.0
    kappa = np.interp(s, [0, 150, 250, 850, 950, 1200], [0, 0, k_arc, k_arc, 0, 0])
    heading = 0.4 + np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * ds)])
    grade = 0.01
    cz = 1.0 / math.sqrt(1.0 + grade**2)
    e = np.concatenate([[0.0], np.cumsum(0.5 * (np.cos(heading[1:]) + np.cos(heading[:-1])) * ds)])
    n = np.concatenate([[0.0], np.cumsum(0.5 * (np.sin(heading[1:]) + np.sin(heading[:-1])) * ds)])
    local = np.column_stack([e * cz, n * cz, grade * cz * s])
    right = local + GAUGE * np.column_stack([np.sin(heading), -np.cos(heading), 0 * s])
    pick = slice(None, None, round(SPACING / ds))
    origin = lla_to_ecef(41.15, -8.61, 120.0)
    basis = enu_basis(origin)
    return origin + local[pick] @ basis, origin + right[pick] @ basis


def _time_pipeline(track: TrackModel, n: int) -> tuple[list[float], list[tuple[float, ...]]]:
    cfg = PipelineConfig()
    pl = Pipeline(track, cfg)
    pl.initialise(s=S0, sigma=0.02)
    r = cfg.wheel_radius
    left = right = 0.0
    pl.on_joint_state(0, left, right)
    times: list[float] = []
    out: list[tuple[float, ...]] = []
    clock = time.perf_counter_ns
    s = S0
    for k in range(1, n + 1):
        left += STEP / r
        right += STEP * float(track.right_rate(s + 0.5 * STEP)) / r
        s += STEP
        t0 = clock()
        sample = pl.on_joint_state(k * 10_000_000, left, right)  # 100 Hz, int ns
        assert sample is not None
        est = pl.poses.build(sample)  # the pose stage, as the live node runs it
        times.append((clock() - t0) * 1e-3)
        out.append((est.s, *est.position, *est.quaternion))
    return times, out


def run(*, quick: bool = False) -> dict[str, float]:
    """Median µs of one full update, ours and the paper-literal reference, and their ratio."""
    left, right = line_points()
    track = track_from_points(left, right)
    n, n_ref = (1500, 60) if quick else (20000, 400)
    _time_pipeline(track, 300)  # warm-up
    times, ours = _time_pipeline(track, n)
    ref = ReferencePose(left, right, wheelbase=PipelineConfig().wheelbase, s0=S0)
    ref_times: list[float] = []
    worst_m = worst_deg = worst_s = 0.0
    clock = time.perf_counter_ns
    for k in range(n_ref):
        t0 = clock()
        s, p, q, _ = ref.update(STEP, 0.02**2)
        ref_times.append((clock() - t0) * 1e-3)
        o = ours[k]
        worst_s = max(worst_s, abs(o[0] - s))
        worst_m = max(worst_m, float(np.linalg.norm(np.asarray(o[1:4]) - p)))
        worst_deg = max(worst_deg, angle_deg(o[4:8], q))
    med = float(np.median(times))
    ref_med = float(np.median(ref_times))
    ratio = ref_med / med
    return {
        "pose_update_us": med,
        "pose_update_p90_us": float(np.percentile(times, 90)),
        "reference_pose_update_us": ref_med,
        "pose_update_speedup": ratio,
        "pose_vs_reference_max_m": worst_m,
        "pose_vs_reference_max_deg": worst_deg,
        "pose_vs_reference_max_s_m": worst_s,
        "pose_update_under_50us_met": 1.0 if med < 50.0 else 0.0,
        "pose_update_20x_reference_met": 1.0 if ratio >= 20.0 else 0.0,
    }


if __name__ == "__main__":
    for key, value in run(quick=False).items():
        print(f"{key:32s} {value:.6g}")
