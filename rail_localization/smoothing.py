"""Offline along-track methods on a pipeline `Recording` (paper §3.4, plus an RTS smoother).

Every method reruns dead reckoning through `odometry.dead_reckon` (the one implementation)
and returns the track distance ``s`` (m, left rail) after each recorded increment, i.e. one
value per ``Recording.stamps`` entry. State index ``j`` below counts increments integrated:
state 0 is the initialisation, state ``j`` follows increment ``j - 1``; a fix with
``index = j`` was applied at state ``j``.

Methods
-------
* `dead_reckoning`: the raw increments from the initialisation.
* `paper_smoothing`: eq. 13-14, between consecutive anchors (the initialisation and every
  accepted fix) the increments are rescaled so that dead reckoning hits the next fix. Made
  right for stop-and-reverse: the residual error is absorbed in proportion to the
  *travelled* distance ``|d|`` (see `paper_increments`).
* `calibration_scale` / `calibrated`: one scale from two fixes applied to a whole run.
* `rts_smoother`: forward Kalman filter on ``[s, c]`` with `fusion.transition` and
  `fusion.process_noise` (the live filter's model), then the Rauch-Tung-Striebel pass.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from rail_localization.errors import RailLocalizationError
from rail_localization.fusion import process_noise, transition
from rail_localization.odometry import dead_reckon

FloatArray = NDArray[np.float64]

_TINY_TRAVEL = 1e-9  # m: below this no increment can absorb an error (the fix is a jump)


class SmoothingError(RailLocalizationError):
    """A recording cannot be smoothed or calibrated (too few fixes, no displacement)."""


class _Fix(Protocol):
    @property
    def stamp(self) -> float: ...
    @property
    def index(self) -> int: ...
    @property
    def s_obs(self) -> float: ...
    @property
    def variance(self) -> float: ...
    @property
    def accepted(self) -> bool: ...


class _Recording(Protocol):
    @property
    def s0(self) -> float: ...
    @property
    def stamps(self) -> Any: ...
    @property
    def increments(self) -> Any: ...
    @property
    def fixes(self) -> Sequence[Any]: ...


class _HasLength(Protocol):
    @property
    def length(self) -> float: ...


@dataclass(frozen=True)
class FilterPass:
    """One pass of the ``[s, c]`` filter, per increment (N,).

    ``s`` m, ``variance`` m² (of ``s``), ``scale`` the encoder scale ``c`` (true = c × measured),
    ``covariance`` (N, 2, 2) of ``[s, c]``.
    """

    s: FloatArray
    variance: FloatArray
    scale: FloatArray
    covariance: FloatArray


# ---------------------------------------------------------------- helpers


def _increments(rec: _Recording) -> FloatArray:
    d = np.asarray(rec.increments, dtype=np.float64).reshape(-1)
    if len(np.asarray(rec.stamps).reshape(-1)) != len(d):
        raise SmoothingError(
            f"recording has {len(np.asarray(rec.stamps).reshape(-1))} stamps "
            f"but {len(d)} increments"
        )
    return d


def _accepted(rec: _Recording, n: int) -> list[Any]:
    """Accepted fixes in the order they were applied (index, then stamp)."""
    fixes = [f for f in rec.fixes if bool(f.accepted)]
    for f in fixes:
        if not 0 <= int(f.index) <= n:
            raise SmoothingError(f"fix at stamp {f.stamp} has index {f.index} outside [0, {n}]")
    return sorted(fixes, key=lambda f: (int(f.index), float(f.stamp)))


def anchors(rec: _Recording) -> tuple[NDArray[np.int64], FloatArray]:
    """State indices (strictly increasing) and track distances (m) the trajectory must hit.

    The initialisation ``(0, s0)`` and every accepted fix; of several fixes at one state the
    inverse-variance weighted mean (a fix at state 0 supersedes the initialisation).
    """
    n = len(_increments(rec))
    idx: list[int] = [0]
    s: list[float] = [float(rec.s0)]
    w: list[float] = [0.0]  # weight 0: replaced by any fix at state 0
    for f in _accepted(rec, n):
        i = int(f.index)
        wi = 1.0 / max(float(f.variance), 1e-300)
        if i == idx[-1]:
            if w[-1] == 0.0:
                s[-1], w[-1] = float(f.s_obs), wi
            else:
                s[-1] = (s[-1] * w[-1] + float(f.s_obs) * wi) / (w[-1] + wi)
                w[-1] += wi
        else:
            idx.append(i)
            s.append(float(f.s_obs))
            w.append(wi)
    return np.asarray(idx, dtype=np.int64), np.asarray(s, dtype=np.float64)


def _run(s_start: float, d: FloatArray, length: float, s_min: float) -> FloatArray:
    s, _ = dead_reckon(float(s_start), d, float(length), s_min=float(s_min))
    return np.asarray(s, dtype=np.float64)


def _lo(rec: _Recording, s_min: float | None) -> float:
    """Lowest s: ``s_min`` if given, else the recording's (rear wheel on the model), else 0."""
    if s_min is not None:
        return float(s_min)
    return float(getattr(rec, "s_min", 0.0))


