"""The live node's newer features: design alignments as the track (station on /diagnostics),
the map frame (map/odom, latched rails), the scale warning, and network mode (track_id from
a real GNSS log replayed over loopback DDS). In-process rclpy and the `localizer` executable.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from localizer_harness import Spinner
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import JointState, NavSatFix, NavSatStatus
from std_msgs.msg import Float64, String
from visualization_msgs.msg import MarkerArray

from rail_localization import stamps
from rail_localization.geodesy import ecef_to_lla, lla_to_ecef
from rail_localization.mapframe import default_datum
from rail_localization.nodes.localizer import LocalizerNode
from rail_localization.ros_conversions import diagnostics_values
from rail_localization.track import load_track

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"
EXE = Path(sys.executable).parent / "localizer"
TIMEOUT = 10.0  # s, any single wait (a busy 2-core machine)
START_TIMEOUT = 60.0  # s, a cold start of the executable (imports, network lattice)
WHEEL_RADIUS = 0.1
DATA = (
    Path(os.environ.get("RAIL_SHARED_DATA", REPO.parent / "shared" / "data"))
    / "belgium_airport_gnss"
)
LATCHED = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)


def _time(ns: int) -> Time:
    sec, nsec = stamps.split(ns)
    return Time(sec=sec, nanosec=nsec)


class Driver(Spinner):
    """The node under test and a test node (publishers, recorders) on one executor."""

    timeout = TIMEOUT

    def __init__(self, context: Any, params: dict[str, Any]) -> None:
        self.node = LocalizerNode(
            context=context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()]
        )
        self.test = rclpy.create_node("features_test_driver", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.test)
        t = self.test
        self.pub_js = t.create_publisher(JointState, "joint_states", qos_profile_sensor_data)
        self.pub_fix = t.create_publisher(NavSatFix, "fix", 10)
        self.odom: list[Odometry] = []
        self.map_odom: list[Odometry] = []
        self.rails: list[MarkerArray] = []
        self.s: list[float] = []
        self.diag: list[DiagnosticArray] = []
        t.create_subscription(Odometry, "odom", self.odom.append, 100)
        t.create_subscription(Odometry, "map/odom", self.map_odom.append, 100)
        t.create_subscription(MarkerArray, "rails", self.rails.append, LATCHED)
        t.create_subscription(Float64, "track_distance", lambda m: self.s.append(m.data), 100)
        t.create_subscription(DiagnosticArray, "/diagnostics", self.diag.append, 10)
        self.spin_until(
            lambda: (
                self.pub_js.get_subscription_count() > 0
                and self.test.count_publishers("/diagnostics") > 0
                and self.node.pub_s.get_subscription_count() > 0
            ),
            "discovery",
        )
        self.spin_for(0.1)

    def drive(self, n: int, step_m: float, t0_ns: int = 1_750_000_000_000_000_000) -> None:
        """n JointStates at 50 Hz, both wheels rolling ``step_m`` per message."""
        for i in range(n + 1):
            angle = i * step_m / WHEEL_RADIUS
            msg = JointState(
                name=["front_left_wheel_joint", "front_right_wheel_joint"],
                position=[angle, angle],
            )
            msg.header.stamp = _time(t0_ns + i * 20_000_000)
            self.pub_js.publish(msg)
            self.spin_for(0.005)
        self.spin_until(lambda: len(self.odom) >= n, f"{n} odom messages")

    def diagnostics_after_now(self) -> dict[str, str]:
        k = len(self.diag)
        self.spin_until(lambda: len(self.diag) > k + 1, "diagnostics")
        return diagnostics_values(self.diag[-1])

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.test.destroy_node()


@pytest.fixture
def make(context: Any) -> Iterator[Callable[..., Driver]]:
    made: list[Driver] = []

    def factory(**params: Any) -> Driver:
        d = Driver(
            context,
            {"wheel_radius": WHEEL_RADIUS, "wheelbase": 1.0, "diagnostics_period": 0.1, **params},
        )
        made.append(d)
        return d

    yield factory
    for d in made:
        d.close()


# ---------------------------------------------------------------- design alignments


@pytest.mark.slow
def test_design_wrapper_runs_and_diagnostics_carry_the_station(make) -> None:
    track_file = CONFIG / "design_line_track.yaml"
    s0 = float(load_track(track_file).s_at_station(11990.0))  # 10 m before the equation
    d = make(track_file=str(track_file), initial_track_distance=s0)
    track = d.node.track
    assert track.has_stationing
    lines = d.node.startup_lines()
    first, last = (float(v) for v in track.station(np.array([0.0, track.length])))
    assert first == pytest.approx(10000.0)  # the bundled line's staStart
    station_line = [ln for ln in lines if ln.startswith("stationing:")]
    assert station_line == [
        f"stationing: station {first:.3f} m at s = 0 m to {last:.3f} m at s = "
        f"{track.length:.3f} m (1 station equation)"
    ]
    # 20 m forward across the station equation (12 000 -> 12 050)
    d.drive(100, 0.2)
    d.spin_until(lambda: len(d.s) >= 100, "track_distance")
    values = d.diagnostics_after_now()
    s = d.s[-1]
    assert s == pytest.approx(s0 + 20.0, abs=0.05)  # both wheels rolled 20 m
    assert float(values["station"]) == pytest.approx(
        float(track.station(s)), abs=1e-4
    )  # printed to 0.1 mm
    # past the equation: ~10 m beyond 12 050 (a rail's length differs from the centreline's
    # by < 0.1 % here)
    assert float(values["station"]) == pytest.approx(12060.0, abs=0.1)


def test_survey_point_track_has_no_station_key(make) -> None:
    d = make(track_file=str(CONFIG / "demo_line_track.yaml"), initial_track_distance=20.0)
    assert not any(ln.startswith("stationing:") for ln in d.node.startup_lines())
    assert "station" not in d.diagnostics_after_now()


def test_design_xml_with_parameters_loads_the_same_model(make) -> None:
    xml = CONFIG / "design_line.xml"
    d = make(
        track_file=str(xml), alignment="DL1", geoid_undulation=55.0, initial_track_distance=5.0
    )
    assert dict(d.node.settings.track_options) == {"alignment": "DL1", "geoid_undulation": 55.0}
    ref = load_track(xml, alignment="DL1", geoid_undulation=55.0, rail_head_distance=1.5)
    s = np.linspace(0.0, ref.length, 50)
    np.testing.assert_allclose(d.node.track.position(s), ref.position(s), atol=1e-9)
    np.testing.assert_allclose(d.node.track.right.position(s), ref.right.position(s), atol=1e-9)


def _run_exe(*args: str, timeout: float = START_TIMEOUT) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(EXE), "--ros-args", *args], capture_output=True, text=True, timeout=timeout
    )


def _start_and_stop(*args: str, marker: str) -> tuple[int, str]:
    """Start the executable, read stderr until ``marker``, SIGINT; (exit code, log)."""
    proc = subprocess.Popen(
        [str(EXE), "--ros-args", *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    seen: list[str] = []
    end = time.monotonic() + START_TIMEOUT
    assert proc.stdout is not None
    try:
        while time.monotonic() < end:
            line = proc.stdout.readline()
            if not line:
                break
            seen.append(line)
            if marker in line:
                break
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc.returncode, "".join(seen) + (out or "")


@pytest.mark.slow
def test_executable_on_design_xml_with_p_rules() -> None:
    code, log = _start_and_stop(
        "-p",
        f"track_file:={CONFIG / 'design_line.xml'}",
        "-p",
        "alignment:=DL1",
        "-p",
        "geoid_undulation:=55.0",
        "-p",
        "initial_track_distance:=10.0",
        marker="initialised at s = 10.000 m",
    )
    assert code == 0, log
    assert "stationing: station 10000.000 m at s = 0 m to 13230.000 m" in log
    assert "track CRS EPSG:3763" in log
    assert "map_datum not set; e.g. map_datum: [" in log
    assert "Traceback" not in log


@pytest.mark.slow
def test_executable_design_errors_are_one_line() -> None:
    cases = {
        # a design option for a surveyed-rails file: refused by the loader
        "options alignment apply to design alignments": [
            "-p",
            f"track_file:={CONFIG / 'demo_line_track.yaml'}",
            "-p",
            "alignment:=DL1",
        ],
        # EPSG:3763 has no vertical datum: without geoid_undulation the design cannot load
        "geoid_undulation": ["-p", f"track_file:={CONFIG / 'design_line.xml'}"],
        "cant_pivot": [
            "-p",
            f"track_file:={CONFIG / 'design_line_track.yaml'}",
            "-p",
            "cant_pivot:=middle",
        ],
    }
    # the three start at once (independent runs: the second core works while one imports)
    procs = {
        needle: subprocess.Popen(
            [str(EXE), "--ros-args", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for needle, args in cases.items()
    }
    try:
        results = {
            needle: proc.communicate(timeout=START_TIMEOUT) for needle, proc in procs.items()
        }
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    for needle, (_, stderr) in results.items():
        err = stderr.strip().splitlines()
        assert procs[needle].returncode == 1, (needle, stderr)
        assert len(err) == 1 and needle in err[0], stderr


# ---------------------------------------------------------------- map frame


def _enu(datum: tuple[float, float, float], p: np.ndarray) -> np.ndarray:
    """ENU of ECEF p at datum: the textbook rotation, written out here independently."""
    lat, lon = math.radians(datum[0]), math.radians(datum[1])
    r = np.array(
        [
            [-math.sin(lon), math.cos(lon), 0.0],
            [-math.sin(lat) * math.cos(lon), -math.sin(lat) * math.sin(lon), math.cos(lat)],
            [math.cos(lat) * math.cos(lon), math.cos(lat) * math.sin(lon), math.sin(lat)],
        ]
    )
    return r @ (np.asarray(p, dtype=float) - np.asarray(lla_to_ecef(*datum), dtype=float)), r


def test_map_odom_and_latched_rails_in_the_map_frame(make, capfd) -> None:
    track_file = CONFIG / "demo_line_track.yaml"
    track = load_track(track_file)
    datum = default_datum(track)
    datum = (datum[0] + 1e-4, datum[1] - 2e-4, datum[2] + 3.0)  # not on the track: a real offset
    d = make(
        track_file=str(track_file),
        initial_track_distance=20.0,
        map_datum=list(datum),
        map_frame_id="site",
    )
    d.spin_until(lambda: bool(d.rails), "latched rails")
    d.drive(50, 0.1)
    d.spin_until(lambda: len(d.map_odom) >= 50, "map/odom")
    by_stamp = {stamps.of_time(m.header.stamp): m for m in d.odom}
    assert len(d.map_odom) >= 50
    for m in d.map_odom:
        assert m.header.frame_id == "site" and m.child_frame_id == "base_link"
        o = by_stamp[stamps.of_time(m.header.stamp)]
        p = o.pose.pose.position
        want, r = _enu(datum, np.array([p.x, p.y, p.z]))
        got = np.array([m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z])
        assert np.max(np.abs(got - want)) < 1e-4  # 0.1 mm
        q = o.pose.pose.orientation
        q_map = m.pose.pose.orientation
        r_earth = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
        r_map = Rotation.from_quat([q_map.x, q_map.y, q_map.z, q_map.w]).as_matrix()
        np.testing.assert_allclose(r_map, r @ r_earth, atol=1e-9)
        cov_e = np.asarray(o.pose.covariance).reshape(6, 6)
        b = np.kron(np.eye(2), r)
        np.testing.assert_allclose(
            np.asarray(m.pose.covariance).reshape(6, 6), b @ cov_e @ b.T, atol=1e-15
        )
        assert m.twist.twist.linear.x == o.twist.twist.linear.x
    markers = d.rails[-1].markers
    assert {mk.header.frame_id for mk in markers} == {"site"}
    lines = {(mk.ns, mk.id): mk for mk in markers if mk.type == mk.LINE_STRIP}
    assert set(lines) == {("rails/track", 0), ("rails/track", 1)}
    for (_, mid), mk in lines.items():
        rail = track.left if mid == 0 else track.right
        ends = np.array([[mk.points[i].x, mk.points[i].y, mk.points[i].z] for i in (0, -1)])
        want = np.array([_enu(datum, rail.position(s))[0] for s in (0.0, rail.length)])
        assert np.max(np.abs(ends - want)) < 1e-3
    assert sum(mk.ns == "landmarks" for mk in markers) == len(track.landmarks)
    err = capfd.readouterr().err
    assert "map frame 'site': ENU at lat" in err
    if not d.node.map.tf_available:  # the PyPI set-up: says so, publishes no /tf_static
        assert "tf2_msgs is not importable (PyPI set-up)" in err
        assert d.test.count_publishers("/tf_static") == 0
    else:  # pragma: no cover - a ROS install
        assert d.test.count_publishers("/tf_static") == 1


def test_without_map_datum_only_a_hint_is_logged(make, capfd) -> None:
    track_file = CONFIG / "demo_line_track.yaml"
    d = make(track_file=str(track_file), initial_track_distance=20.0)
    assert d.node.map is None
    d.drive(5, 0.1)
    assert d.test.count_publishers("map/odom") == 0 and d.test.count_publishers("rails") == 0
    lat, lon, h = default_datum(load_track(track_file))
    err = capfd.readouterr().err
    assert err.count("map_datum not set; e.g. map_datum: [") == 1
    assert f"map_datum: [{lat:.7f}, {lon:.7f}, {h:.3f}]" in err


# ---------------------------------------------------------------- scale warning


def test_scale_warning_is_logged_once_per_change_and_on_diagnostics(
    make, capfd, monkeypatch
) -> None:
    d = make(track_file=str(CONFIG / "demo_line_track.yaml"), initial_track_distance=20.0)
    d.drive(5, 0.1)
    values = d.diagnostics_after_now()
    assert values["scale_warning"] == "none"
    assert "estimated_scale" in values and "reacquisitions" in values
    text = ["wheel radius looks 10 % off: 0.110 m measured vs 0.100 m configured"]
    monkeypatch.setattr(d.node.pipeline, "scale_warning", lambda: text[0])
    p = d.node.track.position(20.5)
    fix = NavSatFix()
    fix.status.status = 0  # STATUS_FIX
    for k in range(3):  # three fixes: the warning is logged once
        fix.latitude, fix.longitude, fix.altitude = (float(v) for v in ecef_to_lla(p))
        fix.header.stamp = _time(1_750_000_000_000_000_000 + k)
        d.pub_fix.publish(fix)
    d.spin_until(lambda: d.node.counts["fix_messages"] >= 3, "three fixes")
    assert d.diagnostics_after_now()["scale_warning"] == text[0]
    text[0] = None  # the estimate came back within 1 %
    d.pub_fix.publish(fix)
    d.spin_until(lambda: d.node.counts["fix_messages"] >= 4, "a fourth fix")
    err = capfd.readouterr().err
    assert err.count("wheel radius looks 10 % off") == 1, err
    assert err.count("encoder scale back within 1 %") == 1
    assert d.diagnostics_after_now()["scale_warning"] == "none"


# ---------------------------------------------------------------- networks

LOG = "log_28554_L36-A_to_L36C-A.csv"
N_FIXES = 360  # the first 144 s: tracks 5916, 2026, 7855, 7818 of the expected path


@pytest.mark.slow
@pytest.mark.skipif(not DATA.is_dir(), reason="shared data not present")
def test_live_node_on_the_shared_network_publishes_track_id(tmp_path: Path) -> None:
    """Issue 14's done-when: the live node on the shared network, a bag replay of one of the
    shared logs (gnss-import core, bag_player over loopback DDS), publishes track_id."""
    from rail_localization import bag_player
    from rail_localization.gnss_import import read_gnss_csv, write_fix_bag
    from rail_localization.network import NetworkFilter, load_network

    log = read_gnss_csv(DATA / "logs" / LOG)
    cut = {
        f.name: getattr(log, f.name)[:N_FIXES]
        for f in dataclasses.fields(log)
        if f.name != "source"
    }
    part = dataclasses.replace(log, **cut)
    bag = tmp_path / "slice"
    assert write_fix_bag(part, bag) == N_FIXES
    network_file = DATA / "network_airport.geojson"
    # the same recursion offline: the sequence the node must publish, change for change
    f = NetworkFilter(load_network(network_file))
    offline: list[str] = []
    for i in range(N_FIXES):
        e = f.update(
            int(part.stamp_ns[i]),
            float(part.latitude[i]),
            float(part.longitude[i]),
            float(part.sigma_h[i]),
            int(part.status[i]),
        )
        if not offline or offline[-1] != e.track:
            offline.append(e.track)
    expected = json.loads((DATA / "expected_paths.json").read_text())[LOG]
    assert offline == expected[:4]

    proc = subprocess.Popen(
        [
            str(EXE),
            "--ros-args",
            "-p",
            f"track_file:={network_file}",
            "-p",
            "diagnostics_period:=0.5",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("network_replay", context=ctx)
    seen = bag_player.Recorder()
    diag = bag_player.Recorder()
    node.create_subscription(String, "track_id", seen, 100)
    node.create_subscription(DiagnosticArray, "/diagnostics", diag, 10)
    try:
        with bag_player.SpinThread(node):
            end = time.monotonic() + START_TIMEOUT
            while node.count_subscribers("/fix") == 0 or node.count_publishers("track_id") == 0:
                assert proc.poll() is None, proc.communicate()[0]
                assert time.monotonic() < end, "the node did not come up"
                time.sleep(0.1)
            time.sleep(0.5)
            # 5x real time (12.5 fixes/s): at 20x one clean-clone run took fewer than all the
            # fixes within 30 s (the network filter costs ms per fix; depth-10 fix queue)
            assert bag_player.play(node, bag, rate=5.0) == N_FIXES

            def fixes_done() -> bool:
                msgs = list(diag.messages)
                return bool(msgs) and diagnostics_values(msgs[-1]).get("fix_messages") == str(
                    N_FIXES
                )

            end = time.monotonic() + 30.0
            while not fixes_done():
                assert time.monotonic() < end, "the node did not take every fix"
                time.sleep(0.1)
            n = len(seen.messages)
            end = time.monotonic() + 3.0  # the 1 Hz repetition keeps coming
            while len(seen.messages) == n and time.monotonic() < end:
                time.sleep(0.05)
            assert len(seen.messages) > n
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20)
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    assert proc.returncode == 0, out
    ids = [m.data for m in seen.messages]
    changes = [t for i, t in enumerate(ids) if i == 0 or ids[i - 1] != t]
    assert changes == offline == expected[:4]
    values = diagnostics_values(diag.messages[-1])
    assert values["track"] == offline[-1]
    assert int(values["hypotheses"]) >= 1
    assert 0.0 < float(values["track_probability"]) <= 1.0
    assert values["fix_used"] == str(N_FIXES)
    assert "network mode: the track from GNSS fixes" in out
    assert "odom, pose, track_distance are not published on a network" in out


def _network_driver(context: Any, path: Path, **params: Any) -> tuple[Any, Any, list, list]:
    """A network-mode node, a test node with a fix publisher and track_id / diagnostics
    recorders, one executor."""
    node = LocalizerNode(
        context=context,
        parameter_overrides=[
            Parameter(k, value=v)
            for k, v in {"track_file": str(path), "diagnostics_period": 0.1, **params}.items()
        ],
    )
    test = rclpy.create_node("network_test_driver", context=context)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(node)
    ex.add_node(test)
    ids: list[str] = []
    diag: list[DiagnosticArray] = []
    pub = test.create_publisher(NavSatFix, "fix", 10)
    test.create_subscription(String, "track_id", lambda m: ids.append(m.data), 10)
    test.create_subscription(DiagnosticArray, "/diagnostics", diag.append, 10)
    return node, test, ex, pub, ids, diag


def _spin_until(ex: Any, cond: Callable[[], bool], what: str) -> None:
    end = time.monotonic() + TIMEOUT
    while not cond():
        assert time.monotonic() < end, f"timed out waiting for {what}"
        ex.spin_once(timeout_sec=0.01)


@pytest.mark.parametrize("initial", [None, "crossover", "branch"])
def test_network_mode_starts_on_initial_track(context: Any, tmp_path: Path, initial) -> None:
    """A fix without a position (NO_FIX) only predicts: the best track is then the prior's,
    so initial_track decides it; without it the prior is uniform over the network's cells
    (the longest track wins)."""
    from rail_localization.network.simulate import demo_network_geojson

    path = tmp_path / "net.geojson"
    path.write_text(json.dumps(demo_network_geojson()))
    extra = {} if initial is None else {"initial_track": initial, "initial_track_distance": 20.0}
    node, test, ex, pub, ids, diag = _network_driver(context, path, **extra)
    try:
        assert not hasattr(node, "pipeline") and node.network is not None
        assert test.count_publishers("odom") == 0  # no encoder pose on a network
        _spin_until(ex, lambda: pub.get_subscription_count() > 0, "discovery")
        _spin_until(ex, lambda: bool(diag), "diagnostics")
        assert diagnostics_values(diag[-1])["track"] == "none"
        msg = NavSatFix()
        msg.status.status = -1  # NO_FIX: no position
        msg.latitude = msg.longitude = math.nan
        msg.header.stamp = _time(1_750_000_000_000_000_000)
        pub.publish(msg)
        _spin_until(ex, lambda: bool(ids), "track_id")
        longest = max(node.network.tracks, key=lambda t: t.length).id
        assert ids[0] == (initial or longest)
        n = len(diag)
        _spin_until(ex, lambda: len(diag) > n + 1, "diagnostics after the fix")
        values = diagnostics_values(diag[-1])
        assert values["track"] == ids[0]
        assert values["fix_without_position"] == "1"
        p = float(values["track_probability"])
        if initial is not None:
            assert p > 0.95  # 99 % of the prior on it, a 0.4 s prediction step later
    finally:
        ex.shutdown(timeout_sec=1.0)
        node.destroy_node()
        test.destroy_node()


def test_network_mode_drives_any_network_estimator(
    context: Any, tmp_path: Path, monkeypatch
) -> None:
    """The seam for an encoder-based network core: `make_network_estimator` is the one
    place the node gets its estimator from, and the node uses only the `NetworkEstimator`
    protocol (describe, start_on, on_fix). A recording stand-in gets the prior, each fix's
    stamp, WGS84 position, horizontal sigma (from the covariance) and status; its estimate
    is what track_id and /diagnostics say."""
    from rail_localization.network.matching import FilterEstimate
    from rail_localization.network.simulate import demo_network_geojson
    from rail_localization.nodes import localizer_network

    class Recording:
        def __init__(self) -> None:
            self.calls: list[tuple[Any, ...]] = []

        def describe(self) -> str:
            return "recording estimator"

        def start_on(self, track_id: str, s: float | None) -> None:
            self.calls.append(("start_on", track_id, s))

        def on_fix(self, stamp_ns: int, lat: float, lon: float, sigma_h: float, status: int):
            self.calls.append(("on_fix", stamp_ns, lat, lon, sigma_h, status))
            return FilterEstimate("branch", 1, 12.5, 0.75, 2)

    made: list[Recording] = []

    def make(network: Any, settings: Any) -> Recording:
        made.append(Recording())
        return made[-1]

    monkeypatch.setattr(localizer_network, "make_network_estimator", make)
    path = tmp_path / "net.geojson"
    path.write_text(json.dumps(demo_network_geojson()))
    node, test, ex, pub, ids, diag = _network_driver(
        context, path, initial_track="crossover", initial_track_distance=20.0
    )
    try:
        (est,) = made
        assert est.calls == [("start_on", "crossover", 20.0)]
        _spin_until(ex, lambda: pub.get_subscription_count() > 0, "discovery")
        msg = NavSatFix()
        msg.status.status = NavSatStatus.STATUS_FIX
        msg.latitude, msg.longitude, msg.altitude = 41.25, -8.68, 70.0
        msg.position_covariance = [4.0, 0, 0, 0, 9.0, 0, 0, 0, 16.0]
        msg.position_covariance_type = NavSatFix.COVARIANCE_TYPE_DIAGONAL_KNOWN
        msg.header.stamp = _time(1_750_000_000_000_000_000)
        pub.publish(msg)
        _spin_until(ex, lambda: bool(ids), "track_id")
        assert ids[0] == "branch"
        assert est.calls[1] == ("on_fix", 1_750_000_000_000_000_000, 41.25, -8.68, 3.0, 0)
        n = len(diag)
        _spin_until(ex, lambda: len(diag) > n + 1, "diagnostics after the fix")
        values = diagnostics_values(diag[-1])
        assert values["track"] == "branch" and values["hypotheses"] == "2"
        assert float(values["track_distance"]) == 12.5
        assert float(values["track_probability"]) == 0.75
    finally:
        ex.shutdown(timeout_sec=1.0)
        node.destroy_node()
        test.destroy_node()
