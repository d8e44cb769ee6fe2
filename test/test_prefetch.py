"""`prefetch.EncoderPrefetch`: the encoder stream read in a worker is the one read inline,
its failures are the inline read's one-line errors, and `offline.process_bag` given it
writes the same outputs."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rail_localization import bag_reader, offline, params
from rail_localization.nodes import simulate as sim_cli
from rail_localization.prefetch import EncoderPrefetch
from rail_localization.simulation import SimulationConfig, simulate
from rail_localization.track import load_track

CONFIG = SimulationConfig(
    seed=4, line_length=90.0, forward_distance=30.0, survey_spacing=10.0, stop_duration=1.0
)


@pytest.fixture(scope="module")
def line(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    d = tmp_path_factory.mktemp("prefetch")
    run = simulate(CONFIG)
    track = sim_cli.write_track_file(run, d / "track.yaml")
    s0 = sim_cli.initial_track_distance(run, track)
    values = sim_cli.parameter_values(track_file=track, initial_track_distance=s0, config=CONFIG)
    sim_cli.write_bag(run, d / "run", encoder_input="joint_state")
    return {
        "dir": d,
        "settings": params.settings_from_values(values),
        "track": load_track(track),
    }


def _same_raw(a: bag_reader.RawBag, b: bag_reader.RawBag) -> None:
    assert a.path == b.path and a.topics == b.topics and a.joints == b.joints
    assert a.raws == b.raws
    for x, y in zip(a.times, b.times, strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.order_code, b.order_code)
    np.testing.assert_array_equal(a.order_index, b.order_index)
    assert a.decoded.keys() == b.decoded.keys()
    for k in a.decoded:
        for field in dataclasses.fields(a.decoded[k]):
            np.testing.assert_array_equal(
                getattr(a.decoded[k], field.name), getattr(b.decoded[k], field.name)
            )


def test_the_prefetched_stream_is_the_inline_read(line):
    bag = line["dir"] / "run"
    inline = bag_reader.read_encoders(bag, line["settings"])
    assert inline.decoded  # the joint states were decoded while reading
    _same_raw(EncoderPrefetch(bag, line["settings"]).result(), inline)


def test_a_missing_bag_fails_as_the_inline_read(line):
    bag = line["dir"] / "no_such_bag"
    with pytest.raises(bag_reader.ReplayError) as inline:
        bag_reader.read_encoders(bag, line["settings"])
    with pytest.raises(bag_reader.ReplayError) as fetched:
        EncoderPrefetch(bag, line["settings"]).result()
    assert str(fetched.value) == str(inline.value)
    assert "\n" not in str(fetched.value) and str(bag) in str(fetched.value)


def test_the_wrong_encoder_input_fails_as_the_inline_read(line):
    bag = line["dir"] / "run"
    ticks = dataclasses.replace(line["settings"], encoder_input="ticks")
    with pytest.raises(bag_reader.ReplayError) as inline:
        bag_reader.read_encoders(bag, ticks)
    with pytest.raises(bag_reader.ReplayError) as fetched:
        EncoderPrefetch(bag, ticks).result()
    assert str(fetched.value) == str(inline.value)


def test_result_is_taken_once_and_cancel_is_idempotent(line):
    job = EncoderPrefetch(line["dir"] / "run", line["settings"])
    job.result()
    with pytest.raises(RuntimeError, match="already taken"):
        job.result()
    job.cancel()
    other = EncoderPrefetch(line["dir"] / "run", line["settings"])
    other.cancel()  # stops the worker before it is done
    other.cancel()


def _outputs(out: Path) -> dict[str, Any]:
    summary = json.loads((out / "summary.json").read_text())
    return {
        "summary": summary,
        "csv": (out / "trajectory.csv").read_bytes(),
        "bag": (out / "run.mcap").read_bytes(),
    }


def test_process_bag_with_a_prefetch_writes_the_same_outputs(line, tmp_path):
    bag = line["dir"] / "run"
    inline = offline.process_bag(bag, tmp_path / "a", line["settings"], track=line["track"])
    job = EncoderPrefetch(bag, line["settings"])
    fetched = offline.process_bag(
        bag, tmp_path / "b", line["settings"], track=line["track"], encoders=job
    )
    assert fetched.increments == inline.increments > 0
    assert _outputs(Path(fetched.output)) == _outputs(Path(inline.output))
    with pytest.raises(RuntimeError):  # process_bag took it
        job.result()


def test_no_hand_over_file_is_left(line, tmp_path, monkeypatch):
    """The hand-over file goes after a result, a failure and a cancel alike."""
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    EncoderPrefetch(line["dir"] / "run", line["settings"]).result()
    with pytest.raises(bag_reader.ReplayError):
        EncoderPrefetch(line["dir"] / "no_such_bag", line["settings"]).result()
    EncoderPrefetch(line["dir"] / "run", line["settings"]).cancel()
    assert list((tmp_path / "tmp").iterdir()) == []
