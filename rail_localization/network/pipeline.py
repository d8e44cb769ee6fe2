"""Encoders → (track, s) → 6-DoF pose on a 3-D track network, with fixes: the network's
counterpart of :class:`rail_localization.pipeline.Pipeline` (same call surface, so
``adapter.py`` drives either).

One implementation of dead reckoning: the :class:`~rail_localization.odometry_stage.
OdometryStage` turns wheel messages into increments (the right wheel mapped onto the left
rail with the best hypothesis' ``right_rate``), the
:class:`~rail_localization.network.tracker.NetworkTracker` moves every hypothesis by them.
Samples and poses are those of the most probable hypothesis.

At a facing split (issue 15) the :class:`BranchStage` scores the new hypotheses (the legs)
by the right − left wheel difference since the toe (:class:`~rail_localization.network.
branch.BranchEvidence`, slip verdicts per leg from :class:`~rail_localization.network.
branch.BranchSlipCheck`), with the right/left encoder scale ratio calibrated online
(:class:`~rail_localization.network.branch.WheelScaleEstimator`) wherever the geometry is
known (no turnout open, best hypothesis at p ≥ 0.999). Trailing moves are certain from the
topology (one successor, no evidence).
"""

from __future__ import annotations

import math
import operator
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rail_localization.errors import RailLocalizationError
from rail_localization.fusion import AlongTrackFilter, FixOutcome
from rail_localization.geodesy import lla_to_ecef
from rail_localization.network.branch_stage import NO_LEGS, BranchStage
from rail_localization.network.model import TrackNetwork
from rail_localization.network.tracker import (
    Entry,
    Hypothesis,
    HypothesisFix,
    NetworkTracker,
    TrackerConfig,
)
from rail_localization.odometry_stage import Increment, OdometryStage
from rail_localization.pipeline import InitialPoseError
from rail_localization.pipeline_config import PipelineConfig, PipelineDiagnostics
from rail_localization.pose import (
    CovarianceBuilder,
    ModelSigmas,
    PoseEstimate,
    quaternion_from_rows,
)
from rail_localization.reasons import Reason, text

Vec = NDArray[np.float64]
_HISTORY = 512  # encoder updates kept to refer a fix to its stamp (5 s at 100 Hz)


class NetworkSample(NamedTuple):
    """The best hypothesis after one encoder update (the pose stage's input).

    ``s``: m along the rail under the left wheel (the view's); ``track_s``: m along the
    track's own left rail (the contract's ``s``); ``facing`` ±1; ``variance`` m² of s;
    ``speed`` m/s along body x; ``probability`` of the best; ``hypotheses`` live;
    ``leg_probabilities``: while a facing turnout is undecided (no leg at ≥
    ``BranchStage.threshold``), {track id: probability within the turnout's legs}, else
    empty; ``track_id``: the track as published on ``track_id`` (:attr:`NetworkPipeline.
    track_id`: held on the track before the toe while a facing turnout is undecided)."""

    stamp_ns: int
    track: str
    facing: int
    s: float
    track_s: float
    variance: float
    speed: float
    at_end: bool
    slip: bool
    probability: float
    hypotheses: int
    leg_probabilities: Mapping[str, float] = NO_LEGS
    track_id: str = ""


@dataclass(frozen=True)
class BestState:
    """The best hypothesis after one increment, for the causal (``filtered``) output."""

    track: str
    facing: int
    s: float  # m, view s
    variance: float  # m²
    came_from: str | None  # the track before the current one on its path


@dataclass
class NetworkRecording:
    """What the offline methods need: the increments (m, before the scale) with their stamps
    (int ns), the best state after each, every fix as each hypothesis took it (``(index,
    stamp_ns, fix)``: index = increments integrated before it), the initialisation, and at
    the end the best hypothesis' lineage (its whole path); per increment the published track
    (``track_id``, :attr:`NetworkPipeline.track_id`) and, for the increments after which a
    facing turnout was undecided, the pose the live node published then
    (``blended``: index → (position, quaternion, covariance) of
    :meth:`NetworkPoseBuilder.blended`)."""

    init_stamp_ns: int
    s0_variance: float
    stamps_ns: list[int] = field(default_factory=list)
    increments: list[float] = field(default_factory=list)
    best: list[BestState] = field(default_factory=list)
    track_id: list[str] = field(default_factory=list)
    blended: dict[int, tuple[Vec, Vec, Vec]] = field(default_factory=dict)
    fixes: list[tuple[int, int, HypothesisFix]] = field(default_factory=list)
    final_lineage: tuple[Entry, ...] = ()


