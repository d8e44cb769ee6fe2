"""The pipeline's parameters and the records it keeps: `PipelineConfig` (every parameter,
SI units, validated), `FixRecord` and `Recording` (what the offline smoothers replay) and
`PipelineDiagnostics` (the counters /diagnostics reports). Plain dataclasses, ROS-free;
re-exported by :mod:`rail_localization.pipeline`.
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from rail_localization.errors import RailLocalizationError
from rail_localization.stamps import NS_PER_S

__all__ = ["FixRecord", "PipelineConfig", "PipelineDiagnostics", "Recording"]

_SHAPE_MIN_WINDOW = 100.0  # m, the matcher's shortest window (ShapeConfig.min_window)


@dataclass(frozen=True, kw_only=True)
class PipelineConfig:
    """All pipeline parameters (SI units)."""

    wheel_radius: float = 0.1  # m, front-left
    right_wheel_radius: float | None = None  # m; None = wheel_radius
    ticks_per_revolution: int = 16000
    wheelbase: float = 1.0  # m, front-left to rear-left
    base_link_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m, body frame
    max_speed: float = 15.0  # m/s; faster increments are glitches
    slip_threshold: float = 0.01  # m/s disagreement of the two wheels
    scale_sigma: float = 0.01  # 1σ prior of the encoder scale error (relative)
    scale_random_walk: float = 1e-5  # 1/√m
    random_walk: float = 1e-3  # m/√m along-track random walk
    landmark_sigma: float = 0.02  # m, 1σ of a landmark fix along track
    gnss_sigma: float = 0.05  # m, used when a NavSatFix has no covariance
    gate_probability: float = 0.999  # χ²(1) gate of fixes
    landmark_match_radius: float = 2.0  # m, detection ↔ surveyed target
    cross_track_sigma: float = 0.005  # m, model cross-track 1σ
    orientation_sigma: float = 0.002  # rad, model orientation 1σ
    fuse: bool = True  # False = pure dead reckoning after initialisation
    glitch_margin: float = 0.01  # m, added to max_speed × Δt before a jump is a glitch
    initial_sigma: float = 0.1  # m, 1σ of an explicit initial s or an initialpose
    slip_history: int = 10  # encoder updates averaged for the "recent speed" of slip checks
    stamp_jump: float = 10.0  # s: an encoder stamp further ahead than this is out of order
    rebaseline_after: int = 5  # consecutive out-of-order stamps on one new time base: rebase
    initialpose_max_distance: float = 50.0  # m: an initial pose further from the track: refused
    reacquire_after: int = 3  # consecutive gated fixes that agree: re-acquire s, scale (0: off)
    # shape matching (issue 17): along-track fixes from the track's curvature signature
    shape_matching: bool = False  # the noise model is simulator-calibrated: opt in
    use_imu: bool = False  # also match the z gyro's yaw (Pipeline.on_imu)
    shape_window: float = 500.0  # m, longest window of travel matched at once
    shape_differential_sigma: float = 0.003  # m, bounded noise of the right − left distance
    gyro_arw: float = 4.4e-5  # rad/√s, angle random walk of the z gyro
    gyro_bias_sigma: float = 2e-4  # rad/s, prior 1σ of the gyro bias

    def __post_init__(self) -> None:
        positive = (
            "wheel_radius",
            "ticks_per_revolution",
            "max_speed",
            "landmark_sigma",
            "gnss_sigma",
            "landmark_match_radius",
            "initial_sigma",
            "slip_history",
            "stamp_jump",
            "rebaseline_after",
            "initialpose_max_distance",
            "shape_differential_sigma",
            "gyro_arw",
            "gyro_bias_sigma",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise RailLocalizationError(f"PipelineConfig.{name} must be > 0")
        nonneg = (
            "wheelbase",
            "slip_threshold",
            "scale_sigma",
            "scale_random_walk",
            "random_walk",
            "cross_track_sigma",
            "orientation_sigma",
            "glitch_margin",
        )
        for name in (*nonneg, "reacquire_after"):
            if not getattr(self, name) >= 0:
                raise RailLocalizationError(f"PipelineConfig.{name} must be >= 0")
        if self.right_wheel_radius is not None and not self.right_wheel_radius > 0:
            raise RailLocalizationError("PipelineConfig.right_wheel_radius must be > 0")
        if not 0.0 < self.gate_probability < 1.0:
            raise RailLocalizationError("PipelineConfig.gate_probability must be in (0, 1)")
        if len(self.base_link_offset) != 3:
            raise RailLocalizationError("PipelineConfig.base_link_offset must have 3 values")
        if not (math.isfinite(self.shape_window) and self.shape_window >= _SHAPE_MIN_WINDOW):
            raise RailLocalizationError(
                f"PipelineConfig.shape_window must be >= {_SHAPE_MIN_WINDOW:g} m"
            )


@dataclass
class FixRecord:
    """A fix as offered to the filter (for the offline smoothers).

    ``index``: increments integrated before it; ``s_obs``: observed s referred to that
    moment (m); ``accepted``: passed the innovation gate (applied online unless fuse=False).
    """

    stamp_ns: int
    index: int
    s_obs: float
    variance: float  # m²
    source: str  # "landmark" | "earth" | "gnss" | "initialpose" | "shape"
    accepted: bool
    landmark_id: str | None = None

    @property
    def stamp(self) -> float:
        """The stamp in float seconds."""
        return self.stamp_ns / NS_PER_S


@dataclass
class Recording:
    """What the offline smoothers need: s0, every integrated increment, every fix.

    While recording, ``stamps_ns`` and ``increments`` are `array.array`s (lists are
    accepted); :meth:`freeze` returns a copy with arrays (int64 ns, float m).
    ``increments`` are the combined measured along-track increments (m, signed, before the
    scale estimate), one per pose output, stamped with the encoder message's stamp (int ns,
    exact).
    """

    s0: float
    init_stamp_ns: int
    # recorded into typed arrays (8 B an item): a list's Python ints and floats, freed at
    # `freeze`, left the small-object heap fragmented (~14 MB more per 30 min of run kept)
    stamps_ns: NDArray[np.int64] | list[int] | array[int] = field(
        default_factory=lambda: array("q")
    )
    increments: NDArray[np.float64] | list[float] | array[float] = field(
        default_factory=lambda: array("d")
    )
    fixes: list[FixRecord] = field(default_factory=list)
    s0_variance: float = 0.0  # m²
    s_min: float = 0.0  # m, lowest s of a pose (rear wheel on the model)
    length: float = math.inf  # m, model length

    @property
    def init_stamp(self) -> float:
        """The initialisation stamp in float seconds."""
        return self.init_stamp_ns / NS_PER_S

    @property
    def stamps(self) -> NDArray[np.float64]:
        """The increments' stamps in float seconds (N,)."""
        return np.asarray(self.stamps_ns, dtype=np.int64).astype(np.float64) / NS_PER_S

    def freeze(self) -> Recording:
        """Copy with ``stamps_ns`` (int64) / ``increments`` (float) as arrays (N,)."""
        return replace(
            self,
            stamps_ns=np.asarray(self.stamps_ns, dtype=np.int64),
            increments=np.asarray(self.increments, dtype=float),
            fixes=list(self.fixes),
        )


