"""The ground truth on disk (`bag_reader.GroundTruth.spill`, issue 19): the same numbers
bit for bit, and the evaluation on it (`evaluation.Trajectory.from_arrays` keeping the
positions and quaternions on disk) gives the very floats of the in-memory truth."""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_evaluation_stream import _Method

from rail_localization import evaluation as ev
from rail_localization.bag_reader import GroundTruth
from rail_localization.spill import SpilledArray


def _truth(seed: int = 5, m: int = 4000) -> GroundTruth:
    rng = np.random.default_rng(seed)
    ns = np.cumsum(rng.integers(5_000_000, 15_000_000, m)) + 1_700_000_000 * 10**9
    q = Rotation.random(m, random_state=seed).as_quat() * rng.uniform(0.5, 2.0, (m, 1))
    return GroundTruth(ns.astype(np.int64), rng.normal(size=(m, 3)) * 100.0, q, 2)


def test_spilled_truth_is_the_truth_bit_for_bit(tmp_path: Path) -> None:
    truth = _truth()
    spilled = pickle.loads(pickle.dumps(truth.spill(tmp_path / "spill")))  # as a worker gets it
    assert len(spilled) == len(truth) == 4000 and spilled.duplicates == 2
    for a, b in zip(spilled.arrays(), truth.arrays(), strict=True):
        assert isinstance(a, SpilledArray)
        np.testing.assert_array_equal(np.asarray(a), b, strict=True)


def test_trajectory_on_disk_reads_the_normalised_rows(tmp_path: Path) -> None:
    truth = _truth()
    whole = ev.Trajectory.from_arrays(*truth.arrays())
    disk = ev.Trajectory.from_arrays(*truth.spill(tmp_path).arrays())
    assert isinstance(disk.positions, SpilledArray)
    assert isinstance(disk.quaternions, ev.UnitRows) and disk.quaternions.shape == (4000, 4)
    np.testing.assert_array_equal(disk.stamps, whole.stamps, strict=True)
    np.testing.assert_array_equal(np.asarray(disk.quaternions), whole.quaternions, strict=True)
    rng = np.random.default_rng(1)
    keys: list[Any] = [
        slice(10, 2000),
        slice(None, None, 7),
        np.sort(rng.integers(0, 4000, 300)),
        rng.random(4000) < 0.3,
        17,
        (slice(5, 50), 2),
    ]
    for key in keys:
        np.testing.assert_array_equal(disk.quaternions[key], whole.quaternions[key], strict=True)
        np.testing.assert_array_equal(disk.positions[key], whole.positions[key], strict=True)


@pytest.mark.parametrize("leaf", [128, 1000, ev.EVAL_LEAF])
def test_statistics_on_the_spilled_truth_are_the_same_floats(tmp_path: Path, leaf: int) -> None:
    truth = _truth()
    rng = np.random.default_rng(7)
    t = truth.stamps
    n = 9000
    ns = np.sort(rng.integers(int((t[0] - 1) * 1e9), int((t[-1] + 1) * 1e9), n))
    ns[200:220] = truth.stamps_ns[40:60]  # stamps on truth samples
    ns = np.sort(ns)
    methods = {k: _Method(ns, rng.normal(size=(n, 3)) * 100, rng.normal(size=(n, 4))) for k in "ab"}
    whole = ev.method_statistics(methods, ev.Trajectory.from_arrays(*truth.arrays()), leaf=leaf)
    disk_ref = ev.Trajectory.from_arrays(*truth.spill(tmp_path).arrays())
    assert ev.method_statistics(methods, disk_ref, leaf=leaf) == whole
    # and the whole-run errors of the in-memory truth (the chunked scoring's reference)
    assert whole == {
        k: e.stats()
        for k, e in ev.method_errors(methods, ev.Trajectory.from_arrays(*truth.arrays())).items()
    }


