"""The simulated-network bench (`bench/bench_network_sim.py`): its switch-passage scoring,
its report section, and its scenario (a) end to end through the executables (``simulate
--network junction`` → ``postprocess`` → ``track_path.json`` equal to the truth)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bench import report
from bench.bench_network_sim import SCENARIOS, summarise, switch_passages
from rail_localization.network.evaluation import score_path

BIN = Path(sys.executable).parent


def _e(track: str, first: float, last: float) -> dict[str, object]:
    return {"track": track, "first_stamp": first, "last_stamp": last}


TRUTH = [_e("approach", 0.0, 99.99), _e("branch", 100.0, 199.99), _e("approach", 200.0, 300.0)]


def test_switch_passages_all_correct_with_a_late_switch_inside_the_margin() -> None:
    # the found path changes track 0.3 s late at each joint: inside the 0.5 s margin
    found = [_e("approach", 0.0, 100.29), _e("branch", 100.3, 200.29), _e("approach", 200.3, 300)]
    assert switch_passages(found, TRUTH) == [True, True]


def test_switch_passages_wrong_way_and_late_decision_are_counted() -> None:
    # main instead of branch: both passages (into it and out of it) are wrong
    wrong = [_e("approach", 0.0, 99.99), _e("main", 100.0, 199.99), _e("approach", 200.0, 300)]
    assert switch_passages(wrong, TRUTH) == [False, False]
    # the branch found 3 s after the joint (outside the margin, inside the window)
    late = [_e("approach", 0.0, 100.0), _e("main", 100.01, 103.0), _e("branch", 103.01, 199.99)]
    late.append(_e("approach", 200.0, 300.0))
    assert switch_passages(late, TRUTH) == [False, True]
    # right way near the joint, wrong 20 s later (outside the 10 s window): still correct
    far = [_e("approach", 0.0, 99.99), _e("branch", 100.0, 130.0), _e("main", 130.01, 170.0)]
    far += [_e("branch", 170.01, 199.99), _e("approach", 200.0, 300.0)]
    assert switch_passages(far, TRUTH) == [True, True]


def test_switch_passages_none_on_one_track() -> None:
    assert switch_passages([_e("a", 0.0, 10.0)], [_e("a", 0.0, 10.0)]) == []


def test_scenarios_cover_the_issue_targets() -> None:
    keys = {s.key: s for s in SCENARIOS}
    for k in ("junction_gnss", "junction_landmarks", "double_track_gnss", "station_landmarks"):
        assert keys[k].target == "switch_ways"
    assert keys["junction_landmarks"].gnss_rate == 0.0
    assert keys["junction_gnss"].landmark_spacing == 0.0
    dist = keys["junction_tunnel_distance_only"]
    assert dist.target == "branch" and not dist.wheel_difference and dist.tunnel_from
    # legs of different length, in the full and the quick networks
    for opts in (dist.options, dist.quick_options):
        assert opts["main_length"] != opts["branch_length"]


def test_report_renders_the_simulated_networks_section() -> None:
    p = "network_sim_junction_gnss"
    q = "network_sim_junction_tunnel_distance_only"
    results = {
        f"{p}_seeds": 4.0,
        f"{p}_switch_passages": 8.0,
        f"{p}_switch_ways_correct": 0.875,
        f"{p}_sequence_equal": 0.75,
        f"{p}_filtered_sequence_equal": 1.0,
        f"{p}_wrong_track_fraction": 0.0123,
        f"{p}_smoothed_position_rms_m": 0.031,
        f"{p}_filtered_position_rms_m": 0.052,
        f"{p}_switch_ways_100_met": 0.0,
        f"{q}_seeds": 4.0,
        f"{q}_sequence_equal": 1.0,
        f"{q}_branch_found_met": 1.0,
    }
    text = report.render(results)
    assert "### Simulated networks (`bench_network_sim`)" in text
    row = next(line for line in text.splitlines() if line.startswith("| (a) junction"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    expected = ["4", "87.5 % of 8", "75 %", "100 %", "1.23 %", "3.1 cm", "5.2 cm"]
    assert cells[1:] == [*expected, "100 % **missed**"]
    row = next(line for line in text.splitlines() if "distance alone" in line)
    assert row.rstrip().endswith("branch found met |")
    assert "(b) junction" not in text  # rows without results are left out


@pytest.mark.slow
def test_junction_with_gnss_end_to_end_track_path_equals_truth(tmp_path: Path) -> None:
    """Scenario (a), shortened: GNSS at 1 Hz, no landmarks, 40 m into the branch and back."""
    bag, params = tmp_path / "junction", tmp_path / "junction.yaml"
    sim = [str(BIN / "simulate"), "--output", str(bag), "--network", "junction"]
    sim += ["--landmark-spacing", "0", "--speed", "3", "--rate", "50"]
    sim += ["--forward-distance", "220", "--encoder-input", "joint_state"]
    sim += ["--params-output", str(params), "--quiet"]
    r = subprocess.run(sim, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    out = tmp_path / "out"
    post = [str(BIN / "postprocess"), str(bag), "--output", str(out), "--no-progress"]
    post += ["--ros-args", "--params-file", str(params)]
    r = subprocess.run(post, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    truth = json.loads((tmp_path / "junction_track_path.json").read_text())["methods"]["truth"]
    assert [e["track"] for e in truth] == ["approach", "branch", "approach"]
    found = json.loads((out / "junction" / "track_path.json").read_text())["methods"]
    for method in ("smoothed", "dead_reckoning"):  # both along the most likely whole path
        score = score_path(found[method], truth)
        assert score.sequence_equal, (method, score.found)
        assert score.wrong_fraction < 0.005, (method, score.wrong_fraction)
    # the causal filter may take the straight leg first and change a few metres later, when
    # the fixes tell the legs apart; it ends on the truth's tracks, wrong a few % at most
    causal = score_path(found["filtered"], truth)
    assert causal.found[-2:] == ["branch", "approach"] and causal.wrong_fraction < 0.05
    assert switch_passages(found["smoothed"], truth) == [True, True]
    summary = json.loads((out / "junction" / "summary.json").read_text())
    assert summary["replay"]["track_evaluation"]["smoothed"]["sequence_equal"] is True


def _run(passages: list[bool], equal: bool, rms: float) -> dict[str, object]:
    return {
        "passages": passages,
        "filtered_passages": [False] * len(passages),
        "sequence_equal": equal,
        "filtered_sequence_equal": False,
        "wrong_fraction": 0.01,
        "filtered_wrong_fraction": 0.1,
        "smoothed_rms": rms,
        "filtered_rms": 2 * rms,
        "fixes": 10,
        "detections": 0,
        "duration_s": 100.0,
        "postprocess_s": 1.0,
    }


def test_summarise_pools_passages_and_a_failed_run_misses_the_target() -> None:
    sc = next(s for s in SCENARIOS if s.key == "station_gnss")
    runs = [
        _run([True, True, True, True], True, 0.03),
        _run([True, False, True, True], False, 0.04),
    ]
    out = summarise(sc, runs)
    p = "network_sim_station_gnss"
    assert out[f"{p}_switch_passages"] == 8.0
    assert out[f"{p}_switch_ways_correct"] == pytest.approx(7 / 8)
    assert out[f"{p}_sequence_equal"] == 0.5
    assert out[f"{p}_smoothed_position_rms_m"] == pytest.approx((0.5 * (0.03**2 + 0.04**2)) ** 0.5)
    assert out[f"{p}_switch_ways_100_met"] == 0.0
    good = summarise(sc, runs[:1])
    assert good[f"{p}_switch_ways_100_met"] == 1.0
    assert summarise(sc, runs[:1], failed=1)[f"{p}_switch_ways_100_met"] == 0.0
    assert summarise(sc, [], failed=4)[f"{p}_switch_ways_100_met"] == 0.0
    tunnel = next(s for s in SCENARIOS if s.key == "junction_tunnel_distance_only")
    assert (
        summarise(tunnel, [_run([True, False], True, 0.3)])[
            "network_sim_junction_tunnel_distance_only_branch_found_met"
        ]
        == 1.0
    )
