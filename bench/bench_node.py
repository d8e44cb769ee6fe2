"""Issue 19 benchmark: the live `localizer` keeps up with a JointState stream over real DDS.

Two processes answer JointState with an Odometry carrying the same stamp: the `localizer`
executable (``--ros-args --params-file``, namespace ``/node``) and a bare relay that
computes nothing (namespace ``/relay``), both on the same executor (`localizer.spin`:
rclpy's EventsExecutor driven by ``spin_once``). This process publishes and receives in one
rclpy context whose EventsExecutor (cheap: the receiver must not be what the node competes
with) runs in a thread of its own; the publisher paces itself with ``time.sleep`` only, so
the receiving thread gets the GIL at once. Each message is stamped with the wall clock (ns)
when it is published; answers are matched to the stamps sent, so a stray publisher on the
domain cannot inflate the counts (unmatched answers are counted apart).

Two latencies per message: *answered*, receive time of the answer carrying its stamp; and
*reflected*, receive time of the first answer carrying its stamp or a later one. The node
coalesces encoder messages in a backlog (`localizer_inbox`): a skipped message is never
answered, but its reading (cumulative wheel angles) is in the next answer. The reflected
latency is the one compared with the relay's (for which both are the same unless it loses
messages); the answered share is reported next to it.

A run alternates node and relay in SLICE-s slices (the order flips each slice), so that
both see the same machine load without competing with each other: on a shared 2-core
machine the load swings from one second to the next, and 4-s batches one after the other
compared luck more than executors. (`Bench.run_batch` with both prefixes sends every
message to both at once instead.) ``RUNS`` runs at 1 kHz, then one at 200 Hz (every
message answered?). Resident memory of the localizer (psutil) is sampled before its first
measured run and after its last.

CPU per message, next to the latencies: each process's user + system time over a run per
message sent to it (``node_cpu_us_per_msg``, ``node_baseline_relay_cpu_us_per_msg``: executor,
DDS and callback), and in this process the node's encoder handler against the relay's
callback on the same messages (`callback_cost`: ``node_callback_us_per_msg``,
``node_baseline_relay_callback_us_per_msg``).

Run as a script with ``--relay`` for the relay process; without it, the benchmark
(``--quick`` for the smoke run).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

WARMUP = 0.5  # s of messages before the first measured run
LEAD = 0.1  # s of messages before each measured slice (not measured)
DURATION = 4.0  # s measured per run at 1 kHz (per answerer)
SLICE = 0.25  # s: a run alternates node and relay slices of this length
DRAIN = 1.0  # s to wait for the last answers of a run
RSS_GROWTH_TOLERANCE_MB = 2.0  # allocator noise; a leak of one object per message is > 10 MB
RATIO_TARGET = 1.5  # node p99 <= 1.5 x relay p99, in every run
LATENCY_TARGET_MS = 2.0  # absolute p99 at 1 kHz (informative; the relay floor varies)
RUNS = 5
WHEEL_RADIUS = 0.1
SPEED = 1.0  # m/s
JOINTS = ["front_left_wheel_joint", "front_right_wheel_joint"]
START_TIMEOUT = 60.0  # s, a cold start on a loaded 2-core machine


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


# ---------------------------------------------------------------- the relay process


def _relay() -> None:
    """Baseline: JointState in, an Odometry with the same stamp out, nothing computed; on
    the node's executor (`localizer.spin`), stopped by SIGINT/SIGTERM."""
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    from rail_localization.nodes.localizer import spin

    rclpy.init(args=sys.argv)
    node = rclpy.create_node("bench_relay")
    pub = node.create_publisher(Odometry, "odom", 10)

    def relay(msg: Any) -> None:
        out = Odometry()
        out.header.stamp = msg.header.stamp
        out.header.frame_id = "earth"
        pub.publish(out)

    node.create_subscription(JointState, "joint_states", relay, qos_profile_sensor_data)
    try:
        spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


# ---------------------------------------------------------------- in-process cost


