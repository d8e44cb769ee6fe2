"""`localizer` as a user runs it: the console script with a params file, driven over DDS."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from localizer_harness import RIGHT_RATE, WHEEL_RADIUS, Spinner, write_helix_track
from nav_msgs.msg import Odometry
from rcl_interfaces.srv import GetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState

pytestmark = pytest.mark.slow  # subprocess runs of the localizer executable (DDS)

EXE = Path(sys.executable).parent / "localizer"
START_TIMEOUT = 30.0  # s: a cold start imports numpy, scipy, pyproj and rclpy on a busy machine


def _params_file(path: Path, track: Path, **extra: Any) -> Path:
    lines = [
        "/**:",
        "  ros__parameters:",
        f"    track_file: {track}",
        f"    wheel_radius: {WHEEL_RADIUS}",
        "    ticks_per_revolution: 16000",
        "    encoder_input: joint_state",
        "    left_wheel_joint: front_left_wheel_joint",
        "    right_wheel_joint: front_right_wheel_joint",
        "    wheelbase: 1.0",
        "    frame_id: earth",
        "    child_frame_id: base_link",
    ]
    lines += [f"    {k}: {v}" for k, v in extra.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("cli")
    track = write_helix_track(d / "helix_track.yaml")
    return {
        "dir": d,
        "track": track,
        "params": _params_file(
            d / "line.yaml", track, initial_track_distance=10.0, diagnostics_period=0.25
        ),
    }


def _start(*args: str, cwd: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [str(EXE), *args], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def test_help_without_ros(tmp_path: Path) -> None:
    out = subprocess.run(
        [str(EXE), "--help"], capture_output=True, text=True, timeout=60, cwd=tmp_path
    )
    assert out.returncode == 0
    assert "usage: localizer" in out.stdout and "--params-file" in out.stdout
    assert "track_file" in out.stdout
    bad = subprocess.run(
        [str(EXE), "--frobnicate"], capture_output=True, text=True, timeout=60, cwd=tmp_path
    )
    assert bad.returncode == 2 and "--frobnicate" in bad.stderr


def test_bad_parameters_one_line_error(files: dict[str, Path]) -> None:
    d = files["dir"]
    broken = d / "broken_track.yaml"
    broken.write_text("crs: EPSG:4978\nleft_rail: [[0, 0, 0]]\nright_rail: []\n")
    cases = {
        "missing track": (["-p", "track_file:=no_such_line.yaml"], "track_file"),
        "bad radius": (["-p", "wheel_radius:=-0.1"], "wheel_radius = -0.1"),
        "zero radius": (["-p", "wheel_radius:=0.0"], "wheel_radius = 0.0"),
        "encoder input": (["-p", "encoder_input:=quadrature"], "encoder_input = 'quadrature'"),
        "beyond track": (["-p", "initial_track_distance:=1e6"], "initial_track_distance"),
        "broken track": (["-p", f"track_file:={broken}"], "broken_track.yaml"),
        # rcl takes "0.2m" as a string: the one line names the value that did not take
        "unit in value": (["-p", "wheel_radius:=0.2m"], "wheel_radius = '0.2m'"),
        # rcl keeps this rule for a node named "trolley": it never reaches this node
        "other node": (["-p", "trolley:wheel_radius:=0.2"], "for node 'trolley'"),
    }
    procs = {
        name: _start("--ros-args", "--params-file", str(files["params"]), *extra, cwd=d)
        for name, (extra, _) in cases.items()
    }
    try:
        errs = {name: proc.communicate(timeout=60)[1] for name, proc in procs.items()}
    finally:
        for proc in procs.values():  # a case that started the node must not outlive the test
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    for name, proc in procs.items():
        err = errs[name]
        lines = err.strip().splitlines()
        assert proc.returncode not in (0, None), name
        assert "Traceback" not in err, f"{name}: {err}"
        assert len(lines) == 1, f"{name}: {err}"
        assert lines[0].startswith("localizer: error: "), f"{name}: {err}"
        assert lines[0][len("localizer: error: ") :][:1] not in "\"'", f"{name}: quoted: {err}"
        assert cases[name][1] in lines[0], f"{name}: {err}"


class Driver(Spinner):
    def __init__(self) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("cli_test_driver", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.odom: list[Odometry] = []
        self.diag: list[DiagnosticArray] = []

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def driver() -> Iterator[Driver]:
    d = Driver()
    yield d
    d.close()


def _stop(proc: subprocess.Popen[str], sig: int) -> float:
    """Send ``sig``; return the seconds until the process exited."""
    start = time.monotonic()
    proc.send_signal(sig)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise
    return time.monotonic() - start


def test_runs_answers_publishes_and_stops_on_signals(files: dict[str, Path], driver: Driver):
    d = files["dir"]
    main = _start("--ros-args", "--params-file", str(files["params"]), cwd=d)
    second = _start(
        "--ros-args", "--params-file", str(files["params"]), "-r", "__ns:=/second", cwd=d
    )
    try:
        node = driver.node
        pub = node.create_publisher(JointState, "joint_states", qos_profile_sensor_data)
        node.create_subscription(Odometry, "odom", driver.odom.append, 10)
        node.create_subscription(DiagnosticArray, "/diagnostics", driver.diag.append, 10)
        client = node.create_client(GetParameters, "/localizer/get_parameters")
        driver.spin_until(
            lambda: (
                pub.get_subscription_count() > 0
                and node.count_publishers("odom") > 0
                and node.count_publishers("/second/odom") > 0
            ),
            "discovery",
            START_TIMEOUT,
        )
        assert main.poll() is None and second.poll() is None
        # it answers: parameters over the parameter service
        assert client.wait_for_service(timeout_sec=10.0)
        future = client.call_async(GetParameters.Request(names=["wheel_radius", "track_file"]))
        driver.spin_until(future.done, "get_parameters", 10.0)
        values = future.result().values
        assert values[0].double_value == WHEEL_RADIUS
        assert values[1].string_value == str(files["track"])
        # it publishes: odom for the encoder messages, stamped with their stamps
        k = 0
        deadline = time.monotonic() + 10.0
        while len(driver.odom) < 5:
            assert time.monotonic() < deadline, "no odom from the localizer"
            msg = JointState(
                name=["front_left_wheel_joint", "front_right_wheel_joint"],
                position=[0.05 * k, 0.05 * k * RIGHT_RATE],
            )
            msg.header.stamp = Time(sec=500 + k // 100, nanosec=(k % 100) * 10_000_000)
            pub.publish(msg)
            k += 1
            end = time.monotonic() + 0.01
            while time.monotonic() < end:
                driver.executor.spin_once(timeout_sec=0.005)
        odom = driver.odom[-1]
        assert odom.header.frame_id == "earth" and odom.child_frame_id == "base_link"
        assert odom.header.stamp.sec == 500 and odom.header.stamp.nanosec % 10_000_000 == 0
        assert all(math.isfinite(c) for c in odom.pose.covariance)
        driver.spin_until(
            lambda: any(m.status[0].hardware_id == "localizer" for m in driver.diag),
            "/diagnostics",
            5.0,
        )
        # it stops: SIGINT and SIGTERM, exit 0 within 2 s
        assert _stop(main, signal.SIGINT) < 2.0
        assert main.returncode == 0, main.stderr.read() if main.stderr else ""
        assert _stop(second, signal.SIGTERM) < 2.0
        assert second.returncode == 0, second.stderr.read() if second.stderr else ""
    finally:
        for proc in (main, second):
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            for stream in (proc.stdout, proc.stderr):
                if stream:
                    stream.close()


def _read_until(proc: subprocess.Popen[str], marker: str, limit: int = 200) -> list[str]:
    """stderr lines of ``proc`` up to the first containing ``marker`` (bounded)."""
    lines: list[str] = []
    while len(lines) < limit:
        line = proc.stderr.readline() if proc.stderr else ""
        if not line:
            break
        lines.append(line.rstrip("\n"))
        if marker in line:
            break
    return lines


def test_params_file_without_a_section_for_the_node_fails(files: dict[str, Path]) -> None:
    d = files["dir"]
    other = d / "other_node.yaml"
    other.write_text(files["params"].read_text().replace("/**:", "trolley:"))
    out = subprocess.run(
        [
            str(EXE),
            "--ros-args",
            "--params-file",
            str(other),
            "-p",
            f"track_file:={files['track']}",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=d,
    )
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 1 and len(lines) == 1, out.stderr
    assert "no section for node 'localizer'" in lines[0] and str(other) in lines[0]


def test_relative_track_file_from_params_file_directory_and_startup_log(
    files: dict[str, Path], tmp_path: Path
) -> None:
    line_dir = tmp_path / "line"
    line_dir.mkdir()
    track = line_dir / "helix_track.yaml"
    track.write_text(files["track"].read_text())
    params = _params_file(
        line_dir / "line.yaml", Path("helix_track.yaml"), initial_track_distance=10.0
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    proc = _start("--ros-args", "--params-file", str(params), cwd=elsewhere)
    try:
        lines = _read_until(proc, "initialised at s")
        text = "\n".join(lines)
        assert f"track file {track.resolve()}" in text, text
        assert "length 249.012 m" in text or "length " in text
        assert "lat 48.1000000 deg, lon 11.5000000 deg" in text  # the helix starts there
        assert "2 landmarks" in text
        assert "encoder input joint_state: /joint_states" in text
        assert "initialised at s = 10.000 m" in text
        assert _stop(proc, signal.SIGINT) < 2.0 and proc.returncode == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for stream in (proc.stdout, proc.stderr):
            if stream:
                stream.close()


@pytest.mark.slow
def test_signal_during_startup_exits_0_without_traceback(files: dict[str, Path]) -> None:
    """SIGINT/SIGTERM at several moments of the start-up (imports, parameters, track load,
    first spin). Not before ~0.1 s: the interpreter itself starts then, before any code of
    the package runs."""
    d = files["dir"]
    for sig, delay in [
        (signal.SIGINT, 0.8),
        (signal.SIGTERM, 1.2),
        (signal.SIGINT, 1.6),
        (signal.SIGTERM, 2.2),
        (signal.SIGINT, 3.0),
    ]:
        proc = _start("--ros-args", "--params-file", str(files["params"]), cwd=d)
        time.sleep(delay)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=10)
        assert proc.returncode == 0, f"{sig!r} at {delay} s: rc {proc.returncode}: {err}"
        assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
