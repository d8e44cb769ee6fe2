"""Stationing: left-rail track distance ``s`` (m) ⇄ design station (m, as the design states it).

The design's internal station is ``sta_start + u`` (``u`` = horizontal centreline distance);
station equations (at internal station ``internal``, the stated station jumps to ``ahead``)
make the stated station piecewise ``ahead_k + (internal - internal_k)``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rail_localization.errors import TrackRangeError

FloatArray = NDArray[np.float64]


class Stationing:
    """Maps left-rail ``s`` ⇄ stated design station, array in, array out (float for a float).

    ``s_table``/``u_table``: increasing samples of left-rail ``s`` and centreline ``u`` (m)
    at the same cross-sections; ``sta_start``: internal station at ``u = 0``;
    ``equations``: (internal station, station ahead) pairs, in increasing internal station.
    """

    def __init__(
        self,
        s_table: ArrayLike,
        u_table: ArrayLike,
        *,
        sta_start: float = 0.0,
        equations: Sequence[tuple[float, float]] = (),
    ) -> None:
        self._s = np.asarray(s_table, dtype=float)
        self._u = np.asarray(u_table, dtype=float)
        self.sta_start = float(sta_start)
        eq = sorted((float(a), float(b)) for a, b in equations)
        self._int0 = np.array([self.sta_start] + [a for a, _ in eq])  # internal start of region
        self._ahead = np.array([self.sta_start] + [b for _, b in eq])  # stated start of region
        self._int1 = np.append(self._int0[1:], np.inf)
        self.equations = tuple(eq)

    def u_of_s(self, s: ArrayLike) -> FloatArray:
        """Centreline distance ``u`` (m, from the design's start) at left-rail ``s`` (m)."""
        return np.interp(np.atleast_1d(np.asarray(s, dtype=float)), self._s, self._u)

    def s_of_u(self, u: ArrayLike) -> FloatArray:
        """Left-rail ``s`` (m) at centreline distance ``u`` (m)."""
        return np.interp(np.atleast_1d(np.asarray(u, dtype=float)), self._u, self._s)

    def _internal(self, s: FloatArray) -> FloatArray:
        return self.sta_start + np.interp(s, self._s, self._u)

    def station(self, s: ArrayLike) -> FloatArray | float:
        """Stated design station (m) at left-rail track distance(s) ``s`` (m).

        Raises TrackRangeError for ``s`` outside ``[0, length]`` (1e-9 m tolerance).
        """
        a = np.asarray(s, dtype=float)
        flat = np.atleast_1d(a)
        bad = ~np.isfinite(flat) | (flat < self._s[0] - 1e-9) | (flat > self._s[-1] + 1e-9)
        if np.any(bad):
            raise TrackRangeError(
                f"track distance {float(flat[np.argmax(bad)])} m is outside the line"
                f" [0, {self._s[-1]:.3f}] m"
            )
        internal = self._internal(np.atleast_1d(a))
        k = np.clip(np.searchsorted(self._int0, internal, side="right") - 1, 0, len(self._int0) - 1)
        out = self._ahead[k] + (internal - self._int0[k])
        return float(out[0]) if a.ndim == 0 else out

    def s_at_station(self, station: ArrayLike) -> FloatArray | float:
        """Left-rail track distance (m) at stated station(s); the first region holding it wins.

        Raises TrackRangeError for a station the line does not have (before the start, after
        the end, or in the gap of a station equation).
        """
        a = np.asarray(station, dtype=float)
        st = np.atleast_1d(a)
        internal = np.full(len(st), np.nan)
        for k in range(len(self._int0)):
            lo = self._ahead[k]
            hi = self._ahead[k] + (self._int1[k] - self._int0[k])
            m = np.isnan(internal) & (st >= lo - 1e-9) & (st <= hi + 1e-9)
            internal[m] = self._int0[k] + (st[m] - lo)
        u = internal - self.sta_start
        bad = ~np.isfinite(u) | (u < self._u[0] - 1e-9) | (u > self._u[-1] + 1e-9)
        if np.any(bad):
            raise TrackRangeError(
                f"station {float(st[np.argmax(bad)])} m is not on this line (stations"
                f" {self.station(float(self._s[0])):.3f} to"
                f" {self.station(float(self._s[-1])):.3f} m)"
            )
        out = np.interp(u, self._u, self._s)
        return float(out[0]) if a.ndim == 0 else out
