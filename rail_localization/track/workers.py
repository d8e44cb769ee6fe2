"""The second core for long lines: two calls, or a loop's chunks, on two threads (issue 19).

numpy's ufuncs, gathers, sorts and searches, BLAS and scipy's k-d tree release the GIL while
they work on long arrays, so a second thread runs most of a load's numerics beside the first.
Every call computes exactly what it computes alone (the same chunk boundaries, each result
written to its own slots), so a model is the same bit for bit with or without threads; an
error is the one a serial run would raise first. Inputs shorter than `MIN_PARALLEL` items
stay on one thread (a thread costs ~0.1 ms; short tracks load in milliseconds).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

A = TypeVar("A")
B = TypeVar("B")

MIN_PARALLEL = 100_000  # items (points, rows) below which everything runs on one thread
# held by a step whose temporaries reach ~100 B/point on a long line (a spline fit, the loop
# check's k-d tree): two of them at once on two threads would lift a load's peak memory over
# 500 B/point, so they take turns (the rest of each thread's work still overlaps)
BIG_TEMPORARIES = threading.Lock()


def use_threads(n_items: int) -> bool:
    """Whether work on ``n_items`` items is long enough for a second thread."""
    return n_items >= MIN_PARALLEL


class _Worker(threading.Thread):
    """``fn()`` on a thread of its own; `outcome` re-raises its exception in the caller."""

    def __init__(self, fn: Callable[[], Any]) -> None:
        super().__init__(name="rail_localization.track", daemon=True)
        self._fn = fn
        self._value: Any = None
        self._error: BaseException | None = None

    def run(self) -> None:
        try:
            self._value = self._fn()
        except BaseException as exc:  # handed to the caller by outcome()
            self._error = exc

    def outcome(self) -> Any:
        self.join()
        if self._error is not None:
            raise self._error
        return self._value


def both(first: Callable[[], A], second: Callable[[], B], *, parallel: bool) -> tuple[A, B]:
    """(first(), second()): with ``parallel``, ``second`` on a second thread meanwhile. An
    exception of ``first`` wins over one of ``second`` (the serial order: ``second`` would not
    have run); ``second`` has finished either way before this returns or raises."""
    if not parallel:
        return first(), second()
    worker = _Worker(second)
    worker.start()
    try:
        a = first()
    except BaseException:
        worker.join()
        raise
    return a, worker.outcome()


def each(fn: Callable[[int], None], starts: Sequence[int], *, parallel: bool) -> None:
    """``fn(a)`` for every chunk start ``a``, the chunks shared out between this thread and a
    second one (the next free chunk to whichever is free: neither waits for the other).
    ``fn`` writes its chunk's results to slots of its own. The first exception (by chunk
    order) is raised once every chunk has run or been skipped."""
    if not parallel or len(starts) < 2:
        for a in starts:
            fn(a)
        return
    order = iter(range(len(starts)))
    lock = threading.Lock()
    errors: dict[int, BaseException] = {}

    def drain() -> None:
        while not errors:
            with lock:
                k = next(order, None)
            if k is None:
                return
            try:
                fn(starts[k])
            except BaseException as exc:
                errors[k] = exc

    worker = _Worker(drain)
    worker.start()
    drain()
    worker.outcome()
    if errors:
        raise errors[min(errors)]
