"""`inputs`: the message checks on scalars and arrays, and the live node and the bag replay
taking the same decision on the same (bad) messages."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rail_localization import bag_io, inputs, replay
from rail_localization.geodesy import enu_basis, lla_to_ecef
from rail_localization.params import settings_from_values
from rail_localization.pipeline import Pipeline, PipelineDiagnostics
from rail_localization.track import load_track, write_track

nan, inf = math.nan, math.inf


def _check_scalars_equal_array(fn: Any, rows: list[tuple[Any, ...]], expected: list[str]) -> None:
    """fn on each message alone (scalars) and on all of them at once (arrays) agree."""
    one = [inputs.first(fn(*r)) for r in rows]
    assert one == [e or None for e in expected]
    cols = [np.array([r[k] for r in rows]) for k in range(len(rows[0]))]
    many = fn(*cols)
    assert many.shape == (len(rows),)
    assert many.dtype == np.int8 and inputs.names(many).tolist() == expected
    assert inputs.count(many) == Counter(e for e in expected if e)


def test_joint_state_reasons_in_order():
    rows = [
        (2, 2, True, 0.1, 0.2),
        (2, 1, True, nan, 0.2),  # mismatched lengths first, whatever else is wrong
        (3, 3, False, nan, nan),  # missing joint before non-finite
        (2, 2, True, 0.1, -inf),
        (2, 2, True, nan, 0.0),
        (0, 0, False, nan, nan),
    ]
    expected = [
        "",
        inputs.MISMATCHED_LENGTHS,
        inputs.MISSING_JOINT,
        inputs.NON_FINITE,
        inputs.NON_FINITE,
        inputs.MISSING_JOINT,
    ]
    _check_scalars_equal_array(inputs.joint_state_reasons, rows, expected)
    # a constant column broadcasts against arrays
    r = inputs.joint_state_reasons(2, 2, True, np.array([0.0, nan]), np.array([1.0, 1.0]))
    assert inputs.names(r).tolist() == ["", inputs.NON_FINITE]
    assert inputs.count(r) == Counter({inputs.NON_FINITE: 1})


def test_codes_name_the_reasons():
    assert inputs.REASONS[inputs.USABLE] == "" and len(set(inputs.REASONS)) == len(inputs.REASONS)
    codes = np.arange(len(inputs.REASONS)).repeat(2)
    assert inputs.names(codes).tolist() == [n for n in inputs.REASONS for _ in range(2)]
    assert inputs.count(codes) == Counter({n: 2 for n in inputs.REASONS[1:]})
    assert [inputs.first(np.int8(k)) for k in range(len(inputs.REASONS))] == [
        None,
        *inputs.REASONS[1:],
    ]


def test_joint_indices_by_name():
    assert inputs.joint_indices(("x", "r", "l"), "l", "r") == (2, 1)
    assert inputs.joint_indices(("l",), "l", "r") is None
    assert inputs.joint_indices((), "l", "r") is None


def _verdicts(gate: inputs.StampGate, stamps_ns: list[int]) -> list[str]:
    out = []
    for t in stamps_ns:
        v, why = gate.check(t)
        out.append(why or v.value)
    return out


MS = 1_000_000  # ns
T0 = 1_750_000_000_005_000_000  # ns, today's epoch


def test_stamp_gate_in_order_ties_and_small_backward_steps():
    gate = inputs.StampGate(max_jump_ns=10_000 * MS, rebase_after=5)
    ts = [T0, T0 + 10 * MS, T0 + 10 * MS, T0 + 9 * MS, T0 + 20 * MS, T0 + 20 * MS - 1]
    assert _verdicts(gate, ts) == [
        "accept",
        "accept",
        "accept",
        "stamp_backwards",
        "accept",
        "stamp_backwards",
    ]
    assert gate.last == T0 + 20 * MS and gate.rebases == 0


def test_stamp_gate_one_stamp_an_hour_ahead_costs_one_message():
    """18.3: one JointState stamped 1 h in the future is the outlier, not the stream."""
    gate = inputs.StampGate(max_jump_ns=10_000 * MS, rebase_after=5)
    ts = [T0 + k * 10 * MS for k in range(20)]
    ts[7] += 3600 * 1000 * MS
    v = _verdicts(gate, ts)
    assert v[7] == "stamp_jump" and v.count("accept") == 19
    assert gate.rebases == 0 and gate.held == 0 and gate.last == ts[-1]


def test_stamp_gate_driver_restart_two_hours_behind_rebaselines():
    """18.3: a driver restarting with a clock 2 h behind: after `rebase_after` consistent
    messages on the new time base the stream continues (and the change is counted)."""
    gate = inputs.StampGate(max_jump_ns=10_000 * MS, rebase_after=5)
    old = [T0 + k * 10 * MS for k in range(10)]
    new = [T0 - 7200 * 1000 * MS + k * 10 * MS for k in range(10)]
    v = _verdicts(gate, old + new)
    assert v[:10] == ["accept"] * 10
    assert v[10:14] == ["stamp_backwards"] * 4  # held as a candidate new base
    assert v[14] == "rebase" and v[15:] == ["accept"] * 5
    assert gate.rebases == 1 and gate.last_offset_ns == new[4] - old[-1]
    # outliers that do not agree with each other never move the base
    gate = inputs.StampGate(max_jump_ns=10_000 * MS, rebase_after=3)
    scattered = [T0, T0 - 3600_000 * MS, T0 + 3600_000 * MS, T0 - 7200_000 * MS, T0 + 10 * MS]
    assert _verdicts(gate, scattered) == [
        "accept",
        "stamp_backwards",
        "stamp_jump",
        "stamp_backwards",
        "accept",
    ]
    assert gate.rebases == 0


def test_navsat_reasons_in_order():
    good_cov = np.eye(3).ravel()
    bad_cov = good_cov.copy()
    bad_cov[4] = nan
    rows = [
        (0, 48.0, 11.0, 500.0, 2, good_cov),
        (-1, 48.0, 11.0, 500.0, 0, good_cov),
        (-2, nan, 11.0, 500.0, 0, good_cov),  # UNKNOWN (the message default)
        (-3, 48.0, 11.0, 500.0, 0, good_cov),
        (1, 48.0, inf, 500.0, 0, good_cov),
        (2, 48.0, 11.0, nan, 0, good_cov),
        (0, 48.0, 11.0, 500.0, 2, bad_cov),
        (0, 48.0, 11.0, 500.0, 0, bad_cov),  # covariance ignored when its type is unknown
    ]
    expected = [
        "",
        inputs.NAVSAT_NO_FIX,
        inputs.NAVSAT_STATUS_UNKNOWN,
        inputs.NAVSAT_STATUS_UNKNOWN,
        inputs.NON_FINITE,
        inputs.NON_FINITE,
        inputs.NON_FINITE,
        "",
    ]
    _check_scalars_equal_array(inputs.navsat_reasons, rows, expected)
    assert inputs.first(inputs.navsat_reasons(0, 1.0, 2.0, 3.0)) is None


def test_initial_pose_reasons_in_order():
    cov = np.zeros(36)
    nan_cov = cov.copy()
    nan_cov[7] = nan
    q = np.array([0.0, 0.0, 0.0, 1.0])
    p = np.array([1.0, 2.0, 3.0])
    rows = [
        ("earth", p, q, cov),
        ("", p, q, cov),  # no frame: taken as earth
        ("map", p * nan, q, cov),  # wrong frame first
        ("earth", np.array([1.0, inf, 3.0]), q, cov),
        ("earth", p, np.array([0.0, nan, 0.0, 1.0]), cov),
        ("earth", p, q, nan_cov),
        ("earth", p, np.zeros(4), cov),
        ("earth", p, np.full(4, 1e-7), cov),
        ("earth", p, np.array([0.0, 0.0, 2.0, 0.0]), cov),  # not unit: normalised later
    ]
    expected = [
        "",
        "",
        inputs.INITIALPOSE_WRONG_FRAME,
        inputs.NON_FINITE,
        inputs.NON_FINITE,
        inputs.NON_FINITE,
        inputs.INITIALPOSE_BAD_QUATERNION,
        inputs.INITIALPOSE_BAD_QUATERNION,
        "",
    ]

    def fn(frame_id: Any, position: Any, quaternion: Any, covariance: Any) -> Any:
        return inputs.initial_pose_reasons(frame_id, "earth", position, quaternion, covariance)

    _check_scalars_equal_array(fn, rows, expected)


def test_landmark_reasons_and_routing():
    pts = np.array([[1.0, 2.0, 3.0], [nan, 0.0, 0.0], [0.0, 0.0, -inf]])
    assert inputs.names(inputs.landmark_reasons(pts)).tolist() == [
        "",
        inputs.NON_FINITE,
        inputs.NON_FINITE,
    ]
    assert [inputs.first(inputs.landmark_reasons(p)) for p in pts] == [
        None,
        inputs.NON_FINITE,
        inputs.NON_FINITE,
    ]
    frames = np.array(["earth", "base_link", "", "earth_x"])
    assert inputs.landmark_in_earth(frames, "earth").tolist() == [True, False, False, False]
    assert bool(inputs.landmark_in_earth("earth", "earth"))
    assert not inputs.landmark_in_earth("lidar", "earth")


# ---------------------------------------------------------------- live = replay

L, R = "front_left_wheel_joint", "front_right_wheel_joint"
JOINT_STATES: list[tuple[float, list[str], list[float]]] = [
    (10.00, [L, R], [0.0, 0.0]),  # the template of replay's fast path
    (10.01, [L, R], [nan, 0.1]),  # same layout: read by the fast path
    (10.02, [L, R], [0.2, inf]),
    (10.03, [R, L], [0.3, 0.3]),  # other layout: rosbags-deserialised
    (10.04, ["a", "b"], [0.4, 0.4]),
    (10.05, [L, R], [0.5]),
    (9.00, [L, R], [0.6, 0.6]),  # backwards
    (10.05, [L, "x", R], [0.7, 1.0, 0.7]),
    (10.05, [L, R], [0.8, 0.8]),  # equal stamp: passes
    (10.04, [R, L], [0.9, 0.9]),  # backwards again
    (10.01, [L, R], [nan, 1.0]),  # backwards but non-finite first
    (10.06, [L, R], [1.1, 1.1]),
]


def _navsats() -> list[dict[str, Any]]:
    cov = np.eye(3).ravel() * 0.01
    nan_cov = cov.copy()
    nan_cov[0] = nan
    return [
        dict(status=-1, lat=48.1, lon=11.5, alt=520.0, ctype=0, cov=cov),
        dict(status=-2, lat=48.1, lon=11.5, alt=520.0, ctype=0, cov=cov),
        dict(status=0, lat=nan, lon=11.5, alt=520.0, ctype=0, cov=cov),
        dict(status=0, lat=48.1, lon=11.5, alt=520.0, ctype=2, cov=nan_cov),
        dict(status=0, lat=48.1, lon=11.5, alt=520.0, ctype=0, cov=nan_cov),
        dict(status=1, lat=48.1, lon=11.5, alt=520.0, ctype=2, cov=cov),
    ]


LANDMARKS = [
    ("earth", [1.0, 2.0, 3.0]),
    ("base_link", [4.0, 1.0, 0.0]),
    ("lidar", [nan, 0, 0]),
    ("", [1.0, 0.0, 0.5]),
    ("earth", [0.0, inf, 0.0]),
]
POSES = [
    ("earth", [1.0, 2.0, 3.0], [0, 0, 0, 2.0]),
    ("map", [1.0, 2.0, 3.0], [0, 0, 0, 1.0]),
    ("", [nan, 2.0, 3.0], [0, 0, 0, 1.0]),
    ("earth", [1.0, 2.0, 3.0], [0, 0, 0, 0]),
    ("", [1.0, 2.0, 3.0], [0, 0.6, 0, 0.8]),
]


class Recorder:
    """Stands in for the Pipeline: records every call that got past the checks."""

    initialised = True

    def __init__(self) -> None:
        self.calls: list[tuple[Any, ...]] = []
        self.diagnostics = PipelineDiagnostics()

    def take_rejection(self) -> None:
        return None

    def take_events(self) -> list[str]:
        return []

    def scale_warning(self) -> None:
        return None

    def __getattr__(self, name: str) -> Any:
        if not name.startswith("on_"):
            raise AttributeError(name)

        def record(*args: Any, **kw: Any) -> None:
            self.calls.append((name, *_plain(args), *_plain(sorted(kw.items()))))

        return record


def _plain(values: Any) -> tuple[Any, ...]:
    out = []
    for v in values:
        if isinstance(v, tuple):
            out.append(_plain(v))
        elif v is None or isinstance(v, str):
            out.append(v)
        else:
            out.append(tuple(np.asarray(v, dtype=float).ravel().round(9).tolist()))
    return tuple(out)


@pytest.fixture(scope="module")
def line(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    origin = lla_to_ecef(48.1, 11.5, 520.0)
    e, n, _ = enu_basis(origin)
    s = np.arange(0.0, 101.0, 10.0)[:, None]
    path = tmp_path_factory.mktemp("inputs") / "line_track.yaml"
    write_track(path, left=origin + s * e, right=origin + s * e - 1.435 * n)
    values = {"track_file": str(path), "wheel_radius": 0.1, "initial_track_distance": 20.0}
    return {"values": values, "settings": settings_from_values(values)}


@pytest.fixture(scope="module")
def node(line: dict[str, Any]) -> Iterator[Any]:
    import rclpy
    from rclpy.parameter import Parameter

    from rail_localization.nodes.localizer import LocalizerNode

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    n = LocalizerNode(
        context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in line["values"].items()]
    )
    yield n
    n.destroy_node()
    rclpy.try_shutdown(context=ctx)


def _live(node: Any, callback: Any, msgs: list[Any]) -> tuple[list[str | None], list[Any]]:
    """Per message the node's drop reason (None: passed on), and the pipeline calls."""
    node.pipeline = Recorder()
    node.dropped.clear()
    reasons: list[str | None] = []
    for m in msgs:
        before = Counter(node.dropped)
        callback(m)
        diff = node.dropped - before
        assert sum(diff.values()) <= 1
        reasons.append(next(iter(diff), None))
    return reasons, node.pipeline.calls


