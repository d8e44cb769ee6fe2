"""Wheel encoders to along-track distance, and dead reckoning in the railroad domain.

Wheel angles (rad, cumulative, positive rolling forward) or cumulative raw tick counters
(wrapping at 32 bits) become signed distance increments per wheel (m); resets and
physically impossible jumps are rejected. Two front wheels are combined into one
left-rail increment, with slip detection. :func:`dead_reckon` is the single
implementation of dead reckoning (clamped cumulative sum) used online and offline.
"""

from __future__ import annotations

import enum
import math
from collections import deque

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rail_localization.stamps import NS_PER_S

TICKS_MODULUS = 1 << 32
_HALF_MODULUS = 1 << 31


class StepStatus(enum.Enum):
    """Outcome of one encoder sample."""

    OK = "ok"  # a valid increment
    FIRST = "first"  # first sample: baseline only
    GLITCH = "glitch"  # jump larger than physically possible: rejected, re-baselined
    RESET = "reset"  # counter went to zero from far away: rejected, re-baselined
    STALE = "stale"  # stamp went backwards: ignored, baseline kept
    INVALID = "invalid"  # non-finite value or stamp: ignored, baseline kept


def unwrap_int32(delta: int) -> int:
    """Signed 32-bit difference of two raw counter values (``cur - prev``, any ints)."""
    d = int(delta) & 0xFFFFFFFF
    return d - TICKS_MODULUS if d >= _HALF_MODULUS else d


def unwrap_ticks(counters: ArrayLike) -> NDArray[np.int64]:
    """Cumulative int64 tick counts from a sequence of wrapping 32-bit counters (first = 0)."""
    c = np.asarray(counters, dtype=np.int64).ravel()
    if c.size == 0:
        return np.zeros(0, dtype=np.int64)
    d = np.diff(c) & 0xFFFFFFFF
    d = np.where(d >= _HALF_MODULUS, d - TICKS_MODULUS, d)
    return np.concatenate([[0], np.cumsum(d)]).astype(np.int64)


def ticks_to_distance(
    ticks: ArrayLike, *, radius: float, ticks_per_revolution: int
) -> float | NDArray[np.float64]:
    """Distance (m) rolled by a wheel of ``radius`` (m) for ``ticks`` counts (float or array)."""
    out = np.asarray(ticks, dtype=float) * (2.0 * math.pi * radius / ticks_per_revolution)
    return float(out) if out.ndim == 0 else out


