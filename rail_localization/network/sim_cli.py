"""``simulate --network KIND``: the options and outputs of a run through a generated network.

Outputs (beside the single-track ones: the bag, ``--track-output``, ``--params-output``):
the network YAML as the track file; in the bag, ``/ground_truth/track`` (std_msgs/String,
the true track id, one per change of track and one per second); beside the bag,
``<BAG_DIR>_track_path.json`` (the truth in the ``track_path.json`` format, method
``truth``) and ``<BAG_DIR>_truth.csv`` (stamp, track, s on it, per sample).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from rail_localization import bag_io
from rail_localization.network.generate import (
    CRS_CHOICES,
    KINDS,
    TRACK_SPACING,
    SurveyOptions,
    generate,
    write_network_file,
)
from rail_localization.network.sim_run import NetworkRun, parse_route, simulate_network
from rail_localization.simulation import SimulationConfig, SimulationError

STRING = "std_msgs/msg/String"
TRACK_TOPIC = "/ground_truth/track"
_String = bag_io.TYPESTORE.types[STRING]


def add_network_arguments(p: argparse.ArgumentParser) -> None:
    """The ``track network`` option group of ``simulate``."""
    g = p.add_argument_group(
        "track network (drive a route through a generated network; the track file is then "
        "the network YAML; also written: /ground_truth/track in the bag, "
        "<BAG_DIR>_track_path.json and <BAG_DIR>_truth.csv (stamp, track, s) beside it; "
        "--length, --landmarks, --landmark-span and --fixes do not apply)"
    )
    g.add_argument(
        "--network",
        choices=KINDS,
        help="double_track: two tracks --track-spacing apart with a crossover (route "
        "up_1,crossover,down_2); station: a siding (main_1,siding,main_3); junction: "
        "approach splitting into main and branch (approach,branch)",
    )
    g.add_argument(
        "--route",
        metavar="ID[:-],...",
        help="tracks driven, in order, ':-' against their direction (default: the network's "
        "route above); the run goes forward along it, stops and comes back",
    )
    g.add_argument(
        "--track-spacing",
        type=float,
        default=TRACK_SPACING,
        metavar="M",
        help="double_track, station: distance between the parallel tracks' centrelines",
    )
    g.add_argument(
        "--main-length", type=float, default=250.0, metavar="M", help="junction: the main leg"
    )
    g.add_argument(
        "--branch-length", type=float, default=200.0, metavar="M", help="junction: the branch"
    )
    g.add_argument(
        "--landmark-spacing",
        type=float,
        default=50.0,
        metavar="M",
        help="targets along every track (0: none)",
    )
    g.add_argument(
        "--gnss-rate", type=float, default=1.0, metavar="HZ", help="GNSS fixes (0: none)"
    )
    g.add_argument(
        "--tunnel",
        type=float,
        nargs=2,
        action="append",
        default=[],
        metavar=("FROM", "TO"),
        help="no GNSS between these route distances (m, repeatable)",
    )
    g.add_argument(
        "--gnss-jumps",
        type=float,
        default=0.0,
        metavar="SHARE",
        help="share of the fixes 200 m off in a random horizontal direction (outliers)",
    )
    g.add_argument(
        "--gnss-noise",
        type=float,
        default=SimulationConfig.fix_sigma_horizontal,
        metavar="M",
        help="1σ horizontal GNSS noise per axis (vertical: twice it)",
    )
    g.add_argument(
        "--network-crs",
        choices=CRS_CHOICES,
        default="EPSG:4978",
        help="CRS of the network file (ECEF, or lon/lat/ellipsoidal height)",
    )


def network_run(args: argparse.Namespace, config: SimulationConfig) -> NetworkRun:
    """Generate the network ``args.network`` and simulate the run it asks for."""
    opts: dict[str, Any] = {"gauge": config.gauge, "origin": config.origin}
    opts["azimuth_deg"] = config.azimuth_deg
    if args.network in ("double_track", "station"):
        opts["spacing"] = args.track_spacing
    else:
        opts.update(main_length=args.main_length, branch_length=args.branch_length)
    net = generate(args.network, **opts)
    if not (args.gnss_noise >= 0.0):
        raise SimulationError(f"--gnss-noise must be >= 0 m, got {args.gnss_noise}")
    config = dataclasses.replace(
        config, fix_sigma_horizontal=args.gnss_noise, fix_sigma_vertical=2.0 * args.gnss_noise
    )
    survey = SurveyOptions(
        spacing=config.survey_spacing,
        model=config.survey_model,
        sigma=config.survey_sigma,
        common_sigma=config.survey_common_sigma,
        rail_sigma=config.survey_rail_sigma,
        landmark_spacing=args.landmark_spacing,
        landmark_sigma=config.landmark_sigma,
    )
    return simulate_network(
        net,
        parse_route(args.route) if args.route else None,
        config,
        survey=survey,
        gnss_rate=args.gnss_rate,
        tunnels=[(float(a), float(b)) for a, b in args.tunnel],
        gnss_jumps=args.gnss_jumps,
        forward_distance=args.forward_distance,
    )


def track_stream(nrun: NetworkRun) -> tuple[str, str, np.ndarray, Any]:
    """The ``/ground_truth/track`` stream for ``write_bag(extra=...)``."""
    idx = nrun.track_message_indices()
    ids = nrun.track_ids
    return (
        TRACK_TOPIC,
        STRING,
        nrun.run.stamps_ns[idx],
        lambda i: _String(data=ids[int(idx[i])]),
    )


def write_truth_files(nrun: NetworkRun, out: Path) -> tuple[Path, Path]:
    """``<out>_track_path.json`` and ``<out>_truth.csv`` beside the bag ``out``."""
    path_json = out.parent / f"{out.name}_track_path.json"
    path_json.write_text(json.dumps({"methods": {"truth": nrun.truth_path()}}, indent=1) + "\n")
    path_csv = out.parent / f"{out.name}_truth.csv"
    with path_csv.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["stamp", "track", "s"])
        for t, tid, s in zip(nrun.run.truth.stamps, nrun.track_ids, nrun.track_s, strict=True):
            w.writerow([f"{t:.3f}", tid, f"{s:.6f}"])
    return path_json, path_csv


def write_network_track(nrun: NetworkRun, path: Path, crs: str) -> float:
    """Write the network YAML; the true start's ``s`` on the surveyed first track (m)."""
    from rail_localization.network import load_network

    write_network_file(path, nrun.network, nrun.survey, crs=crs)
    model = load_network(path).track(nrun.route[0][0]).model
    assert model is not None  # a YAML two-rail track always has its 3-D model
    return float(model.project(nrun.run.truth.positions[0]))