def test_bad_spilled_truth_is_an_evaluation_error(tmp_path: Path) -> None:
    truth = _truth(m=300)
    bad_q = truth.quaternions.copy()
    bad_q[123] = 0.0
    zero = GroundTruth(truth.stamps_ns, truth.positions, bad_q, 0).spill(tmp_path / "z")
    with pytest.raises(ev.EvaluationError, match="'ground truth': zero quaternion"):
        ev.Trajectory.from_arrays(*zero.arrays(), name="ground truth")
    bad_p = truth.positions.copy()
    bad_p[250, 1] = np.nan
    nan = GroundTruth(truth.stamps_ns, bad_p, truth.quaternions, 0).spill(tmp_path / "n")
    with pytest.raises(ev.EvaluationError, match="non-finite values"):
        ev.Trajectory.from_arrays(*nan.arrays(), name="ground truth")
    short = SpilledArray(nan.positions.path, (300, 3))
    with pytest.raises(ev.EvaluationError, match=r"expected positions \(299, 3\)"):
        ev.Trajectory.from_arrays(nan.stamps_s[:299], short, nan.quaternions)


def test_projection_in_chunks_is_the_whole_projection(tmp_path: Path) -> None:
    from rail_localization.nodes import simulate as sim_cli
    from rail_localization.pose import poses_at
    from rail_localization.simulation import SimulationConfig, simulate
    from rail_localization.track import load_track

    run = simulate(SimulationConfig(seed=3, line_length=160.0, forward_distance=40.0))
    track = load_track(sim_cli.write_track_file(run, tmp_path / "track.yaml"))
    rng = np.random.default_rng(2)
    s = rng.uniform(0.0, track.length, 5000)
    p, _ = poses_at(track, s, wheelbase=1.0, clamp=True)
    p = p + rng.normal(0.0, 0.05, p.shape)  # off the rail, as a truth is
    truth_on_disk = tmp_path / "p.npy"
    np.save(truth_on_disk, p)
    spilled = SpilledArray(truth_on_disk, p.shape)
    for stride, chunk in [(1, 300), (3, 1000), (7, None)]:
        want = track.project(p[::stride])
        got = ev.project_in_chunks(track, spilled, stride=stride, chunk=chunk)
        np.testing.assert_array_equal(got, want, strict=True)
        np.testing.assert_array_equal(ev.project_in_chunks(track, p, stride=stride), want)


def _truth_bag(path: Path, ns: Any, rng: np.random.Generator) -> Path:
    """A bag with only ``/ground_truth/odom`` at the header stamps ``ns`` (random poses)."""
    from rail_localization import bag_io

    with bag_io.BagWriter(path) as w:
        w.add_topic("/ground_truth/odom", bag_io.ODOMETRY)
        for k, t in enumerate(ns):
            p = rng.normal(size=3) * 1000.0
            q = Rotation.random(random_state=k).as_quat()
            msg = bag_io.odometry_msg(
                stamp=bag_io.time_from_ns(int(t)),
                frame_id="earth",
                child_frame_id="gt",
                position=p,
                quaternion=q,
            )
            w.write("/ground_truth/odom", 1_800_000_000 * 10**9 + k * 1000, msg)  # list order
    return path


@pytest.mark.parametrize("order", ["sorted", "swapped", "repeated"])
def test_ground_truth_spilled_while_read_is_the_truth_read_whole(
    tmp_path: Path, order: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`bag_reader.read_ground_truth_spilled`: written chunk by chunk (chunks of 7 here),
    the very arrays of `read_ground_truth`; a truth to be sorted or thinned (a pair out of
    order, a repeated stamp) is read whole, as before."""
    from rail_localization.bag_reader import (
        SpilledGroundTruth,
        read_ground_truth,
        read_ground_truth_spilled,
    )

    monkeypatch.setenv("RAIL_LOCALIZATION_CHUNK", "7")
    rng = np.random.default_rng(11)
    ns = (np.arange(60) * 10_000_000 + 1_700_000_000 * 10**9).astype(np.int64)
    if order == "swapped":
        ns[[20, 21]] = ns[[21, 20]]
    elif order == "repeated":
        ns[30] = ns[29]
    bag = _truth_bag(tmp_path / "bag", ns, rng)
    whole = read_ground_truth(bag)
    got = read_ground_truth_spilled(bag, tmp_path / "spill")
    assert whole is not None and got is not None
    assert isinstance(got, SpilledGroundTruth) == (order == "sorted")
    assert len(got) == len(whole) and got.duplicates == whole.duplicates
    for a, b in zip(got.arrays(), whole.arrays(), strict=True):
        np.testing.assert_array_equal(np.asarray(a), b, strict=True)
