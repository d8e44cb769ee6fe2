"""The track model (paper §2, §3.1): both rails, landmarks, left → right rail tables.

Track distance ``s`` (m) is arc length along the left rail, 0 at its first point. The right
rail is reached through tables sampled every ``TABLE_SPACING`` of ``s``: the right-rail arc
length and λ of the right-rail point closest to ``left.position(s)``, as 1-D not-a-knot cubics
(``right_s``, its slope ``right_rate``, and λ start guesses for ``right_closest``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline

from rail_localization.errors import TrackFileError
from rail_localization.track.constants import (
    DEFAULT_RAIL_HEAD_DISTANCE,
    MAX_TABLE,
    S_TOLERANCE,
    TABLE_SPACING,
)
from rail_localization.track.projection import RailProjection, RailSpline
from rail_localization.track.workers import BIG_TEMPORARIES, use_threads

FloatArray = NDArray[np.float64]

_BLOCK = 256  # rows per block of _FastCubic's scalar cache


@dataclass(frozen=True)
class Landmark:
    """A surveyed reflective target."""

    id: str
    position: FloatArray  # (3,) ECEF, m


class _FastCubic:
    """A not-a-knot cubic over a uniform grid (np.linspace): O(1) segment lookup, pure-Python
    scalar value and slope, vectorised batch; keeps only the grid and the (n, 4) coefficients.
    Scalar calls read rows as Python floats, converted per block of `_BLOCK` rows on first use
    (a few blocks kept), so their cost does not depend on the length of the grid."""

    def __init__(self, x: FloatArray, y: FloatArray):
        with BIG_TEMPORARIES:  # (~100 B/point: see workers)
            spline = CubicSpline(x, y, bc_type="not-a-knot")
            self._c = np.ascontiguousarray(spline.c.T)  # (n_seg, 4): a b c d
            del spline
        self._x = x
        self._n = len(x) - 1
        self._x0 = float(x[0])
        self._inv_h = self._n / float(x[-1] - x[0])
        self._blocks: dict[int, list[tuple[float, ...]]] = {}

    def _row(self, i: int) -> tuple[float, ...]:
        """(a, b, c, d, x[i], x[i + 1]) of segment i as Python floats."""
        b, k = divmod(i, _BLOCK)
        rows = self._blocks.get(b)
        if rows is None:
            lo, hi = b * _BLOCK, min((b + 1) * _BLOCK, self._n)
            table = np.column_stack([self._c[lo:hi], self._x[lo:hi], self._x[lo + 1 : hi + 1]])
            rows = [tuple(r) for r in table.tolist()]
            if len(self._blocks) >= 4:
                self._blocks.clear()
            self._blocks[b] = rows
        return rows[k]

    def _seg(self, v: float) -> tuple[tuple[float, ...], float]:
        """The row of bisect_right(x, v) - 1 clamped to a segment, and v - x[i]."""
        n = self._n
        i = min(max(int((v - self._x0) * self._inv_h), 0), n - 1)
        r = self._row(i)
        if i > 0 and v < r[4]:
            r = self._row(i - 1)
        elif i < n - 1 and v >= r[5]:
            r = self._row(i + 1)
        return r, v - r[4]

    def value(self, v: float) -> float:
        r, t = self._seg(v)
        return ((r[0] * t + r[1]) * t + r[2]) * t + r[3]

    def slope(self, v: float) -> float:
        r, t = self._seg(v)
        return (3.0 * r[0] * t + 2.0 * r[1]) * t + r[2]

    def batch(self, v: FloatArray, nu: int = 0) -> FloatArray:
        """Value (nu=0) or slope (nu=1) at an array of points (same segments as scipy)."""
        i = np.clip(np.searchsorted(self._x, v, side="right") - 1, 0, self._n - 1)
        t = v - self._x[i]
        a, b, c, d = (self._c[i, k] for k in range(4))
        if nu == 0:
            return np.asarray(((a * t + b) * t + c) * t + d, dtype=float)
        return np.asarray((3.0 * a * t + 2.0 * b) * t + c, dtype=float)


class TrackModel:
    """Both rails of a track, landmarks, and the left → right rail distance mapping."""

    def __init__(
        self,
        left: RailSpline,
        right: RailSpline,
        *,
        landmarks: Sequence[Landmark] = (),
        survey_sigma: float | None = None,
        source: str = "<memory>",
        crs: str = "EPSG:4978",
        rail_head_distance: float = DEFAULT_RAIL_HEAD_DISTANCE,
        warnings: Sequence[str] = (),
    ):
        """Assemble a model from two rails (see ``track_from_points`` for validated input).

        ``crs``: the track file's CRS string (for logs; the model itself is ECEF).
        ``warnings``: one-line plausibility warnings found on load, for the caller to log.
        """
        self.left = left
        self.right = right
        self.landmarks: tuple[Landmark, ...] = tuple(landmarks)
        self.survey_sigma = survey_sigma
        self.source = source
        self.crs = str(crs)
        self.rail_head_distance = float(rail_head_distance)
        self.warnings: tuple[str, ...] = tuple(warnings)
        self.stationing: Any = None  # set by a design alignment: s ⇄ design station (m)
        self.length = left.length
        # every TABLE_SPACING, at least one entry per knot, at most MAX_TABLE beyond that
        n = min(math.ceil(left.length / TABLE_SPACING) + 1, MAX_TABLE)
        n = max(left.n_segments + 1, n)
        grid = np.linspace(0.0, left.length, n)
        par = use_threads(n)  # long lines: the tables' chunks on two threads (same values)
        s_right, lam_right = right.project_s_lam_along(
            left.positions(grid, parallel=par), parallel=par
        )
        self._right_s = _FastCubic(grid, s_right)
        del s_right  # (one table's temporaries at a time on long lines: not on two threads)
        self._right_lam = _FastCubic(grid, lam_right)
        del lam_right
        if self.landmarks:
            pos = np.array([lm.position for lm in self.landmarks], dtype=float)
            self.landmark_s: FloatArray = np.asarray(left.project(pos), dtype=float)
        else:
            self.landmark_s = np.zeros(0)

    @property
    def has_stationing(self) -> bool:
        """Whether the model carries the design's stationing (a design alignment)."""
        return self.stationing is not None

    def station(self, s: ArrayLike) -> Any:
        """Design station (m, as the design states it) at track distance s (m): float or (N,).

        TrackRangeError outside the model; TrackFileError when the track has no stationing
        (a surveyed-points track file)."""
        return self._stationing().station(s)

    def s_at_station(self, station: ArrayLike) -> Any:
        """Track distance s (m) at a design station (m), station equations applied."""
        return self._stationing().s_at_station(station)

    def _stationing(self) -> Any:
        if self.stationing is None:
            raise TrackFileError(
                f"{self.source}: no stationing (only a design alignment track file has one)"
            )
        return self.stationing

    def position(self, s: ArrayLike) -> FloatArray:
        """Left-rail ECEF point (m) at track distance s (m): float → (3,), array → (N, 3)."""
        return self.left.position(s)

    def tangent(self, s: ArrayLike) -> FloatArray:
        """Left-rail unit tangent at track distance s (m): float → (3,), array → (N, 3)."""
        return self.left.tangent(s)

    def project(self, points: ArrayLike) -> Any:
        """Track distance (m) of the closest left-rail point: (3,) → float, (N, 3) → (N,)."""
        return self.left.project(points)

    def project_full(self, points: ArrayLike) -> RailProjection:
        """Closest left-rail point with segment, λ, distance and lateral/vertical offsets."""
        return self.left.closest(points)

    def contains(self, s: ArrayLike) -> bool | NDArray[np.bool_]:
        """Whether track distances (m) lie within [0, length] (1 µm tolerance, S_TOLERANCE)."""
        return self.left.contains(s)

    def _check(self, s: ArrayLike) -> FloatArray:
        a = np.asarray(s, dtype=float)
        ok = self.left.contains(a)
        if not np.all(ok) or not np.all(np.isfinite(a)):
            bad = a[~np.asarray(ok)] if a.ndim else a
            raise self.left.range_error(bad.ravel()[0] if bad.size else a)
        return np.clip(a, 0.0, self.length)

    def _scalar(self, s: float) -> float:
        if not -S_TOLERANCE <= s <= self.length + S_TOLERANCE:
            raise self.left.range_error(s)
        return min(max(s, 0.0), self.length)

    def right_s(self, s_left: ArrayLike) -> Any:
        """Right-rail arc length (m) of the right-rail point closest to left.position(s_left)."""
        if isinstance(s_left, (float, int)):
            return self._right_s.value(self._scalar(float(s_left)))
        a = self._check(s_left)
        if a.ndim == 0:
            return self._right_s.value(float(a))
        return self._right_s.batch(np.asarray(a, dtype=float))

    def right_rate(self, s_left: ArrayLike) -> Any:
        """d right_s / d s_left (≈ 1 ± gauge × curvature): right increment = rate × left one."""
        if isinstance(s_left, (float, int)):
            return self._right_s.slope(self._scalar(float(s_left)))
        a = self._check(s_left)
        if a.ndim == 0:
            return self._right_s.slope(float(a))
        return self._right_s.batch(np.asarray(a, dtype=float), 1)

    def right_closest(self, s_left: float, point: ArrayLike) -> RailProjection:
        """Closest right-rail point to one (3,) ECEF point near the left-rail point at s_left
        (λ table as the initial guess: no tree search)."""
        guess = self._right_lam.value(self._scalar(float(s_left)))
        return self.right.closest(point, lam_guess=guess)
