"""The localization pipeline both nodes drive: encoders → s → 6-DoF pose, fixes → filter.

Plain Python/numpy (no ROS). Feed it encoder samples (``on_joint_state`` or ``on_ticks``),
fixes (``on_landmark_body``, ``on_landmark_earth``, ``on_navsat``) and (re)initialisations;
it returns a :class:`TrackSample` (s, its variance, speed, flags) per encoder update once
initialised; the pose stage (:class:`PoseBuilder`, ``Pipeline.poses``) turns a sample into a
6-DoF :class:`PoseEstimate`. Stamps are integer
nanoseconds (``stamp_ns``, see :mod:`rail_localization.stamps`): an output carries its
encoder message's stamp exactly. Positions ECEF (``earth``) m; the trolley faces increasing s.
"""

from __future__ import annotations

import bisect
import math
import operator
from collections import deque
from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rail_localization.errors import RailLocalizationError
from rail_localization.fusion import AlongTrackFilter, FixOutcome, Reacquired, Reacquirer
from rail_localization.geodesy import enu_basis, lla_to_ecef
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
from rail_localization.reasons import Reason, slug, text
from rail_localization.shape_matching import ImuIncrement, ShapeConfig, ShapeFix, ShapeMatcher
from rail_localization.stamps import NS_PER_S

__all__ = [  # re-exported here: PoseEstimate, TrackSample (pose.py), the records (pipeline_config)
    "FixRecord",
    "Increment",
    "InitialPoseError",
    "OdometryStage",
    "Pipeline",
    "PipelineConfig",
    "PipelineDiagnostics",
    "PoseEstimate",
    "Recording",
    "TrackSample",
]

if TYPE_CHECKING:
    from rail_localization.track import TrackModel

