"""NetworkPipeline: wheel angles → OdometryStage → NetworkTracker → best (track, s) and pose,
on the analytic Y network of test_network_tracker (straight trunk, two ±300 m arcs)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_network_tracker import y_network

from rail_localization.geodesy import ecef_to_lla
from rail_localization.network.model import TrackNetwork
from rail_localization.network.pipeline import NetworkPipeline, NetworkSample
from rail_localization.pipeline import PipelineConfig

R_WHEEL = 0.1
CFG = PipelineConfig(wheel_radius=R_WHEEL, wheelbase=1.0, random_walk=1e-3, gnss_sigma=0.5)


def drive(
    pipe: NetworkPipeline,
    net: TrackNetwork,
    branch: str,
    *,
    start: float,
    distance: float,
    step: float = 0.05,
    fix_every: int = 0,
    t0: int = 0,
) -> tuple[list[NetworkSample], list[tuple[str, float]]]:
    """Drive forward from trunk s = ``start`` onto ``branch`` by ``distance`` m; wheel
    angles from the true rail distances (left rail, right rail); a GNSS fix of the true
    base_link every ``fix_every`` updates. Returns the samples and the truth (track, s)."""
    trunk = net.track("trunk").model
    br = net.track(branch).model
    assert trunk is not None and br is not None
    L = trunk.length
    out, truth = [], []
    left_ang = right_ang = 0.0
    s_prev = start
    n = round(distance / step)
    first = pipe.on_joint_state(t0, 0.0, 0.0)  # the first sample: no motion yet
    if first is not None:
        out.append(first)
        truth.append(("trunk", start))
    for i in range(1, n + 1):
        s = start + i * step  # true distance of the left wheel along trunk + branch
        on, sl = ("trunk", s) if s <= L else (branch, s - L)
        m = trunk if on == "trunk" else br
        rate = float(m.right_rate(min(sl, m.length)))
        left_ang += (s - s_prev) / R_WHEEL
        right_ang += rate * (s - s_prev) / R_WHEEL
        s_prev = s
        t = t0 + i * 20_000_000  # 50 Hz
        sample = pipe.on_joint_state(t, left_ang, right_ang)
        if sample is not None:
            out.append(sample)
            truth.append((on, sl))
        if fix_every and i % fix_every == 0 and on != "trunk":
            view = pipe.tracker.view(on, 1)
            p = np.array(pipe.tracker.pose_on(view, sl, "trunk")[:3])  # rear wheel on the trunk
            lat, lon, h = ecef_to_lla(p)
            pipe.on_navsat(t, float(lat), float(lon), float(h), np.eye(3) * 0.25)
    return out, truth


def test_fixes_after_the_switch_choose_the_branch_and_the_pose_follows() -> None:
    net = y_network()
    pipe = NetworkPipeline(net, CFG, record=True)
    pipe.initialise(track="trunk", s=80.0, sigma=0.05, facing=1)
    samples, truth = drive(pipe, net, "right", start=80.0, distance=100.0, fix_every=50)
    last = samples[-1]
    assert last.track == "right" and last.probability > 0.99
    assert last.track_s == pytest.approx(truth[-1][1], abs=0.05)
    pose = pipe.pose()
    assert pose is not None
    view = pipe.tracker.view("right", 1)
    true_pos = view.solver.pose(truth[-1][1])[0]
    assert np.linalg.norm(pose.position - true_pos) < 0.05
    # the samples before the switch were on the trunk, with one track id each
    assert {s.track for s, (on, _) in zip(samples, truth, strict=True) if on == "trunk"} == {
        "trunk"
    }
    rec = pipe.recording
    assert rec is not None and len(rec.increments) == len(samples)
    assert [e.track for e in rec.final_lineage] == ["trunk", "right"]


@pytest.mark.parametrize("branch", ["left", "right"])
def test_encoder_difference_alone_chooses_the_branch(branch: str) -> None:
    net = y_network()
    pipe = NetworkPipeline(net, CFG)
    pipe.initialise(track="trunk", s=95.0, sigma=0.05, facing=1)
    samples, truth = drive(pipe, net, branch, start=95.0, distance=40.0)
    assert samples[-1].track == branch
    assert samples[-1].probability > 0.99
    assert samples[-1].track_s == pytest.approx(truth[-1][1], abs=0.02)


def test_navsat_before_initialisation_starts_every_near_track_both_facings() -> None:
    net = y_network()
    pipe = NetworkPipeline(net, CFG)
    view = pipe.tracker.view("trunk", 1)
    p = view.solver.pose(50.0)[0]
    lat, lon, h = ecef_to_lla(p)
    out = pipe.on_navsat(0, float(lat), float(lon), float(h), np.eye(3) * 0.25)
    assert out.accepted and pipe.initialised
    hs = pipe.tracker.hypotheses
    assert {(h.track, h.facing) for h in hs} == {("trunk", 1), ("trunk", -1)}
    assert pipe.s == pytest.approx(50.0, abs=0.05)
    # a fix nowhere near the network starts nothing
    far = NetworkPipeline(net, CFG)
    refused = far.on_navsat(0, float(lat) + 0.01, float(lon), float(h))
    assert not refused.accepted and not far.initialised


def test_facing_resolves_from_motion_and_fixes() -> None:
    net = y_network()
    pipe = NetworkPipeline(net, CFG)
    view = pipe.tracker.view("trunk", 1)
    lat, lon, h = ecef_to_lla(view.solver.pose(40.0)[0])
    pipe.on_navsat(0, float(lat), float(lon), float(h), np.eye(3) * 0.25)
    left = 0.0
    pipe.on_joint_state(0, 0.0, 0.0)
    for i in range(1, 401):  # 20 m towards increasing trunk s
        left += 0.05 / R_WHEEL
        t = i * 20_000_000
        pipe.on_joint_state(t, left, left)
        if i % 100 == 0:
            lat, lon, h = ecef_to_lla(view.solver.pose(40.0 + i * 0.05)[0])
            pipe.on_navsat(t, float(lat), float(lon), float(h), np.eye(3) * 0.25)
    best = pipe.tracker.best
    assert best.facing == 1 and best.probability > 0.99
    assert pipe.s == pytest.approx(60.0, abs=0.1)
    assert math.isfinite(pipe.tracker.best.variance)


def test_offline_path_uses_the_fixes_after_the_switch() -> None:
    """Left-wheel ticks only (no encoder evidence of the branch): the causal best takes the
    first branch at the toe and is wrong until a fix on the right branch; the smoothed
    method (the final best hypothesis' lineage) is right from the switch on."""
    from rail_localization.network.offline import along_path, filtered, path_bases

    net = y_network()
    cfg = PipelineConfig(
        wheel_radius=R_WHEEL, ticks_per_revolution=16000, wheelbase=1.0, gnss_sigma=0.5
    )
    pipe = NetworkPipeline(net, cfg, record=True)
    pipe.initialise(track="trunk", s=90.0, sigma=0.05, facing=1)
    trunk = net.track("trunk").model
    assert trunk is not None
    per_tick = 2.0 * math.pi * R_WHEEL / 16000
    truth = []
    view = pipe.tracker.view("right", 1)
    for i in range(0, 2001):  # 40 m at 2 cm per update
        s = 90.0 + 0.02 * i
        t = i * 10_000_000
        pipe.on_ticks(t, "left", round(0.02 * i / per_tick))
        truth.append("trunk" if s <= trunk.length else "right")
        if i in (1500, 1900):  # two fixes on the right branch, well after the toe
            lat, lon, h = ecef_to_lla(view.solver.pose(s - trunk.length)[0])
            pipe.on_navsat(t, float(lat), float(lon), float(h), np.eye(3) * 0.25)
    rec = pipe.recording
    assert rec is not None
    f = filtered(rec, pipe.tracker)
    sm = along_path(pipe.tracker, rec, cfg, fixes=True, method="smoothed")
    n = len(f.track)
    assert n == len(truth)
    wrong_f = sum(a != b for a, b in zip(f.track, truth, strict=True))
    wrong_s = sum(a != b for a, b in zip(sm.track, truth, strict=True))
    assert wrong_f > 100  # the causal choice at the toe was the other branch
    assert wrong_s <= 1  # at most the update on the toe itself
    assert [e.track for e in rec.final_lineage] == ["trunk", "right"]
    bases = path_bases(pipe.tracker, rec.final_lineage)
    assert bases[1] == pytest.approx(trunk.length)  # u continues through the joint
    assert sm.track_s[-1] == pytest.approx(0.02 * 2000 + 90.0 - trunk.length, abs=0.05)
    assert sm.sigma is not None and np.all(np.isfinite(sm.sigma))
    # batch poses (rear wheel on the track) and joint-zone poses agree with pose_on
    from rail_localization.network.offline import method_trajectory
    from rail_localization.pose import CovarianceBuilder

    cov = CovarianceBuilder(cross_track_sigma=0.005, orientation_sigma=0.002)
    mt = method_trajectory(pipe.tracker, sm, cov)
    toe = truth.index("right")
    for i in (0, toe, toe + 20, toe + 60, n - 1):  # toe + 20: 0.4 m past the joint
        v = pipe.tracker.view(sm.track[i], sm.facing[i])
        p = pipe.tracker.pose_on(v, float(sm.s[i]), sm.came_from[i])
        np.testing.assert_allclose(mt.positions[i], p[:3], atol=1e-9)
    step = np.linalg.norm(np.diff(mt.positions, axis=0), axis=1)
    assert np.max(step) < 0.021  # no jump at the joint (2 cm per update)


def test_scale_estimated_from_fixes_and_warned() -> None:
    net = y_network()
    pipe = NetworkPipeline(net, CFG)
    pipe.initialise(track="trunk", s=5.0, sigma=0.05, facing=1)
    view = pipe.tracker.view("trunk", 1)
    ang = 0.0
    pipe.on_joint_state(0, 0.0, 0.0)
    assert pipe.scale_warning() is None
    for i in range(1, 1801):  # 90 m true; the wheels read 3 % more
        ang += 1.03 * 0.05 / R_WHEEL
        t = i * 20_000_000
        pipe.on_joint_state(t, ang, ang)
        if i % 100 == 0:
            lat, lon, h = ecef_to_lla(view.solver.pose(5.0 + 0.05 * i)[0])
            pipe.on_navsat(t, float(lat), float(lon), float(h), np.eye(3) * 0.01)
    assert pipe.filter.c == pytest.approx(1.0 / 1.03, abs=0.003)
    warning = pipe.scale_warning()
    assert warning is not None and "wheel radius looks 3 % off" in warning
    assert pipe.s == pytest.approx(95.0, abs=0.05)


def test_initial_pose_sets_the_facing_and_far_poses_are_refused() -> None:
    from rail_localization.pipeline import InitialPoseError
    from rail_localization.pose import quaternion_from_matrix

    net = y_network()
    pipe = NetworkPipeline(net, CFG)
    back = pipe.tracker.view("trunk", -1)  # a trolley facing towards trunk s = 0
    s_view = back.from_track_s(30.0)
    pos, R, _ = back.solver.pose(s_view)
    pipe.on_initial_pose(0, pos, quaternion_from_matrix(R))
    hs = pipe.tracker.hypotheses
    assert [(h.track, h.facing) for h in hs] == [("trunk", -1)]
    assert hs[0].s == pytest.approx(s_view, abs=1e-3)
    with pytest.raises(InitialPoseError, match="no track within"):
        pipe.on_initial_pose(0, pos + np.array([0.0, 0.0, 100.0]), quaternion_from_matrix(R))
    assert [(h.track, h.facing) for h in pipe.tracker.hypotheses] == [("trunk", -1)]


def test_path_coordinate_through_a_last_last_joint() -> None:
    """Dead reckoning along the final path equals the causal track s without fixes, across a
    joint that flips the facing (u continuous through reversed views)."""
    from test_network_tracker import conn, network, straight

    from rail_localization.network.offline import along_path, filtered

    net = network(
        {"a": straight(0, 0, 100, 0), "b": straight(200, 0, 100, 0)},
        [conn("a", "last", "b", "last")],
    )
    cfg = PipelineConfig(wheel_radius=R_WHEEL, wheelbase=1.0, scale_sigma=0.0)
    pipe = NetworkPipeline(net, cfg, record=True)
    pipe.initialise(track="a", s=95.0, sigma=0.01, facing=1)
    per_tick = 2.0 * math.pi * R_WHEEL / 16000
    for i in range(0, 501):  # 10 m forward: 5 m on a, 5 m on b (facing −1 there)
        pipe.on_ticks(i * 10_000_000, "left", round(0.02 * i / per_tick))
    rec = pipe.recording
    assert rec is not None
    f = filtered(rec, pipe.tracker)
    dr = along_path(pipe.tracker, rec, cfg, fixes=False, method="dead_reckoning")
    assert f.track == dr.track and f.track[-1] == "b" and dr.facing[-1] == -1
    np.testing.assert_allclose(dr.track_s, f.track_s, atol=1e-6)
    lb = net.track("b").length
    assert dr.track_s[-1] == pytest.approx(lb - (95.0 + 10.0 - net.track("a").length), abs=1e-3)


@pytest.mark.parametrize("latency_updates", [0, 10])
def test_late_fix_is_referred_to_its_stamp(latency_updates: int) -> None:
    """Fixes stamped ``latency_updates`` encoder updates (at 5 cm each) before the last one:
    the hypotheses are compared at the fix's stamp, so s stays right (a 0.5 m lag
    otherwise)."""
    net = y_network()
    cfg = PipelineConfig(wheel_radius=R_WHEEL, wheelbase=1.0, scale_sigma=1e-4)
    pipe = NetworkPipeline(net, cfg)
    pipe.initialise(track="trunk", s=10.0, sigma=0.3, facing=1)
    view = pipe.tracker.view("trunk", 1)
    ang = 0.0
    pipe.on_joint_state(0, 0.0, 0.0)
    for i in range(1, 801):  # 40 m
        ang += 0.05 / R_WHEEL
        pipe.on_joint_state(i * 20_000_000, ang, ang)
        if i % 100 == 0:
            k = i - latency_updates
            lat, lon, h = ecef_to_lla(view.solver.pose(10.0 + 0.05 * k)[0])
            pipe.on_navsat(k * 20_000_000, float(lat), float(lon), float(h), np.eye(3) * 1e-4)
    assert pipe.behind(790 * 20_000_000) == pytest.approx(0.5)
    assert pipe.s == pytest.approx(50.0, abs=0.01)
