"""Track files: loading, CRS, round trips, every bad-input case, noisy surveys (issue 3)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from analytic import Circle, Frame, Helix
from hypothesis import given, settings
from hypothesis import strategies as st

from rail_localization.errors import TrackFileError
from rail_localization.geodesy import ecef_to_lla, geodetic_up
from rail_localization.track import Landmark, decimals, load_track, track_from_points, write_track
from rail_localization.track.trackfile import _parse_yaml, _yaml_float

FRAME = Frame()


def rails(n: int = 60, spacing: float = 2.0):
    c = Circle(radius=200.0, length=(n - 1) * spacing)
    s, p = c.samples(spacing)
    return FRAME.to_ecef(p), FRAME.to_ecef(c.offset(s, -1.5))


def test_write_load_round_trip_is_exact(tmp_path: Path):
    left, right = rails()
    lms = [Landmark("T1", left[10] + 3.0), Landmark("T 2", left[40] - 2.0)]
    f = tmp_path / "line.yaml"
    write_track(f, left=left, right=right, landmarks=lms)
    tr = load_track(f)
    mem = track_from_points(left, right, landmarks=lms)
    s = np.linspace(0, tr.length, 333)
    np.testing.assert_array_equal(tr.position(s), mem.position(s))
    np.testing.assert_array_equal(tr.right.knots, mem.right.knots)
    assert [lm.id for lm in tr.landmarks] == ["T1", "T 2"]
    np.testing.assert_array_equal(tr.landmarks[0].position, lms[0].position)
    np.testing.assert_array_equal(tr.landmark_s, mem.landmark_s)
    assert tr.source == str(f) and tr.survey_sigma is None
    # the fast rail reader and plain safe_load agree bit for bit
    text = f.read_text()
    doc = yaml.safe_load(text)
    np.testing.assert_array_equal(np.array(doc["left_rail"]), left)
    fast = _parse_yaml(text, "x")
    assert isinstance(fast["left_rail"], np.ndarray)  # the fast reader took the block
    np.testing.assert_array_equal(fast["left_rail"], left)
    assert fast["landmarks"] == doc["landmarks"]


@settings(max_examples=30, deadline=None)
@given(
    st.lists(
        st.floats(-1e7, 1e7, allow_nan=False).map(lambda v: v if v else 0.0)
        | st.integers(-(10**6), 10**6)
        | st.sampled_from(["1e5", "0x1F", "007", "1_000.5", "-0.0", ".5", "1.0e+3", "2."]),
        min_size=12,
        max_size=12,
    ),
    st.sampled_from(["  ", "", "    "]),
    st.booleans(),
)
def test_fast_reader_equals_safe_load(values, indent, comment):
    """Whatever numbers a file holds, the result is what yaml.safe_load gives."""

    def fmt(v):
        return v if isinstance(v, str) else repr(v)

    rows = [values[i : i + 3] for i in range(0, 12, 3)]
    tail = "  # c" if comment else ""
    body = "".join(f"{indent}- [{fmt(a)}, {fmt(b)}, {fmt(c)}]{tail}\n" for a, b, c in rows)
    text = f"crs: EPSG:4978\nleft_rail:\n{body}right_rail:\n{body}"
    ref = yaml.safe_load(text)
    got = _parse_yaml(text, "x")
    for key in ("left_rail", "right_rail"):
        g = got[key]
        if isinstance(g, np.ndarray):  # fast path taken: must be numbers safe_load also reads
            assert all(isinstance(v, (int, float)) for row in ref[key] for v in row)
            np.testing.assert_array_equal(g, np.array(ref[key], dtype=float))
        else:
            assert g == ref[key]


def test_geographic_crs_gives_the_same_model(tmp_path: Path):
    left, right = rails()
    lla_l, lla_r = ecef_to_lla(left), ecef_to_lla(right)
    f = tmp_path / "geo.yaml"
    write_track(
        f,
        left=lla_l[:, [1, 0, 2]],
        right=lla_r[:, [1, 0, 2]],
        crs="EPSG:4979",
        landmarks=[{"id": "A", "position": lla_l[5, [1, 0, 2]]}],
    )
    tr = load_track(f)
    ref = track_from_points(left, right)
    s = np.linspace(0, ref.length, 100)
    np.testing.assert_allclose(tr.position(s), ref.position(s), atol=1e-6, rtol=0)
    np.testing.assert_allclose(tr.landmarks[0].position, left[5], atol=1e-6, rtol=0)


def write_raw(tmp_path: Path, text: str) -> Path:
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    return f


def pts_text(points) -> str:
    return "".join(f"  - {p}\n" for p in points)


GOOD = [f"[{i}.0, {0.01 * i * i}, 0.0]" for i in range(8)]
GOOD_R = [f"[{i}.0, {0.01 * i * i - 1.5}, 0.0]" for i in range(8)]


def doc(left=GOOD, right=GOOD_R, extra: str = "", crs: str = "EPSG:4978") -> str:
    # a local-frame toy in "ECEF": geometry checks do not care where on Earth it is
    return f"crs: {crs}\nleft_rail:\n{pts_text(left)}right_rail:\n{pts_text(right)}{extra}"


L_, R_ = GOOD, GOOD_R
BAD_CASES = {
    "fewer than 4 points": (doc(left=L_[:3]), ["left_rail", "at least 4", "got 3"]),
    "2 numbers": (
        doc(left=[*L_[:5], "[1.0, 2.0]", *L_[6:]]),
        ["left_rail", "point 5", "3 numbers"],
    ),
    "a string": (
        doc(right=[*R_[:2], "[1.0, abc, 2.0]", *R_[3:]]),
        ["right_rail", "point 2", "3 numbers"],
    ),
    "1e5 is a string": (doc(left=["[1e5, 0.0, 0.0]", *L_[1:]]), ["left_rail", "point 0", "1.0e+5"]),
    "NaN": (doc(left=[*L_[:4], "[.nan, 0.0, 0.0]", *L_[5:]]), ["left_rail", "point 4", "finite"]),
    "inf": (
        doc(right=[*R_[:6], "[1.0, -.inf, 0.0]", *R_[7:]]),
        ["right_rail", "point 6", "finite"],
    ),
    "closer than 1 mm": (
        doc(left=[*L_[:3], "[2.0005, 0.04, 0.0]", *L_[3:]]),
        ["left_rail", "points 2 and 3", "1 mm"],
    ),
    "unknown CRS": (doc(crs="EPSG:999999"), ["'crs'", "EPSG:999999"]),
    "2D CRS": (doc(crs="EPSG:4326"), ["'crs'", "3D"]),
    "lengths differ": (
        doc(right=[f"[{1.1 * i}, -1.5, 0.0]" for i in range(8)]),
        ["left_rail", "right_rail", "5%"],
    ),
    "missing key": ("crs: EPSG:4978\nleft_rail:\n" + pts_text(L_), ["right_rail", "missing"]),
    "not a list": (doc().replace("left_rail:\n", "left_rail: 3\nx_:\n", 1), ["left_rail", "list"]),
    "YAML does not parse": ("left_rail: [1, 2\nright_rail: ]", ["does not parse", "line"]),
    "not a mapping": ("- 1\n- 2\n", ["mapping"]),
    "bad landmark": (
        doc(extra="landmarks:\n  - {id: T1, position: [1.0, 2.0]}\n"),
        ["landmarks", "landmark 0", "T1"],
    ),
    "duplicate landmark": (
        doc(
            extra="landmarks:\n  - {id: T1, position: [1.0, 2.0, 0.0]}\n"
            "  - {id: T1, position: [3.0, 2.0, 0.0]}\n"
        ),
        ["landmarks", "landmark 1", "duplicate"],
    ),
    "bad survey_sigma": (doc(extra="survey_sigma: -1.0\n"), ["survey_sigma", "positive"]),
}


@pytest.mark.parametrize("case", list(BAD_CASES))
def test_bad_input_names_file_key_and_index(tmp_path: Path, case: str):
    text, needles = BAD_CASES[case]
    f = write_raw(tmp_path, text)
    with pytest.raises(TrackFileError) as info:
        load_track(f)
    msg = str(info.value)
    assert str(f) in msg
    for needle in needles:
        assert needle in msg, (needle, msg)
    assert isinstance(info.value, ValueError)


def test_missing_file(tmp_path: Path):
    with pytest.raises(TrackFileError, match="not found") as info:
        load_track(tmp_path / "nope.yaml")
    assert "nope.yaml" in str(info.value)


def test_good_toy_file_loads(tmp_path: Path):
    tr = load_track(write_raw(tmp_path, doc()))
    assert tr.length == pytest.approx(7.0, rel=0.05)


def helix_pair(spacing: float, cant_fn):
    """Left rail on a helix, right rail 1.5 m to its right and lower by cant_fn(s)."""
    c = Helix(radius=300.0, rise=2.0, length=600.0)
    s, p = c.samples(spacing)
    return c, s, FRAME.to_ecef(p), FRAME.to_ecef(c.offset(s, -1.5, -cant_fn(s)))


def test_survey_sigma_smoothing_beats_interpolation_on_noisy_points():
    sigma = 0.01
    cant = lambda s: 0.08 + 0.04 * np.sin(s / 100.0)  # noqa: E731
    c, _, left, right = helix_pair(2.0, cant)
    rng = np.random.default_rng(42)
    nl = left + rng.normal(scale=sigma, size=left.shape)
    nr = right + rng.normal(scale=sigma, size=right.shape)
    exact = track_from_points(nl, nr)
    smooth = track_from_points(nl, nr, survey_sigma=sigma)
    assert smooth.survey_sigma == sigma
    sd = np.linspace(20.0, 580.0, 800)
    truth_l = FRAME.to_ecef(c.position(sd))
    truth_r = FRAME.to_ecef(c.offset(sd, -1.5, -cant(sd)))

    def rms(d):
        return float(np.sqrt(np.mean(d**2)))

    err_exact = rms(exact.left.closest(truth_l).distance)
    err_smooth = rms(smooth.left.closest(truth_l).distance)
    assert err_smooth < 0.75 * err_exact, (err_smooth, err_exact)

    def cross_level(tr):
        foot = tr.left.closest(truth_l).point
        right_pt = tr.right.closest(truth_r).point
        return np.einsum("ij,ij->i", foot - right_pt, geodetic_up(foot))

    cl_true = np.einsum("ij,ij->i", truth_l - truth_r, geodetic_up(truth_l))
    e_exact = rms(cross_level(exact) - cl_true)
    e_smooth = rms(cross_level(smooth) - cl_true)
    assert e_smooth < 0.75 * e_exact, (e_smooth, e_exact)


def test_survey_sigma_round_trips_through_the_file(tmp_path: Path):
    left, right = rails()
    f = tmp_path / "s.yaml"
    write_track(f, left=left, right=right, survey_sigma=0.005)
    tr = load_track(f)
    assert tr.survey_sigma == 0.005
    # clean points: the smoothed model stays within the survey noise budget (a few σ)
    c = Circle(radius=200.0, length=118.0)
    sd = np.linspace(1, 117, 50)
    assert np.abs(tr.left.closest(FRAME.to_ecef(c.position(sd))).distance).max() < 3 * 0.005
    assert math.isfinite(tr.length)


@pytest.mark.skipif(not decimals.available, reason="needs an 80-bit np.longdouble")
def test_vectorised_reader_is_correctly_rounded():
    """The vectorised rail reader gives Python's float bit for bit: 17-digit reprs, mantissas
    above 2**53, float64 midpoints (double rounding), integers, exponents, negative zero."""
    rng = np.random.default_rng(7)
    vals = np.concatenate(
        [
            rng.uniform(-1e7, 1e7, 3000),
            rng.uniform(4e6, 5e6, 3000),
            rng.normal(size=3000) * 10.0 ** rng.integers(-12, 17, 3000),
        ]
    )
    tokens = [_yaml_float(v) for v in vals] + [
        "9007199254740993",  # 2**53 + 1: a midpoint, ties to even
        "9007199254740993.0",
        "4503599627370496.5",  # 2**52 + 0.5: a midpoint
        "4503599627370497.5",
        # 18 digits whose quotient rounds (64-bit) onto a float64 midpoint: wrong if rounded twice
        "63204173.7501299344",
        "974.402866306661565",
        "581436318.035920918",
        "5519.07221896004512",
        "0.1000000000000000055511151231257827",
        "1.00000000000000011102230246251565404236316680908203125",
        "123456789012345678901234.5",
        "2.",
        "-0.0",
        "00.5",
        "+1.5",
        "1.e-3",
        "0",
        "-17",
    ]
    tokens += ["1.0"] * (-len(tokens) % 3)
    rows = [tokens[i : i + 3] for i in range(0, len(tokens), 3)]
    text = "".join(f"  - [{a}, {b}, {c}]\n" for a, b, c in rows).encode()
    data = np.frombuffer(text, dtype=np.uint8)
    ends = np.flatnonzero(data == 10)
    begins = np.concatenate(([0], ends[:-1] + 1))
    got = decimals.read_rows(data, begins, ends, b"  - [")
    assert got is not None
    want = np.array([[float(v) for v in row] for row in rows])
    np.testing.assert_array_equal(got.view(np.int64), want.view(np.int64))
    for bad in ("1e5", "1.0e3", "1e+5.3", "007", "1..0", ".5", "1.0.0", "+-1", "1.0e+"):
        line = f"  - [{bad}, 1.0, 2.0]\n".encode()
        one = np.frombuffer(line, dtype=np.uint8)
        assert decimals.read_rows(one, np.array([0]), np.array([len(line) - 1]), b"  - [") is None


@pytest.mark.skipif(not decimals.available, reason="needs an 80-bit np.longdouble")
def test_midpoint_test_from_mantissa_bits_matches_the_arithmetic_one(monkeypatch):
    """The 64-bit quotients exactly halfway between two float64 are found (low mantissa bits)
    and only they; the reader gives the same floats with the arithmetic test instead."""
    rng = np.random.default_rng(11)
    z = np.concatenate([rng.uniform(-1e7, 1e7, 2000), 2.0 ** rng.integers(-20, 40, 200)])
    zl = np.abs(z).astype(np.longdouble)
    up = np.nextafter(np.abs(z), np.inf).astype(np.longdouble)
    down = np.nextafter(np.abs(z), 0.0).astype(np.longdouble)
    mid = np.concatenate([(zl + up) / 2, (down + zl) / 2])  # exact in 64 bits
    near = np.concatenate([np.nextafter(mid, np.longdouble(np.inf)), zl])
    y = np.concatenate([mid, near])
    got = decimals._on_midpoint(y, y.astype(np.float64))
    np.testing.assert_array_equal(got, np.arange(len(y)) < len(mid))
    tokens = [_yaml_float(v) for v in rng.uniform(-1e7, 1e7, 3000)]
    tokens += ["9007199254740993", "4503599627370496.5", "63204173.7501299344", "0.5"]
    tokens += ["1.0"] * (-len(tokens) % 3)
    text = "".join(
        f"  - [{a}, {b}, {c}]\n" for a, b, c in zip(*[iter(tokens)] * 3, strict=True)
    ).encode()
    data = np.frombuffer(text, dtype=np.uint8)
    ends = np.flatnonzero(data == 10)
    begins = np.concatenate(([0], ends[:-1] + 1))
    fast = decimals.read_rows(data, begins, ends, b"  - [")
    monkeypatch.setattr(decimals, "_MANTISSA_WORDS", False)
    slow = decimals.read_rows(data, begins, ends, b"  - [")
    assert fast is not None and slow is not None
    np.testing.assert_array_equal(fast.view(np.int64), slow.view(np.int64))
    want = np.array([float(v) for v in tokens]).reshape(-1, 3)
    np.testing.assert_array_equal(fast.view(np.int64), want.view(np.int64))


def test_load_stage_timer_accounts_for_the_load_and_unwraps():
    """`bench_track.load_stages`: the stages' exclusive CPU times add up to the load's CPU
    time (no stage counted twice), and the track package is left as it was."""
    import rail_localization.track.spline as sp
    import rail_localization.track.trackfile as tf
    from bench.bench_track import load_stages

    before = (tf.load_track, tf.read_rows, sp.CubicSpline, sp.ArcLengthSpline.__init__)
    got = load_stages(3000, repeat=1)
    assert (tf.load_track, tf.read_rows, sp.CubicSpline, sp.ArcLengthSpline.__init__) == before
    stages = {k: v for k, v in got.items() if not k.startswith("total")}
    assert {"parse: rail rows (decimals)", "rails: CubicSpline", "checks: loop"} <= set(stages)
    assert all(v >= 0.0 for v in stages.values())
    assert sum(stages.values()) == pytest.approx(got["total (CPU)"], rel=0.05, abs=0.02)
