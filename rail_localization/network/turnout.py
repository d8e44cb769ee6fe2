"""Turnout and crossover geometry (issue 15): both rails of both legs, as network tracks.

The model, in a horizontal plane (local x along the straight leg from the switch toe, y to
the left, metres; REP 103), mapped to ECEF through the ENU frame at ``origin``:

* **Straight leg**: the approach's straight line continued through the toe.
* **Diverging leg**: its centreline is a circular arc of radius ``R`` starting at the switch
  toe *tangent to the straight leg*, turning to the crossing angle ``θ = atan(1/n)`` (a 1:n
  turnout), then straight at that angle. There is no transition curve and no switch-blade
  detail (no blade tip offset, no straight stretch before the arc): the geometric model of
  the issue.
* **Both rails** of every leg are the centreline offset by ±b/2 along its horizontal normal
  (``b`` = ``gauge``, the running-line distance): on the arc, concentric arcs of radii
  ``R ± b/2``. The diverging rails split from the straight ones at the toe (same points,
  same tangent), so over the arc the outer rail is ``b·θ`` longer than the inner one.
* **Turnout length** (the turnout's own length for the metrics): ``R·sin θ + tail`` along
  the straight leg (toe to the end of the arc, plus the crossing tail, default 6 m).
* **Crossover**: two turnouts back to back between parallel tracks ``spacing`` apart
  (default 4.0 m): arc, straight at θ, reverse arc (``2R(1 − cos θ) + L·sin θ = spacing``).

Track ids of a turnout: ``approach`` (ends at the toe), ``straight`` and ``diverging``
(start at the toe); a network's ``s`` runs from each track's first point, so on both legs
``s`` = 0 at the toe. Connections join ``approach.last`` to both legs' ``first`` end, never
the two legs to each other. A move leaving a leg through its ``first`` end has one successor
(``approach``): a trailing move through a turnout is certain from the topology alone.
Units: m, rad. ROS-free.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from rail_localization.errors import RailLocalizationError
from rail_localization.geodesy import enu_basis, lla_to_ecef

if TYPE_CHECKING:
    from rail_localization.network.model import TrackNetwork
    from rail_localization.track import TrackModel

FloatArray = NDArray[np.float64]

DEFAULT_ORIGIN = (50.9, 4.48, 50.0)  # lat deg, lon deg, ellipsoidal height m
DEFAULT_GAUGE = 1.5  # m between the running lines
DEFAULT_SPACING = 4.0  # m between the centrelines of parallel tracks (crossovers)
POINT_SPACING = 0.5  # m between rail points along the centreline
HANDS = ("left", "right")


class TurnoutError(RailLocalizationError):
    """A turnout parameter the geometry cannot honour (names the parameter)."""


@dataclass(frozen=True)
class TurnoutType:
    """A standard turnout: diverging radius ``radius`` (m), crossing 1:``n``."""

    name: str
    radius: float
    n: float
    tail: float = 6.0  # m of straight crossing beyond the arc, within the turnout

    @property
    def angle(self) -> float:
        """Crossing angle θ = atan(1/n), rad."""
        return math.atan(1.0 / self.n)

    @property
    def arc_length(self) -> float:
        """Centreline length of the diverging arc, R·θ (m)."""
        return self.radius * self.angle

    @property
    def length(self) -> float:
        """The turnout's own length along the straight leg (m): R·sin θ + tail."""
        return self.radius * math.sin(self.angle) + self.tail

    def rail_difference(self, gauge: float = DEFAULT_GAUGE) -> float:
        """Outer − inner rail length over the whole arc, b·θ (m)."""
        return gauge * self.angle


STANDARD_TURNOUTS: dict[str, TurnoutType] = {
    t.name: t
    for t in (
        TurnoutType("190-1:9", 190.0, 9.0),
        TurnoutType("300-1:9", 300.0, 9.0),
        TurnoutType("500-1:12", 500.0, 12.0),
        TurnoutType("760-1:14", 760.0, 14.0),
    )
}


