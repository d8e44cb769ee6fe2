"""The evaluation worker's helpers read the run a chunk at a time and give what the
whole-run versions give: `plots.decimate_in_chunks` (= `methods.decimate`), `plots._spans`
and the Euclidean errors `plots._PlotSeries.euclidean_errors` returns."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_evaluation_shared import _trajectory

from rail_localization import evaluation as ev
from rail_localization import plots
from rail_localization.methods import decimate

_SIZES = [(n, c) for n in (0, 1, 2, 3, 129, 5000) for c in (1, 2, 7, 1000, 1 << 15)]


@pytest.mark.parametrize(("n", "chunk"), [*_SIZES, (70_001, 1000), (70_001, 1 << 15)])
def test_decimate_in_chunks_is_decimate(n: int, chunk: int) -> None:
    rng = np.random.default_rng(n + chunk)
    # forward travel with stops and reversals (|ds| summed), at ~1 cm a sample
    s = np.cumsum(rng.normal(0.01, 0.02, n)) + 100.0
    if n > 3:
        s[n // 3 : n // 3 + n // 10] = s[n // 3]  # a stop
    for spacing, most in ((0.02, None), (0.02, 20_000), (0.02, 50), (5.0, 3), (1e-9, None)):
        want = decimate(s, spacing, max_points=most)
        got = plots.decimate_in_chunks(s, spacing, max_points=most, chunk=chunk)
        assert got.dtype == want.dtype and np.array_equal(got, want), (spacing, most)


def test_spans_and_euclidean_errors_of_shared_stamps() -> None:
    rng = np.random.default_rng(8)
    nt = 1500
    ts = np.cumsum(rng.uniform(0.005, 0.015, nt)) + 1.7e9
    ref = ev.Trajectory.from_arrays(
        ts, rng.normal(size=(nt, 3)) * 100, Rotation.random(nt, random_state=8).as_quat()
    )
    ns = np.sort(rng.integers(int((ts[0] - 1) * 1e9), int((ts[-1] + 1) * 1e9), 4000))
    other = np.sort(rng.integers(int((ts[0] + 1) * 1e9), int((ts[-1] + 3) * 1e9), 2500))
    methods = {
        "a": _trajectory("a", ns, rng),
        "late": _trajectory("late", ns + 10**13, rng),  # no sample in the truth's span
        "b": _trajectory("b", ns, rng),
        "o": _trajectory("o", other, rng),
    }
    spans, counts = plots._spans(methods, ref)
    for name, m in methods.items():
        t = m.stamps
        inside = t[(t >= ts[0]) & (t <= ts[-1])]
        assert counts[name] == len(inside)
        assert spans.get(name) == ((inside[0], inside[-1]) if len(inside) else None)
    scored = {k: v for k, v in methods.items() if k != "late"}
    series = plots._PlotSeries(spans, counts, 50, True)
    ev.method_statistics(scored, ref, visit=series, leaf=256)
    got = series.euclidean_errors()
    whole = ev.method_errors(scored, ref)
    assert list(got) == list(scored)
    for name, e in whole.items():
        want_ns = np.round(e.stamps * 1e9).astype(np.int64)
        assert got[name][0].dtype == np.int64 and np.array_equal(got[name][0], want_ns)
        assert got[name][1].dtype == np.float64 and np.array_equal(got[name][1], e.euclidean)
    assert got["a"][0] is got["b"][0]  # one stamps array for the methods sharing them
    assert got["o"][0] is not got["a"][0]
    assert series.errors == {}  # the chunks released


def _plot_keep_by_unique(t: np.ndarray, series: np.ndarray, bins: int) -> np.ndarray:
    """The candidates' union by np.unique (the former `plots._plot_keep`)."""
    n = len(t)
    first, last = t[0], t[-1]
    b = np.minimum(((t - first) / max(last - first, 1e-300) * bins).astype(np.int64), bins - 1)
    starts = np.flatnonzero(np.concatenate([[True], b[1:] != b[:-1]]))
    counts = np.diff(np.append(starts, n))
    keep = [starts, np.append(starts[1:] - 1, n - 1)]
    for col in series.T:
        for extreme in (np.minimum, np.maximum):
            keep.append(np.flatnonzero(col == np.repeat(extreme.reduceat(col, starts), counts)))
    return np.unique(np.concatenate(keep))


@pytest.mark.parametrize("bins", [1, 7, 300, 3000])
def test_plot_keep_is_the_union_of_the_bins_candidates(bins: int) -> None:
    rng = np.random.default_rng(bins)
    n = 20_000
    t = np.sort(rng.uniform(0.0, 600.0, n))
    series = rng.normal(size=(n, 7))
    series[::5, 2] = 0.25  # ties of the extremes within bins
    series[1000:1100, 4] = np.nan
    got = plots._plot_keep(t, series, bins, t[0], t[-1])
    want = _plot_keep_by_unique(t, series, bins)
    assert got.dtype == want.dtype and np.array_equal(got, want)
