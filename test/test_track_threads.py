"""Issue 19: a long line loads on two threads (`track.workers`); the model is the same bit for
bit as one built on one thread, and errors are those of the serial order."""

from __future__ import annotations

import math
import struct
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial import cKDTree

from rail_localization.errors import TrackFileError
from rail_localization.track import load_track, workers, write_track


def _line(n: int) -> tuple[np.ndarray, np.ndarray]:
    """A curving, graded line of n points per rail 1 m apart near Porto (ECEF)."""
    from bench.bench_track import _line as bench_line

    return bench_line(n, 1.0)


def _same(a: Any, b: Any, where: str = "model") -> None:
    """a and b equal bit for bit: arrays (dtype, shape, bytes), floats (their bits), and
    objects' attributes, containers and k-d trees recursively."""
    assert type(a) is type(b), where
    if isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, where
        assert a.tobytes() == b.tobytes(), where
    elif isinstance(a, cKDTree):
        for name in ("data", "indices", "maxes", "mins"):
            _same(getattr(a, name), getattr(b, name), f"{where}.{name}")
        assert (a.n, a.m, a.leafsize) == (b.n, b.m, b.leafsize), where
    elif isinstance(a, float):
        assert struct.pack("<d", a) == struct.pack("<d", b), where
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{k}]")
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _same(a[k], b[k], f"{where}[{k!r}]")
    elif hasattr(a, "__dict__") and not isinstance(a, type):
        _same(vars(a), vars(b), where)
    else:
        assert a == b, where


def _load(path: Path, monkeypatch: pytest.MonkeyPatch, min_parallel: float) -> Any:
    with monkeypatch.context() as m:
        m.setattr(workers, "MIN_PARALLEL", min_parallel)
        return load_track(path)


@pytest.mark.parametrize("n", [200, 140_000])
def test_threaded_load_gives_the_serial_model_bit_for_bit(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, n: int
) -> None:
    # 140 000 points: several chunks of every blocked loop (per-axis spline fit, s → λ
    # blocks, projection chunks), so the threads really share them out
    left, right = _line(n)
    f = tmp_path / "line.yaml"
    write_track(f, left=left, right=right)
    serial = _load(f, monkeypatch, math.inf)
    threaded = _load(f, monkeypatch, 0)
    _same(serial, threaded)
    s = np.linspace(0.0, serial.length, 1001)
    _same(serial.position(s), threaded.position(s))
    _same(serial.right_s(s), threaded.right_s(s))


def test_threads_used_on_long_input_only() -> None:
    assert not workers.use_threads(workers.MIN_PARALLEL - 1)
    assert workers.use_threads(workers.MIN_PARALLEL)


def _fail(msg: str) -> Any:
    raise TrackFileError(msg)


@pytest.mark.parametrize("parallel", [False, True])
def test_both_raises_the_first_calls_error_first(parallel: bool) -> None:
    ran = []
    with pytest.raises(TrackFileError, match="first"):
        workers.both(
            lambda: _fail("first"), lambda: ran.append(1) or _fail("second"), parallel=parallel
        )
    with pytest.raises(TrackFileError, match="second"):
        workers.both(lambda: 1, lambda: _fail("second"), parallel=parallel)
    assert workers.both(lambda: 1, lambda: 2, parallel=parallel) == (1, 2)
    # in parallel the second call has run (and finished) even though the first one failed
    assert ran == ([1] if parallel else [])


@pytest.mark.parametrize("parallel", [False, True])
def test_each_runs_every_chunk_once_and_raises_the_first_failing_one(parallel: bool) -> None:
    out = np.zeros(100, dtype=int)
    names = set()

    def chunk(a: int) -> None:
        out[a : a + 7] += 1
        names.add(threading.current_thread().name)

    workers.each(chunk, range(0, 100, 7), parallel=parallel)
    assert np.all(out == 1)
    assert len(names) >= 1

    def failing(a: int) -> None:
        if a in (21, 70):
            raise TrackFileError(f"chunk {a}")

    with pytest.raises(TrackFileError, match="chunk 21"):
        workers.each(failing, range(0, 100, 7), parallel=parallel)


def _errors_serial_and_threaded(f: Path, monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """The TrackFileError messages of loading ``f`` on one thread, then on two."""
    msgs = []
    for min_parallel in (math.inf, 0):
        with pytest.raises(TrackFileError) as err:
            _load(f, monkeypatch, min_parallel)
        msgs.append(str(err.value))
    return msgs


def test_threaded_load_reports_the_serial_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # both rails broken (two coincident points each): the left rail's error, as serially
    left, right = _line(400)
    left[100] = left[99]
    right[200] = right[199]
    f = tmp_path / "bad.yaml"
    write_track(f, left=left, right=right)
    msgs = _errors_serial_and_threaded(f, monkeypatch)
    assert msgs[0] == msgs[1]
    assert "left_rail" in msgs[0]


def test_threaded_load_reports_the_serial_pair_check_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # the pair checks run beside the model's tables: a failed gauge check is still the error
    left, right = _line(400)
    f = tmp_path / "gauge.yaml"
    write_track(f, left=left, right=right, rail_head_distance=1.2)
    msgs = _errors_serial_and_threaded(f, monkeypatch)
    assert msgs[0] == msgs[1]
    assert "gauge check" in msgs[0]