def callback_cost(params: Path, *, blocks: int = 20, block: int = 500) -> dict[str, float]:
    """CPU µs per JointState in this process (`time.thread_time`, median over alternating
    blocks): the `LocalizerNode`'s encoder handler (pipeline, pose, messages, publish) and
    the relay's callback (`_relay`'s: an Odometry built and published), each publishing on
    a topic no one hears. Executor and DDS transport are not in it (`cpu_us_per_msg` has
    them)."""
    import rclpy
    from builtin_interfaces.msg import Time
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState

    from rail_localization.nodes.localizer import LocalizerNode

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    argv = ["--ros-args", "--params-file", str(params), "--log-level", "warn"]
    node = LocalizerNode(argv=argv, context=ctx, cli_args=argv, namespace="/in_process")
    relay_node = rclpy.create_node("bench_relay_in_process", context=ctx)
    pub = relay_node.create_publisher(Odometry, "/in_process/relay_odom", 10)

    def relay(msg: Any) -> None:  # as `_relay`'s callback
        out = Odometry()
        out.header.stamp = msg.header.stamp
        out.header.frame_id = "earth"
        pub.publish(out)

    angle, k0 = 0.0, 1_700_000_000_000_000_000

    def messages(n: int, start: int) -> list[Any]:
        nonlocal angle
        out = []
        for k in range(start, start + n):
            angle += SPEED * 1e-3 / WHEEL_RADIUS
            ns = k0 + k * 1_000_000
            msg = JointState(name=JOINTS, position=[angle, angle * 1.00287])
            msg.header.stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
            out.append(msg)
        return out

    def cost(handler: Any, msgs: list[Any]) -> float:
        t = time.thread_time()
        for msg in msgs:
            handler(msg)
        return (time.thread_time() - t) / len(msgs) * 1e6

    try:
        warm = messages(block, 0)
        cost(node._on_joint_state, warm)
        cost(relay, warm)
        node_us, relay_us = [], []
        for b in range(blocks):
            msgs = messages(block, (b + 1) * block)
            node_us.append(cost(node._on_joint_state, msgs))
            relay_us.append(cost(relay, msgs))
    finally:
        node.destroy_node()
        relay_node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    return {
        "node_callback_us_per_msg": float(np.median(node_us)),
        "node_baseline_relay_callback_us_per_msg": float(np.median(relay_us)),
    }


# ---------------------------------------------------------------- measurement


@dataclass
class Batch:
    """What was sent to one answerer and what came back (stamps in wall-clock ns)."""

    sent: list[int] = field(default_factory=list)
    measured: set[int] = field(default_factory=set)  # the stamps measured
    received: list[tuple[int, int]] = field(default_factory=list)  # (stamp, receive time)

    def figures(self) -> dict[str, float]:
        """Over the measured stamps: answered and reflected ratios, p50/p99 of both
        latencies (ms), and answers matching no stamp sent."""
        sent = set(self.sent)
        first: dict[int, int] = {}
        stray = 0
        for stamp, rx in self.received:
            if stamp not in sent:
                stray += 1
                continue
            first.setdefault(stamp, rx)  # a duplicate answer does not count twice
        measured = np.array(sorted(self.measured), dtype=np.int64)
        answered = np.array(sorted(first), dtype=np.int64)
        rx = np.array([first[s] for s in answered.tolist()], dtype=np.int64)
        exact = np.array([first[s] - s for s in measured.tolist() if s in first], dtype=float)
        # reflected: the earliest receive time over the answers stamped at or after s
        reflected = np.array([], dtype=float)
        if answered.size:
            earliest = np.minimum.accumulate(rx[::-1])[::-1]
            k = np.searchsorted(answered, measured, side="left")
            ok = k < answered.size
            reflected = (earliest[k[ok]] - measured[ok]).astype(float)
        n = max(int(measured.size), 1)

        def pct(x: np.ndarray, q: float) -> float:
            return float(np.percentile(x * 1e-6, q)) if x.size else math.nan

        return {
            "processed_ratio": exact.size / n,
            "reflected_ratio": reflected.size / n,
            "latency_p50_ms": pct(reflected, 50),
            "latency_p99_ms": pct(reflected, 99),
            "answered_latency_p50_ms": pct(exact, 50),
            "answered_latency_p99_ms": pct(exact, 99),
            "stray": float(stray),
        }


