"""Simulated 3-D two-rail track networks: a double-track line with a crossover, a station
with a siding, a junction (ROS-free).

Every track is a stretch ``[u0, u1]`` of an analytic ``Alignment`` (straights, clothoids,
circular arcs: the single-track simulator's geometry), and every alignment of a network
starts at the same origin with the same azimuth, so all share one local ENU frame. Tracks
that meet are stretches of alignments that are identical up to the joint (same elements
from the origin), so their rails meet exactly (to rounding) and with the same tangent. A
switch is two tracks sharing an end (no turnout geometry: network/turnout.py's job); the
connections are explicit, so a train cannot pass between the two legs of a switch.

``survey_network`` writes the surveyed network in the YAML network format of
../shared/INTERFACE.md "Track networks": both rails of every track surveyed every
``survey_spacing`` m with the single-track simulator's survey noise models; the
cross-section at a joint is surveyed once and shared by every track meeting there, so the
file's rails are continuous at the joints too. Landmarks stand along the whole network.

``GeneratedNetwork`` takes any list of tracks with the ``TrueTrack`` methods (``TrackPiece``
is one), so other true track geometries (turnouts) can be plugged in.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import brentq

from rail_localization.alignment import (
    DEFAULT_ORIGIN,
    Alignment,
    Arc,
    Clothoid,
    Element,
    Straight,
)
from rail_localization.geodesy import ecef_to_lla, geodetic_up
from rail_localization.network.model import Connection
from rail_localization.simulation import SURVEY_MODELS, SimulationError
from rail_localization.track.constants import GAUGE_TOLERANCE

FloatArray = NDArray[np.float64]

KINDS = ("double_track", "station", "junction")
CRS_CHOICES = ("EPSG:4978", "EPSG:4979")
TRACK_SPACING = 4.0  # m between the centrelines of parallel tracks
SWITCH_RADIUS = 300.0  # m, the arcs of crossovers, sidings and the diverging leg
TRANSITION = 10.0  # m, the clothoids around them


class TrueTrack(Protocol):
    """What the survey and the route chain read of a true track (``TrackPiece`` is one; a
    turnout's legs can be another): local centreline parameter ``v`` in [0, ulen] (m), the
    first point at 0, ECEF metres."""

    @property
    def id(self) -> str: ...
    @property
    def ulen(self) -> float: ...
    @property
    def length(self) -> float: ...
    @property
    def landmark_side(self) -> int | None: ...
    def rails_ecef(self, v: ArrayLike) -> tuple[FloatArray, FloatArray]: ...
    def centreline_ecef(self, v: ArrayLike) -> FloatArray: ...
    def normal_ecef(self, v: ArrayLike) -> FloatArray: ...
    def s_left(self, v: ArrayLike) -> FloatArray: ...
    def u_of_s_left(self, s: ArrayLike) -> FloatArray: ...
    def joints(self) -> FloatArray: ...


@dataclass(frozen=True)
class TrackPiece:
    """A true track: the stretch ``[u0, u1]`` (centreline m) of ``line``; its first point at
    ``u0``, its left rail the line's left rail. ``v`` = ``u - u0`` is the local parameter.
    ``landmark_side``: +1 targets left of the track, -1 right, 0 alternately, None none."""

    id: str
    line: Alignment
    u0: float
    u1: float
    landmark_side: int | None = 0

    @property
    def ulen(self) -> float:
        """Centreline length (m)."""
        return self.u1 - self.u0

    @property
    def length(self) -> float:
        """Left-rail length (m): the track distance ``s`` of its last point."""
        return float(self.s_left(np.array([self.ulen]))[0])

    def _u(self, v: ArrayLike) -> FloatArray:
        return self.u0 + np.atleast_1d(np.asarray(v, dtype=float))

    def rails_ecef(self, v: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """True left and right rail points (N, 3) ECEF m at local ``v``."""
        return self.line.rails_ecef(self._u(v))

    def centreline_ecef(self, v: ArrayLike) -> FloatArray:
        """True centreline points (N, 3) ECEF m at local ``v``."""
        return self.line.enu_to_ecef(self.line.centerline_enu(self._u(v)))

    def normal_ecef(self, v: ArrayLike) -> FloatArray:
        """Horizontal unit normals (N, 3) ECEF pointing left of the track at local ``v``."""
        th = self.line.heading(self._u(v))
        n = np.column_stack([-np.sin(th), np.cos(th), np.zeros(len(th))])
        return n @ self.line.enu_to_ecef_rotation.T

    def s_left(self, v: ArrayLike) -> FloatArray:
        """Track distance (left-rail arc length from the first point, m) at local ``v``."""
        return self.line.s_left(self._u(v)) - self.line.s_left(np.array([self.u0]))[0]

    def u_of_s_left(self, s: ArrayLike) -> FloatArray:
        """Local ``v`` at track distance ``s`` (m)."""
        s0 = self.line.s_left(np.array([self.u0]))[0]
        return self.line.u_of_s_left(np.atleast_1d(np.asarray(s, dtype=float)) + s0) - self.u0

    def joints(self) -> FloatArray:
        """Local ``v`` of the element joints strictly inside the track."""
        ends = np.cumsum([e.length for e in self.line.elements]) - self.u0
        return ends[(ends > 1e-9) & (ends < self.ulen - 1e-9)]


@dataclass
class GeneratedNetwork:
    """A generated network: true tracks, explicit connections, a default route."""

    kind: str
    tracks: Sequence[TrueTrack]
    connections: list[Connection]
    default_route: list[tuple[str, int]]
    gauge: float
    info: dict[str, float] = field(default_factory=dict)

    def track(self, track_id: str) -> TrueTrack:
        """The track with id ``track_id``; SimulationError naming the known ids if unknown."""
        for t in self.tracks:
            if t.id == track_id:
                return t
        raise SimulationError(
            f"route: unknown track id {track_id!r} in the {self.kind} network "
            f"(expected one of {', '.join(t.id for t in self.tracks)})"
        )


# ---------------------------------------------------------------- geometry


def _shift_elements(lc: float, la: float, radius: float, side: float) -> list[Element]:
    """A reverse curve (clothoid, arc, clothoid twice, mirrored) shifting the line sideways
    (``side`` +1 left, -1 right) and ending on the initial heading."""
    k = side / radius
    return [
        Clothoid(lc, 0.0, k),
        Arc(la, side * radius),
        Clothoid(lc, k, 0.0),
        Clothoid(lc, 0.0, -k),
        Arc(la, -side * radius),
        Clothoid(lc, -k, 0.0),
    ]


def shift_curve(
    shift: float, *, radius: float = SWITCH_RADIUS, transition: float = TRANSITION
) -> list[Element]:
    """Elements of a reverse curve shifting the line ``shift`` m (> 0 left, < 0 right)
    sideways and back to its heading: the arc length is solved for the exact shift."""
    side = math.copysign(1.0, shift)

    def lateral(la: float) -> float:
        a = Alignment(_shift_elements(transition, la, radius, side), azimuth_deg=90.0)
        return float(abs(a.centerline_enu(np.array([a.length]))[0, 1])) - abs(shift)

    if not (lateral(1e-3) < 0.0 < lateral(0.5 * math.pi * radius)):
        raise SimulationError(
            f"track spacing {abs(shift)} m: too small or too large for a crossover"
        )
    la = float(brentq(lateral, 1e-3, 0.5 * math.pi * radius, xtol=1e-13))
    return _shift_elements(transition, la, radius, side)


def _line(
    elements: Sequence[Element], gauge: float, origin: tuple[float, float, float], azimuth: float
) -> Alignment:
    return Alignment(list(elements), gauge=gauge, origin=origin, azimuth_deg=azimuth)


def _length(elements: Sequence[Element]) -> float:
    return float(sum(e.length for e in elements))


def double_track(
    *,
    length: float = 500.0,
    crossover_at: float = 200.0,
    spacing: float = TRACK_SPACING,
    gauge: float = 1.5,
    origin: tuple[float, float, float] = DEFAULT_ORIGIN,
    azimuth_deg: float = 30.0,
) -> GeneratedNetwork:
    """Two parallel tracks ``spacing`` m apart (``down`` left of ``up``) joined by a
    crossover leaving ``up`` at ``crossover_at`` m: up_1, up_2, down_1, down_2, crossover."""
    s_curve = shift_curve(spacing)
    ls = _length(s_curve)
    if not (crossover_at >= 50.0 and crossover_at + ls + 50.0 <= length):
        raise SimulationError(
            f"crossover_at {crossover_at} m: needs >= 50 m of line before it and after its "
            f"{ls:.1f} m reverse curve (line length {length} m)"
        )
    up = _line([Straight(length)], gauge, origin, azimuth_deg)
    # ``down`` leaves the common origin by the same reverse curve, its tracks start after it
    down = _line([*s_curve, Straight(length)], gauge, origin, azimuth_deg)
    xover = _line([Straight(crossover_at), *s_curve, Straight(length)], gauge, origin, azimuth_deg)
    join = crossover_at + ls  # on ``down`` and on ``crossover``: the same point
    along = float(_line(s_curve, gauge, origin, 90.0).centerline_enu(np.array([ls]))[0, 0])
    end = length + ls - along  # down_2 ends abeam of up_2's end
    tracks = [
        TrackPiece("up_1", up, 0.0, crossover_at, -1),
        TrackPiece("up_2", up, crossover_at, length, -1),
        TrackPiece("down_1", down, ls, join, +1),
        TrackPiece("down_2", down, join, end, +1),
        TrackPiece("crossover", xover, crossover_at, join, None),
    ]
    conns = [
        Connection("up_1", "last", "up_2", "first", "both"),
        Connection("up_1", "last", "crossover", "first", "both"),
        Connection("down_1", "last", "down_2", "first", "both"),
        Connection("crossover", "last", "down_2", "first", "both"),
    ]
    route = [("up_1", 1), ("crossover", 1), ("down_2", 1)]
    return GeneratedNetwork("double_track", tracks, conns, route, gauge, {"spacing_m": spacing})


def station(
    *,
    length: float = 500.0,
    siding_at: float = 120.0,
    platform: float = 120.0,
    spacing: float = TRACK_SPACING,
    gauge: float = 1.5,
    origin: tuple[float, float, float] = DEFAULT_ORIGIN,
    azimuth_deg: float = 30.0,
) -> GeneratedNetwork:
    """A line with a siding ``spacing`` m to its right, leaving at ``siding_at`` m and
    rejoining after a ``platform`` m straight: main_1, main_2, main_3, siding."""
    out_c, back_c = shift_curve(-spacing), shift_curve(spacing)
    ls = _length(out_c)
    # the reverse curves' along-track extent (< their length)
    along = float(_line(out_c, gauge, origin, 90.0).centerline_enu(np.array([ls]))[0, 0])
    end_main = siding_at + 2.0 * along + platform
    if siding_at < 50.0 or end_main + 50.0 > length:
        raise SimulationError(
            f"siding_at {siding_at} m, platform {platform} m: the siding needs >= 50 m of "
            f"line on both sides (line length {length} m)"
        )
    main = _line([Straight(length)], gauge, origin, azimuth_deg)
    siding = _line(
        [Straight(siding_at), *out_c, Straight(platform), *back_c, Straight(length)],
        gauge,
        origin,
        azimuth_deg,
    )
    tracks = [
        TrackPiece("main_1", main, 0.0, siding_at, 0),
        TrackPiece("main_2", main, siding_at, end_main, +1),
        TrackPiece("main_3", main, end_main, length, 0),
        TrackPiece("siding", siding, siding_at, siding_at + 2.0 * ls + platform, -1),
    ]
    conns = [
        Connection("main_1", "last", "main_2", "first", "both"),
        Connection("main_1", "last", "siding", "first", "both"),
        Connection("main_2", "last", "main_3", "first", "both"),
        Connection("siding", "last", "main_3", "first", "both"),
    ]
    route = [("main_1", 1), ("siding", 1), ("main_3", 1)]
    return GeneratedNetwork("station", tracks, conns, route, gauge, {"spacing_m": spacing})


def junction(
    *,
    approach: float = 200.0,
    main_length: float = 250.0,
    branch_length: float = 200.0,
    radius: float = SWITCH_RADIUS,
    side: int = -1,
    gauge: float = 1.5,
    origin: tuple[float, float, float] = DEFAULT_ORIGIN,
    azimuth_deg: float = 30.0,
) -> GeneratedNetwork:
    """One line splitting into two: ``approach`` then ``main`` (straight on) and ``branch``
    (clothoid then an arc of ``radius`` m diverging to the right, ``side`` -1, or left, +1).
    The legs may differ in length (``main_length``, ``branch_length``: centreline m)."""
    if min(approach, main_length) < 50.0 or branch_length < TRANSITION + 20.0:
        raise SimulationError(
            f"junction: approach {approach} m and main {main_length} m must be >= 50 m, "
            f"branch {branch_length} m >= {TRANSITION + 20.0} m"
        )
    k = side / radius
    main = _line([Straight(approach + main_length)], gauge, origin, azimuth_deg)
    branch = _line(
        [
            Straight(approach),
            Clothoid(TRANSITION, 0.0, k),
            Arc(branch_length - TRANSITION, side * radius),
        ],
        gauge,
        origin,
        azimuth_deg,
    )
    tracks = [
        TrackPiece("approach", main, 0.0, approach, 0),
        TrackPiece("main", main, approach, approach + main_length, +1 if side < 0 else -1),
        TrackPiece("branch", branch, approach, approach + branch_length, side),
    ]
    conns = [
        Connection("approach", "last", "main", "first", "both"),
        Connection("approach", "last", "branch", "first", "both"),
    ]
    route = [("approach", 1), ("branch", 1)]
    return GeneratedNetwork("junction", tracks, conns, route, gauge)


def generate(kind: str, **options: Any) -> GeneratedNetwork:
    """The network of ``kind`` (one of KINDS) with its generator's keyword ``options``."""
    makers: dict[str, Callable[..., GeneratedNetwork]] = {
        "double_track": double_track,
        "station": station,
        "junction": junction,
    }
    if kind not in makers:
        raise SimulationError(
            f"--network: unknown network kind {kind!r} (expected one of {', '.join(KINDS)})"
        )
    return makers[kind](**options)


# ---------------------------------------------------------------- survey


@dataclass(frozen=True)
class NetworkSurvey:
    """The surveyed network: rails per track (ECEF m), landmarks (surveyed and true)."""

    rails: dict[str, tuple[FloatArray, FloatArray]]
    landmark_ids: tuple[str, ...]
    landmarks: FloatArray  # (L, 3) ECEF, surveyed
    landmarks_true: FloatArray  # (L, 3)
    sigma: float


@dataclass(frozen=True, kw_only=True)
class SurveyOptions:
    """The single-track simulator's survey options (m; see SimulationConfig)."""

    spacing: float = 30.0
    model: str = "independent"
    sigma: float = 0.02
    common_sigma: float = 0.015
    rail_sigma: float = 0.001
    landmark_spacing: float = 50.0  # along each track (0: no landmarks)
    landmark_sigma: float = 0.005
    landmark_offset: float = 2.5
    landmark_height: float = 1.0


def _end_groups(net: GeneratedNetwork) -> dict[tuple[str, str], int]:
    """Track ends joined by connections, grouped (union-find): one group per joint."""
    parent: dict[tuple[str, str], tuple[str, str]] = {}

    def find(x: tuple[str, str]) -> tuple[str, str]:
        parent.setdefault(x, x)
        while parent[x] != x:
            x = parent[x]
        return x

    for c in net.connections:
        parent[find((c.a, c.a_end))] = find((c.b, c.b_end))
    roots = sorted({find(x) for x in parent})
    return {x: roots.index(find(x)) for x in parent}


REDRAW_GAUGE_FRACTION = 0.8  # of GAUGE_TOLERANCE: surveyed cross-sections beyond are redrawn


def survey_network(
    net: GeneratedNetwork, opts: SurveyOptions, rng: np.random.Generator
) -> NetworkSurvey:
    """Survey both rails of every track every ~``opts.spacing`` m (end points included),
    with the single-track simulator's noise models; a joint's cross-section is surveyed
    once and shared by the tracks meeting there; a cross-section whose surveyed gauge is off
    by more than ``REDRAW_GAUGE_FRACTION`` × GAUGE_TOLERANCE is drawn again. Then the
    landmarks."""
    if opts.model not in SURVEY_MODELS:
        raise SimulationError(f"survey_model must be one of {SURVEY_MODELS}, got {opts.model!r}")
    groups = _end_groups(net)

    def noise(shape: tuple[int, ...]) -> tuple[FloatArray, FloatArray]:
        if opts.model == "trolley":
            common = rng.normal(0.0, opts.common_sigma, shape)
            return common + rng.normal(0.0, opts.rail_sigma, shape), common + rng.normal(
                0.0, opts.rail_sigma, shape
            )
        return rng.normal(0.0, opts.sigma, shape), rng.normal(0.0, opts.sigma, shape)

    # A surveyor re-measures a cross-section whose gauge is off by more than REDRAW_GAUGE_M
    # (the loader refuses one off by more than GAUGE_TOLERANCE): redrawn here, so that the
    # independent 2 cm model cannot make a network file that does not load.
    limit = REDRAW_GAUGE_FRACTION * GAUGE_TOLERANCE

    def joint() -> tuple[FloatArray, FloatArray]:
        a, b = noise((3,))
        while float(np.linalg.norm(a - b)) > limit:  # whatever the joint's cross direction
            a, b = noise((3,))
        return a, b

    joint_noise = [joint() for _ in range(max(groups.values(), default=-1) + 1)]
    rails: dict[str, tuple[FloatArray, FloatArray]] = {}
    for t in net.tracks:
        n = max(4, math.ceil(t.length / opts.spacing) + 1)
        v = t.u_of_s_left(np.linspace(0.0, t.length, n))
        v[0], v[-1] = 0.0, t.ulen
        left, right = t.rails_ecef(v)
        nl, nr = noise(left.shape)
        for _ in range(1000):
            off = np.abs(np.linalg.norm(left + nl - right - nr, axis=1) - net.gauge) > limit
            if not off.any():
                break
            nl[off], nr[off] = noise((int(off.sum()), 3))
        for row, end in ((0, "first"), (-1, "last")):
            if (t.id, end) in groups:
                nl[row], nr[row] = joint_noise[groups[(t.id, end)]]
        rails[t.id] = (left + nl, right + nr)
    ids: list[str] = []
    true: list[FloatArray] = []
    if opts.landmark_spacing > 0:
        for t in net.tracks:
            if t.landmark_side is None:
                continue
            k = np.arange(math.floor(t.length / opts.landmark_spacing))
            if len(k) == 0:
                continue
            v = t.u_of_s_left(opts.landmark_spacing * (k + 0.5))
            sides = (
                np.where(k % 2 == 0, -1.0, 1.0)
                if t.landmark_side == 0
                else np.full(len(k), float(t.landmark_side))
            )
            lateral = 0.5 * net.gauge + opts.landmark_offset
            c = t.centreline_ecef(v)
            p = (
                c
                + t.normal_ecef(v) * (sides * lateral)[:, None]
                + opts.landmark_height * geodetic_up(c)
            )
            true.append(p)
            ids += [f"{t.id}_T{i + 1}" for i in k]
    lm_true = np.vstack(true) if true else np.zeros((0, 3))
    lm = lm_true + rng.normal(0.0, opts.landmark_sigma, lm_true.shape)
    sigma = (
        math.hypot(opts.common_sigma, opts.rail_sigma) if opts.model == "trolley" else opts.sigma
    )
    return NetworkSurvey(rails, tuple(ids), lm, lm_true, sigma)


def _coords(p: FloatArray, crs: str) -> list[list[float]]:
    if crs == "EPSG:4979":
        lla = ecef_to_lla(p)
        return [[float(lla[i, 1]), float(lla[i, 0]), float(lla[i, 2])] for i in range(len(lla))]
    return [[float(x) for x in row] for row in p]


def network_document(
    net: GeneratedNetwork, survey: NetworkSurvey, *, crs: str = "EPSG:4978"
) -> dict[str, Any]:
    """The YAML network document (contract format) of a surveyed network; ``crs``
    EPSG:4978 (ECEF) or EPSG:4979 (lon, lat deg, ellipsoidal h m, always_xy order)."""
    if crs not in CRS_CHOICES:
        raise SimulationError(f"crs must be one of {CRS_CHOICES}, got {crs!r}")
    return {
        "crs": crs,
        "rail_head_distance": float(net.gauge),
        "tracks": [
            {
                "id": t.id,
                "left_rail": _coords(survey.rails[t.id][0], crs),
                "right_rail": _coords(survey.rails[t.id][1], crs),
            }
            for t in net.tracks
        ],
        "connections": [
            {"a": c.a, "a_end": c.a_end, "b": c.b, "b_end": c.b_end, "navigability": c.navigability}
            for c in net.connections
        ],
        "landmarks": [
            {"id": i, "position": _coords(p[None, :], crs)[0]}
            for i, p in zip(survey.landmark_ids, survey.landmarks, strict=True)
        ],
    }


def write_network_file(
    path: str | Path, net: GeneratedNetwork, survey: NetworkSurvey, *, crs: str = "EPSG:4978"
) -> Path:
    """Write the surveyed network as a YAML network file (full float precision)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    head = f"# simulated {net.kind} network (written by `simulate --network {net.kind}`)\n"
    p.write_text(
        head
        + yaml.safe_dump(
            network_document(net, survey, crs=crs), sort_keys=False, default_flow_style=None
        )
    )
    return p
