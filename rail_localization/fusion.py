"""Online Kalman filter on the along-track state ``[s, c]``.

``s`` is the track distance of the front-left wheel (m), ``c`` the encoder scale: the true
increment is ``c × d`` for a measured increment ``d`` (m). Prediction integrates ``c × d``
with :func:`~rail_localization.odometry.dead_reckon_step`; fixes are scalar observations of
``s`` with Mahalanobis (χ²(1)) gating. :func:`transition` and :func:`process_noise` are the
model, shared with the offline RTS smoother.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import gammaincinv

from rail_localization.odometry import dead_reckon_step
from rail_localization.reasons import Reason, slug, text


class NoiseParams(Protocol):
    """Process-noise parameters (any object with these attributes, e.g. PipelineConfig)."""

    @property
    def random_walk(self) -> float:
        """Along-track random walk, m/√m."""
        ...

    @property
    def scale_random_walk(self) -> float:
        """Encoder-scale random walk, 1/√m."""
        ...


class FilterParams(NoiseParams, Protocol):
    """All filter parameters (PipelineConfig satisfies it)."""

    @property
    def scale_sigma(self) -> float:
        """1σ prior of the encoder scale error (relative)."""
        ...

    @property
    def gate_probability(self) -> float:
        """χ²(1) gate probability of fixes."""
        ...


@dataclass(frozen=True)
class FixOutcome:
    """Result of offering a fix to the filter.

    ``innovation`` = s_obs − s_predicted (m), ``nis`` = innovation² / its variance; both NaN
    when the fix never reached the gate (e.g. no landmark matched). ``reason`` is a reason
    text (:mod:`rail_localization.reasons`: ``"<slug>: <detail>"``; "accepted" otherwise),
    ``code`` its slug.
    """

    accepted: bool
    innovation: float
    nis: float
    reason: str
    s_obs: float = math.nan
    variance: float = math.nan

    @property
    def code(self) -> str:
        """The reason's slug (:class:`~rail_localization.reasons.Reason` value)."""
        return slug(self.reason)

    @classmethod
    def rejected(cls, reason: str) -> FixOutcome:
        """A fix rejected before gating."""
        return cls(False, math.nan, math.nan, reason)


def transition(d: ArrayLike) -> NDArray[np.float64]:
    """State transition ``F = [[1, d], [0, 1]]`` for measured increment(s) d (m); (..., 2, 2)."""
    d = np.asarray(d, dtype=float)
    F = np.zeros((*d.shape, 2, 2))
    F[..., 0, 0] = 1.0
    F[..., 0, 1] = d
    F[..., 1, 1] = 1.0
    return F


def process_noise(d: ArrayLike, params: NoiseParams) -> NDArray[np.float64]:
    """``Q = diag(random_walk²·|d|, scale_random_walk²·|d|)`` for increment(s) d; (..., 2, 2)."""
    a = np.abs(np.asarray(d, dtype=float))
    Q = np.zeros((*a.shape, 2, 2))
    Q[..., 0, 0] = params.random_walk**2 * a
    Q[..., 1, 1] = params.scale_random_walk**2 * a
    return Q


def _chi2_ppf(probability: float, dof: int) -> float:
    """χ²(dof) quantile, as ``scipy.stats.chi2.ppf`` computes it (``2·gammaincinv(dof/2, p)``,
    the same float) without importing scipy.stats (1.3 s at start-up)."""
    return float(2.0 * gammaincinv(0.5 * dof, probability))


def gate_threshold(probability: float) -> float:
    """NIS threshold of a scalar fix: χ²(1) quantile at ``probability``."""
    return _chi2_ppf(probability, 1)


