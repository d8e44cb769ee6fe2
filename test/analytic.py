"""Analytic rail curves parametrised by arc length s (m), for tests that need exact geometry.

Each curve gives ``position(s)`` and ``tangent(s)`` in a local ENU frame (x east, y north,
z up, metres) with s its exact arc length, ``length`` and ``offset(s, lateral, vertical)``
(horizontal left normal, local up). ``Frame`` places local coordinates in ECEF.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import fresnel

from rail_localization.geodesy import enu_basis, lla_to_ecef

FloatArray = NDArray[np.float64]


class Curve:
    """Base class: subclasses define position(s) and tangent(s) for s in [0, length]."""

    length: float

    def position(self, s: ArrayLike) -> FloatArray:  # pragma: no cover - abstract
        raise NotImplementedError

    def tangent(self, s: ArrayLike) -> FloatArray:  # pragma: no cover - abstract
        raise NotImplementedError

    def left(self, s: ArrayLike) -> FloatArray:
        """Horizontal unit normal to the left of the tangent (local frame), (N, 3)."""
        t = np.atleast_2d(self.tangent(s))
        n = np.column_stack([-t[:, 1], t[:, 0], np.zeros(len(t))])
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def offset(self, s: ArrayLike, lateral: ArrayLike, vertical: ArrayLike = 0.0) -> FloatArray:
        """Points `lateral` m to the left (horizontal) and `vertical` m up of the curve, (N, 3)."""
        p = np.atleast_2d(self.position(s))
        lat = np.asarray(lateral, dtype=float).reshape(-1, 1)
        up = np.asarray(vertical, dtype=float).reshape(-1, 1) * np.array([0.0, 0.0, 1.0])
        return p + lat * self.left(s) + up

    def samples(self, spacing: float) -> tuple[FloatArray, FloatArray]:
        """Arc lengths spaced `spacing` m from 0 to length (inclusive) and their points."""
        n = round(self.length / spacing)
        s = np.linspace(0.0, self.length, n + 1)
        return s, np.atleast_2d(self.position(s))


@dataclass
class Straight(Curve):
    """Straight line from the origin along `heading` (rad from east) with `grade` (rise/run)."""

    length: float = 200.0
    heading: float = 0.3
    grade: float = 0.02

    def _u(self) -> FloatArray:
        u = np.array([np.cos(self.heading), np.sin(self.heading), self.grade])
        return u / np.linalg.norm(u)

    def position(self, s: ArrayLike) -> FloatArray:
        return np.multiply.outer(np.asarray(s, dtype=float), self._u())

    def tangent(self, s: ArrayLike) -> FloatArray:
        return np.broadcast_to(self._u(), (*np.shape(s), 3)).copy()


@dataclass
class Helix(Curve):
    """Left-turning helix of horizontal radius R rising `rise` m per radian (rise 0: circle)."""

    radius: float = 150.0
    rise: float = 0.0
    length: float = 400.0

    @property
    def _c(self) -> float:
        return float(np.hypot(self.radius, self.rise))

    def position(self, s: ArrayLike) -> FloatArray:
        th = np.asarray(s, dtype=float) / self._c
        R = self.radius
        return np.stack([R * np.sin(th), R * (1.0 - np.cos(th)), self.rise * th], axis=-1)

    def tangent(self, s: ArrayLike) -> FloatArray:
        th = np.asarray(s, dtype=float) / self._c
        R, c = self.radius, self._c
        return np.stack(
            [R * np.cos(th) / c, R * np.sin(th) / c, np.full_like(th, self.rise / c)], axis=-1
        )


def Circle(radius: float = 150.0, length: float = 400.0) -> Helix:
    """A flat left-turning circle (a helix without rise)."""
    return Helix(radius=radius, rise=0.0, length=length)


@dataclass
class Clothoid(Curve):
    """Euler spiral from the origin heading east, curvature s / A² (scipy.special.fresnel)."""

    a: float = 150.0
    length: float = 300.0

    def position(self, s: ArrayLike) -> FloatArray:
        k = self.a * np.sqrt(np.pi)
        S, C = fresnel(np.asarray(s, dtype=float) / k)
        return np.stack([k * C, k * S, np.zeros_like(S)], axis=-1)

    def tangent(self, s: ArrayLike) -> FloatArray:
        phi = np.asarray(s, dtype=float) ** 2 / (2.0 * self.a**2)
        return np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], axis=-1)


@dataclass
class Frame:
    """A local ENU frame at a WGS84 point; ``to_ecef`` maps local points (m) to ECEF (m)."""

    lat: float = 41.15
    lon: float = -8.61
    height: float = 100.0

    def __post_init__(self) -> None:
        self.origin = lla_to_ecef(self.lat, self.lon, self.height)
        self.basis = enu_basis(self.origin)  # rows e, n, u in ECEF

    def to_ecef(self, local: ArrayLike) -> FloatArray:
        return self.origin + np.asarray(local, dtype=float) @ self.basis

    def vec_to_ecef(self, v: ArrayLike) -> FloatArray:
        return np.asarray(v, dtype=float) @ self.basis


CURVES: dict[str, Curve] = {
    "straight": Straight(),
    "circle": Circle(),
    "helix": Helix(radius=120.0, rise=4.0, length=500.0),
    "clothoid": Clothoid(),
}
