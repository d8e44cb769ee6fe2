"""Issue 3 benchmark: the railroad model against the paper's way (bench/reference.py).

``run(quick=False)`` returns metric -> value; targets: scalar position+tangent >= 20x the
reference at equal accuracy, batch projection >= 500 000 points/s, a 100 000-point line loads
in < 2 s; long lines (issue 19): 10⁶ points per rail load in <= 5 s and <= 500 B per point,
per-update cost (position_tangent, right_s, right_rate, single-point projection, pose solve)
at 10⁶ points within 1.5× of 10³ points. Loads are timed on two threads (the default,
`track.workers`) and on one, alternating in the same run (``track_<n>_threads_speedup``).
"""

from __future__ import annotations

import math
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from bench.reference import PaperRail
from rail_localization.geodesy import enu_basis, lla_to_ecef
from rail_localization.pipeline import PipelineConfig
from rail_localization.pose import PoseSolver
from rail_localization.track import RailSpline, load_track, workers, write_track


def _line(n: int, spacing: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A gently curving, graded line of n points per rail (ECEF), left and right rails."""
    s = np.arange(n) * spacing
    R = 1500.0
    th = s / R
    left = np.column_stack(
        [R * np.sin(th), R * (1 - np.cos(th)) + 20 * np.sin(s / 700.0), 0.01 * s]
    )
    d = np.gradient(left, axis=0)
    nrm = np.column_stack([-d[:, 1], d[:, 0], np.zeros(n)])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    right = left - 1.5 * nrm
    o = lla_to_ecef(41.15, -8.61, 100.0)
    B = enu_basis(o)
    return o + left @ B, o + right @ B


def _per_call(fn, args, repeat: int) -> float:
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        for a in args[:repeat]:
            fn(a)
        best = min(best, (time.perf_counter() - t0) / repeat)
    return best


def run(*, quick: bool = False) -> dict[str, float]:
    rng = np.random.default_rng(0)
    out: dict[str, float] = {}
    left, _ = _line(400, 5.0)
    rail = RailSpline(left)
    ref = PaperRail(left)
    # scalar position + tangent while moving forward (as the live localizer does)
    n_calls = 200 if quick else 2000
    s = np.sort(rng.uniform(10.0, rail.length - 10.0, n_calls))
    ours = [rail.position_tangent(float(v))[0] for v in s]
    theirs = [ref.position_tangent(float(v))[0] for v in s]
    diff = np.linalg.norm(np.subtract(ours, theirs), axis=1)
    out["scalar_max_difference_m"] = float(np.max(diff))
    ref.lam_v = ref.s_v = 0.0
    t_ref = _per_call(lambda v: ref.position_tangent(float(v)), s, min(n_calls, 300))
    t_ours = _per_call(lambda v: rail.position_tangent(float(v)), s, n_calls)
    out["scalar_position_tangent_us"] = t_ours * 1e6
    out["reference_position_tangent_us"] = t_ref * 1e6
    out["scalar_speedup"] = t_ref / t_ours
    out["scalar_speedup_met"] = float(
        out["scalar_speedup"] >= 20 and out["scalar_max_difference_m"] < 1e-6
    )
    # single-point projection vs the paper's quintic
    q = rail.position(s[:50]) + rng.normal(scale=1.0, size=(50, 3))
    t_ref_p = _per_call(ref.project, q, 50)
    t_our_p = _per_call(lambda p: rail.closest(p), q, 50)
    out["projection_single_us"] = t_our_p * 1e6
    out["reference_projection_single_us"] = t_ref_p * 1e6
    out["projection_max_difference_m"] = float(
        max(abs(rail.project(p) - ref.project(p)) for p in q[:20])
    )
    # batch projection throughput, short line vs long line
    n_pts = 100_000 if quick else 1_000_000
    for n_line, key in ((10, "short"), (100_000, "long")):
        lft, _ = _line(n_line, 1.0 if n_line > 10 else 10.0)
        r = RailSpline(lft)
        sq = rng.uniform(0.0, r.length, n_pts)
        pts = r.position(sq) + rng.normal(scale=1.0, size=(n_pts, 3))
        r.project(pts[:1000])
        t0 = time.perf_counter()
        r.project(pts)
        out[f"projection_points_per_s_{key}_line"] = n_pts / (time.perf_counter() - t0)
    out["projection_points_per_s"] = out["projection_points_per_s_long_line"]
    out["projection_long_over_short"] = (
        out["projection_points_per_s_long_line"] / out["projection_points_per_s_short_line"]
    )
    out["projection_points_per_s_met"] = float(out["projection_points_per_s"] >= 500_000)
    # load time of a 100 000-point line (file written by write_track)
    n_load = 20_000 if quick else 100_000
    lft, rgt = _line(n_load, 1.0)
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "line.yaml"
        write_track(f, left=lft, right=rgt)
        t0 = time.perf_counter()
        load_track(f)
        out["load_s"] = time.perf_counter() - t0
    out["load_points"] = float(n_load)
    out["load_met"] = float(out["load_s"] < 2.0 * n_load / 100_000)
    out.update(_long_lines(quick))
    return out


def _per_update_calls(model, n_calls: int = 2000) -> list[tuple[str, object, list]]:
    """The live node's per-update calls, moving forward 0.2 m a call from the middle of the
    line: position_tangent, right_s, the pose solver's right_rate (the filter's), single-point
    projection (GNSS fixes) and the pose solve (every output); (name, function, arguments)."""
    s0 = 0.5 * model.length
    s = s0 + 0.2 * np.arange(n_calls)
    pts = np.asarray(model.position(s), dtype=float) + np.array([0.3, -0.2, 0.1])
    left = model.left
    solver = PoseSolver(model, wheelbase=PipelineConfig().wheelbase)
    return [
        ("position_tangent", left.position_tangent, s.tolist()),
        ("right_s", model.right_s, s.tolist()),
        ("right_rate", solver.right_rate, s.tolist()),
        ("projection", left.closest, list(pts)),
        ("pose_solve", solver.solve, s.tolist()),
    ]


def _per_update(calls: list[tuple[str, object, list]]) -> dict[str, float]:
    """Per-call cost (µs) of each of ``calls`` (best of a few passes)."""
    res = {}
    for name, fn, args in calls:
        fn(args[0])
        res[name] = _per_call(fn, args, len(args)) * 1e6
    return res


def _long_lines(quick: bool) -> dict[str, float]:
    """Issue 19: load time, bytes per point and per-update cost at 10³ and 10⁶ points per rail
    (2·10⁴ with --quick). Bytes per point: tracemalloc peak of a second load / points per rail
    (both rails, the file text and every temporary included); retained: what the model keeps.
    Per-update costs: both models' calls timed in alternating rounds, best of each (on a
    shared machine the two sizes then see the same load)."""
    out: dict[str, float] = {}
    sizes = (1_000, 20_000 if quick else 1_000_000)
    calls = []
    for n in sizes:
        key = f"{n:.0e}".replace("e+0", "e")  # 1e3, 2e4, 1e6
        lft, rgt = _line(n, 1.0)
        with tempfile.TemporaryDirectory() as tmp:
            f = Path(tmp) / "line.yaml"
            write_track(f, left=lft, right=rgt)
            del lft, rgt
            # best of two loads on two threads (the default) and of two on one thread
            # (`workers.MIN_PARALLEL` out of reach), alternating: on a shared machine both see
            # the same load. CPU seconds too (both threads'): the wall time includes waiting
            # for a core
            for _ in range(2):
                for tag, min_parallel in (("", workers.MIN_PARALLEL), ("_one_thread", math.inf)):
                    saved, workers.MIN_PARALLEL = workers.MIN_PARALLEL, min_parallel
                    try:
                        t0, c0 = time.perf_counter(), time.process_time()
                        model = load_track(f)
                        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                    finally:
                        workers.MIN_PARALLEL = saved
                    del model
                    for name, v in (("s", wall), ("cpu_s", cpu)):
                        k = f"track_{key}_load{tag}_{name}"
                        out[k] = min(out.get(k, math.inf), v)
            out[f"track_{key}_threads_speedup"] = (
                out[f"track_{key}_load_one_thread_s"] / out[f"track_{key}_load_s"]
            )
            tracemalloc.start()
            model = load_track(f)
            current, peak = tracemalloc.get_traced_memory()
            tracemalloc.stop()
        out[f"track_{key}_peak_bytes_per_point"] = peak / n
        out[f"track_{key}_retained_bytes_per_point"] = current / n
        calls.append((key, _per_update_calls(model)))
        del model
    costs: list[dict[str, float]] = [{}, {}]
    for _ in range(3):
        for j, (_, c) in enumerate(calls):
            for name, v in _per_update(c).items():
                costs[j][name] = min(costs[j].get(name, np.inf), v)
    for (key, _), c in zip(calls, costs, strict=True):
        for name, v in c.items():
            out[f"track_{key}_{name}_us"] = v
    for name in costs[0]:
        out[f"track_{name}_long_over_short"] = costs[1][name] / costs[0][name]
    out["track_per_update_worst_long_over_short"] = max(costs[1][k] / costs[0][k] for k in costs[0])
    out["track_per_update_independent_of_length_met"] = float(
        all(costs[1][k] <= 1.5 * costs[0][k] for k in costs[0])
    )
    if not quick:
        out["track_1e6_load_met"] = float(out["track_1e6_load_s"] <= 5.0)
        out["track_1e6_bytes_per_point_met"] = float(out["track_1e6_peak_bytes_per_point"] <= 500.0)
    return out


def load_stages(n: int = 1_000_000, repeat: int = 2) -> dict[str, float]:
    """CPU seconds of each stage of loading an n-point line (best of ``repeat`` loads), the
    time inside nested stages not counted twice: where a load's time goes (issue 19). The
    stages are the track package's own steps, timed by wrapping them for the run, on one
    thread (`workers.MIN_PARALLEL` out of reach: the stage clock is per process)."""
    import rail_localization.track.checks as ck
    import rail_localization.track.model as md
    import rail_localization.track.projection as pj
    import rail_localization.track.spline as sp
    import rail_localization.track.trackfile as tf

    acc: dict[str, float] = {}
    stack: list[float] = []
    undo = []

    def wrap(owner: object, name: str, label: str) -> None:
        f = getattr(owner, name)

        def timed(*a: object, **k: object) -> object:
            c0 = time.process_time()
            stack.append(0.0)
            try:
                return f(*a, **k)
            finally:
                dt = time.process_time() - c0
                acc[label] = acc.get(label, 0.0) + dt - stack.pop()
                if stack:
                    stack[-1] += dt

        undo.append((owner, name, f))
        setattr(owner, name, timed)

    for owner, name, label in [
        (tf, "_read_text", "read file"),
        (tf, "read_rows", "parse: rail rows (decimals)"),
        (tf, "_parse_yaml", "parse: rest"),
        (tf, "check_points", "checks: points"),
        (tf, "check_progress", "checks: progress"),
        (tf, "crs_to_ecef", "CRS to ECEF"),
        (sp, "CubicSpline", "rails: CubicSpline"),
        (sp.ArcLengthSpline, "_choose_order", "rails: arc-length tables"),
        (sp.ArcLengthSpline, "__init__", "rails: rest"),
        (pj.RailSpline, "__init__", "rails: samples, k-d tree"),
        (ck, "_check_no_loop", "checks: loop"),
        (tf, "check_pair", "checks: pair"),
        (pj.RailSpline, "project_s_lam_along", "model: right-rail projection"),
        (md, "_FastCubic", "model: table splines"),
        (md.TrackModel, "__init__", "model: rest"),
        (tf, "load_track", "load_track: rest"),
    ]:
        wrap(owner, name, label)
    best: dict[str, float] = {}
    saved, workers.MIN_PARALLEL = workers.MIN_PARALLEL, math.inf
    try:
        lft, rgt = _line(n, 1.0)
        with tempfile.TemporaryDirectory() as tmp:
            f = Path(tmp) / "line.yaml"
            write_track(f, left=lft, right=rgt)
            del lft, rgt
            for _ in range(repeat):
                acc.clear()
                c0, t0 = time.process_time(), time.perf_counter()
                tf.load_track(f)
                acc["total (CPU)"] = time.process_time() - c0
                acc["total (wall)"] = time.perf_counter() - t0
                for k, v in acc.items():
                    best[k] = min(best.get(k, np.inf), v)
    finally:
        workers.MIN_PARALLEL = saved
        for owner, name, f in reversed(undo):
            setattr(owner, name, f)
    return best


if __name__ == "__main__":
    if "--stages" in sys.argv:
        args = [a for a in sys.argv[1:] if not a.startswith("--")]
        for k, v in sorted(load_stages(int(args[0]) if args else 1_000_000).items()):
            print(f"{k:32s} {v:8.3f} s")
        sys.exit(0)
    res = run(quick="--quick" in sys.argv)
    for k, v in res.items():
        print(f"{k:42s} {v:14.6g}")