def _time(t: float) -> Any:
    from builtin_interfaces.msg import Time

    sec = math.floor(t)
    return Time(sec=sec, nanosec=round((t - sec) * 1e9))


def test_joint_states_live_equals_replay(node, line):
    from sensor_msgs.msg import JointState

    msgs = []
    raws = []
    for t, names, pos in JOINT_STATES:
        m = JointState(name=names, position=pos)
        m.header.stamp = _time(t)
        msgs.append(m)
        bm = bag_io.joint_state_msg(stamp=t, names=names, positions=[0.0] * len(names))
        bm.position = np.array(pos, dtype=float)
        raws.append(bytes(bag_io.TYPESTORE.serialize_cdr(bm, bag_io.JOINT_STATE)))
    live_reasons, live_calls = _live(node, node._on_joint_state, msgs)

    n = len(raws)
    raw = replay.RawBag(
        Path("mem"), ["/joint_states"], [[int(1e9)] * n], [raws], np.zeros(n, np.int8), np.arange(n)
    )
    rec = Recorder()
    feed = replay._Feeder(rec, line["settings"])
    calls, count = replay._encoder_calls(raw, line["settings"], feed)
    assert count == n
    replay_calls = [("on_joint_state", *_plain(a)) for a in calls.args(0, len(calls))]
    assert replay_calls == live_calls
    passed = set(calls.order.tolist())
    assert [i for i, r in enumerate(live_reasons) if r is None] == sorted(passed)
    assert feed.dropped == Counter(r for r in live_reasons if r)
    # and the reasons per message, from the decoded columns
    js = replay.decode_joint_states(raws, L, R)
    per_msg = [r or None for r in js.reason.tolist()]
    assert per_msg == live_reasons
    # the stamp order is the pipeline's (one StampGate for node and replay)
    pl = Pipeline(load_track(line["settings"].track_path), line["settings"].pipeline)
    for a in calls.args(0, len(calls)):
        pl.on_joint_state(*a)
    assert pl.diagnostics.rejected_messages == {inputs.STAMP_BACKWARDS: 2}
    assert live_reasons == [
        None,
        "non_finite",
        "non_finite",
        None,
        "joint_state_missing_joint",
        "joint_state_mismatched_lengths",
        None,
        None,
        None,
        None,
        "non_finite",
        None,
    ]