# ---------------------------------------------------------------- dead reckoning, paper


def dead_reckoning(rec: _Recording, track: _HasLength, *, s_min: float | None = None) -> FloatArray:
    """Plain dead reckoning from the initialisation: ``s`` (N,) m after each increment.

    Like every method here, ``s`` is clamped to ``[s_min, track.length]`` by `dead_reckon`
    (``s_min`` default: ``rec.s_min``, the lowest s with the rear wheel on the model).
    """
    return _run(float(rec.s0), _increments(rec), track.length, _lo(rec, s_min))


def paper_increments(
    d: FloatArray, s_start: float, s_end: float, *, base_scale: float = 1.0
) -> tuple[FloatArray, float]:
    """Corrected increments between two anchors and the travelled-distance scale they imply.

    First every increment is scaled by ``base_scale`` (the previous interval's scale), then
    the remaining error ``e = (s_end - s_start) - base_scale·Σd`` is spread in proportion to
    ``|d|``: ``d' = base_scale·d + e·|d| / Σ|d|``, so ``Σd' = s_end - s_start`` always. For
    one-direction travel this is exactly eq. 13-14 (``d' = d·(s_end - s_start)/Σd``, whatever
    ``base_scale``); across a stop-and-reverse it stays well-posed when the net displacement
    ``Σd`` is ~0, where eq. 13's ``prop = e/Σd`` diverges. Returns ``(d', Σ|d'| / Σ|d|)``;
    with no travel (``Σ|d| ~ 0``) the increments are returned unchanged with ``base_scale``.
    """
    travel = float(np.abs(d).sum())
    if travel <= _TINY_TRAVEL:
        return d.copy(), float(base_scale)
    err = (float(s_end) - float(s_start)) - base_scale * float(d.sum())
    out = base_scale * d + (err / travel) * np.abs(d)
    return out, float(np.abs(out).sum()) / travel


def paper_smoothing(
    rec: _Recording, track: _HasLength, *, baseline: float = 50.0, s_min: float | None = None
) -> FloatArray:
    """The paper's smoothing (eq. 13-14), made right for reversals: ``s`` (N,) m.

    Between consecutive anchors (`anchors`) the increments are corrected with
    `paper_increments` and dead reckoning is rerun from the earlier anchor, so the
    trajectory hits every accepted fix (a fix with no travel since the previous one is a
    jump). The base scale of an interval (what a reversal keeps, and what is applied after
    the last anchor) is the travelled-distance scale ``Σ|d'| / Σ|d|`` of the preceding
    intervals covering at least ``baseline`` m of travel, so two fixes a few centimetres
    apart cannot set it alone.
    """
    d = _increments(rec)
    n = len(d)
    idx, s_anchor = anchors(rec)
    lo = _lo(rec, s_min)
    out = np.empty(n, dtype=np.float64)
    travel: list[float] = []  # per finished interval: Σ|d|, Σ|d'|
    corrected: list[float] = []
    for k in range(len(idx)):
        a = int(idx[k])
        b = int(idx[k + 1]) if k + 1 < len(idx) else n
        if b == a:
            continue
        t_sum = c_sum = 0.0
        for t_i, c_i in zip(reversed(travel), reversed(corrected), strict=True):
            t_sum += t_i
            c_sum += c_i
            if t_sum >= baseline:
                break
        base = c_sum / t_sum if t_sum > _TINY_TRAVEL else 1.0
        seg = d[a:b]
        if k + 1 < len(idx):
            seg, _ = paper_increments(seg, s_anchor[k], s_anchor[k + 1], base_scale=base)
            travel.append(float(np.abs(d[a:b]).sum()))
            corrected.append(float(np.abs(seg).sum()))
        else:
            seg = base * seg
        out[a:b] = _run(s_anchor[k], seg, track.length, lo)
    return out


