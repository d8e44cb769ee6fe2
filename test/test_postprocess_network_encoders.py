"""postprocess of an encoder bag on a 3-D track network, end to end through the executable:
a bag written here (JointStates, landmark detections, /ground_truth/track) of a trolley
running from the trunk of a Y onto its right branch."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from rosbags.typesys import Stores, get_typestore
from test_network_tracker import G, arc, conn, ecef, straight

from rail_localization import bag_io
from rail_localization.network import load_network
from rail_localization.network.tracker import TrackView

R_WHEEL = 0.1
STRING = get_typestore(Stores.ROS2_JAZZY).types["std_msgs/msg/String"]


def _network_file(tmp_path: Path) -> Path:
    tracks = {
        "trunk": straight(0, 0, 100, 0),
        "left": arc(100, 0, 0.0, 300.0, 150.0),
        "right": arc(100, 0, 0.0, -300.0, 150.0),
    }
    # targets 3 m left of the trunk at x = 40 and of each branch 40 m and 80 m after the toe
    lms: list[dict[str, Any]] = [{"id": "T0", "position": ecef(np.array([40.0, 3.75, 1.0]))}]
    for name, sgn in (("left", 1.0), ("right", -1.0)):
        for k, d in enumerate((40.0, 80.0)):
            th = d / 300.0
            c = np.array([100.0 + 300.0 * np.sin(th), sgn * 300.0 * (1 - np.cos(th))])
            n_left = np.array([-np.sin(sgn * th), np.cos(sgn * th)])
            p = np.r_[c + 3.75 * n_left, 1.0]
            lms.append({"id": f"{name[0].upper()}{k}", "position": ecef(p)})
    doc = {
        "crs": "EPSG:4978",
        "rail_head_distance": G,
        "tracks": [{"id": k, **v} for k, v in tracks.items()],
        "connections": [
            conn("trunk", "last", "left", "first"),
            conn("trunk", "last", "right", "first"),
        ],
        "landmarks": [{"id": m["id"], "position": np.asarray(m["position"]).tolist()} for m in lms],
    }
    path = tmp_path / "y.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _write_bag(
    net_file: Path, bag: Path, *, start: float, distance: float
) -> list[tuple[int, str]]:
    """Trolley at 2 m/s from trunk s = ``start`` onto ``right``, JointStates at 50 Hz, one
    detection per target when it is 2 m ahead; returns the truth track per update."""
    net = load_network(net_file)
    trunk = net.track("trunk").model
    right = net.track("right").model
    assert trunk is not None and right is not None
    views = {"trunk": TrackView(net, 0, 1, 1.0), "right": TrackView(net, 2, 1, 1.0)}
    lm_pos = np.array([lm.position for lm in net.landmarks])
    seen: set[int] = set()
    step, dt_ns = 0.04, 20_000_000
    n = round(distance / step)
    L = trunk.length
    left = right_ang = 0.0
    truth: list[tuple[int, str]] = []
    t0 = 1_000_000_000_000
    with bag_io.BagWriter(bag) as w:
        w.add_topic("/joint_states", bag_io.JOINT_STATE)
        w.add_topic("/landmarks", bag_io.POINT_STAMPED)
        w.add_topic("/ground_truth/track", "std_msgs/msg/String")
        last_truth: tuple[str, int] | None = None
        for i in range(n + 1):
            s = start + i * step
            on, sl = ("trunk", s) if s <= L else ("right", s - L)
            m = trunk if on == "trunk" else right
            if i:
                left += step / R_WHEEL
                right_ang += float(m.right_rate(min(sl, m.length))) * step / R_WHEEL
            t = t0 + i * dt_ns
            w.write(
                "/joint_states",
                t,
                bag_io.joint_state_msg(
                    stamp=bag_io.time_from_ns(t),
                    names=["front_left_wheel_joint", "front_right_wheel_joint"],
                    positions=[left, right_ang],
                ),
            )
            truth.append((t, on))
            if last_truth is None or last_truth[0] != on or t - last_truth[1] >= 1_000_000_000:
                w.write("/ground_truth/track", t, STRING(data=on))
                last_truth = (on, t)
            pos, R, _ = views[on].solver.pose(views[on].solver.clamp(sl))
            body = (lm_pos - pos) @ R  # rows: R^T (p - pos)
            for j in range(len(lm_pos)):
                if j not in seen and 1.9 < body[j, 0] < 2.0 and abs(body[j, 1]) < 5.0:
                    seen.add(j)
                    w.write(
                        "/landmarks",
                        t,
                        bag_io.point_stamped_msg(
                            stamp=bag_io.time_from_ns(t), frame_id="base_link", point=body[j]
                        ),
                    )
    assert len(seen) == 3  # T0 and the right branch's two targets
    return truth


@pytest.mark.slow
def test_postprocess_encoder_bag_on_a_y_network(tmp_path: Path) -> None:
    net_file = _network_file(tmp_path)
    bag = tmp_path / "y_run"
    truth = _write_bag(net_file, bag, start=20.0, distance=170.0)
    params = tmp_path / "p.yaml"
    params.write_text(
        "/**:\n  ros__parameters:\n"
        f"    track_file: {net_file}\n    initial_track: trunk\n    initial_track_distance: 20.0\n"
    )
    out = tmp_path / "out"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "rail_localization.nodes.postprocess",
            str(bag),
            "--output",
            str(out),
            "--no-progress",
            "--ros-args",
            "--params-file",
            str(params),
        ],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    d = out / "y_run"
    doc = json.loads((d / "track_path.json").read_text())
    assert set(doc["methods"]) == {"dead_reckoning", "filtered", "smoothed"}
    for name in ("smoothed", "filtered"):
        assert [e["track"] for e in doc["methods"][name]] == ["trunk", "right"], name
    # the switch is where the truth has it (2 m/s: 20 ms per 4 cm step)
    t_switch = next(t for t, on in truth if on == "right") * 1e-9
    assert doc["methods"]["smoothed"][1]["first_stamp"] == pytest.approx(t_switch, abs=0.021)
    summary = json.loads((d / "summary.json").read_text())
    rep = summary["replay"]
    assert rep["mode"] == "network_encoders" and rep["fixes_accepted"] >= 3
    ev = rep["track_evaluation"]["smoothed"]
    assert ev["sequence_equal"] and ev["wrong_track_fraction"] < 0.01
    rows = list(csv.DictReader((d / "trajectory.csv").open()))
    assert list(rows[0])[-1] == "track"
    sm = [row for row in rows if row["method"] == "smoothed"]
    assert len(sm) == len(truth)
    assert [row["track"] for row in sm][-1] == "right"
    # the last smoothed pose on the right branch's left rail at the true distance
    net = load_network(net_file)
    view = TrackView(net, 2, 1, 1.0)
    s_true = 20.0 + 170.0 - net.track("trunk").length
    p_true = view.solver.pose(s_true)[0]
    p = np.array([float(sm[-1][k]) for k in ("x", "y", "z")])
    assert np.linalg.norm(p - p_true) < 0.05
    assert float(sm[-1]["s"]) == pytest.approx(s_true, abs=0.05)
    types = bag_io.bag_topics(d)
    assert {"/smoothed/odom", "/filtered/odom", "/dead_reckoning/odom"} <= set(types)


def test_encoder_bag_on_a_2d_network_is_refused(tmp_path: Path) -> None:
    from rail_localization.bag_reader import ReplayError
    from rail_localization.network.model import NetworkTrack, PlaneFrame, TrackNetwork
    from rail_localization.offline import NETWORK_ENCODER_ERROR, process_network_bag

    bag = tmp_path / "enc"
    with bag_io.BagWriter(bag) as w:
        w.add_topic("/joint_states", bag_io.JOINT_STATE)
        for i in range(3):
            t = 1_000_000_000 + i * 20_000_000
            msg = bag_io.joint_state_msg(
                stamp=bag_io.time_from_ns(t),
                names=["front_left_wheel_joint", "front_right_wheel_joint"],
                positions=[0.1 * i, 0.1 * i],
            )
            w.write("/joint_states", t, msg)
    t2d = NetworkTrack("g", np.array([[0.0, 0.0], [10.0, 0.0]]), np.array([0.0, 10.0]))
    net = TrackNetwork([t2d], [], PlaneFrame(50.0, 4.0), source="x.geojson")
    with pytest.raises(ReplayError, match="2-D") as err:
        process_network_bag(bag, tmp_path / "out", object(), net)
    assert NETWORK_ENCODER_ERROR in str(err.value) and "\n" not in str(err.value)
    assert not (tmp_path / "out" / "enc").exists()
