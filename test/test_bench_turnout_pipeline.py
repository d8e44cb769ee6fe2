"""`bench_turnout.pipeline_passages`: the passage plan, its independence of the worker count,
the decision bookkeeping, and the post-processed (``smoothed``) pose through a turnout."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from bench.bench_turnout import (
    POSE_TAGS,
    PipeResult,
    _pipeline_world,
    pipeline_passage,
    pipeline_passages,
    pipeline_plan,
)
from rail_localization.network.turnout import STANDARD_TURNOUTS


def test_plan_covers_every_layout_both_legs_and_keeps_the_first_draws() -> None:
    """64 passages: every type and hand 8 times, half diverging, the baseline on a quarter,
    the pose on the first ``pose_n``; a longer plan starts with the same passages (the
    speed and mismatch are drawn in order, whatever comes after)."""
    plan = pipeline_plan(64, 16)
    assert [x.index for x in plan] == list(range(64))
    layouts = {(k, h) for k in STANDARD_TURNOUTS for h in ("left", "right")}
    for key in layouts:
        mine = [x for x in plan if x.key == key]
        assert len(mine) == 8
        assert sum(x.truth == "diverging" for x in mine) == 4
    assert sum(x.baseline for x in plan) == 16
    assert [x.pose for x in plan] == [True] * 16 + [False] * 48
    assert all(1.0 <= x.speed <= 4.0 for x in plan)
    assert all(abs(x.right_radius_error - 0.003) <= 0.003 for x in plan)
    longer = pipeline_plan(128, 16)
    assert longer[:64] == plan


def test_wrong_decisions_and_their_corrections() -> None:
    r = PipeResult(0, False, (("straight", 3.0), ("diverging", 20.0), ("straight", 30.0)), 0, 1)
    assert r.wrong_decisions("diverging") == [(3.0, 17.0), (30.0, math.inf)]
    assert r.wrong_decisions("straight") == [(20.0, 10.0)]


def test_figures_do_not_depend_on_the_worker_count() -> None:
    """The same passages on one process and on two give the same figures (each passage is a
    pure function of its plan entry; the results are gathered in plan order)."""
    one = pipeline_passages(n=4, pose_n=1, workers=1)
    two = pipeline_passages(n=4, pose_n=1, workers=2)
    assert two["turnout_pipeline_workers"] == 2.0
    skip = {"turnout_pipeline_run_s", "turnout_pipeline_workers"}
    assert set(one) == set(two)
    for k in sorted(set(one) - skip):
        assert one[k] == two[k] or (math.isnan(one[k]) and math.isnan(two[k])), k
    assert one["turnout_pipeline_passages"] == 4.0
    assert one["turnout_pipeline_pose_passages"] == 1.0
    assert one["turnout_pipeline_tracker_term_passages"] == 4.0


@pytest.mark.parametrize("index", [31, 9])
def test_smoothed_pose_stays_on_the_true_leg(index: int) -> None:
    """Passage 31 (R 760 diverging, a left-wheel slip 1–6 m after the toe: the live legs
    stay undecided for metres) and passage 9 (R 190 right-hand, diverging): the smoothed
    method's path is the approach then the true leg; its cross-track error is only the chord
    of its along-track error on the leg's arc (≤ e²/2(R − 1 m) + 0.1 mm, e the position
    error), where the live weighted pose of passage 31 is millimetres off the leg. Without
    fixes the single track's RTS smoother is its dead reckoning, as the live filter: the
    same poses."""
    pl = pipeline_plan(index + 1, index + 1)[index]
    r = pipeline_passage(pl)
    assert set(r.errors) == set(POSE_TAGS)
    assert r.smoothed_path == ("approach", pl.truth) == ("approach", "diverging")
    radius = _pipeline_world()[0][pl.key].kind.radius
    e = r.errors["smoothed"]
    assert len(e) > 100
    assert np.all(e[:, 1] <= e[:, 0] ** 2 / (2.0 * (radius - 1.0)) + 1e-4)
    np.testing.assert_allclose(r.errors["single_smoothed"], r.errors["single"], atol=1e-9)
    if index == 31:
        assert r.toe_slip
        live = float(np.sqrt(np.mean(r.errors["net"][:, 1] ** 2)))
        smoothed = float(np.sqrt(np.mean(e[:, 1] ** 2)))
        assert live > 10.0 * smoothed


@pytest.mark.parametrize("index", [313, 939])
def test_a_ratio_learnt_from_an_early_slip_is_relearnt_before_the_toe(index: int) -> None:
    """Passages 313 (R 190) and 939 (R 300), diverging: a slip in the approach's first metres
    is learnt as the right/left ratio (0.8 % / 0.4 % off); calm steps then alternate with
    steps that look like slip, each restarting the estimator's guard, so it takes no travel
    in and the ratio stays wrong. The branch stage resets it after 20 m of that (not only
    after 20 m of unlike steps in a row) and the leg is decided right within 15 m, with no
    distance on a wrong track (before: straight decided at 4.6 m and kept / undecided)."""
    pl = dataclasses.replace(pipeline_plan(index + 1, 0)[index], baseline=False, pose=False)
    assert pl.truth == "diverging"
    r = pipeline_passage(pl)
    assert r.correct
    assert r.decisions[0][0] == "diverging" and r.decisions[0][1] <= 15.0
    assert r.wrong_outside == 0.0