class Bench:
    """Publishers and receivers for both answerers, one context, an executor thread."""

    def __init__(self, prefixes: tuple[str, ...]) -> None:
        import rclpy
        from nav_msgs.msg import Odometry
        from rclpy.experimental import EventsExecutor
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import JointState

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node("bench_node_driver", context=self.ctx)
        self.executor = EventsExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.pubs = {
            p: self.node.create_publisher(JointState, f"{p}/joint_states", qos_profile_sensor_data)
            for p in prefixes
        }
        self.batches: dict[str, Batch] | None = None
        for p in prefixes:
            self.node.create_subscription(
                Odometry, f"{p}/odom", lambda m, p=p: self._on_odom(p, m), 1000
            )
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()
        self.msg = JointState(name=JOINTS, position=[0.0, 0.0])
        self.angle = 0.0

    def _spin(self) -> None:
        while not self._stop.is_set() and self.ctx.ok():
            self.executor.spin_once(timeout_sec=0.1)

    def _on_odom(self, prefix: str, msg: Any) -> None:
        rx = time.time_ns()
        batches = self.batches
        if batches is not None:
            batches[prefix].received.append(
                (msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec, rx)
            )

    def ready(self, prefix: str) -> bool:
        """Both directions discovered for ``prefix``."""
        return (
            self.pubs[prefix].get_subscription_count() > 0
            and self.node.count_publishers(f"{prefix}/odom") > 0
        )

    def run_batch(
        self, prefixes: tuple[str, ...], rate: float, duration: float, lead: float = LEAD
    ) -> dict[str, Batch]:
        """Publish each message on every prefix at ``rate`` Hz (the order flips with each
        message): ``lead`` s, then ``duration`` s measured; wait up to DRAIN s for the
        answers. One Batch per prefix."""
        from builtin_interfaces.msg import Time

        batches = {p: Batch() for p in prefixes}
        self.batches = batches
        msg = self.msg
        period = 1.0 / rate
        n_lead, n = int(lead * rate), int(duration * rate)
        t_start = time.perf_counter()
        for k in range(n_lead + n):
            left = t_start + k * period - time.perf_counter()
            if left > 0:
                time.sleep(left)  # releases the GIL: the receiving thread is never kept waiting
            self.angle += SPEED * period / WHEEL_RADIUS
            msg.position = [self.angle, self.angle * 1.00287]
            for p in prefixes if k % 2 == 0 else prefixes[::-1]:
                now = time.time_ns()
                msg.header.stamp = Time(sec=now // 1_000_000_000, nanosec=now % 1_000_000_000)
                batches[p].sent.append(now)
                if k >= n_lead:
                    batches[p].measured.add(now)
                self.pubs[p].publish(msg)
        end = time.monotonic() + DRAIN
        while time.monotonic() < end and not all(
            any(s >= b.sent[-1] for s, _ in b.received[-50:]) for b in batches.values()
        ):
            time.sleep(0.01)
        time.sleep(0.02)  # answers still on their way for stamps before the last
        self.batches = None
        return batches

    def run_slices(
        self, prefixes: tuple[str, ...], rate: float, slices: int, duration: float
    ) -> dict[str, Batch]:
        """``slices`` slices of ``duration`` s per prefix, one prefix at a time, alternating
        (the order flips each slice); one merged Batch per prefix."""
        out = {p: Batch() for p in prefixes}
        for k in range(slices):
            for p in prefixes if k % 2 == 0 else prefixes[::-1]:
                b = self.run_batch((p,), rate, duration)[p]
                out[p].sent += b.sent
                out[p].measured |= b.measured
                out[p].received += b.received
        return out

    def close(self) -> None:
        import rclpy

        self._stop.set()
        self._thread.join(timeout=5.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def _start(cmd: list[str]) -> subprocess.Popen[str]:
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.send_signal(2)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    if proc.stderr:
        proc.stderr.close()


def run(*, quick: bool = False) -> dict[str, float]:
    """Localizer against the bare relay in alternating slices: RUNS runs at 1 kHz (DURATION
    s measured per answerer) and one at 200 Hz (3 s); quick: one run at 200 Hz (1 s)."""
    import psutil

    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if "ROS_DOMAIN_ID" not in os.environ:
        from rail_localization.isolation import claim_ros_domain

        claim_ros_domain()
    runs, rate, duration = (1, 200.0, 1.0) if quick else (RUNS, 1000.0, DURATION)
    slow_rate, slow_duration = 200.0, (1.0 if quick else 3.0)
    exe = Path(sys.executable).parent / "localizer"
    with tempfile.TemporaryDirectory() as tmp:
        params = _inputs(Path(tmp))
        procs = {
            "/relay": _start(
                [sys.executable, __file__, "--relay", "--ros-args", "-r", "__ns:=/relay"]
            ),
            "/node": _start(
                [str(exe), "--ros-args", "--params-file", str(params), "-r", "__ns:=/node"]
            ),
        }
        bench = Bench(tuple(procs))
        try:
            end = time.monotonic() + START_TIMEOUT
            while not all(bench.ready(p) for p in procs):
                for p, proc in procs.items():
                    if proc.poll() is not None:
                        err = proc.stderr.read() if proc.stderr else ""
                        raise RuntimeError(f"{p} did not come up: {err.strip()[-500:]}")
                if time.monotonic() > end:
                    raise RuntimeError("the relay or the localizer was not discovered")
                time.sleep(0.05)
            time.sleep(0.5)  # the odom subscriptions match in both directions
            node_proc = psutil.Process(procs["/node"].pid)
            both = ("/node", "/relay")
            bench.run_batch(both, rate, WARMUP)  # the allocator settles first
            rss_start = node_proc.memory_info().rss / 2**20
            relay_runs: list[dict[str, float]] = []
            node_runs: list[dict[str, float]] = []
            procs_ps = {"/node": node_proc, "/relay": psutil.Process(procs["/relay"].pid)}
            for k in range(runs):
                order = both if k % 2 == 0 else both[::-1]
                cpu0 = {p: sum(ps.cpu_times()[:2]) for p, ps in procs_ps.items()}
                batches = bench.run_slices(order, rate, round(duration / SLICE), SLICE)
                figures = {p: batches[p].figures() for p in both}
                for p, ps in procs_ps.items():  # user + system s of the process, per message
                    spent = sum(ps.cpu_times()[:2]) - cpu0[p]
                    figures[p]["cpu_us_per_msg"] = spent / max(len(batches[p].sent), 1) * 1e6
                node_runs.append(figures["/node"])
                relay_runs.append(figures["/relay"])
            slow = bench.run_slices(both, slow_rate, round(slow_duration / SLICE), SLICE)
            slow_node, slow_relay = slow["/node"].figures(), slow["/relay"].figures()
            rss_end = node_proc.memory_info().rss / 2**20
        finally:
            bench.close()
            for proc in procs.values():
                _stop(proc)
        in_process = callback_cost(params, blocks=4 if quick else 20)

    def stat(rows: list[dict[str, float]], key: str, how: Any) -> float:
        return float(how([r[key] for r in rows]))

    ratios = [
        n["latency_p99_ms"] / r["latency_p99_ms"]
        for n, r in zip(node_runs, relay_runs, strict=True)
    ]
    within = sum(q <= RATIO_TARGET for q in ratios)
    out: dict[str, float] = {
        "node_rate_hz": rate,
        "node_runs": float(runs),
        "node_latency_p50_ms": stat(node_runs, "latency_p50_ms", np.median),
        "node_latency_p99_ms": stat(node_runs, "latency_p99_ms", np.median),
        "node_latency_p99_max_ms": stat(node_runs, "latency_p99_ms", np.max),
        "node_processed_ratio": stat(node_runs, "processed_ratio", np.min),
        "node_baseline_relay_latency_p50_ms": stat(relay_runs, "latency_p50_ms", np.median),
        "node_baseline_relay_latency_p99_ms": stat(relay_runs, "latency_p99_ms", np.median),
        "node_baseline_relay_latency_p99_max_ms": stat(relay_runs, "latency_p99_ms", np.max),
        "node_baseline_relay_processed_ratio": stat(relay_runs, "processed_ratio", np.min),
        "node_reflected_ratio": stat(node_runs, "reflected_ratio", np.min),
        "node_answered_latency_p99_ms": stat(node_runs, "answered_latency_p99_ms", np.median),
        "node_baseline_relay_answered_latency_p99_ms": stat(
            relay_runs, "answered_latency_p99_ms", np.median
        ),
        "node_latency_p99_vs_relay_ratio": float(max(ratios)),
        "node_latency_p99_vs_relay_ratio_median": float(np.median(ratios)),
        "node_runs_within_1p5x_relay": float(within),
        "node_stray_answers": stat(node_runs + relay_runs, "stray", np.sum),
        "node_200hz_processed_ratio": slow_node["processed_ratio"],
        "node_200hz_latency_p99_ms": slow_node["latency_p99_ms"],
        "node_baseline_relay_200hz_latency_p99_ms": slow_relay["latency_p99_ms"],
        # the machine's load while measuring: 2 cores shared with other work skew both
        "node_load_average_1min": os.getloadavg()[0],
        # CPU per message: whole process (executor, DDS, callback) and the callback alone
        "node_cpu_us_per_msg": stat(node_runs, "cpu_us_per_msg", np.median),
        "node_baseline_relay_cpu_us_per_msg": stat(relay_runs, "cpu_us_per_msg", np.median),
        **in_process,
        "node_rss_start_mb": rss_start,
        "node_rss_end_mb": rss_end,
    }
    for k, (n, r) in enumerate(zip(node_runs, relay_runs, strict=True)):
        out[f"node_run{k}_latency_p99_ms"] = n["latency_p99_ms"]
        out[f"node_run{k}_baseline_relay_latency_p99_ms"] = r["latency_p99_ms"]
        out[f"node_run{k}_processed_ratio"] = n["processed_ratio"]
    out["node_latency_p99_within_1p5x_relay_met"] = float(within == runs)
    out["node_all_answered_200hz_met"] = float(slow_node["processed_ratio"] >= 1.0)
    out["node_latency_p99_under_2ms_met"] = float(
        out["node_latency_p99_max_ms"] < LATENCY_TARGET_MS
    )
    out["node_rss_no_growth_met"] = float(rss_end - rss_start <= RSS_GROWTH_TOLERANCE_MB)
    return out


if __name__ == "__main__":
    if len(sys.argv) >= 2 and sys.argv[1] == "--relay":
        _relay()
    else:
        import json

        print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
