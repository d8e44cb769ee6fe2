"""`make bench` smoke run: every benchmark part runs in quick mode and reports its metrics."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from bench.run import PARTS

pytestmark = pytest.mark.slow  # the whole quick benchmark in subprocesses

REPO = Path(__file__).resolve().parents[1]
# network_sim and turnout are left to their own tests (test_bench_network_sim.py runs the
# simulated-network scenario end to end; the turnout core has its own): their quick runs
# alone took about 2 minutes of the suite's time
SMOKE_PARTS = [p for p in PARTS if p not in ("network_sim", "turnout")]
# Two `bench.run` processes at once, one per core (each claims a ROS domain of its own): the
# shape benchmark is about as long as postprocess and accuracy together. Only that every
# part runs and reports is checked here, so the timings they perturb do not matter.
SECOND = ("postprocess", "accuracy")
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
    groups = [[p for p in SMOKE_PARTS if p not in SECOND], [p for p in SMOKE_PARTS if p in SECOND]]
    assert sorted(groups[0] + groups[1]) == sorted(SMOKE_PARTS) and all(groups)
    outputs = [tmp_path / f"bench_results_{k}.json" for k in range(len(groups))]
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "bench.run", "--quick", "--output", str(out), "--only", *parts],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for parts, out in zip(groups, outputs, strict=True)
    ]
    try:
        results = [p.communicate(timeout=540) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    data: dict[str, Any] = {}
    for proc, (stdout, stderr), out in zip(procs, results, outputs, strict=True):
        assert proc.returncode == 0, stdout[-2000:] + stderr[-2000:]
        part = json.loads(out.read_text())
        assert part["quick"] is True and part["failed_parts"] == []
        assert "targets met:" in stdout
        data.update(part)
    for key in REQUIRED:
        assert key in data, f"{key} missing from bench_results.json"
        assert data[key] > 0.0, f"{key} = {data[key]}"
