"""The node's input policy under load (`nodes.localizer_inbox.Inbox`), without ROS: a fake
executor queue stands for the events executor (one callback per message, in arrival order;
the wake-up is queued behind the messages waiting when it is scheduled)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from rail_localization.nodes.localizer_inbox import COALESCED, Inbox


class Queue:
    """A FIFO of callbacks, like the events executor's; ``schedule`` appends the wake-up."""

    def __init__(self, keep: int = 1) -> None:
        self.events: list[Callable[[], None]] = []
        self.counts: Counter[str] = Counter()
        self.inbox = Inbox(self.schedule, self.counts, keep=keep)
        self.scheduled = 0

    def schedule(self) -> None:
        self.scheduled += 1
        self.events.append(self.inbox.wake)

    def run(self) -> None:
        while self.events:
            self.events.pop(0)()


def test_idle_node_handles_every_message_at_once() -> None:
    """One message per round (no backlog): each is handled in its own callback."""
    q = Queue()
    seen: list[Any] = []
    for k in range(5):
        q.events.append(lambda k=k: q.inbox.encoder("js", seen.append, k))
        q.run()
        assert seen == list(range(k + 1))  # handled by the time its callback returned
    assert q.counts[COALESCED] == 0
    assert q.scheduled == 5


def test_backlog_keeps_the_newest_encoder_and_every_other_message_in_order() -> None:
    """A backlog: encoders 0..9, a fix after 4, encoders 10..19. Handled: 0 (the round's
    first), 4 (newest before the fix), the fix, 19 (newest at the wake-up); the rest are
    counted as coalesced. Order of what is handled = arrival order."""
    q = Queue()
    log: list[Any] = []
    enc = [lambda k=k: q.inbox.encoder("js", log.append, k) for k in range(20)]
    fix = lambda: q.inbox.other(log.append, "fix")  # noqa: E731
    q.events += [*enc[:5], fix, *enc[5:]]
    q.run()
    assert log == [0, 4, "fix", 19]
    assert q.counts[COALESCED] == 20 - 3
    assert q.inbox.backlog == 0


def test_two_encoder_topics_coalesce_apart_in_arrival_order() -> None:
    """Left and right counters: per topic the newest; handled in the order they arrived."""
    q = Queue()
    log: list[tuple[str, int]] = []

    def put(key: str, k: int) -> Callable[[], None]:
        return lambda: q.inbox.encoder(key, lambda m: log.append((key, m)), k)

    q.events += [put("right", 0), put("left", 0), put("right", 1), put("left", 1)]
    q.run()
    assert log == [("right", 0), ("right", 1), ("left", 1)]
    assert q.counts[COALESCED] == 1


def test_a_short_backlog_loses_nothing_a_long_one_keeps_the_newest() -> None:
    """keep = 3: a backlog of 3 after the round's first is handled whole; of 10, the newest
    3 (7, 8, 9 of 1..9 queued behind 0), six skipped."""
    for n, handled in ((4, [0, 1, 2, 3]), (10, [0, 7, 8, 9])):
        q = Queue(keep=3)
        log: list[int] = []
        inbox, put = q.inbox, log.append
        q.events += [lambda k=k: inbox.encoder("js", put, k) for k in range(n)]  # noqa: B023
        q.run()
        assert log == handled
        assert q.counts[COALESCED] == n - len(handled)


def test_keep_must_be_positive() -> None:
    with pytest.raises(ValueError, match="keep = 0"):
        Inbox(lambda: None, Counter(), keep=0)


@pytest.mark.parametrize("keep", [1, 8])
def test_no_reading_is_lost_and_work_is_bounded_per_round(keep: int) -> None:
    """A random burst of encoder messages and fixes (seeded): the last encoder reading is
    always handled, every fix is handled, and per stretch between two fixes at most
    ``keep`` + 1 encoder messages are handled (one round: the wake-up is behind all)."""
    rng = np.random.default_rng(7)
    q = Queue(keep=keep)
    log: list[Any] = []
    kinds = rng.choice(["enc", "fix"], size=400, p=[0.95, 0.05])
    for k, kind in enumerate(kinds):
        if kind == "enc":
            q.events.append(lambda k=k: q.inbox.encoder("js", log.append, k))
        else:
            q.events.append(lambda k=k: q.inbox.other(log.append, f"fix{k}"))
    q.run()
    last_enc = max(k for k, kind in enumerate(kinds) if kind == "enc")
    assert last_enc in log
    assert [x for x in log if isinstance(x, str)] == [
        f"fix{k}" for k, kd in enumerate(kinds) if kd == "fix"
    ]
    handled = [x for x in log if not isinstance(x, str)]
    assert handled == sorted(handled)  # arrival order
    n_fix = int(np.sum(kinds == "fix"))
    assert len(handled) <= 1 + keep * (n_fix + 1)  # one round: one wake-up behind all 400
    assert q.counts[COALESCED] + len(handled) == int(np.sum(kinds == "enc"))


class Clock:
    """A fake monotonic clock (s); each handled message advances it by ``work``."""

    def __init__(self, work: float = 100e-6) -> None:
        self.t = 0.0
        self.work = work

    def __call__(self) -> float:
        return self.t


def test_with_idle_gap_a_node_keeping_up_schedules_nothing() -> None:
    """Messages 1 ms apart, 0.1 ms of work each, idle_gap 0.25 ms: every message handled at
    once in its own callback, no wake-up scheduled (no timer per message)."""
    q = Queue()
    clock = Clock()
    q.inbox = Inbox(q.schedule, q.counts, keep=1, idle_gap=250e-6, clock=clock)
    seen: list[int] = []

    def handle(k: int) -> None:
        clock.t += clock.work
        seen.append(k)

    for k in range(20):
        clock.t = k * 1e-3  # the arrival
        q.inbox.encoder("js", handle, k)
        q.run()
    assert seen == list(range(20))
    assert q.scheduled == 0
    assert q.counts[COALESCED] == 0


def test_with_idle_gap_a_queue_drained_back_to_back_is_coalesced() -> None:
    """A burst queued while the node was busy (each message starts as the previous handler
    returns): the first after the idle stretch is handled at once, the second starts a round
    (handled at once, wake-up behind the rest), the rest coalesce to the newest ``keep``."""
    q = Queue(keep=2)
    clock = Clock()
    q.inbox = Inbox(q.schedule, q.counts, keep=2, idle_gap=250e-6, clock=clock)
    seen: list[int] = []

    def handle(k: int) -> None:
        clock.t += clock.work
        seen.append(k)

    clock.t = 1.0
    q.events += [lambda k=k: q.inbox.encoder("js", handle, k) for k in range(10)]
    q.run()
    assert seen == [0, 1, 8, 9]
    assert q.scheduled == 1
    assert q.counts[COALESCED] == 6
    # a fix in a round first hands over the kept readings (arrival order), then itself
    q.events += [lambda k=k: q.inbox.encoder("js", handle, k) for k in range(10, 13)]
    q.events.append(lambda: q.inbox.other(seen.append, "fix"))
    q.run()
    assert seen[4:] == [10, 11, 12, "fix"]  # 10 after a short gap: a round; 11, 12 kept


def test_idle_gap_must_not_be_negative() -> None:
    with pytest.raises(ValueError, match="idle_gap = -1"):
        Inbox(lambda: None, Counter(), idle_gap=-1.0)
