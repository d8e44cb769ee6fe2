"""Design geometry in the file's grid plane: horizontal elements, vertical profile, cant.

All lengths in metres (files in feet are converted on reading). Horizontal coordinates are
grid easting/northing (m) of the design's projected CRS; heading ``θ`` is the mathematical
angle from grid east, counter-clockwise (rad); curvature is signed, positive turning left.
``u`` (m) is the horizontal distance along the centreline from the alignment's start; the
design's internal station is ``sta_start + u``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rail_localization.alignment import _segment_offset
from rail_localization.errors import TrackFileError

FloatArray = NDArray[np.float64]


class DesignError(TrackFileError):
    """A design alignment (LandXML / IFC) that cannot be read as a track; names file and item."""


@dataclass(frozen=True)
class HorizontalElement:
    """One horizontal element: a line (k0 = k1 = 0), an arc (k0 = k1) or a clothoid.

    ``start``: (E, N) grid m; ``theta0``: start heading (rad from east, CCW); ``length`` m;
    ``k0``, ``k1``: signed curvature (1/m, + left) at start and end, linear in between.
    """

    kind: str
    start: tuple[float, float]
    theta0: float
    length: float
    k0: float
    k1: float

    def evaluate(self, d: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """(E, N, θ, κ) at distances ``d`` (m) from the element's start."""
        a = (self.k1 - self.k0) / (2.0 * self.length)
        off = _segment_offset(self.theta0, self.k0, a, d)
        theta = self.theta0 + self.k0 * d + a * d * d
        return (
            self.start[0] + off.real,
            self.start[1] + off.imag,
            theta,
            self.k0 + 2.0 * a * d,
        )

    def end(self) -> tuple[float, float, float]:
        """(E, N, θ) at the element's end."""
        e, n, t, _ = self.evaluate(np.array([self.length]))
        return float(e[0]), float(n[0]), float(t[0])


