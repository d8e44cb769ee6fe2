"""`simulate`: write a synthetic trolley run as a rosbag2, with its track file and params.

No ROS runtime is needed (bags are written with rosbags). Topics (contract names):
``/joint_states``, ``/front_left/ticks``, ``/front_right/ticks``, ``/landmarks``, ``/fix``,
``/ground_truth/odom``; with ``--network KIND`` a run through a generated track network
(``network/sim_cli.py``) with ``/ground_truth/track`` too.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
import yaml

from rail_localization import bag_io
from rail_localization.alignment import DEFAULT_ORIGIN
from rail_localization.errors import RailLocalizationError
from rail_localization.network import sim_cli
from rail_localization.simulation import (
    DEMO_SEED,
    SURVEY_MODELS,
    SimulatedRun,
    SimulationConfig,
    simulate,
)
from rail_localization.track import Landmark, load_track, write_track
from rail_localization.track.constants import DEFAULT_RAIL_HEAD_DISTANCE

LEFT_JOINT = "front_left_wheel_joint"
RIGHT_JOINT = "front_right_wheel_joint"
ENCODER_INPUTS = ("joint_state", "ticks", "both")
TRACK_NAME = "demo_line_track.yaml"
PARAMS_NAME = "demo_line.yaml"


# ---------------------------------------------------------------- files


def write_track_file(run: SimulatedRun, path: str | Path) -> Path:
    """Write the run's survey as a contract track file (ECEF, EPSG:4978)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    sv = run.survey
    landmarks = [
        Landmark(id=i, position=np.asarray(x))
        for i, x in zip(sv.landmark_ids, sv.landmarks, strict=True)
    ]
    gauge = run.config.gauge
    write_track(
        p,
        left=sv.left,
        right=sv.right,
        landmarks=landmarks,
        crs="EPSG:4978",
        survey_sigma=sv.sigma,
        rail_head_distance=None if gauge == DEFAULT_RAIL_HEAD_DISTANCE else gauge,
    )
    return p


def initial_track_distance(run: SimulatedRun, track_path: str | Path) -> float:
    """Track distance (m) of the true start on the model read back from ``track_path``."""
    return float(load_track(track_path).project(run.truth.positions[0]))


def parameter_values(
    *,
    track_file: str | Path,
    initial_track_distance: float,
    config: SimulationConfig,
    encoder_input: str = "joint_state",
) -> dict[str, Any]:
    """The node parameters that run a simulated bag on its track file (as
    `params.settings_from_values` takes them): the encoder set-up of ``config`` and the
    true start ``initial_track_distance`` (m)."""
    return {
        "track_file": str(track_file),
        "wheel_radius": float(config.wheel_radius),
        "ticks_per_revolution": int(config.ticks_per_revolution),
        "encoder_input": "ticks" if encoder_input == "ticks" else "joint_state",
        "left_wheel_joint": LEFT_JOINT,
        "right_wheel_joint": RIGHT_JOINT,
        "wheelbase": float(config.wheelbase),
        "initial_track_distance": float(initial_track_distance),
    }


