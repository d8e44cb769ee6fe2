"""Issue 5 benchmark: generating the simulated run (core + bag) and scoring it.

Metrics: wall time of ``simulate()`` (the arrays), of writing the bag, and of the whole
``simulate`` command path; the per-message cost of writing against the baseline of bare
rosbags serialisation + write of the same number of ``std_msgs/Int32`` in the same run;
the time to score a trajectory (evaluation + model floor); and the model floor itself.
Target (issue 5): the default paper-like run is generated in a few seconds (≤ 10 s).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

GENERATION_TARGET_S = 10.0


def _baseline_write(path: Path, n: int) -> float:
    from rail_localization import bag_io

    t = time.perf_counter()
    with bag_io.BagWriter(path) as w:
        w.add_topic("/x", bag_io.INT32)
        for i in range(n):
            w.write("/x", i, bag_io.int32_msg(i))
    return time.perf_counter() - t


def run(*, quick: bool = False) -> dict[str, float]:
    """Measure; ``quick`` uses a 20 m run instead of the paper's 220 m."""
    from rail_localization.evaluation import Trajectory, model_floor, trajectory_errors
    from rail_localization.nodes.simulate import initial_track_distance, write_bag, write_track_file
    from rail_localization.simulation import SimulationConfig, simulate
    from rail_localization.track import load_track

    cfg = SimulationConfig(forward_distance=20.0) if quick else SimulationConfig()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        t0 = time.perf_counter()
        run_ = simulate(cfg)
        t1 = time.perf_counter()
        counts = write_bag(run_, d / "bag")
        t2 = time.perf_counter()
        write_track_file(run_, d / "track.yaml")
        initial_track_distance(run_, d / "track.yaml")
        t3 = time.perf_counter()
        n = sum(counts.values())
        base = _baseline_write(d / "baseline", n)
        track = load_track(d / "track.yaml")
        truth = Trajectory.from_arrays(
            run_.truth.stamps, run_.truth.positions, run_.truth.quaternions
        )
        t4 = time.perf_counter()
        floor = model_floor(track, truth, wheelbase=cfg.wheelbase)
        trajectory_errors(truth, truth)
        t5 = time.perf_counter()
    total = t3 - t0
    st = floor.stats()
    return {
        "simulation_core_s": t1 - t0,
        "simulation_bag_write_s": t2 - t1,
        "simulation_total_s": total,
        "simulation_messages": float(n),
        "simulation_write_us_per_msg": 1e6 * (t2 - t1) / n,
        "simulation_baseline_int32_us_per_msg": 1e6 * base / n,
        "simulation_write_vs_baseline_ratio": (t2 - t1) / base,
        "evaluation_score_s": t5 - t4,
        "model_floor_rms_m": st["position_rms_m"],
        "model_floor_orientation_max_deg": st["orientation_max_deg"],
        "simulation_generation_target_met": 1.0 if total <= GENERATION_TARGET_S else 0.0,
    }


if __name__ == "__main__":
    for k, v in run(quick=False).items():
        print(f"{k:40s} {v:.4g}")
