"""Runs through generated networks: the truth ``s`` on the current track against the chain
and the true rails, ``/ground_truth/track`` as the contract says, GNSS tunnels, landmark
detections, the ``simulate --network`` CLI and its one-line errors; the default
single-track run unchanged (byte for byte)."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rail_localization import bag_io
from rail_localization.geodesy import enu_basis, lla_to_ecef
from rail_localization.network import load_network, score_path
from rail_localization.network.generate import generate, junction
from rail_localization.network.sim_run import (
    RouteError,
    check_route,
    parse_route,
    simulate_network,
)
from rail_localization.nodes.simulate import main as simulate_main
from rail_localization.simulation import SimulationConfig, SimulationError

ROOT = Path(__file__).resolve().parents[1]
FAST = SimulationConfig(speed=4.0, acceleration=0.5, stop_duration=2.0, initial_wait=2.0)
# main's `simulate --output run` (default single-track run), computed before network runs
MAIN_HASHES = {
    "run/metadata.yaml": "c3ae01e7512f00d8f7b27bf698c99f0348eb17b24401f4a386f57b4e751ba63c",
    "run/run.mcap": "dd0da47126f732b6ca090189324b256928d87d60c501ce322628752de5dd3971",
    "run_track.yaml": "5b797d68e3e7de270ef61428f2dccfc8aa384942a0ccb9a8d2c5b7af61f24e34",
}


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "rail_localization.nodes.simulate", *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )


@pytest.fixture(scope="module")
def small_junction():  # type: ignore[no-untyped-def]
    return junction(approach=100.0, main_length=120.0, branch_length=100.0)


def test_truth_s_matches_chain_and_true_rails(small_junction) -> None:  # type: ignore[no-untyped-def]
    run = simulate_network(small_junction, None, FAST, gnss_rate=0.0)
    assert run.route == [("approach", 1), ("branch", 1)]
    truth, ids, s = run.run.truth, np.asarray(run.track_ids), run.track_s
    approach = small_junction.track("approach")
    # forward legs: s on the track = chain s minus the left-rail length of the legs before
    on_a, on_b = ids == "approach", ids == "branch"
    assert on_a.any() and on_b.any()
    np.testing.assert_allclose(s[on_a], truth.s[on_a], atol=1e-6)
    np.testing.assert_allclose(s[on_b], truth.s[on_b] - approach.length, atol=1e-6)
    # the front-left contact is on the track's true left rail at that s
    for tid in ("approach", "branch"):
        t, m = small_junction.track(tid), ids == tid
        k = np.flatnonzero(m)[::200]
        left = t.rails_ecef(t.u_of_s_left(s[k]))[0]
        assert np.max(np.linalg.norm(left - truth.positions[k], axis=1)) < 1e-6
    # the switch is passed both ways: approach -> branch -> approach
    assert [e["track"] for e in run.truth_path()] == ["approach", "branch", "approach"]


def test_reversed_route_s_on_each_track(small_junction) -> None:  # type: ignore[no-untyped-def]
    route = parse_route("branch:-,approach:-")
    assert route == [("branch", -1), ("approach", -1)]
    cfg = SimulationConfig(
        speed=4.0, acceleration=0.5, stop_duration=1.0, initial_wait=1.0, final_wait=1.0
    )
    run = simulate_network(small_junction, route, cfg, gnss_rate=0.0, forward_distance=120.0)
    ids, s, truth = np.asarray(run.track_ids), run.track_s, run.run.truth
    branch = small_junction.track("branch")
    assert ids[0] == "branch"
    # driving against the track's direction: its s decreases while the chain's grows
    k0 = np.flatnonzero(ids == "approach")[0]
    assert s[0] > s[k0 - 1] and s[0] == pytest.approx(branch.length - 20.0, abs=0.6)
    # the trolley's left wheel rides the track's right rail at the cross-section of s
    for tid in ("branch", "approach"):
        t, k = small_junction.track(tid), np.flatnonzero(ids == tid)[::150]
        right = t.rails_ecef(t.u_of_s_left(s[k]))[1]
        assert np.max(np.linalg.norm(right - truth.positions[k], axis=1)) < 1e-6


@pytest.mark.slow
def test_ground_truth_track_messages_and_truth_files(tmp_path: Path) -> None:
    out = tmp_path / "st"
    params = tmp_path / "params.yaml"
    r = _cli(
        "--output",
        str(out),
        "--network",
        "station",
        "--speed",
        "4",
        "--stop",
        "2",
        "--params-output",
        str(params),
        "--gnss-noise",
        "0.5",
        "--network-crs",
        "EPSG:4979",
        "--quiet",
    )
    assert r.returncode == 0, r.stderr
    topics = bag_io.bag_topics(out)
    assert topics["/ground_truth/track"] == "std_msgs/msg/String"
    assert {"/joint_states", "/landmarks", "/fix", "/ground_truth/odom"} <= set(topics)
    msgs = [(t, m.data) for _, _, t, m in bag_io.read_bag(out, ["/ground_truth/track"])]
    truth = json.loads((tmp_path / "st_track_path.json").read_text())["methods"]["truth"]
    assert [e["track"] for e in truth] == ["main_1", "siding", "main_3", "siding", "main_1"]
    rows = (tmp_path / "st_truth.csv").read_text().splitlines()
    assert rows[0] == "stamp,track,s"
    tracks = [row.split(",")[1] for row in rows[1:]]
    sec_ms = [row.split(",")[0].split(".") for row in rows[1:]]
    stamps_ns = np.array([int(a) * 10**9 + int(b) * 10**6 for a, b in sec_ms], dtype=np.int64)
    # one message per change of track, at the change, and one per second in between
    t_msg = np.array([t for t, _ in msgs], dtype=np.int64)
    assert np.max(np.diff(t_msg)) <= 10**9 and t_msg[0] == stamps_ns[0]
    changes = [k for k in range(len(tracks)) if k == 0 or tracks[k] != tracks[k - 1]]
    by_stamp = dict(msgs)
    for k in changes:
        assert by_stamp[int(stamps_ns[k])] == tracks[k]
    whole = {k for k in range(len(tracks)) if (stamps_ns[k] - stamps_ns[0]) % 10**9 == 0}
    assert len(msgs) == len(whole | set(changes))
    for t, tid in msgs:  # every message names the true track at its stamp
        k = int(np.searchsorted(stamps_ns, t))
        assert tracks[k] == tid
    assert score_path(truth, truth).sequence_equal
    # GNSS with --gnss-noise 0.5: the noise of the fixes about the true antenna (base_link)
    odom = {t: m.pose.pose.position for _, _, t, m in bag_io.read_bag(out, ["/ground_truth/odom"])}
    err = []
    for _, _, t, m in bag_io.read_bag(out, ["/fix"]):
        assert m.position_covariance[0] == pytest.approx(0.25)
        p = odom[t]
        fix = lla_to_ecef(m.latitude, m.longitude, m.altitude)
        err.append((fix - np.array([p.x, p.y, p.z])) @ enu_basis(fix).T)
    e = np.array(err)
    assert len(e) > 100
    assert np.sqrt(np.mean(e[:, :2] ** 2)) == pytest.approx(0.5, rel=0.15)
    assert np.sqrt(np.mean(e[:, 2] ** 2)) == pytest.approx(1.0, rel=0.2)
    # the network track file loads, and the params start on the route's first track
    net = load_network(tmp_path / "st_track.yaml")
    assert net.ids == ["main_1", "main_2", "main_3", "siding"]
    text = params.read_text()
    assert "initial_track: main_1" in text and "initial_track_distance: 19.9" in text


def test_gnss_tunnel_and_landmark_detections(small_junction) -> None:  # type: ignore[no-untyped-def]
    tunnel = (60.0, 160.0)
    cfg = SimulationConfig(speed=4.0, acceleration=0.5, stop_duration=2.0, initial_wait=2.0)
    run = simulate_network(small_junction, None, cfg, gnss_rate=2.0, tunnels=[tunnel])
    truth, fx = run.run.truth, run.run.fixes
    k = np.searchsorted(truth.stamps, fx.stamps)
    s_fix = truth.s[k]
    assert not np.any((s_fix >= tunnel[0]) & (s_fix <= tunnel[1]))
    assert np.any(s_fix < tunnel[0]) and np.any(s_fix > tunnel[1])  # fixes on both sides
    assert np.diff(fx.stamps[:10]) == pytest.approx(np.full(9, 0.5), abs=1e-6)  # 2 Hz
    err = lla_to_ecef(fx.lla[:, 0], fx.lla[:, 1], fx.lla[:, 2]) - truth.positions[k]
    assert 0.01 < float(np.sqrt(np.mean(err**2))) < 0.05  # 2 cm / 4 cm per axis
    # every target within 5 m of the path is detected once per pass, in base_link
    det, sv = run.run.detections, run.run.survey
    assert set(det.ids) == set(sv.landmark_ids) and len(det.ids) == 2 * len(sv.landmark_ids)
    far = set(run.survey.landmark_ids) - set(sv.landmark_ids)
    assert far and all(i.startswith("main_") for i in far)  # the other leg's, far along it
    j = np.searchsorted(truth.stamps, det.stamps)
    lm = dict(zip(sv.landmark_ids, sv.landmarks_true, strict=True))
    for jj, lid, p in zip(j, det.ids, det.points_true, strict=True):
        world = truth.positions[jj] + Rotation.from_quat(truth.quaternions[jj]).apply(p)
        assert np.linalg.norm(world - lm[lid]) < 1e-6


def test_route_checks(small_junction) -> None:  # type: ignore[no-untyped-def]
    check_route(small_junction, [("main", -1), ("approach", -1)])
    with pytest.raises(RouteError, match=r"'main'.*not connected to track 'branch'"):
        check_route(small_junction, [("main", 1), ("branch", 1)])
    with pytest.raises(RouteError, match="not connected"):  # between the legs of the switch
        check_route(small_junction, [("main", -1), ("branch", 1)])
    with pytest.raises(RouteError, match="expected ID"):
        parse_route("approach:x")


@pytest.mark.parametrize(
    "args, message",
    [
        (["--network", "loop"], "argument --network: invalid choice: 'loop'"),
        (["--network", "junction", "--route", "approach,up_2"], "unknown track id 'up_2'"),
        (["--network", "station", "--route", "main_1,main_3"], "is not connected to track"),
        (["--network", "junction", "--forward-distance", "900"], "runs beyond the route"),
        (["--network", "junction", "--design", "x.xml"], "give one of them, not both"),
    ],
)
def test_cli_one_line_errors(
    args: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """In-process `main` (the console script's entry point); the executable's own one-line
    error is `test_cli_one_line_error_from_the_command_line`."""
    try:
        code = simulate_main(["--output", str(tmp_path / "bag"), *args])
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2
    assert message in err and len(err.strip().splitlines()) == 1
    assert "Traceback" not in err and not (tmp_path / "bag").exists()


def test_cli_one_line_error_from_the_command_line(tmp_path: Path) -> None:
    r = _cli("--output", str(tmp_path / "bag"), "--network", "station", "--route", "main_1,main_3")
    assert r.returncode == 2
    assert "is not connected to track" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert r.stderr.startswith("simulate: error: ")
    assert "Traceback" not in r.stderr and not (tmp_path / "bag").exists()


def test_cli_refuses_to_overwrite_truth_files(tmp_path: Path) -> None:
    (tmp_path / "bag_track_path.json").write_text("mine")
    r = _cli("--output", str(tmp_path / "bag"), "--network", "junction")
    assert r.returncode == 2 and "exists already" in r.stderr
    assert (tmp_path / "bag_track_path.json").read_text() == "mine"


def test_help_documents_network_runs() -> None:
    r = _cli("--help")
    assert r.returncode == 0
    for word in ("--network", "double_track", "station", "junction", "--route", "--tunnel"):
        assert word in r.stdout


@pytest.mark.slow
def test_every_kind_default_route_passes_a_switch_each_way() -> None:
    for kind in ("double_track", "station", "junction"):
        net = generate(kind)
        run = simulate_network(net, None, FAST, gnss_rate=0.0)
        seq = [e["track"] for e in run.truth_path()]
        legs = [t for t, _ in net.default_route]
        assert seq == legs + legs[-2::-1], kind


@pytest.mark.slow
def test_default_single_track_run_byte_identical_to_main(tmp_path: Path) -> None:
    r = _cli("--output", str(tmp_path / "run"), "--quiet")
    assert r.returncode == 0, r.stderr
    for name, digest in MAIN_HASHES.items():
        assert hashlib.sha256((tmp_path / name).read_bytes()).hexdigest() == digest, name


def test_double_track_reversed_through_the_crossover() -> None:
    net = generate("double_track")
    route = parse_route("down_2:-,crossover:-,up_1:-")
    run = simulate_network(net, route, FAST, gnss_rate=0.0)
    seq = [e["track"] for e in run.truth_path()]
    assert seq == ["down_2", "crossover", "up_1", "crossover", "down_2"]
    ids, s, truth = np.asarray(run.track_ids), run.track_s, run.run.truth
    for tid in ("down_2", "crossover", "up_1"):
        t, k = net.track(tid), np.flatnonzero(ids == tid)[::100]
        right = t.rails_ecef(t.u_of_s_left(s[k]))[1]
        assert np.max(np.linalg.norm(right - truth.positions[k], axis=1)) < 1e-6
    # s is continuous across each joint on its track pair: the end of one, the start/end of
    # the next (one 100 Hz sample apart at <= 4 m/s)
    k = np.flatnonzero(ids[1:] != ids[:-1])
    lengths = {t.id: t.length for t in net.tracks}
    for j in k[:2]:  # forward: down_2 first end -> crossover last end -> up_1 last end
        assert s[j] < 0.05 and abs(s[j + 1] - lengths[ids[j + 1]]) < 0.05
    # targets beside the route's tracks are seen; those beside the other track (7 m away)
    # only near the crossover's ends, where it runs close to them
    seen = set(run.run.detections.ids)
    assert {"up_1_T1", "up_1_T4", "down_2_T1", "down_2_T4"} <= seen
    assert {"down_1_T1", "down_1_T2", "up_2_T3", "up_2_T6"}.isdisjoint(seen)


def test_gnss_jumps_are_the_given_share_and_size(small_junction) -> None:  # type: ignore[no-untyped-def]
    plain = simulate_network(small_junction, None, FAST, gnss_rate=1.0)
    run = simulate_network(small_junction, None, FAST, gnss_rate=1.0, gnss_jumps=0.1)
    fx, truth = run.run.fixes, run.run.truth
    k = np.searchsorted(truth.stamps, fx.stamps)
    err = lla_to_ecef(fx.lla[:, 0], fx.lla[:, 1], fx.lla[:, 2]) - truth.positions[k]
    off = np.linalg.norm(err, axis=1)
    assert len(run.fix_jumps) == round(0.1 * len(fx.stamps)) > 0
    assert np.all(np.abs(off[run.fix_jumps] - 200.0) < 0.2)
    others = np.setdiff1d(np.arange(len(off)), run.fix_jumps)
    assert np.max(off[others]) < 0.3 and len(plain.fix_jumps) == 0
    # the same fixes as without jumps, apart from the jumped ones
    np.testing.assert_array_equal(plain.run.fixes.stamps, fx.stamps)
    with pytest.raises(SimulationError, match="gnss_jumps"):
        simulate_network(small_junction, None, FAST, gnss_jumps=1.5)


def test_write_outputs_api(small_junction, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    from rail_localization.network.sim_cli import write_outputs

    run = simulate_network(small_junction, None, FAST, gnss_rate=0.5)
    counts, s0, files = write_outputs(
        run, tmp_path / "b", tmp_path / "net.yaml", tmp_path / "p.yaml", encoder_input="ticks"
    )
    assert counts["/ground_truth/track"] == len(run.track_message_indices())
    assert "/joint_states" not in counts and counts["/front_left/ticks"] == len(run.track_ids)
    assert s0 == pytest.approx(20.0, abs=0.1) and all(f.exists() for f in files)
    with pytest.raises(bag_io.BagError, match="exists already"):
        write_outputs(run, tmp_path / "b2", tmp_path / "net.yaml")
