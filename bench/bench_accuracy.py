"""Issue 8 accuracy targets on the default simulated run, through the user-facing commands.

``simulate`` (seed 2013, the bundled line) → ``postprocess`` twice: once on the
interpolating model (the survey as the paper uses it) and once with ``survey_sigma``
set (smoothing splines). Targets:

- paper's smoothing: position RMS ≥ 10× below dead reckoning;
- best method: ≥ 20× below dead reckoning and within 1.5× the model floor;
- orientation max < 1.0° (interpolating) and < 0.5° (``survey_sigma``).

Full mode runs the default survey of the issue (a point every 30 m, 2 cm noise) and a
dense one (10 m, 5 mm) to show where the survey, not the method, is the limit. Quick
mode drives 60 m on the default survey only (a smoke run; targets still reported).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from rail_localization.track import load_track, write_track

SEED = 2013
METHODS = ("dead_reckoning", "filtered", "calibrated", "smoothed", "rts")


def _bin(name: str) -> str:
    return str(Path(sys.executable).parent / name)


def _check(cmd: list[str]) -> None:
    result = subprocess.run(cmd, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"{Path(cmd[0]).name} failed: {result.stderr.strip()[-500:]}")


def _postprocess(bag: Path, calibration: Path, params: Path, track: Path, out: Path) -> dict:
    _check(
        [
            _bin("postprocess"),
            str(bag),
            "--output",
            str(out),
            "--calibration-bag",
            str(calibration),
            "--no-progress",
            "--ros-args",
            "--params-file",
            str(params),
            "-p",
            f"track_file:={track}",
        ]
    )
    return json.loads((out / bag.name / "summary.json").read_text())


SURVEYS = {
    # the default survey: a point every 30 m per rail, 2 cm noise per axis
    "default": [],
    # a denser, better survey, to show where the survey rather than the method is the limit
    "dense": ["--survey-spacing", "10", "--survey-noise", "0.005"],
}


def run(*, quick: bool = False) -> dict[str, float]:
    """Accuracy figures (m, deg) and the issue 8 targets as ``*_met`` flags."""
    results: dict[str, float] = {}
    for survey, options in SURVEYS.items():
        if quick and survey != "default":
            continue
        results.update(_survey_run(survey, options, quick=quick))
    return results


def _survey_run(survey: str, options: list[str], *, quick: bool) -> dict[str, float]:
    with tempfile.TemporaryDirectory(prefix="bench_accuracy_") as tmp:
        d = Path(tmp)
        bag, cal = d / "run", d / "calibration"
        track_smooth = d / "run_track.yaml"
        params = d / "line.yaml"
        # The targets stand where the full run puts them, also in quick mode.
        forward = ["--forward-distance", "60", "--landmark-span", "20", "240"] if quick else []
        _check(
            [
                _bin("simulate"),
                "--output",
                str(bag),
                "--track-output",
                str(track_smooth),
                "--params-output",
                str(params),
                "--seed",
                str(SEED),
                "--encoder-input",
                "joint_state",
                "--quiet",
                *options,
                *forward,
            ]
        )
        _check(
            [
                _bin("simulate"),
                "--output",
                str(cal),
                "--track-output",
                str(d / "cal.yaml"),
                "--seed",
                str(SEED),
                "--run-seed",
                str(SEED + 1),
                "--forward-distance",
                "40",
                "--landmark-span",
                "20",
                "240",
                "--encoder-input",
                "joint_state",
                "--quiet",
                *options,
            ]
        )
        model = load_track(track_smooth)
        if model.survey_sigma is None:
            raise RuntimeError("simulate wrote a track file without survey_sigma")
        track_interp = d / "run_track_interpolating.yaml"
        write_track(
            track_interp,
            left=_raw(track_smooth, "left_rail"),
            right=_raw(track_smooth, "right_rail"),
            landmarks=model.landmarks,
        )
        results: dict[str, float] = {}
        for variant, track in (("interpolating", track_interp), ("survey_sigma", track_smooth)):
            summary = _postprocess(bag, cal, params, track, d / f"out_{variant}")
            results.update(
                _score(
                    f"accuracy_{survey}_{variant}",
                    summary,
                    orientation_limit=1.0 if variant == "interpolating" else 0.5,
                )
            )
    return results


def _score(prefix: str, summary: dict, *, orientation_limit: float) -> dict[str, float]:
    methods = summary["methods"]
    floor = float(summary["model_floor_rms_m"])
    out: dict[str, float] = {f"{prefix}_model_floor_rms_m": floor}
    for name in METHODS:
        if name in methods:
            for key in ("position_rms_m", "position_max_m", "orientation_max_deg"):
                out[f"{prefix}_{name}_{key}"] = float(methods[name][key])
    dr = methods["dead_reckoning"]["position_rms_m"]
    best_name = min(
        (m for m in METHODS if m in methods and m != "dead_reckoning"),
        key=lambda m: methods[m]["position_rms_m"],
    )
    best = methods[best_name]
    out[f"{prefix}_best_is_rts"] = float(best_name == "rts")
    out[f"{prefix}_smoothing_gain"] = dr / methods["smoothed"]["position_rms_m"]
    out[f"{prefix}_best_gain"] = dr / best["position_rms_m"]
    out[f"{prefix}_best_over_floor"] = best["position_rms_m"] / floor
    out[f"{prefix}_orientation_max_deg"] = best["orientation_max_deg"]
    out[f"{prefix}_smoothing_10x_met"] = float(out[f"{prefix}_smoothing_gain"] >= 10.0)
    out[f"{prefix}_best_20x_met"] = float(out[f"{prefix}_best_gain"] >= 20.0)
    out[f"{prefix}_best_within_1_5_floor_met"] = float(out[f"{prefix}_best_over_floor"] <= 1.5)
    limit = str(orientation_limit).replace(".", "_")
    out[f"{prefix}_orientation_under_{limit}_deg_met"] = float(
        best["orientation_max_deg"] < orientation_limit
    )
    return out


def _raw(track_file: Path, key: str) -> np.ndarray:
    """The surveyed points of one rail as written in the track file (ECEF)."""
    import yaml

    doc = yaml.safe_load(track_file.read_text())
    if doc.get("crs", "EPSG:4978") != "EPSG:4978":
        raise RuntimeError(f"{track_file}: expected an ECEF track file")
    return np.asarray(doc[key], dtype=float)


if __name__ == "__main__":
    for k, v in run(quick="--quick" in sys.argv).items():
        print(f"{k:60s} {v:.4g}")