def _navsat_pair(d: dict[str, Any]) -> tuple[Any, Any]:
    from sensor_msgs.msg import NavSatFix

    m = NavSatFix(
        latitude=d["lat"],
        longitude=d["lon"],
        altitude=d["alt"],
        position_covariance=d["cov"],
        position_covariance_type=d["ctype"],
    )
    m.status.status = d["status"]
    m.header.stamp = _time(5.0)
    b = bag_io.navsat_msg(
        stamp=5.0, latitude=d["lat"], longitude=d["lon"], altitude=d["alt"], status=d["status"]
    )
    b.position_covariance = np.asarray(d["cov"], dtype=float)
    b.position_covariance_type = d["ctype"]
    return m, b


def _landmark_pair(frame: str, p: list[float]) -> tuple[Any, Any]:
    from geometry_msgs.msg import PointStamped

    m = PointStamped()
    m.header.frame_id, m.header.stamp = frame, _time(6.0)
    m.point.x, m.point.y, m.point.z = (float(v) for v in p)
    return m, bag_io.point_stamped_msg(stamp=6.0, frame_id=frame, point=p)


def _pose_pair(frame: str, p: list[float], q: list[float]) -> tuple[Any, Any]:
    from geometry_msgs.msg import PoseWithCovarianceStamped

    m = PoseWithCovarianceStamped()
    m.header.frame_id, m.header.stamp = frame, _time(7.0)
    pp, qq = m.pose.pose.position, m.pose.pose.orientation
    pp.x, pp.y, pp.z = (float(v) for v in p)
    qq.x, qq.y, qq.z, qq.w = (float(v) for v in q)
    b = bag_io.TYPESTORE.deserialize_cdr(
        bytes(bag_io.TYPESTORE.serialize_cdr(_ros_to_rosbags_pose(frame, p, q), replay.POSE_COV)),
        replay.POSE_COV,
    )
    return m, b


