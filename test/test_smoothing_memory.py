"""`smoothing.rts_smoother` smooths the forward states in place (issue 19): the very floats
of `smoothing.rts_pass`'s copying backward pass, and less memory at its peak."""

from __future__ import annotations

import tracemalloc
from dataclasses import dataclass

import numpy as np
import pytest

from rail_localization import smoothing as sm
from rail_localization.pipeline import FixRecord, PipelineConfig, Recording

CONFIG = PipelineConfig()


@dataclass(frozen=True)
class _Line:
    length: float = 1000.0


def _recording(n: int, fix_states: list[int], seed: int = 4) -> Recording:
    """Out and back with a reversal, noisy increments and fixes at ``fix_states`` (a fix at
    state 0, several fixes at one state and one at the last state included by the caller)."""
    rng = np.random.default_rng(seed)
    true = np.concatenate([np.linspace(100, 600, n // 2), np.linspace(600, 300, n - n // 2)])
    d = np.diff(np.concatenate([[100.0], true])) * 1.01 + rng.normal(0, 1e-4, n)
    stamps = 10_000_000 * np.arange(1, n + 1)
    fixes = [
        FixRecord(
            stamp_ns=int(stamps[i - 1]) if i else 0,
            index=int(i),
            s_obs=float(true[i - 1] if i else 100.0) + float(rng.normal(0, 0.02)),
            variance=0.02**2 * (1 + k % 3),
            source="landmark",
            accepted=k % 7 != 3,  # some rejected: ignored by both passes
            landmark_id=f"T{k}",
        )
        for k, i in enumerate(fix_states)
    ]
    return Recording(
        s0=100.0,
        init_stamp_ns=0,
        stamps_ns=stamps,
        increments=d,
        fixes=fixes,
        s0_variance=0.05**2,
    )


CASES = {
    "no fix": [],
    "fix at 0": [0, 500, 1500],
    "repeated state and the last": [0, 400, 400, 1000, 1999, 2000, 2000],
    "reversal edge": [999, 1000, 1001, 1700],
    "one state apart": [10, 11, 12, 13, 1300],
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_in_place_backward_pass_is_the_copying_one(name: str) -> None:
    rec = _recording(2000, CASES[name])
    _, smoothed = sm.rts_pass(rec, _Line(), CONFIG)
    s, var = sm.rts_smoother(rec, _Line(), CONFIG)
    np.testing.assert_array_equal(s, smoothed.s, strict=True)
    np.testing.assert_array_equal(var, smoothed.variance, strict=True)


def test_in_place_backward_pass_holds_less() -> None:
    rec = _recording(200_000, [0, 50_000, 100_000, 150_000, 199_000])

    def peak(fn: object) -> int:
        tracemalloc.start()
        try:
            fn()  # type: ignore[operator]
            return tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()

    copying = peak(lambda: sm.rts_pass(rec, _Line(), CONFIG))
    in_place = peak(lambda: sm.rts_smoother(rec, _Line(), CONFIG))
    # no smoothed copy of the states (16 + 32 B per state); measured: 212 B against 179 B
    assert copying - in_place > 25 * 200_000
