"""A design alignment as the simulator's true line (the ``Alignment`` methods it uses).

Rails are the exact design rails (``DesignAlignment.rails_ecef``) in the local ENU frame at
the centreline start, at nodes every ≤ 0.5 m that include every design joint, joined by
cubic Hermite pieces with the exact values and one-sided difference derivatives there:
each piece lies within a smooth stretch of the design, so the truth is within ~1e-9 m of
the design. The true left/right arc lengths come from Gauss–Legendre quadrature over the
pieces. Independent of ``track.py`` (a different curve family, parameter and fit).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import PPoly

from rail_localization.alignment import ClosestRailPoints
from rail_localization.design.elements import DesignError
from rail_localization.design.rails import DesignAlignment
from rail_localization.mapframe import LocalEnuFrame, MapFrame

FloatArray = NDArray[np.float64]
_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)
_H = 1e-3  # m, central-difference step of the rail derivatives
NODE_SPACING = 0.5  # m


class DesignTruth(ClosestRailPoints, LocalEnuFrame):
    """The simulator's view of a design: ``u`` = horizontal centreline distance (m)."""

    _closest_iterations = 30
    _closest_tolerance = 1e-10
    _error = DesignError

    def __init__(self, design: DesignAlignment) -> None:
        self.design = design
        self.length = design.length
        self.gauge = design.rail_head_distance
        self.frame = MapFrame.at_earth(design.centreline_ecef([0.0])[0])  # the local ENU frame
        self._umin, self._umax = 0.0, self.length
        brk = np.unique(np.concatenate([[0.0, self.length], design.joints()]))
        grid: list[float] = []
        for a, b in itertools.pairwise(brk):
            m = max(1, math.ceil((b - a) / NODE_SPACING))
            grid += list(np.linspace(a, b, m + 1)[:-1])
        grid.append(float(brk[-1]))
        self._grid = np.asarray(grid)
        g = self._grid
        h = _H
        ev = [
            [self.ecef_to_enu(r) for r in design.rails_ecef(np.clip(g + k * h, 0.0, self.length))]
            for k in (-2, -1, 0, 1, 2)
        ]
        self._rails = []
        for k in (0, 1):
            m2, m1, p0, q1, q2 = (e[k] for e in ev)
            # one-sided (second-order) derivatives: rails are only C1 at cant-ramp joints
            d_right = (-3.0 * p0 + 4.0 * q1 - q2) / (2.0 * h)
            d_left = (3.0 * p0 - 4.0 * m1 + m2) / (2.0 * h)
            dx = np.diff(g)[:, None]
            a0, a1 = p0[:-1], p0[1:]
            t0, t1 = d_right[:-1], d_left[1:]
            slope = (a1 - a0) / dx
            c = np.stack(
                [(t0 + t1 - 2.0 * slope) / dx**2, (3.0 * slope - 2.0 * t0 - t1) / dx, t0, a0]
            )
            self._rails.append(PPoly(c, g))
        self._cum = {}
        for side in (1.0, -1.0):
            seg = self._gl(self._grid[:-1], self._grid[1:], side)
            self._cum[side] = np.concatenate([[0.0], np.cumsum(seg)])
        self.left_length = float(self._cum[1.0][-1])
        self.right_length = float(self._cum[-1.0][-1])

    # ---------------------------------------------------------------- geometry
    def _clip(self, u: ArrayLike) -> FloatArray:
        return np.clip(np.atleast_1d(np.asarray(u, dtype=float)), self._umin, self._umax)

    def rails_ecef(self, u: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Left and right rail points (N, 3) ECEF at ``u``."""
        left, right = self.rails_enu(u)
        return self.enu_to_ecef(left), self.enu_to_ecef(right)

    def rails_enu(self, u: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Left and right rail points (N, 3) ENU at ``u``."""
        uu = self._clip(u)
        return np.asarray(self._rails[0](uu), float), np.asarray(self._rails[1](uu), float)

    def centerline_enu(self, u: ArrayLike) -> FloatArray:
        """Design line points (N, 3) ENU at ``u``."""
        return self.ecef_to_enu(self.design.centreline_ecef(self._clip(u)))

    def heading(self, u: ArrayLike) -> FloatArray:
        """Heading (rad from east, CCW) of the design line in the local ENU frame."""
        uu = self._clip(u)
        a = self.centerline_enu(np.maximum(uu - _H, 0.0))
        b = self.centerline_enu(np.minimum(uu + _H, self.length))
        d = b - a
        return np.arctan2(d[:, 1], d[:, 0])

    def curvature(self, u: ArrayLike) -> FloatArray:
        """Signed horizontal curvature (1/m, + left) of the design at ``u``."""
        return self.design.horizontal.evaluate(self._clip(u))[3]

    def superelevation(self, u: ArrayLike) -> FloatArray:
        """Left-over-right rail height (m) at ``u``."""
        return self.design.superelevation(self._clip(u))

    def _rail_derivative(self, u: FloatArray, side: float) -> FloatArray:
        k = 0 if side > 0 else 1
        return np.asarray(self._rails[k](np.clip(u, self._umin, self._umax), 1), float)

    def rail_derivative_enu(self, u: ArrayLike, *, side: str = "left") -> FloatArray:
        """d(rail point)/du (N, 3) in ENU (norm = ds/du of that rail)."""
        if side not in ("left", "right"):
            raise DesignError(f"side must be 'left' or 'right', got {side!r}")
        return self._rail_derivative(self._clip(u), 1.0 if side == "left" else -1.0)

    # ---------------------------------------------------------------- arc length
    def _gl(self, a: FloatArray, b: FloatArray, side: float) -> FloatArray:
        half = 0.5 * (b - a)
        u = 0.5 * (a + b)[:, None] + half[:, None] * _GL_X[None, :]
        speed = np.linalg.norm(self._rail_derivative(u.reshape(-1), side), axis=1)
        return np.asarray(half * (speed.reshape(u.shape) @ _GL_W), dtype=float)

    def _s_of_u(self, u: FloatArray, side: float) -> FloatArray:
        j = np.clip(np.searchsorted(self._grid, u, side="right") - 1, 0, len(self._grid) - 2)
        return np.asarray(self._cum[side][j] + self._gl(self._grid[j], u, side), dtype=float)

    def s_left(self, u: ArrayLike) -> FloatArray:
        """True left-rail arc length (m) at ``u``."""
        return self._s_of_u(self._clip(u), 1.0)

    def s_right(self, u: ArrayLike) -> FloatArray:
        """True right-rail arc length (m) at ``u``."""
        return self._s_of_u(self._clip(u), -1.0)

    def u_of_s_left(self, s: ArrayLike) -> FloatArray:
        """``u`` of the left-rail point at arc length ``s`` (Newton, ~1e-10 m)."""
        ss = np.atleast_1d(np.asarray(s, dtype=float))
        cum = self._cum[1.0]
        if np.any((ss < -1e-9) | (ss > cum[-1] + 1e-9)):
            raise DesignError(f"arc length outside the design's range [0, {cum[-1]:.3f}] m")
        u = np.interp(ss, cum, self._grid)
        for _ in range(8):
            err = self._s_of_u(u, 1.0) - ss
            u = np.clip(
                u - err / np.linalg.norm(self._rail_derivative(u, 1.0), axis=1),
                self._umin,
                self._umax,
            )
            if np.max(np.abs(err), initial=0.0) < 1e-10:
                break
        return u