_HISTORY = 512  # encoder updates kept to place delayed fixes
_CLOCK_MISMATCH_NS = NS_PER_S  # a fix stamped this much before the history is taken as "now"
_IMU_GAP_NS = 500_000_000  # gyro readings further apart than this leave a hole (no yaw)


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
        self.recording: Recording | None = None
        self._gate_landmarks = np.array([lm.position for lm in track.landmarks], dtype=float)
        self._landmark_s = np.asarray(track.landmark_s, dtype=float).ravel()
        self._landmark_ids = [lm.id for lm in track.landmarks]
        self._speed = 0.0
        self._odo = 0.0  # cumulative integrated distance (m), unaffected by fixes
        self._hist_t: deque[int] = deque(maxlen=_HISTORY)  # ns
        self._hist_odo: deque[float] = deque(maxlen=_HISTORY)
        self._hist_meas: deque[float] = deque(maxlen=_HISTORY)  # measured odometer, m
        self._was_at_end = False
        self._meas = 0.0  # m, cumulative measured increments (before the scale)
        self.reacquirer = Reacquirer(config, after=config.reacquire_after)
        # ---- shape matching (issue 17); None when off: the encoder path is unchanged
        self.shape: ShapeMatcher | None = None
        if config.shape_matching:
            self.shape = ShapeMatcher(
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
        # gyro z integration between encoder updates (on_imu; use_imu)
        self._imu_last: int | None = None  # ns of the latest reading
        self._imu_cut: int | None = None  # ns up to which the yaw was handed on
        self._imu_buf: deque[tuple[int, int, float]] = deque()  # (t0, t1] ns, rate rad/s
        self._imu_hole = -1  # ns: yaw unknown up to this stamp (a gap in the readings)
        # ---- the odometry stage: encoder messages -> one along-track increment
        solver, filt = self.solver, self.filter
        imu = self.shape is not None and config.use_imu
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

    def _rebased(self, stamp: int) -> None:
        """An encoder stream moved onto a new time base at ``stamp``: fixes are placed on the
        new base from here on; the gyro integration restarts."""
        self._hist_t.clear()
        self._hist_odo.clear()
        self._hist_meas.clear()
        if self.shape is not None:
            self._imu_reset()

    def _advance(self, inc: Increment) -> TrackSample:
        stamp, d, dt, slip = inc.stamp_ns, inc.d, inc.dt, inc.slip
        f = self.filter
        c = f.c
        s = f.predict(d)
        self._odo += c * d
        self._meas += d
        if dt > 0.0:
            self._speed = c * d / dt
        at_end = f.at_end
        if at_end and not self._was_at_end:
            self.diagnostics.end_of_model_events += 1
        self._was_at_end = at_end
        self._hist_t.append(stamp)
        self._hist_odo.append(self._odo)
        self._hist_meas.append(self._meas)
        rec = self.recording
        if rec is not None:
            rec.stamps_ns.append(stamp)  # type: ignore[union-attr]
            rec.increments.append(d)  # type: ignore[union-attr]
        if self.shape is not None:  # after the prediction (and the recorded increment)
            self._shape_step(inc)
            s, at_end = f.s, f.at_end
        self.diagnostics.distance_since_fix = f.distance_since_fix
        return TrackSample(stamp, s, f.s_variance, self._speed, at_end, slip)

    # ------------------------------------------------------- shape matching
    def _shape_step(self, inc: Increment) -> None:
        """One encoder update through the shape matcher; a :class:`ShapeFix` is fused and
        recorded like a landmark fix (source ``"shape"``, at this update's stamp)."""
        m = self.shape
        assert m is not None
        f = self.filter
        stamp, d, slip = inc.stamp_ns, inc.d, inc.slip
        unusable = not inc.usable
        if unusable or inc.d_right is None:  # no right − left difference: excluded like a slip
            d_left = d_right = d
        else:
            d_left, d_right = inc.d_left, inc.d_right
        imu = self._take_imu(stamp) if self.config.use_imu else None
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
            self._shape_fix(stamp, fix)

    def _shape_fix(self, stamp: int, fix: ShapeFix) -> FixOutcome:
        out = self._fix(stamp, fix.s, fix.variance, "shape", evidence=False)
        self.diagnostics.shape_last_sigma = fix.sigma
        self.diagnostics.shape_last_cost_per_dof = fix.cost_per_dof
        if out.accepted:
            self.diagnostics.shape_fixes_accepted += 1
        else:
            self.diagnostics.shape_fixes_rejected += 1
        return out

    def on_imu(self, stamp_ns: int, yaw_rate: float) -> bool | None:
        """A z gyro reading (rad/s about ``base_link`` z, REP 103: up) at ``stamp_ns`` (int
        ns), taken as the mean rate since the previous reading (rectangle rule). The yaw is
        integrated in the core and handed to the shape matcher per encoder update, over the
        gyro time up to that update's stamp (a gyro lagging the encoders shifts the cut by
        its lag); readings more than 0.5 s apart leave a hole (no gyro over it). Returns
        True when taken, False when not used (``shape_matching`` or ``use_imu`` off), None
        when dropped (non-finite rate, stamp not after the previous one; the reason is in
        :meth:`take_rejection` and ``diagnostics.rejected_messages``)."""
        stamp = operator.index(stamp_ns)
        if self.shape is None or not self.config.use_imu:
            return False
        diag = self.diagnostics
        last = self._imu_last
        if not math.isfinite(yaw_rate):
            why = "imu_non_finite"
            detail = f"imu yaw rate {yaw_rate}"
        elif last is not None and stamp <= last:
            why = "imu_stamp_backwards"
            detail = f"imu stamp {stamp} ns, last {last} ns"
        else:
            diag.imu_messages += 1
            if last is None or stamp - last > _IMU_GAP_NS:
                self._imu_hole = stamp  # the yaw before this reading is unknown
            else:
                self._imu_buf.append((last, stamp, float(yaw_rate)))
            self._imu_last = stamp
            return True
        self.odometry.reject(why, detail)
        return None

    def _take_imu(self, stamp: int) -> ImuIncrement | None:
        """The gyro yaw (rad) over (the previous cut, min(stamp, latest reading)] ns; None
        without a gyro, with a stale one (> 0.5 s behind) or across a hole."""
        last = self._imu_last
        if last is None:
            return None
        cut = self._imu_cut
        new = min(stamp, last)
        buf = self._imu_buf
        if cut is None or stamp - last > _IMU_GAP_NS:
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

    def _imu_reset(self) -> None:
        """Forget the gyro integration (the encoder stamps moved onto another time base)."""
        self._imu_last = self._imu_cut = None
        self._imu_buf.clear()
        self._imu_hole = -1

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
        s0, dist = self._project_base_link(p)
        self._gate_initial_pose(dist, sig)
        return self._initialise(s0, sig, stamp_ns, source)

    def _gate_initial_pose(self, dist: float, sigma: float) -> None:
        """Refuse a pose ``dist`` m from the track with 1σ ``sigma`` (m) as a fix would be:
        beyond ``landmark_match_radius + 3σ``, and in any case beyond
        ``initialpose_max_distance`` (counted in ``fix_rejections``; raises)."""
        cfg = self.config
        gate = cfg.landmark_match_radius + 3.0 * sigma
        cap = cfg.initialpose_max_distance
        if math.isfinite(dist) and dist <= min(gate, cap):
            return
        limit = (
            f"beyond {min(gate, cap):.2f} m (match radius {cfg.landmark_match_radius:g} m + "
            f"3σ {sigma:.3g} m = {gate:.2f} m; cap {cap:g} m)"
        )
        why = text(Reason.INITIALPOSE_FAR_FROM_TRACK, f"{dist:.1f} m from the track, {limit}")
        self._reject(why)
        raise InitialPoseError(f"initial pose refused: {why}")

    def _initialise(self, s: float, sigma: float, stamp: int | None, source: str) -> float:
        t = self._last_stamp if stamp is None else operator.index(stamp)
        f = self.filter
        was = f.initialised
        s0 = f.initialise(s, sigma, keep_scale=True)
        self.reacquirer.clear()
        if self.shape is not None:
            self.shape.reset()  # the window was matched around the old s
        self._hist_t.clear()
        self._hist_odo.clear()
        self._hist_meas.clear()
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
        s0, dist = self._project_base_link(p)
        self._gate_initial_pose(dist, _largest_sigma(covariance, self.config.initial_sigma))
        var = self._along_variance(covariance, s0, enu=False)
        sig = math.sqrt(var) if var is not None else self.config.initial_sigma
        return self._initialise(s0, sig, stamp_ns, "initialpose")

    # ------------------------------------------------------------------ fixes
    def _project_base_link(self, p: NDArray[np.float64]) -> tuple[float, float]:
        """(s, distance to the left rail m) of an observed base_link position p (ECEF)."""
        left = self.track.left
        proj = left.closest(p)
        s = float(np.ravel(proj.s)[0])
        dist = float(np.ravel(proj.distance)[0])
        if self.solver.has_offset:  # base_link is off the rail: fixed point of the offset
            for _ in range(6):  # contracts by ~curvature × |offset| per pass
                _, R, _ = self.solver.pose(self.solver.clamp(s))
                proj = left.closest(p - R @ self.solver.offset)
                s_new = float(np.ravel(proj.s)[0])
                dist = float(np.ravel(proj.distance)[0])
                done = abs(s_new - s) < 1e-9
                s = s_new
                if done:
                    break
        return s, dist

    def _along_variance(
        self,
        covariance: ArrayLike | None,
        s: float,
        *,
        enu: bool,
        point: NDArray[np.float64] | None = None,
    ) -> float | None:
        """Variance along the tangent at s (m²) from a 3×3 covariance or a 6×6 one's position
        block (ECEF, or ENU at ``point`` when ``enu``); None when unknown (absent, zero)."""
        C = _position_block(covariance)
        if C is None:
            return None
        t = np.asarray(self.track.left.tangent(self.solver.clamp(s)), dtype=float).reshape(3)
        if enu:
            assert point is not None
            t = enu_basis(point) @ t
        v = float(t @ C @ t)
        return v if v > 0.0 else None

    def _meas_then(self, stamp: int) -> float:
        """The measured odometer (m, before the scale) at ``stamp`` within the history."""
        ts, ms = self._hist_t, self._hist_meas
        i = bisect.bisect_right(ts, stamp)
        if i == 0:
            return ms[0]
        if i == len(ts):
            return ms[-1]
        t0, t1 = ts[i - 1], ts[i]
        w = (stamp - t0) / (t1 - t0) if t1 > t0 else 1.0
        return ms[i - 1] + w * (ms[i] - ms[i - 1])

    def _within_history(self, stamp: int) -> bool:
        """Is ``stamp`` (ns) within the encoder history (so a fix there is placed exactly)."""
        ts = self._hist_t
        return bool(ts) and ts[0] <= stamp <= ts[-1]

    def _s_then(self, stamp: int) -> float:
        """Estimated s at an earlier ``stamp`` (ns; odometry back from now)."""
        ts = self._hist_t
        if not ts or stamp <= 0 or stamp >= ts[-1] or stamp < ts[0] - _CLOCK_MISMATCH_NS:
            return self.filter.s  # current, future, unknown or another clock's stamp: now
        odo = self._hist_odo
        i = bisect.bisect_right(ts, stamp)
        if i == 0:
            o = odo[0]
        else:
            t0, t1 = ts[i - 1], ts[i]
            w = (stamp - t0) / (t1 - t0) if t1 > t0 else 1.0
            o = odo[i - 1] + w * (odo[i] - odo[i - 1])
        return self.solver.clamp(self.filter.s - (self._odo - o))

    def _reject(self, reason: str) -> FixOutcome:
        reason = str(reason)
        d = self.diagnostics
        d.fixes_rejected += 1
        k = slug(reason)
        d.fix_rejections[k] = d.fix_rejections.get(k, 0) + 1
        d.last_fix_reason = reason
        return FixOutcome.rejected(reason)

    def _fix(
        self,
        stamp: int,
        s_obs: float,
        variance: float,
        source: str,
        landmark_id: str | None = None,
        *,
        evidence: bool = True,
    ) -> FixOutcome:
        """Gate and apply (``fuse``) one fix, record it, count it; ``evidence``: a gated fix
        may count towards a re-acquisition (not a shape fix: it is searched within ±3σ of the
        estimate, so it cannot testify to a larger error)."""
        f = self.filter
        out = f.update(s_obs, variance, apply=self.config.fuse)
        if self.recording is not None:
            self.recording.fixes.append(
                FixRecord(
                    stamp,
                    len(self.recording.increments),
                    s_obs,
                    variance,
                    source,
                    out.accepted,
                    landmark_id,
                )
            )
        if self.config.fuse:
            if out.accepted:
                self.reacquirer.clear()
            elif evidence and math.isfinite(out.innovation) and self._within_history(stamp):
                # gated, and placed by the encoder history: evidence for a re-acquisition (a
                # fix stamped after the latest encoder sample, e.g. a node lagging behind, is
                # referred to "now" and its error is the lag, not the odometry's)
                # the fix at its own moment: observed s and the measured odometer then
                s_at = s_obs - (f.s - self._s_then(stamp))
                m_at = self._meas_then(stamp)
                got = self.reacquirer.offer(m_at, s_at, variance, f.c)
                if got is not None:
                    self._reacquire(got, self._meas - m_at)
        d = self.diagnostics
        d.last_innovation, d.last_nis = out.innovation, out.nis
        d.distance_since_fix = f.distance_since_fix
        d.estimated_scale = f.c
        if out.accepted and not self.config.fuse:
            why = text(Reason.FUSION_DISABLED, "the fix passed the gate")
            out = replace(out, accepted=False, reason=why)
        if out.accepted:
            d.fixes_accepted += 1
            d.last_fix_reason = out.reason
        else:
            d.fixes_rejected += 1
            k = slug(out.reason)
            d.fix_rejections[k] = d.fix_rejections.get(k, 0) + 1
            d.last_fix_reason = out.reason
        return out

    def _reacquire(self, got: Reacquired, since: float) -> None:
        """Take ``s`` and the scale fitted to consecutive gated fixes that agree (issue 12:
        a wrong wheel radius must not make every later fix fail the gate); ``since``: the
        measured distance (m) from the latest of them to now."""
        f = self.filter
        before = f.s
        P = np.array(got.P, dtype=float)
        if math.isfinite(P[1, 1]):  # carried from the latest fix to now
            P[0, 0] += 2.0 * since * P[0, 1] + since * since * P[1, 1]
            P[0, 1] = P[1, 0] = P[0, 1] + since * P[1, 1]
        f.set_state(got.s + got.c * since, got.c, P)
        if self.shape is not None:
            self.shape.reset()
        d = self.diagnostics
        d.reacquisitions += 1
        d.estimated_scale = f.c
        d.events.append(
            f"re-acquired from {got.count} consecutive rejected fixes that agree: s "
            f"{before:.2f} -> {f.s:.2f} m, encoder scale {f.c:.4f}"
        )
        warning = self.scale_warning()
        if warning is not None:
            d.events.append(warning)

    def scale_warning(self) -> str | None:
        """A warning when the estimated encoder scale differs from 1 by more than 1 % (and
        by more than 2σ): "wheel radius looks 10 % off: 0.110 m measured vs 0.100 m
        configured"; None otherwise."""
        f = self.filter
        err = f.c - 1.0
        if not f.initialised or abs(err) <= 0.01 or abs(err) <= 2.0 * math.sqrt(f.P[1, 1]):
            return None
        r = self.config.wheel_radius
        return (
            f"wheel radius looks {abs(err) * 100:.0f} % off: {r * f.c:.3f} m measured vs "
            f"{r:.3f} m configured"
        )

    def on_landmark_body(self, stamp_ns: int, point_body: ArrayLike) -> FixOutcome:
        """A detected target at ``point_body`` (m, base_link frame) at ``stamp_ns`` (int ns)."""
        stamp = operator.index(stamp_ns)
        if not self.filter.initialised:
            return self._reject(Reason.NOT_INITIALISED)
        if self._landmark_s.size == 0:
            return self._reject(text(Reason.NO_SURVEYED_LANDMARKS, "none in the track model"))
        s_then = self._s_then(stamp)
        pos, R, _ = self.solver.pose(s_then)
        w = pos + R @ np.asarray(point_body, dtype=float).reshape(3)
        dist = np.linalg.norm(self._gate_landmarks - w, axis=1)
        j = int(np.argmin(dist))
        if dist[j] > self.config.landmark_match_radius:
            return self._reject(
                text(
                    Reason.NO_LANDMARK_NEAR,
                    f"nearest {self._landmark_ids[j]} at {dist[j]:.2f} m",
                )
            )
        s_w = float(np.ravel(self.track.left.closest(w).s)[0])
        s_obs = s_then + (float(self._landmark_s[j]) - s_w) + (self.filter.s - s_then)
        return self._fix(
            stamp, s_obs, self.config.landmark_sigma**2, "landmark", self._landmark_ids[j]
        )

    def on_landmark_earth(
        self, stamp_ns: int, position_ecef: ArrayLike, covariance: ArrayLike | None = None
    ) -> FixOutcome:
        """An observed base_link position in earth (m) at ``stamp_ns`` (int ns);
        ``covariance`` 3×3 ECEF m² or None."""
        stamp = operator.index(stamp_ns)
        p = np.asarray(position_ecef, dtype=float).reshape(3)
        s_p, dist = self._project_base_link(p)
        if dist > self.config.landmark_match_radius:
            return self._reject(text(Reason.FAR_FROM_TRACK, f"{dist:.2f} m from the left rail"))
        var = self._along_variance(covariance, s_p, enu=False)
        var = self.config.landmark_sigma**2 if var is None else var
        if not self.filter.initialised:
            self._initialise(s_p, math.sqrt(var), stamp, "earth")
            return FixOutcome(True, 0.0, 0.0, Reason.INITIALISED.value, s_p, var)
        s_obs = s_p + (self.filter.s - self._s_then(stamp))
        return self._fix(stamp, s_obs, var, "earth")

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
        ENU m² (None: unknown)."""
        stamp = operator.index(stamp_ns)
        if not valid:
            return self._reject(Reason.INVALID_GNSS_STATUS)
        vals = (lat_deg, lon_deg, height_m)
        if not all(math.isfinite(v) for v in vals):
            return self._reject(text(Reason.INVALID_GNSS_FIX, "non-finite coordinates"))
        p = lla_to_ecef(*vals)
        s_p, dist = self._project_base_link(p)
        var = self._along_variance(covariance, s_p, enu=True, point=p)
        sigma_h = math.sqrt(var) if var is not None else self.config.gnss_sigma
        if covariance is not None and np.size(covariance) == 9:
            c = np.asarray(covariance, dtype=float).reshape(3, 3)
            sigma_h = math.sqrt(max(float(c[0, 0]), float(c[1, 1]), sigma_h**2))
        if dist > self.config.landmark_match_radius + 3.0 * sigma_h:
            return self._reject(text(Reason.FAR_FROM_TRACK, f"{dist:.2f} m from the left rail"))
        var = self.config.gnss_sigma**2 if var is None else var
        if not self.filter.initialised:
            self._initialise(s_p, math.sqrt(var), stamp, "gnss")
            return FixOutcome(True, 0.0, 0.0, Reason.INITIALISED.value, s_p, var)
        s_obs = s_p + (self.filter.s - self._s_then(stamp))
        return self._fix(stamp, s_obs, var, "gnss")


class InitialPoseError(RailLocalizationError):
    """An initial pose too far from the track to be believed; the message says why."""


def _position_block(covariance: ArrayLike | None) -> NDArray[np.float64] | None:
    """The 3×3 position block of a 3×3 or 6×6 covariance (m²); None when it is absent, of
    another size, not finite or all zero (unknown)."""
    if covariance is None:
        return None
    C = np.asarray(covariance, dtype=float)
    if C.size == 36:
        C = C.reshape(6, 6)[:3, :3]
    elif C.size == 9:
        C = C.reshape(3, 3)
    else:
        return None
    if not np.all(np.isfinite(C)) or not np.any(C != 0.0):
        return None
    return C


def _largest_sigma(covariance: ArrayLike | None, default: float) -> float:
    """Largest position 1σ (m) of a 6×6 (or 3×3) covariance; ``default`` when unknown."""
    C = _position_block(covariance)
    if C is None:
        return default
    top = float(np.max(np.linalg.eigvalsh(0.5 * (C + C.T))))
    return math.sqrt(top) if top > 0.0 else default


def cfg_sigma(sigma: float | None, default: float) -> float:
    """``sigma`` if given (validated ≥ 0), else ``default``."""
    if sigma is None:
        return default
    if not sigma >= 0.0:
        raise RailLocalizationError(f"sigma must be >= 0, got {sigma}")
    return float(sigma)
