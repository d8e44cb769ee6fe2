"""postprocess on a design alignment: the CSV's station column, the map-frame topics of the
output bag and plan_view.png, read back from the files written."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rail_localization import bag_io, params
from rail_localization.design import load_design_alignment
from rail_localization.design.truth import DesignTruth
from rail_localization.mapframe import MapFrame
from rail_localization.nodes import simulate as sim_cli
from rail_localization.offline import process_bag
from rail_localization.simulation import SimulationConfig, simulate
from rail_localization.track import TrackModel, load_track

CONFIG = Path(__file__).resolve().parents[1] / "config"
DESIGN_TRACK = CONFIG / "design_line_track.yaml"
METHODS = ("dead_reckoning", "smoothed", "rts", "filtered")


@pytest.fixture(scope="module")
def design_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A 40 m simulated run on the bundled design line, post-processed with the design as
    the track, with and without a map datum."""
    d = tmp_path_factory.mktemp("design_run")
    track = load_track(DESIGN_TRACK)
    truth_line = DesignTruth(
        load_design_alignment(CONFIG / "design_line.xml", geoid_undulation=55.0)
    )
    config = SimulationConfig(
        line_length=truth_line.left_length,
        gauge=truth_line.gauge,
        start_distance=1500.0,
        forward_distance=40.0,
        stop_duration=1.0,
        initial_wait=2.0,
        final_wait=1.0,
        survey_model="trolley",
    )
    run = simulate(config, alignment=truth_line)
    sim_cli.write_bag(run, d / "run", encoder_input="joint_state")
    settings = params.settings_from_values(
        sim_cli.parameter_values(
            track_file=DESIGN_TRACK,
            initial_track_distance=sim_cli.initial_track_distance(run, DESIGN_TRACK),
            config=config,
        )
    )
    datum = (41.15, -8.61, 90.0)  # not the default datum: the bag must use the one given
    with_map = process_bag(
        d / "run", d / "map", settings, track=track, map_datum=datum, map_frame_id="mapx"
    )
    plain = process_bag(d / "run", d / "plain", settings, track=track)
    return {
        "track": track,
        "run": run,
        "datum": datum,
        "map": Path(with_map.output),
        "plain": Path(plain.output),
    }


def _read(bag: Path) -> dict[str, list[tuple[int, Any]]]:
    out: dict[str, list[tuple[int, Any]]] = {}
    for topic, _, t_ns, msg in bag_io.read_bag(bag):
        out.setdefault(topic, []).append((t_ns, msg))
    return out


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow
def test_station_column_is_the_design_chainage(design_run: dict[str, Any]) -> None:
    track: TrackModel = design_run["track"]
    assert track.has_stationing
    rows = _rows(design_run["plain"] / "trajectory.csv")
    assert list(rows[0])[-1] == "station"
    assert {r["method"] for r in rows} == set(METHODS)
    s = np.array([float(r["s"]) for r in rows])
    st = np.array([float(r["station"]) for r in rows])
    inside = (s >= 0) & (s <= track.length)
    assert inside.all()  # the run is well inside the 3 km line
    # s is rounded to 1 µm in the CSV; the station follows s at unit slope between equations
    np.testing.assert_allclose(st, np.asarray(track.station(s)), atol=2e-6)
    # and it is not s itself: the design's stationing starts elsewhere
    assert np.min(np.abs(st - s)) > 1.0


@pytest.mark.slow
def test_surveyed_track_has_no_station_column(tmp_path: Path) -> None:
    from rail_localization import outputs
    from rail_localization.methods import MethodTrajectory

    n = 5
    m = MethodTrajectory(
        "smoothed",
        np.arange(n, dtype=np.int64),
        np.linspace(0, 1, n),
        None,
        np.zeros((n, 3)),
        np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)),
        None,
        np.zeros(n),
    )
    surveyed = load_track(CONFIG / "demo_line_track.yaml")
    assert not surveyed.has_stationing
    outputs.write_csv(tmp_path / "a.csv", {"smoothed": m}, track=surveyed)
    assert (tmp_path / "a.csv").read_text().splitlines()[0] == outputs.CSV_HEADER
    outputs.write_csv(tmp_path / "b.csv", {"smoothed": m}, track_ids={"smoothed": list("abcab")})
    rows = _rows(tmp_path / "b.csv")
    assert [r["track"] for r in rows] == list("abcab")
    assert float(rows[2]["s"]) == 0.5


