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
    sim_cli.write_bag(run, d / "run_ticks", encoder_input="ticks")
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
        *bags,
        "--output",
        "out",
        "--calibration-bag",
        "cal",
        "--jobs",
        "2",
        cwd=d,
        params=data["params"],
    )
    after = {name: _tree_digest(d / name) for name in inputs}
    # the output of "run" read once for the tests that check it, before a test rewrites it
    run_out = d / "out" / "run"
    run_msgs = _read(run_out) if (run_out / "metadata.yaml").is_file() else {}
    return {"proc": out, "before": before, "after": after, "out": d / "out", "run_msgs": run_msgs}


@pytest.fixture(scope="module")
def encoder_ns(data: dict[str, Path]) -> set[int]:
    """The header stamps (ns) of the input bag "run"'s /joint_states, read once."""
    return {
        bag_io.time_ns(m) for _, _, _, m in bag_io.read_bag(data["dir"] / "run", ["/joint_states"])
    }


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


@pytest.mark.slow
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


@pytest.mark.slow
def test_inputs_are_byte_identical_afterwards(processed):
    assert processed["before"] == processed["after"]


@pytest.mark.slow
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


def _raw_messages(bag: Path) -> list[tuple[str, int, bytes]]:
    with replay.open_bag(bag) as reader:
        return [(c.topic, t, raw) for c, t, raw in reader.messages()]


def _read(bag: Path) -> dict[str, list[tuple[int, object]]]:
    out: dict[str, list[tuple[int, object]]] = {}
    for topic, _, t_ns, msg in bag_io.read_bag(bag):
        out.setdefault(topic, []).append((t_ns, msg))
    return out


@pytest.mark.slow
def test_output_bag_types_frames_and_stamps(processed, encoder_ns):
    bag = processed["out"] / "run"
    types = bag_io.bag_topics(bag)
    assert {t for t in types if t.endswith("/odom")} == METHOD_TOPICS
    assert all(types[t] == bag_io.ODOMETRY for t in METHOD_TOPICS)
    assert types["/smoothed/path"] == bag_io.PATH
    msgs = processed["run_msgs"]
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


