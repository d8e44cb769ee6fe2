"""Issue 18.9 and 12 (offline): faulty bag contents are repaired or reported, never silently;
a bag-contents fuzz test gives only documented one-line errors."""

from __future__ import annotations

import dataclasses
import shutil
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rail_localization import bag_io, offline, params, replay
from rail_localization.errors import RailLocalizationError
from rail_localization.nodes import simulate as sim_cli
from rail_localization.simulation import SimulationConfig, simulate
from rail_localization.track import load_track

CONFIG = SimulationConfig(
    seed=9, line_length=90.0, forward_distance=30.0, survey_spacing=10.0, stop_duration=1.0
)
Message = tuple[str, str, int, Any]


@pytest.fixture(scope="module")
def line(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    d = tmp_path_factory.mktemp("faults")
    run = simulate(CONFIG)
    track = sim_cli.write_track_file(run, d / "track.yaml")
    s0 = sim_cli.initial_track_distance(run, track)
    values = sim_cli.parameter_values(track_file=track, initial_track_distance=s0, config=CONFIG)
    sim_cli.write_bag(run, d / "clean", encoder_input="both")
    msgs = list(bag_io.read_bag(d / "clean"))
    return {
        "dir": d,
        "settings": params.settings_from_values(values),
        "values": values,
        "track": load_track(track),
        "msgs": msgs,
    }


def _write(path: Path, msgs: list[Message]) -> Path:
    shutil.rmtree(path, ignore_errors=True)
    with bag_io.BagWriter(path) as w:
        for topic, msgtype, t, msg in msgs:
            w.add_topic(topic, msgtype)
            w.write(topic, t, msg)
    return path


def _variant(line: dict[str, Any], name: str, edit: Callable[[list[Message]], list[Message]]):
    return _write(line["dir"] / name, edit(list(line["msgs"])))


def _replay(line: dict[str, Any], bag: Path, **changes: Any) -> replay.ReplayResult:
    s = dataclasses.replace(line["settings"], **changes)
    return replay.replay_bag(bag, line["track"], s)


def _joint_indices(msgs: list[Message]) -> list[int]:
    return [i for i, m in enumerate(msgs) if m[0] == "/joint_states"]


@pytest.mark.slow
def test_a_block_of_reversed_stamps_is_put_back_in_order(line):
    clean = _replay(line, line["dir"] / "clean")

    def reverse_block(msgs):
        js = _joint_indices(msgs)
        block = js[500:700]  # 2 s at 100 Hz, arriving in reverse order
        contents = [msgs[i][3] for i in block][::-1]
        for i, c in zip(block, contents, strict=True):
            msgs[i] = (*msgs[i][:3], c)
        return msgs

    res = _replay(line, _variant(line, "reversed", reverse_block))
    assert res.repaired["reordered"] > 100
    assert any("put back in stamp order" in w for w in res.warnings)
    assert res.report()["repaired_messages"]["reordered"] == res.repaired["reordered"]
    np.testing.assert_array_equal(res.stamps_ns, clean.stamps_ns)
    np.testing.assert_allclose(res.filtered_s, clean.filtered_s, atol=1e-9)


@pytest.mark.slow
def test_exact_duplicates_are_dropped_without_numpy_warnings(line):
    clean = _replay(line, line["dir"] / "clean")

    def duplicate(msgs):
        out = []
        for i, m in enumerate(msgs):
            out.append(m)
            if m[0] == "/joint_states" and 300 <= i < 900:
                out.append(m)
        return out

    bag = _variant(line, "duplicated", duplicate)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = _replay(line, bag)
    assert res.repaired["duplicate"] > 100
    assert res.report()["repaired_messages"]["duplicate"] == res.repaired["duplicate"]
    assert any("exact duplicates dropped" in w for w in res.warnings)
    np.testing.assert_array_equal(res.stamps_ns, clean.stamps_ns)
    np.testing.assert_array_equal(res.filtered_s, clean.filtered_s)


@pytest.mark.slow
def test_duplicated_ground_truth_is_evaluated_and_reported(line, tmp_path):
    def dup_truth(msgs):
        out = []
        for m in msgs:
            out.append(m)
            if m[0] == "/ground_truth/odom":
                out.append(m)
        return out

    bag = _variant(line, "dup_truth", dup_truth)
    report = offline.process_bag(bag, tmp_path / "out", line["settings"])
    assert report.summary is not None and report.summary["methods"]["smoothed"]
    assert any("ground-truth samples repeat a stamp" in w for w in report.warnings)
    assert report.summary["replay"]["warnings"] == list(report.warnings)


def test_a_right_counter_starting_late_is_reported(line):
    def late_right(msgs):
        t0 = msgs[0][2]
        return [m for m in msgs if not (m[0] == "/front_right/ticks" and m[2] < t0 + 5 * 10**8)]

    res = _replay(line, _variant(line, "late_right", late_right), encoder_input="ticks")
    assert any(
        "/front_right/ticks starts 0.50 s after /front_left/ticks" in w for w in res.warnings
    ), res.warnings


def test_wrong_joint_names_are_named(line):
    with pytest.raises(replay.ReplayError) as info:
        _replay(line, line["dir"] / "clean", left_wheel_joint="front_left_wheel")
    text = str(info.value)
    assert "joint front_left_wheel not in /joint_states; names seen: " in text
    assert sim_cli.LEFT_JOINT in text and "\n" not in text


def test_rejected_fixes_are_counted_with_their_reason(line, tmp_path):
    def far_landmarks(msgs):
        out = []
        for topic, mt, t, m in msgs:
            if topic == "/landmarks":
                m = bag_io.point_stamped_msg(
                    stamp=m.header.stamp,
                    frame_id=m.header.frame_id,
                    point=[m.point.x + 50.0, m.point.y, m.point.z],
                )
            out.append((topic, mt, t, m))
        return out

    res = _replay(line, _variant(line, "far", far_landmarks))
    rep = res.report()
    assert sum(rep["fixes_rejected"].values()) >= 1
    assert any("fixes rejected" in w and "no_landmark_near" in w for w in res.warnings)


def test_estimate_encoder_scale_on_a_recording():
    from rail_localization.pipeline import FixRecord, Recording

    inc = np.full(3000, 0.1)  # 300 m measured
    travel = np.concatenate([[0.0], np.cumsum(inc)])
    fixes = [
        FixRecord(i, i, 10.0 + 1.1 * travel[i], 1e-4, "landmark", False)
        for i in range(0, 3001, 300)
    ]
    fixes[3] = dataclasses.replace(fixes[3], s_obs=fixes[3].s_obs + 40.0)  # an outlier
    rec = Recording(10.0, 0.0, np.arange(3000.0), inc, fixes)
    est = replay.estimate_encoder_scale(rec)
    assert est is not None and est.scale == pytest.approx(1.1, abs=1e-9)
    assert est.radius_message(0.1).startswith(
        "wheel radius looks 10 % off: 0.110 m measured vs 0.100 m configured"
    )
    assert replay.estimate_encoder_scale(dataclasses.replace(rec, fixes=fixes[:1])) is None


# ---------------------------------------------------------------- fuzz


def _mutations(draw: Any, msgs: list[Message]) -> list[Message]:
    out = list(msgs)
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["drop", "dup", "swap", "nan", "stamp", "names", "cut"]))
        i = draw(st.integers(0, len(out) - 1))
        topic, mt, t, m = out[i]
        if kind == "drop":
            del out[i]
        elif kind == "dup":
            out.insert(i, out[i])
        elif kind == "swap" and i + 1 < len(out):
            nxt = out[i + 1]
            out[i], out[i + 1] = (nxt[0], nxt[1], t, nxt[3]), (topic, mt, nxt[2], m)
        elif kind == "cut":
            out = out[: max(1, i)]
        elif topic == "/joint_states":
            pos = np.array(m.position, dtype=float)
            names = list(m.name)
            if kind == "nan":
                pos[draw(st.integers(0, len(pos) - 1))] = draw(
                    st.sampled_from([np.nan, np.inf, -1e300, 1e12])
                )
            elif kind == "names":
                names = draw(st.sampled_from([[], ["x"], names[:1], [*names, "extra"]]))
                pos = np.resize(pos, draw(st.integers(0, 3)))
            stamp = m.header.stamp
            if kind == "stamp":
                stamp = bag_io.time_from_ns(
                    draw(st.sampled_from([0, 1, t - 3_600 * 10**9, t + 3_600 * 10**9]))
                )
            new = bag_io.joint_state_msg(
                stamp=stamp, names=[str(n) for n in names], positions=np.zeros(len(names))
            )
            new.position = np.resize(pos, len(pos))
            out[i] = (topic, mt, t, new)
    return out


