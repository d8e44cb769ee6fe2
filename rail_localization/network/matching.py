"""GNSS-only track path on a network: a hidden Markov model over (track, s, direction).

The network is cut into cells of at most ``cell`` m along every track; a state is a cell
and a direction of travel. Between two fixes the vehicle moves along the tracks, through
the connections a train may pass (navigability), by at most ``v_max`` × Δt (uniform
speed prior, no encoders needed), or reverses in place at a small prior cost; a short
track passed within one step is remembered on the transition, so it stays on the path.
A fix's likelihood is heavy-tailed in its distance to the cell (Gaussian of
σ = √(σ_h² + σ_map²) mixed with a Cauchy tail): a fix that jumps 200 m costs a bounded
amount instead of dragging the path away, while a log whose fixes sit 150 m off the
tracks for minutes (seen in the real logs) still prefers the nearer track, since the
tail keeps decaying (∝ 1/d²).

``filtered`` is causal (forward algorithm: the track of highest probability given the
fixes so far, kept while its probability stays >= ``filtered_hold_probability``);
``smoothed`` is the most likely whole path (Viterbi). All states are kept (no pruning),
so a hypothesis with weak evidence is never lost.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import sparse

from rail_localization.network.model import TrackNetwork

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


@dataclass(frozen=True)
class MatchConfig:
    """Tuning of the matcher (units in the names)."""

    cell_m: float = 5.0  # cell length along the tracks
    v_max_mps: float = 50.0  # largest speed of the vehicle
    step_s: float = 0.4  # longest time step; longer gaps are split into steps without a fix
    sigma_map_m: float = 1.0  # centreline accuracy, added in quadrature to each fix's σ_h
    outlier_probability: float = 0.05  # share of fixes in the heavy (Cauchy) tail
    outlier_scale_m: float = 30.0  # scale of the Cauchy tail
    near_radius_m: float = 500.0  # cells further from a fix all get the tail's value there
    reverse_log_prior: float = -15.0  # log prior of reversing the direction of travel
    filtered_hold_probability: float = 0.2  # `filtered` keeps its track while this likely


@dataclass
class NetworkTrajectory:
    """One method's estimate at every fix: stamps (ns), track index and id, s (m), plane
    point (m), WGS84 lon/lat (deg), probability of the track, the tracks passed between
    consecutive fixes without a fix on them (``passed[i]``: between fix i-1 and fix i), and
    the direction of travel (+1: s increasing, -1: decreasing)."""

    method: str
    stamps_ns: NDArray[np.int64]
    track_index: IntArray
    track: list[str]
    s: FloatArray
    xy: FloatArray
    lonlat: FloatArray
    probability: FloatArray
    passed: list[list[str]] = field(default_factory=list)
    direction: NDArray[np.int8] = field(default_factory=lambda: np.zeros(0, dtype=np.int8))

    def track_path(self) -> list[dict[str, Any]]:
        """Stretches on one track, in order: ``{"track", "first_stamp", "last_stamp"}`` (s)."""
        out: list[dict[str, Any]] = []
        t = self.stamps_ns.astype(np.float64) * 1e-9
        for i, tid in enumerate(self.track):
            if i > 0 and self.passed[i]:
                mid = 0.5 * (t[i - 1] + t[i])
                for p in self.passed[i]:
                    if not out or out[-1]["track"] != p:
                        out.append({"track": p, "first_stamp": mid, "last_stamp": mid})
            if out and out[-1]["track"] == tid:
                out[-1]["last_stamp"] = float(t[i])
            else:
                out.append({"track": tid, "first_stamp": float(t[i]), "last_stamp": float(t[i])})
        return out

    def sequence(self) -> list[str]:
        """The track ids of ``track_path()`` in order."""
        return [e["track"] for e in self.track_path()]


def track_path_json(trajectories: Mapping[str, NetworkTrajectory]) -> dict[str, Any]:
    """The contract's ``track_path.json`` document for the given methods."""
    return {"methods": {m: tr.track_path() for m, tr in trajectories.items()}}


