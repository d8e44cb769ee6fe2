"""Encoder decoding, wraparound, resets, glitches, slip, and dead reckoning."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from rail_localization.odometry import (
    StepStatus,
    TwoWheelCombiner,
    WheelDecoder,
    dead_reckon,
    dead_reckon_step,
    ticks_to_distance,
    unwrap_int32,
    unwrap_ticks,
)
from rail_localization.stamps import from_seconds

MS = 1_000_000  # ns

R = 0.1
TPR = 16000
TICK = 2 * math.pi * R / TPR


def to_int32(n: int) -> int:
    """Wrap a true cumulative count into the signed int32 a std_msgs/Int32 carries."""
    return ((n + 2**31) % 2**32) - 2**31


def ticks_decoder() -> WheelDecoder:
    return WheelDecoder(radius=R, ticks_per_revolution=TPR, max_speed=15.0, margin=0.01)


def feed(dec: WheelDecoder, stamps, raws) -> tuple[float, list[StepStatus]]:
    total, statuses = 0.0, []
    for t, r in zip(stamps, raws, strict=True):
        d, _, st = dec.update(from_seconds(float(t)), r)
        total += d
        statuses.append(st)
    return total, statuses


def test_unwrap_int32_signed_difference():
    assert unwrap_int32(5 - 3) == 2
    assert unwrap_int32(to_int32(2**31 + 10) - (2**31 - 10)) == 20
    assert unwrap_int32((2**31 - 10) - to_int32(2**31 + 10)) == -20
    assert unwrap_int32(-(2**31) - (2**31 - 1)) == 1


@pytest.mark.parametrize("direction", [1, -1])
def test_ticks_wrap_around_both_directions(direction):
    # 3 m/s for 2 s at 100 Hz, crossing the int32 boundary (forward: +2^31-1 -> -2^31;
    # backward: -2^31 -> +2^31-1).
    t = np.arange(201) * 0.01
    start = (2**31 - 20000) if direction > 0 else (-(2**31) + 20000)
    true_ticks = start + direction * np.round(3.0 * t / TICK).astype(np.int64)
    raws = [to_int32(int(n)) for n in true_ticks]
    assert any(a * b < 0 and abs(a - b) > 2**31 for a, b in itertools.pairwise(raws))
    total, statuses = feed(ticks_decoder(), t, raws)
    assert statuses[0] is StepStatus.FIRST
    assert all(s is StepStatus.OK for s in statuses[1:])
    expected = (true_ticks[-1] - true_ticks[0]) * TICK
    assert total == pytest.approx(expected, abs=1e-12)
    assert total == pytest.approx(direction * 6.0, abs=TICK)
    # the vectorised offline unwrap agrees
    cum = unwrap_ticks(raws)
    np.testing.assert_array_equal(cum, true_ticks - true_ticks[0])
    assert ticks_to_distance(cum[-1], radius=R, ticks_per_revolution=TPR) == pytest.approx(total)


def test_reset_is_rejected_and_rebaselined():
    t = np.arange(10) * 0.01
    raws = [10_000_000 + 100 * i for i in range(5)] + [0, 100, 200, 300, 400]
    total, statuses = feed(ticks_decoder(), t, raws)
    assert statuses[5] is StepStatus.RESET
    assert [s for s in statuses[6:]] == [StepStatus.OK] * 4
    assert total == pytest.approx(8 * 100 * TICK)  # the 100-tick step across the reset is lost


def test_spike_glitch_is_rejected_and_motion_resumes():
    t = np.arange(10) * 0.01
    raws = [1000 * i for i in range(10)]
    raws[4] = 2_000_000  # 39 m in 10 ms: impossible
    total, statuses = feed(ticks_decoder(), t, raws)
    assert statuses.count(StepStatus.GLITCH) == 1
    assert statuses[4] is StepStatus.GLITCH and statuses[5] is StepStatus.OK
    # the glitched interval is not integrated; the next one is (1000 ticks, from the good sample)
    assert total == pytest.approx(8000 * TICK)


def test_step_glitch_rebaselines():
    t = np.arange(10) * 0.01
    raws = [1000 * i for i in range(5)] + [5_000_000 + 1000 * i for i in range(5, 10)]
    total, statuses = feed(ticks_decoder(), t, raws)
    assert statuses.count(StepStatus.GLITCH) == 1
    assert total == pytest.approx(8000 * TICK)  # the jump itself is not integrated


def test_angle_decoder_and_stale_stamp():
    dec = WheelDecoder(radius=0.2, max_speed=15.0, margin=0.01)
    assert dec.update(0, 1.0)[2] is StepStatus.FIRST
    d, dt, st = dec.update(100 * MS, 1.5)
    assert (d, dt, st) == (pytest.approx(0.1), 0.1, StepStatus.OK)
    assert dec.update(50 * MS, 1.6)[2] is StepStatus.STALE  # stamp went back: ignored
    d, _, st = dec.update(200 * MS, 1.0)  # reversing
    assert st is StepStatus.OK and d == pytest.approx(-0.1)
    assert dec.update(300 * MS, 50.0)[2] is StepStatus.GLITCH  # 9.8 m in 0.1 s > 1.5 m allowed


def test_dt_is_exact_from_integer_stamps_at_todays_epoch():
    """Δt comes from the integer difference: 1 ms at 1.75e18 ns is exactly 1e-3 s (a float of
    seconds there has ~240 ns steps)."""
    dec = WheelDecoder(radius=0.1, max_speed=15.0, margin=0.01)
    t0 = 1_750_000_000_005_000_000
    dec.update(t0, 0.0)
    _, dt, st = dec.update(t0 + MS, 0.001)
    assert st is StepStatus.OK and dt == 0.001
    assert dec.stamp_ns == t0 + MS


def test_rebase_keeps_the_motion_across_a_new_time_base():
    dec = WheelDecoder(radius=0.1, max_speed=15.0, margin=0.01)
    for k in range(50):
        dec.update(k * 10 * MS, 0.2 * k)  # 2 m/s at 100 Hz
    new_base = 5 * MS  # the clock restarted near zero
    dec.rebase(new_base, steps=3)
    d, dt, st = dec.update(new_base, 0.2 * 52)
    assert st is StepStatus.OK and d == pytest.approx(0.06)
    assert dt == pytest.approx(0.03, rel=0.05)  # three typical intervals


def test_combiner_averages_and_detects_slip():
    rng = np.random.default_rng(3)
    dt, v, n = 0.01, 2.0, 1000
    truth = v * dt * (1 + 0.1 * np.sin(np.arange(n) / 100))
    q = TICK
    left = truth + rng.uniform(-q, q, n)
    right = truth + rng.uniform(-q, q, n)
    slipping = slice(300, 600)
    right_slip = right.copy()
    right_slip[slipping] *= 1.3  # right wheel spins 30 % faster
    comb = TwoWheelCombiner(slip_threshold=0.01, quantisation=2 * q)
    out, flags = zip(
        *(comb.combine(a, b, dt) for a, b in zip(left, right_slip, strict=True)), strict=True
    )
    out_a, flags_a = np.array(out), np.array(flags)
    assert flags_a[slipping].all() and not flags_a[:300].any() and not flags_a[600:].any()
    err_left_only = abs(left.sum() - truth.sum())
    err = abs(out_a.sum() - truth.sum())
    assert err <= err_left_only + 300 * q  # "within the other wheel's error"
    assert err < 0.01 * truth[slipping].sum() * 0.3  # far below the slip itself
    # unusable wheel: the other one is taken as is
    assert comb.combine(None, 0.02, dt) == (0.02, False)
    assert comb.combine(0.03, None, dt) == (0.03, False)
    assert comb.combine(None, None, dt) == (0.0, False)


def test_dead_reckon_clamps_and_matches_step():
    rng = np.random.default_rng(7)
    d = np.concatenate(
        [
            np.full(300, 0.5),
            rng.normal(0, 0.3, 200),
            np.full(600, -0.5),
            rng.normal(0, 0.3, 100),
            np.full(100, 0.25),
        ]
    )
    s, at_end = dead_reckon(10.0, d, 100.0, s_min=1.0)
    ref, ref_end, x = [], [], 10.0
    for inc in d:
        x, e = dead_reckon_step(x, float(inc), 100.0, s_min=1.0)
        ref.append(x)
        ref_end.append(e)
    np.testing.assert_array_equal(s, ref)
    np.testing.assert_array_equal(at_end, ref_end)
    assert s.max() == 100.0 and s.min() == 1.0
    assert at_end[200] and at_end[-300] and not at_end[100]
    # forward to the end and back: clamping forgets the overshoot
    s2, _ = dead_reckon(0.0, [60.0, 60.0, -30.0], 100.0)
    np.testing.assert_array_equal(s2, [60.0, 100.0, 70.0])
    # no clamping: exactly the running sum
    s3, e3 = dead_reckon(5.0, [1.0, -2.0, 0.5], 100.0)
    np.testing.assert_allclose(s3, [6.0, 4.0, 4.5])
    assert not e3.any()
    assert dead_reckon(5.0, [], 10.0)[0].shape == (0,)


def test_non_finite_sample_is_ignored():
    dec = WheelDecoder(radius=0.1, max_speed=15.0, margin=0.01)
    dec.update(0, 0.0)
    assert dec.update(100 * MS, math.nan)[2] is StepStatus.INVALID
    assert dec.update(150 * MS, math.inf)[2] is StepStatus.INVALID
    d, _, st = dec.update(200 * MS, 1.0)
    assert st is StepStatus.OK and d == pytest.approx(0.1)
