"""The localization pipeline both nodes drive: encoders → s → 6-DoF pose, fixes → filter.

Plain Python/numpy (no ROS). Feed it encoder samples (``on_joint_state`` or ``on_ticks``),
fixes (``on_landmark_body``, ``on_landmark_earth``, ``on_navsat``) and (re)initialisations;
it returns a :class:`TrackSample` (s, its variance, speed, flags) per encoder update once
initialised; the pose stage (:class:`PoseBuilder`, ``Pipeline.poses``) turns a sample into a
6-DoF :class:`PoseEstimate`. `Pipeline` composes the stages, each in its own module: the
odometry (`odometry_stage.OdometryStage`: encoder messages → increments), the along-track
filter (`fusion.AlongTrackFilter`), the fixes (`fix_stage.FixStage`: gating, fusion,
recording, re-acquisition), shape matching (`shape_stage.ShapeStage`) and the pose
(`pose.PoseBuilder`); its parameters and records are `pipeline_config`. Stamps are integer
nanoseconds (``stamp_ns``, see :mod:`rail_localization.stamps`): an output carries its
encoder message's stamp exactly. Positions ECEF (``earth``) m; the trolley faces increasing s.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from rail_localization.errors import RailLocalizationError
from rail_localization.fix_stage import (
    EncoderHistory,
    FixStage,
    InitialPoseError,
    cfg_sigma,
    largest_sigma,
)
from rail_localization.fusion import AlongTrackFilter, FixOutcome
from rail_localization.geodesy import lla_to_ecef
from rail_localization.odometry_stage import Increment, OdometryStage
from rail_localization.pipeline_config import (
    FixRecord,
    PipelineConfig,
    PipelineDiagnostics,
    Recording,
)
from rail_localization.pose import (
    CovarianceBuilder,
    PoseBuilder,
    PoseEstimate,
    PoseSolver,
    TrackSample,
    model_sigmas,
)
from rail_localization.shape_matching import ImuIncrement, ShapeMatcher
from rail_localization.shape_stage import ShapeStage

__all__ = [  # re-exported: the stages, the records (pipeline_config), PoseEstimate, TrackSample
    "EncoderHistory",
    "FixRecord",
    "FixStage",
    "Increment",
    "InitialPoseError",
    "OdometryStage",
    "Pipeline",
    "PipelineConfig",
    "PipelineDiagnostics",
    "PoseEstimate",
    "Recording",
    "ShapeStage",
    "TrackSample",
]

if TYPE_CHECKING:
    from rail_localization.track import TrackModel


class Pipeline:
    """Encoders → s → pose, with online fusion of fixes. One instance per trolley run."""

    def __init__(self, track: TrackModel, config: PipelineConfig, *, record: bool = False) -> None:
        """``record``: keep a :class:`Recording` for the offline smoothers. Encoder updates
        return a :class:`~rail_localization.pose.TrackSample` (the along-track state); the
        6-DoF pose is a separate stage, ``self.poses`` (:class:`~rail_localization.pose.
        PoseBuilder`), that the live node runs per sample; the replay builds poses in batch
        (``pose.poses_at`` / ``PoseSolver.solve_batch``)."""
        self.track = track
        self.config = config
        self.record = record
        self.solver = PoseSolver(
            track, wheelbase=config.wheelbase, base_link_offset=config.base_link_offset
        )
        self.filter = AlongTrackFilter(config, length=self.solver.length, s_min=self.solver.s_min)
        # the configured model σ, raised to what the track's survey_sigma allows (if given)
        self.model_sigmas = model_sigmas(
            track,
            cross_track_sigma=config.cross_track_sigma,
            orientation_sigma=config.orientation_sigma,
        )
        self._cov = CovarianceBuilder(
            cross_track_sigma=self.model_sigmas.cross_track,
            orientation_sigma=self.model_sigmas.orientation,
            base_link_offset=config.base_link_offset,
        )
        self.poses = PoseBuilder(self.solver, self._cov)  # the pose stage, per sample
        self.diagnostics = PipelineDiagnostics()
        self._speed = 0.0  # m/s, of the latest increment
        self._was_at_end = False
        self.history = EncoderHistory()  # the odometer and the updates to place fixes by
        # ---- the fix stage: fixes -> gated, fused, recorded; re-acquisition
        self.fixes = FixStage(
            track,
            config,
            self.solver,
            self.filter,
            self.diagnostics,
            self.history,
            initialise=self._initialise,
            on_reacquired=self._reacquired,
        )
        self.reacquirer = self.fixes.reacquirer
        # ---- shape matching (issue 17); None when off: the encoder path is unchanged
        self.shape_stage: ShapeStage | None = None
        self.shape: ShapeMatcher | None = None
        if config.shape_matching:
            self.shape_stage = ShapeStage(
                track,
                config,
                self.filter,
                self.diagnostics,
                fix=self._shape_fix,
                reject=self._reject_message,
            )
            self.shape = self.shape_stage.matcher
        # ---- the odometry stage: encoder messages -> one along-track increment
        solver, filt = self.solver, self.filter
        imu = self.shape_stage is not None and config.use_imu
        self.odometry = OdometryStage(
            config,
            right_rate=lambda: solver.right_rate(filt.s),
            running=lambda: filt.initialised,
            diagnostics=self.diagnostics,
            on_idle=self._take_imu if imu else None,  # the yaw before initialisation is unused
            on_rebase=self._rebased,
        )

    # ------------------------------------------------------------------ state
    @property
    def initialised(self) -> bool:
        """True once s is known (until then no pose is produced)."""
        return self.filter.initialised

    @property
    def s(self) -> float:
        """Current track distance estimate, m (meaningless before initialisation)."""
        return self.filter.s

    @property
    def s_min(self) -> float:
        """Lowest s with a pose (rear wheel on the model), m."""
        return self.solver.s_min

    # ------------------------------------------------------------ encoders
    def on_joint_state(
        self, stamp_ns: int, left_angle: float, right_angle: float
    ) -> TrackSample | None:
        """Both front wheel angles (rad, cumulative, + forward) at one stamp (int ns)."""
        inc = self.odometry.on_joint_state(stamp_ns, left_angle, right_angle)
        return None if inc is None else self._advance(inc)

    def on_ticks(self, stamp_ns: int, wheel: str, ticks: int) -> TrackSample | None:
        """A cumulative 32-bit counter of ``wheel`` ("left" | "right") at ``stamp_ns`` (int
        ns); a sample on each left."""
        inc = self.odometry.on_ticks(stamp_ns, wheel, ticks)
        return None if inc is None else self._advance(inc)

    def take_rejection(self) -> tuple[str, str] | None:
        """(reason code, detail) of the last encoder or gyro message this pipeline dropped,
        once (for the caller's log); None when none since the last call."""
        return self.odometry.take_rejection()

    def take_events(self) -> list[str]:
        """Notable events since the last call (one log line each), e.g. a re-baselined stamp
        stream; the counters stay in `diagnostics`."""
        ev = self.diagnostics.events
        if not ev:
            return []
        out = list(ev)
        ev.clear()
        return out

    @property
    def _last_stamp(self) -> int:
        """ns of the latest left encoder sample (or re-baseline)."""
        return self.odometry.last_stamp

    @property
    def recording(self) -> Recording | None:
        """What the offline smoothers need (``record=True``, once initialised), else None."""
        return self.fixes.recording

    @recording.setter
    def recording(self, value: Recording | None) -> None:
        self.fixes.recording = value

    def _rebased(self, stamp: int) -> None:
        """An encoder stream moved onto a new time base at ``stamp``: fixes are placed on the
        new base from here on; the gyro integration restarts."""
        self.history.clear()
        if self.shape_stage is not None:
            self.shape_stage.reset_imu()

    def _reacquired(self) -> None:
        """s and the scale were re-acquired: the shape window was matched around the old s."""
        if self.shape_stage is not None:
            self.shape_stage.reset()

    def _reject_message(self, reason: str, detail: str) -> None:
        self.odometry.reject(reason, detail)

    def _shape_fix(self, stamp: int, s_obs: float, variance: float) -> FixOutcome:
        """A shape fix: searched within ±3σ of the estimate, so no re-acquisition evidence."""
        return self.fixes.fix(stamp, s_obs, variance, "shape", evidence=False)

    def _advance(self, inc: Increment) -> TrackSample:
        stamp, d, dt, slip = inc[:4]  # stamp_ns, d, dt, slip (a NamedTuple: unpacked at once)
        f = self.filter
        c = f.c
        s = f.predict(d)
        if dt > 0.0:
            self._speed = c * d / dt
        at_end = f.at_end
        if at_end and not self._was_at_end:
            self.diagnostics.end_of_model_events += 1
        self._was_at_end = at_end
        self.history.add(stamp, c * d, d)
        rec = self.fixes.recording
        if rec is not None:
            rec.stamps_ns.append(stamp)  # type: ignore[union-attr]
            rec.increments.append(d)  # type: ignore[union-attr]
        if self.shape_stage is not None:  # after the prediction (and the recorded increment)
            self.shape_stage.step(inc)
            s, at_end = f.s, f.at_end
        self.diagnostics.distance_since_fix = f.distance_since_fix
        return TrackSample(stamp, s, f.s_variance, self._speed, at_end, slip)

    # ------------------------------------------------------- shape matching
    def on_imu(self, stamp_ns: int, yaw_rate: float) -> bool | None:
        """A z gyro reading (rad/s about ``base_link`` z, REP 103: up) at ``stamp_ns`` (int
        ns), taken as the mean rate since the previous reading (rectangle rule). The yaw is
        integrated in the core and handed to the shape matcher per encoder update, over the
        gyro time up to that update's stamp (a gyro lagging the encoders shifts the cut by
        its lag); readings more than 0.5 s apart leave a hole (no gyro over it). Returns
        True when taken, False when not used (``shape_matching`` or ``use_imu`` off), None
        when dropped (non-finite rate, stamp not after the previous one; the reason is in
        :meth:`take_rejection` and ``diagnostics.rejected_messages``)."""
        st = self.shape_stage
        return False if st is None else st.on_imu(stamp_ns, yaw_rate)

    def _take_imu(self, stamp: int) -> ImuIncrement | None:
        """The gyro yaw over (the previous cut, ``stamp``] (`ShapeStage.take_imu`)."""
        st = self.shape_stage
        return None if st is None else st.take_imu(stamp)

    def sample(self, stamp_ns: int | None = None) -> TrackSample | None:
        """The along-track state now, stamped ``stamp_ns`` (int ns; default the last encoder
        stamp); None before initialisation."""
        f = self.filter
        if not f.initialised:
            return None
        t = self._last_stamp if stamp_ns is None else operator.index(stamp_ns)
        return TrackSample(t, f.s, f.s_variance, self._speed, f.at_end, False)

    def pose(self, stamp_ns: int | None = None) -> PoseEstimate | None:
        """The 6-DoF pose now (:meth:`sample` through the pose stage); None before
        initialisation."""
        sample = self.sample(stamp_ns)
        return None if sample is None else self.poses.build(sample)

    # --------------------------------------------------------- initialisation
    def initialise(
        self,
        *,
        s: float | None = None,
        position: ArrayLike | None = None,
        navsat: Sequence[float] | None = None,
        pose: tuple[ArrayLike, ArrayLike] | None = None,
        sigma: float | None = None,
        stamp_ns: int | None = None,
    ) -> float:
        """(Re)initialise from exactly one of: track distance ``s`` (m), an ECEF base_link
        ``position`` (m), ``navsat`` = (lat deg, lon deg, ellipsoidal height m), or ``pose`` =
        (ECEF position, quaternion xyzw). ``sigma``: 1σ of s (m); ``stamp_ns``: int ns (default
        the last encoder stamp). Returns the s used. A position too far from the track (see
        :meth:`on_initial_pose`) raises :class:`InitialPoseError`."""
        given = [x is not None for x in (s, position, navsat, pose)]
        if sum(given) != 1:
            raise RailLocalizationError("initialise needs exactly one of s, position, navsat, pose")
        cfg = self.config
        if s is not None:
            s0, sig, source = float(s), cfg.initial_sigma, "initialpose"
            return self._initialise(s0, cfg_sigma(sigma, sig), stamp_ns, source)
        if position is not None:
            p = np.asarray(position, dtype=float).reshape(3)
            sig, source = cfg.landmark_sigma, "earth"
        elif navsat is not None:
            lat, lon, h = (float(v) for v in navsat)
            p = lla_to_ecef(lat, lon, h)
            sig, source = cfg.gnss_sigma, "gnss"
        else:
            assert pose is not None
            p = np.asarray(pose[0], dtype=float).reshape(3)
            sig, source = cfg.initial_sigma, "initialpose"
        sig = cfg_sigma(sigma, sig)
        s0, dist = self.fixes.project_base_link(p)
        self.fixes.gate_initial_pose(dist, sig)
        return self._initialise(s0, sig, stamp_ns, source)

    def _initialise(self, s: float, sigma: float, stamp: int | None, source: str) -> float:
        t = self._last_stamp if stamp is None else operator.index(stamp)
        f = self.filter
        was = f.initialised
        s0 = f.initialise(s, sigma, keep_scale=True)
        self.reacquirer.clear()
        if self.shape_stage is not None:
            self.shape_stage.reset()  # the window was matched around the old s
        self.history.clear()
        self._was_at_end = f.at_end
        if f.at_end:
            self.diagnostics.end_of_model_events += 1
        self.diagnostics.initialised = True
        if self.record:
            if not was or self.recording is None:
                self.recording = Recording(
                    s0=s0,
                    init_stamp_ns=t,
                    s0_variance=sigma**2,
                    s_min=self.solver.s_min,
                    length=self.solver.length,
                )
            else:
                self.recording.fixes.append(
                    FixRecord(t, len(self.recording.increments), s0, sigma**2, "initialpose", True)
                )
        return s0

    def on_initial_pose(
        self,
        stamp_ns: int,
        position_ecef: ArrayLike,
        quaternion: ArrayLike,
        covariance: ArrayLike | None = None,
    ) -> float:
        """(Re)initialise from a pose in earth at ``stamp_ns`` (int ns); ``covariance`` 6×6
        (position block used). Gated like a fix: a position further from the track than
        ``landmark_match_radius`` + 3σ (σ: the largest position σ of ``covariance``, else
        ``initial_sigma``), or than ``initialpose_max_distance`` whatever the covariance,
        raises :class:`InitialPoseError` (its message is the reason for the log) and
        changes nothing."""
        p = np.asarray(position_ecef, dtype=float).reshape(3)
        s0, dist = self.fixes.project_base_link(p)
        self.fixes.gate_initial_pose(dist, largest_sigma(covariance, self.config.initial_sigma))
        var = self.fixes.along_variance(covariance, s0, enu=False)
        sig = math.sqrt(var) if var is not None else self.config.initial_sigma
        return self._initialise(s0, sig, stamp_ns, "initialpose")

    # ------------------------------------------------------------------ fixes
    def scale_warning(self) -> str | None:
        """A warning when the estimated encoder scale differs from 1 by more than 1 % (and
        by more than 2σ): "wheel radius looks 10 % off: 0.110 m measured vs 0.100 m
        configured"; None otherwise."""
        return self.fixes.scale_warning()

    def on_landmark_body(self, stamp_ns: int, point_body: ArrayLike) -> FixOutcome:
        """A detected target at ``point_body`` (m, base_link frame) at ``stamp_ns`` (int ns)."""
        return self.fixes.on_landmark_body(stamp_ns, point_body)

    def on_landmark_earth(
        self, stamp_ns: int, position_ecef: ArrayLike, covariance: ArrayLike | None = None
    ) -> FixOutcome:
        """An observed base_link position in earth (m) at ``stamp_ns`` (int ns);
        ``covariance`` 3×3 ECEF m² or None. Initialises s when not yet initialised."""
        return self.fixes.on_landmark_earth(stamp_ns, position_ecef, covariance)

    def on_navsat(
        self,
        stamp_ns: int,
        lat_deg: float,
        lon_deg: float,
        height_m: float,
        covariance: ArrayLike | None = None,
        valid: bool = True,
    ) -> FixOutcome:
        """A GNSS fix (WGS84 deg, ellipsoidal m) at ``stamp_ns`` (int ns); ``covariance`` 3×3
        ENU m² (None: unknown). Initialises s when not yet initialised."""
        return self.fixes.on_navsat(stamp_ns, lat_deg, lon_deg, height_m, covariance, valid)
