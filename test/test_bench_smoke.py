"""`make bench` smoke run: every benchmark part runs in quick mode and reports its metrics."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bench.run import PARTS

pytestmark = pytest.mark.slow  # the whole quick benchmark in a subprocess

REPO = Path(__file__).resolve().parents[1]
# network_sim and turnout are left to their own tests (test_bench_network_sim.py runs the
# simulated-network scenario end to end; the turnout core has its own): their quick runs
# alone took about 2 minutes of the suite's time
SMOKE_PARTS = [p for p in PARTS if p not in ("network_sim", "turnout")]
REQUIRED = (
    "pose_update_us",
    "reference_pose_update_us",
    "projection_points_per_s",
    "postprocess_msgs_per_s",
    "bag_read_msgs_per_s",
    "node_latency_p99_ms",
    "design_load_s",
    "design_position_tangent_us",
)


def test_quick_bench_writes_every_required_metric(tmp_path: Path) -> None:
    out = tmp_path / "bench_results.json"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "bench.run",
            "--quick",
            "--output",
            str(out),
            "--only",
            *SMOKE_PARTS,
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=540,
    )
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    data = json.loads(out.read_text())
    assert data["quick"] is True and data["failed_parts"] == []
    for key in REQUIRED:
        assert key in data, f"{key} missing from bench_results.json"
        assert data[key] > 0.0, f"{key} = {data[key]}"
    assert "targets met:" in result.stdout
