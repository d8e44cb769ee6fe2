"""TrackerConfig.wheel_difference (added for the simulated-network bench): the right − left
wheel evidence can be switched off, so that only the distance driven tells legs apart."""

from __future__ import annotations

import pytest
from test_network_tracker import tracker, y_network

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
