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
(`schedule`: a zero-period timer, whose event the executor queues after them). With
``idle_gap`` set, a round starts only when the message may have waited: when it comes
less than ``idle_gap`` s after the node's previous handler returned (a queue drains back
to back; a node keeping up sees the sender's period between messages). A message after a
longer gap is handled at once and schedules nothing: at 1 kHz the wake-up per message (a
timer reset, the executor's timer thread, a callback) cost about a tenth of the node's
time, for no backlog at all. Encoder
messages arriving before the wake-up are the backlog: the newest ``keep`` per topic are
kept (older ones are skipped and counted), and handled at the wake-up, or before any other
message so that arrival order holds for what is handled. Per round at most ``keep`` + 1
messages per encoder topic reach the pipeline, and the queue drains at the cost of a
callback that stores a reference. Before this, the middleware bounds what can wait: the
node's encoder subscriptions keep the newest 5 messages (sensor-data QoS,
`localizer.ENCODER_DEPTH`), so a stall of the process costs at most a few messages' work,
never a queue of old readings to get through.

ROS-free: the node passes its handlers and the scheduling function.
"""

from __future__ import annotations

import math
import time
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

Handler = Callable[[Any], None]

COALESCED = "encoder_coalesced"  # counts key: encoder messages superseded, never handled
KEEP = 2  # encoder messages kept per topic in a backlog (of at most ENCODER_DEPTH = 5)


class Inbox:
    """Arrival-ordered hand-over of messages to their handlers, encoders coalesced in a
    backlog (see the module docstring). ``schedule()`` must make `wake` run once, after the
    messages already waiting; ``counts[COALESCED]`` counts the skipped encoder messages."""

    def __init__(
        self,
        schedule: Callable[[], None],
        counts: Counter[str],
        keep: int = KEEP,
        *,
        idle_gap: float | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        """``idle_gap`` (s): see the module docstring (None: every round is scheduled);
        ``clock``: monotonic seconds."""
        if keep < 1:
            raise ValueError(f"Inbox: keep = {keep}: expected >= 1")
        if idle_gap is not None and not idle_gap >= 0.0:
            raise ValueError(f"Inbox: idle_gap = {idle_gap}: expected >= 0 s or None")
        self.idle_gap = idle_gap
        self._clock = clock
        self._done = -math.inf  # clock when the last handler returned
        self._schedule = schedule
        self.counts = counts
        self.keep = keep
        self._round = False  # a wake-up is scheduled: encoder messages now are backlog
        self._pending: deque[tuple[str, Handler, Any]] = deque()  # arrival order
        self._per_key: Counter[str] = Counter()  # kept messages per key

    def encoder(self, key: str, handler: Handler, msg: Any) -> None:
        """An encoder message of topic ``key`` (cumulative reading: newer ones supersede)."""
        if not self._round:
            gap = self.idle_gap
            if gap is None or self._clock() - self._done < gap:
                self._round = True
                self._schedule()
            handler(msg)
            self._done = self._clock()
            return
        if self._per_key[key] >= self.keep:  # skip the oldest kept of this topic
            for i, item in enumerate(self._pending):
                if item[0] == key:
                    del self._pending[i]
                    break
            self._per_key[key] -= 1
            self.counts[COALESCED] += 1
        self._pending.append((key, handler, msg))
        self._per_key[key] += 1

    def other(self, handler: Handler, msg: Any) -> None:
        """A message never skipped: the encoder messages kept before it first, then it."""
        self._handle_pending()
        handler(msg)
        self._done = self._clock()

    def wake(self) -> None:
        """The scheduled wake-up: handle the kept encoder messages; the round ends."""
        self._round = False
        self._handle_pending()
        self._done = self._clock()

    @property
    def backlog(self) -> int:
        """Encoder messages kept, waiting for the wake-up."""
        return len(self._pending)

    def _handle_pending(self) -> None:
        while self._pending:
            key, handler, msg = self._pending.popleft()
            self._per_key[key] -= 1
            handler(msg)
