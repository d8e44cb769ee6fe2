"""`make demo`: the whole system end to end on the bundled line, with its numbers.

1. ``simulate`` the paper-like run (fixed seed) on the bundled line, plus a short
   calibration run;
2. run the live ``localizer`` on it over real DDS (loopback, a domain of its own):
   the bag replayed in time order by :mod:`rail_localization.bag_player`, the
   node's ``odom`` recorded;
3. run ``postprocess`` on the bag (with the calibration bag);
4. print one accuracy table and write ``demo_output/`` (summary.json, plots);
5. the design line beside its survey points: a short run ``simulate``d on the bundled
   design alignment (config/design_line.xml, survey-trolley errors), post-processed twice,
   once with the design as ``track_file`` and once with the run's survey-point track file;
   prints both model floors and best methods side by side and writes
   ``demo_output/design_summary.json`` and both output bags;
6. says what to open in Foxglove.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from rail_localization.isolation import claim_ros_domain

PACKAGE_DIR = Path(__file__).resolve().parent
CONFIG_DIR = PACKAGE_DIR.parent / "config"
SEED = 2013  # the bundled line's seed (config/demo_line*.yaml)
CALIBRATION_SEED = 2014
DESIGN_FILE = CONFIG_DIR / "design_line.xml"
DESIGN_GEOID_UNDULATION = 55.0  # m, as config/design_line_track.yaml
LAYOUT_FILE = CONFIG_DIR / "foxglove_layout.json"
# The design run: over the first curve of the bundled line (straight, clothoid with a cant
# ramp, R 600 m arc) and back, at a trolley's brisk walk; short, to keep the demo quick.
DESIGN_RUN = {"start_distance": 140.0, "forward_distance": 150.0, "speed": 2.0}
DESIGN_BAG = "design_run"
DESIGN_TRACKS = (  # (summary key, output subdirectory, label)
    ("design", "design_track", "design alignment"),
    ("survey_points", "survey_point_track", "survey points (30 m)"),
)
ROWS = (
    ("dead_reckoning", "dead reckoning"),
    ("live_filter", "live filter (DDS)"),
    ("calibrated", "paper's calibration"),
    ("smoothed", "paper's smoothing"),
    ("rts", "RTS smoother"),
)


def _datum_arg(track: Any) -> str:
    """``map_datum:=[lat, lon, h]`` at the track's first point, so that the output bags carry
    the map-frame topics Foxglove's 3-D panel shows (the demo states its datum; a user's
    params file sets its own)."""
    from rail_localization.mapframe import default_datum

    lat, lon, h = default_datum(track)
    return f"map_datum:=[{lat:.9f}, {lon:.9f}, {h:.3f}]"


def _bin(name: str) -> str:
    return str(Path(sys.executable).parent / name)


def _run(cmd: list[str], what: str) -> None:
    result = subprocess.run(cmd, capture_output=True, text=True)
    if result.returncode != 0:
        tail = (result.stderr or result.stdout).strip().splitlines()[-5:]
        raise SystemExit(f"demo: {what} failed (exit {result.returncode}): " + " | ".join(tail))


def _say(msg: str) -> None:
    print(f"[demo] {msg}", flush=True)


def simulate(work: Path) -> tuple[Path, Path, Path]:
    """The demo run, the calibration run and the params file of the bundled line."""
    bag = work / "paper_run"
    _run(
        [
            _bin("simulate"),
            "--output",
            str(bag),
            "--track-output",
            str(work / "paper_run_track.yaml"),
            "--seed",
            str(SEED),
            "--encoder-input",
            "joint_state",
            "--quiet",
        ],
        "simulate",
    )
    calibration = work / "calibration_run"
    _run(
        [
            _bin("simulate"),
            "--output",
            str(calibration),
            "--track-output",
            str(work / "calibration_run_track.yaml"),
            "--seed",
            str(SEED),
            "--run-seed",
            str(CALIBRATION_SEED),
            "--forward-distance",
            "40",
            "--landmark-span",
            "20",
            "240",
            "--encoder-input",
            "joint_state",
            "--quiet",
        ],
        "simulate (calibration run)",
    )
    params = CONFIG_DIR / "demo_line.yaml"
    return bag, calibration, params


def _finish(proc: subprocess.Popen[str], what: str) -> str | None:
    """Wait for ``proc``; None when it succeeded, else a one-line failure."""
    out, err = proc.communicate()
    if proc.returncode == 0:
        return None
    tail = (err or out).strip().splitlines()[-5:]
    return f"{what} failed (exit {proc.returncode}): " + " | ".join(tail)


def _start(cmd: list[str]) -> subprocess.Popen[str]:
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def start_design_simulation(work: Path) -> subprocess.Popen[str]:
    """Start ``simulate --design`` of the design run into ``work`` (it runs beside the main
    run's steps; `design_part` waits for it)."""
    cmd = [_bin("simulate"), "--output", str(work / DESIGN_BAG)]
    cmd += ["--params-output", str(work / f"{DESIGN_BAG}_params.yaml")]
    cmd += ["--design", str(DESIGN_FILE), "--geoid-undulation", f"{DESIGN_GEOID_UNDULATION:g}"]
    cmd += ["--survey-model", "trolley", "--seed", str(SEED), "--encoder-input", "joint_state"]
    for key, value in DESIGN_RUN.items():
        cmd += [f"--{key.replace('_', '-')}", f"{value:g}"]
    return _start([*cmd, "--quiet"])


def design_part(work: Path, simulation: subprocess.Popen[str]) -> dict[str, Any]:
    """Post-process the design run (`start_design_simulation`) with the design and with its
    survey points, at the same time; return design_summary.json (bags in work/design_line)."""
    from rail_localization.bag_io import read_odometry
    from rail_localization.track import load_track

    failure = _finish(simulation, "simulate --design")
    if failure:
        raise SystemExit(f"demo: {failure}")
    bag = work / DESIGN_BAG
    params = work / f"{DESIGN_BAG}_params.yaml"
    track_files = {
        "design": work / f"{DESIGN_BAG}_design_track.yaml",
        "survey_points": work / f"{DESIGN_BAG}_track.yaml",
    }
    # Both tracks start from the true start position, projected on each model (its own s).
    truth_start = read_odometry(bag, "/ground_truth/odom")[1][0]
    out_root = work / "design_line"
    procs = []
    for key, subdir, label in DESIGN_TRACKS:
        model = load_track(track_files[key])
        s0 = float(model.project(truth_start))
        cmd = [_bin("postprocess"), str(bag), "--output", str(out_root / subdir), "--no-progress"]
        cmd += ["--ros-args", "--params-file", str(params), "-p", f"track_file:={track_files[key]}"]
        cmd += ["-p", f"initial_track_distance:={s0:.6f}", "-p", _datum_arg(model)]
        procs.append((_start(cmd), f"postprocess with the {label}"))
    failures = [f for f in (_finish(p, what) for p, what in procs) if f]
    if failures:
        raise SystemExit("demo: " + "; ".join(failures))
    tracks: dict[str, Any] = {}
    for key, subdir, _label in DESIGN_TRACKS:
        post = json.loads((out_root / subdir / DESIGN_BAG / "summary.json").read_text())
        methods = {
            name: {
                k: float(st[k]) for k in ("position_rms_m", "position_max_m", "orientation_max_deg")
            }
            for name, st in post["methods"].items()
        }
        best = min(methods, key=lambda name: methods[name]["position_rms_m"])
        tracks[key] = {
            "track_file": track_files[key].name,
            "output_bag": f"design_line/{subdir}/{DESIGN_BAG}",
            "model_floor_rms_m": float(post["model_floor_rms_m"]),
            "best_method": best,
            "best_position_rms_m": methods[best]["position_rms_m"],
            "best_position_max_m": methods[best]["position_max_m"],
            "methods": methods,
        }
    return {
        "design_file": f"config/{DESIGN_FILE.name}",
        "run": {**DESIGN_RUN, "survey_model": "trolley", "seed": SEED},
        "tracks": tracks,
    }


def _design_table(summary: dict[str, Any]) -> str:
    run = summary["run"]
    head = f"{'track model':<22} {'floor mm':>9}  {'best method':<16} {'RMS mm':>7} {'max mm':>7}"
    lines = [
        f"design line {summary['design_file']}: {run['forward_distance']:g} m forward and back"
        f" at {run['speed']:g} m/s, survey-trolley errors",
        head,
        "-" * len(head),
    ]
    labels = dict((key, label) for key, _subdir, label in DESIGN_TRACKS)
    for key, t in summary["tracks"].items():
        lines.append(
            f"{labels[key]:<22} {t['model_floor_rms_m'] * 1e3:>9.4f}  {t['best_method']:<16}"
            f" {t['best_position_rms_m'] * 1e3:>7.1f} {t['best_position_max_m'] * 1e3:>7.1f}"
        )
    return "\n".join(lines)


def run_live(bag: Path, params: Path, track: Path, rate: float) -> dict[str, np.ndarray]:
    """Replay ``bag`` into a ``localizer`` subprocess over DDS; return its odom as arrays."""
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.qos import QoSProfile

    from rail_localization.bag_player import Recorder, SpinThread, play

    node_proc = subprocess.Popen(
        [
            _bin("localizer"),
            "--ros-args",
            "--params-file",
            str(params),
            "-p",
            f"track_file:={track}",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("demo_player", context=context)
        recorder = Recorder()
        node.create_subscription(Odometry, "odom", recorder, QoSProfile(depth=10000))
        deadline = time.monotonic() + 30.0
        while node.count_publishers("odom") == 0:
            if node_proc.poll() is not None or time.monotonic() > deadline:
                out = node_proc.stdout.read() if node_proc.stdout else ""
                raise SystemExit(f"demo: localizer did not come up: {out.strip()[-300:]}")
            time.sleep(0.1)
        with SpinThread(node):
            count = play(node, bag, rate=rate, exclude={"/ground_truth/odom"})
            # drain: the node answers every encoder message; wait until quiet
            last = -1
            while len(recorder.messages) != last:
                last = len(recorder.messages)
                time.sleep(0.5)
        _say(f"replayed {count} messages at {rate:g}x, received {len(recorder.messages)} odom")
    finally:
        node_proc.send_signal(signal.SIGINT)
        try:
            node_proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            node_proc.kill()
        rclpy.try_shutdown(context=context)
    msgs = recorder.messages
    if not msgs:
        raise SystemExit("demo: the live localizer published no odom")
    stamps = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in msgs])
    pos = np.array(
        [[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z] for m in msgs]
    )
    quat = np.array(
        [
            [
                m.pose.pose.orientation.x,
                m.pose.pose.orientation.y,
                m.pose.pose.orientation.z,
                m.pose.pose.orientation.w,
            ]
            for m in msgs
        ]
    )
    order = np.argsort(stamps, kind="stable")
    return {"stamps": stamps[order], "positions": pos[order], "quaternions": quat[order]}


def _read_csv_methods(path: Path) -> dict[str, dict[str, np.ndarray]]:
    import csv

    rows: dict[str, list[list[float]]] = {}
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        for r in reader:
            rows.setdefault(r["method"], []).append(
                [float(r[k]) for k in ("stamp", "x", "y", "z", "qx", "qy", "qz", "qw")]
            )
    out = {}
    for name, values in rows.items():
        a = np.asarray(values)
        out[name] = {"stamps": a[:, 0], "positions": a[:, 1:4], "quaternions": a[:, 4:8]}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="make demo", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--output",
        type=Path,
        default=Path("demo_output"),
        help="output directory (replaced as a whole when the demo succeeds)",
    )
    parser.add_argument(
        "--rate", type=float, default=20.0, help="live replay speed, × real time (default 20)"
    )
    args = parser.parse_args(argv)
    started = time.monotonic()
    domain = claim_ros_domain()
    _say(f"ROS_DOMAIN_ID={domain}, discovery on loopback only")

    from rail_localization import evaluation, plots
    from rail_localization.bag_io import read_odometry
    from rail_localization.track import load_track

    args.output.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=".demo_output.", dir=args.output.parent))
    design_simulation = None
    try:
        _say(
            "1/5 simulating the paper-like run and a 40 m calibration run (and, beside them,"
            " the design-line run of step 5)"
        )
        design_simulation = start_design_simulation(work)
        bag, calibration, params = simulate(work)
        track_path = CONFIG_DIR / "demo_line_track.yaml"
        sim_track = load_track(work / "paper_run_track.yaml")
        track = load_track(track_path)
        if not np.allclose(
            sim_track.left.position(sim_track.left.s_knots),
            track.left.position(track.left.s_knots),
            atol=1e-6,
        ):
            _say(
                "warning: the simulated survey differs from config/demo_line_track.yaml "
                "(regenerate it with: python -m rail_localization.nodes.simulate "
                "--regenerate-config config)"
            )

        _say(f"2/5 live localizer over DDS (bag replayed at {args.rate:g}x real time)")
        live = run_live(bag, params, track_path, args.rate)

        _say("3/5 postprocess (dead reckoning, calibration, paper's smoothing, RTS)")
        post_dir = work / "postprocess"
        _run(
            [
                _bin("postprocess"),
                str(bag),
                "--output",
                str(post_dir),
                "--calibration-bag",
                str(calibration),
                "--no-progress",
                "--ros-args",
                "--params-file",
                str(params),
                "-p",
                f"track_file:={track_path}",
                "-p",
                _datum_arg(track),
            ],
            "postprocess",
        )

        _say("4/5 scoring against the ground truth")
        stamps, positions, quaternions = read_odometry(bag, "/ground_truth/odom")
        truth = evaluation.Trajectory.from_arrays(stamps, positions, quaternions, name="truth")
        offline = _read_csv_methods(post_dir / bag.name / "trajectory.csv")
        trajectories = {"live_filter": live, **offline}
        errors = {}
        estimates = {}
        for key, _label in ROWS:
            if key not in trajectories:
                continue
            t = trajectories[key]
            est = evaluation.Trajectory.from_arrays(
                t["stamps"], t["positions"], t["quaternions"], name=key
            )
            estimates[key] = est
            errors[key] = evaluation.trajectory_errors(est, truth)
        floor = evaluation.model_floor(
            track, truth, wheelbase=1.0, base_link_offset=(0.0, 0.0, 0.0)
        )
        summary = evaluation.summary_dict(errors, floor)
        main_done = time.monotonic()

        _say(
            "5/5 the design line: a short run post-processed with the design alignment and"
            " with its survey points"
        )
        design_summary = design_part(work, design_simulation)
        design_seconds = time.monotonic() - main_done

        final = work / "final"
        final.mkdir()
        (final / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        plots.write_plots(final, errors, truth=truth, estimates=estimates, track=track)
        shutil.copytree(post_dir / bag.name, final / "postprocess" / bag.name)
        (final / "design_summary.json").write_text(json.dumps(design_summary, indent=2) + "\n")
        shutil.copytree(work / "design_line", final / "design_line")

        if args.output.exists():
            shutil.rmtree(args.output)
        os.replace(final, args.output)
    finally:
        if design_simulation is not None and design_simulation.poll() is None:
            design_simulation.kill()  # the demo failed before step 5
            design_simulation.wait()
        shutil.rmtree(work, ignore_errors=True)

    out = args.output.resolve()
    print()
    print(_table(summary))
    print()
    print(_design_table(design_summary))
    print(
        f"\nwrote {out}/summary.json, design_summary.json and plots in"
        f" {time.monotonic() - started:.0f} s (step 5: {design_seconds:.0f} s; the design run's"
        " simulation ran beside steps 1-2)"
    )
    bags = [out / "postprocess" / bag.name] + [
        out / t["output_bag"] for t in design_summary["tracks"].values()
    ]
    print("\nOpen in Foxglove: drag the bag folder and the layout into Foxglove:")
    for b in bags:
        print(f"  bag folder: {b}")
    print(f"  layout:     {LAYOUT_FILE}")
    return 0


def _table(summary: dict[str, Any]) -> str:
    dr = summary["methods"].get("dead_reckoning", {}).get("position_rms_m")
    head = f"{'method':<22} {'pos RMS m':>10} {'pos max m':>10} {'orient max °':>13} {'vs DR':>7}"
    lines = [head, "-" * len(head)]
    for key, label in ROWS:
        st = summary["methods"].get(key)
        if st is None:
            continue
        gain = f"{dr / st['position_rms_m']:.1f}x" if dr and st["position_rms_m"] > 0 else ""
        lines.append(
            f"{label:<22} {st['position_rms_m']:>10.4f} {st['position_max_m']:>10.4f}"
            f" {st['orientation_max_deg']:>13.2f} {gain:>7}"
        )
    floor = summary.get("model_floor_rms_m")
    if floor is not None:
        lines.append(f"{'model floor':<22} {floor:>10.4f}")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
