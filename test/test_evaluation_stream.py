"""`evaluation.method_statistics` and the plots' chunked series: the same floats as the
whole-run `evaluation.method_errors` / `plots._plot_subset`, for any chunk length."""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rail_localization import evaluation as ev
from rail_localization import plots


class _Method:
    """The attributes of `methods.MethodTrajectory` the evaluation reads."""

    def __init__(self, ns: Any, p: Any, q: Any) -> None:
        self.stamps_ns, self.positions, self.quaternions = ns, p, q

    @property
    def stamps(self) -> Any:
        return np.asarray(self.stamps_ns, dtype=np.float64) * 1e-9


def _case(seed: int = 3) -> tuple[dict[str, _Method], ev.Trajectory]:
    rng = np.random.default_rng(seed)
    nt = 3000
    ts = np.cumsum(rng.uniform(0.005, 0.015, nt)) + 1.7e9
    q = Rotation.random(nt, random_state=seed).as_quat()
    ref = ev.Trajectory.from_arrays(ts, rng.normal(size=(nt, 3)) * 100, q)
    n = 12000
    ns = np.sort(rng.integers(int((ts[0] - 2) * 1e9), int((ts[-1] + 2) * 1e9), n))
    ns[100:110] = np.round(ts[50:60] * 1e9).astype(np.int64)  # stamps on truth samples
    ns = np.sort(ns)
    methods = {
        k: _Method(ns, rng.normal(size=(n, 3)) * 100, rng.normal(size=(n, 4))) for k in "abc"
    }
    half = ns[::2].copy()
    methods["d"] = _Method(half, rng.normal(size=(len(half), 3)), rng.normal(size=(len(half), 4)))
    return methods, ref


@pytest.mark.parametrize("n", [5, 128, 129, 1000, 65537, 250_001])
def test_pairwise_leaves_give_numpy_sum(n: int) -> None:
    x = np.square(np.random.default_rng(n).normal(size=n))
    for leaf in (128, 1000, 1 << 15):
        leaves = ev.pairwise_leaves(n, leaf)
        assert leaves[0][0] == 0 and leaves[-1][1] == n
        assert all(b == c for (_, b), (c, _) in itertools.pairwise(leaves))
        sums = {a: np.sum(x[a:b]) for a, b in leaves}
        assert ev.pairwise_combine(n, sums, leaf) == np.sum(x)


@pytest.mark.parametrize("leaf", [128, 300, 1 << 15])
def test_method_statistics_equal_whole_errors(leaf: int) -> None:
    methods, ref = _case()
    want = {k: e.stats() for k, e in ev.method_errors(methods, ref).items()}
    assert ev.method_statistics(methods, ref, leaf=leaf) == want


def test_method_statistics_errors_as_whole() -> None:
    methods, ref = _case()
    m = methods["a"]
    bad = _Method(m.stamps_ns, m.positions.copy(), m.quaternions.copy())
    bad.quaternions[7] = 0.0
    with pytest.raises(ev.EvaluationError, match="'a': zero quaternion"):
        ev.method_statistics({"a": bad}, ref, leaf=128)
    late = _Method(m.stamps_ns + 10**12, m.positions, m.quaternions)
    with pytest.raises(ev.EvaluationError, match="share no time span"):
        ev.method_statistics({"a": late}, ref)


@pytest.mark.parametrize("bins", [10, 60, 3000])
def test_plot_series_chunked_equal_whole(bins: int) -> None:
    methods, ref = _case(5)
    errors = ev.method_errors(methods, ref)
    spans, counts = plots._spans(methods, ref)
    series = plots._PlotSeries(spans, counts, bins, True)
    ev.method_statistics(methods, ref, visit=series, leaf=256)
    shown = series.shown()
    for name, e in errors.items():
        whole = plots._plot_subset(e, bins)
        assert np.array_equal(shown[name].stamps, whole.stamps)
        assert np.array_equal(shown[name].position, whole.position)
        assert np.array_equal(shown[name].rpy_deg, whole.rpy_deg)
        got = np.concatenate([v for _, v in series.errors[name]])
        assert np.array_equal(got, e.euclidean)