def turnout_type(kind: str | TurnoutType) -> TurnoutType:
    """A ``STANDARD_TURNOUTS`` name (e.g. ``"190-1:9"``) or a TurnoutType as is."""
    if isinstance(kind, TurnoutType):
        if not (kind.radius > 0 and kind.n > 0 and kind.tail >= 0):
            raise TurnoutError(f"turnout {kind.name!r}: radius, n must be > 0 and tail >= 0")
        return kind
    try:
        return STANDARD_TURNOUTS[kind]
    except KeyError:
        raise TurnoutError(
            f"turnout type {kind!r}: expected one of {', '.join(STANDARD_TURNOUTS)}"
        ) from None


Piece = tuple[float, float]  # (centreline length m, signed curvature 1/m, + = to the left)


@dataclass(frozen=True)
class Leg:
    """One track of a layout: centreline pieces from its first point, plane and ECEF rails."""

    id: str
    start: tuple[float, float, float]  # plane x, y (m) and heading (rad from +x, ccw)
    pieces: tuple[Piece, ...]
    xy: FloatArray  # (N, 2) plane centreline points, m
    left_plane: FloatArray  # (N, 2)
    right_plane: FloatArray  # (N, 2)
    left: FloatArray  # (N, 3) ECEF, m
    right: FloatArray  # (N, 3) ECEF, m

    @property
    def centre_length(self) -> float:
        """Centreline length (m)."""
        return float(sum(p[0] for p in self.pieces))

    def rail_lengths(self, gauge: float) -> tuple[float, float]:
        """Analytic left and right rail lengths (m): Σ (1 ∓ κ·b/2)·length of each piece."""
        left = sum(length * (1.0 - 0.5 * gauge * k) for length, k in self.pieces)
        right = sum(length * (1.0 + 0.5 * gauge * k) for length, k in self.pieces)
        return float(left), float(right)


@dataclass
class Layout:
    """Tracks (legs) of a turnout or crossover and their connections, ECEF rails."""

    legs: dict[str, Leg]
    connections: list[dict[str, str]]
    gauge: float
    kind: TurnoutType
    hand: str
    toes: dict[str, tuple[str, ...]] = field(default_factory=dict)  # toe → (stem, legs...)

    def models(self) -> dict[str, TrackModel]:
        """Each leg's 3-D two-rail TrackModel (``track_from_points``), by track id."""
        from rail_localization.track import track_from_points

        return {
            k: track_from_points(g.left, g.right, rail_head_distance=self.gauge, source=k)
            for k, g in self.legs.items()
        }

    def network_doc(self) -> dict[str, Any]:
        """A YAML network document (``network.yaml_format``): ECEF rails, explicit connections."""
        return {
            "crs": "EPSG:4978",
            "rail_head_distance": self.gauge,
            "tracks": [
                {"id": k, "left_rail": g.left.tolist(), "right_rail": g.right.tolist()}
                for k, g in self.legs.items()
            ],
            "connections": [dict(c) for c in self.connections],
        }

    def network(self) -> TrackNetwork:
        """The layout as a validated 3-D TrackNetwork (through the YAML network loader)."""
        from rail_localization.network.yaml_format import network_from_yaml

        return network_from_yaml(self.network_doc(), source=f"<turnout {self.kind.name}>")


def _sample(
    start: tuple[float, float, float], pieces: Sequence[Piece], spacing: float
) -> tuple[FloatArray, FloatArray]:
    """Plane centreline points (N, 2) and headings (N,) along ``pieces`` (exact arcs), every
    ≤ ``spacing`` m with a point on every piece boundary."""
    x0, y0, h0 = start
    xs, hs = [np.array([[x0, y0]])], [np.array([h0])]
    for length, k in pieces:
        if length <= 0.0:
            continue
        n = max(1, math.ceil(length / spacing - 1e-9))
        t = np.linspace(0.0, length, n + 1)[1:]
        h = h0 + k * t
        if k == 0.0:
            p = np.column_stack([x0 + t * math.cos(h0), y0 + t * math.sin(h0)])
        else:
            p = np.column_stack(
                [x0 + (np.sin(h) - math.sin(h0)) / k, y0 - (np.cos(h) - math.cos(h0)) / k]
            )
        xs.append(p)
        hs.append(h)
        x0, y0, h0 = float(p[-1, 0]), float(p[-1, 1]), float(h[-1])
    return np.vstack(xs), np.concatenate(hs)


