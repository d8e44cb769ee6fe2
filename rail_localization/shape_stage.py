"""The shape-matching stage of the pipeline: the gyro yaw between encoder updates, and one
`ShapeMatcher` update per along-track increment.

`on_imu` takes z-gyro readings (rad/s about ``base_link`` z, REP 103 up) and integrates
them in the core; per encoder update `step` hands the matcher the two wheels' own distances
(the right − left difference measures the track's curvature) and the yaw over the gyro time
up to that update's stamp, and fuses a `ShapeFix` through the caller's ``fix`` (like a
landmark fix, source ``"shape"``). Stamps integer ns. ROS-free.
"""

from __future__ import annotations

import math
import operator
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING

from rail_localization.fusion import AlongTrackFilter, FixOutcome
from rail_localization.odometry_stage import Increment
from rail_localization.pipeline_config import PipelineConfig, PipelineDiagnostics
from rail_localization.shape_matching import ImuIncrement, ShapeConfig, ShapeFix, ShapeMatcher
from rail_localization.stamps import NS_PER_S

if TYPE_CHECKING:
    from rail_localization.track import TrackModel

__all__ = ["IMU_GAP_NS", "ShapeStage"]

IMU_GAP_NS = 500_000_000  # gyro readings further apart than this leave a hole (no yaw)

FixFunction = Callable[[int, float, float], FixOutcome]
"""``fix(stamp_ns, s_obs m, variance m²)``: gate, fuse and record a shape fix."""


class ShapeStage:
    """Shape matching of one pipeline: the `ShapeMatcher` (``matcher``) and the gyro yaw.

    ``filter``: the along-track filter whose s, σ and scale the matcher searches around;
    ``fix``: how a shape fix is fused (the pipeline's fix stage, no re-acquisition
    evidence); ``reject(reason, detail)``: how a dropped gyro reading is counted;
    ``diagnostics``: where the shape counters go.
    """

    def __init__(
        self,
        track: TrackModel,
        config: PipelineConfig,
        filter: AlongTrackFilter,
        diagnostics: PipelineDiagnostics,
        *,
        fix: FixFunction,
        reject: Callable[[str, str], None],
    ) -> None:
        self.config = config
        self.use_imu = config.use_imu
        self.filter = filter
        self.diagnostics = diagnostics
        self.fix = fix
        self.reject = reject
        self.matcher = ShapeMatcher(
            track,
            ShapeConfig(
                window=config.shape_window,
                differential_sigma=config.shape_differential_sigma,
                gyro_arw=config.gyro_arw,
                gyro_bias_sigma=config.gyro_bias_sigma,
                use_imu=config.use_imu,
            ),
            wheelbase=config.wheelbase,
        )
        self._imu_last: int | None = None  # ns of the latest reading
        self._imu_cut: int | None = None  # ns up to which the yaw was handed on
        self._imu_buf: deque[tuple[int, int, float]] = deque()  # (t0, t1] ns, rate rad/s
        self._imu_hole = -1  # ns: yaw unknown up to this stamp (a gap in the readings)

    def reset(self) -> None:
        """Forget the matched window (s was re-initialised or re-acquired around another s)."""
        self.matcher.reset()

    # ------------------------------------------------------------ encoders
    def step(self, inc: Increment) -> None:
        """One encoder update (after the filter's prediction) through the matcher; a
        :class:`ShapeFix` is fused through ``fix`` at this update's stamp."""
        m = self.matcher
        f = self.filter
        stamp, d, slip = inc.stamp_ns, inc.d, inc.slip
        unusable = not inc.usable
        if unusable or inc.d_right is None:  # no right − left difference: excluded like a slip
            d_left = d_right = d
        else:
            d_left, d_right = inc.d_left, inc.d_right
        imu = self.take_imu(stamp) if self.use_imu else None
        fix = m.update(
            f.s,
            math.sqrt(f.s_variance),
            d_left,
            d_right,
            slip or unusable,
            imu,
            d=d,
            scale=f.c,
            sigma_scale=math.sqrt(f.scale_variance),
        )
        diag = self.diagnostics
        diag.shape_attempts = m.attempts
        diag.shape_last_reason = m.last_reason
        diag.wheel_ratio = m.ratio.alpha
        diag.gyro_bias = m.bias.x
        if fix is not None:
            self._fuse(stamp, fix)

    def _fuse(self, stamp: int, fix: ShapeFix) -> FixOutcome:
        out = self.fix(stamp, fix.s, fix.variance)
        diag = self.diagnostics
        diag.shape_last_sigma = fix.sigma
        diag.shape_last_cost_per_dof = fix.cost_per_dof
        if out.accepted:
            diag.shape_fixes_accepted += 1
        else:
            diag.shape_fixes_rejected += 1
        return out

    # ------------------------------------------------------------ the gyro
    def on_imu(self, stamp_ns: int, yaw_rate: float) -> bool | None:
        """A z gyro reading (rad/s) at ``stamp_ns`` (int ns), taken as the mean rate since
        the previous reading (rectangle rule); readings more than 0.5 s apart leave a hole
        (no gyro over it). True when taken, False when ``use_imu`` is off, None when dropped
        (non-finite rate, stamp not after the previous one; told to ``reject``)."""
        stamp = operator.index(stamp_ns)
        if not self.use_imu:
            return False
        last = self._imu_last
        if not math.isfinite(yaw_rate):
            why = "imu_non_finite"
            detail = f"imu yaw rate {yaw_rate}"
        elif last is not None and stamp <= last:
            why = "imu_stamp_backwards"
            detail = f"imu stamp {stamp} ns, last {last} ns"
        else:
            self.diagnostics.imu_messages += 1
            if last is None or stamp - last > IMU_GAP_NS:
                self._imu_hole = stamp  # the yaw before this reading is unknown
            else:
                self._imu_buf.append((last, stamp, float(yaw_rate)))
            self._imu_last = stamp
            return True
        self.reject(why, detail)
        return None

    def take_imu(self, stamp: int) -> ImuIncrement | None:
        """The gyro yaw (rad) over (the previous cut, min(stamp, latest reading)] ns; None
        without a gyro, with a stale one (> 0.5 s behind) or across a hole. A gyro lagging
        the encoders shifts the cut by its lag."""
        last = self._imu_last
        if last is None:
            return None
        cut = self._imu_cut
        new = min(stamp, last)
        buf = self._imu_buf
        if cut is None or stamp - last > IMU_GAP_NS:
            self._imu_cut = new if cut is None else max(cut, new)
            while buf and buf[0][1] <= self._imu_cut:
                buf.popleft()
            return None
        if new <= cut:
            return ImuIncrement(0.0, 0.0)
        yaw = 0.0
        for t0, t1, rate in buf:
            if t0 >= new:
                break
            a = t0 if t0 > cut else cut
            b = t1 if t1 < new else new
            if b > a:
                yaw += rate * (b - a)
        while buf and buf[0][1] <= new:
            buf.popleft()
        hole = self._imu_hole > cut
        self._imu_cut = new
        if hole:
            return None
        return ImuIncrement(yaw / NS_PER_S, (new - cut) / NS_PER_S)

    def reset_imu(self) -> None:
        """Forget the gyro integration (the encoder stamps moved onto another time base)."""
        self._imu_last = self._imu_cut = None
        self._imu_buf.clear()
        self._imu_hole = -1