def write_params_file(
    path: str | Path,
    *,
    track_file: str,
    initial_track_distance: float,
    config: SimulationConfig,
    encoder_input: str = "joint_state",
    note: str = "",
    extra: dict[str, Any] | None = None,
) -> Path:
    """Per-line params YAML in the contract's form (``/**: ros__parameters:``); ``extra``
    parameters (e.g. ``initial_track``) are added after the others."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    params = {
        **parameter_values(
            track_file=track_file,
            initial_track_distance=round(float(initial_track_distance), 6),
            config=config,
            encoder_input=encoder_input,
        ),
        "frame_id": "earth",
        "child_frame_id": "base_link",
        **(extra or {}),
    }
    head = (
        "# rail_localization per-line parameters, written by `simulate` "
        f"(seed {config.seed}).\n"
        "# initial_track_distance: the simulated start on this track model (m).\n"
        + "".join(f"# {line}\n" for line in note.splitlines())
    )
    p.write_text(head + yaml.safe_dump({"/**": {"ros__parameters": params}}, sort_keys=False))
    return p


# ---------------------------------------------------------------- bag


def write_bag(
    run: SimulatedRun,
    output: str | Path,
    *,
    storage: str = "mcap",
    encoder_input: str = "both",
    overwrite: bool = False,
    extra: Sequence[tuple[str, str, np.ndarray, Callable[[int], Any]]] = (),
) -> dict[str, int]:
    """Write the run's messages, in time order, to a rosbag2 at ``output``; counts per topic.

    ``extra``: more streams (topic, message type, receive stamps ns, message of index i)."""
    if encoder_input not in ENCODER_INPUTS:
        raise bag_io.BagError(
            f"encoder_input must be one of {ENCODER_INPUTS}, got {encoder_input!r}"
        )
    t_ns = run.stamps_ns
    truth, enc, det, fx = run.truth, run.encoders, run.detections, run.fixes

    def ns_of(stamps: np.ndarray) -> np.ndarray:
        # Exact sample stamps: detections and fixes happen at sample instants.
        k = np.rint((stamps - truth.stamps[0]) * run.config.rate).astype(np.int64)
        return np.asarray(t_ns[np.clip(k, 0, len(t_ns) - 1)], dtype=np.int64)

    streams: list[tuple[str, str, np.ndarray]] = []
    if encoder_input in ("joint_state", "both"):
        streams.append(("/joint_states", bag_io.JOINT_STATE, t_ns))
    if encoder_input in ("ticks", "both"):
        streams.append(("/front_left/ticks", bag_io.INT32, t_ns))
        streams.append(("/front_right/ticks", bag_io.INT32, t_ns))
    streams.append(("/landmarks", bag_io.POINT_STAMPED, ns_of(det.stamps)))
    streams.append(("/fix", bag_io.NAVSAT_FIX, ns_of(fx.stamps)))
    streams.append(("/ground_truth/odom", bag_io.ODOMETRY, t_ns))
    streams += [(name, msgtype, ts) for name, msgtype, ts, _ in extra]
    makers = {name: fn for name, _, _, fn in extra}

    times = np.concatenate([s[2] for s in streams])
    prio = np.concatenate([np.full(len(s[2]), i) for i, s in enumerate(streams)])
    index = np.concatenate([np.arange(len(s[2])) for s in streams])
    order = np.lexsort((index, prio, times))
    cov = np.asarray(fx.covariance)

    def message(topic: str, i: int, ns: int) -> Any:
        stamp = bag_io.time_from_ns(ns)
        if topic in makers:
            return makers[topic](i)
        if topic == "/joint_states":
            return bag_io.joint_state_msg(
                stamp=stamp,
                names=(LEFT_JOINT, RIGHT_JOINT),
                positions=(enc.left_angle[i], enc.right_angle[i]),
            )
        if topic == "/front_left/ticks":
            return bag_io.int32_msg(int(enc.left_ticks[i]))
        if topic == "/front_right/ticks":
            return bag_io.int32_msg(int(enc.right_ticks[i]))
        if topic == "/landmarks":
            return bag_io.point_stamped_msg(stamp=stamp, frame_id="base_link", point=det.points[i])
        if topic == "/fix":
            lat, lon, h = fx.lla[i]
            return bag_io.navsat_msg(
                stamp=stamp,
                latitude=lat,
                longitude=lon,
                altitude=h,
                covariance=cov,
                frame_id="base_link",
            )
        return bag_io.odometry_msg(
            stamp=stamp,
            frame_id="earth",
            child_frame_id="base_link",
            position=truth.positions[i],
            quaternion=truth.quaternions[i],
            linear_velocity=truth.linear_velocity[i],
            angular_velocity=truth.angular_velocity[i],
        )

    counts = {name: len(ts) for name, _, ts in streams}
    names = [s[0] for s in streams]
    with bag_io.BagWriter(output, storage=storage, overwrite=overwrite) as w:
        for name, msgtype, _ in streams:
            w.add_topic(name, msgtype)
        for j in order:
            ns = int(times[j])
            topic = names[int(prio[j])]
            w.write(topic, ns, message(topic, int(index[j]), ns))
    return counts


# ---------------------------------------------------------------- CLI


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _parser() -> argparse.ArgumentParser:
    d = SimulationConfig()
    p = _Parser(
        prog="simulate",
        description=(
            "Simulate a rail trolley run (default: the paper's, about 220 m forward, stop, back) "
            "on an analytic line near Porto and write it as a rosbag2 with ground truth, plus "
            "the surveyed track file and, optionally, a per-line params file."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--output", metavar="BAG_DIR", help="rosbag2 directory to write (required)")
    p.add_argument(
        "--track-output",
        metavar="FILE",
        help="track file to write (default: <BAG_DIR>_track.yaml next to the bag)",
    )
    p.add_argument("--params-output", metavar="FILE", help="per-line params YAML to write")
    p.add_argument("--seed", type=int, default=d.seed, help="random seed (same seed, same run)")
    p.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap", help="bag storage")
    p.add_argument(
        "--encoder-input",
        choices=ENCODER_INPUTS,
        default="both",
        help="encoder topics: /joint_states, /front_*/ticks, or both",
    )
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    g = p.add_argument_group("line and survey")
    g.add_argument("--length", type=float, default=d.line_length, metavar="M", help="line length")
    g.add_argument(
        "--gauge", type=float, default=d.gauge, metavar="M", help="rail-to-rail distance"
    )
    g.add_argument(
        "--origin",
        type=float,
        nargs=3,
        default=list(DEFAULT_ORIGIN),
        metavar=("LAT", "LON", "H"),
        help="geodetic origin of the line (deg, deg, m ellipsoidal)",
    )
    g.add_argument(
        "--azimuth",
        type=float,
        default=d.azimuth_deg,
        metavar="DEG",
        help="initial heading, clockwise from north",
    )
    g.add_argument(
        "--survey-spacing",
        type=float,
        default=d.survey_spacing,
        metavar="M",
        help="distance between surveyed rail points",
    )
    g.add_argument(
        "--survey-noise",
        type=float,
        default=d.survey_sigma,
        metavar="M",
        help="1σ survey noise per axis",
    )
    g.add_argument(
        "--landmarks",
        type=int,
        default=d.landmarks,
        metavar="N",
        help="reflective targets beside the track",
    )
    g.add_argument(
        "--landmark-span",
        type=float,
        nargs=2,
        default=None,
        metavar=("FROM", "TO"),
        help="track distances between which the targets stand (default: the "
        "forward run's span; give the main run's for a calibration run)",
    )
    g.add_argument(
        "--landmark-noise",
        type=float,
        default=d.landmark_sigma,
        metavar="M",
        help="1σ noise of the surveyed target coordinates per axis",
    )
    g.add_argument(
        "--survey-model",
        choices=SURVEY_MODELS,
        default=d.survey_model,
        help="independent: each rail point its own error (--survey-noise); trolley: "
        "a common station error shared by both rails plus a rail-to-rail "
        "error",
    )
    g.add_argument(
        "--survey-common-noise",
        type=float,
        default=d.survey_common_sigma,
        metavar="M",
        help="trolley model: 1σ per axis of the common station error",
    )
    g.add_argument(
        "--survey-rail-noise",
        type=float,
        default=d.survey_rail_sigma,
        metavar="M",
        help="trolley model: 1σ per axis of the rail-to-rail error",
    )
    dg = p.add_argument_group(
        "design alignment (drive on a LandXML or IFC design instead of the analytic line)"
    )
    dg.add_argument(
        "--design",
        metavar="FILE",
        help="LandXML 1.2 (.xml) or IFC 4.3 (.ifc) design alignment, e.g. "
        "config/design_line.xml; --length, --gauge, --origin, --azimuth are then "
        "the design's",
    )
    dg.add_argument("--alignment", metavar="NAME", help="name or id of the alignment in FILE")
    dg.add_argument("--crs", metavar="CRS", help="the design's CRS when the file names none")
    dg.add_argument(
        "--geoid-undulation",
        type=float,
        metavar="M",
        help="explicit N (ellipsoidal = orthometric + N) when the geoid grid is not installed",
    )
    dg.add_argument(
        "--rail-head-distance",
        type=float,
        metavar="M",
        help="distance between the rail-head centre lines (default 1.5)",
    )
    dg.add_argument(
        "--cant-pivot",
        choices=("low_rail", "centreline"),
        help="cant rotation axis (default low_rail)",
    )
    dg.add_argument(
        "--design-track-output",
        metavar="FILE",
        help="track YAML (wrapper form) naming the design, with the surveyed "
        "landmarks (default: <BAG_DIR>_design_track.yaml)",
    )
    r = p.add_argument_group("run and sensors")
    r.add_argument(
        "--run-seed",
        type=int,
        default=None,
        metavar="N",
        help="seed of the run's noise alone (default: from --seed); the survey "
        "stays that of --seed",
    )
    r.add_argument(
        "--start-distance",
        type=float,
        default=d.start_distance,
        metavar="M",
        help="true left-rail distance of the start",
    )
    r.add_argument(
        "--forward-distance",
        type=float,
        default=None,
        metavar="M",
        help=f"distance driven forward before returning (default {d.forward_distance:g}; "
        "network runs: to 20 m before the route's end)",
    )
    r.add_argument("--speed", type=float, default=d.speed, metavar="M/S", help="cruise speed")
    r.add_argument(
        "--stop", type=float, default=d.stop_duration, metavar="S", help="stop at the far end"
    )
    r.add_argument("--rate", type=float, default=d.rate, metavar="HZ", help="encoder rate")
    r.add_argument(
        "--wheel-radius",
        type=float,
        default=d.wheel_radius,
        metavar="M",
        help="nominal wheel radius",
    )
    r.add_argument("--ticks-per-revolution", type=int, default=d.ticks_per_revolution, metavar="N")
    r.add_argument(
        "--wheelbase",
        type=float,
        default=d.wheelbase,
        metavar="M",
        help="front-left to rear-left wheel",
    )
    r.add_argument(
        "--radius-error",
        type=float,
        default=d.radius_error,
        metavar="REL",
        help="true radius = nominal × (1 + REL)",
    )
    r.add_argument(
        "--slip",
        type=int,
        default=d.slip_episodes,
        metavar="N",
        help="random slip episodes (0: none)",
    )
    r.add_argument(
        "--slip-max",
        type=float,
        default=d.slip_max,
        metavar="REL",
        help="largest relative slip in an episode",
    )
    r.add_argument(
        "--range-noise",
        type=float,
        default=d.range_sigma,
        metavar="M",
        help="1σ LIDAR range noise of target detections",
    )
    r.add_argument(
        "--fixes",
        type=int,
        default=d.fixes,
        metavar="N",
        help="GNSS fixes at the start, 1 Hz (0: none)",
    )
    r.add_argument(
        "--tick-offset",
        type=int,
        default=d.tick_offset,
        metavar="N",
        help="tick counter value at zero angle (exercise 32-bit wrap)",
    )
    sim_cli.add_network_arguments(p)
    p.add_argument(
        "--regenerate-config",
        metavar="DIR",
        nargs="?",
        const="config",
        default=None,
        help=f"write the bundled {TRACK_NAME} and {PARAMS_NAME} (seed {DEMO_SEED}) into DIR "
        "and exit",
    )
    p.add_argument("--quiet", action="store_true", help="print nothing on success")
    return p


def config_from_args(a: argparse.Namespace) -> SimulationConfig:
    """The SimulationConfig the parsed command line asks for."""
    return SimulationConfig(
        seed=a.seed,
        line_length=a.length,
        gauge=a.gauge,
        origin=tuple(a.origin),
        azimuth_deg=a.azimuth,
        survey_spacing=a.survey_spacing,
        survey_sigma=a.survey_noise,
        landmarks=a.landmarks,
        landmark_sigma=a.landmark_noise,
        landmark_span=None if a.landmark_span is None else tuple(a.landmark_span),
        run_seed=a.run_seed,
        start_distance=a.start_distance,
        forward_distance=SimulationConfig.forward_distance
        if a.forward_distance is None
        else a.forward_distance,
        speed=a.speed,
        stop_duration=a.stop,
        rate=a.rate,
        wheel_radius=a.wheel_radius,
        ticks_per_revolution=a.ticks_per_revolution,
        wheelbase=a.wheelbase,
        radius_error=a.radius_error,
        slip_episodes=a.slip,
        slip_max=a.slip_max,
        range_sigma=a.range_noise,
        fixes=a.fixes,
        tick_offset=a.tick_offset,
        survey_model=a.survey_model,
        survey_common_sigma=a.survey_common_noise,
        survey_rail_sigma=a.survey_rail_noise,
    )


def design_options(a: argparse.Namespace) -> dict[str, Any]:
    """The design options given on the command line (alignment, crs, ...), None left out."""
    keys = ("alignment", "crs", "geoid_undulation", "rail_head_distance", "cant_pivot")
    return {k: getattr(a, k) for k in keys if getattr(a, k) is not None}


def write_design_track_file(
    run: SimulatedRun, path: str | Path, design_file: str | Path, options: dict[str, Any]
) -> Path:
    """The track YAML wrapper naming the design (absolute path) with the run's surveyed
    landmarks (ECEF): what a design-based ``track_file`` looks like."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    sv = run.survey
    doc = {
        "crs": "EPSG:4978",
        "alignment": {"file": str(Path(design_file).resolve()), **options},
        "landmarks": [
            {"id": i, "position": [float(v) for v in x]}
            for i, x in zip(sv.landmark_ids, sv.landmarks, strict=True)
        ],
    }
    p.write_text(
        "# design alignment as the track (written by `simulate --design`)\n"
        + yaml.safe_dump(doc, sort_keys=False)
    )
    return p