class _Plane:
    """Plane (x along ``azimuth_deg``, y to its left, m) → ECEF on the horizontal plane at
    ``origin`` (lat, lon deg, h m)."""

    def __init__(self, origin: Sequence[float], azimuth_deg: float) -> None:
        self.o = lla_to_ecef(origin[0], origin[1], origin[2])
        east, north, _ = enu_basis(self.o)
        az = math.radians(azimuth_deg)
        self.ex = math.sin(az) * east + math.cos(az) * north  # plane +x
        self.ey = -math.cos(az) * east + math.sin(az) * north  # plane +y (left of +x)

    def ecef(self, xy: FloatArray) -> FloatArray:
        return np.asarray(self.o + xy[:, :1] * self.ex + xy[:, 1:2] * self.ey, dtype=float)


def _leg(
    track_id: str,
    start: tuple[float, float, float],
    pieces: Sequence[Piece],
    gauge: float,
    plane: _Plane,
    spacing: float,
) -> Leg:
    xy, h = _sample(start, pieces, spacing)
    normal = np.column_stack([-np.sin(h), np.cos(h)])
    lp, rp = xy + 0.5 * gauge * normal, xy - 0.5 * gauge * normal
    return Leg(track_id, start, tuple(pieces), xy, lp, rp, plane.ecef(lp), plane.ecef(rp))


def _check(name: str, value: float, low: float = 0.0) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > low):
        raise TurnoutError(f"{name}: expected a finite number > {low}, got {value!r}")
    return v


def _check_hand(hand: str) -> float:
    if hand not in HANDS:
        raise TurnoutError(f"hand: expected 'left' or 'right', got {hand!r}")
    return 1.0 if hand == "left" else -1.0


def turnout_layout(
    kind: str | TurnoutType,
    hand: str = "right",
    *,
    approach: float = 30.0,
    leg: float = 80.0,
    gauge: float = DEFAULT_GAUGE,
    origin: Sequence[float] = DEFAULT_ORIGIN,
    azimuth_deg: float = 30.0,
    spacing: float = POINT_SPACING,
) -> Layout:
    """One turnout: ``approach`` m of straight before the toe, both legs ``leg`` m of
    centreline after it; ``hand`` = the side the diverging leg leaves to (seen facing)."""
    t = turnout_type(kind)
    sign = _check_hand(hand)
    approach, leg, gauge = _check("approach", approach), _check("leg", leg), _check("gauge", gauge)
    if leg < t.arc_length:
        raise TurnoutError(f"leg: {leg} m is shorter than the {t.name} arc ({t.arc_length:.1f} m)")
    if gauge >= t.radius:
        raise TurnoutError(f"gauge: {gauge} m must be below the radius {t.radius} m")
    plane = _Plane(origin, azimuth_deg)
    k = sign / t.radius
    legs = {
        "approach": _leg(
            "approach", (-approach, 0.0, 0.0), [(approach, 0.0)], gauge, plane, spacing
        ),
        "straight": _leg("straight", (0.0, 0.0, 0.0), [(leg, 0.0)], gauge, plane, spacing),
        "diverging": _leg(
            "diverging",
            (0.0, 0.0, 0.0),
            [(t.arc_length, k), (leg - t.arc_length, 0.0)],
            gauge,
            plane,
            spacing,
        ),
    }
    conns = [
        {"a": "approach", "a_end": "last", "b": "straight", "b_end": "first"},
        {"a": "approach", "a_end": "last", "b": "diverging", "b_end": "first"},
    ]
    return Layout(legs, conns, gauge, t, hand, {"toe": ("approach", "straight", "diverging")})


