"""`make demo` end to end: simulate, live localizer over DDS, postprocess, the accuracy table,
and the design line beside its survey points."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_demo_writes_summary_plots_and_prints_the_table(tmp_path: Path) -> None:
    out = tmp_path / "demo_output"
    result = subprocess.run(
        [sys.executable, "-m", "rail_localization.demo", "--output", str(out)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=540,
    )
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) == {"methods", "model_floor_rms_m"}
    methods = summary["methods"]
    assert set(methods) == {"dead_reckoning", "live_filter", "calibrated", "smoothed", "rts"}
    for st in methods.values():
        assert {"position_rms_m", "position_max_m", "orientation_max_deg"} <= set(st)
    dr = methods["dead_reckoning"]["position_rms_m"]
    assert dr / methods["smoothed"]["position_rms_m"] >= 10.0  # the paper's result
    assert methods["rts"]["position_rms_m"] <= 1.5 * summary["model_floor_rms_m"]
    assert methods["live_filter"]["position_rms_m"] < dr / 5.0  # the live node used the fixes
    for name in ("position_errors.png", "orientation_errors.png", "trajectory.png"):
        assert (out / name).stat().st_size > 10_000
    for label in ("dead reckoning", "live filter (DDS)", "RTS smoother", "model floor"):
        assert label in result.stdout
    assert not list(tmp_path.glob(".demo_output.*")), "temporary work directory left behind"

    # The design line beside its survey points (issue 13).
    design = json.loads((out / "design_summary.json").read_text())
    tracks = design["tracks"]
    assert set(tracks) == {"design", "survey_points"}
    d, sp = tracks["design"], tracks["survey_points"]
    assert d["model_floor_rms_m"] < 0.002  # the design is the true line: no model error
    # survey-trolley errors, 1.5 cm per axis at every 30 m station: a centimetre-level floor
    assert 0.005 < sp["model_floor_rms_m"] < 0.05
    assert sp["model_floor_rms_m"] > 10.0 * d["model_floor_rms_m"]
    for t in (d, sp):
        dr_t = t["methods"]["dead_reckoning"]["position_rms_m"]
        assert t["best_method"] != "dead_reckoning"
        assert t["best_position_rms_m"] == min(m["position_rms_m"] for m in t["methods"].values())
        assert t["best_position_rms_m"] < dr_t / 10.0
        assert t["best_position_rms_m"] <= t["best_position_max_m"]
        # never better than the model allows (5 % slack for the floor's own sampling)
        assert t["best_position_rms_m"] >= 0.95 * t["model_floor_rms_m"]
        bag = out / t["output_bag"]
        assert (bag / "metadata.yaml").is_file() and list(bag.glob("*.mcap"))
    assert d["best_position_rms_m"] < 0.02  # landmark survey σ 5 mm: millimetres, not cm
    assert d["best_position_rms_m"] < sp["best_position_rms_m"]  # the exact model pays off
    assert "design alignment" in result.stdout and "survey points" in result.stdout

    # The last lines tell the user what to open, with real paths.
    lines = result.stdout.strip().splitlines()
    tail = lines[max(i for i, line in enumerate(lines) if "Foxglove" in line) :]
    assert len(tail) == 5, tail  # the heading, three bag folders, the layout
    opened = [Path(line.split(":", 1)[1].strip()) for line in tail[1:]]
    assert opened[-1].name == "foxglove_layout.json" and opened[-1].is_file()
    assert {p.resolve() for p in opened[:-1]} == {
        (out / "postprocess" / "paper_run").resolve(),
        *((out / t["output_bag"]).resolve() for t in tracks.values()),
    }
