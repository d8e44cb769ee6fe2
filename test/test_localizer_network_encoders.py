"""The `localizer` node on a 3-D track network with encoders (issue 14), in-process.

A short simulated run through a junction (`network.sim_run.simulate_network`, written with
`sim_cli.write_outputs`): the trolley starts on ``approach``, runs onto ``branch``, stops
and comes back onto ``approach``. Its bag (JointStates, landmark detections, fixes) is
replayed to a `LocalizerNode` on real DDS, message by message (each one handled before the
next is sent, at most REPLAY_RATE × real time), and the same messages, in the same order,
are fed to a `NetworkPipeline` through `adapter` as the reference.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, PoseStamped
from localizer_harness import Spinner
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import JointState, NavSatFix
from std_msgs.msg import Float64, String

from rail_localization import adapter, inputs, stamps
from rail_localization.network import load_network, sim_cli
from rail_localization.network.generate import junction
from rail_localization.network.pipeline import NetworkPipeline
from rail_localization.network.sim_run import NetworkRun, simulate_network
from rail_localization.network.tracker import TrackerConfig
from rail_localization.nodes.localizer import LocalizerNode
from rail_localization.params import settings_from_values
from rail_localization.ros_conversions import diagnostics_values
from rail_localization.simulation import SimulationConfig

REPLAY_RATE = 5.0  # × real time at most (the machine's cores are shared)
TIMEOUT = 10.0  # s, any single wait
SWITCH_TOLERANCE = 0.5  # s, track_id change against the truth's
DECIDE_WITHIN = 15.0  # m after the toe: the facing turnout's leg decided (issue 15's D)
SPEED = 2.0  # m/s of the simulated run
UNDECIDED_SLACK = 0.05  # m, a step's excess over the true travel while the legs are undecided
JUMP_SLACK = 0.02  # m: a joint jump would be decimetres; the branch stage's re-weighting in
# the metres after a turnout's decision moves s by about 1 cm (measured 10.6 mm at 5.3 m)
TOPICS = {"/joint_states": JointState, "/landmarks": PointStamped, "/fix": NavSatFix}
INITIAL = ("initial_track", "initial_track_distance")
COUNTER = {
    "/joint_states": "encoder_messages",
    "/landmarks": "landmark_messages",
    "/fix": "fix_messages",
}


@dataclass
class JunctionRun:
    nrun: NetworkRun
    params: dict[str, Any]
    messages: list[tuple[str, int, Any]]  # (topic, stamp ns, rclpy message), handling order


def _handling_order(bag: Path) -> list[tuple[str, int, Any]]:
    """The bag's node-input messages, each fix or detection right after the first encoder
    message stamped at or after it: the order the node handles them in (a fix ahead of the
    encoders is held until they reach its stamp), so the node never has to hold one."""
    raw: list[tuple[str, int, Any]] = []
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic in TOPICS]
        for conn, _, data in reader.messages(connections=conns):
            msg = deserialize_message(bytes(data), TOPICS[conn.topic])
            raw.append((conn.topic, stamps.of_time(msg.header.stamp), msg))
    enc = np.sort([t for topic, t, _ in raw if topic == "/joint_states"])

    def key(item: tuple[str, int, Any]) -> tuple[int, int, int]:
        topic, t, _ = item
        if topic == "/joint_states":
            return (t, 0, t)
        k = min(int(np.searchsorted(enc, t)), len(enc) - 1)
        return (int(enc[k]), 1, t)

    return sorted(raw, key=key)


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> JunctionRun:
    out = tmp_path_factory.mktemp("junction")
    net = junction(approach=60.0, main_length=60.0, branch_length=60.0)
    cfg = SimulationConfig(
        seed=3,
        start_distance=40.0,
        speed=SPEED,
        acceleration=1.0,
        initial_wait=1.0,
        stop_duration=1.0,
        final_wait=1.0,
        rate=50.0,
        slip_episodes=0,
        fix_time=0.5,  # fixes at x.5 s: none next to the joints (12.02 s, 40.0 s)
    )
    nrun = simulate_network(net, None, cfg, gnss_rate=1.0, forward_distance=45.0)
    bag, track, params = out / "bag", out / "net.yaml", out / "params.yaml"
    sim_cli.write_outputs(nrun, bag, track, params, encoder_input="joint_state")
    values = yaml.safe_load(params.read_text())["/**"]["ros__parameters"]
    values["diagnostics_period"] = 0.2
    return JunctionRun(nrun, values, _handling_order(bag))


def _reference(run: JunctionRun) -> tuple[Any, Any, dict[int, Any], set[int]]:
    """The last (sample, pose) of a `NetworkPipeline` fed ``run.messages`` via `adapter`,
    every pose by stamp (ns), and the stamps whose pose was the legs' weighted pose."""
    st = settings_from_values(run.params)
    pipe = NetworkPipeline(
        load_network(st.track_path),
        st.pipeline,
        tracker_config=TrackerConfig(max_hypotheses=st.network_max_hypotheses),
    )
    assert st.initial_track is not None and st.initial_track_distance is not None
    pipe.initialise(track=st.initial_track, s=st.initial_track_distance)
    last: tuple[Any, Any] = (None, None)
    poses: dict[int, Any] = {}
    blended: set[int] = set()
    for topic, t, msg in run.messages:
        if topic == "/joint_states":
            idx = inputs.joint_indices(list(msg.name), st.left_wheel_joint, st.right_wheel_joint)
            assert idx is not None
            sample = pipe.on_joint_state(t, msg.position[idx[0]], msg.position[idx[1]])
            if sample is not None:
                last = (sample, pipe.poses.build(sample))
                poses[sample.stamp_ns] = last[1]
                if pipe.poses.blended() is not None:
                    blended.add(sample.stamp_ns)
            continue
        if topic == "/fix":
            call = adapter.navsat(msg, t)
        else:
            call = adapter.landmark(msg, t, frame_id=st.frame_id)
        assert not isinstance(call, adapter.Rejected), call
        adapter.apply(pipe, call)
    return (*last, poses, blended)