@pytest.mark.slow
def test_map_topics_frames_stamps_and_precision(design_run: dict[str, Any]) -> None:
    bag = design_run["map"]
    types = bag_io.bag_topics(bag)
    for m in METHODS:
        assert types[f"/map/{m}/odom"] == bag_io.ODOMETRY
        assert types[f"/{m}/navsat"] == "sensor_msgs/msg/NavSatFix"
    assert types["/rails"] == "visualization_msgs/msg/MarkerArray"
    assert types["/tf_static"] == "tf2_msgs/msg/TFMessage"
    msgs = _read(bag)
    paths = msgs["/smoothed/path"]
    assert len(paths) == 1 and paths[0][1].header.frame_id == "mapx"
    assert {p.header.frame_id for p in paths[0][1].poses} == {"mapx"}
    ((t_tf, tf),) = msgs["/tf_static"]
    tr = tf.transforms[0]
    assert (tr.header.frame_id, tr.child_frame_id) == ("earth", "mapx")
    frame = MapFrame(design_run["datum"])
    np.testing.assert_allclose(
        [tr.transform.translation.x, tr.transform.translation.y, tr.transform.translation.z],
        frame.origin,
        atol=1e-6,
    )
    for m in METHODS:
        earth = msgs[f"/{m}/odom"]
        local = msgs[f"/map/{m}/odom"]
        assert [t for t, _ in local] == [t for t, _ in earth]  # exact ns receive times
        assert all(bag_io.time_ns(msg) == t for t, msg in local)  # header = receive time
        assert {msg.header.frame_id for _, msg in local} == {"mapx"}
        assert t_tf <= local[0][0]
        pe = np.array(
            [
                [o.pose.pose.position.x, o.pose.pose.position.y, o.pose.pose.position.z]
                for _, o in earth
            ]
        )
        pm = np.array(
            [
                [o.pose.pose.position.x, o.pose.pose.position.y, o.pose.pose.position.z]
                for _, o in local
            ]
        )
        assert np.max(np.linalg.norm(pm - frame.to_map(pe), axis=1)) <= 1e-4
        assert np.max(np.linalg.norm(pm, axis=1)) < 8000.0
    # position error topics: the bag has ground truth
    assert "/smoothed/position_error" in types
    errs = np.array([msg.data for _, msg in msgs["/smoothed/position_error"]])
    summary = json.loads((design_run["map"] / "summary.json").read_text())
    assert np.max(errs) <= summary["methods"]["smoothed"]["position_max_m"] + 1e-9
    # no map topics without a datum; the path stays in earth
    plain = bag_io.bag_topics(design_run["plain"])
    assert not any(t.startswith("/map/") for t in plain) and "/rails" not in plain
    ((_, p),) = _read(design_run["plain"])["/smoothed/path"]
    assert p.header.frame_id == "earth"


@pytest.mark.slow
def test_foxglove_layout_topics_are_in_the_output_bag(design_run: dict[str, Any]) -> None:
    layout = json.loads((CONFIG / "foxglove_layout.json").read_text())
    panels = layout["configById"]
    topics = bag_io.bag_topics(design_run["map"])
    three_d = next(v for k, v in panels.items() if k.startswith("3D!"))
    assert set(three_d["topics"]) <= set(topics)
    geo = next(v for k, v in panels.items() if k.startswith("map!"))
    assert topics[geo["followTopic"]] == "sensor_msgs/msg/NavSatFix"
    for key in (k for k in panels if k.startswith("Plot!")):
        for p in panels[key]["paths"]:
            topic = p["value"].rsplit(".", 1)[0]
            assert topic in topics, topic


@pytest.mark.slow
def test_plan_view_png_is_written_with_and_without_datum(design_run: dict[str, Any]) -> None:
    from PIL import Image

    for d in (design_run["map"], design_run["plain"]):
        png = d / "plan_view.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        with Image.open(png) as im:
            w, h = im.size
            assert w > 800 and h > 400  # the zoom panel is there (ground truth)
            rgb = np.asarray(im.convert("RGB"), dtype=int)
        # not a blank figure: coloured pixels (rails, the error colour map)
        sat = rgb.max(axis=2) - rgb.min(axis=2)
        assert np.count_nonzero(sat > 80) > 500