# ---------------------------------------------------------------- calibration


def calibration_scale(rec: _Recording, *, first_two: bool = False) -> float:
    """Encoder scale ``c`` (true = c × measured) from a calibration run (paper §4).

    ``c = (s_b - s_a) / Σd`` between two anchors: the first and the last (a calibration bag
    with two global observations), or with ``first_two`` the first two anchors of a longer
    run. Raises `SmoothingError` with fewer than two anchors or a net displacement below
    1 % of the travelled distance (no scale is observable).
    """
    d = _increments(rec)
    idx, s_anchor = anchors(rec)
    if len(idx) < 2:
        raise SmoothingError(
            "calibration needs two global observations (initialisation and a fix, or two "
            f"fixes); the recording has {len(idx)}"
        )
    last = 1 if first_two else len(idx) - 1
    seg = d[int(idx[0]) : int(idx[last])]
    net = float(seg.sum())
    travel = float(np.abs(seg).sum())
    if travel <= _TINY_TRAVEL or abs(net) < 0.01 * travel:
        raise SmoothingError(
            f"calibration: net encoder displacement {net:.3f} m over {travel:.3f} m travelled "
            "between the two observations; the scale is not observable"
        )
    return (float(s_anchor[last]) - float(s_anchor[0])) / net


def calibrated(
    rec: _Recording, track: _HasLength, scale: float, *, s_min: float | None = None
) -> FloatArray:
    """Dead reckoning of ``scale × increments`` from the initialisation: ``s`` (N,) m."""
    return _run(float(rec.s0), float(scale) * _increments(rec), track.length, _lo(rec, s_min))


# ---------------------------------------------------------------- Kalman filter + RTS


def _model(d: FloatArray, config: Any) -> tuple[FloatArray, FloatArray]:
    """``f`` (N,) with ``transition(d_i) = [[1, f_i], [0, 1]]``, and ``Q`` (N, 2, 2)."""
    F = np.asarray(transition(d), dtype=np.float64)
    Q = np.asarray(process_noise(d, config), dtype=np.float64)
    n = len(d)
    F = F.reshape(n, 2, 2) if F.size == 4 * n else F
    Q = Q.reshape(n, 2, 2) if Q.size == 4 * n else Q
    if F.shape != (n, 2, 2) or Q.shape != (n, 2, 2):
        raise SmoothingError(f"fusion model gave shapes {F.shape}, {Q.shape} for {n} increments")
    if not (np.all(F[:, 0, 0] == 1.0) and np.all(F[:, 1, 0] == 0.0) and np.all(F[:, 1, 1] == 1.0)):
        raise SmoothingError("fusion.transition is not of the form [[1, f], [0, 1]]")
    return F[:, 0, 1].copy(), Q


def init_variance(rec: _Recording, config: Any) -> float:
    """Variance (m²) of the initialisation ``s0``: the recording's, else ``landmark_sigma²``."""
    var = getattr(rec, "s0_variance", None)
    if var is None:
        return float(config.landmark_sigma) ** 2
    return float(var)


