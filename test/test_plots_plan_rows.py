"""The plan view's rows from errors given chunk by chunk (`plots.PlanRows`) and the
positions-only errors it takes (`evaluation.position_errors`): the same rows and floats
as the whole-run `plots._plan_rows` and `evaluation.method_errors`."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from test_evaluation_stream import _Method

from rail_localization import evaluation as ev
from rail_localization.plan_view import MAX_PLOT_POINTS
from rail_localization.plots import PLAN_ZOOM_ROWS, PlanRows, _plan_rows

MOST = MAX_PLOT_POINTS - 2 * PLAN_ZOOM_ROWS - 1
WHOLE = MOST + 2 * PLAN_ZOOM_ROWS + 1  # at most this many rows: all drawn


def _streamed(err: np.ndarray, sizes: np.ndarray, most: int = MOST) -> Any:
    plan = PlanRows(len(err), most)
    a = 0
    for k in sizes:
        plan.add(err[a : a + k])
        a += k
    assert a == len(err)
    return plan.result()


def _chunks(n: int, rng: np.random.Generator, largest: int) -> np.ndarray:
    sizes = rng.integers(1, largest + 1, n + 1)
    cut = np.flatnonzero(np.cumsum(sizes) >= n)[0]
    sizes = sizes[: cut + 1].copy()
    sizes[-1] -= int(np.sum(sizes)) - n
    return sizes[sizes > 0]


@pytest.mark.parametrize(
    ("n", "peak"),
    [
        (1, 0),
        (WHOLE - 1, 10),
        (WHOLE, WHOLE - 1),
        (WHOLE + 1, 0),
        (WHOLE + 1, WHOLE),
        (10_007, 3),  # the largest error near the start: its window cut at row 0
        (10_007, 10_000),  # ... near the end: cut at the last row
        (10_007, 5_003),
        (123_457, 77_777),
    ],
)
@pytest.mark.parametrize("largest", [1, 37, 499, 501, 4096, 1 << 15])
def test_plan_rows_streamed_equal_whole(n: int, peak: int, largest: int) -> None:
    rng = np.random.default_rng(n + peak + largest)
    err = rng.random(n)
    err[peak] = 3.0
    want_rows, want_err = _plan_rows(err, n, MOST)
    for sizes in (_chunks(n, rng, largest), np.full(-(-n // largest), largest)):
        sizes[-1] = n - int(np.sum(sizes[:-1]))
        rows, e = _streamed(err, sizes)
        assert np.array_equal(rows, want_rows)
        assert want_err is not None and np.array_equal(e, want_err)


@pytest.mark.parametrize("largest", [1, 64, 700])
def test_plan_rows_streamed_ties_and_small_strides(largest: int) -> None:
    """Equal largest errors (the first one is the zoom's centre, as numpy's argmax), an
    error larger than every earlier one in each chunk, and a stride of a few rows."""
    rng = np.random.default_rng(largest)
    n = 9_001
    for err in (
        np.round(rng.random(n) * 4) / 4,  # many ties of the largest value
        np.linspace(0.0, 1.0, n),  # a new largest error in every chunk
        np.linspace(1.0, 0.0, n),
        np.zeros(n),
    ):
        for most in (5, 1200, MOST):
            want_rows, want_err = _plan_rows(err, n, most)
            rows, e = _streamed(err, _chunks(n, rng, largest), most)
            assert np.array_equal(rows, want_rows)
            assert want_err is not None and np.array_equal(e, want_err)


def test_plan_rows_count_checked() -> None:
    plan = PlanRows(10, MOST)
    plan.add(np.zeros(6))
    with pytest.raises(ValueError, match="6 errors for 10 rows"):
        plan.result()
    with pytest.raises(ValueError, match="12 errors for 10 rows"):
        plan.add(np.zeros(6))


@pytest.mark.parametrize("leaf", [128, 999, 1 << 15])
def test_position_errors_are_method_statistics_euclidean(leaf: int) -> None:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(leaf)
    nt = 2500
    ts = np.cumsum(rng.uniform(0.005, 0.015, nt)) + 1.7e9
    ref = ev.Trajectory.from_arrays(
        ts, rng.normal(size=(nt, 3)) * 100, Rotation.random(nt, random_state=1).as_quat()
    )
    n = 7000
    ns = np.sort(rng.integers(int((ts[0] - 2) * 1e9), int((ts[-1] + 2) * 1e9), n))
    ns[200:210] = np.round(ts[70:80] * 1e9).astype(np.int64)  # stamps on truth samples
    ns = np.sort(ns)
    m = _Method(ns, rng.normal(size=(n, 3)) * 100, rng.normal(size=(n, 4)))
    whole = ev.method_errors({"smoothed": m}, ref)["smoothed"]
    visited: list[np.ndarray] = []
    ev.method_statistics({"m": m}, ref, leaf=leaf, visit=lambda _k, e, _n: visited.append(e))
    inside, chunks = ev.position_errors(m, ref, name="smoothed", leaf=leaf)
    parts = list(chunks)
    assert [len(p) for p in parts] == [len(e.euclidean) for e in visited]
    got = np.concatenate(parts)
    assert np.array_equal(got, whole.euclidean)  # bit for bit
    t = m.stamps
    want_rows = np.flatnonzero((t >= ts[0]) & (t <= ts[-1]))
    assert np.array_equal(inside.rows(0, inside.count), want_rows)
    late = _Method(ns + 10**12, m.positions, m.quaternions)
    with pytest.raises(ev.EvaluationError, match="share no time span"):
        ev.position_errors(late, ref)
    bad = _Method(ns, m.positions.copy(), m.quaternions)
    bad.positions[5] = np.nan
    with pytest.raises(ev.EvaluationError, match="'smoothed': non-finite values"):
        ev.position_errors(bad, ref, name="smoothed")
