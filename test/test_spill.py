"""Per-sample arrays on disk (`spill`) and the post-processor's memory per sample (issue 19).

`SpilledArray` must give back exactly what `SpillWriter` wrote, for every key the writers
and the evaluation use; `compute_methods` with a spill directory must give the same poses
as without, bit for bit, and hold far less per sample: the traced memory the methods keep
for a 4x longer simulated run grows by less than a bound that the in-RAM poses exceed.
"""

from __future__ import annotations

import pickle
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rail_localization import params, replay
from rail_localization.methods import compute_methods
from rail_localization.nodes import simulate as sim_cli
from rail_localization.simulation import SimulationConfig, simulate
from rail_localization.spill import SpilledArray, SpillWriter
from rail_localization.track import load_track


def _written(path: Path, a: np.ndarray, step: int) -> SpilledArray:
    w = SpillWriter(path, len(a), a.shape[1])
    for k in range(0, len(a), step):
        w.write(k, a[k : k + step])
    return w.close()


def test_round_trip_every_key(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    a = rng.normal(size=(1001, 3)) * 1e6
    got = _written(tmp_path / "a.npy", a, 97)
    assert got.shape == (1001, 3) and len(got) == 1001 and got.ndim == 2
    np.testing.assert_array_equal(np.asarray(got), a)
    np.testing.assert_array_equal(got[5], a[5])
    np.testing.assert_array_equal(got[-1], a[-1])
    np.testing.assert_array_equal(got[10:400:3], a[10:400:3])
    idx = rng.integers(0, 1001, size=50)
    np.testing.assert_array_equal(got[idx], a[idx])
    mask = a[:, 0] > 0
    np.testing.assert_array_equal(got[mask], a[mask])
    np.testing.assert_array_equal(got[3:9, 1], a[3:9, 1])
    np.testing.assert_array_equal(got.T, a.T)
    np.testing.assert_array_equal(got.reshape(-1), a.reshape(-1))
    again = pickle.loads(pickle.dumps(got))  # a child process reads the same file
    np.testing.assert_array_equal(again[100:200], a[100:200])
    assert len(pickle.dumps(got)) < 1000  # the path and shape, not the data


def test_empty_and_misfit(tmp_path: Path) -> None:
    empty = SpillWriter(tmp_path / "e.npy", 0, 4).close()
    assert np.asarray(empty).shape == (0, 4)
    assert empty[0:10].shape == (0, 4)
    w = SpillWriter(tmp_path / "m.npy", 5, 3)
    with pytest.raises(ValueError, match="do not fit"):
        w.write(4, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="do not fit"):
        w.write(0, np.zeros((2, 4)))
    w.write(1, np.ones((2, 3)))
    got = np.asarray(w.close())
    np.testing.assert_array_equal(got, [[0, 0, 0], [1, 1, 1], [1, 1, 1], [0, 0, 0], [0, 0, 0]])


def _case(d: Path, forward: float) -> tuple[Any, Any, Any]:
    config = SimulationConfig(
        seed=19, line_length=forward + 120.0, forward_distance=forward, stop_duration=2.0
    )
    run = simulate(config)
    track_path = sim_cli.write_track_file(run, d / "track.yaml")
    s0 = sim_cli.initial_track_distance(run, track_path)
    sim_cli.write_bag(run, d / "run", encoder_input="joint_state")
    settings = params.settings_from_values(
        sim_cli.parameter_values(track_file=track_path, initial_track_distance=s0, config=config)
    )
    track = load_track(track_path)
    return replay.replay_bag(d / "run", track, settings), track, settings


def _kept(result: Any, track: Any, settings: Any, spill: Path | None) -> tuple[int, Any]:
    """Bytes the methods keep (traced, after the call) and the methods."""
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        methods = compute_methods(result, track, settings.pipeline, spill=spill, lazy=False)
        return tracemalloc.get_traced_memory()[0] - before, methods
    finally:
        tracemalloc.stop()


@pytest.mark.slow
def test_spilled_methods_are_identical_and_grow_little(tmp_path: Path) -> None:
    (tmp_path / "short").mkdir()
    (tmp_path / "long").mkdir()
    short = _case(tmp_path / "short", 30.0)
    long = _case(tmp_path / "long", 120.0)
    n_short, n_long = len(short[0].stamps_ns), len(long[0].stamps_ns)
    assert n_long > 3 * n_short
    grow = {}
    for label, spill in (("ram", None), ("disk", tmp_path / "spill")):
        kept_short, _ = _kept(*short, None if spill is None else spill / "short")
        kept_long, methods = _kept(*long, None if spill is None else spill / "long")
        grow[label] = (kept_long - kept_short) / (n_long - n_short)
        if spill is None:
            ref = methods
        else:
            for name, m in methods.items():
                r = ref[name]
                assert isinstance(m.positions, SpilledArray) and isinstance(m.s, SpilledArray)
                np.testing.assert_array_equal(np.asarray(m.positions), r.positions)
                np.testing.assert_array_equal(np.asarray(m.quaternions), r.quaternions)
                np.testing.assert_array_equal(np.asarray(m.s), r.s)
                np.testing.assert_array_equal(np.asarray(m.speed), np.asarray(r.speed))
                assert (m.s_sigma is None) == (r.s_sigma is None)
                assert (m.covariances is None) == (r.covariances is None)
                if m.s_sigma is not None:
                    assert isinstance(m.s_sigma, SpilledArray)
                    np.testing.assert_array_equal(np.asarray(m.s_sigma), r.s_sigma)
                if m.covariances is not None:
                    rows = np.arange(0, len(r.s), 97)
                    np.testing.assert_array_equal(m.covariances[rows], r.covariances[rows])
                    np.testing.assert_array_equal(m.covariances[5:900], r.covariances[5:900])
    # in RAM: 56 B of poses per sample and method (4 methods), plus s, sigma and speed;
    # spilled: nothing per sample stays (s, sigma and the filter's speed on disk too)
    assert grow["ram"] > 4 * 56
    assert grow["disk"] < 8, grow


def test_plan_view_rows_keep_the_largest_error_and_the_window_maxima() -> None:
    """`plots._plan_rows`: the plan view reads only the rows it draws (poses may be on
    disk): an even stride with each window's largest error, and the samples around the
    largest error at full rate."""
    from rail_localization.plan_view import MAX_PLOT_POINTS
    from rail_localization.plots import PLAN_ZOOM_ROWS, _plan_rows, _stride

    rng = np.random.default_rng(3)
    n = 100_003
    err = rng.random(n)
    err[77_777] = 5.0
    most = MAX_PLOT_POINTS - 2 * PLAN_ZOOM_ROWS - 1
    keep, e = _plan_rows(err, n, most)
    assert e is not None and len(keep) == len(e) <= MAX_PLOT_POINTS
    assert np.all(np.diff(keep) > 0) and keep[0] == 0 and keep[-1] == n - 1
    near = np.arange(77_777 - PLAN_ZOOM_ROWS, 77_777 + PLAN_ZOOM_ROWS + 1)
    assert np.isin(near, keep).all()
    np.testing.assert_array_equal(e[np.isin(keep, near)], err[near])
    idx = _stride(n, most)
    for j in (0, 1, len(idx) // 2, len(idx) - 2):
        k = int(np.flatnonzero(keep == idx[j])[0])
        if idx[j] not in near:
            assert e[k] == err[idx[j] : idx[j + 1]].max()
    assert e.max() == 5.0
    small, e_small = _plan_rows(err[:1000], 1000, most)
    np.testing.assert_array_equal(small, np.arange(1000))
    assert e_small is not None and np.array_equal(e_small, err[:1000])
