"""The `simulate` command: help, one-line errors, the bag read back with rosbags, determinism."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader

from rail_localization import bag_io
from rail_localization.nodes.simulate import main, regenerate_config

pytestmark = pytest.mark.slow  # subprocess runs of the simulate executable

ROOT = Path(__file__).resolve().parents[1]
# A short run: 30 m out and back on a 100 m line (about 8 000 samples).
SHORT = [
    "--length",
    "100",
    "--start-distance",
    "5",
    "--forward-distance",
    "30",
    "--stop",
    "1",
    "--survey-spacing",
    "10",
]

CONTRACT_TYPES = {
    "/joint_states": "sensor_msgs/msg/JointState",
    "/front_left/ticks": "std_msgs/msg/Int32",
    "/front_right/ticks": "std_msgs/msg/Int32",
    "/landmarks": "geometry_msgs/msg/PointStamped",
    "/fix": "sensor_msgs/msg/NavSatFix",
    "/ground_truth/odom": "nav_msgs/msg/Odometry",
}


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "rail_localization.nodes.simulate", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )


def _raw(bag: Path) -> list[tuple[str, int, bytes]]:
    with AnyReader([bag], default_typestore=bag_io.TYPESTORE) as r:
        return [(c.topic, t, bytes(raw)) for c, t, raw in r.messages()]


@pytest.fixture(scope="module")
def short_bag(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("sim")
    rc = main(
        [
            "--output",
            str(d / "run"),
            "--params-output",
            str(d / "line.yaml"),
            "--seed",
            "9",
            "--slip",
            "0",  # slip is tested in test_simulation; here the distance is exact
            "--quiet",
            *SHORT,
        ]
    )
    assert rc == 0
    return d


def test_help_works_without_ros():
    code = (
        "import sys\n"
        "from rail_localization.nodes import simulate\n"
        "try:\n    simulate.main(['--help'])\nexcept SystemExit as e:\n    assert e.code == 0\n"
        "assert 'rclpy' not in sys.modules, 'simulate imported rclpy'\n"
    )
    p = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=ROOT
    )
    assert p.returncode == 0, p.stderr
    for opt in (
        "--output",
        "--track-output",
        "--seed",
        "--storage",
        "--encoder-input",
        "--slip",
        "--origin",
    ):
        assert opt in p.stdout


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--bogus"], "unrecognized arguments"),
        (["--storage", "zip", "--output", "x"], "invalid choice"),
        ([], "--output"),
        (["--output", "nowhere/x", "--speed", "-1"], "speed"),
        (["--output", "nowhere/x", "--forward-distance", "900"], "beyond the surveyed line"),
    ],
)
def test_bad_options_give_one_line_and_exit_2(args, needle, capsys, monkeypatch, tmp_path):
    """In-process `main` (the console script's own entry point); the executable itself gives
    the same one line in `test_bad_option_from_the_command_line`."""
    monkeypatch.chdir(tmp_path)
    try:
        code = main(args)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert needle in lines[0] and "Traceback" not in err
    assert not (tmp_path / "nowhere").exists()


def test_bad_option_from_the_command_line():
    p = _cli("--output", "nowhere/x", "--forward-distance", "900")
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith("simulate: error: ") and "beyond the surveyed line" in lines[0]
    assert "Traceback" not in p.stderr
    assert not (ROOT / "nowhere").exists()


def test_bag_reads_back_with_the_contract_topics_and_types(short_bag):
    bag = short_bag / "run"
    assert bag_io.bag_topics(bag) == CONTRACT_TYPES
    counts: dict[str, int] = {}
    first: dict[str, object] = {}
    last_t = -1
    for topic, _, t, msg in bag_io.read_bag(bag):
        counts[topic] = counts.get(topic, 0) + 1
        first.setdefault(topic, msg)
        assert t >= last_t  # written in time order
        last_t = t
    n = counts["/ground_truth/odom"]
    assert n > 5000
    assert (
        counts["/joint_states"] == counts["/front_left/ticks"] == counts["/front_right/ticks"] == n
    )
    assert counts["/landmarks"] == 2 * 5 and counts["/fix"] == 1
    js = first["/joint_states"]
    assert js.name == ["front_left_wheel_joint", "front_right_wheel_joint"]
    gt = first["/ground_truth/odom"]
    assert (gt.header.frame_id, gt.child_frame_id) == ("earth", "base_link")
    assert (
        np.linalg.norm([gt.pose.pose.position.x, gt.pose.pose.position.y, gt.pose.pose.position.z])
        > 6.3e6
    )
    assert first["/landmarks"].header.frame_id == "base_link"
    fix = first["/fix"]
    assert fix.position_covariance_type == 3 and fix.position_covariance[0] > 0
    assert 41.0 < fix.latitude < 41.3 and -8.8 < fix.longitude < -8.4


def test_encoder_stamps_and_receive_times_agree_and_ticks_match_angles(short_bag):
    js = [(t, m) for _, _, t, m in bag_io.read_bag(short_bag / "run", ["/joint_states"])]
    ticks = [m.data for _, _, _, m in bag_io.read_bag(short_bag / "run", ["/front_left/ticks"])]
    assert all(bag_io.time_ns(m) == t for t, m in js)
    dt = np.diff([t for t, _ in js])
    assert set(dt.tolist()) == {10_000_000}
    angles = np.array([m.position[0] for _, m in js])
    np.testing.assert_allclose(angles * 16000 / (2 * np.pi), ticks, atol=1e-6)
    # distance rolled out: 30 m × nominal/true radius (no slip), then back
    d = (angles - angles[0]) * 0.1
    assert d.max() == pytest.approx(30.0 / 1.003, abs=1e-4)
    assert d[-1] == pytest.approx(0.0, abs=1e-4)


def test_params_and_track_files_follow_the_contract(short_bag):
    from rail_localization.track import load_track

    doc = yaml.safe_load((short_bag / "line.yaml").read_text())
    p = doc["/**"]["ros__parameters"]
    assert set(p) == {
        "track_file",
        "wheel_radius",
        "ticks_per_revolution",
        "encoder_input",
        "left_wheel_joint",
        "right_wheel_joint",
        "wheelbase",
        "initial_track_distance",
        "frame_id",
        "child_frame_id",
    }
    assert (
        Path(p["track_file"]).is_absolute()
        and Path(p["track_file"]) == (short_bag / "run_track.yaml").resolve()
    )
    assert (p["wheel_radius"], p["ticks_per_revolution"], p["encoder_input"]) == (
        0.1,
        16000,
        "joint_state",
    )
    assert (p["frame_id"], p["child_frame_id"], p["wheelbase"]) == ("earth", "base_link", 1.0)
    track = load_track(p["track_file"])
    assert [lm.id for lm in track.landmarks] == ["T1", "T2", "T3", "T4", "T5"]
    assert p["initial_track_distance"] == pytest.approx(5.0, abs=0.1)  # start at true s = 5 m
    # the start position projects onto the model at that distance
    _, _, _, gt = next(bag_io.read_bag(short_bag / "run", ["/ground_truth/odom"]))
    pos = gt.pose.pose.position
    assert float(track.project(np.array([pos.x, pos.y, pos.z]))) == pytest.approx(
        p["initial_track_distance"], abs=1e-5
    )


def test_existing_output_is_refused_and_overwrite_replaces_it(short_bag):
    before = _raw(short_bag / "run")
    p = _cli("--output", str(short_bag / "run"), *SHORT)
    assert p.returncode == 2 and "exists" in p.stderr
    assert _raw(short_bag / "run") == before
    assert (
        main(["--output", str(short_bag / "run"), "--overwrite", "--seed", "10", "--quiet", *SHORT])
        == 0
    )
    assert _raw(short_bag / "run") != before
    assert not [x for x in short_bag.iterdir() if x.name.startswith(".")]  # no temporary left


def test_same_seed_identical_messages_different_seed_different(tmp_path):
    args = [*SHORT, "--forward-distance", "10", "--encoder-input", "ticks", "--quiet"]
    for name, seed in (("a", "3"), ("b", "3"), ("c", "4")):
        assert main(["--output", str(tmp_path / name), "--seed", seed, *args]) == 0
    a, b, c = (_raw(tmp_path / n) for n in "abc")
    assert a == b
    assert [m[:2] for m in a] == [m[:2] for m in c]  # same stamps and topics
    assert a != c
    assert "/joint_states" not in {m[0] for m in a}
    assert (tmp_path / "a_track.yaml").read_text() == (tmp_path / "b_track.yaml").read_text()


def test_sqlite3_storage_and_tick_wrap(tmp_path):
    off = 2**31 - 20_000  # the wheels start at a random angle: < 16 000 ticks
    rc = main(
        [
            "--output",
            str(tmp_path / "w"),
            "--storage",
            "sqlite3",
            "--tick-offset",
            str(off),
            "--quiet",
            *SHORT,
            "--forward-distance",
            "10",
        ]
    )
    assert rc == 0
    assert any(f.suffix == ".db3" for f in (tmp_path / "w").iterdir())
    ticks = np.array(
        [m.data for _, _, _, m in bag_io.read_bag(tmp_path / "w", ["/front_left/ticks"])]
    )
    assert ticks.min() < 0 < ticks.max()  # wrapped through 2^31
    unwrapped = np.cumsum(np.concatenate([[0], (np.diff(ticks) + 2**31) % 2**32 - 2**31]))
    assert unwrapped.max() * 2 * np.pi * 0.1 / 16000 == pytest.approx(10 / 1.003, abs=0.05)


def test_bundled_config_is_what_the_generator_writes(tmp_path):
    from rail_localization.track import load_track

    track, params = regenerate_config(tmp_path)
    bundled = ROOT / "config"
    new_doc = yaml.safe_load(track.read_text())
    old_doc = yaml.safe_load((bundled / "demo_line_track.yaml").read_text())
    for key in ("left_rail", "right_rail"):
        np.testing.assert_allclose(new_doc[key], old_doc[key], atol=1e-6)
    new_p = yaml.safe_load(params.read_text())["/**"]["ros__parameters"]
    old_p = yaml.safe_load((bundled / "demo_line.yaml").read_text())["/**"]["ros__parameters"]
    assert set(new_p) == set(old_p)
    for k, v in old_p.items():
        assert new_p[k] == (pytest.approx(v, abs=1e-5) if isinstance(v, float) else v)
    assert old_p["track_file"] == "demo_line_track.yaml"
    assert load_track(bundled / "demo_line_track.yaml").length > 250.0