class Replay(Spinner):
    """The node, a test node publishing the run and recording the answers, one executor."""

    timeout = TIMEOUT

    def __init__(self, context: Any, params: dict[str, Any]) -> None:
        self.node = LocalizerNode(
            context=context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()]
        )
        self.test = t = rclpy.create_node("network_encoder_driver", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(t)
        reliable = QoSProfile(depth=100)
        self.pubs = {
            "/joint_states": t.create_publisher(
                JointState, "joint_states", qos_profile_sensor_data
            ),
            "/landmarks": t.create_publisher(PointStamped, "landmarks", reliable),
            "/fix": t.create_publisher(NavSatFix, "fix", reliable),
        }
        self.handled = 0  # stamp (ns) of the last encoder message the node has handled
        self.odom: list[Odometry] = []
        self.pose: list[PoseStamped] = []
        self.s: list[float] = []
        self.track_ids: list[tuple[int, str]] = []  # (stamp handled when received, id)
        self.diag: list[DiagnosticArray] = []
        t.create_subscription(Odometry, "odom", self.odom.append, 1000)
        t.create_subscription(PoseStamped, "pose", self.pose.append, 1000)
        t.create_subscription(Float64, "track_distance", lambda m: self.s.append(m.data), 1000)
        t.create_subscription(
            String, "track_id", lambda m: self.track_ids.append((self.handled, m.data)), 100
        )
        t.create_subscription(DiagnosticArray, "/diagnostics", self.diag.append, 10)
        self.spin_until(
            lambda: (
                all(p.get_subscription_count() > 0 for p in self.pubs.values())
                and t.count_publishers("odom") > 0
                and t.count_publishers("track_id") > 0
                and t.count_publishers("/diagnostics") > 0
            ),
            "discovery",
        )
        self.spin_for(0.2)  # the reverse direction of the matches

    def play(self, messages: list[tuple[str, int, Any]]) -> None:
        """Publish each message once the previous one was handled, paced by its stamp."""
        counts = self.node.counts
        t0, wall0 = messages[0][1], time.monotonic()
        for topic, t, msg in messages:
            due = wall0 + (t - t0) * 1e-9 / REPLAY_RATE
            while time.monotonic() < due:
                self.executor.spin_once(timeout_sec=max(0.0, min(0.01, due - time.monotonic())))
            before = counts[COUNTER[topic]]
            self.pubs[topic].publish(msg)
            self.spin_until(lambda c=COUNTER[topic], b=before: counts[c] > b, f"{topic} at {t}")
            if topic == "/joint_states":
                self.handled = t
        self.spin_until(lambda: len(self.odom) >= counts["published"], "the last odom")
        # pose and track_distance are separate topics (published to a matched subscriber):
        # let them drain until neither grows for 0.3 s (bounded), so the last ones are there
        end, seen = time.monotonic() + 10.0, (-1, -1)
        while (len(self.pose), len(self.s)) != seen and time.monotonic() < end:
            seen = (len(self.pose), len(self.s))
            self.spin_for(0.3)

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.test.destroy_node()


def _after_updates(messages: list[tuple[str, int, Any]]) -> np.ndarray:
    """Stamps (ns) of the encoder messages handled first after a fix or detection."""
    out, pending = [], False
    for topic, t, _ in messages:
        if topic != "/joint_states":
            pending = True
        elif pending:
            out.append(t)
            pending = False
    return np.array(out, dtype=np.int64)


def _truth_switches(nrun: NetworkRun) -> list[tuple[int, str]]:
    """(stamp ns, track id) where the true track changes, the start included."""
    ids = np.asarray(nrun.track_ids)
    k = np.r_[0, np.flatnonzero(ids[1:] != ids[:-1]) + 1]
    return [(int(nrun.run.stamps_ns[i]), str(ids[i])) for i in k]


@pytest.mark.slow
def test_junction_run_track_id_odom_and_pipeline_agree(context: Any, run: JunctionRun) -> None:
    truth = _truth_switches(run.nrun)
    assert [tid for _, tid in truth] == ["approach", "branch", "approach"]  # the scenario
    replay = Replay(context, run.params)
    try:
        node = replay.node
        assert node.network_pose and node.network is not None
        assert hasattr(node, "pipeline") and isinstance(node.pipeline, NetworkPipeline)
        wall = time.monotonic()
        replay.play(run.messages)
        wall = time.monotonic() - wall
        n_diag = len(replay.diag)
        replay.spin_until(lambda: len(replay.diag) > n_diag + 1, "diagnostics")
        diag = diagnostics_values(replay.diag[-1])
        counts, dropped = dict(node.counts), dict(node.dropped)
    finally:
        replay.close()

    # every message handled one by one: none dropped, none coalesced, none held
    n_enc = sum(1 for m in run.messages if m[0] == "/joint_states")
    assert counts["encoder_messages"] == n_enc
    assert counts.get("encoder_coalesced", 0) == 0 and not dropped
    assert len(replay.odom) == counts["published"] >= n_enc - 1

    # track_id: approach -> branch -> approach, each change near the truth's
    changes = [replay.track_ids[0]]
    for item in replay.track_ids[1:]:
        if item[1] != changes[-1][1]:
            changes.append(item)
    assert [tid for _, tid in changes] == [tid for _, tid in truth]
    # the facing move (approach -> branch) switches when the branch is decided, within
    # DECIDE_WITHIN m of the toe; the trailing move back is certain from the topology
    facing_move, trailing_move = zip(changes[1:], truth[1:], strict=True)
    (t_node, tid), (t_true, _) = facing_move
    assert -SWITCH_TOLERANCE <= (t_node - t_true) * 1e-9 <= DECIDE_WITHIN / SPEED, (tid, t_node)
    (t_node, tid), (t_true, _) = trailing_move
    assert abs(t_node - t_true) * 1e-9 <= SWITCH_TOLERANCE, (tid, t_node, t_true)
    assert counts["track_changes"] == 2

    # odom continuous across the joints: no step beyond the true travel + JUMP_SLACK, except
    # the first step after a fix or detection (a measurement update moves s)
    index = {int(t): k for k, t in enumerate(run.nrun.run.stamps_ns)}
    truth_p = run.nrun.run.truth.positions
    xyz = [
        (o.pose.pose.position.x, o.pose.pose.position.y, o.pose.pose.position.z)
        for o in replay.odom
    ]
    p = np.array(xyz)
    t_odom = np.array([stamps.of_time(o.header.stamp) for o in replay.odom])
    k = np.array([index[int(t)] for t in t_odom])
    corrected = _after_updates(run.messages)
    free = ~np.isin(t_odom[1:], corrected)
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    moved = np.linalg.norm(np.diff(truth_p[k], axis=0), axis=1)
    excess = np.where(free, step - moved, -np.inf)
    # while the turnout's legs are undecided (from the toe to the node's track_id switch) the
    # published pose is the legs' probability-weighted pose: it moves sideways by at most
    # the legs' separation there (a few cm within metres of the toe)
    undecided = (t_odom[1:] >= facing_move[1][0]) & (t_odom[1:] <= facing_move[0][0])
    assert np.all(excess[undecided] <= UNDECIDED_SLACK), float(np.max(excess[undecided]))
    excess[undecided] = -np.inf
    worst = int(np.argmax(excess))
    assert excess[worst] <= JUMP_SLACK, (worst, step[worst], moved[worst])
    for t_switch, _ in truth[1:]:  # the joints' steps are among those checked
        j = int(np.searchsorted(t_odom, t_switch))
        assert free[j - 2 : j + 2].all(), t_switch
    err = np.linalg.norm(p - truth_p[k], axis=1)
    assert float(np.max(err)) < 0.2  # and on the right rails all along

    # every odom is the NetworkPipeline's pose at its stamp, fed the same messages: the
    # legs' weighted pose and its mixture covariance while the turnout is undecided
    sample, pose, poses, blended = _reference(run)
    assert blended, "the run should pass an undecided facing turnout"
    seen_blended = 0
    for o, pos in zip(replay.odom, p, strict=True):
        t = stamps.of_time(o.header.stamp)
        ref = poses[t]
        assert np.linalg.norm(pos - ref.position) <= 1e-6, t
        oq = o.pose.pose.orientation
        assert abs(abs(float(np.dot([oq.x, oq.y, oq.z, oq.w], ref.quaternion))) - 1.0) < 1e-9
        cov = np.asarray(o.pose.covariance).reshape(6, 6)
        assert np.allclose(cov, ref.covariance, rtol=1e-9, atol=1e-15), t
        seen_blended += t in blended
    assert seen_blended >= 0.9 * len(blended)

    # the last odom, pose and track_distance: the NetworkPipeline's own, fed the same
    assert stamps.of_time(replay.odom[-1].header.stamp) == sample.stamp_ns
    assert np.linalg.norm(p[-1] - pose.position) <= 1e-6
    q = replay.odom[-1].pose.pose.orientation
    assert abs(abs(float(np.dot([q.x, q.y, q.z, q.w], pose.quaternion))) - 1.0) < 1e-9
    assert replay.pose and replay.s
    assert abs(replay.s[-1] - sample.track_s) <= 1e-6
    assert abs(sample.track_s - run.nrun.track_s[k[-1]]) < 0.2
    span = (run.messages[-1][1] - run.messages[0][1]) * 1e-9
    print(  # the run's figures (pytest -s)
        f"junction run {span:.0f} s replayed in {wall:.1f} s ({span / wall:.1f}x real time), "
        f"{len(replay.odom)} odom; track_id changes - truth: "
        + ", ".join(
            f"{tid} {(a - b) * 1e-9:+.3f} s"
            for (a, tid), (b, _) in zip(changes[1:], truth[1:], strict=True)
        )
        + f"; odom - truth position RMS {np.sqrt(np.mean(err**2)):.4f} m, max {err.max():.4f} m; "
        f"largest step beyond the true travel {excess[worst] * 1000:.2f} mm (after a fix or "
        f"detection: {np.max((step - moved)[~free]) * 1000:.1f} mm); last odom - "
        f"NetworkPipeline {np.linalg.norm(p[-1] - pose.position):.1e} m"
    )

    # /diagnostics: the network keys of the last sample
    assert diag["track"] == sample.track == "approach"
    assert int(diag["hypotheses"]) == sample.hypotheses >= 1
    assert abs(float(diag["track_probability"]) - sample.probability) < 1e-6
    assert 0.5 < sample.probability <= 1.0
    assert int(diag["facing"]) == sample.facing == 1
    assert diag["initialised"] == "true"


def test_without_initial_track_the_first_fix_starts_the_bank(
    context: Any, run: JunctionRun
) -> None:
    """No initial_track: no odom before the first fix; it starts the bank on the tracks near
    it (both facings); the next fixes settle the facing: odom on the truth, track_id."""
    params = {k: v for k, v in run.params.items() if k not in INITIAL}
    t_first_fix = next(t for topic, t, _ in run.messages if topic == "/fix")
    end = run.messages[0][1] + 4_000_000_000  # the first 4 s: fixes at 0.5, 1.5, ... s
    messages = [m for m in run.messages if m[1] <= end]
    replay = Replay(context, params)
    try:
        node = replay.node
        assert node.network_pose and not node.pipeline.initialised
        replay.play(messages)
        n_diag = len(replay.diag)
        replay.spin_until(lambda: len(replay.diag) > n_diag + 1, "diagnostics")
        diag = diagnostics_values(replay.diag[-1])
        counts = dict(node.counts)
    finally:
        replay.close()
    t_odom = np.array([stamps.of_time(o.header.stamp) for o in replay.odom])
    assert len(t_odom) and t_odom.min() > t_first_fix
    assert counts["fix_accepted"] == sum(1 for m in messages if m[0] == "/fix")
    assert [tid for _, tid in replay.track_ids] and {tid for _, tid in replay.track_ids} == {
        "approach"
    }
    o = replay.odom[-1].pose.pose.position
    k = int(np.flatnonzero(run.nrun.run.stamps_ns == t_odom[-1])[0])
    assert np.linalg.norm([o.x, o.y, o.z] - run.nrun.run.truth.positions[k]) < 0.2
    assert diag["track"] == "approach" and int(diag["facing"]) == 1