def _predict(
    x0: FloatArray, P0: FloatArray, f: FloatArray, Q: FloatArray, lo: float, hi: float
) -> tuple[FloatArray, FloatArray]:
    """States after each of the increments ``f`` from ``(x0, P0)``: means (n, 2), covs (n, 2, 2).

    Closed form of ``P_j = F P_{j-1} F' + Q_{j-1}``: with ``X_j = Σ_{i<j} f_i`` and
    ``δ_i = X_j - X_{i+1}``, ``Σ_i Φ Q_i Φ'`` needs only cumulative sums.
    """
    n = len(f)
    X = np.cumsum(f)  # Φ from the start to state j: [[1, X_j], [0, 1]]
    Xi = X  # X_{i+1} for increment i
    q11, q12, q22 = Q[:, 0, 0], 0.5 * (Q[:, 0, 1] + Q[:, 1, 0]), Q[:, 1, 1]
    A11, A12, A22 = np.cumsum(q11), np.cumsum(q12), np.cumsum(q22)
    B12, B22, E22 = np.cumsum(Xi * q12), np.cumsum(Xi * q22), np.cumsum(Xi * Xi * q22)
    S11 = A11 + 2.0 * (X * A12 - B12) + (X * X * A22 - 2.0 * X * B22 + E22)
    S12 = A12 + X * A22 - B22
    p11, p12, p22 = P0[0, 0], 0.5 * (P0[0, 1] + P0[1, 0]), P0[1, 1]
    P = np.empty((n, 2, 2))
    P[:, 0, 0] = p11 + 2.0 * X * p12 + X * X * p22 + S11
    P[:, 0, 1] = P[:, 1, 0] = p12 + X * p22 + S12
    P[:, 1, 1] = p22 + A22
    x = np.empty((n, 2))
    x[:, 0] = _run(x0[0], x0[1] * f, hi, lo)
    x[:, 1] = x0[1]
    return x, P


def _update(
    x: FloatArray, P: FloatArray, s_obs: float, var: float, lo: float, hi: float
) -> tuple[FloatArray, FloatArray]:
    """One scalar fix of ``s``, the same arithmetic as `fusion.AlongTrackFilter.update`."""
    pss, psc, pcc = float(P[0, 0]), float(P[0, 1]), float(P[1, 1])
    S = pss + var
    y = s_obs - float(x[0])
    x = np.array([min(max(float(x[0]) + pss / S * y, lo), hi), float(x[1]) + psc / S * y])
    pss2 = max(pss - pss * pss / S, 0.0)
    pcc2 = max(pcc - psc * psc / S, 0.0)
    lim = float(np.sqrt(pss2 * pcc2))
    psc2 = min(max(psc - pss * psc / S, -lim), lim)
    return x, np.array([[pss2, psc2], [psc2, pcc2]])


def rts_pass(
    rec: _Recording, track: _HasLength, config: Any, *, s_min: float | None = None
) -> tuple[FilterPass, FilterPass]:
    """Forward Kalman filter and RTS smoother on ``[s, c]``: ``(forward, smoothed)``
    (see `_rts`)."""
    forward, smoothed = _rts(rec, track, config, s_min=s_min, keep_forward=True)
    assert forward is not None  # (keep_forward)
    return forward, smoothed


