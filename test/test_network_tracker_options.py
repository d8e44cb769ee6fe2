"""TrackerConfig options added for the simulated-network bench: ``wheel_difference`` (the
right − left wheel evidence can be switched off); the best hypothesis on each leg is kept,
not dropped, just after a split (nettrack's ``protect_distance_m`` pruning)."""

from __future__ import annotations

import pytest
from test_network_tracker import tracker, y_network

from rail_localization.network.tracker import TrackerConfig

RATE_LEFT = (300.0 + 0.75) / (300.0 - 0.75)  # right rail longer on the left branch (R 300 m)


def _drive_left_branch(**kw: float | bool) -> dict[str, float]:
    tr = tracker(y_network(), encoder_sigma_m=0.001, **kw)
    tr.initialise("trunk", 95.0, 0.05, facing=1)
    for i in range(60):
        d = 0.5
        tr.predict(i, d, d_left=d, d_right=d * (RATE_LEFT if i >= 10 else 1.0))
    return {h.track: h.probability for h in tr.hypotheses}


def test_wheel_difference_off_ignores_the_right_left_difference() -> None:
    on = _drive_left_branch()
    assert on["left"] > 0.99
    off = _drive_left_branch(wheel_difference=False)
    assert off == {"left": pytest.approx(0.5), "right": pytest.approx(0.5)}


def test_young_branch_is_kept_at_the_floor_and_recovers() -> None:
    tr = tracker(y_network())
    tr.initialise("trunk", 99.0, 0.05, facing=1)
    tr.predict(1, 6.0)  # 5 m into both legs
    ids = {h.track: h.id for h in tr.hypotheses}
    tr.add_log_likelihood({ids["left"]: -200.0})  # strong (wrong) evidence near the toe
    p = {h.track: h.probability for h in tr.hypotheses}
    assert p["left"] == pytest.approx(TrackerConfig().protect_floor, rel=1e-6)
    assert p["right"] == pytest.approx(1.0)
    tr.predict(2, 20.0)  # the legs far apart now: evidence for the left one wins
    tr.add_log_likelihood({ids["left"]: 60.0})
    assert tr.best.track == "left" and tr.best.probability > 0.999
