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
