"""One function call on the second core: a one-worker ``ProcessPoolExecutor`` (fork).

The worker is forked when the job is submitted, so it sees the parent's arrays without
pickling them (only the result is sent back). It dies with its parent: the worker asks the
Linux kernel for SIGKILL when the parent exits (``prctl(PR_SET_PDEATHSIG)``, also after a
kill -9 of the parent), and `Background.cancel` kills it with ``signal.SIGKILL``. Where fork is
unavailable the call runs in this process when its result is asked for.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing
import os
import signal
import sys
import time
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Protocol

from rail_localization.errors import RailLocalizationError

_PR_SET_PDEATHSIG = 1  # linux/prctl.h
_JOBS: dict[int, tuple[Callable[..., Any], tuple[Any, ...]]] = {}


class Job(Protocol):
    """What waits for a computation elsewhere: `Background`, `Prepared` or a part of one."""

    def result(self) -> Any:
        """The value (once); BackgroundError (one line) if it failed."""

    def cancel(self) -> None:
        """Stop and reap what computes it (idempotent)."""


class BackgroundError(RailLocalizationError):
    """The background computation failed or its process died; one-line message."""


def die_with_parent(pid: Any = None) -> None:
    """Ask the kernel to SIGKILL this process when its parent exits (Linux; no-op elsewhere);
    ``pid``: a shared ``multiprocessing.Value`` that receives this process's id."""
    if pid is not None:
        pid.value = os.getpid()
    if not sys.platform.startswith("linux"):
        return
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        if os.getppid() == 1:  # the parent is gone already
            os._exit(1)


def _run_job(key: int) -> Any:
    fn, args = _JOBS[key]
    return fn(*args)


def _line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


class Background:
    """``fn(*args)`` in a forked worker process; `result` waits for it, `cancel` kills it."""

    def __init__(self, fn: Callable[..., Any], *args: Any) -> None:
        self.fn, self.args = fn, args
        self._pool: ProcessPoolExecutor | None = None
        self._future: Future[Any] | None = None
        self._pid: Any = None
        if "fork" not in multiprocessing.get_all_start_methods():
            return
        key = id(self)
        _JOBS[key] = (fn, args)
        ctx = multiprocessing.get_context("fork")
        self._pid = ctx.Value("i", 0)
        try:
            self._pool = ProcessPoolExecutor(
                max_workers=1, mp_context=ctx, initializer=die_with_parent, initargs=(self._pid,)
            )
            self._future = self._pool.submit(_run_job, key)  # the worker forks here
        finally:
            _JOBS.pop(key, None)

    @property
    def pid(self) -> int | None:
        """The worker's process id (0 until it has started; None: no worker, no fork)."""
        return None if self._pid is None else int(self._pid.value)

    @property
    def running(self) -> bool:
        """Whether the worker is still to be reaped (`cancel` or `result` not called yet)."""
        return self._pool is not None

    def result(self) -> Any:
        """The value of ``fn(*args)``; BackgroundError (one line) if it failed."""
        if self._future is None:
            return self.fn(*self.args)
        try:
            return self._future.result()
        except BrokenProcessPool:
            raise BackgroundError("background process died") from None
        except RailLocalizationError as exc:
            raise BackgroundError(_line(exc)) from None
        finally:
            self.cancel()

    def cancel(self) -> None:
        """Stop and reap the worker (after a failure in the parent, or when done)."""
        pool, self._pool = self._pool, None
        if pool is None:
            return
        if self._future is not None and not self._future.done():
            for _ in range(500):  # the forked worker records its pid as its first step
                if self._pid.value or self._future.done():
                    break
                time.sleep(0.01)
            if self._pid.value:
                with contextlib.suppress(OSError):
                    os.kill(self._pid.value, signal.SIGKILL)
        pool.shutdown(wait=True, cancel_futures=True)


def _run_prepared(key: int, fn: Callable[..., Any], args: tuple[Any, ...]) -> Any:
    _, shared = _JOBS[key]  # (the worker's copy, made at its fork)
    return fn(*shared, *args)


class Prepared(Background):
    """A forked worker started now, before its call is known: it runs ``prepare()`` at once
    (e.g. imports, on the second core while this process goes on); `start` later sends it
    the call ``fn(*shared, *args)``: ``shared`` (given here) is the worker's own copy from the
    fork, never pickled; ``fn`` and ``args`` are pickled. `result` and `cancel` as for
    `Background`; a worker never started is killed by `cancel`. Where fork is unavailable,
    ``prepare`` and the call run in this process when the result is asked for."""

    def __init__(self, prepare: Callable[[], Any], *shared: Any) -> None:
        self.fn, self.args = prepare, ()
        self._prepare, self._shared = prepare, shared
        self._pool = None
        self._future = None
        self._pid = None
        self._key = id(self)
        if "fork" not in multiprocessing.get_all_start_methods():
            return
        _JOBS[self._key] = (prepare, shared)
        ctx = multiprocessing.get_context("fork")
        self._pid = ctx.Value("i", 0)
        try:
            self._pool = ProcessPoolExecutor(
                max_workers=1, mp_context=ctx, initializer=die_with_parent, initargs=(self._pid,)
            )
            self._ready = self._pool.submit(_run_job_bare, self._key)  # the worker forks here
        finally:
            _JOBS.pop(self._key, None)

    def start(self, fn: Callable[..., Any], *args: Any) -> Prepared:
        """Send the call ``fn(*shared, *args)`` to the worker; returns self. BackgroundError
        if a call was sent already, or the worker was cancelled or is gone."""
        if self._future is not None or self.fn is not self._prepare:
            raise BackgroundError("a prepared worker runs one call only")
        if self._pid is None:  # no fork: in this process, when the result is asked for
            self.fn, self.args = _after(self._prepare, fn), (*self._shared, *args)
            return self
        self.fn, self.args = fn, args
        if self._pool is None:
            raise BackgroundError("background process was cancelled")
        try:
            self._future = self._pool.submit(_run_prepared, self._key, fn, args)
        except BrokenProcessPool:
            raise BackgroundError("background process died") from None
        return self

    def result(self) -> Any:
        """The value of the call `start` sent; BackgroundError (one line) if it failed."""
        if self._pid is not None and self._future is None:
            self.cancel()
            raise BackgroundError("no call was sent to the prepared worker")
        return super().result()

    def cancel(self) -> None:
        """Stop and reap the worker, whether or not it was sent a call."""
        if self._pool is not None and self._future is None:
            self._future = self._ready  # cancelled before any call: killed if still preparing
            try:
                super().cancel()
            finally:
                self._future = None
            return
        super().cancel()


def _run_job_bare(key: int) -> None:
    prepare, _ = _JOBS[key]
    prepare()


def _after(first: Callable[[], Any], fn: Callable[..., Any]) -> Callable[..., Any]:
    def call(*args: Any) -> Any:
        first()
        return fn(*args)

    return call
