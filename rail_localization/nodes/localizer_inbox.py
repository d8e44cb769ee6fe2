"""The `localizer` node's input policy under load: a bounded backlog, encoders coalesced.

rclpy's EventsExecutor (the node's executor, `localizer.spin`) runs one callback per message
in arrival order, from a queue without bound. When messages arrive faster than the node
handles them, that queue grows, and a landmark or fix waits behind the encoder messages
(measured: 3.6 s behind a 4 kHz flood). Encoder messages carry cumulative readings (wheel
angles, tick counters), so the newest one of a topic holds what the skipped ones held: the
pipeline can take only the newest. Fixes, landmarks, initial poses and gyro samples are
never skipped.

A "round" starts when an encoder message finds the node idle: that message is handled at
once (no added latency) and a wake-up is scheduled behind the messages already waiting
(`schedule`: a zero-period timer, whose event the executor queues after them). Encoder
messages arriving before the wake-up are the backlog: only the newest per topic is kept,
and handled at the wake-up, or before any other message so that arrival order holds for
what is handled. Per round, at most two messages per encoder topic reach the pipeline, and
the queue drains at the cost of a callback that stores a reference.

ROS-free: the node passes its handlers and the scheduling function.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from typing import Any

Handler = Callable[[Any], None]

COALESCED = "encoder_coalesced"  # counts key: encoder messages superseded, never handled


class Inbox:
    """Arrival-ordered hand-over of messages to their handlers, encoders coalesced in a
    backlog (see the module docstring). ``schedule()`` must make `wake` run once, after the
    messages already waiting; ``counts[COALESCED]`` counts the skipped encoder messages."""

    def __init__(self, schedule: Callable[[], None], counts: Counter[str]) -> None:
        self._schedule = schedule
        self.counts = counts
        self._round = False  # a wake-up is scheduled: encoder messages now are backlog
        self._pending: dict[str, tuple[Handler, Any]] = {}  # newest per key, arrival order

    def encoder(self, key: str, handler: Handler, msg: Any) -> None:
        """An encoder message of topic ``key`` (cumulative reading: the newest supersedes)."""
        if not self._round:
            self._round = True
            self._schedule()
            handler(msg)
            return
        if self._pending.pop(key, None) is not None:
            self.counts[COALESCED] += 1
        self._pending[key] = (handler, msg)  # re-inserted: the dict keeps arrival order

    def other(self, handler: Handler, msg: Any) -> None:
        """A message never skipped: the encoder messages kept before it first, then it."""
        self._handle_pending()
        handler(msg)

    def wake(self) -> None:
        """The scheduled wake-up: handle the kept encoder messages; the round ends."""
        self._round = False
        self._handle_pending()

    @property
    def backlog(self) -> int:
        """Encoder messages kept, waiting for the wake-up."""
        return len(self._pending)

    def _handle_pending(self) -> None:
        while self._pending:
            key = next(iter(self._pending))
            handler, msg = self._pending.pop(key)
            handler(msg)