def regenerate_config(directory: str | Path) -> tuple[Path, Path]:
    """Write the bundled default line (seed DEMO_SEED): demo_line_track.yaml, demo_line.yaml."""
    d = Path(directory)
    run = simulate(SimulationConfig(seed=DEMO_SEED))
    track = write_track_file(run, d / TRACK_NAME)
    s0 = initial_track_distance(run, track)
    params = write_params_file(
        d / PARAMS_NAME,
        track_file=TRACK_NAME,
        initial_track_distance=s0,
        config=run.config,
        note="regenerate: python -m rail_localization.nodes.simulate --regenerate-config config",
    )
    return track, params


def refuse_existing(path: Path, overwrite: bool) -> None:
    """BagError if ``path`` exists and ``overwrite`` is not set (nothing is ever replaced)."""
    if path.exists() and not overwrite:
        raise bag_io.BagError(f"{path} exists already (use --overwrite to replace it)")


def run_cli(argv: Sequence[str]) -> int:
    """Parse ``argv`` and simulate; raises the package's errors (main turns them into exit 2)."""
    args = _parser().parse_args(list(argv))
    if args.regenerate_config is not None:
        track, params = regenerate_config(args.regenerate_config)
        if not args.quiet:
            print(f"wrote {track} and {params}")
        return 0
    if not args.output:
        _parser().error("the following arguments are required: --output")
    out = Path(args.output)
    track_path = (
        Path(args.track_output) if args.track_output else out.parent / f"{out.name}_track.yaml"
    )
    params_path = Path(args.params_output) if args.params_output else None
    for p in (out, track_path, *([params_path] if params_path else [])):
        refuse_existing(p, args.overwrite)
    config = config_from_args(args)
    if args.network:
        return sim_cli.run(args, config, out, track_path, params_path)
    design_path = None
    if args.design:
        from rail_localization.design import load_design_alignment
        from rail_localization.design.truth import DesignTruth

        design = load_design_alignment(args.design, **design_options(args))
        truth_line = DesignTruth(design)
        config = dataclasses.replace(
            config, line_length=truth_line.left_length, gauge=truth_line.gauge
        )
        design_path = (
            Path(args.design_track_output)
            if args.design_track_output
            else out.parent / f"{out.name}_design_track.yaml"
        )
        refuse_existing(design_path, args.overwrite)
        run = simulate(config, alignment=truth_line)
    else:
        run = simulate(config)
    counts = write_bag(
        run, out, storage=args.storage, encoder_input=args.encoder_input, overwrite=args.overwrite
    )
    write_track_file(run, track_path)
    s0 = initial_track_distance(run, track_path)
    if design_path is not None:
        write_design_track_file(run, design_path, args.design, design_options(args))
    if params_path is not None:
        write_params_file(
            params_path,
            track_file=str(track_path.resolve()),
            initial_track_distance=s0,
            config=config,
            encoder_input=args.encoder_input,
        )
    if not args.quiet:
        n = sum(counts.values())
        print(
            f"wrote {out} ({n} messages, {run.info['duration_s']:.0f} s, seed {config.seed}), "
            f"track {track_path}"
            + (f", params {params_path}" if params_path else "")
            + (f", design track {design_path}" if design_path else "")
            + f"; start at s = {s0:.3f} m on the model"
        )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console script entry point."""
    raw = list(sys.argv[1:] if argv is None else argv)
    if "--ros-args" in raw:  # tolerate `ros2 run ... --ros-args ...`: nothing to read there
        raw = raw[: raw.index("--ros-args")]
    try:
        return run_cli(raw)
    except (RailLocalizationError, ValueError, OSError, yaml.YAMLError) as exc:
        msg = " ".join(str(exc).split())
        print(f"simulate: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