@pytest.mark.slow
def test_csv_matches_the_bag(processed):
    d = processed["out"] / "run"
    with (d / "trajectory.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == replay.CSV_HEADER.split(",")
    msgs = processed["run_msgs"]  # the bag as written with the CSV read above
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


@pytest.mark.slow
def test_existing_output_kept_unless_overwrite(processed, data):
    d = data["dir"]
    target = processed["out"] / "run"
    digest = _tree_digest(target)
    # the two refusals write nothing: they run at once (the second core works meanwhile);
    # an output that would replace the input itself is refused even with --overwrite
    refusals = [
        subprocess.Popen(
            [str(EXE), "run", *args, "--ros-args", "--params-file", str(data["params"])],
            cwd=d,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for args in (["--output", "out"], ["--output", ".", "--overwrite"])
    ]
    try:
        (_, kept_err), (_, input_err) = (p.communicate(timeout=300) for p in refusals)
    finally:
        for p in refusals:
            if p.poll() is None:
                p.kill()
                p.wait()
    assert refusals[0].returncode == 1
    assert "exists already (use --overwrite" in kept_err and "Traceback" not in kept_err
    assert _tree_digest(target) == digest
    assert refusals[1].returncode == 1 and "input bag" in input_err
    assert (d / "run" / "metadata.yaml").is_file()
    proc = _postprocess(
        "run", "--output", "out", "--overwrite", "--no-progress", cwd=d, params=data["params"]
    )
    assert proc.returncode == 0, proc.stderr
    assert not (target / "calibrated").exists()
    assert "/calibrated/odom" not in bag_io.bag_topics(target)


@pytest.mark.slow
def test_bad_parameters_are_one_line(data, tmp_path):
    proc = subprocess.run(
        [
            str(EXE),
            str(data["dir"] / "run"),
            "--output",
            str(tmp_path),
            "--ros-args",
            "--params-file",
            str(data["params"]),
            "-p",
            "wheel_radius:=-1.0",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "wheel_radius" in proc.stderr
    assert not any(tmp_path.iterdir())


# ---------------------------------------------------------------- in-process pieces


def _settings(data):
    import yaml

    values = yaml.safe_load(data["params"].read_text())["/**"]["ros__parameters"]
    return params.settings_from_values(values)


@pytest.mark.slow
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


def _random_trajectory(rng, n, stamps=None, covariances=True):
    from rail_localization.methods import MethodTrajectory

    if stamps is None:
        stamps = (1_700_000_000 * 10**9 + np.cumsum(rng.integers(1, 10**7, n))).astype(np.int64)
    return MethodTrajectory(
        "rts",
        np.asarray(stamps, dtype=np.int64),
        rng.normal(size=n),
        rng.random(n),
        rng.normal(size=(n, 3)) * 1e6,
        rng.normal(size=(n, 4)),
        rng.normal(size=(n, 6, 6)) if covariances else None,
        rng.normal(size=n),
    )


@pytest.mark.parametrize("covariances", [True, False])
def test_odometry_encoder_gives_rosbags_bytes(covariances):
    rng = np.random.default_rng(0)
    enc = replay.OdometryEncoder("earth", "base_link")
    stamps = np.array([0, 1, 1_700_000_000_123_456_789, 2**31 * 10**9 - 1, 42], dtype=np.int64)
    m = _random_trajectory(rng, 5, stamps, covariances)
    blobs = enc.encode_trajectory(m)
    for i in range(5):
        msg = bag_io.odometry_msg(
            stamp=bag_io.time_from_ns(int(stamps[i])),
            frame_id="earth",
            child_frame_id="base_link",
            position=m.positions[i],
            quaternion=m.quaternions[i],
            pose_covariance=None if m.covariances is None else m.covariances[i],
            linear_velocity=[m.speed[i], 0.0, 0.0],
        )
        assert blobs[i].tobytes() == bytes(bag_io.TYPESTORE.serialize_cdr(msg, bag_io.ODOMETRY))


def test_path_decimation_keeps_ends_and_spacing():
    s = np.concatenate([np.linspace(0, 10, 1001), np.linspace(10, 5, 501)])
    keep = replay._decimate(s, 0.5)
    assert keep[0] == 0 and keep[-1] == len(s) - 1
    travel = np.concatenate([[0], np.cumsum(np.abs(np.diff(s)))])[keep]
    assert np.all(np.diff(travel)[:-1] >= 0.5 - 1e-9)
    assert 25 <= len(keep) <= 33


@pytest.mark.slow
def test_output_directory_is_the_rosbag2(processed):
    d = processed["out"] / "run_sqlite"  # an sqlite3 input gives an MCAP output
    names = sorted(p.name for p in d.iterdir())
    assert names == sorted(
        [
            "metadata.yaml",
            "run_sqlite.mcap",
            "trajectory.csv",
            "summary.json",
            "position_errors.png",
            "orientation_errors.png",
            "trajectory.png",
            "plan_view.png",
        ]
    )
    from rosbags.highlevel import AnyReader

    with AnyReader([d], default_typestore=bag_io.TYPESTORE) as reader:
        assert {c.topic for c in reader.connections} == METHOD_TOPICS | {"/smoothed/path"}


# ---------------------------------------------------------------- the fast paths


def _reference_replay(bag: Path, track, settings):
    """The per-message path: rosbags-deserialised messages, Pipeline + its pose stage, the live
    node's checks (as postprocess did before its batch path)."""
    from rail_localization.pipeline import Pipeline

    pl = Pipeline(track, settings.pipeline, record=True)
    if settings.initial_track_distance is not None:
        pl.initialise(s=settings.initial_track_distance)
    feed = replay._Feeder(pl, settings)
    est, ns_out, last = [], [], {}
    for topic, _, t_ns, msg in bag_io.read_bag(bag):
        if topic == "/joint_states":
            lj, rj = settings.left_wheel_joint, settings.right_wheel_joint
            i, j = list(msg.name).index(lj), list(msg.name).index(rj)
            st = msg.header.stamp
            ns = bag_io.time_ns(msg) if (st.sec or st.nanosec) else t_ns
            if ns < last.get(topic, -(2**63)):  # equal stamps pass, as live
                continue
            last[topic] = ns
            e = pl.on_joint_state(ns, float(msg.position[i]), float(msg.position[j]))
        elif topic.endswith("/ticks"):
            ns = t_ns
            wheel = "left" if "left" in topic else "right"
            if ns < last.get(topic, -(2**63)):  # equal stamps pass, as live
                continue
            last[topic] = ns
            e = pl.on_ticks(ns, wheel, int(msg.data))
        else:
            handler = {
                "/landmarks": feed.landmark,
                "/fix": feed.navsat,
                "/initialpose": feed.initial_pose,
            }.get(topic)
            if handler is not None:
                handler(msg, t_ns)
            continue
        if e is not None:
            est.append(pl.poses.build(e))
            ns_out.append(ns)
    return pl, est, np.array(ns_out)


@pytest.mark.slow
@pytest.mark.parametrize("name,encoder_input", [("run", "joint_state"), ("run_ticks", "ticks")])
def test_batch_replay_equals_the_per_message_pipeline(data, name, encoder_input):
    settings = dataclasses.replace(_settings(data), encoder_input=encoder_input)
    track = load_track(data["track"])
    bag = data["dir"] / name
    ref, est, ns = _reference_replay(bag, track, settings)
    res = replay.replay_bag(bag, track, settings)
    rec, ref_rec = res.recording, ref.recording.freeze()
    assert len(est) > 1000 and len(rec.fixes) >= 5
    np.testing.assert_array_equal(rec.stamps, ref_rec.stamps)
    np.testing.assert_array_equal(rec.increments, ref_rec.increments)
    assert rec.fixes == ref_rec.fixes
    assert (rec.s0, rec.init_stamp, rec.s0_variance, rec.s_min, rec.length) == (
        ref_rec.s0,
        ref_rec.init_stamp,
        ref_rec.s0_variance,
        ref_rec.s_min,
        ref_rec.length,
    )
    np.testing.assert_array_equal(res.filtered_s, [e.s for e in est])
    np.testing.assert_array_equal(res.filtered_sigma, [e.s_sigma for e in est])
    np.testing.assert_array_equal(res.filtered_speed, [e.speed for e in est])
    np.testing.assert_array_equal(res.stamps_ns, ns)
    assert [e.stamp_ns for e in est] == ns.tolist()  # each pose carries its input stamp
    assert repr(res.pipeline.diagnostics) == repr(ref.diagnostics)
    # batch poses of the filter's s = the per-message poses
    methods = replay.compute_methods(res, track, settings.pipeline)
    f = methods["filtered"]
    assert np.max(np.abs(f.positions - np.array([e.position for e in est]))) <= 1e-9
    from scipy.spatial.transform import Rotation

    q_ref = Rotation.from_quat([e.quaternion for e in est])
    angle = (q_ref.inv() * Rotation.from_quat(f.quaternions)).magnitude()
    assert np.degrees(angle).max() <= 1e-7
    np.testing.assert_allclose(f.covariances, [e.covariance for e in est], rtol=0, atol=1e-15)


def _odd_joint_states(settings) -> list[bytes]:
    """Messages off the fast path: other layouts, names, counts, byte order."""
    lj, rj = settings.left_wheel_joint, settings.right_wheel_joint
    msgs = [
        bag_io.joint_state_msg(stamp=5.0, names=[rj, lj], positions=[1.0, 2.0]),
        bag_io.joint_state_msg(
            stamp=6.0, names=[lj, "x", rj], positions=[3.0, 4.0, 5.0], velocities=[1.0, 1.0, 1.0]
        ),
        bag_io.joint_state_msg(stamp=7.0, names=[lj, "y"], positions=[3.0, 4.0]),
        bag_io.joint_state_msg(
            stamp=8.0, names=[lj, rj], positions=[np.nan, 4.0], frame_id="other"
        ),
    ]
    out = [bytes(bag_io.TYPESTORE.serialize_cdr(m, bag_io.JOINT_STATE)) for m in msgs]
    bad = bag_io.joint_state_msg(stamp=9.0, names=[lj, rj], positions=[1.0, 2.0])
    bad.position = np.array([1.0])  # mismatched lengths
    out.append(bytes(bag_io.TYPESTORE.serialize_cdr(bad, bag_io.JOINT_STATE)))
    big = bag_io.joint_state_msg(stamp=10.0, names=[lj, rj], positions=[6.0, 7.0])
    out.append(bytes(bag_io.TYPESTORE.serialize_cdr(big, bag_io.JOINT_STATE, little_endian=False)))
    return out


@pytest.mark.slow
def test_fast_decoding_equals_rosbags_and_falls_back(data):
    settings = _settings(data)
    lj, rj = settings.left_wheel_joint, settings.right_wheel_joint
    raw = replay.read_raw(data["dir"] / "run_ticks", "ticks")
    for topic, decode in (
        ("/front_left/ticks", replay.decode_int32),
        ("/front_right/ticks", replay.decode_int32),
    ):
        raws = raw.raws[raw.topic(topic)]
        ref = [int(bag_io.TYPESTORE.deserialize_cdr(r, bag_io.INT32).data) for r in raws]
        np.testing.assert_array_equal(decode(raws), ref)
    big = bytes(
        bag_io.TYPESTORE.serialize_cdr(bag_io.int32_msg(-5), bag_io.INT32, little_endian=False)
    )
    np.testing.assert_array_equal(replay.decode_int32([big, *raws[:3]]), [-5, *ref[:3]])
    raw = replay.read_raw(data["dir"] / "run", "joint_state")
    for variant in ("plain", "odd"):
        raws = list(raw.raws[raw.topic("/joint_states")])
        if variant == "odd":
            raws = raws[:50] + _odd_joint_states(settings) + raws[50:100]
        js = replay.decode_joint_states(raws, lj, rj)
        for i, r in enumerate(raws):
            m = bag_io.TYPESTORE.deserialize_cdr(r, bag_io.JOINT_STATE)
            assert (js.sec[i], js.nsec[i]) == (m.header.stamp.sec, m.header.stamp.nanosec)
            names = list(m.name)
            if len(m.position) != len(names):
                assert js.reason[i] == "joint_state_mismatched_lengths"
            elif lj not in names or rj not in names:
                assert js.reason[i] == "joint_state_missing_joint"
            else:
                got = (js.left[i], js.right[i])
                want = (m.position[names.index(lj)], m.position[names.index(rj)])
                np.testing.assert_array_equal(got, want)
                assert js.reason[i] == ("" if np.all(np.isfinite(want)) else "non_finite")
    truth_raws = [
        r for topic, _, r in _raw_messages(data["dir"] / "run") if topic == replay.GROUND_TRUTH
    ]
    extra = bag_io.odometry_msg(
        stamp=3.5, frame_id="map", child_frame_id="b", position=[1, 2, 3], quaternion=[0, 0, 0, 1]
    )
    odd = bytes(bag_io.TYPESTORE.serialize_cdr(extra, bag_io.ODOMETRY))
    for raws in (truth_raws, [*truth_raws[:20], odd]):
        ns, pos, quat = replay.decode_odometry(raws)
        for i, r in enumerate(raws):
            m = bag_io.TYPESTORE.deserialize_cdr(r, bag_io.ODOMETRY)
            _, p, q = bag_io.odometry_pose(m)
            assert ns[i] == bag_io.time_ns(m)
            np.testing.assert_array_equal(pos[i], p)
            np.testing.assert_array_equal(quat[i], q)


def test_mcap_writer_and_path_bytes_read_back(tmp_path):
    from rosbags.highlevel import AnyReader

    from rail_localization.mcap_bag import McapBagError, McapBagWriter

    rng = np.random.default_rng(4)
    enc = replay.OdometryEncoder("earth", "base_link")
    n = 4000  # several chunks
    trajs = [_random_trajectory(rng, n) for _ in range(2)]
    t = trajs[0].stamps_ns
    trajs[1] = dataclasses.replace(trajs[1], stamps_ns=t)
    st = t[::400]
    p, q = rng.normal(size=(len(st), 3)), rng.normal(size=(len(st), 4))
    path = replay.path_bytes("earth", st, p, q, stamp_ns=int(t[-1]))
    ref_path = bag_io.TYPESTORE.serialize_cdr(
        replay._path_msg("earth", st, p, q, int(t[-1])), bag_io.PATH
    )
    assert path == bytes(ref_path)
    out = tmp_path / "bag"
    first = bag_io.odometry_msg(
        stamp=0.0,
        frame_id="earth",
        child_frame_id="base_link",
        position=[1, 2, 3],
        quaternion=[0, 0, 0, 1],
    )
    with McapBagWriter(out, bag_io.TYPESTORE) as w:
        w.add_topic("/first", bag_io.ODOMETRY)
        w.write("/first", int(t[0]) - 1, bag_io.TYPESTORE.serialize_cdr(first, bag_io.ODOMETRY))
        w.add_topic("/a", bag_io.ODOMETRY)
        w.add_topic("/b", bag_io.ODOMETRY)
        w.add_topic("/path", bag_io.PATH)
        w.write_columns(["/a", "/b"], t, [enc.encode_trajectory(m) for m in trajs])
        with pytest.raises(McapBagError, match="non-decreasing"):
            w.write_columns(["/path"], t[:2][::-1], [np.zeros((2, 4), np.uint8)])
        with pytest.raises(McapBagError, match="non-decreasing"):
            w.write("/path", -1, path)
        # a later call may go back in time: readers merge the chunks by time
        w.add_topic("/late", bag_io.ODOMETRY)
        w.write("/late", int(t[5]), bag_io.TYPESTORE.serialize_cdr(first, bag_io.ODOMETRY))
        with pytest.raises(McapBagError, match="not added"):
            w.write("/nothing", int(t[-1]), path)
        w.write("/path", int(t[-1]), path)
    msgs = _read(out)
    assert len(msgs["/first"]) == 1 and len(msgs["/path"]) == 1
    for topic, m in (("/a", trajs[0]), ("/b", trajs[1])):
        assert [ti for ti, _ in msgs[topic]] == t.tolist()
        for k in (0, 1234, n - 1):
            msg = msgs[topic][k][1]
            assert bag_io.time_ns(msg) == t[k]
            np.testing.assert_array_equal(msg.pose.covariance, m.covariances[k].ravel())
            assert msg.twist.twist.linear.x == m.speed[k]
    # a time window goes through the chunk indexes
    with AnyReader([out], default_typestore=bag_io.TYPESTORE) as reader:
        conns = [c for c in reader.connections if c.topic == "/b"]
        got = [
            ti
            for _, ti, _ in reader.messages(
                connections=conns, start=int(t[1000]), stop=int(t[3000])
            )
        ]
    assert got == t[1000:3000].tolist()
    with AnyReader([out], default_typestore=bag_io.TYPESTORE) as reader:
        order = [ti for _, ti, _ in reader.messages()]
    assert order == sorted(order) and int(t[5]) in order and order[0] == int(t[0]) - 1
    meta = (out / "metadata.yaml").read_text()
    assert f"message_count: {2 * n + 3}" in meta
    with pytest.raises(McapBagError, match="exists already"), McapBagWriter(out, bag_io.TYPESTORE):
        pass


def test_csv_numbers_are_python_fixed_point():
    rng = np.random.default_rng(8)
    special = [0.0, -0.0, 1e-12, -1e-12, 0.5, -3.25, np.nan, np.inf]
    cases = [  # the CSV's columns: ECEF (4 decimals), s (6), quaternion and sigma (9)
        (rng.normal(scale=5e6, size=600), 4),
        (rng.uniform(-10.0, 5e4, size=600), 6),
        (rng.normal(size=600), 9),
        (rng.normal(size=100), 0),
    ]
    for v, d in cases:
        v = np.concatenate([v, special])
        got = ["".join(chr(c) for c in row if c) for row in replay._fixed(v, d)]
        same = 0
        for x, g in zip(v, got, strict=True):
            want = "nan" if not np.isfinite(x) else f"{x:.{d}f}"
            if want.startswith("-") and float(want) == 0.0:
                want = want[1:]  # no negative zero in the CSV
            same += g == want
            if g != want:  # only a (near) tie after scaling by 10^d may round the other way
                scaled = abs(x) * 10**d
                assert len(g) == len(want) and abs(float(g) - float(want)) <= 1.01 * 10**-d
                assert abs(scaled % 1 - 0.5) <= 4e-16 * scaled + 1e-12, (x, d, g, want)
        assert same >= 0.99 * len(v)
    stamps = np.array([0, 1, 1_700_000_000_123_456_789], dtype=np.int64)
    got = ["".join(chr(c) for c in row if c) for row in replay._stamp_chars(stamps)]
    assert got == ["0.000000000", "0.000000001", "1700000000.123456789"]


@pytest.mark.slow
def test_method_errors_are_evaluation_trajectory_errors(data):
    from rail_localization import evaluation

    settings = _settings(data)
    track = load_track(data["track"])
    res = replay.replay_bag(data["dir"] / "run", track, settings)
    methods = replay.compute_methods(res, track, settings.pipeline)
    ref = evaluation.Trajectory.from_arrays(*replay.read_ground_truth(data["dir"] / "run").arrays())
    mine = replay.method_errors(methods, ref)
    for name, m in methods.items():
        est = evaluation.Trajectory.from_arrays(m.stamps, m.positions, m.quaternions)
        want = evaluation.trajectory_errors(est, ref)
        for f in dataclasses.fields(want):
            np.testing.assert_array_equal(getattr(mine[name], f.name), getattr(want, f.name))


def _odom_fields(m) -> tuple:
    p, q = m.pose.pose.position, m.pose.pose.orientation
    lin, ang = m.twist.twist.linear, m.twist.twist.angular
    return (
        m.header.stamp.sec,
        m.header.stamp.nanosec,
        m.header.frame_id,
        m.child_frame_id,
        p.x,
        p.y,
        p.z,
        q.x,
        q.y,
        q.z,
        q.w,
        tuple(float(c) for c in m.pose.covariance),
        lin.x,
        lin.y,
        lin.z,
        ang.x,
        ang.y,
        ang.z,
        tuple(float(c) for c in m.twist.covariance),
    )


def _path_fields(m) -> tuple:
    poses = tuple(
        (
            ps.header.stamp.sec,
            ps.header.stamp.nanosec,
            ps.header.frame_id,
            ps.pose.position.x,
            ps.pose.position.y,
            ps.pose.position.z,
            ps.pose.orientation.x,
            ps.pose.orientation.y,
            ps.pose.orientation.z,
            ps.pose.orientation.w,
        )
        for ps in m.poses
    )
    return (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id, poses)


@pytest.mark.slow
def test_output_bag_reads_the_same_with_rosbags_and_the_mcap_library(processed):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    bag = processed["out"] / "run"
    fields = {bag_io.ODOMETRY: _odom_fields, bag_io.PATH: _path_fields}
    ours = []
    with AnyReader([bag], default_typestore=bag_io.TYPESTORE) as reader:
        for conn, t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            ours.append((conn.topic, t, fields[conn.msgtype](msg)))
    theirs = []
    with (bag / "run.mcap").open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == len(ours)
        for schema, channel, message, msg in reader.iter_decoded_messages(log_time_order=True):
            assert channel.message_encoding == "cdr" and schema.encoding == "ros2msg"
            theirs.append((channel.topic, message.log_time, fields[schema.name](msg)))
    assert len(ours) > 1000
    key = lambda m: (m[1], m[0])  # noqa: E731  (same time: any topic order)
    assert sorted(ours, key=key) == sorted(theirs, key=key)


@pytest.mark.slow
def test_output_stamps_are_the_encoder_stamps_exactly(processed, encoder_ns):
    """Issue 18.10: every output header stamp (and receive time) is an input encoder stamp."""
    inputs_ns = encoder_ns
    out = processed["run_msgs"]  # (as first written: a later test may rewrite the output)
    odom = [t for t in out if t.endswith("/odom")]
    assert len(odom) >= 4
    for topic in odom:
        stamps = [bag_io.time_ns(m) for _, m in out[topic]]
        assert len(stamps) > 1000
        assert set(stamps) <= inputs_ns, topic
        assert [t for t, _ in out[topic]] == stamps
