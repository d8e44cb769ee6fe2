"""`background.Prepared`: a worker forked before its call is known (the plotting workers)."""

from __future__ import annotations

import os
import threading
import time
from functools import partial

import pytest

from rail_localization import background
from rail_localization.background import BackgroundError, Prepared
from rail_localization.errors import RailLocalizationError

_STATE: dict[str, object] = {}


def _prepare() -> None:
    _STATE["prepared_in"] = os.getpid()


def _call(lock: object, x: int, *, y: int = 0) -> tuple[int, object, str, int]:
    # ``lock`` cannot be pickled: it is the worker's copy from the fork
    return os.getpid(), _STATE.get("prepared_in"), type(lock).__name__, x + y


def _fail(_lock: object) -> None:
    raise RailLocalizationError("bad\ninput  here")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (not yet reaped by someone else) counts as gone
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_call_runs_after_prepare_in_the_worker_with_shared_objects() -> None:
    job = Prepared(_prepare, threading.Lock())
    pid, prepared_in, kind, value = job.start(partial(_call, y=2), 40).result()
    assert pid != os.getpid()
    assert prepared_in == pid  # prepare ran first, in the same worker
    assert kind == type(threading.Lock()).__name__
    assert value == 42
    assert "prepared_in" not in _STATE  # nothing ran here


def test_failure_is_one_line() -> None:
    job = Prepared(_prepare, None).start(_fail)
    with pytest.raises(BackgroundError, match=r"^bad input here$"):
        job.result()


def test_one_call_only_and_no_call() -> None:
    job = Prepared(_prepare, None)
    job.start(_call, 1)
    with pytest.raises(BackgroundError, match="one call only"):
        job.start(_call, 2)
    assert job.result()[3] == 1
    idle = Prepared(_prepare, None)
    with pytest.raises(BackgroundError, match="no call"):
        idle.result()


def test_cancel_before_start_kills_the_worker() -> None:
    job = Prepared(partial(time.sleep, 30.0), None)  # still preparing
    for _ in range(500):
        if job.pid:
            break
        time.sleep(0.01)
    pid = job.pid
    assert pid and _alive(pid)
    job.cancel()
    assert not _alive(pid) and not job.running
    with pytest.raises(BackgroundError, match="cancelled"):
        job.start(_call, 1)


def test_without_fork_everything_runs_here(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(background.multiprocessing, "get_all_start_methods", lambda: ["spawn"])
    job = Prepared(_prepare, "shared")
    pid, prepared_in, kind, value = job.start(partial(_call, y=3), 2).result()
    assert pid == os.getpid() == prepared_in and kind == "str" and value == 5
    _STATE.clear()
