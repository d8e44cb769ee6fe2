"""Encoder dead reckoning and 6-DoF pose on a 3-D track network: a bank of hypotheses.

A hypothesis is (track, facing, along-track Kalman state ``[s, c]``, log-weight, lineage).
``facing`` +1: the trolley's body x points towards increasing track distance and its left
wheel runs on the track's left rail; −1: it points the other way, so its left wheel runs on
the track's RIGHT rail. Every hypothesis lives in the *view* of its track for its facing
(:class:`TrackView`): the track itself (+1) or its reversed view (−1: rails swapped and
reversed), so ``s``, the pose and ``right_rate`` are always those of the rail under the
trolley's left wheel and the filter always integrates ``s += c·d``.

Crossing a track end continues into every successor the connections allow
(``TrackNetwork.successors``), carrying the remaining distance; several successors split
the hypothesis (weight shared equally). A dead end clamps, and motion pushed into it weighs
against the hypothesis. Measurements re-weight the hypotheses (GNSS with a Gaussian +
uniform mixture, landmarks by nearest surveyed target, the right−left encoder difference
against each track's ``right_rate``) and update each hypothesis' own
:class:`~rail_localization.fusion.AlongTrackFilter`. Pruning keeps the best of each track
above a floor near its branch point; a separate path weight (no floor, the better path at
merges) picks the whole-run MAP path (:attr:`NetworkTracker.best_path`).
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import brentq

from rail_localization.fusion import AlongTrackFilter, FilterParams
from rail_localization.geodesy import enu_basis
from rail_localization.network.model import NetworkError, TrackNetwork
from rail_localization.pose import PoseSolver, body_axes
from rail_localization.track import TrackModel, track_from_points

Vec = NDArray[np.float64]
_LOG_FLOOR = -745.0  # below this exp() underflows to 0


@dataclass(frozen=True)
class TrackerConfig:
    """Tuning of the hypothesis bank (units in the names)."""

    max_hypotheses: int = 16  # at most this many live hypotheses
    probability_floor: float = 1e-4  # hypotheses below this probability are dropped ...
    protect_floor: float = 1e-6  # ... but the best on a track keeps this × the best's weight
    protect_distance_m: float = 500.0  # ... within this distance after its branch point
    merge_tolerance_m: float = 0.5  # same track and facing, s this close: one hypothesis
    gnss_outlier_probability: float = 0.05  # share of fixes that are outliers (uniform)
    gnss_outlier_range_m: float = 500.0  # outliers uniform in a cube of this half-size
    gnss_map_sigma_m: float = 0.05  # model accuracy added in quadrature to each fix's σ
    gnss_update_radius_m: float = 10.0  # fixes further from a hypothesis only re-weight it
    landmark_miss_log_likelihood: float = -8.0  # a detection with no target near the track
    encoder_sigma_m: float = 0.002  # 1σ of right − rate·left per encoder interval (m)
    dead_end_sigma_m: float = 1.0  # motion past a dead end: Gaussian in the overrun (m)
    reversed_facing_prior: float = 0.1  # `initialise` on a track with no facing given
    # weigh hypotheses by the right − left wheel distance (False: the encoders' distance
    # alone tells the tracks apart, e.g. by a dead end)
    wheel_difference: bool = True

    def __post_init__(self) -> None:
        if self.max_hypotheses < 1:
            raise NetworkError("TrackerConfig.max_hypotheses must be >= 1")
        if not 0.0 <= self.protect_floor <= self.probability_floor < 1.0:
            raise NetworkError(
                "TrackerConfig: expected 0 <= protect_floor <= probability_floor < 1"
            )
        if not 0.0 <= self.reversed_facing_prior < 0.5:
            raise NetworkError("TrackerConfig.reversed_facing_prior must be in [0, 0.5)")
        if not 0.0 < self.gnss_outlier_probability < 1.0:
            raise NetworkError("TrackerConfig.gnss_outlier_probability must be in (0, 1)")
        for name in (
            "gnss_outlier_range_m",
            "encoder_sigma_m",
            "merge_tolerance_m",
            "dead_end_sigma_m",
        ):
            if not getattr(self, name) > 0.0:
                raise NetworkError(f"TrackerConfig.{name} must be > 0")


def reversed_model(model: TrackModel) -> TrackModel:
    """The track seen by a trolley facing −1: left rail = the right rail reversed, right
    rail = the left rail reversed (same not-a-knot spline curves through the same points)."""
    left = model.right.eval_lam(model.right.knots)[::-1]
    right = model.left.eval_lam(model.left.knots)[::-1]
    return track_from_points(
        left,
        right,
        rail_head_distance=model.rail_head_distance,
        source=f"{model.source} (reversed)",
    )


class TrackView:
    """Track ``index`` of a network seen with ``facing`` ±1: its model, pose solver, and the
    mapping between the view's s (left-wheel rail, m) and the track's own s (left rail, m)."""

    def __init__(self, network: TrackNetwork, index: int, facing: int, wheelbase: float) -> None:
        native = network.tracks[index].model
        if native is None:
            raise NetworkError(
                f"{network.source}: track {network.tracks[index].id!r}: encoder dead reckoning"
                " on a network needs 3-D tracks (a YAML network), not a 2-D GeoJSON one"
            )
        self.index = index
        self.id = network.tracks[index].id
        self.facing = facing
        self.native = native
        self.model = native if facing > 0 else reversed_model(native)
        self.length = float(self.model.length)
        self.wheelbase = float(wheelbase)
        self._solver: PoseSolver | None = None

    @property
    def solver(self) -> PoseSolver:
        """PoseSolver of the view (built on first use)."""
        if self._solver is None:
            self._solver = PoseSolver(self.model, wheelbase=self.wheelbase)
        return self._solver

    def end(self, at_start: bool) -> str:
        """The track's own end ("first" | "last") at the view's start (s = 0) or its end."""
        return (
            ("first" if at_start else "last")
            if self.facing > 0
            else ("last" if at_start else "first")
        )

    def to_track_s(self, s: float) -> float:
        """Track distance (m, the track's left rail) of the point under the left wheel."""
        if self.facing > 0:
            return float(s)
        s = min(max(float(s), 0.0), self.length)
        return float(self.native.length - self.model.right_s(s))

    def from_track_s(self, s_track: float) -> float:
        """The view's s (m) of the track's own left-rail distance ``s_track``."""
        if self.facing > 0:
            return float(s_track)
        s_track = min(max(float(s_track), 0.0), self.native.length)
        return float(self.model.length - self.native.right_s(s_track))

    def right_rate(self, s: float) -> float:
        """d s_right / d s_left of the view at s (right wheel's rail vs left wheel's)."""
        return float(self.model.right_rate(min(max(float(s), 0.0), self.length)))


_hypothesis_ids = iter(range(1, 1 << 62))


class Entry(NamedTuple):
    """One stretch of a hypothesis' path: ``track`` id entered with ``facing`` at
    ``stamp_ns`` (int ns) at view s ``s`` (m: 0 or the view's length; the initial s for the
    first entry)."""

    track: str
    facing: int
    stamp_ns: int
    s: float


@dataclass(frozen=True)
class HypothesisFix:
    """A fix as one hypothesis took it: its lineage then, the observed view s (m) and
    variance (m²), whether its filter's gate accepted it, and the source."""

    lineage: tuple[Entry, ...]
    s_obs: float
    variance: float
    accepted: bool
    source: str


@dataclass
class Hypothesis:
    """One hypothesis: ``view`` (track + facing), along-track ``filter`` (s in the view, m),
    ``log_weight``, ``probability`` (normalised after each step), ``lineage`` = the tracks
    entered (:class:`Entry`), and the distance travelled since the last split (m)."""

    view: TrackView
    filter: AlongTrackFilter
    log_weight: float
    lineage: tuple[Entry, ...]
    id: int = field(default_factory=lambda: next(_hypothesis_ids))
    parent: int | None = None
    probability: float = 0.0
    distance_since_branch: float = 0.0
    at_end: bool = False
    overrun: float = 0.0  # m driven into a dead end (clamped there)
    path_log_weight: float = 0.0  # of the lineage alone (no floor, max at merges)

    def add(self, log_likelihood: float) -> None:
        """Add evidence to both the weight and the path weight."""
        self.log_weight += log_likelihood
        self.path_log_weight += log_likelihood

    @property
    def track(self) -> str:
        """Id of the current track."""
        return self.view.id

    @property
    def track_index(self) -> int:
        """Index of the current track in the network."""
        return self.view.index

    @property
    def facing(self) -> int:
        """+1: body x towards increasing track s; −1: the other way."""
        return self.view.facing

    @property
    def s(self) -> float:
        """s (m) of the left wheel along the rail it runs on (the view's left rail)."""
        return self.filter.s

    @property
    def track_s(self) -> float:
        """s (m) along the track's own left rail (the contract's ``s`` on a network)."""
        return self.view.to_track_s(self.filter.s)

    @property
    def variance(self) -> float:
        """Variance of s, m²."""
        return self.filter.s_variance

    @property
    def path(self) -> tuple[str, ...]:
        """Track ids entered, in order (consecutive repeats kept: a reversal re-enters)."""
        return tuple(e.track for e in self.lineage)

    @property
    def entered_s(self) -> float:
        """Alias of :attr:`distance_since_branch` (m)."""
        return self.distance_since_branch


def _logsumexp(a: Sequence[float]) -> float:
    m = max(a)
    if not math.isfinite(m):
        return m
    return m + math.log(sum(math.exp(v - m) for v in a))


class NetworkTracker:
    """The bank of hypotheses over a 3-D network (see the module docstring).

    ``params``: the along-track filter's parameters (a PipelineConfig); ``wheelbase`` (m)
    for the poses.
    """

    def __init__(
        self,
        network: TrackNetwork,
        params: FilterParams,
        config: TrackerConfig | None = None,
        *,
        wheelbase: float = 1.0,
        landmark_sigma: float = 0.02,
        landmark_match_radius: float = 2.0,
    ) -> None:
        if not network.is_3d or any(t.model is None for t in network.tracks):
            raise NetworkError(
                f"{network.source}: encoder dead reckoning on a network needs 3-D tracks"
                " (a YAML network with rails or centrelines), not a 2-D GeoJSON network"
            )
        self.network = network
        self.params = params
        self.config = config or TrackerConfig()
        self.wheelbase = float(wheelbase)
        self.landmark_sigma = float(landmark_sigma)
        self.landmark_match_radius = float(landmark_match_radius)
        self._views: dict[tuple[int, int], TrackView] = {}
        self._hyps: list[Hypothesis] = []
        self.stamp_ns: int | None = None
        self._lm_pos = np.array([lm.position for lm in network.landmarks], dtype=float).reshape(
            -1, 3
        )
        self._lm_s: dict[tuple[int, int], Vec] = {}

    # ----------------------------------------------------------------- views and state
    def view(self, track: int | str, facing: int) -> TrackView:
        """The (cached) view of a track (index or id) for facing ±1."""
        k = self.network.index(track) if isinstance(track, str) else int(track)
        key = (k, 1 if facing > 0 else -1)
        v = self._views.get(key)
        if v is None:
            v = self._views[key] = TrackView(self.network, k, key[1], self.wheelbase)
        return v

    @property
    def hypotheses(self) -> Sequence[Hypothesis]:
        """Live hypotheses, most probable first."""
        return tuple(self._hyps)

    @property
    def initialised(self) -> bool:
        """Whether the bank holds at least one hypothesis."""
        return bool(self._hyps)

    @property
    def best_path(self) -> Hypothesis:
        """The hypothesis whose lineage has the highest path weight (the evidence along
        that path alone, no floor, the better path kept at merges): the whole-run MAP path
        offline (NetworkError when not initialised)."""
        if not self._hyps:
            raise NetworkError("network tracker: not initialised")
        return max(self._hyps, key=lambda h: h.path_log_weight)

    @property
    def best(self) -> Hypothesis:
        """The most probable hypothesis (NetworkError when not initialised)."""
        if not self._hyps:
            raise NetworkError("network tracker: not initialised")
        return self._hyps[0]

    def initialise(
        self,
        track: str,
        s: float,
        sigma: float,
        *,
        facing: int | None = None,
        stamp_ns: int = 0,
    ) -> None:
        """Start at track distance ``s`` (m, the track's own left rail) on ``track`` with 1σ
        ``sigma`` (m); ``facing`` ±1, or None: +1 (body x towards increasing s, as on a
        single track) with a ``reversed_facing_prior`` share for −1, so motion and fixes can
        still turn it round."""
        if facing is None:
            p = self.config.reversed_facing_prior
            starts = [(track, 1, s, sigma, 1.0 - p)] + ([(track, -1, s, sigma, p)] if p else [])
        else:
            starts = [(track, 1 if facing > 0 else -1, s, sigma, 1.0)]
        self.initialise_hypotheses(starts, stamp_ns=stamp_ns)

    def initialise_hypotheses(
        self, starts: Sequence[tuple[str, int, float, float, float]], stamp_ns: int = 0
    ) -> None:
        """Start from several (track id, facing, track s m, sigma m, prior probability)."""
        self._hyps = []
        for tid, f, s, sigma, prior in starts:
            v = self.view(tid, f)
            flt = AlongTrackFilter(self.params, length=v.length)
            flt.initialise(v.from_track_s(s), sigma)
            lw = math.log(prior) if prior > 0 else _LOG_FLOOR
            entry = Entry(v.id, v.facing, int(stamp_ns), flt.s)
            self._hyps.append(Hypothesis(v, flt, lw, (entry,), path_log_weight=lw))
        self.stamp_ns = int(stamp_ns)
        self._normalise()

    # ----------------------------------------------------------------- prediction
    def predict(
        self,
        stamp_ns: int,
        d: float,
        *,
        slip: bool = False,
        d_left: float | None = None,
        d_right: float | None = None,
        exclude: Collection[int] = (),
    ) -> None:
        """Move every hypothesis by the measured increment ``d`` (m, signed, before the
        filter's scale), across track ends; then weight by the right-wheel distance
        ``d_right`` against ``right_rate``·``d_left`` (m) when given, not ``slip`` and
        ``config.wheel_difference``, except the hypothesis ids in ``exclude`` (scored
        otherwise, e.g. by the pipeline's branch evidence: not counted twice)."""
        self.stamp_ns = int(stamp_ns)
        out: list[Hypothesis] = []
        for h in self._hyps:
            out.extend(self._advance(h, float(d), int(stamp_ns)))
        self._hyps = out
        use = self.config.wheel_difference and not slip
        if use and d_right is not None and d_left is not None:
            sig2 = self.config.encoder_sigma_m**2
            for h in self._hyps:
                if h.id in exclude:
                    continue
                pred = h.view.right_rate(h.s) * d_left
                h.add(-0.5 * (d_right - pred) ** 2 / sig2)
        self._normalise()

    def _advance(self, h: Hypothesis, d: float, stamp: int) -> list[Hypothesis]:
        f = h.filter
        c = f.c
        target = f.s + c * d
        if 0.0 <= target <= h.view.length or c == 0.0 or d == 0.0:
            f.predict(d)
            h.at_end = f.at_end
            h.overrun = 0.0
            h.distance_since_branch += abs(c * d)
            return [h]
        forward = target > h.view.length
        d1 = ((h.view.length if forward else 0.0) - f.s) / c
        f.predict(d1)
        rest = d - d1
        succ = self.network.successors(h.view.index, h.view.end(at_start=not forward))
        if not succ:  # dead end: clamp there; the motion beyond it is evidence against h
            f.predict(rest)
            h.at_end = True
            o0 = h.overrun
            h.overrun += abs(c * rest)
            h.add(-0.5 * (h.overrun**2 - o0**2) / self.config.dead_end_sigma_m**2)
            return [h]
        share = -math.log(len(succ))
        motion = 1 if d > 0 else -1
        out: list[Hypothesis] = []
        for u, entry in succ:
            facing = (1 if entry == "first" else -1) * motion
            v = self.view(u, facing)
            nf = AlongTrackFilter(self.params, length=v.length)
            start = 0.0 if (v.end(at_start=True) == entry) else v.length
            nf.set_state(start, f.c, f.P)
            nf.distance_since_fix = f.distance_since_fix
            nf.initialised = True
            child = Hypothesis(
                v,
                nf,
                h.log_weight + share,
                (*h.lineage, Entry(v.id, v.facing, stamp, start)),
                distance_since_branch=0.0 if len(succ) > 1 else h.distance_since_branch,
                path_log_weight=h.path_log_weight + share,
            )
            if len(succ) == 1:
                child.id, child.parent = h.id, h.parent
            else:
                child.parent = h.id
            out.extend(self._advance(child, rest, stamp))
        return out

    # ----------------------------------------------------------------- weights
    def add_log_likelihood(self, per_hypothesis: Mapping[int, float]) -> None:
        """Add log-likelihoods keyed by hypothesis id (missing ids: 0), then renormalise."""
        for h in self._hyps:
            h.add(float(per_hypothesis.get(h.id, 0.0)))
        self._normalise()

    def _normalise(self) -> None:
        hs = self._hyps
        if not hs:
            return
        hs.sort(key=lambda h: -h.log_weight)
        self._merge()
        hs = self._hyps
        cfg = self.config
        # The best hypothesis of each track, within protect_distance_m of its branch point and
        # not pushing into a dead end, keeps at least protect_floor × the best's weight: a
        # model a few dm off near a switch (a sparse survey) or a run of unlucky fixes must
        # not remove the true branch for good; it recovers once the tracks diverge.
        floor = hs[0].log_weight + math.log(cfg.protect_floor) if cfg.protect_floor > 0 else None
        seen: set[int] = set()
        protected: set[int] = set()
        for h in hs:
            if h.view.index in seen:
                continue
            seen.add(h.view.index)
            if floor is not None and (
                h.overrun == 0.0 and h.distance_since_branch <= cfg.protect_distance_m
            ):
                protected.add(id(h))
                h.log_weight = max(h.log_weight, floor)
        total = _logsumexp([h.log_weight for h in hs])
        top = max(h.path_log_weight for h in hs)
        for h in hs:
            h.log_weight -= total
            h.path_log_weight -= top
            h.probability = math.exp(max(h.log_weight, _LOG_FLOOR))
        keep = [h for h in hs if h.probability >= cfg.probability_floor or id(h) in protected]
        keep.sort(key=lambda h: -h.log_weight)
        keep = keep[: cfg.max_hypotheses] or hs[:1]
        if len(keep) != len(hs):
            total = _logsumexp([h.log_weight for h in keep])
            for h in keep:
                h.log_weight -= total
                h.probability = math.exp(max(h.log_weight, _LOG_FLOOR))
        self._hyps = keep

    def _merge(self) -> None:
        tol = self.config.merge_tolerance_m
        out: list[Hypothesis] = []
        for h in self._hyps:  # sorted by weight: the first of a group survives
            for g in out:
                if g.view is h.view and abs(g.s - h.s) <= tol:
                    g.log_weight = _logsumexp([g.log_weight, h.log_weight])
                    if h.path_log_weight > g.path_log_weight:  # Viterbi: the better path
                        g.lineage, g.path_log_weight = h.lineage, h.path_log_weight
                    break
            else:
                out.append(h)
        out.sort(key=lambda h: -h.log_weight)
        self._hyps = out

    # ----------------------------------------------------------------- measurements
    def _s_then(self, h: Hypothesis, behind: float) -> float:
        """h's view s (m) ``behind`` m of measured travel ago (clamped to the view: a joint
        crossed since then is not undone)."""
        s = h.s - h.filter.c * behind
        return min(max(s, 0.0), h.view.length)

    def on_gnss(
        self,
        position_ecef: ArrayLike,
        covariance_enu: ArrayLike | None,
        sigma: float = 0.05,
        *,
        behind: float = 0.0,
    ) -> list[HypothesisFix]:
        """A fix of base_link (ECEF m) with a 3×3 ENU covariance (m², None: ``sigma`` m),
        taken ``behind`` m of measured travel ago (its stamp before the last increment).

        Log-likelihood per hypothesis: a Gaussian (covariance + ``gnss_map_sigma_m``²) mixed
        with a uniform outlier density; hypotheses within ``gnss_update_radius_m`` also
        take the along-track component as a fix of their filter (returned, one per
        hypothesis that took it)."""
        fixes: list[HypothesisFix] = []
        if not self._hyps:
            return fixes
        p = np.asarray(position_ecef, dtype=float).reshape(3)
        E = enu_basis(p)  # rows e, n, u in ECEF
        if covariance_enu is None or np.size(covariance_enu) != 9:
            C_enu = np.eye(3) * sigma**2
        else:
            C_enu = np.asarray(covariance_enu, dtype=float).reshape(3, 3)
        C = E.T @ C_enu @ E + np.eye(3) * self.config.gnss_map_sigma_m**2
        Ci = np.linalg.inv(C)
        log_norm = -0.5 * (3 * math.log(2 * math.pi) + math.log(max(np.linalg.det(C), 1e-300)))
        eps = self.config.gnss_outlier_probability
        log_u = math.log(eps) - 3 * math.log(2 * self.config.gnss_outlier_range_m)
        for h in self._hyps:
            pose = h.view.solver.solve(h.view.solver.clamp(self._s_then(h, behind)))
            r = p - np.array(pose[:3])
            t = np.array(pose[12:15])
            # along-track uncertainty of s added as var(s)·t tᵀ (Sherman–Morrison)
            Cit = Ci @ t
            vs = max(h.variance, 0.0)
            den = 1.0 + vs * float(t @ Cit)
            m2 = float(r @ Ci @ r) - vs * float(Cit @ r) ** 2 / den
            lg = math.log(1 - eps) + log_norm - 0.5 * (m2 + math.log(den))
            h.add(max(lg, log_u) + math.log1p(math.exp(-abs(lg - log_u))))
            if math.sqrt(float(r @ r)) <= self.config.gnss_update_radius_m:
                var = float(t @ C @ t)
                out = h.filter.update(h.s + float(t @ r), var)
                fixes.append(HypothesisFix(h.lineage, out.s_obs, var, out.accepted, "gnss"))
        self._normalise()
        return fixes

    def _landmark_s(self, v: TrackView) -> Vec:
        key = (v.index, v.facing)
        out = self._lm_s.get(key)
        if out is None:
            out = self._lm_s[key] = (
                np.asarray(v.model.project(self._lm_pos), dtype=float).reshape(-1)
                if len(self._lm_pos)
                else np.zeros(0)
            )
        return out

    def on_landmark_body(
        self, point_body: ArrayLike, *, behind: float = 0.0
    ) -> list[HypothesisFix]:
        """A detected target at ``point_body`` (m, base_link), ``behind`` m of measured
        travel ago (see :meth:`on_gnss`). Per hypothesis: the nearest
        network landmark to the detection's earth point, weighted by the distance (σ =
        ``landmark_sigma``, with the ``landmark_miss_log_likelihood`` floor) and applied as a
        fix of s. Returns the fixes of the hypotheses that matched a landmark."""
        fixes: list[HypothesisFix] = []
        if not self._hyps or len(self._lm_pos) == 0:
            return fixes
        pb = np.asarray(point_body, dtype=float).reshape(3)
        sig2 = self.landmark_sigma**2
        miss = self.config.landmark_miss_log_likelihood
        for h in self._hyps:
            s_then = self._s_then(h, behind)
            came = h.lineage[-2].track if len(h.lineage) > 1 else None
            then = self.pose_on(h.view, s_then, came)
            pos, R = np.array(then[:3]), np.array(then[3:12]).reshape(3, 3)
            w = pos + R @ pb
            dist = np.linalg.norm(self._lm_pos - w, axis=1)
            j = int(np.argmin(dist))
            if dist[j] > self.landmark_match_radius:
                h.add(miss)
                continue
            # residual covariance σ²·I + var(s)·t tᵀ (Sherman–Morrison): the along-track
            # error of s is not held against the hypothesis, the cross-track one is
            r = self._lm_pos[j] - w
            t = np.array(then[12:15])
            vs = max(h.variance, 0.0)
            k = vs / (sig2 + vs)
            m2 = (float(r @ r) - k * float(t @ r) ** 2) / sig2
            logdet = 3.0 * math.log(sig2) + math.log1p(vs / sig2)
            ll = -0.5 * (m2 + logdet + 3.0 * math.log(2.0 * math.pi))
            h.add(max(ll, miss))
            s_w = float(np.ravel(h.view.model.project(w))[0])
            s_obs = h.s + float(self._landmark_s(h.view)[j]) - s_w
            out = h.filter.update(s_obs, sig2)
            fixes.append(HypothesisFix(h.lineage, s_obs, sig2, out.accepted, "landmark"))
        self._normalise()
        return fixes

    # ----------------------------------------------------------------- pose
    def pose_tuple(self, h: Hypothesis) -> tuple[float, ...]:
        """Pose of a hypothesis in :meth:`PoseSolver.solve`'s layout (base_link position 3,
        rotation row-major 9, left-rail tangent 3); see :meth:`pose_on`."""
        came = h.lineage[-2].track if len(h.lineage) > 1 else None
        return self.pose_on(h.view, h.s, came)

    def pose_arrays(self, h: Hypothesis) -> tuple[Vec, Vec, Vec]:
        """(base_link position (3,), rotation body→earth (3, 3), tangent (3,)) of ``h``."""
        v = self.pose_tuple(h)
        return np.array(v[:3]), np.array(v[3:12]).reshape(3, 3), np.array(v[12:])

    def pose_on(self, view: TrackView, s: float, came_from: str | None = None) -> tuple[float, ...]:
        """Pose at view s (m) of ``view`` (:meth:`PoseSolver.solve`'s layout). Within a
        wheelbase after the view's start the rear-left wheel is on the track behind
        (``came_from`` if it joins there, else the first neighbour there), so the pose stays
        continuous across the joint; with no track behind, s is clamped to ``s_min``."""
        solver = view.solver
        if s >= solver.s_min:
            return solver.solve(min(s, solver.length))
        rear = self._rear_point(view, s, came_from)
        if rear is None:
            return solver.solve(solver.s_min)
        m = view.model
        s = max(float(s), 0.0)
        F = np.asarray(m.position(s), dtype=float)
        T = np.asarray(m.tangent(s), dtype=float)
        Fr = np.asarray(m.right_closest(s, F).point, dtype=float).reshape(3)
        R = body_axes(F, Fr, rear)
        base = F + R @ solver.offset
        return (*base.tolist(), *R.reshape(9).tolist(), *T.tolist())

    def _rear_point(self, view: TrackView, s: float, came_from: str | None) -> Vec | None:
        """Rear-left wheel (ECEF m) on the track behind the view's start, or None."""
        succ = self.network.successors(view.index, view.end(at_start=True))
        if not succ:
            return None
        pick = next((x for x in succ if self.network.tracks[x[0]].id == came_from), succ[0])
        u, entry = pick
        # moving backwards through our start into u: the rear view runs towards its end there
        v = self.view(u, -(1 if entry == "first" else -1))
        F = np.asarray(view.model.position(max(s, 0.0)), dtype=float)
        L = self.wheelbase

        def g(x: float) -> float:
            return float(np.linalg.norm(np.asarray(v.model.position(x)) - F)) - L

        hi = v.length
        lo = max(0.0, hi - 2.0 * L - 1.0)
        if g(hi) > 0.0 or g(lo) < 0.0:
            return None
        return np.asarray(v.model.position(brentq(g, lo, hi, xtol=1e-10)), dtype=float)
