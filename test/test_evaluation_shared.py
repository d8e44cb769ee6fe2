"""`evaluation.method_statistics` scores methods of equal stamps on one interpolation of
the truth per chunk, and reads `methods.MethodTrajectory` stamps a slice at a time: the
same floats as the whole-run `evaluation.method_errors`."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rail_localization import evaluation as ev
from rail_localization.methods import MethodTrajectory


def _trajectory(name: str, ns: Any, rng: np.random.Generator) -> MethodTrajectory:
    n = len(ns)
    return MethodTrajectory(
        method=name,
        stamps_ns=ns,
        s=np.zeros(n),
        s_sigma=None,
        positions=rng.normal(size=(n, 3)) * 50.0,
        quaternions=rng.normal(size=(n, 4)),
        covariances=None,
        speed=np.zeros(n),
    )


def _case(seed: int, *, unsorted: bool = False) -> tuple[dict[str, Any], ev.Trajectory]:
    """Truth of 2000 samples; methods "a", "b" on the same stamps (one array, and an equal
    copy for "c"), "d" on other stamps reaching past both ends of the truth."""
    rng = np.random.default_rng(seed)
    nt = 2000
    ts = np.cumsum(rng.uniform(0.005, 0.015, nt)) + 1.7e9
    ref = ev.Trajectory.from_arrays(
        ts, rng.normal(size=(nt, 3)) * 100, Rotation.random(nt, random_state=seed).as_quat()
    )
    n = 5000
    ns = np.sort(rng.integers(int((ts[0] - 1) * 1e9), int((ts[-1] + 1) * 1e9), n))
    if unsorted:  # samples outside the span between inside ones: inside rows not contiguous
        ns[[10, 2000, 4000]] = int((ts[-1] + 5) * 1e9)
    other = np.sort(rng.integers(int((ts[0] - 3) * 1e9), int((ts[-1] + 3) * 1e9), 3000))
    methods = {
        "a": _trajectory("a", ns, rng),
        "b": _trajectory("b", ns, rng),
        "d": _trajectory("d", other, rng),
        "c": _trajectory("c", ns.copy(), rng),
    }
    return methods, ref


@pytest.mark.parametrize("leaf", [128, 700, 1 << 15])
@pytest.mark.parametrize("unsorted", [False, True])
def test_shared_stamps_give_the_whole_runs_statistics(leaf: int, unsorted: bool) -> None:
    methods, ref = _case(11, unsorted=unsorted)
    want = {k: e.stats() for k, e in ev.method_errors(methods, ref).items()}
    got = ev.method_statistics(methods, ref, leaf=leaf)
    assert got == want
    assert list(got) == list(methods)  # in the methods' order
    assert got["a"]["dropped_samples"] > 0 and got["d"]["dropped_samples"] > 0


def test_truth_interpolated_once_per_chunk_of_equal_stamps(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Methods a, b, c (equal stamps) share one slerp of the truth (and its inverse) per
    chunk; d has its own."""
    methods, ref = _case(12)
    calls: list[int] = []
    real = ev.slerp

    def counting(times: Any, quaternions: Any, at: Any) -> Any:
        calls.append(len(np.atleast_1d(at)))
        return real(times, quaternions, at)

    inverses: list[int] = []
    real_inverse = ev._inverse

    def counting_inverse(q: Any) -> Any:
        inverses.append(len(q))
        return real_inverse(q)

    monkeypatch.setattr(ev, "slerp", counting)
    monkeypatch.setattr(ev, "_inverse", counting_inverse)
    leaf = 256
    seen: dict[str, list[int]] = {}
    stats = ev.method_statistics(
        methods, ref, leaf=leaf, visit=lambda k, e, n: seen.setdefault(k, []).append(len(e.stamps))
    )
    n_abc, n_d = int(stats["a"]["samples"]), int(stats["d"]["samples"])
    chunks = len(ev.pairwise_leaves(n_abc, leaf)) + len(ev.pairwise_leaves(n_d, leaf))
    assert len(calls) == chunks and inverses == calls  # one R_truthᵀ per chunk too
    assert sum(calls) == n_abc + n_d
    for k in "abc":  # every method still visited with all of its chunks, in order
        assert seen[k] == [b - a for a, b in ev.pairwise_leaves(n_abc, leaf)]
    assert sum(seen["d"]) == n_d


def test_method_trajectory_stamps_read_in_slices() -> None:
    """`evaluation.Stamps` of a MethodTrajectory: the floats of its ``stamps``, any key."""
    methods, ref = _case(13, unsorted=True)
    m = methods["a"]
    st = ev.Stamps(m)
    whole = m.stamps
    for key in (slice(None), slice(3, 900), np.array([4, 0, 4999]), 17):
        assert np.array_equal(st[key], whole[key])
    assert st.same(ev.Stamps(methods["c"])) and not st.same(ev.Stamps(methods["d"]))
    inside = ev.inside_rows(st, ref, leaf=128)
    want = np.flatnonzero((whole >= ref.stamps[0]) & (whole <= ref.stamps[-1]))
    assert inside.idx is not None  # not contiguous here
    assert np.array_equal(inside.rows(0, inside.count), want)
    assert np.array_equal(inside.take(np.array([0, 5, inside.count - 1])), want[[0, 5, -1]])
    sorted_inside = ev.inside_rows(ev.Stamps(methods["d"]), ref, leaf=100)
    t = methods["d"].stamps
    want = np.flatnonzero((t >= ref.stamps[0]) & (t <= ref.stamps[-1]))
    assert sorted_inside.idx is None and sorted_inside.first == want[0]
    assert np.array_equal(sorted_inside.rows(0, sorted_inside.count), want)
    assert sorted_inside.span(ev.Stamps(methods["d"])) == (float(t[want[0]]), float(t[want[-1]]))


def _floats_around(x: float, k: int) -> np.ndarray:
    """The k floats below ``x``, ``x`` and the k above."""
    out = [x]
    for direction in (-np.inf, np.inf):
        v = x
        for _ in range(k):
            v = float(np.nextafter(v, direction))
            out.append(v)
    return np.sort(np.array(out))


@pytest.mark.parametrize("t0", [1.7e9, 0.0, -1e-3, -0.7])
def test_count_below_is_the_search_on_stamps_from_the_first(t0: float) -> None:
    """`evaluation._count_below`: ``searchsorted(stamps - stamps[0], x - stamps[0])``
    without the whole difference, also where that difference rounds unequal stamps to one
    value (a negative first stamp, then stamps at every float around powers of two)."""
    rng = np.random.default_rng(int(abs(t0) * 10) + 1)
    dense = np.concatenate([_floats_around(2.0**k, 60) for k in (3, 20)])
    stamps = np.unique(np.concatenate([[t0], t0 + np.sort(rng.uniform(0, 1e3, 500)), dense]))
    stamps = stamps[stamps >= t0]
    rel = stamps - stamps[0]
    xs = np.concatenate([stamps, rng.uniform(stamps[0], stamps[-1], 300), stamps[:1] - 0.0])
    if t0 < 0:  # the case corrected: unequal stamps one value from the first
        assert len(np.unique(rel)) < len(rel)
    for x in xs:
        want = int(np.searchsorted(rel, x - stamps[0], side="left"))
        assert ev._count_below(stamps, float(x), float(x - stamps[0])) == want
