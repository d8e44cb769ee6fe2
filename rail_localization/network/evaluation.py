"""Scoring a track path (``track_path.json`` entries) against a truth path."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class PathScore:
    """``sequence_equal``: the found track sequence equals the truth's; ``wrong_fraction``:
    share of the time span (s) spent on a track other than the truth's (nan without truth
    stamps)."""

    found: list[str]
    expected: list[str]
    sequence_equal: bool
    wrong_fraction: float


def _track_at(entries: Sequence[Mapping[str, Any]], t: np.ndarray) -> list[str | None]:
    """Track of a path at times t (s): the stretch whose [first, last] holds t, else the
    last stretch started before t (a train is on some track between two fixes)."""
    firsts = np.array([float(e["first_stamp"]) for e in entries])
    idx = np.searchsorted(firsts, t, side="right") - 1
    return [str(entries[i]["track"]) if i >= 0 else None for i in idx]


def wrong_track_fraction(
    found: Sequence[Mapping[str, Any]], truth: Sequence[Mapping[str, Any]], step_s: float = 0.05
) -> float:
    """Fraction of the truth's time span on which ``found`` names another track."""
    t0, t1 = float(truth[0]["first_stamp"]), float(truth[-1]["last_stamp"])
    if t1 <= t0:
        return float("nan")
    t = np.arange(t0, t1, step_s)
    a, b = _track_at(found, t), _track_at(truth, t)
    return float(np.mean([x != y for x, y in zip(a, b, strict=True)]))


def score_path(
    found: Sequence[Mapping[str, Any]], truth: Sequence[Mapping[str, Any]] | Sequence[str]
) -> PathScore:
    """Score ``found`` (track_path entries) against truth entries or a bare id sequence."""
    seq = [str(e["track"]) for e in found]
    if truth and isinstance(truth[0], str):
        exp = [str(x) for x in truth]
        return PathScore(seq, exp, seq == exp, float("nan"))
    entries = [e for e in truth if not isinstance(e, str)]
    exp = [str(e["track"]) for e in entries]
    return PathScore(seq, exp, seq == exp, wrong_track_fraction(found, entries))