class WheelDecoder:
    """One wheel: cumulative angle (rad) or raw 32-bit counter to distance increments (m).

    ``ticks_per_revolution=None`` decodes angles (distance = Δangle × radius); an int decodes
    wrapping counters (distance = Δticks / ticks_per_revolution × 2π × radius). A jump larger
    than ``max_speed × Δt + margin`` is a glitch (or a reset when the raw value is 0): it is
    not integrated and becomes the new baseline (Δt is at least the running mean interval, as
    receive-time stamps come in bursts). If the sample after a glitch is consistent
    with the last good one instead, the glitch was a spike: that sample's increment is the
    motion since the good sample, scaled to its own interval (counted as one glitch).
    """

    def __init__(
        self,
        *,
        radius: float,
        max_speed: float,
        margin: float,
        ticks_per_revolution: int | None = None,
        pending_timeout: float = 1.0,
    ) -> None:
        self.radius = float(radius)
        self.ticks_per_revolution = ticks_per_revolution
        self.max_speed = float(max_speed)
        self.margin = float(margin)
        self.pending_timeout = float(pending_timeout)
        self._scale = (
            self.radius
            if ticks_per_revolution is None
            else 2.0 * math.pi * self.radius / ticks_per_revolution
        )
        self.raw: float | int | None = None
        self.stamp_ns = 0  # stamp of the baseline sample, ns
        self._period = 0.0  # s, running mean of the sample interval (0 = unknown)
        self._pending: tuple[float | int, int] | None = None  # (raw, stamp ns)

    @property
    def resolution(self) -> float:
        """Distance of one count (ticks mode) or of one ``ticks_per_revolution``-th turn, m."""
        return self._scale if self.ticks_per_revolution is not None else 0.0

    def reset(self) -> None:
        """Forget the baseline: the next sample is a FIRST."""
        self.raw = None
        self._pending = None

    def _distance(self, prev: float | int, cur: float | int) -> float:
        if self.ticks_per_revolution is None:
            return (float(cur) - float(prev)) * self._scale
        return unwrap_int32(int(cur) - int(prev)) * self._scale

    def rebase(self, stamp_ns: int, steps: int = 1) -> None:
        """Move the baseline onto a new time base: the next sample, stamped ``stamp_ns``, is
        taken to come ``steps`` typical intervals after the baseline (its motion is kept when
        plausible; the old stamps mean nothing on the new clock)."""
        self.stamp_ns = int(stamp_ns) - round(self._period * max(int(steps), 1) * NS_PER_S)
        self._pending = None

    def update(self, stamp_ns: int, raw: float | int) -> tuple[float, float, StepStatus]:
        """Feed one sample stamped ``stamp_ns`` (int ns); returns (distance increment m, time
        it covers s, status)."""
        if not math.isfinite(raw):
            return 0.0, 0.0, StepStatus.INVALID
        if self.raw is None:
            self.raw, self.stamp_ns = raw, stamp_ns
            return 0.0, 0.0, StepStatus.FIRST
        dt_ns = stamp_ns - self.stamp_ns
        if dt_ns < 0:
            return 0.0, 0.0, StepStatus.STALE
        dt = dt_ns / NS_PER_S
        d = self._distance(self.raw, raw)
        # receive-time stamps come in bursts (Δt ≈ 0): allow at least one typical interval
        if abs(d) <= self.max_speed * max(dt, self._period) + self.margin:
            self.raw, self.stamp_ns, self._pending = raw, stamp_ns, None
            self._period += 0.1 * (min(dt, self.pending_timeout) - self._period)
            return d, dt, StepStatus.OK
        pending = self._pending
        timeout_ns = self.pending_timeout * NS_PER_S
        if pending is not None:
            p_raw, p_stamp = pending
            dt2 = (stamp_ns - p_stamp) / NS_PER_S
            d2 = self._distance(p_raw, raw)
            if dt2 <= self.pending_timeout and abs(d2) <= self.max_speed * dt2 + self.margin:
                # the glitch was a spike: keep only this interval's share (the glitched interval
                # stays unintegrated, as the glitch itself was)
                self.raw, self.stamp_ns, self._pending = raw, stamp_ns, None
                return (d2 * dt / dt2 if dt2 > 0.0 else 0.0), dt, StepStatus.OK
        if raw == 0:
            self._pending = None
            status = StepStatus.RESET
        else:
            if pending is None or stamp_ns - pending[1] > timeout_ns:
                self._pending = (self.raw, self.stamp_ns)
            status = StepStatus.GLITCH
        self.raw, self.stamp_ns = raw, stamp_ns
        return 0.0, dt, status


class TwoWheelCombiner:
    """Combine left and (already left-rail-mapped) right increments, detecting slip.

    Within ``slip_threshold × Δt + quantisation`` (m; ``quantisation`` = one count on each
    wheel) the two are averaged; beyond, the increment closer to the recent speed (mean over
    the last ``history`` steps) times Δt is taken and the step is flagged as slip.
    """

    def __init__(self, *, slip_threshold: float, quantisation: float, history: int = 10) -> None:
        self.slip_threshold = float(slip_threshold)
        self.quantisation = float(quantisation)
        self._hist: deque[tuple[float, float]] = deque(maxlen=max(1, int(history)))
        self._sum_d = 0.0
        self._sum_t = 0.0
        self._choice: str | None = None  # wheel taken while slipping

    @property
    def recent_speed(self) -> float:
        """Mean signed speed over the short history, m/s (0 without history)."""
        return self._sum_d / self._sum_t if self._sum_t > 0.0 else 0.0

    def clear(self) -> None:
        """Drop the speed history."""
        self._hist.clear()
        self._sum_d = self._sum_t = 0.0
        self._choice = None

    def combine(
        self,
        d_left: float | None,
        d_right: float | None,
        dt: float,
        *,
        check: tuple[float, float, float, int] | bool = True,
    ) -> tuple[float, bool]:
        """One step: increments in m (``None`` = that wheel unusable), Δt in s -> (m, slip).

        ``check``: what the slip test compares. True: ``d_left`` and ``d_right`` themselves
        (both cover the same interval; on slip the one closer to the recent speed × Δt is
        taken); a tuple ``(a_left, a_right, a_dt, steps)``: the two wheels' motion over one
        common interval of ``a_dt`` s spanning ``steps`` left samples (when the increments'
        intervals differ, e.g. counters received at different times; on slip the one closer
        to the recent mean step × ``steps``); False: no new comparison, the previous decision
        holds. When agreeing the output is the mean; on slip the chosen wheel's.
        """
        slip = False
        if d_left is None:
            d = 0.0 if d_right is None else d_right
            self._choice = None
        elif d_right is None:
            d = d_left
            self._choice = None
        else:
            if check is not False:
                if check is True:
                    a_l, a_r, a_dt, expected = d_left, d_right, dt, self.recent_speed * dt
                else:
                    a_l, a_r, a_dt, steps = check
                    n = len(self._hist)
                    expected = self._sum_d / n * steps if n else 0.0
                if abs(a_l - a_r) <= self.slip_threshold * a_dt + self.quantisation:
                    self._choice = None
                else:
                    self._choice = "left" if abs(a_l - expected) <= abs(a_r - expected) else "right"
            slip = self._choice is not None
            if self._choice is None:
                d = 0.5 * (d_left + d_right)
            else:
                d = d_left if self._choice == "left" else d_right
        hist = self._hist
        if len(hist) == hist.maxlen:
            od, ot = hist[0]
            self._sum_d -= od
            self._sum_t -= ot
        hist.append((d, dt))
        self._sum_d += d
        self._sum_t += dt
        return d, slip