class AlongTrackFilter:
    """Kalman filter on ``[s, c]``, ``s`` clamped to ``[s_min, length]`` (m).

    ``predict(d)`` applies :func:`transition` / :func:`process_noise` (scalar arithmetic for
    speed: identical numbers); ``update(s_obs, var)`` gates and applies one fix.
    """

    def __init__(self, params: FilterParams, *, length: float, s_min: float = 0.0) -> None:
        self.length = float(length)
        self.s_min = float(s_min)
        self.q_s = params.random_walk**2
        self.q_c = params.scale_random_walk**2
        self.scale_sigma = float(params.scale_sigma)
        self.gate = gate_threshold(params.gate_probability)
        self.initialised = False
        self.s = 0.0
        self.c = 1.0
        self._pss = 0.0
        self._psc = 0.0
        self._pcc = self.scale_sigma**2
        self.at_end = False
        self.distance_since_fix = 0.0

    @property
    def P(self) -> NDArray[np.float64]:  # noqa: N802  (Kalman notation)
        """State covariance (2, 2): m², m, 1."""
        return np.array([[self._pss, self._psc], [self._psc, self._pcc]])

    @property
    def s_variance(self) -> float:
        """Variance of s, m²."""
        return self._pss

    @property
    def scale_variance(self) -> float:
        """Variance of the encoder scale c (dimensionless)."""
        return self._pcc

    def initialise(self, s: float, sigma: float, *, keep_scale: bool = False) -> float:
        """Set ``s`` (clamped) with 1σ ``sigma`` (m); scale reset to 1 unless ``keep_scale``."""
        self.s, self.at_end = dead_reckon_step(float(s), 0.0, self.length, s_min=self.s_min)
        self._pss = float(sigma) ** 2
        self._psc = 0.0
        if not keep_scale or not self.initialised:
            self.c = 1.0
            self._pcc = self.scale_sigma**2
        self.initialised = True
        self.distance_since_fix = 0.0
        return self.s

    def set_state(self, s: float, c: float, P: ArrayLike) -> None:
        """Replace the state (``s`` clamped) and its covariance ``P`` (2, 2; m², m, 1): a
        re-acquisition. A NaN scale variance keeps the current one."""
        P = np.asarray(P, dtype=float)
        self.s, self.at_end = dead_reckon_step(float(s), 0.0, self.length, s_min=self.s_min)
        self.c = float(c)
        self._pss = max(float(P[0, 0]), 0.0)
        if math.isfinite(P[1, 1]):
            self._pcc = max(float(P[1, 1]), 0.0)
            lim = math.sqrt(self._pss * self._pcc)
            self._psc = min(max(float(P[0, 1]), -lim), lim)
        else:
            self._psc = 0.0
        self.distance_since_fix = 0.0

    def predict(self, d: float) -> float:
        """Integrate one measured increment d (m); returns the new s."""
        c = self.c
        self.s, self.at_end = dead_reckon_step(self.s, c * d, self.length, s_min=self.s_min)
        a = abs(d)
        pcc = self._pcc
        psc = self._psc
        self._pss += 2.0 * d * psc + d * d * pcc + self.q_s * a
        self._psc = psc + d * pcc
        self._pcc = pcc + self.q_c * a
        self.distance_since_fix += abs(c * d)
        return self.s

    def check(self, s_obs: float, variance: float) -> FixOutcome:
        """Gate a fix without applying it."""
        y = float(s_obs) - self.s
        S = self._pss + float(variance)
        nis = y * y / S if S > 0.0 else math.inf
        if not math.isfinite(nis) or nis > self.gate:
            detail = f"NIS {nis:.3g} > {self.gate:.3g} (innovation {y:+.3f} m)"
            reason = text(Reason.GATED, detail)
            return FixOutcome(False, y, nis, reason, float(s_obs), float(variance))
        return FixOutcome(True, y, nis, Reason.ACCEPTED.value, float(s_obs), float(variance))

    def update(self, s_obs: float, variance: float, *, apply: bool = True) -> FixOutcome:
        """Gate and (if accepted and ``apply``) apply a fix of s with ``variance`` (m²)."""
        if not variance >= 0.0 or not math.isfinite(s_obs):
            detail = f"s={s_obs}, variance={variance}"
            return FixOutcome.rejected(text(Reason.INVALID_FIX, detail))
        out = self.check(s_obs, variance)
        if not out.accepted or not apply:
            return out
        S = self._pss + variance
        k_s = self._pss / S
        k_c = self._psc / S
        y = out.innovation
        self.s, self.at_end = dead_reckon_step(self.s + k_s * y, 0.0, self.length, s_min=self.s_min)
        self.c += k_c * y
        pss, psc, pcc = self._pss, self._psc, self._pcc
        self._pss = max(pss - pss * pss / S, 0.0)
        self._psc = psc - pss * psc / S
        self._pcc = max(pcc - psc * psc / S, 0.0)
        # keep P PSD against rounding: |psc| <= sqrt(pss pcc)
        lim = math.sqrt(self._pss * self._pcc)
        self._psc = min(max(self._psc, -lim), lim)
        self.distance_since_fix = 0.0
        return out


