"""Track networks: tracks, connections with navigability, validation, the planar frame.

A network is a set of tracks joined at their ends. Every track carries a planar polyline of
its centreline in the network's plane (a transverse Mercator projection of WGS84 centred on
the network, x east, y north, metres: horizontal only, altitude ignored) with the track
distance ``s`` (m) at every vertex, 0 at the track's first point. For GeoJSON tracks ``s`` is
the length along that polyline; for two-rail YAML tracks it is the left-rail arc length of
the 3-D ``TrackModel`` (``track.model``), as in a single-track file.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pyproj
from numpy.typing import ArrayLike, NDArray

from rail_localization.errors import TrackFileError
from rail_localization.geodesy import ECEF_CRS, LLA_CRS, lla_to_ecef

if TYPE_CHECKING:
    from rail_localization.network.projection import NetworkProjector
    from rail_localization.track import Landmark, TrackModel

FloatArray = NDArray[np.float64]

ENDS = ("first", "last")
NAVIGABILITY = ("both", "AB", "BA", "none")
JOIN_TOLERANCE = 0.01  # m: track ends this close are joined when no connections are given
END_TOLERANCE = 1.0  # m: a connection's two track ends must lie this close (horizontally)


class NetworkError(TrackFileError):
    """A network file is malformed: unknown or duplicate ids, a connection to a track end that
    is not there, a dangling connection. The message names file, key and index."""


class PlaneFrame:
    """The network's plane: transverse Mercator of WGS84 at (lat0, lon0), x east, y north (m)."""

    def __init__(self, lat0: float, lon0: float):
        self.lat0 = float(lat0)
        self.lon0 = float(lon0)
        tm = pyproj.CRS.from_proj4(
            f"+proj=tmerc +lat_0={self.lat0!r} +lon_0={self.lon0!r} +k=1 +x_0=0 +y_0=0"
            " +ellps=WGS84 +units=m +no_defs"
        )
        self._fwd = pyproj.Transformer.from_crs("EPSG:4326", tm, always_xy=True)
        self._inv = pyproj.Transformer.from_crs(tm, "EPSG:4326", always_xy=True)
        self._from_ecef = pyproj.Transformer.from_crs(ECEF_CRS, LLA_CRS, always_xy=True)

    def from_lonlat(self, lon: ArrayLike, lat: ArrayLike) -> FloatArray:
        """WGS84 lon/lat (deg) → plane (N, 2) m."""
        x, y = self._fwd.transform(np.asarray(lon, float).ravel(), np.asarray(lat, float).ravel())
        return np.column_stack([x, y]).astype(float)

    def to_lonlat(self, xy: ArrayLike) -> FloatArray:
        """Plane (N, 2) m → WGS84 (N, 2) [lon, lat] deg."""
        p = np.atleast_2d(np.asarray(xy, dtype=float))
        lon, lat = self._inv.transform(p[:, 0], p[:, 1])
        return np.column_stack([lon, lat]).astype(float)

    def from_ecef(self, xyz: ArrayLike) -> FloatArray:
        """ECEF (N, 3) m → plane (N, 2) m (the ellipsoidal height is dropped)."""
        p = np.atleast_2d(np.asarray(xyz, dtype=float))
        lon, lat, _ = self._from_ecef.transform(p[:, 0], p[:, 1], p[:, 2])
        return self.from_lonlat(lon, lat)


@dataclass(frozen=True)
class Connection:
    """Track ``a``'s end ``a_end`` joined to track ``b``'s end ``b_end`` ("first" | "last").

    ``navigability``: ``both``; ``AB`` = only from a into b; ``BA`` = only from b into a;
    ``none`` = the ends touch but no train passes (e.g. a diamond crossing).
    """

    a: str
    a_end: str
    b: str
    b_end: str
    navigability: str = "both"
    id: str = ""

    def allows(self, from_track: str, from_end: str) -> bool:
        """Whether a train leaving ``from_track`` through ``from_end`` may pass this joint."""
        if (from_track, from_end) == (self.a, self.a_end):
            return self.navigability in ("both", "AB")
        if (from_track, from_end) == (self.b, self.b_end):
            return self.navigability in ("both", "BA")
        return False