def crossover_layout(
    kind: str | TurnoutType,
    hand: str = "right",
    *,
    spacing_m: float = DEFAULT_SPACING,
    approach: float = 30.0,
    leg: float = 60.0,
    gauge: float = DEFAULT_GAUGE,
    origin: Sequence[float] = DEFAULT_ORIGIN,
    azimuth_deg: float = 30.0,
    spacing: float = POINT_SPACING,
) -> Layout:
    """A crossover from track ``a`` (y = 0) to the parallel track ``b`` ``spacing_m`` m to
    the ``hand`` side, both run in +x: tracks ``a_before``/``a_after`` split at the first toe,
    ``b_before``/``b_after`` at the second (on b), ``crossover`` between the toes (arc, straight
    at θ, reverse arc). Facing moves: +x on ``a`` at the first toe, −x on ``b`` at the second."""
    t = turnout_type(kind)
    sign = _check_hand(hand)
    spacing_m = _check("spacing_m", spacing_m)
    approach, leg, gauge = _check("approach", approach), _check("leg", leg), _check("gauge", gauge)
    th = t.angle
    rise = 2.0 * t.radius * (1.0 - math.cos(th))
    if rise > spacing_m:
        raise TurnoutError(
            f"spacing_m: {spacing_m} m is below the two {t.name} arcs' offset {rise:.2f} m"
        )
    mid = (spacing_m - rise) / math.sin(th)
    x2 = 2.0 * t.radius * math.sin(th) + mid * math.cos(th)
    yb = sign * spacing_m
    plane = _Plane(origin, azimuth_deg)
    k = sign / t.radius
    legs = {
        "a_before": _leg(
            "a_before", (-approach, 0.0, 0.0), [(approach, 0.0)], gauge, plane, spacing
        ),
        "a_after": _leg("a_after", (0.0, 0.0, 0.0), [(x2 + leg, 0.0)], gauge, plane, spacing),
        "b_before": _leg(
            "b_before", (-approach, yb, 0.0), [(approach + x2, 0.0)], gauge, plane, spacing
        ),
        "b_after": _leg("b_after", (x2, yb, 0.0), [(leg, 0.0)], gauge, plane, spacing),
        "crossover": _leg(
            "crossover",
            (0.0, 0.0, 0.0),
            [(t.arc_length, k), (mid, 0.0), (t.arc_length, -k)],
            gauge,
            plane,
            spacing,
        ),
    }
    conns = [
        {"a": "a_before", "a_end": "last", "b": "a_after", "b_end": "first"},
        {"a": "a_before", "a_end": "last", "b": "crossover", "b_end": "first"},
        {"a": "crossover", "a_end": "last", "b": "b_after", "b_end": "first"},
        {"a": "b_before", "a_end": "last", "b": "b_after", "b_end": "first"},
    ]
    toes: dict[str, tuple[str, ...]] = {
        "toe_a": ("a_before", "a_after", "crossover"),
        "toe_b": ("b_after", "b_before", "crossover"),
    }
    return Layout(legs, conns, gauge, t, hand, toes)


def facing_legs(network: TrackNetwork, track: str, end: str) -> list[str]:
    """Track ids a train may enter when it leaves ``track`` through ``end`` ("first" towards
    s = 0, "last" towards s = length). Two or more: a facing move, the branch is to be decided
    (``branch.BranchEvidence``); one: a trailing move (or plain line), certain from the
    topology; none: the end of the line."""
    k = network.index(track)
    return [network.tracks[i].id for i, _ in network.successors(k, end)]


def leg_rates(model: TrackModel, s: Sequence[float] | FloatArray) -> FloatArray:
    """``right_rate`` of a leg model at track distances ``s`` (m), clamped to the model."""
    a = np.clip(np.asarray(s, dtype=float), 0.0, model.length)
    return np.asarray(model.right_rate(a), dtype=float)


def standard_layouts(
    hands: Sequence[str] = HANDS, **kwargs: Any
) -> Mapping[tuple[str, str], Layout]:
    """Every standard turnout in each ``hand``: (type name, hand) → Layout."""
    return {(n, h): turnout_layout(n, h, **kwargs) for n in STANDARD_TURNOUTS for h in hands}
