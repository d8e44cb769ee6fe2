"""Per-wheel encoder increments of a trolley passing a turnout (issue 15's simulator).

``simulate_passage(models, route, config)`` drives a route of (track id, s_from, s_to) pieces
over leg ``TrackModel``s (``turnout.Layout.models()``) at constant speed and returns each
step's raw wheel distances (m, nominal radius) and the truth. Facing: ``approach`` up to its
end, then a leg from s = 0 (:func:`facing_route`); trailing: a leg from its far end down to
s = 0, then ``approach`` backwards (:func:`trailing_route`; the trolley keeps facing +s and
reverses, so its left wheel stays on each model's left rail).

Error sources, as ``simulation.py``'s (its ``SimulationConfig`` defaults): wheel radius error
(true radius = nominal × (1 + error), left ``radius_error`` 0.3 %, right
``right_radius_error``), quantised cumulative counters (``ticks_per_revolution`` per turn,
arbitrary start angle), slip episodes (the same model as ``simulation._slip``: one wheel
turns ``ratio × sin²`` more, ratio ±U(0.25, 1)·``slip_max``, duration U(``slip_duration``)),
here a Poisson number of them at ``slip_per_m`` per metre (default: the simulator's 4
episodes over its 440 m run), plus a rail-path noise (a smooth random walk of the
right − left path, ``path_sigma`` m/√m, knots every metre: contact-point wander and rail
irregularity the geometry does not hold).
Every random number from ``numpy.random.default_rng(seed)``. ROS-free.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rail_localization.network.branch import (
    BranchDecision,
    BranchEvidence,
    BranchSlipCheck,
    WheelScaleEstimator,
)
from rail_localization.odometry import TwoWheelCombiner
from rail_localization.simulation import SimulationConfig
from rail_localization.track import TrackModel

FloatArray = NDArray[np.float64]
_SIM = SimulationConfig()
TWO_PI = 2.0 * math.pi

RouteStep = tuple[str, float, float]  # (track id, s_from m, s_to m)


@dataclass(frozen=True)
class PassageConfig:
    """Encoder, speed and error parameters of a passage (SI units)."""

    speed: float = 2.0  # m/s, constant (signed travel follows the route)
    rate: float = 50.0  # encoder samples per second
    wheel_radius: float = _SIM.wheel_radius
    ticks_per_revolution: int = _SIM.ticks_per_revolution
    radius_error: float = _SIM.radius_error
    right_radius_error: float | None = None  # None: same as the left
    slip_per_m: float = _SIM.slip_episodes / (2.0 * _SIM.forward_distance)
    slip_max: float = _SIM.slip_max
    slip_duration: tuple[float, float] = _SIM.slip_duration
    path_sigma: float = 5e-4  # m/√m
    forced_slips: tuple[tuple[float, float, str, float], ...] = ()  # (route m, s, wheel, ratio)

    @property
    def resolution(self) -> float:
        """Distance of one count at the nominal radius (m)."""
        return TWO_PI * self.wheel_radius / self.ticks_per_revolution


@dataclass(frozen=True)
class Passage:
    """One simulated passage, per step k (between samples k and k+1)."""

    dt: float  # s between samples
    d_left: FloatArray  # (K,) m, measured left wheel (nominal radius, quantised)
    d_right: FloatArray  # (K,) m, measured right wheel on its own rail
    track: tuple[str, ...]  # (K,) true track at the end of each step
    s: FloatArray  # (K,) true left-rail s on that track at the end of each step, m
    route_distance: FloatArray  # (K,) m travelled along the route at the end of each step
    true_left: FloatArray  # (K,) m rolled by the left wheel (signed)
    true_right: FloatArray  # (K,) m rolled by the right wheel on its rail
    slipping: NDArray[np.bool_]  # (K,) a slip episode is active in the step
    slip_windows: tuple[tuple[float, float, str, float], ...]  # (t0 s, t1 s, wheel, ratio)


def facing_route(
    models: Mapping[str, TrackModel],
    leg: str,
    *,
    before: float,
    after: float,
    stem: str = "approach",
) -> list[RouteStep]:
    """``before`` m on ``stem`` up to its end (the toe), then ``after`` m on ``leg`` from 0."""
    a = models[stem].length
    return [(stem, a - before, a), (leg, 0.0, min(after, models[leg].length))]


def trailing_route(
    models: Mapping[str, TrackModel],
    leg: str,
    *,
    before: float,
    after: float,
    stem: str = "approach",
) -> list[RouteStep]:
    """``before`` m on ``leg`` down to s = 0 (the toe), then ``after`` m on ``stem`` backwards."""
    a = models[stem].length
    return [(leg, min(before, models[leg].length), 0.0), (stem, a, a - after)]


def _slips(
    t_mid: FloatArray,
    inc: tuple[FloatArray, FloatArray],
    total: float,
    c: PassageConfig,
    rng: np.random.Generator,
    t_of_route: float,
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_], tuple[tuple[float, float, str, float], ...]]:
    """Per-step extra wheel travel (m) of the slip episodes (``simulation._slip``'s model)."""
    extra = [np.zeros(len(t_mid)), np.zeros(len(t_mid))]
    active = np.zeros(len(t_mid), dtype=bool)
    windows = []
    n = int(rng.poisson(c.slip_per_m * total)) if c.slip_max > 0 else 0
    episodes = [
        (
            float(rng.uniform(0.0, t_mid[-1])),
            float(rng.uniform(*c.slip_duration)),
            int(rng.integers(0, 2)),
            float(rng.uniform(0.25, 1.0) * c.slip_max * rng.choice([-1.0, 1.0])),
        )
        for _ in range(n)
    ]
    for at_m, dur, side, ratio in c.forced_slips:
        episodes.append((at_m / t_of_route, float(dur), ("left", "right").index(side), ratio))
    for t0, dur, wheel, ratio in episodes:
        phase = (t_mid - t0) / dur
        on = (phase > 0.0) & (phase < 1.0)
        extra[wheel] += ratio * np.where(on, np.sin(np.pi * phase) ** 2, 0.0) * np.abs(inc[wheel])
        active |= on
        windows.append((t0, t0 + dur, ("left", "right")[wheel], ratio))
    return extra[0], extra[1], active, tuple(windows)


def simulate_passage(
    models: Mapping[str, TrackModel],
    route: Sequence[RouteStep],
    config: PassageConfig | None = None,
    *,
    seed: int = 0,
) -> Passage:
    """Drive ``route`` at ``config.speed``; raw encoder distances per step and the truth."""
    c = config if config is not None else PassageConfig()
    rng = np.random.default_rng(seed)
    lengths = [abs(b - a) for _, a, b in route]
    total = float(sum(lengths))
    step = c.speed / c.rate
    n = max(1, math.ceil(total / step - 1e-9))
    u = np.minimum(np.arange(1, n + 1) * step, total)  # route distance at each step's end
    u_all = np.r_[0.0, u]
    tracks: list[str] = []
    s_all = np.empty(n + 1)
    left_all = np.empty(n + 1)
    right_all = np.empty(n + 1)
    seg = np.searchsorted(np.cumsum(lengths), u_all, side="left").clip(0, len(route) - 1)
    off = np.r_[0.0, np.cumsum(lengths)]
    left0 = right0 = 0.0
    for i, (tid, a, b) in enumerate(route):
        m = models[tid]
        sign = 1.0 if b >= a else -1.0
        sel = seg == i
        s = np.clip(a + sign * (u_all[sel] - off[i]), 0.0, m.length)
        s_all[sel] = s
        left_all[sel] = left0 + (s - a)
        right_all[sel] = right0 + (np.asarray(m.right_s(s)) - float(m.right_s(a)))
        left0 += b - a
        right0 += float(m.right_s(b)) - float(m.right_s(a))
    tracks = [route[int(i)][0] for i in seg[1:]]
    true_l = np.diff(left_all)
    true_r = np.diff(right_all)
    dt = 1.0 / c.rate
    t_mid = np.asarray((np.arange(n) + 0.5) * dt, dtype=np.float64)
    sl, sr, active, windows = _slips(t_mid, (true_l, true_r), total, c, rng, c.speed)
    # rail-path noise: a random walk over travel, knots every metre, linear between (smooth:
    # contact-point wander is not white per sample)
    travel = np.r_[0.0, np.cumsum(np.abs(true_r))]
    knots = np.arange(0.0, travel[-1] + 2.0)
    walk = np.cumsum(np.r_[0.0, rng.normal(0.0, c.path_sigma, len(knots) - 1)])
    path = np.diff(np.interp(travel, knots, walk))
    r_err_r = c.radius_error if c.right_radius_error is None else c.right_radius_error
    r_l = c.wheel_radius * (1.0 + c.radius_error)
    r_r = c.wheel_radius * (1.0 + r_err_r)
    k = c.ticks_per_revolution / TWO_PI
    ang0 = rng.uniform(0.0, TWO_PI, 2)
    ang_l = ang0[0] + np.r_[0.0, np.cumsum(true_l + sl)] / r_l
    ang_r = ang0[1] + np.r_[0.0, np.cumsum(true_r + sr + path)] / r_r
    res = c.resolution
    meas_l = np.diff(np.floor(ang_l * k)) * res
    meas_r = np.diff(np.floor(ang_r * k)) * res
    return Passage(
        dt=dt,
        d_left=meas_l,
        d_right=meas_r,
        track=tuple(tracks),
        s=s_all[1:],
        route_distance=u,
        true_left=true_l,
        true_right=true_r,
        slipping=active,
        slip_windows=windows,
    )


@dataclass(frozen=True)
class BranchOutcome:
    """What the branch evidence made of one facing passage (distances m since the true toe)."""

    truth: str
    decisions: tuple[tuple[str, float, float], ...]  # (leg, probability, distance) per change
    final: Mapping[str, float]  # the legs' probabilities at the end
    wrong_outside: float  # m travelled with the most probable leg wrong, past the turnout
    outside: float  # m travelled past the turnout's own length
    end_distance: float  # m since the toe at the end of the passage

    @property
    def first(self) -> tuple[str, float, float] | None:
        """The first decision (None: never decided)."""
        return self.decisions[0] if self.decisions else None

    def correct_within(self, distance: float) -> bool:
        """The first decision is the true leg and came within ``distance`` m of the toe."""
        f = self.first
        return f is not None and f[0] == self.truth and f[2] <= distance

    @property
    def wrong_decisions(self) -> list[tuple[float, float]]:
        """Each wrong decision's (distance at it, distance to its correction; inf if none)."""
        out = []
        for i, (leg, _, d) in enumerate(self.decisions):
            if leg == self.truth:
                continue
            nxt = next((e for e in self.decisions[i + 1 :] if e[0] == self.truth), None)
            out.append((d, (nxt[2] - d) if nxt is not None else math.inf))
        return out


def run_facing(
    passage: Passage,
    models: Mapping[str, TrackModel],
    truth: str,
    *,
    toe_route: float,
    legs: Sequence[str] = ("straight", "diverging"),
    stem: str = "approach",
    turnout_length: float = 0.0,
    toe_error: float = 0.0,
    s_sigma: float = 0.0,
    scale: WheelScaleEstimator | None = None,
    slip_threshold: float = 0.01,
    quantisation: float | None = None,
    threshold: float = 0.999,
    evidence: Mapping[str, Any] | None = None,
) -> BranchOutcome:
    """Feed a facing passage to :class:`branch.BranchEvidence` as a tracker would: each leg
    a hypothesis whose ``s`` is the measured left distance since its estimated toe
    (``toe_route`` m along the route, the true toe, + ``toe_error`` m: the dead-reckoned
    position's error there, 1σ ``s_sigma``); before it, ``scale`` learns the ratio on the
    stem; slip verdicts from :class:`branch.BranchSlipCheck`; decisions by
    :class:`branch.BranchDecision`. ``evidence``: keyword arguments of BranchEvidence."""
    quant = 2.0 * TWO_PI * 0.1 / 16000 if quantisation is None else quantisation
    ev = BranchEvidence(scale, **dict(evidence or {}))
    keys = {i: leg for i, leg in enumerate(legs)}
    check = BranchSlipCheck(slip_threshold=slip_threshold, quantisation=quant)
    stem_check = TwoWheelCombiner(slip_threshold=slip_threshold, quantisation=quant)
    decision = BranchDecision(keys, threshold=threshold)
    stem_model = models[stem]
    leg_models = [models[keys[k]] for k in keys]
    est = toe_error - toe_route  # estimated distance past the toe
    started = False
    wrong = outside = 0.0
    dl_arr, dr_arr, dist = passage.d_left, passage.d_right, passage.route_distance - toe_route
    dt = passage.dt
    prev = -toe_route
    for i in range(len(dl_arr)):
        dl, dr = float(dl_arr[i]), float(dr_arr[i])
        est += dl
        d_true = float(dist[i])
        if not started and est >= 0.0:
            started = True
            rate0 = stem_model.right_rate(stem_model.length)
            for k in keys:
                ev.start(k, s_sigma=s_sigma, rate_before=rate0)
            if scale is not None:
                scale.close()
        if not started:
            s_stem = min(max(stem_model.length + est, 0.0), stem_model.length)
            rate = stem_model.right_rate(s_stem)
            q = scale.ratio if scale is not None else 1.0
            slip = stem_check.combine(dl, dr / (q * rate), dt)[1]
            if scale is not None:
                scale.update(dl, dr, rate, usable=not slip)
        else:
            s_leg = max(est, 0.0)
            rates = {
                k: m.right_rate(min(s_leg, m.length)) for k, m in zip(keys, leg_models, strict=True)
            }
            slip = check.verdict(dl, dr, rates, dt, ratio=scale.ratio if scale else 1.0)
            for k, r in rates.items():
                ev.add(k, dl, dr, r * dl, slip=slip)
            decision.update(ev, d_true)
        if d_true > turnout_length:
            step = d_true - max(prev, turnout_length)
            outside += step
            if keys[decision.best] != truth:
                wrong += step
        prev = d_true
    return BranchOutcome(
        truth=truth,
        decisions=tuple((keys[d.key], d.probability, d.distance) for d in decision.decisions),
        final={keys[k]: p for k, p in decision.probabilities.items()},
        wrong_outside=wrong,
        outside=outside,
        end_distance=float(dist[-1]),
    )
