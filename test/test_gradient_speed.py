"""`methods.GradientSpeed`: the methods' speed computed when read, a chunk at a time, is
``numpy.gradient(s, t)`` of the whole run bit for bit (uniform and uneven stamps, every
slice and chunk edge, a reversal, the short cases) and the derivative of analytic motions."""

from __future__ import annotations

import numpy as np
import pytest

from rail_localization.methods import GradientSpeed, _speed


def _stamps(n: int, *, uneven: bool, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    dt = np.full(n - 1, 10_000_000) if not uneven else rng.integers(5_000_000, 15_000_000, n - 1)
    return 1_750_000_000_000_000_000 + np.concatenate([[0], np.cumsum(dt)]).astype(np.int64)


@pytest.mark.parametrize("uneven", [False, True])
@pytest.mark.parametrize("chunk", [1, 2, 7, 1000])
def test_every_slice_equals_numpy_gradient_of_the_whole_run(uneven: bool, chunk: int) -> None:
    n = 301
    t_ns = _stamps(n, uneven=uneven)
    t = (t_ns - t_ns[0]) * 1e-9
    s = 50.0 + 3.0 * np.sin(0.7 * t) - 0.4 * t  # forward, then back: a reversal
    want = np.gradient(s, t)
    got = GradientSpeed(s, t_ns, chunk=chunk)
    assert len(got) == n and got.shape == (n,)
    np.testing.assert_array_equal(np.asarray(got), want)
    np.testing.assert_array_equal(np.asarray(got), _speed(s, t_ns))
    for a, b in [(0, 1), (0, 7), (1, 8), (7, 14), (150, 151), (294, 301), (300, 301), (0, n)]:
        np.testing.assert_array_equal(got[a:b], want[a:b])
    for step in (1, 7, 64):  # a chunked reader, as the writers read it
        parts = [got[a : a + step] for a in range(0, n, step)]
        np.testing.assert_array_equal(np.concatenate(parts), want)
    assert got[-1] == want[-1] and got[5] == want[5]
    np.testing.assert_array_equal(got[[0, 5, 300]], want[[0, 5, 300]])
    np.testing.assert_array_equal(got[::3], want[::3])


def test_uneven_in_one_place_only_takes_numpy_s_uneven_formula() -> None:
    t_ns = _stamps(50, uneven=False)
    t_ns[30:] += 1_000  # one step 1 µs longer, far from the first chunk
    t = (t_ns - t_ns[0]) * 1e-9
    s = t**2
    np.testing.assert_array_equal(np.asarray(GradientSpeed(s, t_ns, chunk=4)), np.gradient(s, t))


def test_analytic_speed_and_short_runs() -> None:
    t_ns = _stamps(201, uneven=False)
    t = (t_ns - t_ns[0]) * 1e-9
    got = np.asarray(GradientSpeed(2.5 * t + 10.0, t_ns))
    np.testing.assert_allclose(got, 2.5, rtol=1e-9)
    assert len(GradientSpeed(np.zeros(0), t_ns[:0])) == 0
    np.testing.assert_array_equal(np.asarray(GradientSpeed(np.ones(1), t_ns[:1])), [0.0])
    two = GradientSpeed(np.array([0.0, 1.0]), t_ns[:2])
    np.testing.assert_array_equal(np.asarray(two), np.gradient([0.0, 1.0], t[:2]))
    assert np.asarray(GradientSpeed(np.zeros(5), t_ns[:5]))[2:4].size == 2
