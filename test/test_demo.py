"""`make demo` end to end: simulate, live localizer over DDS, postprocess, the accuracy table."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_demo_writes_summary_plots_and_prints_the_table(tmp_path: Path) -> None:
    out = tmp_path / "demo_output"
    result = subprocess.run(
        [sys.executable, "-m", "rail_localization.demo", "--output", str(out)],
        cwd=tmp_path, capture_output=True, text=True, timeout=400,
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
