"""Issue 14 benchmark: simulated runs through track networks, post-processed on the network.

Each scenario generates a network (`network.generate`), drives the trolley through it
(`network.sim_run.simulate_network`: forward along the route, stop, back, so every switch
is passed facing and trailing), writes the bag, the network YAML and the truth as
``simulate --network`` does (`network.sim_cli.write_outputs`), then replays the bag as
``postprocess`` does with the network as track_file (`network.offline.replay_network_bag`,
`network_encoder_methods`) and scores the found paths against ``<bag>_track_path.json``
(`network.evaluation.score_path`):

- switch passages with the correct way: a passage is a change of track in the truth;
  it is correct when the ``smoothed`` path names the truth's track on both sides of it, from
  ``MARGIN_S`` to ``WINDOW_S`` s before and after (clipped to the stretches);
- sequence equal (smoothed, filtered), wrong-track time fraction, position RMS (m) of
  ``smoothed`` and ``filtered`` against the simulator's truth.

Scenarios: (a) junction, GNSS before and after the switch, no landmarks; (b) junction,
landmarks only; (c) junction in a tunnel (fixes only on the approach, > 40 m before the
switch; legs of different length, the trolley driving past where the shorter leg ends),
also with the tracker's wheel-difference evidence off (``TrackerConfig(wheel_difference=
False)``: the branch is then found from the encoders' distance alone); (d) double track
through the crossover and (e) station through the siding, each with GNSS and with
landmarks. Targets (issue 14): 100 % correct switch ways in (a), (b), (d), (e); the branch
found in (c). Full: ``SEEDS`` seeds per scenario on the generators' default networks at
2 m/s, encoders at 100 Hz; quick: one seed on shorter networks at 3 m/s, encoders at 50 Hz.
"""

from __future__ import annotations

import json
import math
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rail_localization.bag_reader import GroundTruth
from rail_localization.network import load_network
from rail_localization.network.evaluation import score_path
from rail_localization.network.generate import SurveyOptions, generate
from rail_localization.network.offline import (
    network_encoder_methods,
    position_errors,
    replay_network_bag,
)
from rail_localization.network.sim_cli import write_outputs
from rail_localization.network.sim_run import NetworkRun, simulate_network
from rail_localization.network.tracker import TrackerConfig
from rail_localization.params import settings_from_values
from rail_localization.simulation import SimulationConfig

PREFIX = "network_sim"
SEEDS = (2013, 2014, 2015, 2016)
QUICK_SEED = 2013
SPEED = 2.0  # m/s cruise
QUICK_SPEED, QUICK_RATE = 3.0, 50.0  # quick runs: faster, encoders at 50 Hz (fewer messages)
WINDOW_S = 10.0  # a passage is judged on this much time either side of it ...
MARGIN_S = 0.5  # ... except this close to it (the joint itself)


@dataclass(frozen=True)
class Scenario:
    """One bench scenario: network kind and generator options (full and quick), sensors."""

    key: str  # metric infix
    label: str  # report row
    kind: str
    options: Mapping[str, float] = field(default_factory=dict)
    quick_options: Mapping[str, float] = field(default_factory=dict)
    landmark_spacing: float = 0.0  # m (0: none)
    gnss_rate: float = 1.0  # Hz (0: none)
    tunnel_from: float | None = None  # route distance (m) from which there is no GNSS
    quick_tunnel_from: float | None = None
    wheel_difference: bool = True
    target: str = "switch_ways"  # "switch_ways": 100 % correct; "branch": sequence equal


SCENARIOS: tuple[Scenario, ...] = (
    Scenario(
        "junction_gnss",
        "(a) junction, GNSS before and after the switch",
        "junction",
        quick_options={"approach": 60.0, "main_length": 100.0, "branch_length": 100.0},
    ),
    Scenario(
        "junction_landmarks",
        "(b) junction, landmarks only (every 50 m)",
        "junction",
        quick_options={"approach": 60.0, "main_length": 100.0, "branch_length": 100.0},
        landmark_spacing=50.0,
        gnss_rate=0.0,
    ),
    Scenario(
        "junction_tunnel",
        "(c) junction in a tunnel, GNSS on the approach only, legs of different length",
        "junction",
        options={"main_length": 150.0, "branch_length": 250.0},
        quick_options={"approach": 60.0, "main_length": 60.0, "branch_length": 120.0},
        tunnel_from=150.0,
        quick_tunnel_from=30.0,
        target="branch",
    ),
    Scenario(
        "junction_tunnel_distance_only",
        "(c) the same, wheel-difference evidence off (distance alone)",
        "junction",
        options={"main_length": 150.0, "branch_length": 250.0},
        quick_options={"approach": 60.0, "main_length": 60.0, "branch_length": 120.0},
        tunnel_from=150.0,
        quick_tunnel_from=30.0,
        wheel_difference=False,
        target="branch",
    ),
    Scenario(
        "double_track_gnss",
        "(d) double track through the crossover, GNSS",
        "double_track",
        quick_options={"length": 250.0, "crossover_at": 60.0},
    ),
    Scenario(
        "double_track_landmarks",
        "(d) double track through the crossover, landmarks only",
        "double_track",
        quick_options={"length": 250.0, "crossover_at": 60.0},
        landmark_spacing=50.0,
        gnss_rate=0.0,
    ),
    Scenario(
        "station_gnss",
        "(e) station through the siding, GNSS",
        "station",
        quick_options={"length": 330.0, "siding_at": 60.0, "platform": 40.0},
    ),
    Scenario(
        "station_landmarks",
        "(e) station through the siding, landmarks only",
        "station",
        quick_options={"length": 330.0, "siding_at": 60.0, "platform": 40.0},
        landmark_spacing=50.0,
        gnss_rate=0.0,
    ),
)