@dataclass(frozen=True)
class Reacquired:
    """State fitted to fixes that agree with each other: ``s`` (m) and scale ``c`` at the
    latest of them, and their covariance ``P`` (2, 2), from ``count`` fixes."""

    s: float
    c: float
    P: NDArray[np.float64]
    count: int


class Reacquirer:
    """Re-acquisition of ``[s, c]`` after consecutive gated fixes that agree with each other.

    Each gated fix is offered with the measured odometer ``m`` (m: the cumulative sum of the
    measured increments, before the scale) at the moment its ``s_obs`` refers to. Once
    ``after`` of them are in, the line ``s = s_N + c·(m − m_N)`` is fitted by weighted least
    squares (weights 1 / (variance + random_walk²·|m − m_N|)); when the fixes span less than
    ``min_spread`` m of travel only ``s_N`` is fitted (``c`` kept). The fit is taken when its
    χ² is within the ``gate_probability`` quantile and ``c`` is within ``max_scale_error`` of 1;
    otherwise the oldest fix is dropped and the window slides. An accepted fix clears it.
    """

    def __init__(
        self,
        params: FilterParams,
        *,
        after: int,
        min_spread: float = 10.0,
        max_scale_error: float = 0.5,
    ) -> None:
        self.after = int(after)
        self.q_s = params.random_walk**2
        self.probability = float(params.gate_probability)
        self.min_spread = float(min_spread)
        self.max_scale_error = float(max_scale_error)
        self._fixes: list[tuple[float, float, float]] = []

    def clear(self) -> None:
        """Forget the gated fixes (an accepted fix, or a re-initialisation)."""
        self._fixes.clear()

    def offer(self, m: float, s_obs: float, variance: float, c: float) -> Reacquired | None:
        """One gated fix; ``c`` = the current scale (kept when the travel is too short)."""
        if self.after < 1 or not (math.isfinite(s_obs) and variance >= 0.0):
            return None
        fixes = self._fixes
        fixes.append((float(m), float(s_obs), float(variance)))
        if len(fixes) < self.after:
            return None
        arr = np.array(fixes[-self.after :])
        x = arr[:, 0] - arr[-1, 0]
        y = arr[:, 1]
        w = 1.0 / (arr[:, 2] + self.q_s * np.abs(x) + 1e-12)
        if np.ptp(x) >= self.min_spread:
            A = np.column_stack([np.ones_like(x), x])
        else:
            A = np.ones((len(x), 1))
            y = y - c * x
        N = A.T @ (A * w[:, None])
        cov = np.linalg.inv(N)
        beta = cov @ (A.T @ (w * y))
        r = y - A @ beta
        chi = float(np.sum(w * r * r))
        dof = len(x) - A.shape[1]
        c_fit = float(beta[1]) if A.shape[1] == 2 else c
        ok = abs(c_fit - 1.0) <= self.max_scale_error and (
            dof == 0 or chi <= _chi2_ppf(self.probability, dof)
        )
        if not ok:
            del fixes[0]  # slide: the oldest may be the one that disagrees
            return None
        P = np.zeros((2, 2))
        if A.shape[1] == 2:
            P[:] = cov
        else:
            P[0, 0] = cov[0, 0]
            P[1, 1] = math.nan  # caller keeps its own scale variance
        fixes.clear()
        return Reacquired(float(beta[0]), c_fit, P, len(x))
