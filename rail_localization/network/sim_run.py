"""A trolley run along a route through a generated network (ROS-free).

The route's tracks, each in its direction of travel, are concatenated into one chain
(``RouteChain``: the true rails of every track, a reversed track with its rails swapped)
and the chain is wrapped as the single-track simulator's true line (``DesignTruth``: cubic
Hermite pieces with one-sided derivatives at every joint). The single-track simulator's
motion (wait, forward, stop, back, wait), ground truth, encoder, slip, radius-error and
LIDAR models then run on that chain unchanged. The GNSS model is the simulator's noise
(``fix_sigma_*`` per ENU axis) with fixes every ``1 / gnss_rate`` s except in tunnels.

Ground truth on the network: the current track is the one under the front-left contact
(``base_link`` origin); ``s`` on it is that track's left-rail distance of the trolley's
cross-section (the chain's left rail is the track's right rail on a reversed track).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rail_localization.design.truth import DesignTruth
from rail_localization.geodesy import ecef_to_lla, enu_basis
from rail_localization.network.generate import (
    GeneratedNetwork,
    NetworkSurvey,
    SurveyOptions,
    TrueTrack,
    survey_network,
)
from rail_localization.simulation import (
    Fixes,
    SimulatedRun,
    SimulationConfig,
    SimulationError,
    Survey,
    encoder_readings,
    ground_truth,
    landmark_detections,
    trolley_motion,
)

FloatArray = NDArray[np.float64]
Route = Sequence[tuple[str, int]]
DETECTION_RANGE = 5.0  # m: targets farther from the trolley's path are not seen


class RouteError(SimulationError):
    """A route through unknown or unconnected tracks."""


def check_route(net: GeneratedNetwork, route: Route) -> None:
    """RouteError unless each leg enters the next through a navigable connection."""
    if not route:
        raise RouteError("route: expected at least one (track id, direction)")
    for i, (tid, d) in enumerate(route):
        net.track(tid)
        if d not in (1, -1):
            raise RouteError(f"route[{i}] ({tid}): direction must be +1 or -1, got {d}")
    for i in range(len(route) - 1):
        (a, da), (b, db) = route[i], route[i + 1]
        out_end = "last" if da > 0 else "first"
        in_end = "first" if db > 0 else "last"
        ok = any(
            c.allows(a, out_end) and {(c.a, c.a_end), (c.b, c.b_end)} == {(a, out_end), (b, in_end)}
            for c in net.connections
        )
        if not ok:
            raise RouteError(
                f"route[{i}]->[{i + 1}]: track {a!r} (leaving through its {out_end} end) is not "
                f"connected to track {b!r} (entering through its {in_end} end)"
            )


class RouteChain:
    """The route's true rails as one line, parameter ``u`` (m): the legs' centreline
    lengths end to end. Provides what ``DesignTruth`` reads of a design."""

    def __init__(self, legs: Sequence[tuple[TrueTrack, int]], gauge: float) -> None:
        self.legs = list(legs)
        self.u_start = np.concatenate([[0.0], np.cumsum([t.ulen for t, _ in self.legs])])
        self.length = float(self.u_start[-1])
        self.rail_head_distance = float(gauge)

    def locate(self, u: ArrayLike) -> tuple[NDArray[np.intp], FloatArray]:
        """Leg index and the leg's own local ``v`` (its first point at 0) at chain ``u``."""
        uu = np.atleast_1d(np.asarray(u, dtype=float))
        i = np.clip(np.searchsorted(self.u_start, uu, side="right") - 1, 0, len(self.legs) - 1)
        w = uu - self.u_start[i]
        ulen = np.array([t.ulen for t, _ in self.legs])[i]
        fwd = np.array([d > 0 for _, d in self.legs])[i]
        return i, np.where(fwd, w, ulen - w)

    def _each(self, u: ArrayLike, fn: Any, swap: bool) -> tuple[FloatArray, FloatArray]:
        i, v = self.locate(u)
        left, right = np.zeros((len(v), 3)), np.zeros((len(v), 3))
        for j in np.unique(i):
            m = i == j
            t, d = self.legs[j]
            a, b = fn(t, v[m])
            left[m], right[m] = (b, a) if (swap and d < 0) else (a, b)
        return left, right

    def rails_ecef(self, u: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Chain left and right rails (N, 3) ECEF m at ``u``."""
        return self._each(u, lambda t, v: t.rails_ecef(v), swap=True)

    def centreline_ecef(self, u: ArrayLike) -> FloatArray:
        """Centreline (N, 3) ECEF m at ``u``."""
        return self._each(u, lambda t, v: (t.centreline_ecef(v), t.centreline_ecef(v)), swap=False)[
            0
        ]

    def joints(self) -> FloatArray:
        """Chain ``u`` of every leg boundary and element joint."""
        out = [self.u_start]
        for k, (t, d) in enumerate(self.legs):
            v = t.joints()
            out.append(self.u_start[k] + (v if d > 0 else t.ulen - v))
        return np.unique(np.concatenate(out))

    def track_distance(self, u: ArrayLike) -> tuple[NDArray[np.intp], FloatArray]:
        """Leg index and track distance ``s`` (m, the track's left rail) at chain ``u``."""
        i, v = self.locate(u)
        s = np.zeros(len(v))
        for j in np.unique(i):
            m = i == j
            s[m] = self.legs[j][0].s_left(v[m])
        return i, s


@dataclass(frozen=True)
class NetworkRun:
    """A simulated run through a network: the single-track run on the chain, the network's
    survey, the route, and per sample the true track id and ``s`` on it (m)."""

    run: SimulatedRun
    network: GeneratedNetwork
    survey: NetworkSurvey
    route: list[tuple[str, int]]
    chain: RouteChain
    track_ids: list[str]  # (K,) current track id per sample
    track_s: FloatArray  # (K,) s on the current track, m
    fix_jumps: NDArray[np.int64]  # indices of the fixes moved by a jump

    def truth_path(self) -> list[dict[str, Any]]:
        """``track_path.json`` entries of the truth: one per stretch on one track (stamps s)."""
        out: list[dict[str, Any]] = []
        t = self.run.truth.stamps
        for k, tid in enumerate(self.track_ids):
            if out and out[-1]["track"] == tid:
                out[-1]["last_stamp"] = float(t[k])
            else:
                out.append({"track": tid, "first_stamp": float(t[k]), "last_stamp": float(t[k])})
        return out

    def track_message_indices(self) -> NDArray[np.int64]:
        """Sample indices of the ``/ground_truth/track`` messages: every change of track and
        one per second (samples at whole seconds from the start)."""
        k = np.arange(len(self.track_ids))
        ids = np.asarray(self.track_ids)
        change = np.r_[True, ids[1:] != ids[:-1]]
        per_s = max(1, round(self.run.config.rate))
        return np.flatnonzero(change | (k % per_s == 0)).astype(np.int64)


def _fixes(
    positions: FloatArray,
    stamps: FloatArray,
    chain_s: FloatArray,
    c: SimulationConfig,
    rate: float,
    tunnels: Sequence[tuple[float, float]],
    rng: np.random.Generator,
    jumps: tuple[float, float] = (0.0, 0.0),
) -> tuple[Fixes, NDArray[np.int64]]:
    """Fixes of the antenna (``base_link`` origin) every 1/rate s from ``fix_time``, none
    while the trolley's chain distance is inside a tunnel; ENU Gaussian noise; a share
    ``jumps[0]`` of them moved ``jumps[1]`` m horizontally in a random direction (their
    indices are returned; the message covariance stays the nominal one)."""
    cov = np.diag([c.fix_sigma_horizontal**2, c.fix_sigma_horizontal**2, c.fix_sigma_vertical**2])
    none = np.zeros(0, dtype=np.int64)
    if rate <= 0.0:
        return Fixes(stamps=np.zeros(0), lla=np.zeros((0, 3)), covariance=cov), none
    t = (
        stamps[0]
        + c.fix_time
        + np.arange(0.0, stamps[-1] - stamps[0] - c.fix_time + 1e-9, 1.0 / rate)
    )
    idx = np.clip(np.searchsorted(stamps, t - 1e-9), 0, len(stamps) - 1)
    keep = np.ones(len(idx), dtype=bool)
    for lo, hi in tunnels:
        keep &= ~((chain_s[idx] >= lo) & (chain_s[idx] <= hi))
    idx = np.unique(idx[keep])
    noise = rng.normal(0.0, 1.0, (len(idx), 3)) * np.sqrt(np.diag(cov))
    jumped = none
    if jumps[0] > 0.0 and len(idx):
        jumped = np.sort(rng.choice(len(idx), size=round(jumps[0] * len(idx)), replace=False))
        ang = rng.uniform(0.0, 2.0 * np.pi, len(jumped))
        noise[jumped, 0] += jumps[1] * np.cos(ang)
        noise[jumped, 1] += jumps[1] * np.sin(ang)
    basis = enu_basis(positions[idx[0]]) if len(idx) else np.eye(3)
    noisy = positions[idx] + noise @ basis  # ENU offsets (the frame varies < 1e-4 rad here)
    lla = np.atleast_2d(ecef_to_lla(noisy)).reshape(-1, 3)
    return Fixes(stamps=stamps[idx], lla=lla, covariance=cov), jumped.astype(np.int64)


def simulate_network(
    net: GeneratedNetwork,
    route: Route | None = None,
    config: SimulationConfig | None = None,
    *,
    survey: SurveyOptions | None = None,
    gnss_rate: float = 1.0,
    tunnels: Sequence[tuple[float, float]] = (),
    gnss_jumps: float = 0.0,
    gnss_jump_m: float = 200.0,
    forward_distance: float | None = None,
    detection_range: float = DETECTION_RANGE,
) -> NetworkRun:
    """Survey ``net`` and run the trolley along ``route`` (default: the network's).

    ``config``: the single-track simulator's run, encoder, slip, LIDAR and GNSS-noise
    options (``start_distance`` and ``forward_distance`` along the chain, m; its ``fixes``
    is replaced by ``gnss_rate`` Hz fixes, none inside ``tunnels`` = (from, to) chain
    distances in m; a share ``gnss_jumps`` of them off by ``gnss_jump_m`` m horizontally).
    ``forward_distance`` None: to 20 m before the route's end.
    """
    route = list(route if route is not None else net.default_route)
    check_route(net, route)
    c = config if config is not None else SimulationConfig()
    chain = RouteChain([(net.track(t), d) for t, d in route], net.gauge)
    line = DesignTruth(cast(Any, chain))  # RouteChain provides the design methods it reads
    if forward_distance is None:
        forward_distance = line.left_length - c.start_distance - 20.0
    c = dataclasses.replace(
        c,
        fixes=0,
        forward_distance=forward_distance,
        landmark_span=None,
        line_length=line.left_length,
    )
    c.validate()
    if c.start_distance + c.forward_distance > line.left_length - 1.0:
        raise SimulationError(
            f"start_distance + forward_distance = {c.start_distance + c.forward_distance:.1f} m "
            f"runs beyond the route (its left rail is {line.left_length:.1f} m long)"
        )
    seeds = np.random.SeedSequence(c.seed).spawn(4)
    if c.run_seed is not None:
        seeds[1:] = np.random.SeedSequence(c.run_seed).spawn(3)
    rng_survey, rng_enc, rng_det, rng_fix = (np.random.default_rng(s) for s in seeds)
    nsv = survey_network(net, survey or SurveyOptions(), rng_survey)
    stamps, s, speed = trolley_motion(c)
    truth, s_right = ground_truth(line, stamps, s, speed, wheelbase=c.wheelbase)
    enc = encoder_readings(stamps, s, s_right, speed, c, rng_enc)
    seen = [
        j
        for j, p in enumerate(nsv.landmarks_true)
        if float(np.min(np.linalg.norm(truth.positions - p, axis=1))) <= detection_range
    ]
    sv = Survey(
        left=np.zeros((0, 3)),
        right=np.zeros((0, 3)),
        landmark_ids=tuple(nsv.landmark_ids[j] for j in seen),
        landmarks=nsv.landmarks[seen].reshape(-1, 3),
        landmarks_true=nsv.landmarks_true[seen].reshape(-1, 3),
        left_s_true=np.zeros(0),
        sigma=nsv.sigma,
    )
    det = landmark_detections(truth, sv, c, rng_det)
    if not (0.0 <= gnss_jumps <= 1.0 and gnss_jump_m >= 0.0):
        raise SimulationError(
            f"gnss_jumps must be within [0, 1] and gnss_jump_m >= 0, "
            f"got {gnss_jumps} and {gnss_jump_m}"
        )
    fixes, jumped = _fixes(
        truth.positions, stamps, s, c, gnss_rate, tunnels, rng_fix, (gnss_jumps, gnss_jump_m)
    )
    s_u, inv = np.unique(s, return_inverse=True)
    leg, ts = chain.track_distance(line.u_of_s_left(s_u))
    info = {
        "duration_s": float(stamps[-1] - stamps[0]),
        "samples": float(len(stamps)),
        "left_rail_length_m": line.left_length,
        "max_curvature_1pm": float("nan"),
    }
    run = SimulatedRun(
        config=c,
        alignment=line,
        survey=sv,
        truth=truth,
        encoders=enc,
        detections=det,
        fixes=fixes,
        info=info,
    )
    return NetworkRun(
        run=run,
        network=net,
        survey=nsv,
        route=route,
        chain=chain,
        track_ids=[route[int(k)][0] for k in leg[inv]],
        track_s=ts[inv],
        fix_jumps=jumped,
    )


def parse_route(text: str) -> list[tuple[str, int]]:
    """``"approach,branch"`` or ``"branch:-,approach:-"`` → [(id, +1 | -1), ...]."""
    out: list[tuple[str, int]] = []
    for i, item in enumerate(x.strip() for x in text.split(",")):
        tid, _, d = item.partition(":")
        if not tid or d not in ("", "+", "-", "+1", "-1"):
            raise RouteError(
                f"--route item {i} {item!r}: expected ID, ID:+ or ID:- (comma-separated)"
            )
        out.append((tid, -1 if d.startswith("-") else 1))
    return out