@pytest.mark.slow
@settings(
    max_examples=12,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(data=st.data())
def test_fuzzed_bag_contents_give_results_or_one_documented_line(line, data):
    base = [m for m in line["msgs"] if m[0] != "/front_left/ticks" and m[0] != "/front_right/ticks"]
    base = base[: len(base) // 3]
    mutated = _mutations(data.draw, base)
    bag = _write(line["dir"] / "fuzz", mutated)
    out = line["dir"] / "fuzz_out"
    shutil.rmtree(out, ignore_errors=True)
    try:
        report = offline.process_bag(bag, out, line["settings"])
    except RailLocalizationError as exc:
        assert isinstance(exc, replay.ReplayError)
        assert "\n" not in str(exc) and str(exc)
        return
    assert report.summary is not None and "replay" in report.summary


@pytest.mark.slow
@pytest.mark.parametrize("radius_error", [0.2, -0.2, 0.1])
def test_a_wrong_wheel_radius_is_measured_from_the_fixes(tmp_path, radius_error):
    """Issue 12: fixes every ~300 m, wheel radius 10-20 % off: the smoothed result stays at
    the model floor and the measured radius is reported."""
    from rail_localization import evaluation

    config = SimulationConfig(
        seed=21,
        line_length=1000.0,
        forward_distance=900.0,
        speed=3.0,
        rate=20.0,
        landmarks=4,
        survey_spacing=20.0,
        radius_error=radius_error,
        slip_episodes=0,
        stop_duration=2.0,
    )
    run = simulate(config)
    track_path = sim_cli.write_track_file(run, tmp_path / "track.yaml")
    s0 = sim_cli.initial_track_distance(run, track_path)
    sim_cli.write_bag(run, tmp_path / "bag", encoder_input="joint_state")
    settings = params.settings_from_values(
        {
            "track_file": str(track_path),
            "wheel_radius": 0.1,
            "encoder_input": "joint_state",
            "left_wheel_joint": sim_cli.LEFT_JOINT,
            "right_wheel_joint": sim_cli.RIGHT_JOINT,
            "wheelbase": config.wheelbase,
            "initial_track_distance": s0,
        }
    )
    track = load_track(track_path)
    res, est = replay.replay_checked(tmp_path / "bag", track, settings)
    assert est is not None and est.scale == pytest.approx(1.0 + radius_error, abs=2e-3)
    pct = round(abs(radius_error) * 100)
    want = f"wheel radius looks {pct} % off: {0.1 * (1 + radius_error):.3f} m measured vs 0.100 m"
    assert res.warnings[0].startswith(want), res.warnings
    assert res.report()["encoder_scale_applied"] == pytest.approx(est.scale)
    methods = replay.compute_methods(res, track, settings.pipeline)
    truth = replay.read_ground_truth(tmp_path / "bag")
    ref = evaluation.Trajectory.from_arrays(*truth.arrays())
    errors = evaluation.method_errors(methods, ref)
    floor = evaluation.model_floor_rms(truth.arrays(), track, settings.pipeline)
    assert errors["smoothed"].stats()["position_rms_m"] <= floor + 0.01
    assert errors["rts"].stats()["position_rms_m"] <= floor + 0.01