def _ros_to_rosbags_pose(frame: str, p: list[float], q: list[float]) -> Any:
    T = bag_io.TYPESTORE.types
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
        orientation=T["geometry_msgs/msg/Quaternion"](
            x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
        ),
    )
    return T[replay.POSE_COV](
        header=bag_io.header(7.0, frame),
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
    )


@pytest.mark.parametrize("kind", ["navsat", "landmark", "initial_pose"])
def test_fixes_live_equal_replay(node, line, kind):
    if kind == "navsat":
        pairs = [_navsat_pair(d) for d in _navsats()]
        live_cb, feed_cb = node._on_fix, "navsat"
    elif kind == "landmark":
        pairs = [_landmark_pair(f, p) for f, p in LANDMARKS]
        live_cb, feed_cb = node._on_landmark, "landmark"
    else:
        pairs = [_pose_pair(f, p, q) for f, p, q in POSES]
        live_cb, feed_cb = node._on_initial_pose, "initial_pose"
    live_reasons, live_calls = _live(node, live_cb, [m for m, _ in pairs])
    rec = Recorder()
    feed = replay._Feeder(rec, line["settings"])
    replay_reasons = []
    for _, b in pairs:
        before = Counter(feed.dropped)
        getattr(feed, feed_cb)(b, 0)
        replay_reasons.append(next(iter(feed.dropped - before), None))
    assert replay_reasons == live_reasons
    assert rec.calls == live_calls
    assert any(r is None for r in live_reasons) and any(live_reasons)
    if kind == "landmark":  # earth vs body routing
        assert [c[0] for c in live_calls] == [
            "on_landmark_earth",
            "on_landmark_body",
            "on_landmark_body",
        ]


