"""postprocess on a track network with GNSS-only bags: one shared log end to end through the
executables (`gnss-import`, `postprocess`), and the encoder-bag refusal."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rail_localization import bag_io

DATA = (
    Path(
        os.environ.get(
            "RAIL_SHARED_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"
        )
    )
    / "belgium_airport_gnss"
)
LOG = "log_28554_L36-A_to_L36C-A.csv"
NEEDS_DATA = pytest.mark.skipif(not DATA.is_dir(), reason="shared data not present")


def _cli(module: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", module, *args],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )


def _params(path: Path, track_file: Path) -> Path:
    path.write_text(f"/**:\n  ros__parameters:\n    track_file: {track_file}\n")
    return path


@pytest.mark.slow
@NEEDS_DATA
def test_shared_log_end_to_end(tmp_path: Path) -> None:
    from rail_localization.geodesy import ecef_to_lla
    from rail_localization.gnss_import import read_gnss_csv
    from rail_localization.network import load_network

    bag = tmp_path / "log_28554"
    r = _cli("rail_localization.nodes.gnss_import", str(DATA / "logs" / LOG), "--output", str(bag))
    assert r.returncode == 0, r.stderr
    params = _params(tmp_path / "net.yaml", DATA / "network_airport.geojson")
    out = tmp_path / "out"
    r = _cli(
        "rail_localization.nodes.postprocess",
        str(bag),
        "--output",
        str(out),
        "--no-progress",
        "--ros-args",
        "--params-file",
        str(params),
    )
    assert r.returncode == 0, r.stderr
    expected = json.loads((DATA / "expected_paths.json").read_text())[LOG]
    assert " ".join(expected) in r.stdout  # the one-line report names the path
    d = out / "log_28554"
    doc = json.loads((d / "track_path.json").read_text())
    assert set(doc["methods"]) == {"filtered", "smoothed"}
    sm = doc["methods"]["smoothed"]
    assert [e["track"] for e in sm] == expected
    assert all(set(e) == {"track", "first_stamp", "last_stamp"} for e in sm)
    firsts = [e["first_stamp"] for e in sm]
    assert firsts == sorted(firsts) and all(e["first_stamp"] <= e["last_stamp"] for e in sm)

    log = read_gnss_csv(DATA / "logs" / LOG)
    types = bag_io.bag_topics(d)
    assert {t for t in types if t.endswith("/odom")} == {"/filtered/odom", "/smoothed/odom"}
    msgs: dict[str, list] = {}
    for topic, _, t_ns, msg in bag_io.read_bag(d):
        msgs.setdefault(topic, []).append((t_ns, msg))
    odom = msgs["/smoothed/odom"]
    assert [t for t, _ in odom] == log.stamp_ns.tolist()  # one pose per fix, exact ns
    assert {m.header.frame_id for _, m in odom} == {"earth"}
    pos = np.array(
        [[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z] for _, m in odom]
    )
    lla = ecef_to_lla(pos)
    np.testing.assert_allclose(lla[:, 2], 0.0, atol=1e-3)  # GeoJSON: no heights
    # on the track the fix was matched to: near the fix (the logs are good RTK), and
    # exactly on that track's centreline at s
    net = load_network(DATA / "network_airport.geojson")
    rows = list(csv.DictReader((d / "trajectory.csv").open()))
    assert list(rows[0])[-1] == "track"
    srows = [r for r in rows if r["method"] == "smoothed"]
    assert len(srows) == len(odom)
    for i in (0, len(srows) // 2, len(srows) - 1):
        on = net.ecef(srows[i]["track"], float(srows[i]["s"]))[0]
        assert np.linalg.norm(on - pos[i]) < 1e-3
    horiz = np.hypot(
        (lla[:, 0] - log.latitude) * 111_200.0,
        (lla[:, 1] - log.longitude) * 111_200.0 * np.cos(np.radians(log.latitude)),
    )
    good = log.status >= 0
    assert np.median(horiz[good]) < 2.0
    seq = [r["track"] for r in srows]
    compact = [t for k, t in enumerate(seq) if k == 0 or t != seq[k - 1]]
    assert [t for t in compact if t in expected] == [t for t in compact]  # the path's tracks
    # headings: body x along the direction of travel (successive positions)
    q = np.array(
        [
            [
                m.pose.pose.orientation.x,
                m.pose.pose.orientation.y,
                m.pose.pose.orientation.z,
                m.pose.pose.orientation.w,
            ]
            for _, m in odom
        ]
    )
    from scipy.spatial.transform import Rotation

    x_axis = Rotation.from_quat(q).apply([1.0, 0.0, 0.0])
    step = np.diff(pos, axis=0)
    moving = np.linalg.norm(step, axis=1) > 0.5
    cos = np.sum(x_axis[:-1][moving] * step[moving], axis=1) / np.linalg.norm(step[moving], axis=1)
    assert np.median(cos) > 0.99
    assert (d / "plan_view.png").read_bytes()[:4] == b"\x89PNG"
    summary = json.loads((d / "summary.json").read_text())
    assert summary["methods"] == {} and summary["replay"]["fixes"] == len(log.stamp_ns)


@pytest.mark.slow
def test_encoder_bag_off_the_network_is_refused(tmp_path: Path) -> None:
    # encoders on a 3-D network run (test_postprocess_network_encoders); this trolley is
    # nowhere near the network, so the network pipeline is never initialised
    from rail_localization.geodesy import lla_to_ecef
    from rail_localization.nodes import simulate as sim_cli
    from rail_localization.simulation import SimulationConfig, simulate

    pts = np.atleast_2d(lla_to_ecef(np.linspace(41.0, 41.001, 5), np.full(5, -8.0), np.zeros(5)))
    net = tmp_path / "net.yaml"
    net.write_text("tracks:\n  - id: a\n    centreline: " + json.dumps(pts.tolist()) + "\n")
    run = simulate(SimulationConfig(line_length=120.0, forward_distance=20.0, start_distance=10.0))
    bag = tmp_path / "enc"
    sim_cli.write_bag(run, bag, encoder_input="joint_state")
    r = _cli(
        "rail_localization.nodes.postprocess",
        str(bag),
        "--output",
        str(tmp_path / "out"),
        "--no-progress",
        "--ros-args",
        "--params-file",
        str(_params(tmp_path / "p.yaml", net)),
    )
    assert r.returncode == 1, r.stdout + r.stderr
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and "network pipeline was never initialised" in lines[0]
    assert "Traceback" not in r.stderr and not (tmp_path / "out" / "enc").exists()
