"""`bench.bench_node.Batch.figures`: answered and reflected latencies, stray answers; exact
numbers from a hand-made exchange (no ROS)."""

from __future__ import annotations

import math

import pytest

from bench.bench_node import Batch

MS = 1_000_000  # ns


def test_answered_reflected_and_stray() -> None:
    """Sent at 0..9 ms, all measured but 0. Answered: 1..9 except 4, 5 (coalesced), each
    2 ms after sending; 6's answer comes twice; two answers carry stamps never sent."""
    sent = [k * MS for k in range(10)]
    b = Batch(sent=list(sent), measured=set(sent[1:]))
    for k in (1, 2, 3, 6, 7, 8, 9):
        b.received.append((k * MS, k * MS + 2 * MS))
    b.received.append((6 * MS, 6 * MS + 5 * MS))  # a duplicate: the first one counts
    b.received += [(123, 9 * MS), (77 * MS, 9 * MS)]  # a stray publisher
    f = b.figures()
    assert f["stray"] == 2.0
    assert f["processed_ratio"] == pytest.approx(7 / 9)
    assert f["reflected_ratio"] == 1.0
    # reflected: 4 and 5 by 6's answer at 8 ms -> 4 ms and 3 ms; the others 2 ms
    assert f["answered_latency_p50_ms"] == pytest.approx(2.0)
    assert f["answered_latency_p99_ms"] == pytest.approx(2.0)
    assert f["latency_p50_ms"] == pytest.approx(2.0)
    # sorted [2]*7 + [3, 4]: the 99th percentile (linear) at index 0.99 * 8 = 7.92
    assert f["latency_p99_ms"] == pytest.approx(3.0 + 0.92 * (4.0 - 3.0))


def test_a_late_answer_of_an_earlier_stamp_does_not_reflect_a_later_one() -> None:
    """Answer of 0 at 10 ms, of 2 at 3 ms: 1 is reflected by 2's answer (3 - 1 = 2 ms), not
    by anything stamped before it; the last message, never answered, is not reflected."""
    b = Batch(sent=[0, MS, 2 * MS, 3 * MS], measured={0, MS, 2 * MS, 3 * MS})
    b.received = [(2 * MS, 3 * MS), (0, 10 * MS)]
    f = b.figures()
    assert f["processed_ratio"] == 0.5
    assert f["reflected_ratio"] == 0.75
    # reflected latencies: 0 -> 3 ms (2's answer is earlier than its own), 1 -> 2, 2 -> 1
    assert f["latency_p50_ms"] == pytest.approx(2.0)


def test_nothing_answered() -> None:
    f = Batch(sent=[0, MS], measured={0, MS}).figures()
    assert f["processed_ratio"] == 0.0 and f["reflected_ratio"] == 0.0
    assert math.isnan(f["latency_p99_ms"]) and math.isnan(f["answered_latency_p99_ms"])