class Lattice:
    """Cells, states and transitions of the HMM for one network and configuration."""

    def __init__(self, network: TrackNetwork, config: MatchConfig):
        self.network = network
        self.config = config
        h = config.cell_m
        cs, ck = [], []
        for k, t in enumerate(network.tracks):
            n = max(1, math.ceil(t.length / h))
            cs.append((np.arange(n) + 0.5) * t.length / n)
            ck.append(np.full(n, k))
        self.cell_s = np.concatenate(cs)
        self.cell_track = np.concatenate(ck).astype(np.intp)
        self.track_first = np.array([0, *np.cumsum([len(c) for c in cs])], dtype=np.intp)
        self.n_cells = len(self.cell_s)
        self.n_states = 2 * self.n_cells  # state = 2 * cell + (0: s increasing, 1: decreasing)
        self.routes: list[tuple[int, ...]] = [()]
        self._build_edges(config.v_max_mps * config.step_s + h)

    def _reach(
        self, k: int, s: float, d: int, budget: float
    ) -> list[tuple[int, int, float, tuple[int, ...]]]:
        """(cell, direction, distance, passed tracks) reachable moving from s on track k."""
        out: list[tuple[int, int, float, tuple[int, ...]]] = []
        stack: list[tuple[int, float, int, float, tuple[int, ...]]] = [(k, s, d, 0.0, ())]
        while stack:
            k, s, d, done, route = stack.pop()
            lo, hi = self.track_first[k], self.track_first[k + 1]
            cells = np.arange(lo, hi)
            ds = (self.cell_s[cells] - s) * d
            ok = (ds >= -1e-9) & (done + ds <= budget)
            for c, dist in zip(cells[ok], ds[ok], strict=True):
                out.append((int(c), d, done + float(dist), route))
            length = self.network.tracks[k].length
            to_end = (length - s) if d > 0 else s
            if done + to_end > budget:
                continue
            for u, f in self.network.successors(k, "last" if d > 0 else "first"):
                if len(route) > 8:
                    continue
                s_u = 0.0 if f == "first" else self.network.tracks[u].length
                stack.append((u, s_u, 1 if f == "first" else -1, done + to_end, (*route, k)))
        return out

    def _build_edges(self, budget: float) -> None:
        src, dst, route_id = [], [], []
        rid: dict[tuple[int, ...], int] = {(): 0}
        for c in range(self.n_cells):
            k = int(self.cell_track[c])
            for d, bit in ((1, 0), (-1, 1)):
                best: dict[int, tuple[float, tuple[int, ...]]] = {}
                for c2, d2, dist, route in self._reach(k, float(self.cell_s[c]), d, budget):
                    st = 2 * c2 + (0 if d2 > 0 else 1)
                    if st not in best or dist < best[st][0]:
                        best[st] = (dist, route[1:] if route else ())
                s0 = 2 * c + bit
                for st, (_, route) in best.items():
                    src.append(s0)
                    dst.append(st)
                    route_id.append(rid.setdefault(route, len(rid)))
                src.append(s0)
                dst.append(2 * c + (1 - bit))  # reverse in place
                route_id.append(-1)
        self.routes = [r for r, _ in sorted(rid.items(), key=lambda kv: kv[1])]
        src_a = np.asarray(src, dtype=np.intp)
        dst_a = np.asarray(dst, dtype=np.intp)
        rt = np.asarray(route_id, dtype=np.intp)
        n_move = np.bincount(src_a[rt >= 0], minlength=self.n_states).astype(float)
        logw = np.where(rt >= 0, -np.log(n_move[src_a]), self.config.reverse_log_prior)
        # normalise rows (a reversal takes its share from the moves)
        w = np.exp(logw)
        rowsum = np.bincount(src_a, weights=w, minlength=self.n_states)
        logw = logw - np.log(rowsum[src_a])
        order = np.lexsort((src_a, dst_a))
        self.src = src_a[order]
        self.dst = dst_a[order]
        self.route_id = rt[order]
        self.logw = logw[order]
        self.group_start = np.flatnonzero(np.r_[True, self.dst[1:] != self.dst[:-1]])
        if len(self.group_start) != self.n_states:
            raise RuntimeError("every state must be reachable from itself")
        counts = np.diff(np.r_[self.group_start, len(self.dst)])
        self.max_in = int(np.max(counts))
        # in-edges padded to max_in per target state (pad: source n_states, log weight -inf)
        slot = np.arange(len(self.dst)) - self.group_start[self.dst]
        self.in_src = np.full((self.n_states, self.max_in), self.n_states, dtype=np.intp)
        self.in_logw = np.full((self.n_states, self.max_in), -np.inf)
        self.in_src[self.dst, slot] = self.src
        self.in_logw[self.dst, slot] = self.logw
        self.T = sparse.csr_matrix(
            (np.exp(self.logw), (self.dst, self.src)), shape=(self.n_states, self.n_states)
        )

    def emissions(
        self, xy: FloatArray, sigma: FloatArray, valid: NDArray[np.bool_]
    ) -> tuple[FloatArray, dict[tuple[int, int], tuple[float, float]]]:
        """Log-likelihood (n_fix, n_cells) of each fix in each cell, and the projection
        (s, distance) of fix i onto every track k within ``near_radius`` (key (i, k))."""
        cfg = self.config
        h = cfg.cell_m
        eps, w = cfg.outlier_probability, cfg.outlier_scale_m

        def tail(r2: FloatArray | float) -> Any:
            return eps / (math.pi * w * (1.0 + np.asarray(r2) / (w * w)))

        floor = float(np.log(tail(cfg.near_radius_m**2)))
        ll = np.full((len(xy), self.n_cells), floor)
        cand = self.network.projector.within(xy, cfg.near_radius_m)
        proj = {}
        for i, k, s, d in zip(cand.point_index, cand.track, cand.s, cand.distance, strict=True):
            proj[(int(i), int(k))] = (float(s), float(d))
        sig = np.sqrt(sigma**2 + cfg.sigma_map_m**2)
        for i, k, s, d in zip(cand.point_index, cand.track, cand.s, cand.distance, strict=True):
            if not valid[i]:
                continue
            lo, hi = self.track_first[k], self.track_first[k + 1]
            along = np.maximum(np.abs(self.cell_s[lo:hi] - s) - 0.5 * h, 0.0)
            r2 = d * d + along * along
            g = (1 - eps) * np.exp(-0.5 * r2 / sig[i] ** 2) / (math.sqrt(2 * math.pi) * sig[i])
            ll[i, lo:hi] = np.maximum(np.log(g + tail(r2)), floor)
        ll[~valid] = 0.0
        return ll, proj