def write_outputs(
    nrun: NetworkRun,
    out: Path,
    track: Path,
    params: Path | None = None,
    *,
    storage: str = "mcap",
    encoder_input: str = "both",
    overwrite: bool = False,
    crs: str = "EPSG:4978",
) -> tuple[dict[str, int], float, tuple[Path, Path]]:
    """Write a network run: the bag ``out`` (with ``/ground_truth/track``), the network
    YAML ``track``, the truth files beside the bag and, optionally, the params file.
    Returns (messages per topic, the start's s on the surveyed first track, truth files).
    An existing output is refused (BagError) unless ``overwrite``."""
    from rail_localization.nodes.simulate import refuse_existing, write_bag, write_params_file

    truth = (out.parent / f"{out.name}_track_path.json", out.parent / f"{out.name}_truth.csv")
    for p in (out, track, *truth, *([params] if params else [])):
        refuse_existing(p, overwrite)
    counts = write_bag(
        nrun.run,
        out,
        storage=storage,
        encoder_input=encoder_input,
        overwrite=overwrite,
        extra=[track_stream(nrun)],
    )
    s0 = write_network_track(nrun, track, crs)
    truth_files = write_truth_files(nrun, out)
    if params is not None:
        write_params_file(
            params,
            track_file=str(track.resolve()),
            initial_track_distance=s0,
            config=nrun.run.config,
            encoder_input=encoder_input,
            extra={"initial_track": nrun.route[0][0]},
        )
    return counts, s0, truth_files


def run(
    args: argparse.Namespace, config: SimulationConfig, out: Path, track: Path, params: Path | None
) -> int:
    """``simulate --network``: the bag, the network track file and the truth files."""
    from rail_localization.nodes.simulate import refuse_existing

    if args.design:
        raise SimulationError("--network and --design: give one of them, not both")
    for p in (out.parent / f"{out.name}_track_path.json", out.parent / f"{out.name}_truth.csv"):
        refuse_existing(p, args.overwrite)
    nrun = network_run(args, config)
    counts, _, truth_files = write_outputs(
        nrun,
        out,
        track,
        params,
        storage=args.storage,
        encoder_input=args.encoder_input,
        overwrite=args.overwrite,
        crs=args.network_crs,
    )
    if not args.quiet:
        route = ",".join(t + (":-" if d < 0 else "") for t, d in nrun.route)
        print(
            f"wrote {out} ({sum(counts.values())} messages, {nrun.run.info['duration_s']:.0f} s, "
            f"route {route}), network {track}, truth {truth_files[0]}"
            + (f", params {params}" if params else "")
        )
    return 0
