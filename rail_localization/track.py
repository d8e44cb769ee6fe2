"""The railroad model (paper §2, §3.1): one cubic spline per rail, arc length, s ⇄ ECEF.

Each rail is a not-a-knot cubic spline per ECEF axis over λ = cumulative chord length
(paper eq. 1–5), built with ``scipy.interpolate.CubicSpline`` in a local frame (ECEF minus
the first left-rail point, for round-off). Track distance ``s`` (m) is arc length along the
left rail, 0 at its first point; arc length comes from a per-segment Gauss–Legendre table
(eq. 10–11). Scalar calls take a pure-Python fast path (Horner on the spline's coefficients,
bisection on the knots); array calls are vectorised numpy. All positions are ECEF
(EPSG:4978), metres.
"""

from __future__ import annotations

import json
import math
import re
import warnings
from bisect import bisect_right
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.polynomial.legendre import leggauss
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline
from scipy.linalg import solveh_banded
from scipy.spatial import cKDTree

from rail_localization.errors import RailLocalizationError, TrackFileError, TrackRangeError
from rail_localization.geodesy import (
    ECEF_CRS,
    UnknownCRSError,
    enu_basis,
    geodetic_sincos,
    geodetic_up,
    to_ecef,
)

__all__ = [
    "Landmark",
    "RailProjection",
    "RailSpline",
    "TrackModel",
    "load_track",
    "track_from_points",
    "write_track",
]

FloatArray = NDArray[np.float64]

S_TOLERANCE = 1e-9  # m: how far outside [0, length] a distance may be and still be clamped
NEWTON_TOLERANCE = 1e-10  # m (λ or s step) at which the Newton iterations stop, as paper Alg. 2
MIN_POINT_SPACING = 1e-3  # m between consecutive surveyed points
MAX_LENGTH_MISMATCH = 0.05  # relative difference of the two rail lengths
SAMPLE_SPACING = 5.0  # m between k-d tree samples of a rail (start points of projections)
TABLE_SPACING = 1.0  # m between left-rail samples of the right-rail distance table
CHUNK = 16384  # points per vectorised block of batch projections
_GL_ORDERS = (4, 6, 8, 12, 16, 24, 32, 48, 64)
_KEYS = ("crs", "left_rail", "right_rail", "landmarks", "survey_sigma")


@dataclass(frozen=True)
class Landmark:
    """A surveyed reflective target."""

    id: str
    position: FloatArray  # (3,) ECEF, m


@dataclass(frozen=True)
class RailProjection:
    """Closest rail points: fields (N,) / (N, 3), or numpy scalars / (3,) for a single point."""

    s: Any  # arc length of the closest rail point along this rail, m
    segment: Any  # int, spline segment index (knots[segment] <= lam <= knots[segment + 1])
    lam: Any  # spline parameter λ of the closest point, m
    point: FloatArray  # closest point, ECEF, m
    distance: Any  # Euclidean distance query → closest point, m
    lateral: Any  # offset along up × tangent (+ left of increasing s), m
    vertical: Any  # offset along the geodetic up (WGS84 normal) at the closest point, m


def _gl_rule(order: int) -> tuple[FloatArray, FloatArray]:
    """Gauss–Legendre nodes and weights mapped to [0, 1] (weights sum to 1)."""
    x, w = leggauss(order)
    return 0.5 * (x + 1.0), 0.5 * w


def _qpoly(Q: FloatArray, u: FloatArray) -> FloatArray:
    """|dP/dλ|² (quartic, coefficients highest first per row of Q) at local parameters u."""
    return (((Q[..., 0] * u + Q[..., 1]) * u + Q[..., 2]) * u + Q[..., 3]) * u + Q[..., 4]


