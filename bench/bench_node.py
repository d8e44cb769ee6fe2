"""Issue 6 benchmark: the live `localizer` under a 1 kHz JointState stream over real DDS.

The localizer runs as a subprocess (``.venv/bin/localizer --ros-args --params-file``);
another process publishes JointState at the rate, stamped with the wall clock at publish;
this process receives ``odom`` and takes the latency as receive time − the stamp that
``odom`` carries. The baseline is a bare rclpy relay (JointState in, an Odometry with the
same stamp out) measured the same way in the same run: the DDS + rclpy floor.
Resident memory of the localizer (psutil) is sampled when the measured window starts
and after it ends.

Run as a script with ``--publish RATE DURATION`` or ``--relay`` for the helper processes.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

WARMUP = 0.5  # s of messages before the measured window
RSS_GROWTH_TOLERANCE_MB = 2.0  # allocator noise; a leak of one object per message is > 10 MB
LATENCY_TARGET_MS = 2.0
WHEEL_RADIUS = 0.1
JOINTS = ["front_left_wheel_joint", "front_right_wheel_joint"]


def _inputs(d: Path) -> Path:
    """A 2 km circle (radius 500 m) in the local ENU plane and the params file; returns it."""
    from rail_localization.geodesy import enu_basis, lla_to_ecef
    from rail_localization.track import write_track

    origin = lla_to_ecef(48.1, 11.5, 520.0)
    radius, gauge = 500.0, 1.435

    def circle(r: float) -> np.ndarray:
        theta = np.arange(0.0, 2000.0 / radius, 2.0 / radius)
        enu = np.column_stack([r * np.sin(theta), radius - r * np.cos(theta), 0.0 * theta])
        return origin + enu @ enu_basis(origin)

    track = d / "bench_track.yaml"
    write_track(track, left=circle(radius), right=circle(radius + gauge))
    params = d / "bench_line.yaml"
    params.write_text(
        "/**:\n  ros__parameters:\n"
        f"    track_file: {track}\n    wheel_radius: {WHEEL_RADIUS}\n"
        "    encoder_input: joint_state\n    wheelbase: 1.0\n    initial_track_distance: 5.0\n"
    )
    return params


# ---------------------------------------------------------------- helper processes


def _publish(rate: float, duration: float) -> None:
    """After "go" on stdin, publish JointState at ``rate`` Hz: WARMUP s, then ``duration`` s;
    print the window's start (wall-clock ns) and its message count."""
    import rclpy
    from builtin_interfaces.msg import Time
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = rclpy.create_node("bench_joint_state_publisher")
    pub = node.create_publisher(JointState, "joint_states", qos_profile_sensor_data)
    end = time.monotonic() + 60.0
    while pub.get_subscription_count() == 0 and time.monotonic() < end:
        time.sleep(0.01)
    sys.stdin.readline()  # the receiver says go once it is matched
    speed = 1.0  # m/s
    period = 1.0 / rate
    n_warm, n = int(WARMUP * rate), int(duration * rate)
    msg = JointState(name=JOINTS, position=[0.0, 0.0])
    t_start = time.perf_counter()
    window_start_ns = 0
    for k in range(n_warm + n):
        target = t_start + k * period
        while (left := target - time.perf_counter()) > 0:
            if left > 0.0003:
                time.sleep(left - 0.0002)
        angle = speed * k * period / WHEEL_RADIUS
        msg.position = [angle, angle * 1.00287]
        now = time.time_ns()
        if k == n_warm:
            window_start_ns = now
        msg.header.stamp = Time(sec=now // 1_000_000_000, nanosec=now % 1_000_000_000)
        pub.publish(msg)
    time.sleep(0.2)  # let the last samples leave before the publisher goes
    print(f"{window_start_ns} {n}", flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def _relay() -> None:
    """Baseline: JointState in, an Odometry with the same stamp out, nothing computed."""
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = rclpy.create_node("bench_relay")
    pub = node.create_publisher(Odometry, "odom", 10)

    def relay(msg: Any) -> None:
        out = Odometry()
        out.header.stamp = msg.header.stamp
        out.header.frame_id = "earth"
        pub.publish(out)

    node.create_subscription(JointState, "joint_states", relay, qos_profile_sensor_data)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


# ---------------------------------------------------------------- measurement


def _measure(cmd: list[str], rate: float, duration: float) -> dict[str, float]:
    import psutil
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor

    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    # started together: the publisher waits for the node's subscription (saves a cold start)
    publisher = subprocess.Popen(
        [sys.executable, __file__, "--publish", str(rate), str(duration)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("bench_odom_receiver", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    stamps: list[int] = []
    received: list[int] = []

    def on_odom(msg: Any) -> None:
        received.append(time.time_ns())
        stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)

    node.create_subscription(Odometry, "odom", on_odom, 1000)
    try:
        end = time.monotonic() + 60.0
        while node.count_publishers("odom") == 0 or node.count_subscribers("joint_states") == 0:
            if time.monotonic() > end or proc.poll() is not None:
                raise RuntimeError(f"{cmd[0]} did not come up: {proc.stderr.read()}")
            executor.spin_once(timeout_sec=0.05)
        rss_proc = psutil.Process(proc.pid)
        go = time.monotonic() + 0.3  # the odom subscription matches in both directions
        while time.monotonic() < go:
            executor.spin_once(timeout_sec=0.01)
        publisher.stdin.write("go\n")
        publisher.stdin.flush()
        rss_start = math.nan
        while publisher.poll() is None:
            executor.spin_once(timeout_sec=0.01)
            if math.isnan(rss_start) and len(stamps) >= int(WARMUP * rate * 0.8):
                rss_start = rss_proc.memory_info().rss / 2**20
        window_ns, n_sent = (int(x) for x in publisher.stdout.read().split())
        drain = time.monotonic() + 1.0
        while time.monotonic() < drain and sum(t >= window_ns for t in stamps[-n_sent:]) < n_sent:
            executor.spin_once(timeout_sec=0.01)
        rss_end = rss_proc.memory_info().rss / 2**20
    finally:
        if publisher.poll() is None:
            publisher.kill()
            publisher.wait()
        proc.send_signal(2)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    st = np.array(stamps, dtype=np.int64)
    rx = np.array(received, dtype=np.int64)
    window = st >= window_ns
    latency_ms = (rx[window] - st[window]) * 1e-6
    return {
        "processed_ratio": float(np.count_nonzero(window)) / n_sent,
        "latency_p50_ms": float(np.percentile(latency_ms, 50)) if latency_ms.size else math.nan,
        "latency_p99_ms": float(np.percentile(latency_ms, 99)) if latency_ms.size else math.nan,
        "rss_start_mb": rss_start,
        "rss_end_mb": rss_end,
    }


def run(*, quick: bool = False) -> dict[str, float]:
    """Localizer at 1 kHz for 10 s (quick: 200 Hz for 1 s) against the bare relay baseline."""
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if "ROS_DOMAIN_ID" not in os.environ:
        from rail_localization.isolation import claim_ros_domain

        claim_ros_domain()
    rate, duration = (200.0, 1.0) if quick else (1000.0, 10.0)
    exe = Path(sys.executable).parent / "localizer"
    with tempfile.TemporaryDirectory() as tmp:
        params = _inputs(Path(tmp))
        base = _measure([sys.executable, __file__, "--relay"], rate, duration)
        node = _measure([str(exe), "--ros-args", "--params-file", str(params)], rate, duration)
    out = {f"node_{k}": v for k, v in node.items()}
    out.update({f"node_baseline_relay_{k}": base[k] for k in ("processed_ratio",
                                                              "latency_p50_ms",
                                                              "latency_p99_ms")})
    out["node_rate_hz"] = rate
    out["node_latency_p99_vs_relay_ratio"] = node["latency_p99_ms"] / base["latency_p99_ms"]
    out["node_all_processed_met"] = float(node["processed_ratio"] >= 1.0)
    out["node_latency_p99_under_2ms_met"] = float(node["latency_p99_ms"] < LATENCY_TARGET_MS)
    out["node_rss_no_growth_met"] = float(
        node["rss_end_mb"] - node["rss_start_mb"] <= RSS_GROWTH_TOLERANCE_MB)
    return out


if __name__ == "__main__":
    if len(sys.argv) >= 4 and sys.argv[1] == "--publish":
        _publish(float(sys.argv[2]), float(sys.argv[3]))
    elif len(sys.argv) >= 2 and sys.argv[1] == "--relay":
        _relay()
    else:
        import json

        print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
