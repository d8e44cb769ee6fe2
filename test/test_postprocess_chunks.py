"""Chunked post-processing gives the unchunked result exactly (issue 19).

The replay, the poses and the writers handle `bag_reader.chunk_size` samples at a time;
here a simulated out-and-back run (fixes, landmark detections, slip episodes, one reversal)
is post-processed with a chunk edge exactly at an accepted fix, at the start of a slip
episode and at the reversal (and one sample either side), and the output bag (message for
message), trajectory.csv (byte for byte) and the replay diagnostics are compared with an
unchunked run.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from rail_localization import bag_reader, offline, outputs, params, replay
from rail_localization.methods import compute_methods
from rail_localization.nodes import simulate as sim_cli
from rail_localization.simulation import SimulatedRun, SimulationConfig, simulate
from rail_localization.track import load_track

CONFIG = SimulationConfig(
    seed=19,
    line_length=150.0,
    forward_distance=50.0,
    stop_duration=2.0,
    slip_episodes=3,
    landmarks=4,
)
UNCHUNKED = 10**9


@pytest.fixture(scope="module")
def case(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    d = tmp_path_factory.mktemp("chunks")
    run = simulate(CONFIG)
    track_path = sim_cli.write_track_file(run, d / "track.yaml")
    s0 = sim_cli.initial_track_distance(run, track_path)
    sim_cli.write_bag(run, d / "run", encoder_input="joint_state")
    sim_cli.write_bag(run, d / "run_ticks", encoder_input="ticks")
    values = {
        "track_file": str(track_path),
        "wheel_radius": CONFIG.wheel_radius,
        "ticks_per_revolution": CONFIG.ticks_per_revolution,
        "left_wheel_joint": sim_cli.LEFT_JOINT,
        "right_wheel_joint": sim_cli.RIGHT_JOINT,
        "wheelbase": CONFIG.wheelbase,
        "initial_track_distance": s0,
    }
    settings = params.settings_from_values({**values, "encoder_input": "joint_state"})
    ticks = params.settings_from_values({**values, "encoder_input": "ticks"})
    track = load_track(track_path)
    ref = replay.replay_bag(d / "run", track, settings, chunk=UNCHUNKED)
    return {
        "dir": d,
        "run": run,
        "track": track,
        "settings": settings,
        "ticks": ticks,
        "ref": ref,
        "edges": _edges(run, ref),
    }


def _edges(run: SimulatedRun, ref: replay.ReplayResult) -> dict[str, int]:
    """Sample index (= increment index) of an accepted fix, of the first slip sample and
    of the reversal (the first increment against the direction of the first one)."""
    rec = ref.recording
    fixes = [f for f in rec.fixes if f.accepted and f.source != "initialpose" and f.index > 2]
    assert fixes, "the run needs an accepted fix"
    t = np.asarray(rec.stamps, dtype=float)
    slip_t0 = min(w[0] for w in run.encoders.slip_windows)
    inc = np.asarray(rec.increments, dtype=float)
    moving = np.flatnonzero(np.abs(inc) > 1e-6)
    first = np.sign(inc[moving[0]])
    back = moving[np.sign(inc[moving]) == -first]
    assert len(back), "the run needs a reversal"
    edges = {
        "fix": int(fixes[len(fixes) // 2].index),
        "slip": int(np.searchsorted(t, slip_t0)),
        "reversal": int(back[0]),
    }
    assert all(2 < e < len(t) - 2 for e in edges.values()), edges
    return edges


def _messages(bag: Path) -> list[tuple[str, int, bytes]]:
    with AnyReader([bag]) as r:
        return sorted((c.topic, t, bytes(raw)) for c, t, raw in r.messages())


def _outputs(case: dict[str, Any], out: Path, chunk: int) -> tuple[list[Any], bytes]:
    """Replay, methods and the bag + CSV writers, all with ``chunk``."""
    res = replay.replay_bag(case["dir"] / "run", case["track"], case["settings"], chunk=chunk)
    methods = compute_methods(res, case["track"], case["settings"].pipeline, chunk=chunk)
    outputs.write_bag(out, methods, case["settings"], chunk=chunk)
    outputs.write_csv(out / "trajectory.csv", methods, chunk=chunk)
    return _messages(out), (out / "trajectory.csv").read_bytes()


@pytest.fixture(scope="module")
def reference(case: dict[str, Any], tmp_path_factory: pytest.TempPathFactory) -> Any:
    return _outputs(case, tmp_path_factory.mktemp("ref") / "out", UNCHUNKED)


@pytest.mark.parametrize("event", ["fix", "slip", "reversal"])
@pytest.mark.parametrize("shift", [-1, 0, 1])
def test_a_chunk_edge_at_an_event_changes_nothing(
    case: dict[str, Any], reference: Any, tmp_path: Path, event: str, shift: int
) -> None:
    chunk = case["edges"][event] + shift
    res = replay.replay_bag(case["dir"] / "run", case["track"], case["settings"], chunk=chunk)
    ref = case["ref"]
    assert res.report() == ref.report()
    np.testing.assert_array_equal(res.stamps_ns, ref.stamps_ns)
    for name in ("filtered_s", "filtered_sigma", "filtered_speed"):
        np.testing.assert_array_equal(getattr(res, name), getattr(ref, name))
    np.testing.assert_array_equal(res.recording.increments, ref.recording.increments)
    assert res.recording.fixes == ref.recording.fixes
    msgs, csv = _outputs(case, tmp_path / "out", chunk)
    ref_msgs, ref_csv = reference
    assert len(msgs) == len(ref_msgs) > 0
    assert msgs == ref_msgs
    assert csv == ref_csv


def test_the_edges_are_where_the_events_are(case: dict[str, Any]) -> None:
    """The event indices above are the fix's state, a slip and the sign change."""
    rec = case["ref"].recording
    e = case["edges"]
    assert any(f.accepted and f.index == e["fix"] for f in rec.fixes)
    inc = np.asarray(rec.increments)
    assert np.sign(inc[e["reversal"]]) != np.sign(inc[np.flatnonzero(np.abs(inc) > 1e-6)[0]])
    assert np.all(np.sign(inc[: e["reversal"]]) >= 0) or np.all(np.sign(inc[: e["reversal"]]) <= 0)
    t = np.asarray(rec.stamps)
    assert t[e["slip"] - 1] < min(w[0] for w in case["run"].encoders.slip_windows) <= t[e["slip"]]


