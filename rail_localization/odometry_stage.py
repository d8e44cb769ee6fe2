"""The odometry stage: encoder messages → one along-track increment of the front-left wheel.

Everything between a wheel message and the increment the along-track filter predicts with:
the per-stream stamp checks (`StampGate`, one per encoder stream), the wheel decoders
(angles of a JointState, or the two 32-bit tick counters), the pairing of the two wheels by
stamp (`WheelPairing`), the two-wheel combination with slip detection (`TwoWheelCombiner`)
and their counters. It holds no track: the mapping of the right wheel's distance onto the
left rail is the caller's ``right_rate()`` (d s_right / d s_left where the trolley is now:
``PoseSolver.right_rate(s)`` of a single track, the best hypothesis' on a network).
Stamps are integer nanoseconds; distances m, signed (+ = towards increasing s). ROS-free.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Sequence
from typing import NamedTuple

from rail_localization.inputs import StampGate, StampVerdict
from rail_localization.odometry import StepStatus, TwoWheelCombiner, WheelDecoder, WheelPairing
from rail_localization.pipeline_config import PipelineConfig, PipelineDiagnostics
from rail_localization.reasons import Reason
from rail_localization.stamps import NS_PER_S

__all__ = ["Increment", "OdometryStage"]

RIGHT_TIMEOUT_NS = 500_000_000  # a right-wheel counter older than this is not used
LEFT_HISTORY = 64  # left samples kept to compare the wheels at the right's stamp
STREAMS = ("joint_states", "left", "right")  # the encoder streams, one StampGate each


class Increment(NamedTuple):
    """One along-track increment of the front-left wheel, at a left (or JointState) sample.

    ``d``: the combined signed increment (m, left rail, before the filter's encoder scale);
    ``dt``: s since the previous increment; ``slip``: the combiner flagged slip; ``d_left``:
    the left wheel's own distance over this interval (m; 0 when its sample was unusable);
    ``d_right``: the right wheel's own distance on its rail over the same interval (m), None
    when no right sample was paired; ``usable``: both wheels' own distances cover this
    interval exactly (no gap filled, both samples good), so ``d_right - d_left`` measures the
    track (the shape matcher's differential odometry). Immutable; a `NamedTuple`, not a
    frozen dataclass, because one is made per encoder update: a frozen dataclass' ``__init__``
    costs 1.1 µs here, this 0.36 µs.
    """

    stamp_ns: int
    d: float
    dt: float
    slip: bool
    d_left: float
    d_right: float | None
    usable: bool = True


class OdometryStage:
    """Encoder messages → :class:`Increment` (one per accepted left sample while running).

    ``right_rate()``: d s_right / d s_left at the current position, read once per good right
    sample. ``running()``: is the along-track state initialised (default: always)? Before it
    runs the wheels are paired (so the first increment is right) but no increment is made;
    ``on_idle(stamp_ns)`` is then called per left sample taken. ``on_rebase(stamp_ns)``: an
    encoder stream moved onto a new time base at that stamp (the caller drops what it placed
    by the old stamps). ``diagnostics``: where the counters go (messages, rejected_messages,
    glitches, resets, slip_events, slip_updates, stamp_rebaselines, events); a new one when
    not given.
    """

    def __init__(
        self,
        config: PipelineConfig,
        *,
        right_rate: Callable[[], float],
        running: Callable[[], bool] | None = None,
        diagnostics: PipelineDiagnostics | None = None,
        on_idle: Callable[[int], object] | None = None,
        on_rebase: Callable[[int], None] | None = None,
    ) -> None:
        self.config = config
        self.right_rate = right_rate
        self.running = running
        self.diagnostics = PipelineDiagnostics() if diagnostics is None else diagnostics
        self.on_idle = on_idle
        self.on_rebase = on_rebase
        rl = config.wheel_radius
        rr = config.right_wheel_radius if config.right_wheel_radius is not None else rl
        tpr = config.ticks_per_revolution
        margin = config.glitch_margin

        def dec(r: float, ticks: int | None) -> WheelDecoder:
            return WheelDecoder(
                radius=r, max_speed=config.max_speed, margin=margin, ticks_per_revolution=ticks
            )

        self._angle = (dec(rl, None), dec(rr, None))
        self._ticks = (dec(rl, tpr), dec(rr, tpr))
        quant = 2.0 * math.pi * (rl + rr) / tpr  # one count on each wheel
        self.combiner = TwoWheelCombiner(
            slip_threshold=config.slip_threshold, quantisation=quant, history=config.slip_history
        )
        self.wheels = WheelPairing(right_timeout_ns=RIGHT_TIMEOUT_NS, history=LEFT_HISTORY)
        jump = round(config.stamp_jump * NS_PER_S)
        self._gates = {
            k: StampGate(max_jump_ns=jump, rebase_after=config.rebaseline_after) for k in STREAMS
        }
        self._rejection: tuple[str, str] | None = None
        self.last_stamp = 0  # ns of the latest left sample taken (or of a re-baseline)
        self._was_slip = False
        self._right_raw = 0.0  # m, cumulative right distance on its own rail
        self._right_raw_used = 0.0  # its value at the last left sample

    # ------------------------------------------------------------ messages
    def on_joint_state(
        self, stamp_ns: int, left_angle: float, right_angle: float
    ) -> Increment | None:
        """Both front wheel angles (rad, cumulative, + forward) of one JointState at
        ``stamp_ns`` (int ns; the joints already picked by name, see `inputs.joint_indices`)."""
        stamp = operator.index(stamp_ns)
        self.diagnostics.messages += 1
        left, right = self._angle
        if not (math.isfinite(left_angle) and math.isfinite(right_angle)):
            self.diagnostics.reject_message(Reason.NON_FINITE)
            return None
        if not self._stamp_ok("joint_states", stamp, self._angle):
            return None
        self._right_sample(stamp, *right.update(stamp, right_angle))
        return self._left_sample(stamp, *left.update(stamp, left_angle))

    def on_ticks(self, stamp_ns: int, wheel: str, ticks: int) -> Increment | None:
        """A cumulative 32-bit counter of ``wheel`` ("left" | "right") at ``stamp_ns`` (int
        ns); an increment on each left one."""
        stamp = operator.index(stamp_ns)
        self.diagnostics.messages += 1
        if wheel == "right":
            if self._stamp_ok("right", stamp, self._ticks[1:]):
                self._right_sample(stamp, *self._ticks[1].update(stamp, int(ticks)))
            return None
        if wheel != "left":
            self.diagnostics.reject_message(Reason.UNKNOWN_WHEEL)
            return None
        if not self._stamp_ok("left", stamp, self._ticks[:1]):
            return None
        return self._left_sample(stamp, *self._ticks[0].update(stamp, int(ticks)))

    def take_rejection(self) -> tuple[str, str] | None:
        """(reason code, detail) of the last encoder message this stage dropped, once (for the
        caller's log); None when none since the last call."""
        r, self._rejection = self._rejection, None
        return r

    def reject(self, reason: str, detail: str) -> None:
        """Count a message the caller dropped (e.g. a gyro reading) and keep it for
        :meth:`take_rejection`."""
        self.diagnostics.reject_message(reason)
        self._rejection = (reason, detail)

    # ------------------------------------------------------------ internals
    def _stamp_ok(self, stream: str, stamp: int, decoders: Sequence[WheelDecoder]) -> bool:
        """The stream's `StampGate`: False drops the message (counted, kept for
        `take_rejection`); on a re-baseline the stream's decoders and the wheel pairing move
        onto the new time base, and ``on_rebase`` is told."""
        gate = self._gates[stream]
        verdict, why = gate.check(stamp)
        if verdict is StampVerdict.ACCEPT:
            return True
        if verdict is StampVerdict.REJECT:
            self.reject(why, f"{stream} stamp {stamp} ns, last {gate.last} ns")
            return False
        for dec in decoders:  # the motion across the held messages is kept when plausible
            dec.rebase(stamp, gate.rebase_after)
        self.wheels.reset()  # the old stamps mean nothing on the new base
        self.last_stamp = stamp
        if self.on_rebase is not None:
            self.on_rebase(stamp)
        d = self.diagnostics
        d.stamp_rebaselines += 1
        d.events.append(
            f"{stream}: encoder stamps stepped {gate.last_offset_ns / NS_PER_S:+.3f} s onto a "
            f"new time base; re-baselined after {gate.rebase_after} consistent messages"
        )
        return True

    def _count_status(self, status: StepStatus) -> None:
        if status is StepStatus.GLITCH:
            self.diagnostics.glitches += 1
        elif status is StepStatus.RESET:
            self.diagnostics.resets += 1
        elif status is StepStatus.STALE:
            self.diagnostics.reject_message(Reason.STAMP_BACKWARDS)
        elif status is StepStatus.INVALID:
            self.diagnostics.reject_message(Reason.NON_FINITE)

    def _right_sample(self, stamp: int, d: float, dt: float, status: StepStatus) -> None:
        if status is StepStatus.STALE or status is StepStatus.INVALID:
            self._count_status(status)
            return
        if status is StepStatus.OK:
            self._right_raw += d  # on its own rail
            d = d / self.right_rate()  # onto the left rail
        elif status is not StepStatus.FIRST:
            self._count_status(status)
        self.wheels.right(stamp, d, status)

    def _left_sample(
        self, stamp: int, d_left: float, dt: float, status: StepStatus
    ) -> Increment | None:
        if status is StepStatus.STALE or status is StepStatus.INVALID:
            self._count_status(status)
            return None
        left_ok = status is StepStatus.OK or status is StepStatus.FIRST
        if not left_ok:
            self._count_status(status)
        running = self.running is None or self.running()
        d_right, check, fill, gap = self.wheels.left(stamp, d_left, status, fill_gaps=running)
        raw_right = self._right_raw - self._right_raw_used  # over the same interval
        self._right_raw_used = self._right_raw
        if not running:
            self.last_stamp = stamp
            if self.on_idle is not None:
                self.on_idle(stamp)
            return None
        if status is StepStatus.FIRST:
            d_left, dt = 0.0, 0.0
            d_right = None
        elif dt <= 0.0:
            last = self.last_stamp
            dt = (stamp - last) / NS_PER_S if stamp > last else 0.0
        if gap and d_right is not None:  # the lost left motion is filled from the right
            d_l: float | None = fill  # 0 until a right sample covers the gap
        elif not left_ok:
            d_l = None
        else:
            d_l = d_left + fill
        d, slip = self.combiner.combine(d_l, d_right, dt, check=check)
        if slip:
            diag = self.diagnostics
            diag.slip_updates += 1
            if not self._was_slip:
                diag.slip_events += 1
        self._was_slip = slip
        self.last_stamp = stamp
        return Increment(
            stamp,
            d,
            dt,
            slip,
            d_left if left_ok else 0.0,
            None if d_right is None else raw_right,
            d_right is not None and left_ok and not gap and fill == 0.0,
        )
