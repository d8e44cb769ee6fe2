"""The fix stage of the pipeline: fixes → gated along-track observations, fused, recorded,
and the re-acquisition of s and scale from gated fixes that agree.

A fix (a detected landmark in base_link, an observed position in earth, a GNSS fix) is
projected onto the track at the moment it was stamped (`EncoderHistory` places it within
the last encoder updates), gated by the filter's χ² test, fused (unless ``fuse`` is off) and
recorded for the offline smoothers (`FixRecord`). Consecutive gated fixes that agree with
each other re-acquire s and the encoder scale (`Reacquirer`, issue 12). Positions ECEF
(``earth``) m, stamps int ns. ROS-free.
"""

from __future__ import annotations

import bisect
import math
import operator
from collections import deque
from collections.abc import Callable
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rail_localization.errors import RailLocalizationError
from rail_localization.fusion import AlongTrackFilter, FixOutcome, Reacquired, Reacquirer
from rail_localization.geodesy import enu_basis, lla_to_ecef
from rail_localization.pipeline_config import (
    FixRecord,
    PipelineConfig,
    PipelineDiagnostics,
    Recording,
)
from rail_localization.pose import PoseSolver
from rail_localization.reasons import Reason, slug, text
from rail_localization.stamps import NS_PER_S

if TYPE_CHECKING:
    from rail_localization.track import TrackModel

__all__ = ["EncoderHistory", "FixStage", "InitialPoseError", "cfg_sigma"]

HISTORY = 512  # encoder updates kept to place delayed fixes
CLOCK_MISMATCH_NS = NS_PER_S  # a fix stamped this much before the history is taken as "now"

Initialise = Callable[[float, float, int, str], float]
"""``initialise(s m, sigma m, stamp_ns, source) -> s used``: the pipeline's (re)initialisation."""


class EncoderHistory:
    """The odometer and the last ``size`` encoder updates, to refer a fix to its own stamp.

    ``odo``: cumulative integrated distance (m, after the encoder scale), unaffected by
    fixes; ``meas``: cumulative measured distance (m, before the scale).
    """

    def __init__(self, size: int = HISTORY) -> None:
        self.odo = 0.0
        self.meas = 0.0
        self.stamps: deque[int] = deque(maxlen=size)  # ns
        self.odos: deque[float] = deque(maxlen=size)  # m
        self.meass: deque[float] = deque(maxlen=size)  # m

    def add(self, stamp: int, d_scaled: float, d_measured: float) -> None:
        """One encoder update at ``stamp`` (ns): the distance after (m) and before the scale."""
        self.odo += d_scaled
        self.meas += d_measured
        self.stamps.append(stamp)
        self.odos.append(self.odo)
        self.meass.append(self.meas)

    def clear(self) -> None:
        """Forget the updates (re-initialised, or the stamps moved onto a new time base)."""
        self.stamps.clear()
        self.odos.clear()
        self.meass.clear()

    def within(self, stamp: int) -> bool:
        """Is ``stamp`` (ns) within the history (so a fix there is placed exactly)."""
        ts = self.stamps
        return bool(ts) and ts[0] <= stamp <= ts[-1]

    def meas_then(self, stamp: int) -> float:
        """The measured odometer (m, before the scale) at ``stamp`` within the history."""
        ts, ms = self.stamps, self.meass
        i = bisect.bisect_right(ts, stamp)
        if i == 0:
            return ms[0]
        if i == len(ts):
            return ms[-1]
        t0, t1 = ts[i - 1], ts[i]
        w = (stamp - t0) / (t1 - t0) if t1 > t0 else 1.0
        return ms[i - 1] + w * (ms[i] - ms[i - 1])

    def odo_then(self, stamp: int) -> float | None:
        """The odometer (m) at an earlier ``stamp`` (ns); None when the stamp is now or later,
        not positive, or more than 1 s before the history (another clock's)."""
        ts = self.stamps
        if not ts or stamp <= 0 or stamp >= ts[-1] or stamp < ts[0] - CLOCK_MISMATCH_NS:
            return None
        odo = self.odos
        i = bisect.bisect_right(ts, stamp)
        if i == 0:
            return odo[0]
        t0, t1 = ts[i - 1], ts[i]
        w = (stamp - t0) / (t1 - t0) if t1 > t0 else 1.0
        return odo[i - 1] + w * (odo[i] - odo[i - 1])