@dataclass
class NetworkTrack:
    """One track: planar centreline polyline ``xy`` (N, 2) m with track distance ``s`` (N,) m."""

    id: str
    xy: FloatArray
    s: FloatArray
    model: TrackModel | None = None  # 3-D two-rail model (YAML tracks); None for 2-D tracks

    @property
    def length(self) -> float:
        """Track length (m): left-rail length for 3-D tracks, polyline length for 2-D."""
        return float(self.s[-1])

    def point(self, s: ArrayLike) -> FloatArray:
        """Plane point(s) (m) at track distance(s) s (m), clamped to [0, length]: (2,) | (N, 2)."""
        a = np.asarray(s, dtype=float)
        out = np.column_stack(
            [
                np.interp(a.ravel(), self.s, self.xy[:, 0]),
                np.interp(a.ravel(), self.s, self.xy[:, 1]),
            ]
        )
        return out[0] if a.ndim == 0 else out

    def end_point(self, end: str) -> FloatArray:
        """Plane point (2,) m of the track's ``first`` or ``last`` end."""
        return self.xy[0] if end == "first" else self.xy[-1]


def polyline_track(track_id: str, xy: ArrayLike, *, source: str, key: str) -> NetworkTrack:
    """A 2-D track from plane vertices (N, 2) m, N >= 2; repeated vertices are dropped."""
    p = np.asarray(xy, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 2 or not np.all(np.isfinite(p)):
        raise NetworkError(f"{source}: {key}: expected >= 2 finite [x, y] points, got {p.shape}")
    d = np.hypot(*np.diff(p, axis=0).T)
    keep = np.r_[True, d > 1e-6]
    p, d = p[keep], d[d > 1e-6]
    if p.shape[0] < 2:
        raise NetworkError(f"{source}: {key}: track '{track_id}' has zero length")
    return NetworkTrack(track_id, p, np.r_[0.0, np.cumsum(d)])


@dataclass
class TrackNetwork:
    """Tracks, connections and landmarks of a network, in the plane ``frame``."""

    tracks: list[NetworkTrack]
    connections: list[Connection]
    frame: PlaneFrame
    landmarks: tuple[Landmark, ...] = ()
    source: str = "<memory>"
    is_3d: bool = False  # True: YAML tracks with 3-D rails (``track.model``)
    _index: dict[str, int] = field(default_factory=dict, repr=False)
    _succ: dict[tuple[int, str], list[tuple[int, str]]] = field(default_factory=dict, repr=False)
    _projector: NetworkProjector | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self._index = {t.id: i for i, t in enumerate(self.tracks)}
        self._succ = {}
        for c in self.connections:
            for (t, e), (u, f) in (
                ((c.a, c.a_end), (c.b, c.b_end)),
                ((c.b, c.b_end), (c.a, c.a_end)),
            ):
                if c.allows(t, e):
                    self._succ.setdefault((self._index[t], e), []).append((self._index[u], f))

    @property
    def ids(self) -> list[str]:
        """Track ids in file order."""
        return [t.id for t in self.tracks]

    def index(self, track_id: str) -> int:
        """Position of ``track_id`` in ``tracks``; NetworkError if unknown."""
        try:
            return self._index[track_id]
        except KeyError:
            raise NetworkError(f"{self.source}: unknown track id {track_id!r}") from None

    def track(self, track_id: str) -> NetworkTrack:
        """The track with id ``track_id``."""
        return self.tracks[self.index(track_id)]

    def successors(self, track: int, end: str) -> list[tuple[int, str]]:
        """(track index, entry end) a train may move into when it leaves ``track`` through
        ``end`` ("first" moving towards s = 0, "last" towards s = length)."""
        return self._succ.get((track, end), [])

    @property
    def projector(self) -> NetworkProjector:
        """The (lazily built) nearest-track projector over all tracks."""
        if self._projector is None:
            from rail_localization.network.projection import NetworkProjector

            self._projector = NetworkProjector(self.tracks)
        return self._projector

    def lonlat(self, track: str | int, s: ArrayLike) -> FloatArray:
        """WGS84 [lon, lat] deg of centreline point(s) at track distance(s) s (m)."""
        k = self.index(track) if isinstance(track, str) else track
        return self.frame.to_lonlat(self.tracks[k].point(s))

    def ecef(self, track: str | int, s: ArrayLike) -> FloatArray:
        """ECEF (N, 3) m at s: the left rail of 3-D tracks; the centreline at ellipsoidal
        height 0 for 2-D (GeoJSON) tracks, which carry no heights."""
        k = self.index(track) if isinstance(track, str) else track
        model = self.tracks[k].model
        a = np.atleast_1d(np.asarray(s, dtype=float))
        if model is not None:
            return np.atleast_2d(model.position(np.clip(a, 0.0, model.length)))
        ll = self.frame.to_lonlat(self.tracks[k].point(a))
        return np.atleast_2d(lla_to_ecef(ll[:, 1], ll[:, 0], np.zeros(len(ll))))

    def route(self, a: int, b: int, max_tracks: int = 6) -> list[int] | None:
        """Fewest intermediate tracks from ``a`` to ``b`` (either direction of travel), as the
        list of track indices strictly between them; None when b is not reachable."""
        if a == b:
            return []
        start = [(a, "first"), (a, "last")]
        prev: dict[tuple[int, str], tuple[int, str] | None] = {n: None for n in start}
        frontier = start
        for _ in range(max_tracks + 1):
            nxt: list[tuple[int, str]] = []
            for node in frontier:
                for u, f in self.successors(*node):
                    out = (u, "last" if f == "first" else "first")
                    if out in prev:
                        continue
                    prev[out] = node
                    if u == b:
                        path = []
                        cur: tuple[int, str] | None = node
                        while cur is not None and cur[0] != a:
                            path.append(cur[0])
                            cur = prev[cur]
                        return path[::-1]
                    nxt.append(out)
            frontier = nxt
        return None


def check_ids(ids: Sequence[str], source: str, key: str = "tracks") -> None:
    """NetworkError on an empty, non-string or duplicate id (names both indices)."""
    seen: dict[str, int] = {}
    for i, tid in enumerate(ids):
        if not isinstance(tid, str) or not tid:
            raise NetworkError(f"{source}: {key}[{i}].id: expected a non-empty string, got {tid!r}")
        if tid in seen:
            raise NetworkError(
                f"{source}: {key}[{i}].id: duplicate id {tid!r} (also {key}[{seen[tid]}])"
            )
        seen[tid] = i


def check_connections(
    tracks: Sequence[NetworkTrack],
    connections: Sequence[Connection],
    source: str,
    *,
    key: str = "connections",
    tolerance: float = END_TOLERANCE,
) -> None:
    """NetworkError on a connection with an unknown track id, a bad end or navigability, a
    dangling connection (a track joined to itself at the same end), or one whose two track
    ends are more than ``tolerance`` (m, horizontally) apart."""
    by_id = {t.id: t for t in tracks}
    for i, c in enumerate(connections):
        where = f"{source}: {key}[{i}]" + (f" ({c.id})" if c.id else "")
        for side, tid, end in (("a", c.a, c.a_end), ("b", c.b, c.b_end)):
            if tid not in by_id:
                raise NetworkError(f"{where}.{side}: unknown track id {tid!r}")
            if end not in ENDS:
                raise NetworkError(f"{where}.{side}_end: expected 'first' or 'last', got {end!r}")
        if c.navigability not in NAVIGABILITY:
            raise NetworkError(
                f"{where}.navigability: expected one of {', '.join(NAVIGABILITY)},"
                f" got {c.navigability!r}"
            )
        if (c.a, c.a_end) == (c.b, c.b_end):
            raise NetworkError(
                f"{where}: dangling connection: track {c.a!r} end {c.a_end!r} joined to itself"
            )
        gap = float(np.hypot(*(by_id[c.a].end_point(c.a_end) - by_id[c.b].end_point(c.b_end))))
        if gap > tolerance:
            raise NetworkError(
                f"{where}: track {c.a!r} has no end {c.a_end!r} at track {c.b!r}'s end"
                f" {c.b_end!r}: the two ends are {gap:.2f} m apart (expected <= {tolerance} m)"
            )


def join_ends(
    tracks: Sequence[NetworkTrack], tolerance: float = JOIN_TOLERANCE
) -> list[Connection]:
    """Connections (navigability both) between every pair of track ends within ``tolerance``
    (m, horizontally). Three ends at one point are joined pairwise: give explicit
    connections to forbid a move between the two legs of a switch."""
    from scipy.spatial import cKDTree

    ends = [(t.id, e, t.end_point(e)) for t in tracks for e in ENDS]
    pts = np.array([p for _, _, p in ends])
    pairs = sorted(cKDTree(pts).query_pairs(tolerance))
    out = []
    for i, j in pairs:
        if ends[i][0] == ends[j][0]:
            continue  # a track's own two ends (a loop) are not joined implicitly
        out.append(Connection(ends[i][0], ends[i][1], ends[j][0], ends[j][1], "both"))
    return out


def frame_for(lonlat: Iterable[FloatArray]) -> PlaneFrame:
    """A plane frame centred on the mean of the given [lon, lat] arrays (deg)."""
    allp = np.vstack([np.atleast_2d(p) for p in lonlat])
    lon0 = float(np.mean(allp[:, 0]))
    lat0 = float(np.mean(allp[:, 1]))
    if not (math.isfinite(lon0) and math.isfinite(lat0)):
        raise NetworkError("network: non-finite coordinates")
    return PlaneFrame(lat0, lon0)
