"""Simulated networks and GNSS runs on them (ground truth for the matcher).

``demo_network_geojson()`` writes, in the GeoJSON network format, a double-track line with
a crossover, a station with a siding, and a junction; every switch is tracks sharing an
end, with explicit connections so that a train cannot pass between the two legs of a
switch. ``simulate_gnss(network, route, ...)`` drives a route (track, direction) legs at
constant speed and returns fixes (noise, optional 200 m jumps, an optional tunnel of
drifting inertial-only fixes) with the true track at every fix.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rail_localization.network.model import PlaneFrame, TrackNetwork

DATUM = (50.9, 4.48)  # lat, lon (deg) of the generated layout's plane origin
TRACK_SPACING = 4.0  # m between the two tracks of the double-track line

# id -> plane vertices (m, x east, y north)
_LAYOUT: dict[str, list[tuple[float, float]]] = {
    "up_1": [(0, 0), (200, 0), (400, 0)],
    "up_2": [(400, 0), (600, 0), (800, 0)],
    "up_3": [(800, 0), (900, 0), (1000, 0)],
    "up_4": [(1000, 0), (1250, 0), (1500, 0)],
    "up_5": [(1500, 0), (1750, 0), (2000, 0)],
    "down_1": [(0, 4), (225, 4), (450, 4)],
    "down_2": [(450, 4), (1200, 4), (2000, 4)],
    "crossover": [(400, 0), (425, 2), (450, 4)],
    "siding": [(800, 0), (830, -5), (900, -5), (970, -5), (1000, 0)],
    "branch": [(1500, 0), (1600, -10), (1800, -45), (2000, -80)],
}
# (a, a_end, b, b_end): navigable both ways
_JOINTS = [
    ("up_1", "last", "up_2", "first"),
    ("up_1", "last", "crossover", "first"),
    ("crossover", "last", "down_2", "first"),
    ("down_1", "last", "down_2", "first"),
    ("up_2", "last", "up_3", "first"),
    ("up_2", "last", "siding", "first"),
    ("up_3", "last", "up_4", "first"),
    ("siding", "last", "up_4", "first"),
    ("up_4", "last", "up_5", "first"),
    ("up_4", "last", "branch", "first"),
]


def demo_network_geojson() -> dict[str, Any]:
    """The generated layout as a GeoJSON network document (WGS84 lon/lat)."""
    frame = PlaneFrame(*DATUM)
    feats: list[dict[str, Any]] = []
    ends: dict[tuple[str, str], NDArray[np.float64]] = {}
    for tid, pts in _LAYOUT.items():
        ll = frame.to_lonlat(np.array(pts, dtype=float))
        ends[(tid, "first")], ends[(tid, "last")] = ll[0], ll[-1]
        feats.append(
            {
                "type": "Feature",
                "properties": {"id": tid},
                "geometry": {"type": "LineString", "coordinates": ll.tolist()},
            }
        )
    for i, (a, ae, b, be) in enumerate(_JOINTS):
        feats.append(
            {
                "type": "Feature",
                "properties": {
                    "id": f"joint_{i}",
                    "type": "netrelation",
                    "netelementA": a,
                    "netelementB": b,
                    "positionOnA": 0 if ae == "first" else 1,
                    "positionOnB": 0 if be == "first" else 1,
                    "navigability": "both",
                },
                "geometry": {"type": "Point", "coordinates": ends[(a, ae)].tolist()},
            }
        )
    return {"type": "FeatureCollection", "features": feats}


@dataclass(frozen=True)
class SimulatedGnss:
    """Fixes of a simulated run with the truth: stamps (ns), lat/lon (deg), σ_h (m),
    NavSatStatus status, true track id and s (m) and plane point (m) per fix."""

    stamp_ns: NDArray[np.int64]
    latitude: NDArray[np.float64]
    longitude: NDArray[np.float64]
    sigma_h: NDArray[np.float64]
    status: NDArray[np.int8]
    track: list[str]
    s: NDArray[np.float64]
    xy: NDArray[np.float64]

    def truth_path(self) -> list[dict[str, Any]]:
        """The true ``track_path.json`` entries (stamps in s); a track passed between two
        fixes gets a zero-length stretch half-way."""
        out: list[dict[str, Any]] = []
        t = self.stamp_ns.astype(np.float64) * 1e-9
        for i, tid in enumerate(self.track):
            if out and out[-1]["track"] == tid:
                out[-1]["last_stamp"] = float(t[i])
            else:
                out.append({"track": tid, "first_stamp": float(t[i]), "last_stamp": float(t[i])})
        return out


def simulate_gnss(
    network: TrackNetwork,
    route: Sequence[tuple[str, int]],
    *,
    speed_mps: float = 20.0,
    rate_hz: float = 2.5,
    sigma_m: float = 0.5,
    jump_fraction: float = 0.0,
    jump_m: float = 200.0,
    tunnel: tuple[float, float] | None = None,
    tunnel_drift_mps: float = 0.3,
    seed: int = 0,
) -> SimulatedGnss:
    """Drive ``route`` ((track id, +1 | -1) legs, joined end to end) at ``speed_mps``.

    Fixes every 1/rate_hz s with Gaussian noise ``sigma_m`` (status 2, σ_h = sigma_m); a
    share ``jump_fraction`` jumps ``jump_m`` sideways (still labelled RTK); inside ``tunnel``
    = (start, end) run distance (m) fixes are inertial-only: status 0, σ_h 10 m, with a
    random-walk drift of ``tunnel_drift_mps``.
    """
    rng = np.random.default_rng(seed)
    step = speed_mps / rate_hz
    xs, ss, ts, run_d = [], [], [], []
    carry, done = 0.0, 0.0
    for tid, d in route:
        t = network.track(tid)
        s = np.arange(carry, t.length, step)
        carry = (s[-1] + step - t.length) if len(s) else carry - t.length
        sv = s if d > 0 else t.length - s
        xs.append(t.point(sv).reshape(-1, 2))
        ss.append(sv)
        ts += [tid] * len(sv)
        run_d.append(done + s)
        done += t.length
    xy = np.vstack(xs)
    dist = np.concatenate(run_d)
    n = len(xy)
    noisy = xy + rng.normal(scale=sigma_m, size=(n, 2))
    sigma = np.full(n, sigma_m)
    status = np.full(n, 2, dtype=np.int8)
    if jump_fraction > 0:
        j = rng.choice(n, size=int(jump_fraction * n), replace=False)
        ang = rng.uniform(0, 2 * np.pi, len(j))
        noisy[j] += jump_m * np.column_stack([np.cos(ang), np.sin(ang)])
    if tunnel is not None:
        inside = (dist >= tunnel[0]) & (dist <= tunnel[1])
        drift = np.cumsum(rng.normal(scale=tunnel_drift_mps / rate_hz, size=(n, 2)), axis=0)
        idx = np.flatnonzero(inside)
        if idx.size:
            noisy[idx] = xy[idx] + drift[idx] - drift[idx[0]]
            sigma[idx] = 10.0
            status[idx] = 0
    ll = network.frame.to_lonlat(noisy)
    stamps = (np.arange(n) * (1e9 / rate_hz)).astype(np.int64)
    return SimulatedGnss(stamps, ll[:, 1], ll[:, 0], sigma, status, ts, np.concatenate(ss), xy)
