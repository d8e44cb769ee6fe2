"""Hostile track files (issue 18 items 4–6): bounded cost, one-line documented errors, and
nonsense geometry refused with the check and the place named."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from analytic import Circle, Frame, Straight

from rail_localization.errors import RailLocalizationError, TrackFileError
from rail_localization.track import load_track, track_from_points, write_track
from rail_localization.track.trackfile import _parse_yaml

FRAME = Frame()


def rails(n: int = 60, spacing: float = 2.0, gauge: float = 1.5, radius: float = 200.0):
    c = Circle(radius=radius, length=(n - 1) * spacing)
    s, p = c.samples(spacing)
    return FRAME.to_ecef(p), FRAME.to_ecef(c.offset(s, -gauge))


def one_line_error(fn, *needles: str) -> str:
    with pytest.raises(TrackFileError) as info:
        fn()
    msg = str(info.value)
    assert "\n" not in msg and len(msg) < 600, msg
    for needle in needles:
        assert needle in msg, (needle, msg)
    return msg


def test_the_good_pair_loads_and_records_the_rail_head_distance():
    left, right = rails()
    tr = track_from_points(left, right)
    assert tr.rail_head_distance == pytest.approx(1.5, abs=1e-6)  # measured: the median
    assert tr.warnings == () and tr.crs == "EPSG:4978"


# ----------------------------------------------------------------- item 6: nonsense geometry
def test_swapped_rails_fail_the_handedness_check():
    left, right = rails()
    one_line_error(lambda: track_from_points(right, left), "handedness check", "right_rail")


@pytest.mark.parametrize("which", ["left", "right"])
def test_one_rail_in_reverse_order_fails_the_order_check(which: str):
    left, right = rails()
    if which == "left":
        left = left[::-1]
    else:
        right = right[::-1]
    one_line_error(lambda: track_from_points(left, right), "order check")


@pytest.mark.parametrize("offset", [100.0, 10_000.0])
def test_right_rail_far_to_the_side_does_not_load(offset: float):
    c = Straight(length=400.0)
    s, p = c.samples(5.0)
    left, right = FRAME.to_ecef(p), FRAME.to_ecef(c.offset(s, -offset))
    one_line_error(lambda: track_from_points(left, right), "gauge check", "0.5 to 2 m")
    one_line_error(
        lambda: track_from_points(left, right, rail_head_distance=1.5), "gauge check", "1.5"
    )


@pytest.mark.parametrize("sigma", [None, 0.01])
def test_left_equal_to_right_gauge_zero_does_not_load(sigma):
    left, _ = rails()
    one_line_error(lambda: track_from_points(left, left, survey_sigma=sigma), "gauge check")


def test_rail_head_distance_key_sets_the_checked_gauge(tmp_path: Path):
    left, right = rails(gauge=1.74)
    # without the key a real gauge loads (the median separation is checked along the line)
    assert track_from_points(left, right).rail_head_distance == pytest.approx(1.74, abs=1e-6)
    one_line_error(
        lambda: track_from_points(left, right, rail_head_distance=1.5), "gauge check", "1.74"
    )
    f = tmp_path / "iberian.yaml"
    write_track(f, left=left, right=right)
    with f.open("a") as fh:
        fh.write("rail_head_distance: 1.74\n")
    assert load_track(f).rail_head_distance == 1.74


def test_one_right_point_off_gauge_fails_against_the_median():
    left, right = rails()
    bad = right.copy()
    bad[30] = left[30] + 0.5 * (right[30] - left[30])  # 0.75 m from the left rail
    one_line_error(lambda: track_from_points(left, bad), "gauge check", "median separation")


def test_a_backtracking_survey_fails_the_progress_check():
    left, right = rails()
    back_l = np.concatenate([left[:40], left[34:39][::-1] + 0.01])
    back_r = np.concatenate([right[:40], right[34:39][::-1] + 0.01])
    one_line_error(lambda: track_from_points(back_l, back_r), "progress check", "point 39")


def test_a_closed_loop_fails_the_loop_check():
    radius = 50.0
    n = 160
    left, right = rails(n=n, spacing=2 * np.pi * radius / n, radius=radius)
    one_line_error(lambda: track_from_points(left, right), "loop check")


def test_a_right_rail_outlier_4000_km_off_is_not_dropped():
    left, right = rails()
    right = right.copy()
    right[20] += np.array([4.0e6, 0.0, 0.0])
    one_line_error(lambda: track_from_points(left, right), "right_rail", "points 19 and 20")


def test_a_misplaced_decimal_point_fails_fast():
    left, right = rails()
    left = left.copy()
    left[10] *= 10.0
    one_line_error(lambda: track_from_points(left, right), "left_rail", "spacing check")


def test_points_1e7_m_apart_fail_the_spacing_check():
    left = np.column_stack([np.arange(8) * 1e7, np.zeros(8), np.zeros(8)])
    right = left + np.array([0.0, -1.5, 0.0])
    one_line_error(lambda: track_from_points(left, right), "spacing check", "points 0 and 1")


# ------------------------------------------------------- item 5: documented class, one line
def toy(left_rows: str | None = None, extra: str = "") -> str:
    rows = left_rows or "".join(f"  - [{i}.0, 0.0, 0.0]\n" for i in range(8))
    right = "".join(f"  - [{i}.0, -1.5, 0.0]\n" for i in range(8))
    return f"crs: EPSG:4978\nleft_rail:\n{rows}right_rail:\n{right}{extra}"


BIG = "9" * 400


@pytest.mark.parametrize(
    "text, needles",
    [
        (
            toy(f"  - [{BIG}, 0, 0]\n" + "".join(f"  - [{i}, 0, 0]\n" for i in range(1, 8))),
            ["left_rail", "point 0", "finite"],
        ),
        (
            toy("".join(f"  - [{i}, 0, 0]\n" for i in range(7)) + f"  - [7, {BIG}, 0]  # x\n"),
            ["left_rail", "point 7", "finite"],
        ),
        (toy(f"  - !!int {BIG}\n"), ["left_rail", "point 0"]),
        (toy("  - [{a: 1}, 0, 0]\n"), ["left_rail", "point 0", "3 numbers"]),
        (
            toy(extra=f"landmarks:\n  - {{id: A, position: [{BIG}, 0, 0]}}\n"),
            ["landmarks", "landmark 0", "finite"],
        ),
        (toy(extra=f"survey_sigma: {BIG}\n"), ["survey_sigma", "positive"]),
        (toy(extra=f"rail_head_distance: {BIG}\n"), ["rail_head_distance", "positive"]),
        (toy(extra=f"x: {'9' * 5000}\n"), ["YAML value cannot be read"]),
        (toy(extra="landmarks:\n  - {id: [1, 2], position: [0, 0, 0]}\n"), ["landmark 0", "id"]),
    ],
)
def test_huge_numbers_give_one_documented_line(tmp_path: Path, text: str, needles: list[str]):
    f = tmp_path / "t.yaml"
    f.write_text(text)
    msg = one_line_error(lambda: load_track(f), *needles)
    assert str(f) in msg


def test_yaml_syntax_error_is_one_line_with_line_and_column(tmp_path: Path):
    f = tmp_path / "t.yaml"
    f.write_text(toy() + "landmarks: [\n  - {id: A\n")
    msg = one_line_error(lambda: load_track(f), "YAML does not parse at line", "column")
    assert "line 19" in msg or "line 20" in msg or "line 21" in msg, msg


def test_duplicate_keys_are_an_error(tmp_path: Path):
    f = tmp_path / "t.yaml"
    f.write_text(toy() + "crs: EPSG:4979\n")
    one_line_error(lambda: load_track(f), "duplicate key", "crs", "line 20")
    f.write_text(toy() + "left_rail:\n" + "".join(f"  - [{i}.0, 0.0, 0.0]\n" for i in range(8)))
    one_line_error(lambda: load_track(f), "duplicate key", "left_rail")


@pytest.mark.parametrize(
    "rows",
    [
        "\t- [1.0, 2.0, 3.0]\n",  # tab indentation
        "  - [1.0, 2.0, 3.0]\n\t- [4.0, 5.0, 6.0]\n",
        "  - [1.0,\t2.0, 3.0]\n",
        "  - [1.0, 2.0, 3.0]\n    - [4.0, 5.0, 6.0]\n",  # deeper: a different structure
        "  - [1.0, 2.0, 3.0]#c\n",
        "  - [1.0, 2.0, 3.0]\n  - [4.0, 5.0, 6.0]",  # no final newline
        "- [1.0, 2.0, 3.0]\n- [4.0, 5.0, 6.0]\n",  # indentless sequence
    ],
)
def test_the_fast_reader_accepts_exactly_what_safe_load_accepts(rows: str):
    text = f"crs: EPSG:4978\nleft_rail:\n{rows}"
    try:
        ref = yaml.safe_load(text)
    except yaml.YAMLError:
        with pytest.raises(TrackFileError, match="YAML does not parse"):
            _parse_yaml(text, "x")
        return
    got = _parse_yaml(text, "x")
    np.testing.assert_array_equal(
        np.asarray(got["left_rail"], dtype=float), np.asarray(ref["left_rail"], dtype=float)
    )


# -------------------------------------------------------------------- item 4: bounded cost
def alias_bomb(levels: int = 9) -> str:
    lines = ["a0: &a0 [1.0, 2.0, 3.0]"]
    for k in range(1, levels):
        lines.append(f"a{k}: &a{k} [{', '.join([f'*a{k - 1}'] * 9)}]")
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize(
    "tail",
    [
        "left_rail: [*a8, *a8, *a8, *a8]\nright_rail: [*a8]\n",
        "left_rail: *a8\nright_rail: *a8\n",
        "left_rail: [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]]\nright_rail: *a8\n",
        "left_rail: [[0, 0, 0]]\nright_rail: [[0, 0, 0]]\nlandmarks: [{id: A, position: *a8}]\n",
        "left_rail: [[0, 0, 0]]\nright_rail: [[0, 0, 0]]\nlandmarks: *a8\n",
        "left_rail: [[0, 0, 0]]\nright_rail: [[0, 0, 0]]\ncrs: *a8\n",
        "left_rail: [[0, 0, 0]]\nright_rail: [[0, 0, 0]]\nsurvey_sigma: *a8\n",
    ],
)
def test_a_yaml_alias_bomb_fails_quickly_with_a_short_message(tmp_path: Path, tail: str):
    f = tmp_path / "bomb.yaml"
    f.write_text(alias_bomb() + tail)
    with pytest.raises(RailLocalizationError) as info:
        load_track(f)
    assert len(str(info.value)) < 400 and "\n" not in str(info.value)


def test_a_file_over_the_size_limit_is_refused_unread(tmp_path: Path, monkeypatch):
    import rail_localization.track.trackfile as tf

    f = tmp_path / "big.yaml"
    f.write_text(toy())
    monkeypatch.setattr(tf, "MAX_FILE_BYTES", 100)
    one_line_error(lambda: load_track(f), "at most")