def weighted_pose(
    weights: ArrayLike, positions: ArrayLike, quaternions: ArrayLike, covariances: ArrayLike
) -> tuple[Vec, Vec, Vec]:
    """The moments of a mixture of poses (e.g. the legs of an undecided turnout).

    ``weights`` (n,) ≥ 0 (normalised here), ``positions`` (n, 3) ECEF m, ``quaternions``
    (n, 4) xyzw base_link → earth, ``covariances`` (n, 6, 6) as `PoseEstimate.covariance`
    (x, y, z, roll, pitch, yaw in earth axes). Returns the weighted mean position, the
    weighted rotation mean (scipy ``Rotation.mean(weights=)``) and Σ wᵢ (Cᵢ + dᵢ dᵢᵀ), where
    dᵢ = (pᵢ − p̄, rotvec(Rᵢ R̄ᵀ)) is each pose's offset from the mean (earth axes): the
    spread between the components is part of the covariance."""
    from scipy.spatial.transform import Rotation

    w = np.asarray(weights, dtype=float).reshape(-1)
    total = float(w.sum())
    if w.size == 0 or not total > 0.0 or bool(np.any(w < 0.0)):
        raise RailLocalizationError("weighted_pose: expected weights >= 0 with a positive sum")
    w = w / total
    p = np.asarray(positions, dtype=float).reshape(-1, 3)
    rot = Rotation.from_quat(np.asarray(quaternions, dtype=float).reshape(-1, 4))
    c = np.asarray(covariances, dtype=float).reshape(-1, 6, 6)
    mean = w @ p
    r_mean = rot.mean(weights=w)
    d = np.hstack([p - mean, (rot * r_mean.inv()).as_rotvec()])
    cov = np.einsum("i,ijk->jk", w, c) + (d * w[:, None]).T @ d
    return mean, np.asarray(r_mean.as_quat(), dtype=float), 0.5 * (cov + cov.T)


class NetworkPoseBuilder:
    """The pose stage of a network: a :class:`NetworkSample` → :class:`PoseEstimate`.

    Outside undecided facing turnouts: the best hypothesis' pose (continuous across joints:
    `NetworkTracker.pose_tuple`). While the legs of a facing turnout are undecided
    (:meth:`BranchStage.leg_hypotheses` non-empty) the pose is :func:`weighted_pose` over
    the legs' hypotheses (their probabilities within the turnout), so it does not jump onto
    the less likely leg, and its covariance includes the spread between the legs. The live
    node and the offline ``filtered`` method both take their poses from here."""

    def __init__(self, pipeline: NetworkPipeline, covariance: CovarianceBuilder) -> None:
        self.pipeline = pipeline
        self.covariance = covariance

    def blended(self) -> tuple[Vec, Vec, Vec] | None:
        """(position, quaternion, covariance) weighted over the legs of the undecided facing
        turnout, or None when no turnout is undecided."""
        pipe = self.pipeline
        br = pipe.branch
        if br is None or not pipe.tracker.initialised:
            return None
        legs = br.leg_hypotheses(pipe.tracker)
        if not legs:
            return None
        tr = pipe.tracker
        tuples = [tr.pose_tuple(h) for h in legs]
        return weighted_pose(
            [h.probability for h in legs],
            [p[:3] for p in tuples],
            [quaternion_from_rows(*p[3:12]) for p in tuples],
            [self.covariance.build(p, h.variance) for p, h in zip(tuples, legs, strict=True)],
        )

    def build(self, sample: NetworkSample) -> PoseEstimate:
        """The pose now (see the class), with the sample's stamp, s, speed and flags."""
        var = sample.variance
        mix = self.blended()
        if mix is not None:
            pos, quat, cov = mix
        else:
            p = self.pipeline.tracker.pose_tuple(self.pipeline.tracker.best)
            pos = np.array(p[:3])
            quat = np.array(quaternion_from_rows(*p[3:12]))
            cov = self.covariance.build(p, var)
        return PoseEstimate(
            sample.stamp_ns,
            sample.track_s,
            pos,
            quat,
            cov,
            sample.speed,
            math.sqrt(max(var, 0.0)),
            sample.at_end,
            sample.slip,
        )


