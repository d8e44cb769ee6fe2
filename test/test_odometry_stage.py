"""The odometry stage alone (no track): encoder messages → along-track increments."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rail_localization.odometry_stage import Increment, OdometryStage
from rail_localization.pipeline_config import PipelineConfig, PipelineDiagnostics
from rail_localization.reasons import Reason

R = 0.1  # m, wheel radius
TPR = 16000
MS = 1_000_000  # ns


def stage(rate: float = 1.0, **kw: object) -> OdometryStage:
    return OdometryStage(
        PipelineConfig(wheel_radius=R, ticks_per_revolution=TPR), right_rate=lambda: rate, **kw
    )  # type: ignore[arg-type]


def test_joint_states_give_the_left_rail_increment_and_both_wheels_own_distances():
    """On a curve the right rail is longer by ``rate``: its distance mapped onto the left rail
    agrees with the left wheel, so the increment is the left distance and no slip."""
    rate = 1.004
    st = stage(rate)
    assert st.on_joint_state(0, 0.0, 0.0) is not None  # a FIRST: a zero increment
    incs = []
    for k in range(1, 51):
        d = 0.02 * k  # m on the left rail, 2 m/s at 100 Hz
        inc = st.on_joint_state(k * 10 * MS, d / R, d * rate / R)
        assert isinstance(inc, Increment)
        incs.append(inc)
    assert all(i.dt == pytest.approx(0.01) and not i.slip and i.usable for i in incs[1:])
    np.testing.assert_allclose([i.d for i in incs], 0.02, rtol=1e-9)
    np.testing.assert_allclose([i.d_left for i in incs], 0.02, rtol=1e-9)
    np.testing.assert_allclose([i.d_right for i in incs[1:]], 0.02 * rate, rtol=1e-9)
    assert incs[-1].stamp_ns == 500 * MS and st.last_stamp == 500 * MS


def test_the_first_sample_and_a_missing_right_wheel_give_no_right_distance():
    st = stage()
    first = st.on_ticks(0, "left", 0)
    assert first is not None and first.d == 0.0 and first.d_right is None and not first.usable
    inc = st.on_ticks(10 * MS, "left", 100)
    assert inc is not None and inc.d_right is None and not inc.usable
    assert inc.d == pytest.approx(100 * 2 * math.pi * R / TPR)  # the left alone


def test_ticks_pair_the_right_counter_with_the_next_left():
    st = stage()
    tick = 2 * math.pi * R / TPR
    st.on_ticks(0, "right", 5)
    st.on_ticks(0, "left", 7)
    out = []
    for k in range(1, 20):
        assert st.on_ticks(k * 10 * MS, "right", 5 + 40 * k) is None
        out.append(st.on_ticks(k * 10 * MS, "left", 7 + 40 * k))
    assert all(i is not None and i.usable and not i.slip for i in out[1:])
    np.testing.assert_allclose([i.d for i in out if i is not None], 40 * tick, rtol=1e-12)
    np.testing.assert_allclose([i.d_right for i in out[1:] if i is not None], 40 * tick)


def test_a_slipping_wheel_is_flagged_and_counted_once_per_episode():
    diag = PipelineDiagnostics()
    st = stage(diagnostics=diag)
    st.on_joint_state(0, 0.0, 0.0)
    left = right = 0.0
    slips = []
    for k in range(1, 60):
        left += 0.02 / R
        right += (0.02 if not 20 <= k < 25 else 0.06) / R  # the right spins for 5 updates
        inc = st.on_joint_state(k * 10 * MS, left, right)
        assert inc is not None
        slips.append(inc.slip)
        if inc.slip:
            assert inc.d == pytest.approx(0.02)  # the wheel closer to the recent speed
    assert sum(slips) == 5 and diag.slip_updates == 5 and diag.slip_events == 1


def test_before_running_no_increment_but_the_wheels_are_paired():
    """Until ``running()`` the stage makes no increment (``on_idle`` sees each left sample);
    once running, the first increment covers only the motion since the last idle sample."""
    run = [False]
    idle: list[int] = []
    st = stage(running=lambda: run[0], on_idle=idle.append)
    assert st.on_joint_state(0, 0.0, 0.0) is None
    assert st.on_joint_state(10 * MS, 1.0, 1.0) is None
    assert idle == [0, 10 * MS]
    run[0] = True
    inc = st.on_joint_state(20 * MS, 1.2, 1.2)
    assert inc is not None and inc.d == pytest.approx(0.02) and inc.usable


def test_rejections_are_counted_kept_once_and_rebaselines_reported():
    diag = PipelineDiagnostics()
    rebased: list[int] = []
    cfg = PipelineConfig(wheel_radius=R, stamp_jump=1.0, rebaseline_after=3)
    st = OdometryStage(cfg, right_rate=lambda: 1.0, diagnostics=diag, on_rebase=rebased.append)
    assert st.on_joint_state(0, math.nan, 0.0) is None
    assert diag.rejected_messages == {Reason.NON_FINITE.value: 1}
    assert st.on_ticks(0, "middle", 3) is None
    assert diag.rejected_messages[Reason.UNKNOWN_WHEEL.value] == 1
    st.on_joint_state(100 * MS, 0.0, 0.0)
    st.on_joint_state(110 * MS, 0.1, 0.1)
    base = 3600 * 1_000_000_000  # an hour ahead: a new time base after 3 messages
    got = [st.on_joint_state(base + k * 10 * MS, 0.1 + 0.1 * k, 0.1 + 0.1 * k) for k in (1, 2, 3)]
    assert got[0] is None and got[1] is None and got[2] is not None
    reason, detail = st.take_rejection() or ("", "")
    assert reason == Reason.STAMP_JUMP.value and "joint_states stamp" in detail
    assert st.take_rejection() is None  # once
    assert rebased == [base + 30 * MS] and diag.stamp_rebaselines == 1
    assert diag.messages == 7 and any("new time base" in e for e in diag.events)