class RailSpline:
    """One rail: not-a-knot cubic spline per ECEF axis over λ = cumulative chord (m)."""

    def __init__(self, points: ArrayLike, *, name: str = "rail", origin: ArrayLike | None = None):
        """Build the spline through (N, 3) ECEF points (m), N >= 4, distinct consecutive points."""
        p = np.asarray(points, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 4:
            raise TrackFileError(f"{name}: expected >= 4 points of shape (N, 3), got {p.shape}")
        if not np.all(np.isfinite(p)):
            raise TrackFileError(f"{name}: points must be finite")
        self.name = name
        self.origin: FloatArray = (p[0] if origin is None else np.asarray(origin, float)).copy()
        self._o = tuple(float(v) for v in self.origin)
        local = p - self.origin
        chords = np.linalg.norm(np.diff(local, axis=0), axis=1)
        if np.any(chords <= 0.0):
            i = int(np.argmin(chords))
            raise TrackFileError(f"{name}: points {i} and {i + 1} coincide")
        knots = np.concatenate([[0.0], np.cumsum(chords)])
        self._spline = CubicSpline(knots, local, axis=0, bc_type="not-a-knot")
        n_seg = len(knots) - 1
        C = np.ascontiguousarray(self._spline.c.transpose(1, 0, 2))  # (n_seg, 4, 3): a b c d
        self._C = C
        self._C12 = C.reshape(n_seg, 12)
        self._rows: list[tuple[float, ...]] = [tuple(r) for r in self._C12.tolist()]
        a, b, c = C[:, 0], C[:, 1], C[:, 2]

        def dot(u: FloatArray, v: FloatArray) -> FloatArray:
            return np.einsum("ij,ij->i", u, v)

        # |P'(t)|² with P'(t) = 3a t² + 2b t + c, as a quartic in t = λ - λ_i
        self._Q = np.ascontiguousarray(
            np.stack(
                [9 * dot(a, a), 12 * dot(a, b), 4 * dot(b, b) + 6 * dot(a, c), 4 * dot(b, c),
                 dot(c, c)],
                axis=1,
            )
        )
        h = np.diff(knots)
        self.gl_order, seg_len = self._choose_order(h)
        self._gx, self._gw = _gl_rule(self.gl_order)
        self._gl_pairs = tuple(zip(self._gx.tolist(), self._gw.tolist(), strict=True))
        self.knots: FloatArray = knots
        self.s_knots: FloatArray = np.concatenate([[0.0], np.cumsum(seg_len)])
        self.length = float(self.s_knots[-1])
        self.lam_end = float(knots[-1])
        self.n_segments = n_seg
        self._h = h
        self._seg_len = seg_len
        self._knots_l: list[float] = knots.tolist()
        self._s_knots_l: list[float] = self.s_knots.tolist()
        self._h_l: list[float] = h.tolist()
        self._len_l: list[float] = seg_len.tolist()
        self._cache: tuple[float, int, float] = (math.nan, 0, 0.0)  # last (s, segment, t)
        self._warm: tuple[float, float, float, float, int, float] | None = None  # last closest
        # k-d tree over samples every <= SAMPLE_SPACING in λ: start points of projections. Coarse
        # on purpose (a small tree stays in cache, so long lines project as fast as short ones)
        n_samp = max(2, math.ceil(knots[-1] / SAMPLE_SPACING) + 1)
        lam_s = np.linspace(0.0, knots[-1], n_samp)
        seg = np.clip(np.searchsorted(knots, lam_s, side="right") - 1, 0, n_seg - 1)
        t = lam_s - knots[seg]
        self._sample_seg = seg
        self._sample_t = t
        self._sample_lam = knots[seg] + t
        self._sample_d1 = self._eval(seg, t, 1)
        self._sample_hmax = np.maximum(h[seg], 2.0 * SAMPLE_SPACING)
        self._tree = cKDTree(self._eval(seg, t, 0))

    # ---------------------------------------------------------------- internals
    def _choose_order(self, h: FloatArray) -> tuple[int, FloatArray]:
        """Smallest Gauss–Legendre order whose segment lengths agree with the next order."""
        prev: FloatArray | None = None
        prev_order = _GL_ORDERS[0]
        for order in _GL_ORDERS:
            x, w = _gl_rule(order)
            q = _qpoly(self._Q[:, None, :], h[:, None] * x[None, :])
            L = h * (np.sqrt(np.maximum(q, 0.0)) @ w)
            if prev is not None and np.all(np.abs(L - prev) <= 1e-14 * h + 1e-15):
                return prev_order, prev
            prev, prev_order = L, order
        assert prev is not None
        warnings.warn(f"{self.name}: arc length quadrature did not converge", stacklevel=3)
        return prev_order, prev

    def _eval(self, seg: NDArray[np.intp], t: FloatArray, nu: int) -> FloatArray:
        """ν-th λ-derivative of the local-frame spline at (segment, t = λ - λ_seg), (N, 3)."""
        C = self._C[seg]
        a, b, c, d = C[:, 0], C[:, 1], C[:, 2], C[:, 3]
        tt = t[:, None]
        if nu == 0:
            return ((a * tt + b) * tt + c) * tt + d
        if nu == 1:
            return (3.0 * a * tt + 2.0 * b) * tt + c
        return 6.0 * a * tt + 2.0 * b

    def _partial(self, q: list[float], t: float) -> float:
        """Arc length from the segment start to t (scalar, Gauss–Legendre)."""
        q0, q1, q2, q3, q4 = q
        acc = 0.0
        for x, w in self._gl_pairs:
            u = t * x
            v = (((q0 * u + q1) * u + q2) * u + q3) * u + q4
            acc += w * math.sqrt(v if v > 0.0 else 0.0)
        return acc * t

    def _partial_batch(self, seg: NDArray[np.intp], t: FloatArray) -> FloatArray:
        q = _qpoly(self._Q[seg][:, None, :], t[:, None] * self._gx[None, :])
        return t * (np.sqrt(np.maximum(q, 0.0)) @ self._gw)

    def _range_error(self, s: Any) -> TrackRangeError:
        return TrackRangeError(
            f"{self.name}: track distance {s} m is outside [0, {self.length!r}] m of the model"
        )

    def _check_s(self, s: FloatArray) -> FloatArray:
        bad = (s < -S_TOLERANCE) | (s > self.length + S_TOLERANCE) | ~np.isfinite(s)
        if np.any(bad):
            raise self._range_error(s[bad][0])
        return np.clip(s, 0.0, self.length)

    def _seg_t(self, s: float) -> tuple[int, float]:
        """Scalar s → (segment, t): safeguarded Newton bracketed by the segment's knots."""
        cs, ci, ct = self._cache
        if s == cs:
            return ci, ct
        if not -S_TOLERANCE <= s <= self.length + S_TOLERANCE:
            raise self._range_error(s)
        s = min(max(s, 0.0), self.length)
        i = bisect_right(self._s_knots_l, s) - 1
        i = min(max(i, 0), self.n_segments - 1)
        ds = s - self._s_knots_l[i]
        h = self._h_l[i]
        L = self._len_l[i]
        if ds <= 0.0:
            t = 0.0
        elif ds >= L:
            t = h
        else:
            q = self._Q[i].tolist()
            q0, q1, q2, q3, q4 = q
            lo, hi = 0.0, h
            t = ds * h / L
            for _ in range(60):
                f = self._partial(q, t) - ds
                if f > 0.0:
                    hi = t
                else:
                    lo = t
                v = (((q0 * t + q1) * t + q2) * t + q3) * t + q4
                tn = t - f / math.sqrt(v) if v > 0.0 else 0.5 * (lo + hi)
                if not lo <= tn <= hi:
                    tn = 0.5 * (lo + hi)
                if abs(tn - t) < NEWTON_TOLERANCE:
                    t = tn
                    break
                t = tn
        self._cache = (s, i, t)
        return i, t

    def _seg_t_batch(self, s: FloatArray) -> tuple[NDArray[np.intp], FloatArray]:
        """Vectorised s → (segment, t), same safeguarded Newton as the scalar path."""
        s = self._check_s(s)
        seg = np.clip(np.searchsorted(self.s_knots, s, side="right") - 1, 0, self.n_segments - 1)
        ds = s - self.s_knots[seg]
        h = self._h[seg]
        L = self._seg_len[seg]
        ds = np.clip(ds, 0.0, L)
        t = ds * h / L
        lo = np.zeros_like(t)
        hi = h.copy()
        act = np.flatnonzero((ds > 0.0) & (ds < L))
        for _ in range(60):
            if act.size == 0:
                break
            sa, ta = seg[act], t[act]
            f = self._partial_batch(sa, ta) - ds[act]
            pos = f > 0.0
            hi[act] = np.where(pos, ta, hi[act])
            lo[act] = np.where(pos, lo[act], ta)
            v = np.sqrt(np.maximum(_qpoly(self._Q[sa], ta), 1e-300))
            tn = ta - f / v
            mid = 0.5 * (lo[act] + hi[act])
            tn = np.where((tn < lo[act]) | (tn > hi[act]), mid, tn)
            t[act] = tn
            act = act[np.abs(tn - ta) >= NEWTON_TOLERANCE]
        return seg, t

    def _point_deriv(self, i: int, t: float) -> tuple[float, float, float, float, float, float]:
        """Local-frame position and dP/dλ at (segment, t), scalar Horner."""
        a0, a1, a2, b0, b1, b2, c0, c1, c2, d0, d1, d2 = self._rows[i]
        return (
            ((a0 * t + b0) * t + c0) * t + d0,
            ((a1 * t + b1) * t + c1) * t + d1,
            ((a2 * t + b2) * t + c2) * t + d2,
            (3.0 * a0 * t + 2.0 * b0) * t + c0,
            (3.0 * a1 * t + 2.0 * b1) * t + c1,
            (3.0 * a2 * t + 2.0 * b2) * t + c2,
        )

    def _locate_lam(self, lam: float) -> tuple[int, float]:
        i = bisect_right(self._knots_l, lam) - 1
        i = min(max(i, 0), self.n_segments - 1)
        return i, lam - self._knots_l[i]

    # ------------------------------------------------------------------ public
    def contains(self, s: ArrayLike) -> bool | NDArray[np.bool_]:
        """Whether track distances (m) lie in [0, length] (within 1e-9 m)."""
        a = np.asarray(s, dtype=float)
        ok = (a >= -S_TOLERANCE) & (a <= self.length + S_TOLERANCE)
        return bool(ok) if a.ndim == 0 else ok

    def position(self, s: ArrayLike) -> FloatArray:
        """ECEF point (m) at arc length s (m): float → (3,), array → (N, 3)."""
        if np.ndim(s) == 0:
            i, t = self._seg_t(float(s))  # type: ignore[arg-type]
            x, y, z, _, _, _ = self._point_deriv(i, t)
            o = self._o
            return np.array([x + o[0], y + o[1], z + o[2]])
        seg, tb = self._seg_t_batch(np.asarray(s, dtype=float).ravel())
        return self._eval(seg, tb, 0) + self.origin

    def tangent(self, s: ArrayLike) -> FloatArray:
        """Unit tangent (towards increasing s) at arc length s (m): float → (3,), array → (N, 3)."""
        if np.ndim(s) == 0:
            return self.position_tangent(float(s))[1]  # type: ignore[arg-type]
        seg, t = self._seg_t_batch(np.asarray(s, dtype=float).ravel())
        d = self._eval(seg, t, 1)
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def position_tangent(self, s: float) -> tuple[FloatArray, FloatArray]:
        """Fast scalar path: ECEF point (3,) and unit tangent (3,) at arc length s (m)."""
        i, t = self._seg_t(float(s))
        x, y, z, dx, dy, dz = self._point_deriv(i, t)
        n = math.sqrt(dx * dx + dy * dy + dz * dz)
        o = self._o
        return np.array([x + o[0], y + o[1], z + o[2]]), np.array([dx / n, dy / n, dz / n])

    def lam_of_s(self, s: ArrayLike) -> Any:
        """Spline parameter λ (m) of arc length s (m); float → float, array → (N,)."""
        if np.ndim(s) == 0:
            i, t = self._seg_t(float(s))  # type: ignore[arg-type]
            return self._knots_l[i] + t
        seg, tb = self._seg_t_batch(np.asarray(s, dtype=float).ravel())
        return self.knots[seg] + tb

    def eval_local(self, lam: float) -> tuple[float, ...]:
        """Scalar fast path at λ (no range check): P − origin, dP/dλ, d²P/dλ² as 9 floats
        (x, y, z of each), by Horner on the spline's own coefficients (~1 µs)."""
        i, t = self._locate_lam(lam)
        a0, a1, a2, b0, b1, b2 = self._rows[i][:6]
        return (
            *self._point_deriv(i, t),
            6.0 * a0 * t + 2.0 * b0,
            6.0 * a1 * t + 2.0 * b1,
            6.0 * a2 * t + 2.0 * b2,
        )

    def eval_local_batch(self, lam: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Vectorised :meth:`eval_local` (same arithmetic): P − origin, dP/dλ, d²P/dλ², (3, N)."""
        i = np.clip(np.searchsorted(self.knots, lam, side="right") - 1, 0, self.n_segments - 1)
        t = lam - self.knots[i]
        out = np.empty((3, 3, len(t)))
        C = self._C
        for ax in range(3):
            a, b, c, d = (np.take(C[:, j, ax], i) for j in range(4))
            out[0, ax] = ((a * t + b) * t + c) * t + d
            out[1, ax] = (3.0 * a * t + 2.0 * b) * t + c
            out[2, ax] = 6.0 * a * t + 2.0 * b
        return out[0], out[1], out[2]

    def eval_lam(self, lam: ArrayLike, nu: int = 0) -> FloatArray:
        """ECEF point (``nu=0``, m) or ν-th λ-derivative of the spline at λ (m, clamped to
        [0, λ_end]): (N,) → (N, 3). Vectorised; no arc-length inversion."""
        a = np.clip(np.asarray(lam, dtype=float), 0.0, self.lam_end)
        v = np.asarray(self._spline(a, nu), dtype=float)
        return v + self.origin if nu == 0 else v

    def s_of_lam(self, lam: ArrayLike) -> Any:
        """Arc length s (m) at spline parameter λ (m); float → float, array → (N,)."""
        a = np.asarray(lam, dtype=float)
        bad = (a < -S_TOLERANCE) | (a > self.lam_end + S_TOLERANCE) | ~np.isfinite(a)
        if np.any(bad):
            raise TrackRangeError(
                f"{self.name}: λ {a[bad][0] if a.ndim else a} outside [0, {self.lam_end!r}]"
            )
        if a.ndim == 0:
            i, t = self._locate_lam(min(max(float(a), 0.0), self.lam_end))
            return self._s_knots_l[i] + self._partial(self._Q[i].tolist(), t)
        a = np.clip(a.ravel(), 0.0, self.lam_end)
        seg = np.clip(np.searchsorted(self.knots, a, side="right") - 1, 0, self.n_segments - 1)
        t = a - self.knots[seg]
        return self.s_knots[seg] + self._partial_batch(seg, t)

    def at_chord(self, s: float, distance: float, direction: int = -1) -> float:
        """Arc length s' behind (direction -1) or ahead (+1) of s (m) whose point is ``distance``
        m (Euclidean) from position(s). TrackRangeError if it would fall off the model."""
        if direction not in (-1, 1):
            raise RailLocalizationError(f"direction must be -1 or +1, got {direction!r}")
        if not distance > 0.0:
            raise RailLocalizationError(f"distance must be > 0 m, got {distance!r}")
        i, t = self._seg_t(float(s))
        x0, y0, z0, dx, dy, dz = self._point_deriv(i, t)
        lam0 = self._knots_l[i] + t
        # λ is close to arc length (chord parametrisation): start at λ0 ± distance / |P'|
        lam = lam0 + direction * distance / math.sqrt(dx * dx + dy * dy + dz * dz)
        end = self.lam_end
        for _ in range(60):
            lam = min(max(lam, 0.0), end)
            j, u = self._locate_lam(lam)
            x, y, z, dx, dy, dz = self._point_deriv(j, u)
            rx, ry, rz = x - x0, y - y0, z - z0
            r = math.sqrt(rx * rx + ry * ry + rz * rz)
            if r == 0.0:
                lam += direction * distance
                continue
            f = r - distance
            fp = (rx * dx + ry * dy + rz * dz) / r
            if fp * direction <= 0.0:  # chord not growing along direction: curled back
                fp = direction * math.sqrt(dx * dx + dy * dy + dz * dz)
            step = -f / fp
            new = lam + step
            if (new < 0.0 and lam == 0.0) or (new > end and lam == end):
                raise TrackRangeError(
                    f"{self.name}: no point {distance} m"
                    f" {'ahead of' if direction > 0 else 'behind'} s = {s} m"
                    f" within the model [0, {self.length!r}] m"
                )
            if abs(step) < NEWTON_TOLERANCE:
                lam = min(max(new, 0.0), end)
                break
            lam = new
        else:
            raise RailLocalizationError(f"{self.name}: at_chord did not converge at s = {s}")
        j, u = self._locate_lam(lam)
        return self._s_knots_l[j] + self._partial(self._Q[j].tolist(), u)

    # ------------------------------------------------------------- projection
    def closest(self, points: ArrayLike, *, lam_guess: float | None = None) -> RailProjection:
        """Closest rail point of (3,) or (N, 3) ECEF points (m) (paper Algorithm 1).

        Start points come from a k-d tree over samples every <= 5 m of the rail, refined by Newton
        on d(d²)/dλ across segments, clamped to the model. A single point may pass ``lam_guess``
        (λ near the answer) to skip the tree; otherwise a single point within 1 m of the
        previous single-point query warm-starts from its answer (valid unless another part of
        the rail passes that close, which a track does not).
        """
        p = np.asarray(points, dtype=float)
        if p.ndim == 1:
            if p.shape != (3,) or not all(math.isfinite(v) for v in p.tolist()):
                raise RailLocalizationError(f"expected a finite (3,) ECEF point, got {p!r}")
            return self._closest_one(p, lam_guess)
        if p.ndim != 2 or p.shape[1] != 3:
            raise RailLocalizationError(f"expected (N, 3) ECEF points, got shape {p.shape}")
        if not np.all(np.isfinite(p)):
            raise RailLocalizationError("points must be finite")
        seg, lam, P, D1, x = self._closest_batch(p)
        return self._projection_batch(seg, lam, P, D1, x)

    def project(self, points: ArrayLike) -> Any:
        """Arc length (m) of the closest rail point: (3,) → float, (N, 3) → (N,)."""
        p = np.asarray(points, dtype=float)
        if p.ndim == 1:
            return float(self.closest(p).s)
        if p.ndim != 2 or p.shape[1] != 3 or not np.all(np.isfinite(p)):
            raise RailLocalizationError(f"expected finite (N, 3) ECEF points, got {p.shape}")
        out = np.empty(len(p))
        order = self._spatial_order(p) if len(p) > CHUNK else np.arange(len(p))
        for i in range(0, len(p), CHUNK):
            idx = order[i : i + CHUNK]
            seg, lam, _, _, _ = self._closest_chunk(p[idx])
            out[idx] = self.s_knots[seg] + self._partial_batch(seg, lam - self.knots[seg])
        return out

    def _newton_one(
        self, x: float, y: float, z: float, lam: float
    ) -> tuple[int, float, float, tuple[float, float, float, float, float, float]]:
        """Scalar Newton on g(λ) = (P - x)·P' from λ (local frame).

        Returns (segment, t, squared distance, (P, P') at the answer)."""
        end = self.lam_end
        for _ in range(60):
            i, t = self._locate_lam(lam)
            a0, a1, a2, b0, b1, b2, c0, c1, c2, d0, d1, d2 = self._C12[i].tolist()
            X = ((a0 * t + b0) * t + c0) * t + d0
            Y = ((a1 * t + b1) * t + c1) * t + d1
            Z = ((a2 * t + b2) * t + c2) * t + d2
            px = (3.0 * a0 * t + 2.0 * b0) * t + c0
            py = (3.0 * a1 * t + 2.0 * b1) * t + c1
            pz = (3.0 * a2 * t + 2.0 * b2) * t + c2
            rx, ry, rz = X - x, Y - y, Z - z
            g = rx * px + ry * py + rz * pz
            n1 = px * px + py * py + pz * pz
            gp = n1 + rx * (6.0 * a0 * t + 2.0 * b0) + ry * (6.0 * a1 * t + 2.0 * b1) + rz * (
                6.0 * a2 * t + 2.0 * b2
            )
            if gp < 0.1 * n1:
                gp = n1  # Gauss–Newton where d² is not convex: always a descent direction
            hmax = max(self._h_l[i], 2.0 * SAMPLE_SPACING)
            step = min(max(-g / gp, -hmax), hmax)
            new = min(max(lam + step, 0.0), end)
            if abs(new - lam) < NEWTON_TOLERANCE:
                break
            lam = new
        return i, t, rx * rx + ry * ry + rz * rz, (X, Y, Z, px, py, pz)

    def _closest_one(self, p: FloatArray, lam_guess: float | None) -> RailProjection:
        o = self._o
        x, y, z = float(p[0]) - o[0], float(p[1]) - o[1], float(p[2]) - o[2]
        warm = self._warm
        result = None
        if lam_guess is not None:
            result = self._newton_one(x, y, z, min(max(float(lam_guess), 0.0), self.lam_end))
        elif warm is not None:
            wx, wy, wz, wd, wi, wt = warm
            delta = math.sqrt((x - wx) ** 2 + (y - wy) ** 2 + (z - wz) ** 2)
            if delta <= 1.0:
                result = self._newton_one(x, y, z, self._knots_l[wi] + wt)
                if math.sqrt(result[2]) > wd + delta + 1e-9:  # not the global minimum: search
                    result = None
        if result is None:
            d_sample, k = self._tree.query((x, y, z))
            k = int(k)
            lam0 = self._knots_l[int(self._sample_seg[k])] + float(self._sample_t[k])
            result = self._newton_one(x, y, z, lam0)
            if result[2] > d_sample * d_sample + 1e-12:  # Newton left the basin: exact fallback
                i, t, _ = _closest_quintic(self, np.array([x, y, z]), int(self._sample_seg[k]))
                P = self._point_deriv(i, t)
                result = (i, t, (P[0] - x) ** 2 + (P[1] - y) ** 2 + (P[2] - z) ** 2, P)
        i, t, d2, (X, Y, Z, dx, dy, dz) = result
        self._warm = (x, y, z, math.sqrt(d2), i, t)
        n = math.sqrt(dx * dx + dy * dy + dz * dz)
        tx, ty, tz = dx / n, dy / n, dz / n
        gx, gy, gz = X + o[0], Y + o[1], Z + o[2]
        sp, cp, sl, cl = geodetic_sincos(gx, gy, gz)
        ux, uy, uz = cp * cl, cp * sl, sp
        lx, ly, lz = uy * tz - uz * ty, uz * tx - ux * tz, ux * ty - uy * tx
        ln = math.sqrt(lx * lx + ly * ly + lz * lz)
        rx, ry, rz = x - X, y - Y, z - Z
        return RailProjection(
            s=np.float64(self._s_knots_l[i] + self._partial(self._Q[i].tolist(), t)),
            segment=i,
            lam=np.float64(self._knots_l[i] + t),
            point=np.array([gx, gy, gz]),
            distance=np.float64(math.sqrt(d2)),
            lateral=np.float64((rx * lx + ry * ly + rz * lz) / ln),
            vertical=np.float64(rx * ux + ry * uy + rz * uz),
        )

    def _closest_batch(
        self, p: FloatArray
    ) -> tuple[NDArray[np.intp], FloatArray, FloatArray, FloatArray, FloatArray]:
        """Chunks of _closest_chunk: small temporaries stay in cache and in the heap."""
        if len(p) <= CHUNK:
            return self._closest_chunk(p)
        order = self._spatial_order(p)
        parts = [self._closest_chunk(p[order[i : i + CHUNK]]) for i in range(0, len(p), CHUNK)]
        seg, lam, P, D1, x = (np.concatenate(z) for z in zip(*parts, strict=True))
        inv = np.empty_like(order)
        inv[order] = np.arange(len(order))
        return seg[inv], lam[inv], P[inv], D1[inv], x[inv]

    def _spatial_order(self, p: FloatArray) -> NDArray[np.intp]:
        """Order of points along the rail's widest axis: chunks then touch nearby parts of the
        tree and of the coefficient table (cache-friendly on long lines)."""
        span = self._tree.maxes - self._tree.mins
        return np.argsort(p[:, int(np.argmax(span))], kind="stable")

    def _closest_chunk(
        self, p: FloatArray
    ) -> tuple[NDArray[np.intp], FloatArray, FloatArray, FloatArray, FloatArray]:
        """Vectorised Newton from the nearest sample; returns seg, λ, P, P' (local), x (local)."""
        x = p - self.origin
        d_sample, k = self._tree.query(x)
        knots, end = self.knots, self.lam_end
        # one Gauss–Newton step on the sample's tangent gives Newton a close start
        D = self._sample_d1[k]
        g0 = np.einsum("ij,ij->i", x - self._tree.data[k], D) / np.einsum("ij,ij->i", D, D)
        hmax = self._sample_hmax[k]
        lam = np.clip(self._sample_lam[k] + np.clip(g0, -hmax, hmax), 0.0, end)
        seg = np.clip(np.searchsorted(knots, lam, side="right") - 1, 0, self.n_segments - 1)
        xs, ys, zs = x[:, 0].copy(), x[:, 1].copy(), x[:, 2].copy()
        act = np.arange(len(x))
        for it in range(60):
            if act.size == 0:
                break
            sa = seg[act] if it else seg
            la = lam[act] if it else lam.copy()
            t = la - knots[sa]
            C = self._C12[sa]
            g = np.zeros_like(t)
            n1 = np.zeros_like(t)
            curv = np.zeros_like(t)
            for ax, q in enumerate((xs, ys, zs)):
                a, b, c, d = C[:, ax], C[:, 3 + ax], C[:, 6 + ax], C[:, 9 + ax]
                r = ((a * t + b) * t + c) * t + d - (q[act] if it else q)
                d1 = (3.0 * a * t + 2.0 * b) * t + c
                g += r * d1
                n1 += d1 * d1
                curv += r * (6.0 * a * t + 2.0 * b)
            gp = n1 + curv
            newton = gp >= 0.1 * n1
            gp = np.where(newton, gp, n1)
            hm = np.maximum(self._h[sa], 2.0 * SAMPLE_SPACING)
            step = np.clip(-g / gp, -hm, hm)
            new = np.clip(la + step, 0.0, end)
            lam[act] = new
            moved = np.flatnonzero((new < knots[sa]) | (new > knots[sa + 1]))
            if moved.size:
                m = act[moved]
                seg[m] = np.clip(
                    np.searchsorted(knots, lam[m], side="right") - 1, 0, self.n_segments - 1
                )
            # Newton converges quadratically (error after a step ~ κ step²): a Newton step under
            # 1e-6 m leaves < 1e-11 m; Gauss–Newton steps converge linearly, so they must be tiny
            tol = np.where(newton & (step == new - la), 1e-6, NEWTON_TOLERANCE)
            act = act[np.abs(new - la) >= tol]
        t = lam - knots[seg]
        P = self._eval(seg, t, 0)
        D1 = self._eval(seg, t, 1)
        dist2 = np.einsum("ij,ij->i", P - x, P - x)
        bad = np.flatnonzero(dist2 > d_sample**2 + 1e-12)
        for j in bad:  # Newton left the basin of the nearest sample (rare): exact fallback
            i, tj, _ = _closest_quintic(self, x[j], int(self._sample_seg[k[j]]))
            seg[j], lam[j] = i, knots[i] + tj
            P[j] = self._eval(np.array([i]), np.array([tj]), 0)[0]
            D1[j] = self._eval(np.array([i]), np.array([tj]), 1)[0]
        return seg, lam, P, D1, x

    def _projection_batch(
        self, seg: NDArray[np.intp], lam: FloatArray, P: FloatArray, D1: FloatArray, x: FloatArray
    ) -> RailProjection:
        s = self.s_knots[seg] + self._partial_batch(seg, lam - self.knots[seg])
        point = P + self.origin
        T = D1 / np.linalg.norm(D1, axis=1, keepdims=True)
        up = geodetic_up(point)
        left = np.cross(up, T)
        left /= np.linalg.norm(left, axis=1, keepdims=True)
        r = x - P
        return RailProjection(
            s=s,
            segment=seg,
            lam=lam,
            point=point,
            distance=np.linalg.norm(r, axis=1),
            lateral=np.einsum("ij,ij->i", r, left),
            vertical=np.einsum("ij,ij->i", r, up),
        )


def _closest_quintic(rail: RailSpline, x: FloatArray, seg: int) -> tuple[int, float, float]:
    """Paper's exact solution on segments seg-1..seg+1: real roots of the quintic d(d²)/dλ = 0,
    plus the segment ends (domain check); x in the rail's local frame. Returns (seg, t, d²)."""
    best = (seg, 0.0, math.inf)
    for i in range(max(seg - 1, 0), min(seg + 2, rail.n_segments)):
        a, b, c, d = rail._C[i]
        h = rail._h_l[i]
        e = d - x
        # (P - x)·P' with P = a t³ + b t² + c t + e, P' = 3a t² + 2b t + c
        coeffs = [
            3 * a @ a,
            5 * a @ b,
            4 * a @ c + 2 * b @ b,
            3 * a @ e + 3 * b @ c,
            2 * b @ e + c @ c,
            c @ e,
        ]
        roots = np.roots(coeffs)
        cand = [0.0, h] + [
            float(r.real) for r in roots if abs(r.imag) < 1e-9 * max(1.0, h) and 0 <= r.real <= h
        ]
        for t in cand:
            P = ((a * t + b) * t + c) * t + e
            d2 = float(P @ P)
            if d2 < best[2]:
                best = (i, t, d2)
    return best


class _FastCubic:
    """A 1-D CubicSpline with a pure-Python scalar path (bisect + Horner) for value and slope."""

    def __init__(self, x: FloatArray, y: FloatArray):
        self.spline = CubicSpline(x, y, bc_type="not-a-knot")
        self.deriv = self.spline.derivative()
        self._x = x.tolist()
        self._c = np.ascontiguousarray(self.spline.c.T)
        self._n = len(x) - 1

    def value(self, v: float) -> float:
        i = min(max(bisect_right(self._x, v) - 1, 0), self._n - 1)
        a, b, c, d = self._c[i].tolist()
        t = v - self._x[i]
        return ((a * t + b) * t + c) * t + d

    def slope(self, v: float) -> float:
        i = min(max(bisect_right(self._x, v) - 1, 0), self._n - 1)
        a, b, c, _ = self._c[i].tolist()
        t = v - self._x[i]
        return (3.0 * a * t + 2.0 * b) * t + c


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
    ):
        """Assemble a model from two rails (see ``track_from_points`` for validated input)."""
        self.left = left
        self.right = right
        self.landmarks: tuple[Landmark, ...] = tuple(landmarks)
        self.survey_sigma = survey_sigma
        self.source = source
        self.length = left.length
        n = max(left.n_segments + 1, math.ceil(left.length / TABLE_SPACING) + 1)
        grid = np.linspace(0.0, left.length, n)
        proj = right.closest(left.position(grid))
        self._right_s = _FastCubic(grid, np.asarray(proj.s, dtype=float))
        self._right_lam = _FastCubic(grid, np.asarray(proj.lam, dtype=float))
        if self.landmarks:
            pos = np.array([lm.position for lm in self.landmarks], dtype=float)
            self.landmark_s: FloatArray = np.asarray(left.project(pos), dtype=float)
        else:
            self.landmark_s = np.zeros(0)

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
        """Whether track distances (m) lie within [0, length] (1e-9 m tolerance)."""
        return self.left.contains(s)

    def _check(self, s: ArrayLike) -> FloatArray:
        a = np.asarray(s, dtype=float)
        ok = self.left.contains(a)
        if not np.all(ok) or not np.all(np.isfinite(a)):
            bad = a[~np.asarray(ok)] if a.ndim else a
            raise self.left._range_error(bad.ravel()[0] if bad.size else a)
        return np.clip(a, 0.0, self.length)

    def _scalar(self, s: float) -> float:
        if not -S_TOLERANCE <= s <= self.length + S_TOLERANCE:
            raise self.left._range_error(s)
        return min(max(s, 0.0), self.length)

    def right_s(self, s_left: ArrayLike) -> Any:
        """Right-rail arc length (m) of the right-rail point closest to left.position(s_left)."""
        if isinstance(s_left, (float, int)):
            return self._right_s.value(self._scalar(float(s_left)))
        a = self._check(s_left)
        if a.ndim == 0:
            return self._right_s.value(float(a))
        return np.asarray(self._right_s.spline(a), dtype=float)

    def right_rate(self, s_left: ArrayLike) -> Any:
        """d right_s / d s_left (≈ 1 ± gauge × curvature): right increment = rate × left one."""
        if isinstance(s_left, (float, int)):
            return self._right_s.slope(self._scalar(float(s_left)))
        a = self._check(s_left)
        if a.ndim == 0:
            return self._right_s.slope(float(a))
        return np.asarray(self._right_s.deriv(a), dtype=float)

    def right_closest(self, s_left: float, point: ArrayLike) -> RailProjection:
        """Closest right-rail point to one (3,) ECEF point near the left-rail point at s_left
        (λ table as the initial guess: no tree search)."""
        guess = self._right_lam.value(self._scalar(float(s_left)))
        return self.right.closest(point, lam_guess=guess)


# ------------------------------------------------------------------ track files
_NUM = r"[-+]?(?:[0-9]+\.[0-9]*(?:[eE][-+][0-9]+)?|0|[1-9][0-9]*)"  # YAML 1.1 decimals
_ITEM = re.compile(rf"(\s*)-\s*\[\s*({_NUM})\s*,\s*({_NUM})\s*,\s*({_NUM})\s*\]\s*(?:#.*)?")
_KEYLINE = re.compile(r"(left_rail|right_rail):\s*(?:#.*)?")
_BLANK = re.compile(r"\s*(?:#.*)?")


def _parse_yaml(text: str, source: str) -> Any:
    """yaml.safe_load, with rail blocks in the plain ``- [x, y, z]`` form (as write_track writes
    them) read by a strict decimal-number grammar that gives what safe_load gives, ~30× faster."""
    lines = text.splitlines()
    fast: dict[str, FloatArray] = {}
    drop: set[int] = set()
    for key in ("left_rail", "right_rail"):
        starts = [i for i, ln in enumerate(lines) if _KEYLINE.fullmatch(ln) and ln.startswith(key)]
        if len(starts) != 1:
            continue
        rows: list[tuple[str, str, str]] = []
        indent: str | None = None
        j = starts[0] + 1
        ok = True
        while j < len(lines):
            ln = lines[j]
            if _BLANK.fullmatch(ln):
                j += 1
                continue
            m = _ITEM.fullmatch(ln)
            if m is None:
                if ln[:1] not in (" ", "\t", "-"):
                    break  # next top-level key
                ok = False
                break
            if indent is None:
                indent = m.group(1)
            elif m.group(1) != indent:
                ok = False
                break
            rows.append((m.group(2), m.group(3), m.group(4)))
            j += 1
        if ok and rows:
            fast[key] = np.array(rows, dtype=float)
            drop.update(range(starts[0] + 1, j))
            lines[starts[0]] = f"{key}: []"
    try:
        doc = yaml.load("\n".join(ln for i, ln in enumerate(lines) if i not in drop),
                        Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    except yaml.YAMLError as exc:
        raise TrackFileError(f"{source}: YAML does not parse ({exc})") from exc
    if isinstance(doc, dict):
        for key, arr in fast.items():
            doc[key] = arr
    return doc


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _points_from_yaml(value: Any, source: str, key: str) -> FloatArray:
    """Validate a YAML list of [x, y, z] (or a fast-parsed array) into (N, 3) floats."""
    if isinstance(value, np.ndarray):
        return value
    if not isinstance(value, list):
        raise TrackFileError(
            f"{source}: key '{key}': expected a list of [x, y, z] points,"
            f" got {type(value).__name__}"
        )
    for i, item in enumerate(value):
        if not (isinstance(item, list) and len(item) == 3 and all(_is_number(v) for v in item)):
            hint = ""
            if isinstance(item, list) and any(isinstance(v, str) for v in item):
                hint = " (YAML 1.1 reads e.g. 1e5 as a string: write 1.0e+5)"
            raise TrackFileError(
                f"{source}: key '{key}', point {i}: expected 3 numbers [x, y, z], got {item!r}"
                f"{hint}"
            )
    return np.array(value, dtype=float).reshape(-1, 3)


def _check_points(p: FloatArray, source: str, key: str, *, spacing: bool) -> None:
    if p.ndim != 2 or p.shape[1] != 3:
        raise TrackFileError(f"{source}: key '{key}': expected (N, 3) points, got shape {p.shape}")
    finite = np.isfinite(p).all(axis=1)
    if not finite.all():
        i = int(np.argmin(finite))
        raise TrackFileError(
            f"{source}: key '{key}', point {i}: expected finite numbers, got {p[i].tolist()!r}"
        )
    if len(p) < 4:
        raise TrackFileError(f"{source}: key '{key}': expected at least 4 points, got {len(p)}")
    if spacing:
        gaps = np.linalg.norm(np.diff(p, axis=0), axis=1)
        if np.any(gaps < MIN_POINT_SPACING):
            i = int(np.argmax(gaps < MIN_POINT_SPACING))
            raise TrackFileError(
                f"{source}: key '{key}', points {i} and {i + 1}: expected consecutive points at"
                f" least {MIN_POINT_SPACING * 1e3:g} mm apart, got {gaps[i] * 1e3:.6g} mm"
            )


def _as_landmarks(items: Iterable[Any], source: str, key: str = "landmarks") -> list[Landmark]:
    out: list[Landmark] = []
    seen: set[str] = set()
    for i, item in enumerate(items):
        if isinstance(item, Landmark):
            lid, pos = item.id, item.position
        elif isinstance(item, Mapping) and "id" in item and "position" in item:
            lid, pos = item["id"], item["position"]
        else:
            raise TrackFileError(
                f"{source}: key '{key}', landmark {i}: expected {{id: ..., position: [x, y, z]}},"
                f" got {item!r}"
            )
        if isinstance(lid, bool) or not isinstance(lid, (str, int)):
            raise TrackFileError(f"{source}: key '{key}', landmark {i}: id must be a string")
        lid = str(lid)
        if lid in seen:
            raise TrackFileError(f"{source}: key '{key}', landmark {i}: duplicate id {lid!r}")
        seen.add(lid)
        p = np.asarray(pos, dtype=object).ravel()
        if not (p.size == 3 and all(_is_number(v) for v in p.tolist())):
            raise TrackFileError(
                f"{source}: key '{key}', landmark {i} ({lid}): position: expected 3 numbers,"
                f" got {pos!r}"
            )
        q = p.astype(float)
        if not np.all(np.isfinite(q)):
            raise TrackFileError(
                f"{source}: key '{key}', landmark {i} ({lid}): position: expected finite numbers"
            )
        out.append(Landmark(id=lid, position=q))
    return out


_DR_MAX = 512  # stations up to which λ is chosen on the whole line (dense eigenproblem)
_DR_WINDOW = 256  # stations per window for choosing λ on longer lines
_DR_WINDOWS = 8  # windows, spread evenly along the line


def _reinsch_bands(x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Q's three nonzero diagonals (column j: rows j, j+1, j+2) and R's two (Green & Silverman
    §2.1) for the natural cubic spline on knots x: Q' f = R γ, γ the interior second derivatives."""
    h = np.diff(x)
    q0, q2 = 1.0 / h[:-1], 1.0 / h[1:]
    return q0, -q0 - q2, q2, np.stack([(h[:-1] + h[1:]) / 3.0, h[1:] / 6.0])


def _reinsch(x: FloatArray, y: FloatArray, lam: float) -> FloatArray:
    """Smoothing-spline fit f (n, m) minimising Σ|y - f|² + λ ∫|f''|² (natural cubic, knots x),
    by the Reinsch algorithm: (R + λ Q'Q) γ = Q'y, f = y - λ Q γ (banded, O(n))."""
    q0, q1, q2, r = _reinsch_bands(x)
    m = len(q0)
    ab = np.zeros((3, m))
    ab[2] = r[0] + lam * (q0 * q0 + q1 * q1 + q2 * q2)
    ab[1, 1:] = r[1, :-1] + lam * (q1[:-1] * q0[1:] + q2[:-1] * q1[1:])
    ab[0, 2:] = lam * q2[:-2] * q0[2:]
    qty = q0[:, None] * y[:-2] + q1[:, None] * y[1:-1] + q2[:, None] * y[2:]
    g = solveh_banded(ab, qty)
    qg = np.zeros_like(y)
    qg[:-2] += q0[:, None] * g
    qg[1:-1] += q1[:, None] * g
    qg[2:] += q2[:, None] * g
    return np.asarray(y - lam * qg, dtype=float)


def _ubre_lams(x: FloatArray, y: FloatArray, var: float, shared: bool) -> tuple[
    FloatArray, FloatArray, FloatArray
]:
    """λ minimising the unbiased risk estimate RSS(λ) + 2 var·edf(λ) (Mallows' C_p, noise
    variance ``var`` known), per column of y (n, m) or one shared by all; Demmler–Reinsch basis
    K = Q R⁻¹ Q' = U diag(k) U' (dense: n <= _DR_MAX). Returns (λ (m,), fit (n, m), edf (m,))."""
    q0, q1, q2, r = _reinsch_bands(x)
    n, m = len(x), len(q0)
    Q = np.zeros((n, m))
    j = np.arange(m)
    Q[j, j], Q[j + 1, j], Q[j + 2, j] = q0, q1, q2
    R = np.diag(r[0]) + np.diag(r[1, :-1], 1) + np.diag(r[1, :-1], -1)
    k, U = np.linalg.eigh(Q @ np.linalg.solve(R, Q.T))
    k = np.maximum(k, 0.0)
    z2 = (U.T @ y) ** 2  # (n, cols)
    k_lo = k[2] if n > 2 else k[-1]  # smallest non-null eigenvalue (null space: lines)
    grid = np.logspace(math.log10(1e-3 / k[-1]), math.log10(1e4 / max(k_lo, 1e-300)), 241)
    shrink = grid[:, None] * k[None, :] / (1.0 + grid[:, None] * k[None, :])  # (G, n): I - A
    edf = (1.0 - shrink).sum(axis=1)  # (G,)
    rss = (shrink**2) @ z2  # (G, cols)
    if shared:
        best = np.full(y.shape[1], int(np.argmin(rss.sum(axis=1) + 2.0 * var * y.shape[1] * edf)))
    else:
        best = np.argmin(rss + 2.0 * var * edf[:, None], axis=0)
    lams = grid[best]
    fit = U @ ((1.0 - shrink[best]).T * (U.T @ y))
    return lams, fit, edf[best]


def _smooth_columns(x: FloatArray, y: FloatArray, var: float, *, shared: bool) -> FloatArray:
    """Smoothing-spline fit (n, m) of each column of y over x, λ by the unbiased risk for noise
    variance ``var``. Longer lines: λ is the geometric median of the λ chosen on evenly spread
    windows of _DR_WINDOW stations, then one O(n) banded fit of the whole line."""
    if len(x) <= _DR_MAX:
        return _ubre_lams(x, y, var, shared)[1]
    starts = np.linspace(0, len(x) - _DR_WINDOW, _DR_WINDOWS).astype(int)
    lams = np.array([_ubre_lams(x[i:i + _DR_WINDOW], y[i:i + _DR_WINDOW], var, shared)[0]
                     for i in starts])  # (windows, m)
    lam = np.exp(np.median(np.log(lams), axis=0))
    if shared:
        return _reinsch(x, y, float(lam[0]))
    return np.column_stack([_reinsch(x, y[:, [c]], float(lam[c]))[:, 0] for c in range(len(lam))])


def _pair_right(left: FloatArray, right: FloatArray) -> FloatArray:
    """Right-rail points across from each left station: the surveyed ones when the survey is
    paired (same count, each pair across the track), else the closest points on the
    interpolating right-rail spline."""
    if len(left) == len(right):
        c = 0.5 * (left + right)
        t = np.gradient(c, axis=0)
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        gap = np.linalg.norm(np.diff(c, axis=0), axis=1)
        near = np.minimum(np.concatenate([gap[:1], gap]), np.concatenate([gap, gap[-1:]]))
        if np.all(np.abs(np.einsum("ij,ij->i", right - left, t)) < 0.25 * near):
            return right
    return np.asarray(RailSpline(right, name="right_rail").closest(left).point, dtype=float)


def _smooth_survey(
    left: FloatArray, right: FloatArray, sigma: float
) -> tuple[FloatArray, FloatArray]:
    """Smoothed rail stations (ECEF, m) from a survey with independent noise σ per coordinate.

    The centreline (mean of the rails, noise σ/√2) is smoothed per axis with one λ, and the
    rail-to-rail vector is split, in the frame of the smoothed centreline (horizontal tangent,
    left normal, geodetic up), into its along-track part, its length (gauge) and its up part
    (cross-level = cant), each smoothed on its own (noise √2σ); λ by the unbiased risk
    (Mallows' C_p) with that known noise. Rails are rebuilt as centreline ∓ half the vector.
    """
    o = left[0]
    lft = left - o
    rgt = _pair_right(left, right) - o
    c_raw = 0.5 * (lft + rgt)
    x = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c_raw, axis=0), axis=1))])
    # In ENU about the middle station: the horizontal axes share one λ (the fit does not depend
    # on the line's heading), the height (grades, long vertical curves) gets its own.
    B = enu_basis(c_raw[len(c_raw) // 2] + o)
    c_enu = c_raw @ B.T
    c_enu[:, :2] = _smooth_columns(x, c_enu[:, :2], 0.5 * sigma**2, shared=True)
    c_enu[:, 2:] = _smooth_columns(x, c_enu[:, 2:], 0.5 * sigma**2, shared=True)
    c = c_enu @ B
    cs = CubicSpline(x, c, axis=0, bc_type="natural")  # = the smoothing spline
    t = cs(x, 1)
    up = geodetic_up(c + o)
    nrm = np.cross(up, t)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    th = np.cross(nrm, up)
    d = rgt - lft
    lat_sign = -1.0 if np.median(np.einsum("ij,ij->i", d, nrm)) < 0.0 else 1.0
    comps = np.column_stack(
        [np.einsum("ij,ij->i", d, th), np.linalg.norm(d, axis=1), np.einsum("ij,ij->i", d, up)]
    )
    # Design cant follows horizontal curvature (equilibrium cant; ramps on the transitions):
    # regress the cross-level on it, then smooth what the curvature does not explain.
    # (not-a-knot: the natural spline's zero end curvature would bias the ends)
    nak = CubicSpline(x, c, axis=0)
    t1 = nak(x, 1)
    kappa = np.einsum("ij,ij->i", np.cross(t1, nak(x, 2)), up) / np.linalg.norm(t1, axis=1) ** 3
    kk = float(kappa @ kappa)
    gain = float(kappa @ comps[:, 2]) / kk if kk > 0.0 else 0.0
    comps[:, 2] -= gain * kappa
    a, g, cl = _smooth_columns(x, comps, 2.0 * sigma**2, shared=False).T
    cl = cl + gain * kappa
    lat = lat_sign * np.sqrt(np.maximum(g * g - a * a - cl * cl, 0.0))
    ds = a[:, None] * th + lat[:, None] * nrm + cl[:, None] * up
    return c - 0.5 * ds + o, c + 0.5 * ds + o


def track_from_points(
    left: ArrayLike,
    right: ArrayLike,
    *,
    landmarks: Iterable[Landmark | Mapping[str, Any]] = (),
    survey_sigma: float | None = None,
    source: str = "<memory>",
) -> TrackModel:
    """Build a validated TrackModel from (N, 3) ECEF rail points (m) and landmarks.

    ``survey_sigma`` (m, 1σ per coordinate): fit smoothing splines that honour that survey noise
    (and smooth the cant) instead of interpolating the points exactly.
    """
    pts = {}
    for key, value in (("left_rail", left), ("right_rail", right)):
        try:
            p = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise TrackFileError(f"{source}: key '{key}': expected (N, 3) numbers ({exc})") from exc
        _check_points(p, source, key, spacing=True)
        pts[key] = p
    sigma: float | None = None
    if survey_sigma is not None:
        if not (_is_number(survey_sigma) and math.isfinite(survey_sigma) and survey_sigma > 0):
            raise TrackFileError(
                f"{source}: key 'survey_sigma': expected a positive number of metres,"
                f" got {survey_sigma!r}"
            )
        sigma = float(survey_sigma)
    lm = _as_landmarks(landmarks, source)
    lp, rp = pts["left_rail"], pts["right_rail"]
    if sigma is not None:
        lp, rp = _smooth_survey(lp, rp, sigma)
    lrail = RailSpline(lp, name=f"{source}: left_rail")
    rrail = RailSpline(rp, name=f"{source}: right_rail", origin=lrail.origin)
    if abs(rrail.length - lrail.length) > MAX_LENGTH_MISMATCH * lrail.length:
        raise TrackFileError(
            f"{source}: keys 'left_rail' and 'right_rail': expected rail lengths within"
            f" {MAX_LENGTH_MISMATCH:.0%} of each other, got {lrail.length:.3f} m and"
            f" {rrail.length:.3f} m"
        )
    return TrackModel(lrail, rrail, landmarks=lm, survey_sigma=sigma, source=source)


def load_track(path: str | Path) -> TrackModel:
    """Load a track file (../shared/INTERFACE.md); TrackFileError names file, key and index."""
    src = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise TrackFileError(f"{src}: file not found (expected a YAML track file)") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise TrackFileError(f"{src}: cannot read the track file ({exc})") from exc
    doc = _parse_yaml(text, src)
    if not isinstance(doc, dict):
        raise TrackFileError(
            f"{src}: expected a mapping with keys crs, left_rail, right_rail, got"
            f" {type(doc).__name__}"
        )
    unknown = sorted(str(k) for k in doc if k not in _KEYS)
    if unknown:
        warnings.warn(f"{src}: ignoring unknown keys {unknown}", stacklevel=2)
    crs = doc.get("crs", ECEF_CRS)
    if crs is None:
        crs = ECEF_CRS
    if not isinstance(crs, str):
        raise TrackFileError(
            f"{src}: key 'crs': expected a CRS string such as EPSG:4978, got {crs!r}"
        )
    rails = {}
    for key in ("left_rail", "right_rail"):
        if key not in doc:
            raise TrackFileError(f"{src}: key '{key}': missing (expected a list of [x, y, z])")
        p = _points_from_yaml(doc[key], src, key)
        _check_points(p, src, key, spacing=False)
        rails[key] = p
    raw_lm = doc.get("landmarks") or []
    if not isinstance(raw_lm, list):
        raise TrackFileError(f"{src}: key 'landmarks': expected a list of {{id, position}}")
    lms = _as_landmarks(raw_lm, src)
    try:
        for key in rails:
            rails[key] = to_ecef(rails[key], crs)
        if lms:
            lpos = to_ecef(np.array([lm.position for lm in lms]), crs)
            lms = [Landmark(lm.id, q) for lm, q in zip(lms, lpos, strict=True)]
    except UnknownCRSError as exc:
        raise TrackFileError(f"{src}: key 'crs': expected a 3D CRS pyproj knows ({exc})") from exc
    sigma = doc.get("survey_sigma")
    return track_from_points(
        rails["left_rail"], rails["right_rail"], landmarks=lms, survey_sigma=sigma, source=src
    )


def _yaml_float(v: float) -> str:
    """repr of a float (round-trips exactly) in a form YAML 1.1 reads back as a float."""
    f = float(v)
    if not math.isfinite(f):
        raise TrackFileError(f"cannot write a non-finite coordinate {v!r}")
    r = repr(f)
    if "e" in r and "." not in r:
        r = r.replace("e", ".0e")
    return r


def write_track(
    path: str | Path,
    *,
    left: ArrayLike,
    right: ArrayLike,
    landmarks: Iterable[Landmark | Mapping[str, Any]] = (),
    crs: str = ECEF_CRS,
    survey_sigma: float | None = None,
) -> None:
    """Write a track file; coordinates (in ``crs``, always_xy order) at full float precision."""
    out = [f"crs: {json.dumps(str(crs))}"]
    for key, value in (("left_rail", left), ("right_rail", right)):
        p = np.asarray(value, dtype=float)
        _check_points(p, str(path), key, spacing=False)
        out.append(f"{key}:")
        out.extend(f"  - [{_yaml_float(a)}, {_yaml_float(b)}, {_yaml_float(c)}]" for a, b, c in p)
    lms = _as_landmarks(landmarks, str(path))
    if lms:
        out.append("landmarks:")
        for lm in lms:
            a, b, c = (_yaml_float(v) for v in lm.position)
            out.append(f"  - {{id: {json.dumps(lm.id)}, position: [{a}, {b}, {c}]}}")
    if survey_sigma is not None:
        out.append(f"survey_sigma: {_yaml_float(survey_sigma)}")
    Path(path).write_text("\n".join(out) + "\n", encoding="utf-8")