def _at(entries: Sequence[Mapping[str, Any]], t: np.ndarray) -> list[str]:
    """Track of a path at times ``t`` (s): the last stretch started at or before t."""
    firsts = np.array([float(e["first_stamp"]) for e in entries])
    idx = np.clip(np.searchsorted(firsts, t, side="right") - 1, 0, len(entries) - 1)
    return [str(entries[i]["track"]) for i in idx]


def switch_passages(
    found: Sequence[Mapping[str, Any]],
    truth: Sequence[Mapping[str, Any]],
    *,
    window: float = WINDOW_S,
    margin: float = MARGIN_S,
    step: float = 0.05,
) -> list[bool]:
    """Per change of track in ``truth`` (track_path entries, stamps s): whether ``found``
    names the truth's track from ``margin`` to ``window`` s on both sides of it (each side
    clipped to its truth stretch)."""
    out = []
    for k in range(len(truth) - 1):
        a, b = truth[k], truth[k + 1]
        t_k = 0.5 * (float(a["last_stamp"]) + float(b["first_stamp"]))
        before = np.arange(max(t_k - window, float(a["first_stamp"])), t_k - margin + 1e-9, step)
        after = np.arange(t_k + margin, min(t_k + window, float(b["last_stamp"])) + 1e-9, step)
        ok = all(x == str(a["track"]) for x in _at(found, before))
        ok = ok and all(x == str(b["track"]) for x in _at(found, after))
        out.append(ok)
    return out


def _settings(params: Path) -> Any:
    """The postprocess settings of a ``--params-output`` file (without ROS)."""
    doc = yaml.safe_load(params.read_text())
    values = doc["/**"]["ros__parameters"]
    return settings_from_values(values, base_dirs=[params.parent])


def _ground_truth(nrun: NetworkRun) -> GroundTruth:
    tr = nrun.run.truth
    return GroundTruth(
        stamps_ns=np.asarray(nrun.run.stamps_ns, dtype=np.int64),
        positions=tr.positions,
        quaternions=tr.quaternions,
        duplicates=0,
    )


def run_one(sc: Scenario, seed: int, *, quick: bool) -> dict[str, Any]:
    """Simulate, write and post-process one scenario run; its scores."""
    opts = dict(sc.quick_options if quick else sc.options)
    net = generate(sc.kind, **opts)
    config = (
        SimulationConfig(seed=seed, speed=QUICK_SPEED, rate=QUICK_RATE)
        if quick
        else SimulationConfig(seed=seed, speed=SPEED)
    )
    survey = SurveyOptions(landmark_spacing=sc.landmark_spacing)
    tunnel = sc.quick_tunnel_from if quick else sc.tunnel_from
    tunnels = [(tunnel, 1e6)] if tunnel is not None else []
    t0 = time.perf_counter()
    nrun = simulate_network(
        net, None, config, survey=survey, gnss_rate=sc.gnss_rate, tunnels=tunnels
    )
    with tempfile.TemporaryDirectory(prefix="bench_network_sim_") as tmp:
        d = Path(tmp)
        bag, track, params = d / sc.key, d / f"{sc.key}_track.yaml", d / f"{sc.key}.yaml"
        counts, _, (truth_json, _) = write_outputs(
            nrun, bag, track, params, encoder_input="joint_state"
        )
        t_sim = time.perf_counter() - t0
        settings = _settings(params)
        network = load_network(settings.track_path)
        t0 = time.perf_counter()
        replay = replay_network_bag(
            bag,
            network,
            settings,
            tracker_config=TrackerConfig(wheel_difference=sc.wheel_difference),
        )
        methods, paths = network_encoder_methods(replay, settings.pipeline)
        t_post = time.perf_counter() - t0
        truth = json.loads(truth_json.read_text())["methods"]["truth"]
    errors = position_errors({k: methods[k] for k in ("smoothed", "filtered")}, _ground_truth(nrun))
    found = {k: paths[k].track_path() for k in ("smoothed", "filtered")}
    scores = {k: score_path(v, truth) for k, v in found.items()}
    return {
        "truth": [e["track"] for e in truth],
        "found": scores["smoothed"].found,
        "filtered_found": scores["filtered"].found,
        "passages": switch_passages(found["smoothed"], truth),
        "filtered_passages": switch_passages(found["filtered"], truth),
        "sequence_equal": scores["smoothed"].sequence_equal,
        "filtered_sequence_equal": scores["filtered"].sequence_equal,
        "wrong_fraction": scores["smoothed"].wrong_fraction,
        "filtered_wrong_fraction": scores["filtered"].wrong_fraction,
        "smoothed_rms": errors["smoothed"]["position_rms_m"],
        "filtered_rms": errors["filtered"]["position_rms_m"],
        "fixes": counts.get("/fix", 0),
        "detections": len(nrun.run.detections.stamps),
        "duration_s": float(nrun.run.info["duration_s"]),
        "simulate_s": t_sim,
        "postprocess_s": t_post,
    }