def _rts(
    rec: _Recording,
    track: _HasLength,
    config: Any,
    *,
    s_min: float | None = None,
    keep_forward: bool = True,
) -> tuple[FilterPass | None, FilterPass]:
    """Forward Kalman filter and RTS smoother on ``[s, c]``: ``(forward, smoothed)``.

    Same model as the live `fusion.AlongTrackFilter`: prediction ``transition(d)`` with
    ``process_noise(d, config)``; the recorded *accepted* fixes (``s_obs``, ``variance``)
    as measurements of ``s``; prior ``[s0, 1]`` with ``diag(init variance, scale_sigma²)``.
    Between fixes both passes are closed-form and vectorised: the smoothed state at state
    ``k`` before the fix at ``b`` is ``x_k + G_k (x_b|N - x_b^-)`` with
    ``G_k = P_k Φ_{k→b}' (P_b^-)^{-1}``, the product of the per-step RTS gains.

    Without ``keep_forward`` (forward returned as None) the backward pass overwrites the
    forward states in place, the same arithmetic on the same floats: each interval reads
    only its own forward states, and intervals are smoothed from the last one back (no
    copy of the states, 48 B per increment; 200 000 increments with 5 fixes: a peak of 179
    B per increment traced, against 212 B).
    """
    d = _increments(rec)
    n = len(d)
    lo, hi = _lo(rec, s_min), float(track.length)
    f, Q = _model(d, config)
    fixes = _accepted(rec, n)
    by_state: dict[int, list[Any]] = {}
    for fx in fixes:
        by_state.setdefault(int(fx.index), []).append(fx)
    # Forward pass. States 0..n; xs/Ps hold the posterior (after any fix at that state).
    xs = np.empty((n + 1, 2))
    Ps = np.empty((n + 1, 2, 2))
    priors: dict[int, tuple[FloatArray, FloatArray]] = {}
    x = np.array([min(max(float(rec.s0), lo), hi), 1.0])
    P = np.diag([init_variance(rec, config), float(config.scale_sigma) ** 2])
    for fx in by_state.get(0, []):
        x, P = _update(x, P, float(fx.s_obs), float(fx.variance), lo, hi)
    xs[0], Ps[0] = x, P
    bounds = sorted(set(by_state) - {0}) + ([n] if n not in by_state else [])
    a = 0
    for b in bounds:
        if b > a:
            xp, Pp = _predict(xs[a], Ps[a], f[a:b], Q[a:b], lo, hi)
            xs[a + 1 : b + 1], Ps[a + 1 : b + 1] = xp, Pp
        if b in by_state:
            priors[b] = (xs[b].copy(), Ps[b].copy())
            x, P = xs[b], Ps[b]
            for fx in by_state[b]:
                x, P = _update(x, P, float(fx.s_obs), float(fx.variance), lo, hi)
            xs[b], Ps[b] = x, P
        a = b
    # Backward pass: after the last fix smoothed = filtered.
    xsm = xs.copy() if keep_forward else xs
    Psm = Ps.copy() if keep_forward else Ps
    fix_states = [0, *sorted(set(by_state) - {0})]
    Xc = np.concatenate([[0.0], np.cumsum(f)])
    for k in range(len(fix_states) - 1, 0, -1):
        a, b = fix_states[k - 1], fix_states[k]
        xb_prior, Pb_prior = priors[b]
        dx = xsm[b] - xb_prior
        dP = Psm[b] - Pb_prior
        Pk = Ps[a:b]
        delta = Xc[b] - Xc[a:b]  # Φ_{k→b} = [[1, δ], [0, 1]]
        C = np.empty_like(Pk)  # P_k Φ'
        C[:, 0, 0] = Pk[:, 0, 0] + delta * Pk[:, 0, 1]
        C[:, 0, 1] = Pk[:, 0, 1]
        C[:, 1, 0] = Pk[:, 1, 0] + delta * Pk[:, 1, 1]
        C[:, 1, 1] = Pk[:, 1, 1]
        G = C @ np.linalg.inv(Pb_prior)
        xsm[a:b] = xs[a:b] + G @ dx
        Psm[a:b] = Pk + G @ dP @ np.transpose(G, (0, 2, 1))
    forward = None
    if keep_forward:
        forward = FilterPass(
            s=xs[1:, 0].copy(),
            variance=Ps[1:, 0, 0].copy(),
            scale=xs[1:, 1].copy(),
            covariance=Ps[1:],
        )
    s_sm = np.clip(xsm[1:, 0], lo, hi)
    smoothed = FilterPass(
        s=s_sm, variance=Psm[1:, 0, 0].copy(), scale=xsm[1:, 1].copy(), covariance=Psm[1:]
    )
    return forward, smoothed


def rts_smoother(
    rec: _Recording, track: _HasLength, config: Any, *, s_min: float | None = None
) -> tuple[FloatArray, FloatArray]:
    """RTS-smoothed ``s`` (N,) m and its variance (N,) m² (see `rts_pass`; the forward
    states are smoothed in place, nothing else of them is kept)."""
    _, smoothed = _rts(rec, track, config, s_min=s_min, keep_forward=False)
    return smoothed.s, smoothed.variance
