"""Fuzz test of the track file (issue 18): whatever the file holds, `load_track` returns a model
or raises a documented error class on one line, at bounded cost (a generous sanity bound per
file, 2 s and 500 MB, measured with tracemalloc; not a speed benchmark)."""

from __future__ import annotations

import time
import tracemalloc
from pathlib import Path

import numpy as np
from analytic import Circle, Frame
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rail_localization.errors import RailLocalizationError
from rail_localization.track import TrackModel, load_track, write_track

FRAME = Frame()
MAX_SECONDS = 2.0
MAX_BYTES = 500 * 2**20


def base_lines(tmp: Path) -> list[str]:
    c = Circle(radius=300.0, length=80.0)
    s, p = c.samples(4.0)
    f = tmp / "base.yaml"
    write_track(
        f,
        left=FRAME.to_ecef(p),
        right=FRAME.to_ecef(c.offset(s, -1.5)),
        landmarks=[{"id": "T1", "position": FRAME.to_ecef(p[5] + [0.0, 3.0, 1.0])}],
    )
    return f.read_text().splitlines()


FRAGMENTS = [
    "9" * 400,
    "-" + "9" * 400,
    "1.0e+400",
    ".nan",
    "-.inf",
    "&a [1.0, 2.0, 3.0]",
    "*a",
    "*zz",
    "!!python/object:os.system ls",
    "!!binary AAAA",
    "[" * 60 + "]" * 60,
    "{a: 1, a: 2}",
    "\t- [1.0, 2.0, 3.0]",
    "  - [1.0,\t2.0, 3.0]",
    "left_rail:",
    "right_rail: []",
    "crs: EPSG:2056+5728",
    "crs: EPSG:4979",
    "crs: EPSG:999999",
    "crs: [1, 2]",
    "survey_sigma: 0.0",
    "survey_sigma: 0.01",
    "rail_head_distance: 0.0",
    "rail_head_distance: 100",
    "geoid_undulation: 48.0",
    "geoid_undulation: 1e9",
    "landmarks: [{id: X, position: [1, 2]}]",
    "landmarks: 7",
    "  - [0.0, 0.0, 0.0]",
    "  - [1.0e+7, 0.0, 0.0]",
    "---",
    "...",
    "%YAML 1.1",
    ": : :",
    "'unterminated",
    "\x00",
    "\u2028",
    "",
]


def mutate_number(line: str, factor: float) -> str:
    head, sep, rest = line.partition("[")
    if not sep:
        return line
    try:
        nums = [float(v) for v in rest.rstrip("] ").split(",")]
    except ValueError:
        return line
    nums[0] *= factor
    return f"{head}[{', '.join(repr(v) for v in nums)}]"


OPS = st.one_of(
    st.tuples(st.just("replace"), st.integers(0, 10**6), st.sampled_from(FRAGMENTS)),
    st.tuples(st.just("insert"), st.integers(0, 10**6), st.sampled_from(FRAGMENTS)),
    st.tuples(st.just("delete"), st.integers(0, 10**6), st.just("")),
    st.tuples(st.just("duplicate"), st.integers(0, 10**6), st.just("")),
    st.tuples(st.just("swap"), st.integers(0, 10**6), st.integers(0, 10**6)),
    st.tuples(
        st.just("scale"), st.integers(0, 10**6), st.sampled_from([-1.0, 0.0, 10.0, 1e-3, 1e7])
    ),
    st.tuples(st.just("reverse"), st.sampled_from(["left_rail", "right_rail"]), st.just("")),
    st.tuples(st.just("swap_rails"), st.just(0), st.just("")),
)


def apply(lines: list[str], op: tuple) -> list[str]:
    kind, a, b = op
    out = list(lines)
    if not out:
        return [str(b)] if kind in ("replace", "insert") else out
    if kind in ("replace", "insert", "delete", "duplicate", "scale", "swap"):
        i = a % len(out)
    if kind == "replace":
        out[i] = b
    elif kind == "insert":
        out.insert(i, b)
    elif kind == "delete":
        del out[i]
    elif kind == "duplicate":
        out.insert(i, out[i])
    elif kind == "swap":
        j = b % len(out)
        out[i], out[j] = out[j], out[i]
    elif kind == "scale":
        out[i] = mutate_number(out[i], b)
    elif kind == "reverse":
        try:
            k = out.index(f"{a}:")
        except ValueError:
            return out
        j = k + 1
        while j < len(out) and out[j].startswith("  -"):
            j += 1
        out[k + 1 : j] = out[k + 1 : j][::-1]
    elif kind == "swap_rails":
        out = [
            ln.replace("left_rail:", "@@")
            .replace("right_rail:", "left_rail:")
            .replace("@@", "right_rail:")
            for ln in out
        ]
    return out


@settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(ops=st.lists(OPS, min_size=1, max_size=4))
def test_any_track_file_loads_or_fails_on_one_documented_line(tmp_path: Path, ops: list):
    lines = base_lines(tmp_path)
    for op in ops:
        lines = apply(lines, op)
    f = tmp_path / "fuzz.yaml"
    f.write_text("\n".join(lines) + "\n", encoding="utf-8")
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        model = load_track(f)
    except RailLocalizationError as exc:
        msg = str(exc)
        assert "\n" not in msg and "\r" not in msg, msg
        assert 0 < len(msg) < 1000, msg[:2000]
        assert str(f) in msg, msg
    else:
        assert isinstance(model, TrackModel)
        assert np.isfinite(model.length) and model.length > 0
        assert all("\n" not in w for w in model.warnings)
    finally:
        elapsed = time.perf_counter() - t0
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    assert elapsed < MAX_SECONDS, (elapsed, ops)
    assert peak < MAX_BYTES, (peak, ops)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(
    seed=st.integers(0, 2**31 - 1),
    kind=st.sampled_from(["offset", "scale", "noise", "reverse", "gap", "swap"]),
)
def test_any_rail_pair_builds_or_fails_on_one_documented_line(seed: int, kind: str):
    """Numeric abuse of the in-memory entry point (track_from_points)."""
    from rail_localization.track import track_from_points

    rng = np.random.default_rng(seed)
    c = Circle(radius=float(rng.uniform(80.0, 5000.0)), length=float(rng.uniform(20.0, 400.0)))
    s, p = c.samples(float(rng.uniform(0.5, 20.0)))
    left, right = FRAME.to_ecef(p), FRAME.to_ecef(c.offset(s, -1.5))
    i = int(rng.integers(0, len(left)))
    if kind == "offset":
        right = right + rng.normal(scale=10.0 ** rng.uniform(-3, 7), size=3)
    elif kind == "scale":
        left = left.copy()
        left[i] *= 10.0 ** rng.uniform(-8, 8)
    elif kind == "noise":
        right = right + rng.normal(scale=10.0 ** rng.uniform(-4, 2), size=right.shape)
    elif kind == "reverse":
        right = right[::-1]
    elif kind == "gap":
        left = np.delete(left, slice(i, i + int(rng.integers(1, 5))), axis=0)
    else:
        left, right = right, left
    sigma = float(rng.choice([0.0, 0.01])) or None
    try:
        model = track_from_points(left, right, survey_sigma=sigma)
    except RailLocalizationError as exc:
        assert "\n" not in str(exc) and len(str(exc)) < 1000
    else:
        assert np.isfinite(model.length)