def _rms(values: Sequence[float]) -> float:
    return math.sqrt(float(np.mean(np.square(values)))) if values else math.nan


def summarise(sc: Scenario, runs: Sequence[Mapping[str, Any]], failed: int = 0) -> dict[str, float]:
    """The scenario's metrics over its runs (``PREFIX_<key>_...``) and its target flag
    (missed when any of its ``failed`` runs raised)."""
    p = f"{PREFIX}_{sc.key}"
    if not runs:
        return {f"{p}_seeds": 0.0, f"{p}_failed_runs": float(failed), _met_key(sc): 0.0}
    passages = [x for r in runs for x in r["passages"]]
    f_passages = [x for r in runs for x in r["filtered_passages"]]
    out = {
        f"{p}_seeds": float(len(runs)),
        f"{p}_switch_passages": float(len(passages)),
        f"{p}_switch_ways_correct": float(np.mean(passages)) if passages else math.nan,
        f"{p}_filtered_switch_ways_correct": float(np.mean(f_passages)) if f_passages else math.nan,
        f"{p}_sequence_equal": float(np.mean([r["sequence_equal"] for r in runs])),
        f"{p}_filtered_sequence_equal": float(
            np.mean([r["filtered_sequence_equal"] for r in runs])
        ),
        f"{p}_wrong_track_fraction": float(np.mean([r["wrong_fraction"] for r in runs])),
        f"{p}_filtered_wrong_track_fraction": float(
            np.mean([r["filtered_wrong_fraction"] for r in runs])
        ),
        f"{p}_smoothed_position_rms_m": _rms([r["smoothed_rms"] for r in runs]),
        f"{p}_filtered_position_rms_m": _rms([r["filtered_rms"] for r in runs]),
        f"{p}_fixes_per_run": float(np.mean([r["fixes"] for r in runs])),
        f"{p}_detections_per_run": float(np.mean([r["detections"] for r in runs])),
        f"{p}_run_duration_s": float(np.mean([r["duration_s"] for r in runs])),
        f"{p}_postprocess_s": float(np.mean([r["postprocess_s"] for r in runs])),
    }
    out[f"{p}_failed_runs"] = float(failed)
    if sc.target == "branch":
        met = all(r["sequence_equal"] for r in runs)
    else:
        met = bool(passages) and all(passages)
    out[_met_key(sc)] = float(met and failed == 0)
    return out


def _met_key(sc: Scenario) -> str:
    what = "branch_found" if sc.target == "branch" else "switch_ways_100"
    return f"{PREFIX}_{sc.key}_{what}_met"


def run(*, quick: bool = False) -> dict[str, float]:
    """Every scenario over its seeds; prints one line per run and the table to stderr."""
    seeds = (QUICK_SEED,) if quick else SEEDS
    out: dict[str, float] = {}
    for sc in SCENARIOS:
        runs = []
        failed = 0
        for seed in seeds:
            try:
                r = run_one(sc, seed, quick=quick)
            except (ValueError, OSError) as exc:  # the project's errors: a missed run
                failed += 1
                print(f"[bench network_sim] {sc.key} seed {seed}: FAILED: {exc}", file=sys.stderr)
                continue
            runs.append(r)
            print(
                f"[bench network_sim] {sc.key} seed {seed}: truth {' '.join(r['truth'])}; "
                f"smoothed {' '.join(r['found'])}; filtered {' '.join(r['filtered_found'])}; "
                f"passages {sum(r['passages'])}/{len(r['passages'])}; smoothed RMS "
                f"{r['smoothed_rms']:.3f} m; simulate {r['simulate_s']:.1f} s, postprocess "
                f"{r['postprocess_s']:.1f} s",
                file=sys.stderr,
            )
        out.update(summarise(sc, runs, failed))
    out[f"{PREFIX}_seeds"] = float(len(seeds))
    return out


if __name__ == "__main__":
    for k, v in sorted(run(quick="--quick" in sys.argv).items()):
        print(f"{k:64s} {v:.4g}")