@dataclass
class PipelineDiagnostics:
    """Counters and state for /diagnostics."""

    messages: int = 0
    rejected_messages: dict[str, int] = field(default_factory=dict)
    glitches: int = 0
    resets: int = 0
    slip_events: int = 0  # episodes (consecutive slip updates count once)
    slip_updates: int = 0
    fixes_accepted: int = 0
    fixes_rejected: int = 0
    fix_rejections: dict[str, int] = field(default_factory=dict)
    end_of_model_events: int = 0
    initialised: bool = False
    distance_since_fix: float = 0.0  # m
    last_innovation: float = math.nan  # m
    last_nis: float = math.nan
    last_fix_reason: str = ""
    stamp_rebaselines: int = 0  # encoder streams moved onto a new time base
    reacquisitions: int = 0  # s and scale re-acquired from gated fixes that agree
    estimated_scale: float = 1.0  # the filter's encoder scale (true / measured distance)
    # shape matching (config.shape_matching; the fixes also count in fixes_accepted/rejected)
    shape_attempts: int = 0  # windows matched
    shape_fixes_accepted: int = 0
    shape_fixes_rejected: int = 0
    shape_last_reason: str = ""  # the matcher's last verdict ("flat signature", "fix", …)
    shape_last_sigma: float = math.nan  # m, 1σ of the last shape fix
    shape_last_cost_per_dof: float = math.nan  # of the last shape fix: ≈ 1 if the noise fits
    wheel_ratio: float = 0.0  # estimated right/left wheel scale ratio − 1
    gyro_bias: float = 0.0  # rad/s, estimated z gyro bias (Earth rate included)
    imu_messages: int = 0  # gyro readings taken by on_imu
    events: list[str] = field(default_factory=list)  # notable events not yet logged

    def reject_message(self, reason: str) -> None:
        """Count a rejected input message (``reason``: a `Reason` slug)."""
        key = str(reason)
        self.rejected_messages[key] = self.rejected_messages.get(key, 0) + 1