class Horizontal:
    """A chain of horizontal elements, evaluated at centreline distance ``u`` (m)."""

    def __init__(self, elements: Sequence[HorizontalElement]) -> None:
        if not elements:
            raise DesignError("horizontal alignment: no elements")
        self.elements = tuple(elements)
        self.u0 = np.concatenate([[0.0], np.cumsum([el.length for el in self.elements])])
        self.length = float(self.u0[-1])

    def evaluate(self, u: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """(E, N, θ, κ) of the centreline at ``u`` (m); beyond the ends, the end elements extend."""
        uu = np.atleast_1d(np.asarray(u, dtype=float))
        i = np.clip(np.searchsorted(self.u0, uu, side="right") - 1, 0, len(self.elements) - 1)
        out = [np.empty(len(uu)) for _ in range(4)]
        for j in np.unique(i):
            m = i == j
            vals = self.elements[j].evaluate(uu[m] - self.u0[j])
            for o, v in zip(out, vals, strict=True):
                o[m] = v
        return out[0], out[1], out[2], out[3]


class HeightProfile(Protocol):
    """What the rails need of a vertical profile: heights, and where its curvature jumps."""

    x: FloatArray  # internal stations (m) of the profile's breakpoints
    curves: list[tuple[float, float, str, tuple[float, ...]]]  # (begin, end, kind, params)

    def height(self, sta: ArrayLike) -> FloatArray:
        """Height (m) at internal stations ``sta`` (m)."""
        ...


@dataclass(frozen=True)
class VerticalCurve:
    """A vertical curve at a PVI: ``kind`` 'para' (symmetric parabola of horizontal ``length``)
    or 'circ' (circular arc of ``radius``), both tangent to the adjacent grades."""

    kind: str
    length: float = 0.0
    radius: float = 0.0


class Profile:
    """Heights (m) along the centreline from PVIs (internal station m, height m) and curves.

    Grades are straight lines between PVIs; a curve at PVI i replaces the corner by a
    parabola or a circle tangent to both grades. No profile: height 0 (error upstream).
    """

    def __init__(
        self,
        stations: Sequence[float],
        heights: Sequence[float],
        curves: Sequence[VerticalCurve | None],
        *,
        source: str = "profile",
    ) -> None:
        x = np.asarray(stations, dtype=float)
        z = np.asarray(heights, dtype=float)
        if len(x) < 2 or len(z) != len(x) or len(curves) != len(x):
            raise DesignError(f"{source}: expected >= 2 PVIs with a station and a height each")
        if np.any(np.diff(x) <= 0.0):
            i = int(np.argmin(np.diff(x)))
            raise DesignError(
                f"{source}: PVI {i + 1}: stations must increase ({x[i]} → {x[i + 1]})"
            )
        self.x, self.z = x, z
        self.g = np.diff(z) / np.diff(x)
        # Per interior PVI: (x_begin, x_end, kind, params)
        self.curves: list[tuple[float, float, str, tuple[float, ...]]] = []
        prev_end = x[0]
        for i in range(1, len(x) - 1):
            c = curves[i]
            if c is None:
                continue
            g1, g2 = self.g[i - 1], self.g[i]
            if c.kind == "para":
                b, e = x[i] - 0.5 * c.length, x[i] + 0.5 * c.length
                params: tuple[float, ...] = (g1, g2, c.length, z[i] - g1 * 0.5 * c.length)
            elif c.kind == "circ":
                a1, a2 = math.atan(g1), math.atan(g2)
                t = c.radius * math.tan(abs(a2 - a1) / 2.0)
                b, e = x[i] - t * math.cos(a1), x[i] + t * math.cos(a2)
                zb = z[i] - t * math.sin(a1)
                sgn = 1.0 if g2 > g1 else -1.0  # sag: centre above the curve
                xc, zc = b - sgn * c.radius * math.sin(a1), zb + sgn * c.radius * math.cos(a1)
                params = (xc, zc, c.radius, sgn)
            else:
                raise DesignError(f"{source}: PVI {i}: unknown vertical curve {c.kind!r}")
            if b < prev_end - 1e-9 or e > x[i + 1] + 1e-9:
                raise DesignError(
                    f"{source}: PVI {i} at station {x[i]}: its vertical curve"
                    f" [{b:.3f}, {e:.3f}] overlaps the neighbouring PVIs or curves"
                )
            self.curves.append((b, e, c.kind, params))
            prev_end = e

    def height(self, sta: ArrayLike) -> FloatArray:
        """Height (m) at internal stations ``sta`` (m); grades extend beyond the ends."""
        s = np.atleast_1d(np.asarray(sta, dtype=float))
        j = np.clip(np.searchsorted(self.x, s, side="right") - 1, 0, len(self.g) - 1)
        h = self.z[j] + self.g[j] * (s - self.x[j])
        for b, e, kind, p in self.curves:
            m = (s >= b) & (s <= e)
            if not np.any(m):
                continue
            if kind == "para":
                g1, g2, L, zb = p
                t = s[m] - b
                h[m] = zb + g1 * t + (g2 - g1) * t * t / (2.0 * L)
            else:
                xc, zc, r, sgn = p
                h[m] = zc - sgn * np.sqrt(np.maximum(r * r - (s[m] - xc) ** 2, 0.0))
        return h


class Cant:
    """Superelevation of the left rail over the right (m; + raises the left rail, as in a
    right-hand curve), linear in internal station between cant stations (linear ramps)."""

    def __init__(self, stations: Sequence[float], superelevation: Sequence[float]) -> None:
        self.x = np.asarray(stations, dtype=float)
        self.e = np.asarray(superelevation, dtype=float)

    def superelevation(self, sta: ArrayLike) -> FloatArray:
        """Left-over-right height difference (m) at internal stations ``sta`` (m)."""
        s = np.atleast_1d(np.asarray(sta, dtype=float))
        if len(self.x) == 0:
            return np.zeros(len(s))
        return np.interp(s, self.x, self.e)