def test_imu_live_equals_replay(node, line):
    """sensor_msgs/Imu: the node's callback and the replay make the same on_imu call."""
    from sensor_msgs.msg import Imu

    rates = [0.01, -0.2, 0.0]
    live = []
    for k, z in enumerate(rates):
        m = Imu()
        m.header.stamp = _time(7.0 + 0.01 * k)
        m.angular_velocity.z = z
        live.append(m)
    _, live_calls = _live(node, node._on_imu, live)
    rec = Recorder()
    feed = replay._Feeder(rec, line["settings"])
    typ = bag_io.TYPESTORE.types["sensor_msgs/msg/Imu"]
    for m in live:
        b = bag_io.TYPESTORE.deserialize_cdr(
            bag_io.TYPESTORE.serialize_cdr(
                typ(
                    header=bag_io.header(7.0, "base_link"),
                    orientation=bag_io.TYPESTORE.types["geometry_msgs/msg/Quaternion"](
                        x=0.0, y=0.0, z=0.0, w=1.0
                    ),
                    orientation_covariance=np.zeros(9),
                    angular_velocity=bag_io.TYPESTORE.types["geometry_msgs/msg/Vector3"](
                        x=0.0, y=0.0, z=m.angular_velocity.z
                    ),
                    angular_velocity_covariance=np.zeros(9),
                    linear_acceleration=bag_io.TYPESTORE.types["geometry_msgs/msg/Vector3"](
                        x=0.0, y=0.0, z=0.0
                    ),
                    linear_acceleration_covariance=np.zeros(9),
                ),
                "sensor_msgs/msg/Imu",
            ),
            "sensor_msgs/msg/Imu",
        )
        b.header.stamp.sec, b.header.stamp.nanosec = m.header.stamp.sec, m.header.stamp.nanosec
        feed.imu(b, 0)
    assert rec.calls == live_calls
    assert [c[0] for c in live_calls] == ["on_imu"] * 3