def test_lazy_poses_equal_the_batch_solve(tmp_path: Any) -> None:
    """`methods.LazyPoses`: any key gives the rows of one whole `PoseSolver.solve_batch`."""
    from rail_localization.methods import LazyPoses
    from rail_localization.nodes import simulate as sim_cli
    from rail_localization.pose import PoseSolver
    from rail_localization.simulation import SimulationConfig, simulate
    from rail_localization.track import load_track

    run = simulate(SimulationConfig(seed=4, line_length=120.0, forward_distance=30.0))
    track = load_track(sim_cli.write_track_file(run, tmp_path / "track.yaml"))
    solver = PoseSolver(track, wheelbase=1.0, base_link_offset=(0.1, 0.0, 0.3))
    s = np.random.default_rng(4).uniform(0.0, track.length, 1000)
    whole = solver.solve_batch(s, clamp=True)
    cache: list[Any] = []
    pos = LazyPoses(solver, s, "positions", cache, 7)
    quat = LazyPoses(solver, s, "quaternions", cache, 7)
    assert pos.shape == (1000, 3) and len(quat) == 1000
    assert np.array_equal(np.asarray(pos), whole.positions)
    assert np.array_equal(np.asarray(quat), whole.quaternions)
    mask = s > 0.5 * track.length
    idx = np.array([5, 3, 999])
    for key in (slice(10, 17), slice(990, None), mask, idx, -1, 0):
        assert np.array_equal(pos[key], whole.positions[key])
        assert np.array_equal(quat[key], whole.quaternions[key])
    assert np.array_equal(pos[idx, 2], whole.positions[idx, 2])
    assert np.array_equal(quat[3, 1:], whole.quaternions[3, 1:])
    assert np.array_equal(pos.T, whole.positions.T)


@pytest.mark.slow
def test_lazy_poses_give_the_same_outputs(tmp_path: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    """`offline.process_bag` with RAIL_LOCALIZATION_LAZY_POSES=1: the same output bag
    (message for message), trajectory.csv (byte for byte) and summary.json as with arrays."""
    import json

    from rosbags.highlevel import AnyReader

    from rail_localization import bag_io, offline, params
    from rail_localization.methods import LAZY_ENV
    from rail_localization.nodes import simulate as sim_cli
    from rail_localization.simulation import SimulationConfig, simulate
    from rail_localization.track import load_track

    config = SimulationConfig(seed=19, line_length=150.0, forward_distance=50.0, slip_episodes=3)
    run = simulate(config)
    track_path = sim_cli.write_track_file(run, tmp_path / "track.yaml")
    sim_cli.write_bag(run, tmp_path / "run", encoder_input="joint_state")
    s0 = sim_cli.initial_track_distance(run, track_path)
    settings = params.settings_from_values(
        sim_cli.parameter_values(track_file=track_path, initial_track_distance=s0, config=config)
    )
    track = load_track(track_path)
    outs = []
    for lazy in ("0", "1"):
        monkeypatch.setenv(LAZY_ENV, lazy)
        monkeypatch.setenv("RAIL_LOCALIZATION_CHUNK", "500")
        rep = offline.process_bag(tmp_path / "run", tmp_path / f"out{lazy}", settings, track=track)
        outs.append(Path(rep.output))

    def messages(d: Path) -> list[tuple[str, int, bytes]]:
        with AnyReader([d], default_typestore=bag_io.TYPESTORE) as r:
            return [(c.topic, t, bytes(raw)) for c, t, raw in r.messages()]

    a, b = outs
    assert (a / "trajectory.csv").read_bytes() == (b / "trajectory.csv").read_bytes()
    assert json.loads((a / "summary.json").read_text()) == json.loads(
        (b / "summary.json").read_text()
    )
    ma = messages(a)
    assert len(ma) > 1000 and ma == messages(b)


@pytest.mark.parametrize("leaf", [128, 1000, 1 << 15])
def test_model_floor_rms_in_chunks_is_the_whole_runs(leaf: int) -> None:
    """`evaluation.model_floor_rms` scored in chunks gives `model_floor`'s RMS exactly."""
    from types import SimpleNamespace

    from rail_localization.simulation import SimulationConfig, simulate
    from rail_localization.track import track_from_points

    run = simulate(SimulationConfig(seed=5, line_length=150.0, forward_distance=40.0))
    track = track_from_points(run.survey.left, run.survey.right)
    gt = run.truth
    ref = ev.Trajectory.from_arrays(gt.stamps, gt.positions, gt.quaternions)
    for offset in ((0.0, 0.0, 0.0), (0.3, -0.2, 0.5)):
        cfg = SimpleNamespace(wheelbase=run.config.wheelbase, base_link_offset=offset)
        whole = ev.model_floor(
            track, ref, wheelbase=cfg.wheelbase, base_link_offset=offset
        ).stats()["position_rms_m"]
        got = ev.model_floor_rms(
            (ref.stamps, ref.positions, ref.quaternions), track, cfg, leaf=leaf
        )
        assert got == whole
        assert len(ref) > 3 * 128  # several chunks at the smallest leaf
