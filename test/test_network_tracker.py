"""NetworkTracker: dead reckoning across joints, facing, poses, and the hypothesis weights,
on analytic networks (straights and circular arcs in a local tangent plane)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from rail_localization.geodesy import enu_basis, lla_to_ecef
from rail_localization.network import NetworkError, network_from_yaml
from rail_localization.network.model import TrackNetwork
from rail_localization.network.tracker import NetworkTracker, TrackerConfig
from rail_localization.pipeline import PipelineConfig

G = 1.5  # rail head distance, m
ORIGIN = lla_to_ecef(50.0, 4.0, 100.0).reshape(3)
E = enu_basis(ORIGIN)  # rows e, n, u


def ecef(local: np.ndarray) -> np.ndarray:
    """Local (east, north, up) m around ORIGIN → ECEF m."""
    return ORIGIN + np.asarray(local, dtype=float) @ E


def straight(x0: float, y0: float, x1: float, y1: float, step: float = 2.0) -> dict[str, Any]:
    """Rails of a straight from (x0, y0) to (x1, y1) (local m): left rail on the left."""
    a, b = np.array([x0, y0]), np.array([x1, y1])
    n = max(4, math.ceil(np.linalg.norm(b - a) / step) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    c = a + t * (b - a)
    u = (b - a) / np.linalg.norm(b - a)
    left_n = np.array([-u[1], u[0]])
    z = np.zeros((n, 1))
    return {
        "left_rail": ecef(np.hstack([c + 0.5 * G * left_n, z])).tolist(),
        "right_rail": ecef(np.hstack([c - 0.5 * G * left_n, z])).tolist(),
    }


def arc(x0: float, y0: float, heading: float, radius: float, length: float) -> dict[str, Any]:
    """Rails of a circular arc starting at (x0, y0) heading ``heading`` (rad from east),
    turning left for radius > 0 (right for < 0), centreline ``length`` m."""
    n = max(6, math.ceil(length / 2.0) + 1)
    th = np.linspace(0.0, length / abs(radius), n)
    sgn = 1.0 if radius > 0 else -1.0
    r = abs(radius)
    cx = x0 - sgn * r * math.sin(heading)
    cy = y0 + sgn * r * math.cos(heading)
    phi = heading - sgn * math.pi / 2 + sgn * th  # angle of the radius vector

    def rail(rr: float) -> list[list[float]]:
        p = np.column_stack([cx + rr * np.cos(phi), cy + rr * np.sin(phi), np.zeros(n)])
        return ecef(p).tolist()

    return {
        "left_rail": rail(r - sgn * 0.5 * G),
        "right_rail": rail(r + sgn * 0.5 * G),
    }


def network(tracks: dict[str, dict[str, Any]], connections: list[dict[str, str]]) -> TrackNetwork:
    doc = {
        "rail_head_distance": G,
        "tracks": [{"id": k, **v} for k, v in tracks.items()],
        "connections": connections,
    }
    return network_from_yaml(doc, "test")


def conn(a: str, ae: str, b: str, be: str) -> dict[str, str]:
    return {"a": a, "a_end": ae, "b": b, "b_end": be}


CFG = PipelineConfig(random_walk=1e-3, scale_sigma=1e-3, wheelbase=1.0)


def tracker(net: TrackNetwork, **kw: Any) -> NetworkTracker:
    return NetworkTracker(net, CFG, TrackerConfig(**kw), wheelbase=1.0)


def straight_arc() -> TrackNetwork:
    return network(
        {"main": straight(0, 0, 100, 0), "curve": arc(100, 0, 0.0, 200.0, 100.0)},
        [conn("main", "last", "curve", "first")],
    )


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return float(math.acos(min(1.0, max(-1.0, c))))


def test_straight_to_arc_s_exact_and_pose_continuous() -> None:
    net = straight_arc()
    tr = tracker(net)
    tr.initialise("main", 95.0, 0.01, facing=1)
    L = net.track("main").length
    moved = 0.0
    prev = tr.pose_arrays(tr.best)
    step = 0.05
    for i in range(200):
        tr.predict(i, step)
        moved += step
        h = tr.best
        pos, R, _ = tr.pose_arrays(h)
        # base_link (front-left here) moves by the step: no jump at the joint or as the rear
        # wheel crosses it; the heading turns at most by the arc's curvature
        assert np.linalg.norm(pos - prev[0]) == pytest.approx(step, abs=2e-4)
        assert rotation_angle(prev[1], R) <= step / (200.0 - 0.75) * 1.5 + 1e-6
        prev = (pos, R)
    h = tr.best
    assert len(tr.hypotheses) == 1
    assert h.track == "curve" and h.facing == 1
    assert h.path == ("main", "curve")
    assert h.s == pytest.approx(95.0 + moved - L, abs=1e-6)
    # the left wheel sits on the arc's left rail (radius 199.25 m around (100, 200))
    p = tr.view("curve", 1).model.position(h.s)
    local = E @ (p - ORIGIN)
    assert math.hypot(local[0] - 100.0, local[1] - 200.0) == pytest.approx(199.25, abs=1e-3)


def test_reversal_across_a_joint() -> None:
    net = straight_arc()
    tr = tracker(net)
    tr.initialise("main", 98.0, 0.01, facing=1)
    L = net.track("main").length
    for i in range(10):
        tr.predict(i, 0.5)  # 5 m: 3 m into the curve
    assert tr.best.track == "curve" and tr.best.s == pytest.approx(3.0 + 98.0 - L + 2.0, abs=1e-6)
    for i in range(10, 30):
        tr.predict(i, -0.5)  # 10 m back: on main again, facing unchanged
    h = tr.best
    assert h.track == "main" and h.facing == 1
    assert h.s == pytest.approx(93.0, abs=1e-6)
    assert h.path == ("main", "curve", "main")


def test_last_last_joint_flips_facing_and_swaps_rails() -> None:
    # b is drawn from x = 200 back to x = 100: its last end meets a's last end
    net = network(
        {"a": straight(0, 0, 100, 0), "b": straight(200, 0, 100, 0)},
        [conn("a", "last", "b", "last")],
    )
    tr = tracker(net)
    tr.initialise("a", 97.0, 0.01, facing=1)
    prev = tr.pose_arrays(tr.best)
    for i in range(100):
        tr.predict(i, 0.1)
        pos, R, _ = tr.pose_arrays(tr.best)
        assert np.linalg.norm(pos - prev[0]) == pytest.approx(0.1, abs=1e-4)
        assert rotation_angle(prev[1], R) < 1e-4
        prev = (pos, R)
    h = tr.best
    assert h.track == "b" and h.facing == -1
    assert h.s == pytest.approx(7.0, abs=1e-6)  # along the rail under the left wheel
    # on b's own left rail (the south rail, seen from b's direction) the point is 7 m from
    # its last end; the trolley's left wheel runs on b's right rail (north, y = +0.75)
    assert h.track_s == pytest.approx(net.track("b").length - 7.0, abs=1e-6)
    local = E @ (tr.view("b", -1).model.position(h.s) - ORIGIN)
    assert local[:2] == pytest.approx([107.0, 0.75], abs=1e-6)
    assert tr.view("b", -1).from_track_s(h.track_s) == pytest.approx(h.s, abs=1e-6)
    # and backwards again: facing +1 on a
    for i in range(100, 200):
        tr.predict(i, -0.1)
    assert tr.best.track == "a" and tr.best.facing == 1
    assert tr.best.s == pytest.approx(97.0, abs=1e-6)


def test_dead_end_clamps() -> None:
    net = network({"only": straight(0, 0, 50, 0)}, [])
    tr = tracker(net)
    tr.initialise("only", 45.0, 0.01, facing=1)
    tr.predict(1, 10.0)
    h = tr.best
    assert h.track == "only" and h.at_end
    assert h.s == pytest.approx(net.track("only").length)
    tr.predict(2, -60.0)
    assert tr.best.s == pytest.approx(0.0) and tr.best.at_end


def y_network() -> TrackNetwork:
    return network(
        {
            "trunk": straight(0, 0, 100, 0),
            "left": arc(100, 0, 0.0, 300.0, 200.0),
            "right": arc(100, 0, 0.0, -300.0, 200.0),
        },
        [conn("trunk", "last", "left", "first"), conn("trunk", "last", "right", "first")],
    )


def _true_point(net: TrackNetwork, track: str, s: float) -> np.ndarray:
    return np.asarray(net.track(track).model.position(s), dtype=float)  # type: ignore[union-attr]


def test_y_split_then_fixes_choose_the_branch() -> None:
    net = y_network()
    tr = tracker(net)
    tr.initialise("trunk", 90.0, 0.05, facing=1)
    rng = np.random.default_rng(14)
    for i in range(30):
        tr.predict(i, 1.0)
    assert sorted(h.track for h in tr.hypotheses) == ["left", "right"]
    assert all(h.probability == pytest.approx(0.5) for h in tr.hypotheses)
    split_ids = {h.id for h in tr.hypotheses}
    # fixes on the right branch, 1 m noise, then one 200 m jump (must not flip the choice)
    for i in range(30, 60):
        tr.predict(i, 1.0)
        if i % 5 == 0:
            true = _true_point(net, "right", 20.0 + (i - 29))
            tr.on_gnss(true + rng.normal(0.0, 1.0, 3), np.eye(3))
    jump = _true_point(net, "left", 51.0) + np.array([0.0, 0.0, 200.0])
    tr.on_gnss(jump, np.eye(3))
    best = tr.best
    assert best.track == "right" and best.probability > 0.999
    assert best.path == ("trunk", "right")
    assert best.id in split_ids


def test_y_encoder_difference_chooses_the_branch() -> None:
    net = y_network()
    tr = tracker(net, encoder_sigma_m=0.001)
    tr.initialise("trunk", 95.0, 0.05, facing=1)
    rate_left = (300.0 + 0.75) / (300.0 - 0.75)  # right rail longer on a left-hand curve
    for i in range(60):
        d = 0.5
        on_branch = i >= 10
        tr.predict(i, d, d_left=d, d_right=d * (rate_left if on_branch else 1.0))
    assert tr.best.track == "left" and tr.best.probability > 0.99


def test_landmark_fix_corrects_s_and_weights_the_branch() -> None:
    tracks = {"trunk": straight(0, 0, 100, 0), "a": straight(100, 0, 200, 0)}
    tracks["b"] = arc(100, 0, 0.0, -150.0, 100.0)
    net = network(
        tracks, [conn("trunk", "last", "a", "first"), conn("trunk", "last", "b", "first")]
    )
    lm = {"id": "T1", "position": ecef(np.array([160.0, 3.0, 1.0])).tolist()}
    doc_net = network_from_yaml(
        {
            "rail_head_distance": G,
            "tracks": [{"id": k, **v} for k, v in tracks.items()],
            "connections": [
                conn("trunk", "last", "a", "first"),
                conn("trunk", "last", "b", "first"),
            ],
            "landmarks": [lm],
        },
        "test",
    )
    assert len(net.landmarks) == 0 and len(doc_net.landmarks) == 1
    tr = tracker(doc_net)
    tr.initialise("trunk", 90.0, 1.0, facing=1)
    for i in range(70):  # odometer reads 70 m, truth 69.6 m: s of both hypotheses ≈ 0.4 m ahead
        tr.predict(i, 1.0)
    true_s = 90.0 + 69.6 - doc_net.track("trunk").length
    view = tr.view("a", 1)
    pos, R, _ = view.solver.pose(true_s)
    point_body = R.T @ (np.asarray(lm["position"]) - pos)
    fixes = tr.on_landmark_body(point_body)
    assert any(f.accepted and f.lineage[-1].track == "a" for f in fixes)
    best = tr.best
    assert best.track == "a" and best.probability > 0.99
    assert best.s == pytest.approx(true_s, abs=0.05)


def test_short_link_with_two_fixes_stays_on_the_path() -> None:
    # a crossover: t1 continues straight as t1b; a 30 m link leads to t2, 4 m to the left
    u = np.array([math.sqrt(30.0**2 - 4.0**2), 4.0])
    net = network(
        {
            "t1": straight(0, 0, 100, 0),
            "t1b": straight(100, 0, 300, 0),
            "link": straight(100, 0, 100 + u[0], u[1], step=1.0),
            "t2": straight(100 + u[0], 4.0, 300, 4.0),
        },
        [
            conn("t1", "last", "t1b", "first"),
            conn("t1", "last", "link", "first"),
            conn("link", "last", "t2", "first"),
        ],
    )
    tr = tracker(net)
    tr.initialise("t1", 95.0, 0.05, facing=1)
    rng = np.random.default_rng(3)
    for i in range(150):
        tr.predict(i, 1.0)
        if i in (14, 24):  # two fixes on the link, 1 m noise: weak evidence
            h = next(h for h in tr.hypotheses if h.track == "link")
            true = tr.view("link", 1).model.position(h.s)
            tr.on_gnss(true + rng.normal(0.0, 1.0, 3), np.eye(3))
    best = tr.best
    assert best.path == ("t1", "link", "t2")
    assert {h.track for h in tr.hypotheses} >= {"t2"}


def test_add_log_likelihood_and_pruning_keep_at_most_n() -> None:
    net = y_network()
    tr = tracker(net, max_hypotheses=1)
    tr.initialise("trunk", 99.0, 0.05, facing=1)
    tr.predict(1, 2.0)
    assert len(tr.hypotheses) == 1  # split, then capped at one
    tr = tracker(net)
    tr.initialise("trunk", 99.0, 0.05, facing=1)
    tr.predict(1, 2.0)
    ids = {h.track: h.id for h in tr.hypotheses}
    tr.add_log_likelihood({ids["left"]: -3.0})
    p = {h.track: h.probability for h in tr.hypotheses}
    assert p["right"] == pytest.approx(1.0 / (1.0 + math.exp(-3.0)))


def test_geojson_network_refused() -> None:
    from rail_localization.network.model import NetworkTrack, PlaneFrame

    t = NetworkTrack("g", np.array([[0.0, 0.0], [10.0, 0.0]]), np.array([0.0, 10.0]))
    net = TrackNetwork([t], [], PlaneFrame(50.0, 4.0), source="x.geojson")
    with pytest.raises(NetworkError, match="3-D tracks"):
        NetworkTracker(net, CFG)


def test_dead_end_overrun_kills_the_shorter_leg() -> None:
    # left-wheel distance only (no encoder difference, no fixes): the legs differ in length
    net = network(
        {
            "trunk": straight(0, 0, 100, 0),
            "short": arc(100, 0, 0.0, 300.0, 50.0),
            "long": arc(100, 0, 0.0, -300.0, 200.0),
        },
        [conn("trunk", "last", "short", "first"), conn("trunk", "last", "long", "first")],
    )
    tr = tracker(net)
    tr.initialise("trunk", 90.0, 0.05, facing=1)
    for i in range(50):
        tr.predict(i, 1.0)  # 40 m into both legs: no evidence yet
    assert sorted(h.track for h in tr.hypotheses) == ["long", "short"]
    assert all(h.probability == pytest.approx(0.5) for h in tr.hypotheses)
    for i in range(50, 70):
        tr.predict(i, 1.0)  # 60 m: 10 m past the short leg's buffer stop
    best = tr.best
    assert best.track == "long" and best.probability > 0.999
    assert best.s == pytest.approx(60.0 + 90.0 - net.track("trunk").length + 10.0, abs=1e-6)


def test_initial_facing_prior_and_turning_round_on_fixes() -> None:
    net = straight_arc()
    tr = tracker(net)
    tr.initialise("main", 50.0, 0.05)
    assert {h.facing: round(h.probability, 9) for h in tr.hypotheses} == {1: 0.9, -1: 0.1}
    rng = np.random.default_rng(5)
    main = net.track("main").model
    assert main is not None
    for i in range(1, 31):  # the trolley faces -1: forward is towards s = 0 on main
        tr.predict(i, 1.0)
        if i % 10 == 0:
            tr.on_gnss(main.position(50.0 - i) + rng.normal(0.0, 0.3, 3), np.eye(3) * 0.09)
    best = tr.best
    assert best.facing == -1 and best.probability > 0.999
    assert best.track_s == pytest.approx(20.0, abs=0.3)


def test_rejoining_paths_keep_the_better_path_at_the_merge() -> None:
    """Two parallel legs a, b between t1 and t3 (same geometry: only injected evidence
    tells them apart). b is strongly supported mid-way; just before the legs rejoin, a gets
    a weaker boost that, over a's floored weight, makes it the causal best. At the merge on
    t3 the path kept is b's: the evidence along each whole path decides (Viterbi)."""
    legs = {"a": straight(100, 0, 200, 0), "b": straight(100, 0, 200, 0)}
    net = network(
        {"t1": straight(0, 0, 100, 0), **legs, "t3": straight(200, 0, 300, 0)},
        [
            conn("t1", "last", "a", "first"),
            conn("t1", "last", "b", "first"),
            conn("a", "last", "t3", "first"),
            conn("b", "last", "t3", "first"),
        ],
    )
    tr = tracker(net)
    tr.initialise("t1", 90.0, 0.05, facing=1)
    for i in range(60):
        tr.predict(i, 1.0)
    ids = {h.track: h.id for h in tr.hypotheses}
    tr.add_log_likelihood({ids["b"]: 30.0})  # a is floored at protect_floor
    assert {h.track for h in tr.hypotheses} == {"a", "b"}
    for i in range(60, 105):
        tr.predict(i, 1.0)
    tr.add_log_likelihood({ids["a"]: 20.0})
    assert tr.best.track == "a"  # causal: the floored a plus 20 beats b
    assert tr.best_path.track == "b"
    for i in range(105, 120):
        tr.predict(i, 1.0)  # both enter t3 at the same s: merged
    assert len(tr.hypotheses) == 1
    assert tr.best_path.path == ("t1", "b", "t3")