class NetworkPipeline:
    """Encoders → best (track, s) → pose on a 3-D network, fixes re-weighting the bank."""

    def __init__(
        self,
        network: TrackNetwork,
        config: PipelineConfig,
        *,
        tracker_config: TrackerConfig | None = None,
        record: bool = False,
        branch_evidence: bool = True,
    ) -> None:
        """``branch_evidence``: score the legs of facing turnouts with :class:`BranchStage`
        (the tracker's own per-step wheel-difference term is then left out for the legs it
        scores, and takes the right wheel divided by the calibrated scale ratio); False: the
        tracker's term alone. ``tracker_config.wheel_difference`` False: no wheel-difference
        evidence at all (neither; the distance driven alone tells legs apart)."""
        self.network = network
        self.config = config
        self.tracker = NetworkTracker(
            network,
            config,
            tracker_config,
            wheelbase=config.wheelbase,
            landmark_sigma=config.landmark_sigma,
            landmark_match_radius=config.landmark_match_radius,
        )
        self.diagnostics = PipelineDiagnostics()
        self.odometry = OdometryStage(
            config,
            right_rate=self._right_rate,
            running=lambda: self.tracker.initialised,
            diagnostics=self.diagnostics,
        )
        o = float(config.orientation_sigma)
        self.model_sigmas = ModelSigmas(float(config.cross_track_sigma), (o, o, o))
        self._cov = CovarianceBuilder(
            cross_track_sigma=config.cross_track_sigma,
            orientation_sigma=config.orientation_sigma,
            base_link_offset=config.base_link_offset,
        )
        self.poses = NetworkPoseBuilder(self, self._cov)
        wheels = branch_evidence and self.tracker.config.wheel_difference
        self.branch: BranchStage | None = BranchStage(config) if wheels else None
        self.record = record
        self.recording: NetworkRecording | None = None
        self._last_stamp = 0
        self._speed = 0.0
        self._slip = False
        self._meas = 0.0  # m, cumulative measured increments (before the scale)
        self._hist: deque[tuple[int, float]] = deque(maxlen=_HISTORY)  # (stamp ns, _meas)
        self._track_id: str | None = None  # the track last published (see track_id)

    # ------------------------------------------------------------------ state
    @property
    def initialised(self) -> bool:
        """True once the bank holds a hypothesis."""
        return self.tracker.initialised

    @property
    def track(self) -> str | None:
        """Id of the best hypothesis' track (None before initialisation)."""
        return self.tracker.best.track if self.tracker.initialised else None

    @property
    def track_id(self) -> str | None:
        """The track to publish on ``track_id`` (None before initialisation): the best
        hypothesis' track, except while the legs of a facing turnout are undecided
        (:attr:`leg_probabilities` non-empty): then the track published before, the one
        before the toe (no flip-flop between legs near 50/50). The live node and the offline
        ``filtered`` track column both follow it."""
        if not self.tracker.initialised:
            return None
        if self._track_id is None or not self.leg_probabilities:
            self._track_id = self.tracker.best.track
        return self._track_id

    @property
    def s(self) -> float:
        """The best hypothesis' track distance (m, the track's own left rail)."""
        return self.tracker.best.track_s

    @property
    def filter(self) -> AlongTrackFilter:
        """The best hypothesis' along-track filter (NetworkError before initialisation)."""
        return self.tracker.best.filter

    def scale_warning(self) -> str | None:
        """As `Pipeline.scale_warning`, for the best hypothesis' encoder scale."""
        if not self.tracker.initialised:
            return None
        f = self.filter
        err = f.c - 1.0
        if abs(err) <= 0.01 or abs(err) <= 2.0 * math.sqrt(max(f.scale_variance, 0.0)):
            return None
        r = self.config.wheel_radius
        return (
            f"wheel radius looks {abs(err) * 100:.0f} % off: {r * f.c:.3f} m measured vs "
            f"{r:.3f} m configured"
        )

    def _right_rate(self) -> float:
        """The odometry's right → left mapping: the best hypothesis' ``right_rate`` times the
        learnt right/left scale ratio (an uncalibrated 0.3 % at 4 m/s is above the slip
        threshold: every step would be flagged and the ratio never learnt)."""
        q = self.branch.scale.ratio if self.branch is not None else 1.0
        if not self.tracker.initialised:
            return q
        h = self.tracker.best
        return h.view.right_rate(h.s) * q

    # ------------------------------------------------------------ encoders
    def on_joint_state(
        self, stamp_ns: int, left_angle: float, right_angle: float
    ) -> NetworkSample | None:
        """Both front wheel angles (rad, cumulative, + forward) at one stamp (int ns)."""
        return self._step(self.odometry.on_joint_state(stamp_ns, left_angle, right_angle))

    def on_ticks(self, stamp_ns: int, wheel: str, ticks: int) -> NetworkSample | None:
        """A cumulative 32-bit counter of ``wheel`` ("left" | "right") at ``stamp_ns``."""
        return self._step(self.odometry.on_ticks(stamp_ns, wheel, ticks))

    def take_rejection(self) -> tuple[str, str] | None:
        """(reason code, detail) of the last encoder message dropped, once."""
        return self.odometry.take_rejection()

    def take_events(self) -> list[str]:
        """Notable events since the last call (one log line each)."""
        ev = self.diagnostics.events
        out = list(ev)
        ev.clear()
        return out

    def _step(self, inc: Increment | None) -> NetworkSample | None:
        if inc is None or not self.tracker.initialised:
            return None
        use_diff = inc.d_right is not None and inc.usable and not inc.slip
        br = self.branch
        q = br.scale.ratio if br is not None else 1.0
        self.tracker.predict(
            inc.stamp_ns,
            inc.d,
            slip=inc.slip,
            d_left=inc.d_left if use_diff else None,
            d_right=inc.d_right / q if use_diff and inc.d_right is not None else None,
            exclude=br.evidence.keys if br is not None else (),
        )
        if br is not None:
            br.step(self.tracker, inc)
        h = self.tracker.best
        if inc.dt > 0.0:
            self._speed = h.filter.c * inc.d / inc.dt
        self._last_stamp = inc.stamp_ns
        self._slip = inc.slip
        self._meas += inc.d
        self._hist.append((inc.stamp_ns, self._meas))
        self.diagnostics.distance_since_fix = h.filter.distance_since_fix
        self.diagnostics.estimated_scale = h.filter.c
        out = self._sample(h, inc.stamp_ns, inc.slip)
        rec = self.recording
        if rec is not None:
            rec.stamps_ns.append(inc.stamp_ns)
            rec.increments.append(inc.d)
            came = h.lineage[-2].track if len(h.lineage) > 1 else None
            rec.best.append(BestState(h.track, h.facing, h.s, h.variance, came))
            rec.track_id.append(out.track_id)
            if out.leg_probabilities:
                mix = self.poses.blended()
                if mix is not None:
                    rec.blended[len(rec.increments) - 1] = mix
            rec.final_lineage = self.tracker.best_path.lineage
        return out

    def _sample(self, h: Hypothesis, stamp: int, slip: bool) -> NetworkSample:
        legs = self.leg_probabilities
        if self._track_id is None or not legs:  # the rule of `track_id` (h is the best)
            self._track_id = h.track
        track_id = self._track_id
        return NetworkSample(
            stamp,
            h.track,
            h.facing,
            h.s,
            h.track_s,
            h.variance,
            self._speed,
            h.at_end,
            slip,
            h.probability,
            len(self.tracker.hypotheses),
            legs,
            track_id,
        )

    @property
    def leg_probabilities(self) -> Mapping[str, float]:
        """{track id: probability} of the legs of an undecided facing turnout (empty when
        none is open or one leg is at ≥ 0.999; see :meth:`BranchStage.leg_probabilities`)."""
        if self.branch is None or not self.tracker.initialised:
            return NO_LEGS
        return self.branch.leg_probabilities(self.tracker)

    def sample(self, stamp_ns: int | None = None) -> NetworkSample | None:
        """The best hypothesis now, stamped ``stamp_ns`` (default the last encoder stamp)."""
        if not self.tracker.initialised:
            return None
        t = self._last_stamp if stamp_ns is None else operator.index(stamp_ns)
        return self._sample(self.tracker.best, t, False)

    def pose(self, stamp_ns: int | None = None) -> PoseEstimate | None:
        """The best hypothesis' 6-DoF pose now; None before initialisation."""
        s = self.sample(stamp_ns)
        return None if s is None else self.poses.build(s)

    # --------------------------------------------------------- initialisation
    def candidates(self, p: ArrayLike, radius: float) -> list[tuple[str, float, float]]:
        """(track id, s m on its left rail, distance m) of every track whose left rail
        passes within ``radius`` m of the ECEF point ``p``, nearest first."""
        q = np.asarray(p, dtype=float).reshape(3)
        out = []
        for t in self.network.tracks:
            assert t.model is not None  # the tracker refuses 2-D networks
            proj = t.model.project_full(q)
            dist = float(np.ravel(proj.distance)[0])
            if dist <= radius:
                out.append((t.id, float(np.ravel(proj.s)[0]), dist))
        return sorted(out, key=lambda x: x[2])

    def initialise(
        self,
        *,
        track: str | None = None,
        s: float | None = None,
        position: ArrayLike | None = None,
        navsat: Sequence[float] | None = None,
        pose: tuple[ArrayLike, ArrayLike] | None = None,
        sigma: float | None = None,
        facing: int | None = None,
        stamp_ns: int | None = None,
    ) -> float:
        """(Re)initialise from ``track`` + ``s`` (m, the track's own left rail), or from an
        ECEF base_link ``position``, ``navsat`` (lat deg, lon deg, h m) or ``pose``
        (position, quaternion xyzw): every track within ``landmark_match_radius`` + 3σ,
        both facings unless ``facing`` (or the pose's heading) says. Returns the best s."""
        cfg = self.config
        t = self._last_stamp if stamp_ns is None else operator.index(stamp_ns)
        if s is not None:
            if track is None:
                raise RailLocalizationError("initialise on a network needs track with s")
            sig = cfg.initial_sigma if sigma is None else float(sigma)
            self.tracker.initialise(track, float(s), sig, facing=facing, stamp_ns=t)
            return self._started(t, sig)
        quat = None
        if position is not None:
            p = np.asarray(position, dtype=float).reshape(3)
            sig = cfg.landmark_sigma
        elif navsat is not None:
            p = lla_to_ecef(*(float(v) for v in navsat)).reshape(3)
            sig = cfg.gnss_sigma
        elif pose is not None:
            p = np.asarray(pose[0], dtype=float).reshape(3)
            quat = np.asarray(pose[1], dtype=float).reshape(4)
            sig = cfg.initial_sigma
        else:
            raise RailLocalizationError("initialise needs s (with track), position, navsat or pose")
        sig = sig if sigma is None else float(sigma)
        self._start_at(p, sig, t, quat, facing)
        return self.s

    def _start_at(
        self, p: Vec, sigma: float, stamp: int, quat: Vec | None, facing: int | None
    ) -> None:
        cfg = self.config
        radius = min(cfg.landmark_match_radius + 3.0 * sigma, cfg.initialpose_max_distance)
        cands = self.candidates(p, radius)
        if not cands:
            why = text(
                Reason.INITIALPOSE_FAR_FROM_TRACK, f"no track within {radius:.2f} m of the pose"
            )
            raise InitialPoseError(f"initial pose refused: {why}")
        x_body = None
        if quat is not None:
            from scipy.spatial.transform import Rotation

            x_body = Rotation.from_quat(quat).as_matrix()[:, 0]
        starts = []
        for tid, s, _ in cands:
            model = self.network.track(tid).model
            assert model is not None
            fs: tuple[int, ...] = (1, -1) if facing is None else (1 if facing > 0 else -1,)
            if x_body is not None and facing is None:
                fs = (1 if float(np.dot(model.tangent(s), x_body)) >= 0.0 else -1,)
            for f in fs:
                starts.append((tid, f, s, sigma, 1.0))
        self.tracker.initialise_hypotheses(starts, stamp_ns=stamp)
        self._started(stamp, sigma)

    def _started(self, stamp: int, sigma: float) -> float:
        self.diagnostics.initialised = True
        self._track_id = None
        if self.branch is not None:
            self.branch.reset()
        if self.record and self.recording is None:
            self.recording = NetworkRecording(stamp, sigma**2)
        if self.recording is not None:
            self.recording.final_lineage = self.tracker.best_path.lineage
        return self.s

    def on_initial_pose(
        self,
        stamp_ns: int,
        position_ecef: ArrayLike,
        quaternion: ArrayLike,
        covariance: ArrayLike | None = None,
    ) -> float:
        """(Re)initialise from a pose in earth (facing from its heading); InitialPoseError
        when no track is near."""
        sig = self.config.initial_sigma
        if covariance is not None and np.size(covariance) == 36:
            c = np.asarray(covariance, dtype=float).reshape(6, 6)
            sig = math.sqrt(max(float(np.max(np.diag(c)[:3])), 0.0)) or sig
        return self.initialise(
            pose=(position_ecef, quaternion), sigma=sig, stamp_ns=operator.index(stamp_ns)
        )

    # ------------------------------------------------------------------ fixes
    def behind(self, stamp_ns: int) -> float:
        """Measured travel (m, before the scale) since ``stamp_ns``: 0 for a stamp at or
        after the last encoder update; at most the history's span (``_HISTORY`` updates)."""
        h = self._hist
        if not h or stamp_ns >= h[-1][0]:
            return 0.0
        t = np.fromiter((x[0] for x in h), dtype=np.int64, count=len(h))
        m = np.fromiter((x[1] for x in h), dtype=float, count=len(h))
        return float(m[-1] - np.interp(float(stamp_ns), t.astype(float), m))

    def _outcome(self, fixes: list[HypothesisFix], source: str, stamp: int) -> FixOutcome:
        rec = self.recording
        if rec is not None:
            n = len(rec.increments)
            rec.fixes.extend((n, stamp, f) for f in fixes)
        best = self.tracker.best
        mine = [f for f in fixes if f.lineage == best.lineage]
        d = self.diagnostics
        if mine and mine[0].accepted:
            d.fixes_accepted += 1
            d.last_fix_reason = Reason.ACCEPTED.value
            return FixOutcome(True, math.nan, math.nan, Reason.ACCEPTED.value, mine[0].s_obs)
        d.fixes_rejected += 1
        why = (
            text(Reason.GATED, f"{source}: gated on the best track {best.track}")
            if mine
            else text(Reason.FAR_FROM_TRACK, f"{source}: not on the best track {best.track}")
        )
        d.last_fix_reason = why
        return FixOutcome.rejected(why)

    def on_landmark_body(self, stamp_ns: int, point_body: ArrayLike) -> FixOutcome:
        """A detected target at ``point_body`` (m, base_link frame) at ``stamp_ns``."""
        stamp = operator.index(stamp_ns)
        if not self.tracker.initialised:
            return FixOutcome.rejected(Reason.NOT_INITIALISED.value)
        if not self.network.landmarks:
            return FixOutcome.rejected(
                text(Reason.NO_SURVEYED_LANDMARKS, "none in the track network")
            )
        fixes = self.tracker.on_landmark_body(point_body, behind=self.behind(stamp))
        return self._outcome(fixes, "landmark", stamp)

    def on_landmark_earth(
        self, stamp_ns: int, position_ecef: ArrayLike, covariance: ArrayLike | None = None
    ) -> FixOutcome:
        """An observed base_link position in earth (m): like a GNSS fix (3×3 ECEF m²)."""
        stamp = operator.index(stamp_ns)
        p = np.asarray(position_ecef, dtype=float).reshape(3)
        if not self.tracker.initialised:
            self._start_at(p, self.config.landmark_sigma, stamp, None, None)
            return FixOutcome(True, 0.0, 0.0, Reason.INITIALISED.value)
        from rail_localization.geodesy import enu_basis

        cov = None
        if covariance is not None and np.size(covariance) == 9:
            E = enu_basis(p)
            cov = E @ np.asarray(covariance, dtype=float).reshape(3, 3) @ E.T
        fixes = self.tracker.on_gnss(p, cov, self.config.landmark_sigma, behind=self.behind(stamp))
        return self._outcome(fixes, "earth", stamp)

    def on_navsat(
        self,
        stamp_ns: int,
        lat_deg: float,
        lon_deg: float,
        height_m: float,
        covariance: ArrayLike | None = None,
        valid: bool = True,
    ) -> FixOutcome:
        """A GNSS fix (WGS84 deg, ellipsoidal m); ``covariance`` 3×3 ENU m² (None:
        ``gnss_sigma``). Before initialisation it starts the bank on every track near it."""
        stamp = operator.index(stamp_ns)
        if not valid:
            return FixOutcome.rejected(Reason.INVALID_GNSS_STATUS.value)
        vals = (lat_deg, lon_deg, height_m)
        if not all(math.isfinite(v) for v in vals):
            return FixOutcome.rejected(text(Reason.INVALID_GNSS_FIX, "non-finite coordinates"))
        p = lla_to_ecef(*vals).reshape(3)
        cov = None if covariance is None or np.size(covariance) != 9 else covariance
        if not self.tracker.initialised:
            sig = self.config.gnss_sigma
            if cov is not None:
                c = np.asarray(cov, dtype=float).reshape(3, 3)
                sig = math.sqrt(max(float(c[0, 0]), float(c[1, 1]), sig**2))
            try:
                self._start_at(p, sig, stamp, None, None)
            except InitialPoseError as exc:
                return FixOutcome.rejected(str(exc))
            return FixOutcome(True, 0.0, 0.0, Reason.INITIALISED.value)
        fixes = self.tracker.on_gnss(p, cov, self.config.gnss_sigma, behind=self.behind(stamp))
        return self._outcome(fixes, "gnss", stamp)