class InitialPoseError(RailLocalizationError):
    """An initial pose too far from the track to be believed; the message says why."""


class FixStage:
    """Fixes of one pipeline: gating, fusion into ``filter``, recording, re-acquisition.

    ``history``: the encoder updates the pipeline integrated; ``initialise``: the pipeline's
    (re)initialisation, used by a first position fix; ``on_reacquired``: called after s and
    the scale were re-acquired (e.g. to reset the shape matcher). ``recording``: the
    :class:`Recording` fixes are appended to (None: not recording).
    """

    def __init__(
        self,
        track: TrackModel,
        config: PipelineConfig,
        solver: PoseSolver,
        filter: AlongTrackFilter,
        diagnostics: PipelineDiagnostics,
        history: EncoderHistory,
        *,
        initialise: Initialise,
        on_reacquired: Callable[[], None] | None = None,
    ) -> None:
        self.track = track
        self.config = config
        self.solver = solver
        self.filter = filter
        self.diagnostics = diagnostics
        self.history = history
        self.initialise = initialise
        self.on_reacquired = on_reacquired
        self.recording: Recording | None = None
        self.reacquirer = Reacquirer(config, after=config.reacquire_after)
        self._gate_landmarks = np.array([lm.position for lm in track.landmarks], dtype=float)
        self._landmark_s = np.asarray(track.landmark_s, dtype=float).ravel()
        self._landmark_ids = [lm.id for lm in track.landmarks]

    def project_base_link(self, p: NDArray[np.float64]) -> tuple[float, float]:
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

    def along_variance(
        self,
        covariance: ArrayLike | None,
        s: float,
        *,
        enu: bool,
        point: NDArray[np.float64] | None = None,
    ) -> float | None:
        """Variance along the tangent at s (m²) from a 3×3 covariance or a 6×6 one's position
        block (ECEF, or ENU at ``point`` when ``enu``); None when unknown (absent, zero)."""
        C = position_block(covariance)
        if C is None:
            return None
        t = np.asarray(self.track.left.tangent(self.solver.clamp(s)), dtype=float).reshape(3)
        if enu:
            assert point is not None
            t = enu_basis(point) @ t
        v = float(t @ C @ t)
        return v if v > 0.0 else None

    def s_then(self, stamp: int) -> float:
        """Estimated s at an earlier ``stamp`` (ns; odometry back from now)."""
        o = self.history.odo_then(stamp)
        if o is None:
            return self.filter.s  # current, future, unknown or another clock's stamp: now
        return self.solver.clamp(self.filter.s - (self.history.odo - o))

    def reject(self, reason: str) -> FixOutcome:
        reason = str(reason)
        d = self.diagnostics
        d.fixes_rejected += 1
        k = slug(reason)
        d.fix_rejections[k] = d.fix_rejections.get(k, 0) + 1
        d.last_fix_reason = reason
        return FixOutcome.rejected(reason)

    def fix(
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
            elif evidence and math.isfinite(out.innovation) and self.history.within(stamp):
                # gated, and placed by the encoder history: evidence for a re-acquisition (a
                # fix stamped after the latest encoder sample, e.g. a node lagging behind, is
                # referred to "now" and its error is the lag, not the odometry's)
                # the fix at its own moment: observed s and the measured odometer then
                s_at = s_obs - (f.s - self.s_then(stamp))
                m_at = self.history.meas_then(stamp)
                got = self.reacquirer.offer(m_at, s_at, variance, f.c)
                if got is not None:
                    self._reacquire(got, self.history.meas - m_at)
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
        if self.on_reacquired is not None:
            self.on_reacquired()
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
            return self.reject(Reason.NOT_INITIALISED)
        if self._landmark_s.size == 0:
            return self.reject(text(Reason.NO_SURVEYED_LANDMARKS, "none in the track model"))
        s_then = self.s_then(stamp)
        pos, R, _ = self.solver.pose(s_then)
        w = pos + R @ np.asarray(point_body, dtype=float).reshape(3)
        dist = np.linalg.norm(self._gate_landmarks - w, axis=1)
        j = int(np.argmin(dist))
        if dist[j] > self.config.landmark_match_radius:
            return self.reject(
                text(
                    Reason.NO_LANDMARK_NEAR,
                    f"nearest {self._landmark_ids[j]} at {dist[j]:.2f} m",
                )
            )
        s_w = float(np.ravel(self.track.left.closest(w).s)[0])
        s_obs = s_then + (float(self._landmark_s[j]) - s_w) + (self.filter.s - s_then)
        return self.fix(
            stamp, s_obs, self.config.landmark_sigma**2, "landmark", self._landmark_ids[j]
        )

    def on_landmark_earth(
        self, stamp_ns: int, position_ecef: ArrayLike, covariance: ArrayLike | None = None
    ) -> FixOutcome:
        """An observed base_link position in earth (m) at ``stamp_ns`` (int ns);
        ``covariance`` 3×3 ECEF m² or None."""
        stamp = operator.index(stamp_ns)
        p = np.asarray(position_ecef, dtype=float).reshape(3)
        s_p, dist = self.project_base_link(p)
        if dist > self.config.landmark_match_radius:
            return self.reject(text(Reason.FAR_FROM_TRACK, f"{dist:.2f} m from the left rail"))
        var = self.along_variance(covariance, s_p, enu=False)
        var = self.config.landmark_sigma**2 if var is None else var
        if not self.filter.initialised:
            self.initialise(s_p, math.sqrt(var), stamp, "earth")
            return FixOutcome(True, 0.0, 0.0, Reason.INITIALISED.value, s_p, var)
        s_obs = s_p + (self.filter.s - self.s_then(stamp))
        return self.fix(stamp, s_obs, var, "earth")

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
            return self.reject(Reason.INVALID_GNSS_STATUS)
        vals = (lat_deg, lon_deg, height_m)
        if not all(math.isfinite(v) for v in vals):
            return self.reject(text(Reason.INVALID_GNSS_FIX, "non-finite coordinates"))
        p = lla_to_ecef(*vals)
        s_p, dist = self.project_base_link(p)
        var = self.along_variance(covariance, s_p, enu=True, point=p)
        sigma_h = math.sqrt(var) if var is not None else self.config.gnss_sigma
        if covariance is not None and np.size(covariance) == 9:
            c = np.asarray(covariance, dtype=float).reshape(3, 3)
            sigma_h = math.sqrt(max(float(c[0, 0]), float(c[1, 1]), sigma_h**2))
        if dist > self.config.landmark_match_radius + 3.0 * sigma_h:
            return self.reject(text(Reason.FAR_FROM_TRACK, f"{dist:.2f} m from the left rail"))
        var = self.config.gnss_sigma**2 if var is None else var
        if not self.filter.initialised:
            self.initialise(s_p, math.sqrt(var), stamp, "gnss")
            return FixOutcome(True, 0.0, 0.0, Reason.INITIALISED.value, s_p, var)
        s_obs = s_p + (self.filter.s - self.s_then(stamp))
        return self.fix(stamp, s_obs, var, "gnss")

    def gate_initial_pose(self, dist: float, sigma: float) -> None:
        """Refuse a pose ``dist`` m from the track with 1σ ``sigma`` (m) as a fix would be:
        beyond ``landmark_match_radius + 3σ``, and in any case beyond
        ``initialpose_max_distance`` (counted in ``fix_rejections``; raises
        :class:`InitialPoseError`)."""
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
        self.reject(why)
        raise InitialPoseError(f"initial pose refused: {why}")


def position_block(covariance: ArrayLike | None) -> NDArray[np.float64] | None:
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


def largest_sigma(covariance: ArrayLike | None, default: float) -> float:
    """Largest position 1σ (m) of a 6×6 (or 3×3) covariance; ``default`` when unknown."""
    C = position_block(covariance)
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