def test_ticks_input_chunked_as_unchunked(case: dict[str, Any]) -> None:
    bag = case["dir"] / "run_ticks"
    a = replay.replay_bag(bag, case["track"], case["ticks"], chunk=UNCHUNKED)
    b = replay.replay_bag(bag, case["track"], case["ticks"], chunk=case["edges"]["fix"])
    assert a.report() == b.report()
    np.testing.assert_array_equal(a.filtered_s, b.filtered_s)
    np.testing.assert_array_equal(a.recording.increments, b.recording.increments)


def test_whole_job_small_chunks_from_the_environment(
    case: dict[str, Any], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`offline.process_bag` (evaluation, plots, summary) with RAIL_LOCALIZATION_CHUNK=7."""
    bag = case["dir"] / "run"
    kw = {"track": case["track"]}
    offline.process_bag(bag, tmp_path / "big", case["settings"], chunk=UNCHUNKED, **kw)
    monkeypatch.setenv(bag_reader.CHUNK_ENV, "7")
    assert bag_reader.chunk_size() == 7
    offline.process_bag(bag, tmp_path / "small", case["settings"], **kw)
    a, b = tmp_path / "big" / "run", tmp_path / "small" / "run"
    assert _messages(a) == _messages(b)
    assert (a / "trajectory.csv").read_bytes() == (b / "trajectory.csv").read_bytes()
    sa = json.loads((a / "summary.json").read_text())
    assert sa == json.loads((b / "summary.json").read_text())
    assert (
        sa["methods"]["smoothed"]["position_rms_m"]
        < sa["methods"]["dead_reckoning"]["position_rms_m"]
    )


def test_pose_covariances_on_demand_are_the_batch_ones(case: dict[str, Any]) -> None:
    from rail_localization.methods import PoseCovariances

    res = case["ref"]
    methods = compute_methods(res, case["track"], case["settings"].pipeline, chunk=5)
    cov = methods["filtered"].covariances
    assert isinstance(cov, PoseCovariances)
    full = np.asarray(cov)
    assert full.shape == (len(res.stamps_ns), 6, 6)
    np.testing.assert_array_equal(cov[3:11], full[3:11])
    np.testing.assert_array_equal(cov[-1], full[-1])
    np.testing.assert_array_equal(cov[np.array([0, 7, 2])], full[[0, 7, 2]])
    np.testing.assert_allclose(full, np.transpose(full, (0, 2, 1)), rtol=0, atol=0)
    assert np.all(np.linalg.eigvalsh(full) >= -1e-12)


@pytest.mark.parametrize("text", ["0", "-3", "many"])
def test_a_bad_chunk_size_is_one_clear_error(monkeypatch: pytest.MonkeyPatch, text: str) -> None:
    monkeypatch.setenv(bag_reader.CHUNK_ENV, text)
    with pytest.raises(ValueError, match="positive integer"):
        bag_reader.chunk_size()


def test_default_jobs_one_bag_per_two_cpus() -> None:
    from rail_localization.nodes.postprocess import default_jobs

    assert default_jobs(4, cpus=2) == 1  # one bag already keeps ~1.5 of 2 cores busy
    assert default_jobs(4, cpus=1) == 1
    assert default_jobs(4, cpus=8) == 4
    assert default_jobs(3, cpus=16) == 3
    assert default_jobs(10, cpus=7) == 3
