"""`postprocess` end to end on short simulated bags: accuracy, outputs, bad inputs, safety."""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rail_localization import bag_io, params, replay
from rail_localization.nodes import simulate as sim_cli
from rail_localization.simulation import SimulatedRun, SimulationConfig, simulate
from rail_localization.track import load_track

EXE = Path(sys.executable).parent / "postprocess"
CONFIG = SimulationConfig(
    seed=7,
    line_length=120.0,
    forward_distance=60.0,
    survey_sigma=0.002,  # a dense, good survey: the model floor stays far below the DR error
    survey_spacing=10.0,
    radius_error=0.02,
    stop_duration=4.0,
)
METHOD_TOPICS = {
    "/dead_reckoning/odom",
    "/smoothed/odom",
    "/rts/odom",
    "/filtered/odom",
    "/calibrated/odom",
}


def _head(run: SimulatedRun, s_max: float) -> SimulatedRun:
    """The run up to where it first reaches ``s_max``: a short forward calibration run."""
    k = int(np.argmax(run.truth.s >= s_max))
    t_end = run.truth.stamps[k - 1]

    def cut(obj, n):  # every per-sample array field sliced to n samples
        return dataclasses.replace(
            obj,
            **{
                f.name: getattr(obj, f.name)[:n]
                for f in dataclasses.fields(obj)
                if isinstance(getattr(obj, f.name), np.ndarray)
            },
        )

    det, fx = run.detections, run.fixes
    dm, fm = det.stamps <= t_end, fx.stamps <= t_end
    return dataclasses.replace(
        run,
        truth=cut(run.truth, k),
        encoders=cut(run.encoders, k),
        detections=dataclasses.replace(
            det,
            stamps=det.stamps[dm],
            ids=tuple(i for i, m in zip(det.ids, dm, strict=True) if m),
            points=det.points[dm],
            points_true=det.points_true[dm],
        ),
        fixes=dataclasses.replace(fx, stamps=fx.stamps[fm], lla=fx.lla[fm]),
    )