@dataclass(frozen=True)
class FilterEstimate:
    """The live filter's estimate after one fix: best track (id, index), s (m) on it, its
    probability, and the number of live hypotheses (tracks with probability >= 1e-3)."""

    track: str
    track_index: int
    s: float
    probability: float
    hypotheses: int


class NetworkFilter:
    """Causal (forward-algorithm) track filter over the lattice, one fix at a time: the
    ``filtered`` method of ``match_gnss``, for live use (``track_id``, /diagnostics)."""

    def __init__(
        self,
        network: TrackNetwork,
        *,
        config: MatchConfig | None = None,
        lattice: Lattice | None = None,
    ):
        self.network = network
        self.lattice = lattice or Lattice(network, config or MatchConfig())
        self.config = self.lattice.config
        self._cell_of = np.arange(self.lattice.n_states) // 2
        self.alpha = np.full(self.lattice.n_states, 1.0 / self.lattice.n_states)
        self._k: int | None = None
        self._last_ns: int | None = None

    def step(self, n_steps: int, ll_cells: FloatArray) -> tuple[int, FloatArray]:
        """Predict ``n_steps`` transitions, weight by the fix's log-likelihood per cell;
        returns (best state, probability per track)."""
        lat_ = self.lattice
        for _ in range(n_steps):
            self.alpha = lat_.T @ self.alpha
        e = ll_cells[self._cell_of]
        a = self.alpha * np.exp(e - e.max())
        self.alpha = a / a.sum()
        tp = np.bincount(
            lat_.cell_track[self._cell_of], weights=self.alpha, minlength=len(self.network.tracks)
        ).astype(np.float64)
        k = int(np.argmax(tp))
        if self._k is not None and tp[self._k] >= self.config.filtered_hold_probability:
            k = self._k  # hysteresis: no flicker between tracks of similar probability
        self._k = k
        lo, hi = 2 * lat_.track_first[k], 2 * lat_.track_first[k + 1]
        return int(lo) + int(np.argmax(self.alpha[lo:hi])), tp

    def update(
        self, t_ns: int, lat: float, lon: float, sigma_h: float, status: int
    ) -> FilterEstimate:
        """Take one fix (stamp ns, WGS84 deg, horizontal 1σ m, NavSatStatus status)."""
        if self._last_ns is not None and t_ns <= self._last_ns:
            raise ValueError(f"NetworkFilter.update: stamp {t_ns} not after {self._last_ns}")
        steps = (
            0
            if self._last_ns is None
            else int(_steps(np.array([self._last_ns, t_ns]), self.config.step_s)[1])
        )
        self._last_ns = t_ns
        xy = self.network.frame.from_lonlat([lon], [lat])
        valid = np.array([status >= 0 and bool(np.isfinite(xy).all())])
        ll, proj = self.lattice.emissions(xy, np.array([float(sigma_h)]), valid)
        state, tp = self.step(steps, ll[0])
        k = int(self.lattice.cell_track[state // 2])
        s = float(self.lattice.cell_s[state // 2])
        p = proj.get((0, k))
        if p is not None and valid[0] and abs(p[0] - s) <= self.config.cell_m:
            s = p[0]
        return FilterEstimate(
            self.network.tracks[k].id, k, s, float(tp[k]), int(np.sum(tp >= 1e-3))
        )


def _steps(t_ns: NDArray[np.int64], step_s: float) -> IntArray:
    """Number of transition steps before each fix (0 for the first)."""
    dt = np.diff(t_ns.astype(np.float64)) * 1e-9
    n = np.maximum(1, np.ceil(dt / step_s - 1e-3)).astype(np.intp)
    return np.r_[0, n]


def match_gnss(
    network: TrackNetwork,
    t_ns: ArrayLike,
    lat: ArrayLike,
    lon: ArrayLike,
    sigma_h: ArrayLike,
    status: ArrayLike,
    *,
    config: MatchConfig | None = None,
    lattice: Lattice | None = None,
) -> dict[str, NetworkTrajectory]:
    """Track path of a GNSS log on ``network``: {"filtered": ..., "smoothed": ...}.

    ``t_ns`` (N,) increasing stamps (ns), ``lat``/``lon`` WGS84 degrees, ``sigma_h`` (N,)
    horizontal 1σ (m), ``status`` NavSatStatus (fixes with status < 0 carry no position).
    """
    cfg = config or MatchConfig()
    lat_ = lattice or Lattice(network, cfg)
    t = np.asarray(t_ns, dtype=np.int64)
    if t.ndim != 1 or len(t) == 0 or np.any(np.diff(t) <= 0):
        raise ValueError("match_gnss: expected >= 1 strictly increasing stamps")
    xy = network.frame.from_lonlat(lon, lat)
    sig = np.asarray(sigma_h, dtype=float)
    valid = (np.asarray(status) >= 0) & np.isfinite(xy).all(axis=1) & np.isfinite(sig)
    ll, proj = lat_.emissions(xy, sig, valid)
    steps = _steps(t, cfg.step_s)
    cell_of = np.arange(lat_.n_states) // 2
    n = len(t)

    # forward (filtered): the live filter's recursion
    track_prob = np.zeros((n, len(network.tracks)))
    f_state = np.zeros(n, dtype=np.intp)
    forward = NetworkFilter(network, lattice=lat_)
    for i in range(n):
        f_state[i], track_prob[i] = forward.step(int(steps[i]), ll[i])

    # Viterbi (smoothed); back-pointers as the slot of the best in-edge of each state
    dtype = np.uint8 if lat_.max_in < 256 else np.uint16
    back: list[NDArray[Any]] = []
    delta = np.append(ll[0, cell_of] - math.log(lat_.n_states), -np.inf)  # + pad state
    rows = np.arange(lat_.n_states)
    for i in range(1, n):
        for j in range(steps[i]):
            vals = delta[lat_.in_src] + lat_.in_logw
            b = np.argmax(vals, axis=1)
            back.append(b.astype(dtype))
            delta[:-1] = vals[rows, b] + (ll[i, cell_of] if j == steps[i] - 1 else 0.0)
        delta[:-1] -= delta[:-1].max()
    gs = lat_.group_start
    state = int(np.argmax(delta[:-1]))
    sub_states = [state]
    sub_routes: list[int] = []
    for bk in reversed(back):
        e = gs[state] + int(bk[state])
        sub_routes.append(int(lat_.route_id[e]))
        state = int(lat_.src[e])
        sub_states.append(state)
    sub_states.reverse()
    sub_routes.reverse()
    fix_sub = np.cumsum(steps)  # substep index of every fix
    s_state = np.array([sub_states[j] for j in fix_sub], dtype=np.intp)

    def passed_between(i: int) -> list[int]:
        """Tracks strictly between the tracks of fix i-1 and fix i on the Viterbi path."""
        seq = [int(lat_.cell_track[sub_states[fix_sub[i - 1]] // 2])]
        for j in range(fix_sub[i - 1], fix_sub[i]):
            r = sub_routes[j]
            if r > 0:
                seq.extend(lat_.routes[r])
            seq.append(int(lat_.cell_track[sub_states[j + 1] // 2]))
        dedup = [k for idx, k in enumerate(seq) if idx == 0 or k != seq[idx - 1]]
        return dedup[1:-1]

    def build(
        method: str, states: IntArray, passed: list[list[int]], prob: FloatArray
    ) -> NetworkTrajectory:
        trk = lat_.cell_track[states // 2]
        s = lat_.cell_s[states // 2].copy()
        for i in range(n):
            p = proj.get((i, int(trk[i])))
            if p is not None and valid[i] and abs(p[0] - s[i]) <= cfg.cell_m:
                s[i] = p[0]
        pts = np.array([network.tracks[k].point(v) for k, v in zip(trk, s, strict=True)])
        return NetworkTrajectory(
            method,
            t.copy(),
            trk.astype(np.intp),
            [network.tracks[k].id for k in trk],
            s,
            pts,
            network.frame.to_lonlat(pts),
            prob,
            [[network.tracks[k].id for k in p] for p in passed],
            np.where(states % 2 == 0, 1, -1).astype(np.int8),
        )

    f_trk = lat_.cell_track[f_state // 2]
    f_passed: list[list[int]] = [[]]
    for i in range(1, n):
        a, b = int(f_trk[i - 1]), int(f_trk[i])
        f_passed.append((network.route(a, b) or []) if a != b else [])
    s_passed: list[list[int]] = [[]] + [passed_between(i) for i in range(1, n)]
    s_trk = lat_.cell_track[s_state // 2]
    rows = np.arange(n)
    return {
        "filtered": build("filtered", f_state, f_passed, track_prob[rows, f_trk]),
        "smoothed": build("smoothed", s_state, s_passed, track_prob[rows, s_trk]),
    }


def trajectory_ecef(
    network: TrackNetwork, traj: NetworkTrajectory, *, baseline_m: float = 1.0
) -> tuple[FloatArray, FloatArray]:
    """ECEF positions (N, 3) m of a trajectory (``network.ecef``: height 0 on 2-D networks)
    and unit ECEF heading vectors (N, 3) in the direction of travel (central difference of
    the track's positions ``baseline_m`` either side, clamped to the track)."""
    pos = np.zeros((len(traj.s), 3))
    head = np.zeros((len(traj.s), 3))
    for k in np.unique(traj.track_index):
        sel = np.flatnonzero(traj.track_index == k)
        length = network.tracks[k].length
        s = traj.s[sel]
        pos[sel] = network.ecef(int(k), s)
        lo = np.clip(s - baseline_m, 0.0, length)
        hi = np.clip(s + baseline_m, 0.0, length)
        d = network.ecef(int(k), hi) - network.ecef(int(k), lo)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        head[sel] = d * traj.direction[sel, None]
    return pos, head


def distance_to_track(
    network: TrackNetwork, traj: NetworkTrajectory, lat: ArrayLike, lon: ArrayLike
) -> FloatArray:
    """Horizontal distance (m) of every fix to the centreline of the track chosen for it."""
    xy = network.frame.from_lonlat(lon, lat)
    out = np.empty(len(xy))
    pr = network.projector
    for k in np.unique(traj.track_index):
        sel = np.flatnonzero(traj.track_index == k)
        pieces = np.flatnonzero(pr.piece_track == k)
        best = np.full(len(sel), np.inf)
        for chunk in np.array_split(pieces, max(1, len(pieces) // 2000)):
            d, _, _ = pr._onto(xy[sel][:, None, :], np.broadcast_to(chunk, (len(sel), len(chunk))))
            best = np.minimum(best, d.min(axis=1))
        out[sel] = best
    return out