def dead_reckon_step(
    s: float, increment: float, length: float, *, s_min: float = 0.0
) -> tuple[float, bool]:
    """One dead-reckoning step: ``s + increment`` clamped to [s_min, length] (m), and at_end."""
    v = s + increment
    if v <= s_min:
        return s_min, True
    if v >= length:
        return length, True
    return v, False


def dead_reckon(
    s0: float, increments: ArrayLike, length: float, *, s_min: float = 0.0
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Dead reckoning along the track: s after each increment (m), clamped to [s_min, length].

    ``s_k = clip(s_{k-1} + d_k)`` with ``s_{-1} = clip(s0)``, summed in the same order as
    :func:`dead_reckon_step` (identical results). Returns (s (N,), at_end (N,)) where at_end
    marks samples lying on either end of the model.
    """
    d = np.asarray(increments, dtype=float).ravel()
    n = d.size
    out = np.empty(n)
    base = min(max(float(s0), s_min), length)
    start = 0
    for _ in range(64):  # vectorised between clamps; a Python loop if clamped very often
        if start >= n:
            break
        cs = np.add.accumulate(np.concatenate([[base], d[start:]]))[1:]
        bad = (cs < s_min) | (cs > length)
        if not bad.any():
            out[start:] = cs
            start = n
            break
        k = int(np.argmax(bad))
        out[start : start + k] = cs[:k]
        base = min(max(float(cs[k]), s_min), length)
        out[start + k] = base
        start += k + 1
    for i in range(start, n):
        base, _ = dead_reckon_step(base, float(d[i]), length, s_min=s_min)
        out[i] = base
    at_end = (out <= s_min) | (out >= length)
    return out, at_end


Check = tuple[float, float, float, int] | bool
"""A `TwoWheelCombiner.combine` ``check``: (left m, right m, Δt s, left steps) or a bool."""


class WheelPairing:
    """The pairing of the two front wheels' samples by stamp (int ns), for the combiner.

    The right wheel's cumulative distance (already mapped onto the left rail, m) and its
    stamp are kept; the left's cumulative distance with a short history, so that both can
    be compared at the right's stamp (the slip test) whatever the arrival order, and a left
    gap (glitch, reset) can be filled from the right once a right sample covers it. A right
    sample older than ``right_timeout_ns`` is not used. ROS-free, no filter state.
    """

    def __init__(self, *, right_timeout_ns: int = 500_000_000, history: int = 64) -> None:
        self.right_timeout_ns = int(right_timeout_ns)
        self.history = int(history)
        self.right_total = 0.0  # m, cumulative right distance mapped onto the left rail
        self.right_stamp: int | None = None  # ns of the latest right sample
        self._right_used: float | None = None
        self._right_broken = False
        self.left_total = 0.0  # m, cumulative left distance
        self._left_hist: deque[tuple[int, float, int]] = deque(maxlen=self.history)  # ns, m, k
        self._left_count = 0  # left samples seen
        # last paired comparison: (left total, right total, right stamp ns, left sample number)
        self._slip_ref: tuple[float, float, int, int] | None = None
        self._fill_offset: float | None = None  # left - right to restore after a left gap

    def reset(self) -> None:
        """Forget the pairing by stamp (the stamps moved onto another time base)."""
        self.right_stamp = None
        self._slip_ref = None
        self._fill_offset = None
        self._left_hist.clear()

    def right(self, stamp: int, d_mapped: float, status: StepStatus) -> None:
        """A right sample at ``stamp``: its increment mapped onto the left rail (m) and its
        decoder status (OK, FIRST, or a GLITCH/RESET that breaks the increment chain; STALE
        and INVALID samples are not given)."""
        if status is StepStatus.OK:
            self.right_total += d_mapped
        elif status is not StepStatus.FIRST:
            self._right_broken = True
        self.right_stamp = stamp

    def _left_at(self, stamp: int) -> tuple[float, int] | None:
        """(Left cumulative distance m, sample number) of the left sample nearest in time to
        ``stamp``: both counters are sampled together, so that is the right sample's partner
        (None when ``stamp`` is before the history)."""
        hist = self._left_hist
        t1, l1, k1 = hist[-1]
        if stamp >= t1:
            return l1, k1
        for i in range(len(hist) - 2, -1, -1):
            t0, l0, k0 = hist[i]
            if t0 <= stamp:
                return (l0, k0) if stamp - t0 < t1 - stamp else (l1, k1)
            t1, l1, k1 = t0, l0, k0
        return None

    def left(
        self, stamp: int, d_left: float, status: StepStatus, *, fill_gaps: bool
    ) -> tuple[float | None, Check, float, bool]:
        """A left sample at ``stamp`` (increment m, decoder status OK, FIRST, GLITCH or
        RESET). Returns the right increment since the previous left sample (None: unusable),
        the slip check, the fill of a left gap (m) and whether this sample opened a gap
        (``fill_gaps``: a gap may be filled, i.e. the odometry is running)."""
        gap = False
        if status is StepStatus.OK:
            self.left_total += d_left
        else:
            if status is not StepStatus.FIRST:
                ref = self._slip_ref
                gap = ref is not None and fill_gaps
                self._fill_offset = ref[0] - ref[1] if gap and ref is not None else None
            self._left_hist.clear()  # the left total no longer follows the wheel across this
            self._slip_ref = None
        self._left_count += 1
        self._left_hist.append((stamp, self.left_total, self._left_count))
        d_right, check, fill = self._right_increment(stamp)
        return d_right, check, fill, gap

    def _right_increment(self, stamp: int) -> tuple[float | None, Check, float]:
        """Right increment since the previous left output (the latest received total, never
        extrapolated: telescoping keeps the totals exact whatever the arrival order), the slip
        check (both wheels' motion between the right's last two stamps), and the fill of a
        left gap (m: the right's motion over it, once a right sample covers it)."""
        tr = self.right_stamp
        if tr is None or stamp - tr > self.right_timeout_ns:
            self._right_used = self._slip_ref = self._fill_offset = None
            return None, False, 0.0
        total = self.right_total
        d_right = None
        if self._right_used is not None and not self._right_broken:
            d_right = total - self._right_used
        else:
            self._slip_ref = self._fill_offset = None
        self._right_used = total
        self._right_broken = False
        paired = self._left_at(tr)
        if paired is None:
            self._slip_ref = None
            return d_right, False, 0.0
        l_at, k_at = paired
        fill = 0.0
        if self._fill_offset is not None:  # keep left - right across the left's gap
            fill = self._fill_offset - (l_at - total)
            self._fill_offset = None
            self.left_total += fill
            self._left_hist = deque(
                ((t, v + fill, k) for t, v, k in self._left_hist), maxlen=self.history
            )
            l_at += fill
        ref = self._slip_ref
        if ref is not None and tr <= ref[2]:
            return d_right, False, fill  # no new right sample: nothing new to compare
        self._slip_ref = (l_at, total, tr, k_at)
        if ref is None:
            return d_right, False, fill
        a_dt = (tr - ref[2]) / NS_PER_S
        return d_right, (l_at - ref[0], total - ref[1], a_dt, k_at - ref[3]), fill
