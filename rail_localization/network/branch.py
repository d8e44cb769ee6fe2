"""The branch at a facing turnout from the two front-wheel encoders (issue 15), ROS-free.

The two rails of a diverging leg differ in length (``b·Δs/R`` on an arc of radius ``R``,
``b`` the gauge), those of the straight leg do not: the right − left wheel difference since
the switch toe tells the legs apart, once the right/left encoder scale ratio is known much
better than the uncalibrated wheel radii give it (0.3 % over 25 m is 7.5 cm, as large as the
signal).

* :class:`WheelScaleEstimator`: the right/left encoder scale ratio ``q`` online, from
  stretches where the geometry is known (straight untilted track: the rails are equally
  long; curves: the model's ``right_rate``): ``d_right = q · expected_ratio · d_left``.
* :class:`BranchEvidence`: per hypothesis (a leg), the residual
  ``E = Σ (d_right − q̂ · predicted_right)`` of each slip-free chain since the toe and its
  variance (quantisation, rail-path noise, scale-ratio uncertainty, toe-position
  uncertainty, a floor), as a log-likelihood summed over the chains, each with a broad
  outlier component (a slip the detector missed cannot make a leg impossible).
* :class:`BranchSlipCheck`: slip verdicts from one :class:`odometry.TwoWheelCombiner` per
  leg (each maps the right wheel with its own leg's ``right_rate``): a step is slip only when
  no leg explains it; a slipping wheel carries no evidence (the step is left out for every
  leg, and breaks the quantisation chain).
* :func:`posterior` and :class:`BranchDecision`: the legs' posterior, a decision at
  ``p ≥ threshold`` (0.999) with the distance to the decision; a later reversal is a
  correction.

Trailing moves (two legs merging into one) need none of this: the topology gives a single
successor (``turnout.facing_legs``), the move is certain.
Units: m; ratios dimensionless.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from rail_localization.errors import RailLocalizationError
from rail_localization.odometry import TwoWheelCombiner

QUANTISATION_SIGMA2 = 1.0 / 3.0  # × resolution²: two wheels, two quantised ends each (U(0, res))
DEFAULT_RESOLUTION = 2.0 * math.pi * 0.1 / 16000  # m per count: the simulator's wheel and encoder


class BranchError(RailLocalizationError):
    """A branch-evidence parameter or call outside what is defined (names it)."""


def _finite(name: str, v: float, *, positive: bool = False) -> float:
    x = float(v)
    if not math.isfinite(x) or (positive and x <= 0.0) or x < 0.0:
        raise BranchError(
            f"{name}: expected a finite number {'> 0' if positive else '>= 0'}, got {v!r}"
        )
    return x


class WheelScaleEstimator:
    """The right/left encoder scale ratio ``q`` (dimensionless, ≈ 1) online.

    Each slip-free stretch of known geometry (``usable``) is one measurement
    ``z = Σ d_right / Σ (expected_ratio · d_left)`` whose variance is
    ``(floor² + res²/3 + path_sigma² · |Δs|) / (Σ expected·d_left)²``: the encoder counters
    are cumulative, so quantisation does not grow with the stretch, while the rail-path noise
    (contact-point wander, rail irregularity, survey) grows as a random walk, and the floor
    bounds the heading-like errors of the geometry. A non-usable step (slip, unknown
    geometry, e.g. inside an undecided turnout) or a reversal of the direction of travel
    (the signed sums of an out-and-back run cancel) closes the stretch. The slip detector
    flags only the core of a slip episode, so the ``guard`` m of travel before a flagged step
    are discarded and the ``guard`` m after it skipped. Stretches are fused by a scalar
    Kalman filter from a prior ``1 ± prior_sigma``.
    """

    def __init__(
        self,
        *,
        prior_sigma: float = 0.005,
        resolution: float = DEFAULT_RESOLUTION,
        path_sigma: float = 5e-4,
        floor_sigma: float = 1e-3,
        min_stretch: float = 1.0,
        guard: float = 3.0,
    ) -> None:
        """``prior_sigma``: 1σ of q before any data; ``resolution`` m per count (the coarser
        wheel's); ``path_sigma`` m/√m; ``floor_sigma`` m; stretches shorter than
        ``min_stretch`` m are dropped; ``guard`` m around a slip (see the class)."""
        self._x = 1.0
        self._p = self._p0 = _finite("prior_sigma", prior_sigma, positive=True) ** 2
        self._q2 = QUANTISATION_SIGMA2 * _finite("resolution", resolution) ** 2
        self._q2 += _finite("floor_sigma", floor_sigma) ** 2
        self._w2 = _finite("path_sigma", path_sigma) ** 2
        self.min_stretch = _finite("min_stretch", min_stretch)
        self.guard = _finite("guard", guard)
        self._sl = self._sr = self._dist = 0.0
        self._pending: deque[tuple[float, float, float]] = deque()  # (expected·dl, dr, |dl|)
        self._pending_dist = 0.0
        self._skip = 0.0  # m still to skip after a slip
        self.distance = 0.0  # m of travel in fused or open stretches

    def _stretch(self) -> tuple[float, float] | None:
        if self._dist < self.min_stretch or abs(self._sl) < self.min_stretch:
            return None
        var = (self._q2 + self._w2 * self._dist) / (self._sl * self._sl)
        return self._sr / self._sl, var

    def _fuse(self, z: float, var: float) -> tuple[float, float]:
        k = self._p / (self._p + var)
        return self._x + k * (z - self._x), self._p * (1.0 - k)

    def update(self, d_left: float, d_right: float, expected_ratio: float, *, usable: bool) -> None:
        """One step: raw wheel distances (m, each on its own rail), the model's right/left
        rail-length ratio there (``right_rate``), and whether the step is usable (no slip,
        both wheels valid, the geometry known)."""
        if not usable or not all(math.isfinite(v) for v in (d_left, d_right, expected_ratio)):
            self._pending.clear()  # the slip's leading edge
            self._pending_dist = 0.0
            self._skip = self.guard
            self.close()
            return
        if self._skip > 1e-9:  # the slip's trailing edge
            self._skip -= abs(d_left)
            return
        if self._pending and self._pending[-1][0] * d_left < 0.0:
            self._commit_all()
            self.close()
        elif not self._pending and self._sl * d_left < 0.0:
            self.close()
        self._pending.append((expected_ratio * d_left, d_right, abs(d_left)))
        self._pending_dist += abs(d_left)
        while self._pending and self._pending_dist - self._pending[0][2] >= self.guard - 1e-9:
            self._commit(self._pending.popleft())

    def _commit(self, item: tuple[float, float, float]) -> None:
        el, dr, a = item
        self._pending_dist -= a
        self._sl += el
        self._sr += dr
        self._dist += a
        self.distance += a

    def _commit_all(self) -> None:
        while self._pending:
            self._commit(self._pending.popleft())

    def reset(self) -> None:
        """Forget what was learnt: back to the prior 1 ± ``prior_sigma``, no open stretch (a
        ratio learnt from a slip the detector could not see yet, see
        :class:`~rail_localization.network.branch_stage.BranchStage`)."""
        self._x, self._p = 1.0, self._p0
        self._sl = self._sr = self._dist = 0.0
        self._pending.clear()
        self._pending_dist = 0.0
        self._skip = 0.0
        self.distance = 0.0

    def close(self) -> None:
        """End the current stretch (a break in the cumulative counters: slip, a gap); the
        guarded steps are kept (call after the last step of a run)."""
        if self._skip <= 1e-9:
            self._commit_all()
        st = self._stretch()
        if st is not None:
            self._x, self._p = self._fuse(*st)
        self._sl = self._sr = self._dist = 0.0

    @property
    def ratio(self) -> float:
        """Current estimate of q = right scale / left scale (includes the open stretch)."""
        st = self._stretch()
        return self._x if st is None else self._fuse(*st)[0]

    @property
    def ratio_sigma(self) -> float:
        """1σ of :attr:`ratio`."""
        st = self._stretch()
        return math.sqrt(self._p if st is None else self._fuse(*st)[1])


@dataclass
class _Leg:
    residual: float = 0.0  # m, Σ (d_right − q̂ · predicted_right) over every chain
    chain_residual: float = 0.0  # m, the same over the open chain
    chain_predicted: float = 0.0  # m, Σ predicted_right over the open chain
    chain_distance: float = 0.0  # m, Σ |d_left| over the open chain
    closed: float = 0.0  # log-likelihood of the closed chains
    rate_first: float | None = None  # predicted/d_left at the open chain's start
    rate_last: float | None = None  # … at its latest step
    s_sigma: float = 0.0
    pending: deque[tuple[float, float, float, float]] = field(default_factory=deque)
    # ^ (residual, predicted, |d_left|, rate) of the steps within the guard
    pending_dist: float = 0.0
    skip: float = 0.0  # m still to skip after a slip


class BranchEvidence:
    """Per hypothesis (an int key: a tracker hypothesis id): the measured right − left
    difference since the toe against that hypothesis' leg, as a log-likelihood.

    The steps since the toe fall into *chains* (slip-free stretches of at most
    ``chain_length`` m, split by every slip verdict). Each step counts once ``guard`` m of
    slip-free travel follow it (the evidence lags by ``guard``: the detector flags only a
    slip's core, its edges are dropped). Per chain, ``E = Σ (d_right − q̂·predicted_right)``
    with variance ``V = floor² + res²/3 + path_sigma²·Δs + (σ_q·Σ predicted)² +
    (s_sigma·Δrate)²`` (``Δrate``: the change of ``right_rate`` over the chain, b/R where
    it holds the toe or the arc's end; ``σ_q``: the scale estimator's; ``s_sigma``: the
    toe-position 1σ given to :meth:`start`), scored
    ``log((1 − ε)·N(E; 0, V) + ε·N(E; 0, V + outlier_sigma²))``. The log-likelihood is the
    sum over the chains, so a slip the detector missed (one that mimics the other leg
    escapes the every-leg slip check) spoils one chain, not the passage. The floor is taken
    as independent per chain; the scale-ratio term, common to the chains, is counted per
    chain (an approximation, small once calibrated). Only differences of log-likelihoods
    between hypotheses fed the same steps mean anything.
    """

    def __init__(
        self,
        scale: WheelScaleEstimator | None = None,
        *,
        resolution: float = DEFAULT_RESOLUTION,
        path_sigma: float = 5e-4,
        floor_sigma: float = 2e-3,
        outlier_share: float = 1e-3,
        outlier_sigma: float = 0.1,
        guard: float = 1.0,
        chain_length: float = 5.0,
        provisional: bool = True,
    ) -> None:
        """``scale``: the shared ratio estimator (None: q = 1 ± 0); sigmas in m (path: m/√m);
        ``guard`` m: a step counts once ``guard`` m of slip-free travel follow it, and the
        ``guard`` m after a slip are skipped; ``chain_length`` m: the longest chain;
        ``provisional``: :meth:`log_likelihood` counts the steps still within the guard too
        (with the open chain), retracted if a slip follows (False: only the committed ones,
        the evidence lagging by ``guard``)."""
        self.guard = _finite("guard", guard)
        self.provisional = bool(provisional)
        self.chain_length = _finite("chain_length", chain_length, positive=True)
        self.scale = scale
        self._q2 = QUANTISATION_SIGMA2 * _finite("resolution", resolution) ** 2
        self._w2 = _finite("path_sigma", path_sigma) ** 2
        self._f2 = _finite("floor_sigma", floor_sigma, positive=True) ** 2
        self.outlier_share = _finite("outlier_share", outlier_share)
        if self.outlier_share >= 1.0:
            raise BranchError(f"outlier_share: expected < 1, got {outlier_share!r}")
        self._o2 = _finite("outlier_sigma", outlier_sigma) ** 2
        self._legs: dict[int, _Leg] = {}

    def start(self, key: int, *, s_sigma: float = 0.0, rate_before: float | None = None) -> None:
        """Start (or restart) hypothesis ``key`` at its toe; ``s_sigma``: its 1σ along-track
        position there (m: a toe passed early or late shifts the predicted difference by
        ``s_sigma × Δrate`` over a chain where the rate changes); ``rate_before``: the
        ``right_rate`` just before the toe (the stem's; None: the leg's first)."""
        self._legs[key] = _Leg(s_sigma=_finite("s_sigma", s_sigma), rate_first=rate_before)

    def __contains__(self, key: object) -> bool:
        return key in self._legs

    @property
    def keys(self) -> tuple[int, ...]:
        """Hypotheses being scored."""
        return tuple(self._legs)

    def _leg(self, key: int) -> _Leg:
        leg = self._legs.get(key)
        if leg is None:
            raise BranchError(f"branch evidence: unknown key {key!r} (call start first)")
        return leg

    def add(
        self, key: int, d_left: float, d_right: float, predicted_right: float, *, slip: bool
    ) -> None:
        """One step of hypothesis ``key``: raw wheel distances (m, each on its own rail), the
        right-rail distance its leg gives for ``d_left`` (``right_rate(s) · d_left``), and the
        slip verdict (pass the same one to every key: :class:`BranchSlipCheck`)."""
        leg = self._leg(key)
        if slip or not all(math.isfinite(v) for v in (d_left, d_right, predicted_right)):
            leg.pending.clear()  # the slip's leading edge, below the detector's threshold
            leg.pending_dist = 0.0
            leg.skip = self.guard
            self._close(leg)
            return
        if leg.skip > 1e-9:  # its trailing edge
            leg.skip -= abs(d_left)
            return
        q = self.scale.ratio if self.scale is not None else 1.0
        rate = predicted_right / d_left if abs(d_left) > 1e-9 else math.nan
        leg.pending.append((d_right - q * predicted_right, predicted_right, abs(d_left), rate))
        leg.pending_dist += abs(d_left)
        while leg.pending and leg.pending_dist - leg.pending[0][2] >= self.guard - 1e-9:
            e, pred, a, r = leg.pending.popleft()
            leg.pending_dist -= a
            if math.isfinite(r):
                leg.rate_last = r
                if leg.rate_first is None:
                    leg.rate_first = r
            leg.residual += e
            leg.chain_residual += e
            leg.chain_predicted += pred
            leg.chain_distance += a
            if leg.chain_distance >= self.chain_length:
                self._close(leg)

    def _close(self, leg: _Leg) -> None:
        if leg.chain_distance > 0.0:
            leg.closed += self._chain_ll(leg)
        leg.chain_residual = leg.chain_predicted = leg.chain_distance = 0.0
        leg.rate_first = leg.rate_last

    def residual(self, key: int) -> float:
        """Σ E (m) of ``key`` over all its chains (for diagnostics)."""
        return self._leg(key).residual

    def variance(self, key: int) -> float:
        """V (m²) of ``key``'s open chain."""
        return self._chain_variance(self._leg(key))

    def _chain_variance(self, leg: _Leg) -> float:
        return self._variance(
            leg.chain_distance, leg.chain_predicted, leg.rate_first, leg.rate_last, leg.s_sigma
        )

    def _variance(
        self,
        distance: float,
        predicted: float,
        rate_first: float | None,
        rate_last: float | None,
        s_sigma: float,
    ) -> float:
        sq = self.scale.ratio_sigma if self.scale is not None else 0.0
        v = self._f2 + self._q2 + self._w2 * distance + (sq * predicted) ** 2
        if rate_first is not None and rate_last is not None:
            v += (s_sigma * (rate_last - rate_first)) ** 2
        return v

    def _chain_ll(self, leg: _Leg) -> float:
        return self._score(leg.chain_residual, self._chain_variance(leg))

    def _provisional_ll(self, leg: _Leg) -> float:
        """The open chain's score with the steps still within the guard added to it (one
        chain even where committing them would split it at ``chain_length``)."""
        e, pred, dist = leg.chain_residual, leg.chain_predicted, leg.chain_distance
        first, last = leg.rate_first, leg.rate_last
        for de, dp, a, r in leg.pending:
            e, pred, dist = e + de, pred + dp, dist + a
            if math.isfinite(r):
                last = r
                first = r if first is None else first
        return self._score(e, self._variance(dist, pred, first, last, leg.s_sigma))

    def _score(self, e: float, v: float) -> float:
        """log((1 − ε)·N(e; 0, v) + ε·N(e; 0, v + outlier_sigma²))."""
        eps = self.outlier_share
        a = math.log1p(-eps) - 0.5 * (e * e / v + math.log(v))
        if eps == 0.0:
            return a - 0.5 * math.log(2.0 * math.pi)
        v_out = v + self._o2
        b = math.log(eps) - 0.5 * (e * e / v_out + math.log(v_out))
        hi = max(a, b)
        return hi + math.log(math.exp(a - hi) + math.exp(b - hi)) - 0.5 * math.log(2.0 * math.pi)

    def log_likelihood(self, key: int) -> float:
        """log p(steps since the toe | leg of ``key``) (nats; differences between keys fed the
        same steps are what counts); with ``provisional`` the steps within the guard count
        already (a slip flagged within the guard takes them back out)."""
        leg = self._leg(key)
        if self.provisional and leg.pending:
            return leg.closed + self._provisional_ll(leg)
        return leg.closed + (self._chain_ll(leg) if leg.chain_distance > 0.0 else 0.0)

    def drop(self, key: int) -> None:
        """Forget ``key`` (hypothesis pruned, or the turnout left behind)."""
        self._legs.pop(key, None)


class BranchSlipCheck:
    """Slip verdicts for the steps of a facing turnout: one TwoWheelCombiner per leg key,
    each fed the right wheel mapped onto the left rail by its own leg's rate; the step is slip
    only if every leg's combiner flags it (a wrong leg's rate alone must not hide the data).
    ``slip_threshold`` m/s and ``quantisation`` m as the pipeline's combiner."""

    def __init__(self, *, slip_threshold: float, quantisation: float, history: int = 10) -> None:
        self.slip_threshold = float(slip_threshold)
        self.quantisation = float(quantisation)
        self.history = int(history)
        self._comb: dict[int, TwoWheelCombiner] = {}

    def verdict(
        self,
        d_left: float,
        d_right: float,
        rates: Mapping[int, float],
        dt: float,
        *,
        ratio: float = 1.0,
    ) -> bool:
        """One step (raw wheel distances m, Δt s); ``rates``: key → its leg's right_rate;
        ``ratio``: the right/left encoder scale ratio (``WheelScaleEstimator.ratio``: an
        uncalibrated 0.3 % is above the combiner's threshold at a few m/s)."""
        flags = []
        for key, rate in rates.items():
            comb = self._comb.get(key)
            if comb is None:
                comb = self._comb[key] = TwoWheelCombiner(
                    slip_threshold=self.slip_threshold,
                    quantisation=self.quantisation,
                    history=self.history,
                )
            flags.append(comb.combine(d_left, d_right / (ratio * rate), dt)[1])
        return bool(flags) and all(flags)

    def drop(self, key: int) -> None:
        """Forget ``key``'s combiner."""
        self._comb.pop(key, None)


def posterior(
    log_likelihood: Mapping[int, float], log_prior: Mapping[int, float] | None = None
) -> dict[int, float]:
    """Normalised posterior probabilities of the keys (uniform prior unless given)."""
    if not log_likelihood:
        return {}
    lp = {k: v + (log_prior.get(k, 0.0) if log_prior else 0.0) for k, v in log_likelihood.items()}
    hi = max(lp.values())
    w = {k: math.exp(v - hi) for k, v in lp.items()}
    total = sum(w.values())
    return {k: v / total for k, v in w.items()}


@dataclass(frozen=True)
class Decision:
    """A decision (or a correction): the key, its probability, the distance since the toe (m)."""

    key: int
    probability: float
    distance: float


class BranchDecision:
    """Decide among a turnout's legs at ``p ≥ threshold``; record every change of decision
    (a change after the first is a correction) with the distance since the toe."""

    def __init__(
        self,
        keys: Iterable[int],
        *,
        threshold: float = 0.999,
        log_prior: Mapping[int, float] | None = None,
    ) -> None:
        self.keys = tuple(keys)
        if len(self.keys) < 2:
            raise BranchError("branch decision: expected >= 2 legs (one leg is certain)")
        if not 0.5 < threshold < 1.0:
            raise BranchError(f"threshold: expected within (0.5, 1), got {threshold!r}")
        self.threshold = float(threshold)
        self.log_prior = dict(log_prior or {})
        self.probabilities: dict[int, float] = {k: 1.0 / len(self.keys) for k in self.keys}
        self.decisions: list[Decision] = []

    @property
    def decided(self) -> int | None:
        """The key decided last (None: undecided so far)."""
        return self.decisions[-1].key if self.decisions else None

    @property
    def best(self) -> int:
        """The most probable key now."""
        return max(self.probabilities, key=lambda k: self.probabilities[k])

    def update(self, evidence: BranchEvidence, distance: float) -> Decision | None:
        """Posterior from ``evidence`` at ``distance`` m past the toe; the new Decision when
        one is made or changed, else None."""
        ll = {k: evidence.log_likelihood(k) for k in self.keys}
        self.probabilities = posterior(ll, self.log_prior)
        k = self.best
        p = self.probabilities[k]
        if p >= self.threshold and k != self.decided:
            d = Decision(k, p, float(distance))
            self.decisions.append(d)
            return d
        return None