def test_pose_with_covariance_arrays_reads_rclpy_and_rosbags_messages_alike() -> None:
    from geometry_msgs.msg import PoseWithCovarianceStamped

    from rail_localization.bag_io import TYPESTORE

    cov = [float(i) for i in range(36)]
    live = PoseWithCovarianceStamped()
    live.pose.pose.position.x, live.pose.pose.position.y, live.pose.pose.position.z = 1.0, 2.0, 3.0
    live.pose.pose.orientation.z, live.pose.pose.orientation.w = 0.6, 0.8
    live.pose.covariance = cov
    T = TYPESTORE.types
    bag = T["geometry_msgs/msg/PoseWithCovarianceStamped"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="earth"
        ),
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=3.0),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.6, w=0.8),
            ),
            covariance=np.array(cov),
        ),
    )
    for msg in (live, bag):
        pos, quat, c = inputs.pose_with_covariance_arrays(msg)
        np.testing.assert_array_equal(pos, [1.0, 2.0, 3.0])
        np.testing.assert_array_equal(quat, [0.0, 0.0, 0.6, 0.8])
        np.testing.assert_array_equal(c, cov)


def test_one_vocabulary_of_reasons():
    """11.3: the input checks' names are `Reason` slugs, and a reason text's slug is its code."""
    from rail_localization.reasons import Reason, slug, text

    assert set(inputs.REASONS[1:]) <= {r.value for r in Reason}
    for r in Reason:
        assert slug(text(r, "12.5 m (detail: x)")) == r.value and slug(text(r)) == r.value
    # free text (an exception message): its head without numbers
    assert slug("track distance 12.5 m outside [0, 10]") == "track_distance_m_outside"
    assert slug("") == "rejected"