def _tree_digest(path: Path) -> dict[str, str]:
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    return {str(p): hashlib.sha256(p.read_bytes()).hexdigest() for p in files}


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("pp")
    run = simulate(CONFIG)
    track = sim_cli.write_track_file(run, d / "line_track.yaml")
    s0 = sim_cli.initial_track_distance(run, track)
    sim_cli.write_params_file(
        d / "line.yaml", track_file=str(track), initial_track_distance=s0, config=CONFIG
    )
    sim_cli.write_bag(run, d / "run", encoder_input="joint_state")
    sim_cli.write_bag(run, d / "run_sqlite", storage="sqlite3", encoder_input="joint_state")
    # calibration: another drive on the same line (other speed and slips), first 30 m only
    cal = simulate(dataclasses.replace(CONFIG, speed=0.7, slip_episodes=2))
    sim_cli.write_bag(_head(cal, 52.0), d / "cal", encoder_input="joint_state")
    # bad inputs
    shutil.copytree(d / "run", d / "truncated")
    mcap = next((d / "truncated").glob("*.mcap"))
    os.truncate(mcap, mcap.stat().st_size // 2)
    with bag_io.BagWriter(d / "noenc") as w:
        w.add_topic("/landmarks", bag_io.POINT_STAMPED)
        w.write(
            "/landmarks", 1, bag_io.point_stamped_msg(stamp=1e-9, frame_id="b", point=[1, 2, 3])
        )
    with bag_io.BagWriter(d / "wrongtype") as w:
        w.add_topic("/joint_states", bag_io.INT32)
        w.write("/joint_states", 1, bag_io.int32_msg(3))
    return {"dir": d, "params": d / "line.yaml", "track": track}


def _postprocess(*args: str, cwd: Path, params: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(EXE), *args, "--ros-args", "--params-file", str(params)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.fixture(scope="module")
def processed(data: dict[str, Path]) -> dict[str, object]:
    """One invocation over good and bad bags, two worker processes."""
    d = data["dir"]
    inputs = ["run", "run_sqlite", "cal", "truncated", "noenc", "wrongtype"]
    before = {name: _tree_digest(d / name) for name in inputs}
    bags = ["run", "run_sqlite", "missing_bag", "truncated", "noenc", "wrongtype"]
    out = _postprocess(
        *bags, "--output", "out", "--calibration-bag", "cal", "--jobs", "2",
        cwd=d, params=data["params"],
    )  # fmt: skip
    after = {name: _tree_digest(d / name) for name in inputs}
    return {"proc": out, "before": before, "after": after, "out": d / "out"}


def test_help_starts_no_ros():
    code = (
        "import sys\nfrom rail_localization.nodes import postprocess as p\n"
        "try:\n    p.main(['--help'])\nexcept SystemExit as e:\n    print('exit', e.code)\n"
        "print('rclpy loaded' if 'rclpy' in sys.modules else 'no rclpy')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert "usage: postprocess BAG" in out.stdout
    assert "--calibration-bag" in out.stdout and "--overwrite" in out.stdout
    assert "exit 0" in out.stdout and "no rclpy" in out.stdout


def test_bad_bags_fail_one_line_each_and_the_good_ones_finish(processed):
    proc = processed["proc"]
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("postprocess: error:")]
    assert len(errors) == 4, proc.stderr
    text = "\n".join(errors)
    assert "missing_bag: no such bag" in text
    assert "truncated" in text and ("cannot read" in text or "corrupt" in text)
    assert "no encoder topic /joint_states" in text and "the bag has: /landmarks" in text
    assert "/joint_states has type std_msgs/msg/Int32, expected sensor_msgs/msg/JointState" in text
    assert "calibration: encoder scale" in proc.stdout
    for name in ("run", "run_sqlite"):
        assert (processed["out"] / name / "trajectory.csv").is_file()
    for name in ("truncated", "noenc", "wrongtype", "missing_bag"):
        assert not (processed["out"] / name).exists()
    assert not [p for p in processed["out"].iterdir() if p.name.startswith(".")]  # no temp left


def test_inputs_are_byte_identical_afterwards(processed):
    assert processed["before"] == processed["after"]


def test_smoothing_beats_dead_reckoning_tenfold_and_calibration_lies_between(processed):
    for name in ("run", "run_sqlite"):
        summary = json.loads((processed["out"] / name / "summary.json").read_text())
        rms = {k: v["position_rms_m"] for k, v in summary["methods"].items()}
        assert set(rms) == {"dead_reckoning", "smoothed", "rts", "filtered", "calibrated"}
        assert rms["smoothed"] * 10 <= rms["dead_reckoning"], rms
        assert rms["rts"] * 10 <= rms["dead_reckoning"], rms
        assert rms["smoothed"] < rms["calibrated"] < rms["dead_reckoning"], rms
        assert summary["model_floor_rms_m"] <= rms["smoothed"] + 1e-9
    for png in ("position_errors.png", "orientation_errors.png"):
        assert (processed["out"] / "run" / png).stat().st_size > 1000


def _read(bag: Path) -> dict[str, list[tuple[int, object]]]:
    out: dict[str, list[tuple[int, object]]] = {}
    for topic, _, t_ns, msg in bag_io.read_bag(bag):
        out.setdefault(topic, []).append((t_ns, msg))
    return out


def test_output_bag_types_frames_and_stamps(processed, data):
    bag = processed["out"] / "run" / replay.BAG_NAME
    types = bag_io.bag_topics(bag)
    assert {t for t in types if t.endswith("/odom")} == METHOD_TOPICS
    assert all(types[t] == bag_io.ODOMETRY for t in METHOD_TOPICS)
    assert types["/smoothed/path"] == bag_io.PATH
    msgs = _read(bag)
    encoder_ns = {
        bag_io.time_ns(m) for _, _, _, m in bag_io.read_bag(data["dir"] / "run", ["/joint_states"])
    }
    counts = {len(msgs[t]) for t in METHOD_TOPICS}
    assert len(counts) == 1 and counts.pop() > 0.9 * len(encoder_ns)
    for topic in METHOD_TOPICS:
        for t_ns, m in msgs[topic][::500]:
            assert m.header.frame_id == "earth" and m.child_frame_id == "base_link"
            assert bag_io.time_ns(m) == t_ns and t_ns in encoder_ns
    rts_cov = np.array([m.pose.covariance for _, m in msgs["/rts/odom"]]).reshape(-1, 6, 6)
    assert np.all(np.linalg.eigvalsh(rts_cov[::100]) > -1e-12)
    assert np.all(rts_cov[:, 0, 0] > 0)
    dr_cov = np.array([m.pose.covariance for _, m in msgs["/dead_reckoning/odom"][:10]])
    assert not np.any(dr_cov)
    ((_, path),) = msgs["/smoothed/path"]
    assert path.header.frame_id == "earth" and len(path.poses) > 100
    assert all(p.header.frame_id == "earth" for p in path.poses)


def test_csv_matches_the_bag(processed):
    d = processed["out"] / "run"
    with (d / "trajectory.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == replay.CSV_HEADER.split(",")
    msgs = _read(d / replay.BAG_NAME)
    for method in ("smoothed", "rts", "calibrated"):
        mine = [r for r in rows if r["method"] == method]
        odom = msgs[f"/{method}/odom"]
        assert len(mine) == len(odom)
        for r, (t_ns, m) in list(zip(mine, odom, strict=True))[::97]:
            sec, nsec = r["stamp"].split(".")
            assert int(sec) * 10**9 + int(nsec) == t_ns
            p = m.pose.pose.position
            assert [float(r[k]) for k in "xyz"] == pytest.approx([p.x, p.y, p.z], abs=1e-4)
            q = m.pose.pose.orientation
            got = [float(r[k]) for k in ("qx", "qy", "qz", "qw")]
            assert got == pytest.approx([q.x, q.y, q.z, q.w], abs=1e-8)
            if method == "rts":
                # position block = σ_s² t tᵀ + σ_ct² (I − t tᵀ): trace = σ_s² + 2 σ_ct²
                trace = np.trace(np.reshape(m.pose.covariance, (6, 6))[:3, :3])
                ct = params.SPECS["cross_track_sigma"].default
                assert float(r["s_sigma"]) ** 2 == pytest.approx(trace - 2 * ct**2, rel=1e-3)
            else:
                assert r["s_sigma"] == "nan"


def test_existing_output_kept_unless_overwrite(processed, data):
    d = data["dir"]
    target = processed["out"] / "run"
    digest = _tree_digest(target)
    proc = _postprocess("run", "--output", "out", cwd=d, params=data["params"])
    assert proc.returncode == 1
    assert "exists already (use --overwrite" in proc.stderr and "Traceback" not in proc.stderr
    assert _tree_digest(target) == digest
    proc = _postprocess(
        "run", "--output", "out", "--overwrite", "--no-progress", cwd=d, params=data["params"]
    )
    assert proc.returncode == 0, proc.stderr
    assert not (target / "calibrated").exists()
    assert "/calibrated/odom" not in bag_io.bag_topics(target / replay.BAG_NAME)
    # an output that would replace the input itself is refused even with --overwrite
    proc = _postprocess("run", "--output", ".", "--overwrite", cwd=d, params=data["params"])
    assert proc.returncode == 1 and "input bag" in proc.stderr
    assert (d / "run" / "metadata.yaml").is_file()


def test_bad_parameters_are_one_line(data, tmp_path):
    proc = subprocess.run(
        [str(EXE), str(data["dir"] / "run"), "--output", str(tmp_path), "--ros-args",
         "--params-file", str(data["params"]), "-p", "wheel_radius:=-1.0"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "wheel_radius" in proc.stderr
    assert not any(tmp_path.iterdir())


# ---------------------------------------------------------------- in-process pieces


def _settings(data):
    import yaml

    values = yaml.safe_load(data["params"].read_text())["/**"]["ros__parameters"]
    return params.settings_from_values(values)


def test_replay_errors_name_the_problem(data):
    settings = _settings(data)
    track = load_track(data["track"])
    d = data["dir"]
    with pytest.raises(replay.ReplayError, match="no such bag"):
        replay.replay_bag(d / "nothing_here", track, settings)
    with pytest.raises(replay.ReplayError, match=r"the bag has: /landmarks \(geometry_msgs"):
        replay.replay_bag(d / "noenc", track, settings)
    ticks = dataclasses.replace(settings, encoder_input="ticks")
    with pytest.raises(replay.ReplayError, match="no encoder topic /front_left/ticks"):
        replay.replay_bag(d / "run", track, ticks)
    uninit = dataclasses.replace(settings, initial_track_distance=None)
    with pytest.raises(replay.ReplayError, match="never initialised"):
        _no_init(d, track, uninit)


def _no_init(d: Path, track, settings) -> None:
    with bag_io.BagWriter(d / "js_only", overwrite=True) as w:
        w.add_topic("/joint_states", bag_io.JOINT_STATE)
        for i in range(5):
            w.write(
                "/joint_states",
                (i + 1) * 10**7,
                bag_io.joint_state_msg(
                    stamp=(i + 1) * 0.01,
                    names=[settings.left_wheel_joint, settings.right_wheel_joint],
                    positions=[0.01 * i, 0.01 * i],
                ),
            )
    replay.replay_bag(d / "js_only", track, settings)


def test_odometry_encoder_gives_rosbags_bytes():
    rng = np.random.default_rng(0)
    enc = replay.OdometryEncoder("earth", "base_link")
    values = rng.normal(size=(5, 85))
    stamps = np.array([0, 1, 1_700_000_000_123_456_789, 2**31 * 10**9 - 1, 42], dtype=np.int64)
    blobs = enc.encode(stamps, values)
    for i in range(5):
        v = values[i]
        msg = bag_io.odometry_msg(
            stamp=0.0, frame_id="earth", child_frame_id="base_link", position=v[:3],
            quaternion=v[3:7], pose_covariance=v[7:43], linear_velocity=v[43:46],
            angular_velocity=v[46:49], twist_covariance=v[49:],
        )  # fmt: skip
        msg.header.stamp = bag_io.time_from_ns(int(stamps[i]))
        assert blobs[i].tobytes() == bytes(bag_io.TYPESTORE.serialize_cdr(msg, bag_io.ODOMETRY))


def test_path_decimation_keeps_ends_and_spacing():
    s = np.concatenate([np.linspace(0, 10, 1001), np.linspace(10, 5, 501)])
    keep = replay._decimate(s, 0.5)
    assert keep[0] == 0 and keep[-1] == len(s) - 1
    travel = np.concatenate([[0], np.cumsum(np.abs(np.diff(s)))])[keep]
    assert np.all(np.diff(travel)[:-1] >= 0.5 - 1e-9)
    assert 25 <= len(keep) <= 33
