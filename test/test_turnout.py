"""Turnout and crossover geometry (network/turnout.py) against analytic geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rail_localization.network.turnout import (
    STANDARD_TURNOUTS,
    TurnoutError,
    crossover_layout,
    facing_legs,
    turnout_layout,
    turnout_type,
)

GAUGE = 1.5
CASES = [(name, hand) for name in STANDARD_TURNOUTS for hand in ("left", "right")]


@pytest.fixture(scope="module", params=CASES, ids=[f"{n}-{h}" for n, h in CASES])
def layout(request: pytest.FixtureRequest):  # type: ignore[no-untyped-def]
    name, hand = request.param
    lay = turnout_layout(name, hand, approach=30.0, leg=80.0, gauge=GAUGE)
    return lay, lay.models()


def test_leg_rail_lengths_are_r_theta_plus_straight(layout) -> None:  # type: ignore[no-untyped-def]
    lay, models = layout
    t = lay.kind
    th = math.atan(1.0 / t.n)
    outer = (t.radius + GAUGE / 2) * th + (80.0 - t.radius * th)
    inner = (t.radius - GAUGE / 2) * th + (80.0 - t.radius * th)
    div = models["diverging"]
    left, right = (inner, outer) if lay.hand == "left" else (outer, inner)
    assert div.left.length == pytest.approx(left, abs=1e-6)
    assert div.right.length == pytest.approx(right, abs=1e-6)
    # right − left rail length difference: b·θ, sign by hand
    sign = 1.0 if lay.hand == "left" else -1.0
    assert div.right.length - div.left.length == pytest.approx(sign * GAUGE * th, abs=1e-6)
    for k in ("approach", "straight"):
        assert models[k].right.length == pytest.approx(models[k].left.length, abs=1e-6)


def test_gauge_kept_on_both_legs(layout) -> None:  # type: ignore[no-untyped-def]
    _, models = layout
    for k in ("straight", "diverging"):
        m = models[k]
        s = np.linspace(0.0, m.length, 400)
        p = m.left.position(s)
        right = m.right.closest(p)
        gap = np.linalg.norm(p - right.point, axis=1)
        assert np.max(np.abs(gap - GAUGE)) < 1e-4


def test_legs_split_at_the_toe_and_right_rate_matches_the_arc(layout) -> None:  # type: ignore[no-untyped-def]
    lay, models = layout
    st, dv, ap = models["straight"], models["diverging"], models["approach"]
    for rail in ("left", "right"):
        toe = getattr(ap, rail).position(getattr(ap, rail).length)
        assert np.linalg.norm(getattr(st, rail).position(0.0) - toe) < 1e-9
        assert np.linalg.norm(getattr(dv, rail).position(0.0) - toe) < 1e-9
    assert float(np.dot(st.tangent(0.0), dv.tangent(0.0))) == pytest.approx(1.0, abs=1e-9)
    r = lay.kind.radius
    sign = 1.0 if lay.hand == "left" else -1.0
    expect = (r + sign * GAUGE / 2) / (r - sign * GAUGE / 2)  # right radius / left radius
    s_arc = np.linspace(2.0, (r - sign * GAUGE / 2) * lay.kind.angle - 2.0, 20)
    assert np.max(np.abs(dv.right_rate(s_arc) - expect)) < 5e-5  # spline ringing near the ends
    s_end = (r - sign * GAUGE / 2) * lay.kind.angle + 5.0  # past the arc (the table's
    # cubic rings ~0.5 mm at the slope kink of right_s: TrackModel's 1 m table)
    assert float(dv.right_s(s_end)) - s_end == pytest.approx(
        sign * GAUGE * lay.kind.angle, abs=1e-4
    )
    s_tail = np.linspace(dv.length - 20.0, dv.length - 2.0, 10)
    assert np.max(np.abs(dv.right_rate(s_tail) - 1.0)) < 2e-5
    assert np.max(np.abs(st.right_rate(np.linspace(0, st.length, 50)) - 1.0)) < 1e-7
    # crossing angle between the legs at their far ends
    cos = float(np.dot(st.tangent(st.length), dv.tangent(dv.length)))
    assert math.acos(min(cos, 1.0)) == pytest.approx(lay.kind.angle, abs=1e-6)


def test_network_topology_facing_and_trailing() -> None:
    lay = turnout_layout("300-1:9", "left")
    net = lay.network()
    assert net.is_3d and sorted(net.ids) == ["approach", "diverging", "straight"]
    assert sorted(facing_legs(net, "approach", "last")) == ["diverging", "straight"]
    # trailing: leaving either leg through the toe end has exactly one successor
    assert facing_legs(net, "straight", "first") == ["approach"]
    assert facing_legs(net, "diverging", "first") == ["approach"]
    assert facing_legs(net, "straight", "last") == []
    # network s is the model's left-rail s (both legs start at the toe)
    assert net.track("diverging").length == pytest.approx(lay.models()["diverging"].length)


def test_crossover_reaches_the_parallel_track() -> None:
    for name in STANDARD_TURNOUTS:
        for hand, sign in (("right", -1.0), ("left", 1.0)):
            lay = crossover_layout(name, hand, spacing_m=4.0, gauge=GAUGE)
            cx = lay.legs["crossover"]
            assert cx.xy[-1, 1] == pytest.approx(sign * 4.0, abs=1e-9)
            assert lay.legs["b_after"].xy[0] == pytest.approx(cx.xy[-1], abs=1e-9)
            m = lay.models()["crossover"]
            # the reverse curves cancel: equal rail lengths, analytic lengths kept
            assert m.right.length - m.left.length == pytest.approx(0.0, abs=1e-6)
            assert m.left.length == pytest.approx(cx.rail_lengths(GAUGE)[0], abs=1e-6)
    net = crossover_layout("190-1:9", "right").network()
    assert sorted(facing_legs(net, "a_before", "last")) == ["a_after", "crossover"]
    assert sorted(facing_legs(net, "b_after", "first")) == ["b_before", "crossover"]
    assert facing_legs(net, "crossover", "last") == ["b_after"]  # trailing into b


def test_bad_parameters_raise_one_line_errors() -> None:
    with pytest.raises(TurnoutError, match="turnout type 'x'"):
        turnout_type("x")
    with pytest.raises(TurnoutError, match="hand"):
        turnout_layout("190-1:9", "up")
    with pytest.raises(TurnoutError, match="leg: 10"):
        turnout_layout("760-1:14", leg=10.0)
    with pytest.raises(TurnoutError, match="spacing_m"):
        crossover_layout("760-1:14", spacing_m=3.0)
    assert isinstance(TurnoutError("x"), ValueError)


def test_network_yaml_round_trip(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The layout's YAML network document loads back through `load_network` with the same
    tracks, lengths and (explicit) connections: a facing toe, no leg-to-leg joint."""
    import yaml

    from rail_localization.network import load_network

    lay = crossover_layout("500-1:12", "left")
    path = tmp_path / "crossover.yaml"
    path.write_text(yaml.safe_dump(lay.network_doc()))
    net = load_network(path)
    models = lay.models()
    assert sorted(net.ids) == sorted(lay.legs)
    for tid, m in models.items():
        assert net.track(tid).length == pytest.approx(m.length, abs=1e-6)
    assert len(net.connections) == 4
    assert sorted(facing_legs(net, "a_before", "last")) == ["a_after", "crossover"]
    assert facing_legs(net, "a_after", "first") == ["a_before"]
