"""The branch at facing turnouts from the two wheel encoders, as a stage of
:class:`~rail_localization.network.pipeline.NetworkPipeline` (issue 15): the legs of a
split scored by :class:`~rail_localization.network.branch.BranchEvidence` through
:meth:`NetworkTracker.add_log_likelihood`, slip verdicts per leg, the right/left encoder
scale ratio calibrated online where the geometry is known."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from types import MappingProxyType

from rail_localization.network.branch import (
    BranchEvidence,
    BranchSlipCheck,
    WheelScaleEstimator,
)
from rail_localization.network.tracker import Hypothesis, NetworkTracker
from rail_localization.odometry_stage import Increment
from rail_localization.pipeline_config import PipelineConfig

NO_LEGS: Mapping[str, float] = MappingProxyType({})  # no facing turnout undecided


def _log_mean_exp(values: Sequence[float], weights: Sequence[float]) -> float:
    """log Σ wᵢ·exp(vᵢ) / Σ wᵢ (weights ≥ 0; equal weights if they sum to 0)."""
    total = sum(weights)
    ws = [w / total for w in weights] if total > 0.0 else [1.0 / len(values)] * len(values)
    hi = max(values)
    return hi + math.log(sum(w * math.exp(v - hi) for v, w in zip(values, ws, strict=True)))


class BranchStage:
    """The branch at facing turnouts from the two wheel encoders, for a
    :class:`NetworkTracker` (issue 15).

    After each :meth:`NetworkTracker.predict` call :meth:`step` with the same increment: the
    children of a split (new ids with a parent) start :class:`BranchEvidence` keys (s_sigma
    = their along-track 1σ, the stem's last ``right_rate`` before the toe); every step adds
    (d_left, d_right, the leg's ``right_rate``·d_left) with a :class:`BranchSlipCheck`
    verdict; the change of the legs' log-likelihoods goes in through
    :meth:`NetworkTracker.add_log_likelihood`: per leg its log-likelihood ratio to the
    group's best leg, clipped at ``clip`` (the tracker's ``protect_floor``: below it the
    tracker floors the weight anyway, and unclipped increments would ratchet the floored leg
    up on every transient), then normalised within each split's group (the group's total
    weight is left as it was: the encoders compare the legs with each other, not with
    hypotheses elsewhere). Keys are dropped when pruned or ``horizon`` m past the
    toe. The right/left scale ratio is learnt only while no key is open and the best
    hypothesis is at p ≥ ``calibrate_probability``. A ratio learnt wrong (a slip in the first
    metres, inside the prior's 3σ, taken as the ratio) would make every later step look like
    a slip, so the ratio would never be corrected and no turnout scored: after
    ``relearn_distance`` m of known geometry (longer than any slip episode and its guards)
    in which the estimator could take no travel in (every stretch cut by a step that looks
    like slip, also when calm steps are interleaved with them) the estimator is reset to its
    prior and learns again. Distances m; raw wheel distances each
    on its own rail at the configured radii.
    """

    def __init__(
        self,
        config: PipelineConfig,
        *,
        horizon: float = 100.0,
        threshold: float = 0.999,
        calibrate_probability: float = 0.999,
        clip: float = math.log(1e-6),
        relearn_distance: float = 20.0,
    ) -> None:
        rl = float(config.wheel_radius)
        rr = float(config.right_wheel_radius) if config.right_wheel_radius is not None else rl
        tpr = config.ticks_per_revolution
        res_l, res_r = 2.0 * math.pi * rl / tpr, 2.0 * math.pi * rr / tpr
        res = max(res_l, res_r)
        self.horizon = float(horizon)
        self.threshold = float(threshold)
        self.calibrate_probability = float(calibrate_probability)
        self.scale = WheelScaleEstimator(resolution=res)
        self.evidence = BranchEvidence(self.scale, resolution=res)
        self.slipcheck = BranchSlipCheck(
            slip_threshold=config.slip_threshold, quantisation=res_l + res_r
        )
        self._slip_threshold = float(config.slip_threshold)
        self._quantisation = res_l + res_r
        self.clip = clip
        self.relearn_distance = float(relearn_distance)
        self._unlike = 0.0  # m of known geometry in a row with no travel taken into the ratio
        self._taken = 0.0  # the scale estimator's distance at the last step
        self.relearned = 0  # times the scale ratio was reset (see the class)
        self._last_ll: dict[int, float] = {}  # key -> its clipped log-likelihood ratio
        self._group: dict[int, int] = {}  # key -> the id of the hypothesis that split
        self._known: set[int] = set()  # hypothesis ids alive after the last step
        self._rate: dict[int, float] = {}  # hypothesis id -> right_rate after the last step
        self.slip = False  # the last step's verdict at an open turnout

    def reset(self) -> None:
        """Forget every open turnout (a re-initialisation); the scale ratio is kept."""
        for k in self.evidence.keys:
            self.evidence.drop(k)
            self.slipcheck.drop(k)
        self._last_ll.clear()
        self._group.clear()
        self._known.clear()
        self._rate.clear()
        self._unlike = 0.0
        self.scale.close()

    @property
    def open(self) -> bool:
        """Whether a facing turnout's legs are being scored."""
        return bool(self.evidence.keys)

    def step(self, tracker: NetworkTracker, inc: Increment) -> None:
        """Score one increment (already applied by ``tracker.predict``)."""
        hyps = tracker.hypotheses
        for h in hyps:
            if h.id in self._known or h.parent is None or h.id in self.evidence:
                continue
            self.evidence.start(
                h.id, s_sigma=math.sqrt(max(h.variance, 0.0)), rate_before=self._rate.get(h.parent)
            )
            self._last_ll[h.id] = 0.0
            self._group[h.id] = h.parent
        live = [h for h in hyps if h.id in self.evidence]
        both = inc.d_right is not None and inc.usable
        self.slip = False
        if live and both:
            assert inc.d_right is not None
            rates = {h.id: h.view.right_rate(h.s) for h in live}
            slip = self.slipcheck.verdict(
                inc.d_left, inc.d_right, rates, inc.dt, ratio=self.scale.ratio
            )
            self.slip = slip
            for h in live:
                self.evidence.add(
                    h.id, inc.d_left, inc.d_right, rates[h.id] * inc.d_left, slip=slip
                )
            groups: dict[int, list[Hypothesis]] = {}
            for h in live:
                groups.setdefault(self._group[h.id], []).append(h)
            delta: dict[int, float] = {}
            for members in groups.values():
                ll = {h.id: self.evidence.log_likelihood(h.id) for h in members}
                top = max(ll.values())
                for h in members:  # relative to the group's best, clipped at the floor
                    r = max(ll[h.id] - top, self.clip)
                    delta[h.id], self._last_ll[h.id] = r - self._last_ll[h.id], r
                norm = _log_mean_exp(
                    [delta[h.id] for h in members], [h.probability for h in members]
                )
                for h in members:
                    delta[h.id] -= norm
            tracker.add_log_likelihood(delta)
        alive = {h.id: h for h in tracker.hypotheses}
        for k in self.evidence.keys:
            a = alive.get(k)
            if a is None or a.distance_since_branch > self.horizon:
                self.evidence.drop(k)
                self.slipcheck.drop(k)
                self._last_ll.pop(k, None)
                self._group.pop(k, None)
        self._known = set(alive)
        self._rate = {h.id: h.view.right_rate(h.s) for h in tracker.hypotheses}
        best = tracker.best
        rate = best.view.right_rate(best.s)
        usable = both and not self.evidence.keys and best.probability >= self.calibrate_probability
        if usable:
            assert inc.d_right is not None
            usable = self._calm(inc.d_left, inc.d_right, rate, inc.dt)
            # starved: no travel taken into the ratio (calm steps interleaved with unlike
            # ones: each unlike step restarts the estimator's guard) for relearn_distance m
            taken = self.scale.distance > self._taken
            self._taken = self.scale.distance
            self._unlike = 0.0 if taken else self._unlike + abs(inc.d_left)
            if self._unlike > self.relearn_distance:
                self.scale.reset()
                self.relearned += 1
                self._unlike = 0.0
                self._taken = 0.0
        self.scale.update(
            inc.d_left,
            inc.d_right if inc.d_right is not None else math.nan,
            rate,
            usable=usable,
        )

    def _calm(self, d_left: float, d_right: float, rate: float, dt: float) -> bool:
        """No slip for the scale estimator: the wheels agree within the slip threshold, a
        count on each, and 3σ of the ratio still unknown (the odometry's own slip flag
        assumes the ratio known: an uncalibrated 0.3 % at 4 m/s would flag every step and
        the ratio would never be learnt)."""
        tol = self._slip_threshold * abs(dt) + self._quantisation
        tol += 3.0 * self.scale.ratio_sigma * abs(d_left)
        return abs(d_right - self.scale.ratio * rate * d_left) <= tol

    def leg_hypotheses(self, tracker: NetworkTracker) -> list[Hypothesis]:
        """The hypotheses on the legs of the best hypothesis' open turnout (the children of
        its split, probability order) while no leg reaches ``threshold`` within them; else
        empty (no turnout open, one leg left, or decided)."""
        if not self.evidence.keys:
            return []
        group = self._group.get(tracker.best.id)
        if group is None:
            return []
        members = [h for h in tracker.hypotheses if self._group.get(h.id) == group]
        per_leg: dict[str, float] = {}
        for h in members:
            per_leg[h.track] = per_leg.get(h.track, 0.0) + h.probability
        total = sum(per_leg.values())
        if total <= 0.0 or len(per_leg) < 2 or max(per_leg.values()) >= self.threshold * total:
            return []
        return members

    def leg_probabilities(self, tracker: NetworkTracker) -> Mapping[str, float]:
        """{track id: probability} of the legs of the best hypothesis' open turnout,
        normalised within it, while no leg reaches ``threshold``; else empty."""
        out: dict[str, float] = {}
        for h in self.leg_hypotheses(tracker):
            out[h.track] = out.get(h.track, 0.0) + h.probability
        if not out:
            return NO_LEGS
        total = sum(out.values())
        return MappingProxyType({k: v / total for k, v in out.items()})
