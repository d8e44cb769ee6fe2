"""Map-frame topics written into a bag and read back: frames, stamps, precision, markers."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from scipy.spatial.transform import Rotation

from rail_localization import bag_io
from rail_localization.geodesy import lla_to_ecef
from rail_localization.map_messages import (
    MarkerArray,
    rails_marker_array,
    tf_static_msg,
    write_map_topics,
)
from rail_localization.mapframe import MapFrame, default_datum
from rail_localization.replay import MethodTrajectory
from rail_localization.simulation import SimulatedRun, SimulationConfig, simulate
from rail_localization.track import TrackModel, track_from_points


@pytest.fixture(scope="module")
def run() -> SimulatedRun:
    return simulate(SimulationConfig(forward_distance=30.0, landmarks=3, fixes=0, rate=20.0))


@pytest.fixture(scope="module")
def track(run: SimulatedRun) -> TrackModel:
    s = run.survey
    lms = [{"id": i, "position": p} for i, p in zip(s.landmark_ids, s.landmarks, strict=True)]
    return track_from_points(s.left, s.right, landmarks=lms)


def _methods(run: SimulatedRun) -> dict[str, MethodTrajectory]:
    rng = np.random.default_rng(1)
    n = len(run.truth.stamps)
    A = rng.normal(scale=0.01, size=(n, 6, 6))
    cov = A @ np.swapaxes(A, 1, 2)
    st = run.stamps_ns.astype(np.int64)
    smoothed = MethodTrajectory(
        "smoothed",
        st,
        run.truth.s.copy(),
        None,
        run.truth.positions,
        run.truth.quaternions,
        cov,
        run.truth.linear_velocity[:, 0],
    )
    shifted = run.truth.positions + np.array([0.3, -0.2, 0.1])
    dr = MethodTrajectory(
        "dead_reckoning",
        st,
        run.truth.s + 0.3,
        None,
        shifted,
        run.truth.quaternions,
        None,
        run.truth.linear_velocity[:, 0],
    )
    return {"dead_reckoning": dr, "smoothed": smoothed}


def _read(path: Path) -> dict[str, list[tuple[int, Any]]]:
    out: dict[str, list[tuple[int, Any]]] = {}
    with AnyReader([path], default_typestore=bag_io.TYPESTORE) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((int(t), reader.deserialize(raw, conn.msgtype)))
    return out


def _check_bag(path: Path, run: SimulatedRun, track: TrackModel, frame: MapFrame) -> None:
    got = _read(path)
    methods = _methods(run)
    st = run.stamps_ns.astype(np.int64)
    # /tf_static: earth -> map, exact first stamp, the datum's ECEF origin
    ((t_tf, tfm),) = got["/tf_static"]
    (tf,) = tfm.transforms
    assert (tf.header.frame_id, tf.child_frame_id) == ("earth", "map")
    assert t_tf == bag_io.time_ns(tf.header.stamp) == int(st[0])
    tr = tf.transform.translation
    assert np.array_equal([tr.x, tr.y, tr.z], frame.origin)
    r = tf.transform.rotation
    q_tf = np.array([r.x, r.y, r.z, r.w])
    # /map/<method>/odom: every sample, frame map, exact stamps, positions to the µm
    for name, m in methods.items():
        rows = got[f"/map/{name}/odom"]
        assert [t for t, _ in rows] == st.tolist()
        assert [bag_io.time_ns(msg) for _, msg in rows] == st.tolist()
        assert {msg.header.frame_id for _, msg in rows} == {"map"}
        assert {msg.child_frame_id for _, msg in rows} == {"base_link"}
        p = np.array(
            [
                [o.pose.pose.position.x, o.pose.pose.position.y, o.pose.pose.position.z]
                for _, o in rows
            ]
        )
        # through the tf read back from the bag: p_earth = t + R(q) p_map
        p_earth = frame.origin + Rotation.from_quat(q_tf).apply(p)
        assert np.max(np.linalg.norm(p_earth - m.positions, axis=1)) < 1e-6
        q = np.array(
            [
                [
                    o.pose.pose.orientation.x,
                    o.pose.pose.orientation.y,
                    o.pose.pose.orientation.z,
                    o.pose.pose.orientation.w,
                ]
                for _, o in rows
            ]
        )
        back = Rotation.from_quat(q_tf) * Rotation.from_quat(q)
        assert np.max((back.inv() * Rotation.from_quat(m.quaternions)).magnitude()) < 1e-9
        cov = np.array([o.pose.covariance for _, o in rows]).reshape(-1, 6, 6)
        if m.covariances is None:
            assert not np.any(cov)
        else:
            B = np.kron(np.eye(2), Rotation.from_quat(q_tf).as_matrix())  # map -> earth axes
            assert np.allclose(B @ cov @ B.T, m.covariances, atol=1e-15)
        assert np.allclose([o.twist.twist.linear.x for _, o in rows], m.speed)
        # /<method>/navsat: lat/lon/h back to ECEF within 1 mm of the estimate at that stamp
        fixes = got[f"/{name}/navsat"]
        ft = np.array([t for t, _ in fixes])
        assert 10 <= len(fixes) < len(st) and ft[0] == st[0] and ft[-1] == st[-1]
        assert np.all(np.diff(ft) <= 500_000_000)
        idx = np.searchsorted(st, ft)
        lla = np.array([[f.latitude, f.longitude, f.altitude] for _, f in fixes])
        ecef = lla_to_ecef(lla[:, 0], lla[:, 1], lla[:, 2])
        assert np.max(np.linalg.norm(ecef - m.positions[idx], axis=1)) < 1e-3
        assert {f.position_covariance_type for _, f in fixes} == {0 if m.covariances is None else 3}
        assert {f.status.status for _, f in fixes} == {0}
        dist = got[f"/{name}/track_distance"]
        assert np.allclose([d.data for _, d in dist], m.s[idx])
    # /smoothed/path in map, poses a travel step apart, each with its sample's stamp
    ((t_path, path),) = got["/smoothed/path"]
    assert path.header.frame_id == "map" and t_path == int(st[-1])
    assert {ps.header.frame_id for ps in path.poses} == {"map"}
    pst = [bag_io.time_ns(ps) for ps in path.poses]
    assert set(pst) <= set(st.tolist()) and pst == sorted(pst)
    pp = np.array(
        [[ps.pose.position.x, ps.pose.position.y, ps.pose.position.z] for ps in path.poses]
    )
    gaps = np.linalg.norm(np.diff(pp, axis=0), axis=1)
    travel = np.sum(np.linalg.norm(np.diff(run.truth.positions, axis=0), axis=1))
    assert abs(len(pp) - travel / 0.1) <= 2  # one pose per 0.1 m bin of travel
    assert np.max(gaps) <= 0.1 + 0.06  # at most a bin plus one 20 Hz step at 1 m/s
    # /rails: a LINE_STRIP per rail, spheres and texts for the landmarks, latched-style
    ((t_rails, rails),) = got["/rails"]
    assert t_rails == int(st[0])
    kinds = [(mk.ns, mk.id, mk.type) for mk in rails.markers]
    strips = [k for k in kinds if k[2] == 4]
    assert strips == [("rails/track", 0, 4), ("rails/track", 1, 4)]
    assert [k for k in kinds if k[2] == 2] == [("landmarks", i, 2) for i in range(3)]
    texts = [mk.text for mk in rails.markers if mk.type == 9]
    assert texts == [lm.id for lm in track.landmarks]
    for mk in rails.markers:
        assert mk.header.frame_id == "map" and mk.frame_locked
        assert (mk.lifetime.sec, mk.lifetime.nanosec) == (0, 0)
    left, right = rails.markers[0], rails.markers[1]
    assert (left.color.r, left.color.b) != (right.color.r, right.color.b)
    lp = np.array([[p.x, p.y, p.z] for p in left.points])
    assert np.allclose(frame.to_earth(lp[0]), track.position(0.0), atol=1e-6)
    sph = rails.markers[2]
    assert np.allclose(
        frame.to_earth([sph.pose.position.x, sph.pose.position.y, sph.pose.position.z]),
        track.landmarks[0].position,
    )
    # float32 drawing: the rails keep their millimetres in map
    assert np.max(np.abs(lp.astype(np.float32) - lp)) < 1e-3


@pytest.mark.slow
def test_round_trip_through_a_rosbags_writer(
    tmp_path: Path, run: SimulatedRun, track: TrackModel
) -> None:
    frame = MapFrame(default_datum(track))
    path = tmp_path / "out"
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    try:
        counts = write_map_topics(writer, frame, _methods(run), tracks=track)
    finally:
        writer.close()
    n = len(run.stamps_ns)
    assert counts["/map/smoothed/odom"] == counts["/map/dead_reckoning/odom"] == n
    assert counts["/tf_static"] == counts["/rails"] == counts["/smoothed/path"] == 1
    _check_bag(path, run, track, frame)


@pytest.mark.slow
def test_round_trip_through_bag_writer_with_errors(
    tmp_path: Path, run: SimulatedRun, track: TrackModel
) -> None:
    frame = MapFrame(default_datum(track))
    path = tmp_path / "out2"
    st = run.stamps_ns.astype(np.int64)
    err = np.linspace(0.0, 0.3, len(st))
    with bag_io.BagWriter(path, storage="mcap", compression="zstd") as w:
        counts = write_map_topics(
            w, frame, _methods(run), tracks=track, errors={"dead_reckoning": (st, err)}
        )
    assert counts["/dead_reckoning/position_error"] > 10
    _check_bag(path, run, track, frame)
    got = _read(path)
    pe = got["/dead_reckoning/position_error"]
    idx = np.searchsorted(st, [t for t, _ in pe])
    assert np.allclose([m.data for _, m in pe], err[idx])
    assert "/smoothed/position_error" not in got


def test_builders_alone() -> None:
    frame = MapFrame((0.0, 0.0, 0.0))
    tf = tf_static_msg(frame, stamp_ns=1_700_000_000_123_456_789, map_frame_id="site")
    assert tf.transforms[0].child_frame_id == "site"
    assert bag_io.time_ns(tf.transforms[0].header.stamp) == 1_700_000_000_123_456_789
    # at lat 0, lon 0: map x (east) is ECEF +y, map z (up) is ECEF +x
    q = tf.transforms[0].transform.rotation
    R = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    assert np.allclose(R[:, 0], [0, 1, 0]) and np.allclose(R[:, 2], [1, 0, 0])
    empty = rails_marker_array([])
    assert isinstance(empty, MarkerArray) and empty.markers == []


def _leaves(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _leaves(node["first"]) + _leaves(node["second"])


def test_foxglove_layout_names_topics_the_writer_writes(
    tmp_path: Path, run: SimulatedRun, track: TrackModel
) -> None:
    import json

    layout = json.loads((Path(__file__).parents[1] / "config" / "foxglove_layout.json").read_text())
    panels = layout["configById"]
    assert sorted(_leaves(layout["layout"])) == sorted(panels)
    frame = MapFrame(default_datum(track))
    st = run.stamps_ns.astype(np.int64)
    path = tmp_path / "fox"
    with bag_io.BagWriter(path) as w:
        write_map_topics(
            w,
            frame,
            _methods(run),
            tracks=track,
            errors={m: (st, np.zeros(len(st))) for m in ("smoothed", "dead_reckoning")},
        )
    topics = bag_io.bag_topics(path)
    three_d = panels["3D!railmap3d"]
    assert three_d["followTf"] == "map"
    assert set(three_d["topics"]) <= set(topics)
    assert topics["/rails"] == "visualization_msgs/msg/MarkerArray"
    geo = panels["map!railmapgeo"]
    assert topics[geo["followTopic"]] == "sensor_msgs/msg/NavSatFix"
    navsat = {t for t, ty in topics.items() if ty == "sensor_msgs/msg/NavSatFix"}
    assert navsat - set(geo["disabledTopics"]) == {"/smoothed/navsat"}
    for key in ("Plot!raildistance", "Plot!railerror"):
        for p in panels[key]["paths"]:
            topic, field = p["value"].rsplit(".", 1)
            assert topics[topic] == "std_msgs/msg/Float64" and field == "data"


def test_fixed_layouts_are_byte_identical_to_rosbags(run: SimulatedRun, track: TrackModel) -> None:
    from rail_localization.map_messages import (
        FLOAT64,
        Float64,
        decimate_time,
        float64_layout,
        navsat_fix_msgs,
        navsat_layout,
        navsat_values,
    )

    frame = MapFrame(default_datum(track))
    for m in _methods(run).values():
        st, msgs = navsat_fix_msgs(frame, m, frame_id="gnss_est")
        keep = decimate_time(m.stamps_ns, 0.5)
        assert np.array_equal(st, np.asarray(m.stamps_ns)[keep])
        lay = navsat_layout(frame_id="gnss_est", known_covariance=m.covariances is not None)
        blob = lay.encode(st, navsat_values(frame, m, keep))
        for row, msg in zip(blob, msgs, strict=True):
            assert row.tobytes() == bytes(bag_io.TYPESTORE.serialize_cdr(msg, bag_io.NAVSAT_FIX))
    vals = np.array([0.0, -1.5, 1e300, np.pi])
    f = float64_layout().encode(np.zeros(4, np.int64), vals)
    for row, v in zip(f, vals, strict=True):
        ref = bytes(bag_io.TYPESTORE.serialize_cdr(Float64(data=float(v)), FLOAT64))
        assert row.tobytes() == ref
