"""One rail as a spline (paper §2, eq. 1–5, 10–11): not-a-knot cubic per ECEF axis over λ.

λ = cumulative chord length; the spline is ``scipy.interpolate.CubicSpline`` in a local frame
(ECEF minus an origin, for round-off). Arc length ``s`` (m) comes from a per-segment
Gauss–Legendre table whose order is chosen until the segment lengths converge; s → λ is a
safeguarded Newton bracketed by the segment's knots. Scalar calls take a pure-Python fast path
(Horner on the spline's coefficients, bisection on the knots); array calls are vectorised numpy.
All positions are ECEF (EPSG:4978), metres. `projection.RailSpline` adds closest points.
"""

from __future__ import annotations

import math
import warnings
from bisect import bisect_right
from typing import Any

import numpy as np
from numpy.polynomial.legendre import leggauss
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline

from rail_localization.errors import RailLocalizationError, TrackFileError, TrackRangeError
from rail_localization.track.constants import NEWTON_TOLERANCE, S_TOLERANCE
from rail_localization.track.workers import BIG_TEMPORARIES, each

FloatArray = NDArray[np.float64]

_GL_ORDERS = (4, 6, 8, 12, 16, 24, 32, 48, 64)
_ORDER_CHUNK = 65536  # segments per block when choosing the quadrature order
_BLOCK = 256  # segments per block of the scalar paths' cache of Python floats
_S_CHUNK = 65536  # arc lengths per block of the vectorised s → λ inversion


def _gl_rule(order: int) -> tuple[FloatArray, FloatArray]:
    """Gauss–Legendre nodes and weights mapped to [0, 1] (weights sum to 1)."""
    x, w = leggauss(order)
    return 0.5 * (x + 1.0), 0.5 * w


def qpoly(Q: FloatArray, u: FloatArray) -> FloatArray:
    """|dP/dλ|² (quartic, coefficients highest first per row of Q) at local parameters u.

    Horner, (((Q0 u + Q1) u + Q2) u + Q3) u + Q4, updated in place: the same roundings as
    the expression, one result array instead of eight temporaries (a quarter of the memory
    traffic on the long tables of a load)."""
    q = Q[..., 0] * u
    if not isinstance(q, np.ndarray) or q.ndim == 0:  # scalars: no buffer to update
        return (((q + Q[..., 1]) * u + Q[..., 2]) * u + Q[..., 3]) * u + Q[..., 4]
    q += Q[..., 1]
    q *= u
    q += Q[..., 2]
    q *= u
    q += Q[..., 3]
    q *= u
    q += Q[..., 4]
    return q


def qpoly_rows(Qt: FloatArray, u: FloatArray) -> FloatArray:
    """:func:`qpoly` with the coefficients on the leading axis (``Qt[k]`` the k-th, highest
    first, each broadcast against ``u``): contiguous rows, the same roundings, ~4× faster on
    the (order, n) quadrature grids than broadcasting strided columns."""
    q = Qt[0] * u
    if not isinstance(q, np.ndarray) or q.ndim == 0:
        return (((q + Qt[1]) * u + Qt[2]) * u + Qt[3]) * u + Qt[4]
    q += Qt[1]
    q *= u
    q += Qt[2]
    q *= u
    q += Qt[3]
    q *= u
    q += Qt[4]
    return q


def _gl_sum(q: FloatArray, w: FloatArray) -> FloatArray:
    """Σ_k w_k sqrt(max(q_k, 0)) of an (order, n) grid ``q`` (overwritten), by the same
    matrix product as on the (n, order) layout (its rows made contiguous first)."""
    return np.ascontiguousarray(_sqrt_pos(q).T) @ w


def row_norms(d: FloatArray) -> FloatArray:
    """Euclidean norms of the rows of an (N, 3) array: ``np.linalg.norm(d, axis=1)`` bit for
    bit (the same sum, x² + y² then + z², and square root) in column passes, ~2.5× faster."""
    q = d[:, 0] * d[:, 0]
    q += d[:, 1] * d[:, 1]
    q += d[:, 2] * d[:, 2]
    return np.sqrt(q, out=q)


def _sqrt_pos(q: FloatArray, floor: float = 0.0) -> FloatArray:
    """sqrt(max(q, floor)) of a temporary array ``q``, in place (q is overwritten)."""
    np.maximum(q, floor, out=q)
    return np.sqrt(q, out=q)


class ArcLengthSpline:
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
        chords = row_norms(np.diff(local, axis=0))
        if np.any(chords <= 0.0):
            i = int(np.argmin(chords))
            raise TrackFileError(f"{name}: points {i} and {i + 1} coincide")
        knots = np.concatenate([[0.0], np.cumsum(chords)])
        del chords
        n_seg = len(knots) - 1
        # one axis at a time into the table (the same coefficients as one 3-column spline, bit
        # for bit): no (4, N, 3) temporary and copy of it on long lines
        if n_seg < _ORDER_CHUNK:  # short: one 3-column spline (less per-call overhead)
            C = np.ascontiguousarray(
                CubicSpline(knots, local, axis=0, bc_type="not-a-knot").c.transpose(1, 0, 2)
            )
        else:
            C = np.empty((n_seg, 4, 3))  # a b c d of each segment
            local = np.ascontiguousarray(local.T)  # (3, N): contiguous axes fit ~15% faster
            for ax in range(3):
                with BIG_TEMPORARIES:  # ~130 B/point: one fit at a time on two threads
                    C[:, :, ax] = CubicSpline(knots, local[ax], bc_type="not-a-knot").c.T
        del local
        C.setflags(write=False)
        self.coefficients: FloatArray = C  # read-only (n_seg, 4, 3): a, b, c, d of each segment
        self._C12 = C.reshape(n_seg, 12)
        # scalar paths read coefficient rows as Python floats, converted per block of
        # _ROW_BLOCK segments on first use: per-call cost and memory independent of length
        self._blocks: dict[int, tuple[list[tuple[float, ...]], list[float], list[float]]] = {}
        h = np.diff(knots)
        self.gl_order, seg_len = self._choose_order(h)
        self._gx, self._gw = _gl_rule(self.gl_order)
        self._gl_pairs = tuple(zip(self._gx.tolist(), self._gw.tolist(), strict=True))
        self.knots: FloatArray = knots
        self.s_knots: FloatArray = np.concatenate([[0.0], np.cumsum(seg_len)])
        self.length = float(self.s_knots[-1])
        self.lam_end = float(knots[-1])
        self.n_segments = n_seg
        h.setflags(write=False)
        self.knot_spacing: FloatArray = h  # read-only (n_seg,): λ length of each segment, m
        self._h = h
        self._seg_len = seg_len
        # block starts for the scalar paths' two-level bisection (see _block)
        self._knots_coarse: list[float] = knots[:n_seg:_BLOCK].tolist()
        self._s_coarse: list[float] = self.s_knots[:n_seg:_BLOCK].tolist()
        # last (s, segment, t, record)
        self._cache: tuple[float, int, float, tuple[float, ...]] = (math.nan, 0, 0.0, ())
        # last segment found by λ and by s: (knot, next knot, segment, record); a query inside
        # it skips the bisection (the live node moves a few cm per update)
        self._lam_hint: tuple[float, float, int, tuple[float, ...]] = (1.0, 0.0, 0, ())
        self._s_hint: tuple[float, float, int, tuple[float, ...]] = (1.0, 0.0, 0, ())

    # ---------------------------------------------------------------- internals
    def _choose_order(self, h: FloatArray) -> tuple[int, FloatArray]:
        """Smallest Gauss–Legendre order whose segment lengths agree with the next order.

        Orders go in pairs (this one and the next) per pass over the segments, so the
        quartics of a block are computed once for both."""
        prev: FloatArray | None = None
        prev_order = _GL_ORDERS[0]
        lengths: dict[int, FloatArray] = {}
        for j, order in enumerate(_GL_ORDERS):
            if order not in lengths:  # a pass for this order and the next
                lengths = self._lengths(h, _GL_ORDERS[j : j + 2])
            L = lengths[order]
            if prev is not None and np.all(np.abs(L - prev) <= 1e-14 * h + 1e-15):
                return prev_order, prev
            prev, prev_order = L, order
        assert prev is not None
        warnings.warn(f"{self.name}: arc length quadrature did not converge", stacklevel=3)
        return prev_order, prev

    def _lengths(self, h: FloatArray, orders: tuple[int, ...]) -> dict[int, FloatArray]:
        """Segment lengths by Gauss–Legendre of each order, in blocks (bounded temporaries)."""
        rules = {order: _gl_rule(order) for order in orders}
        out = {order: np.empty_like(h) for order in orders}
        for a in range(0, len(h), _ORDER_CHUNK):
            hb = h[a : a + _ORDER_CHUNK]
            Qt = self._quartic_rows(slice(a, a + _ORDER_CHUNK))
            for order, (x, w) in rules.items():
                q = qpoly_rows(Qt, x[:, None] * hb[None, :])
                out[order][a : a + _ORDER_CHUNK] = hb * _gl_sum(q, w)
        return out

    def _quartic(self, seg: NDArray[np.intp] | slice) -> FloatArray:
        """|P'(t)|² of segments ``seg`` as quartics in t = λ − λ_i, (n, 5) highest first."""
        return self._quartic_rows(seg).T

    def _quartic_rows(self, seg: NDArray[np.intp] | slice) -> FloatArray:
        """|P'(t)|² of segments ``seg`` as quartics in t = λ − λ_i, (5, n): rows q0 … q4
        (highest first), from P'(t) = 3a t² + 2b t + c: computed when needed (40 B a segment
        not kept)."""
        C = self.coefficients[seg, :3] if isinstance(seg, np.ndarray) else self.coefficients[seg]
        a, b, c = C[:, 0], C[:, 1], C[:, 2]

        def dot(u: FloatArray, v: FloatArray) -> FloatArray:
            return np.einsum("ij,ij->i", u, v)

        return np.stack(
            [
                9 * dot(a, a),
                12 * dot(a, b),
                4 * dot(b, b) + 6 * dot(a, c),
                4 * dot(b, c),
                dot(c, c),
            ]
        )

    def _eval(self, seg: NDArray[np.intp], t: FloatArray, nu: int) -> FloatArray:
        """ν-th λ-derivative of the local-frame spline at (segment, t = λ - λ_seg), (N, 3)."""
        C = self.coefficients[seg]
        a, b, c, d = C[:, 0], C[:, 1], C[:, 2], C[:, 3]
        tt = t[:, None]
        # in place, the roundings of ((a t + b) t + c) t + d, (3a t + 2b) t + c, 6a t + 2b
        if nu == 0:
            v = a * tt
            v += b
            v *= tt
            v += c
            v *= tt
            v += d
            return v
        if nu == 1:
            v = 3.0 * a
            v *= tt
            v += 2.0 * b
            v *= tt
            v += c
            return v
        v = 6.0 * a
        v *= tt
        v += 2.0 * b
        return v

    def _eval_long(
        self, seg: NDArray[np.intp], t: FloatArray, nu: int, *, shift: bool, parallel: bool = False
    ) -> FloatArray:
        """:meth:`_eval` (+ the origin if ``shift``: ECEF) in blocks of `_S_CHUNK` points on
        long arrays: the gathered coefficients stay in cache, not a 96 B/point temporary;
        ``parallel``: the blocks on two threads (`workers.each`, the same results)."""
        if len(t) <= _S_CHUNK:
            v = self._eval(seg, t, nu)
            return v + self.origin if shift else v
        out = np.empty((len(t), 3))

        def block(a: int) -> None:
            v = self._eval(seg[a : a + _S_CHUNK], t[a : a + _S_CHUNK], nu)
            if shift:
                v += self.origin
            out[a : a + _S_CHUNK] = v

        each(block, range(0, len(t), _S_CHUNK), parallel=parallel)
        return out

    def _partial(self, q: tuple[float, ...], t: float) -> float:
        """Arc length from the segment start to t (scalar, Gauss–Legendre)."""
        q0, q1, q2, q3, q4 = q
        acc = 0.0
        for x, w in self._gl_pairs:
            u = t * x
            v = (((q0 * u + q1) * u + q2) * u + q3) * u + q4
            acc += w * math.sqrt(v if v > 0.0 else 0.0)
        return acc * t

    def _partial_batch(self, seg: NDArray[np.intp], t: FloatArray) -> FloatArray:
        return self._partial_q(self._quartic_rows(seg), t)

    def _partial_q(self, Qt: FloatArray, t: FloatArray) -> FloatArray:
        """Arc lengths from the segment starts to t, the segments' quartics (5, n) given."""
        return t * _gl_sum(qpoly_rows(Qt, self._gx[:, None] * t[None, :]), self._gw)

    def range_error(self, s: Any) -> TrackRangeError:
        """The error for a track distance ``s`` (m) outside [0, length] of this rail."""
        return TrackRangeError(
            f"{self.name}: track distance {s} m is outside [0, {self.length!r}] m of the model"
        )

    def _check_s(self, s: FloatArray) -> FloatArray:
        bad = (s < -S_TOLERANCE) | (s > self.length + S_TOLERANCE) | ~np.isfinite(s)
        if np.any(bad):
            raise self.range_error(s[bad][0])
        return np.clip(s, 0.0, self.length)

    def _seg_t(self, s: float) -> tuple[int, float]:
        """Scalar s → (segment, t): safeguarded Newton bracketed by the segment's knots."""
        i, t, _ = self._seg_tr(s)
        return i, t

    def _seg_tr(self, s: float) -> tuple[int, float, tuple[float, ...]]:
        """:meth:`_seg_t` and the segment's scalar record (see _block)."""
        cs, ci, ct, cr = self._cache
        if s == cs:
            return ci, ct, cr
        if not -S_TOLERANCE <= s <= self.length + S_TOLERANCE:
            raise self.range_error(s)
        s = min(max(s, 0.0), self.length)
        lo, hi, i, r = self._s_hint
        if not lo <= s < hi:
            i = self._seg_of(s, self._s_coarse, 2)
            i = min(max(i, 0), self.n_segments - 1)
            r = self._rec(i)
            sk = self._block(i // _BLOCK)[2]
            if sk[i % _BLOCK] <= s < sk[i % _BLOCK + 1]:
                self._s_hint = (sk[i % _BLOCK], sk[i % _BLOCK + 1], i, r)
        ds = s - r[13]
        h = r[14]
        L = r[15]
        if ds <= 0.0:
            t = 0.0
        elif ds >= L:
            t = h
        else:
            q = r[16:]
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
        self._cache = (s, i, t, r)
        return i, t, r

    def _seg_t_batch(
        self, s: FloatArray, *, parallel: bool = False
    ) -> tuple[NDArray[np.intp], FloatArray]:
        """Vectorised s → (segment, t), same safeguarded Newton as the scalar path, in blocks
        of `_S_CHUNK` (the quadrature's (N, order) temporaries stay small on long arrays);
        ``parallel``: the blocks on two threads (`workers.each`, the same results)."""
        s = self._check_s(s)
        if len(s) <= _S_CHUNK:
            return self._seg_t_block(s)
        seg = np.empty(len(s), dtype=np.intp)
        t = np.empty(len(s))

        def block(a: int) -> None:
            seg[a : a + _S_CHUNK], t[a : a + _S_CHUNK] = self._seg_t_block(s[a : a + _S_CHUNK])

        each(block, range(0, len(s), _S_CHUNK), parallel=parallel)
        return seg, t

    def _seg_t_block(self, s: FloatArray) -> tuple[NDArray[np.intp], FloatArray]:
        seg = np.clip(np.searchsorted(self.s_knots, s, side="right") - 1, 0, self.n_segments - 1)
        ds = s - self.s_knots[seg]
        h = self._h[seg]
        L = self._seg_len[seg]
        ds = np.clip(ds, 0.0, L)
        t = ds * h / L
        lo = np.zeros_like(t)
        hi = h.copy()
        act = np.flatnonzero((ds > 0.0) & (ds < L))
        Qs = self._quartic_rows(seg)
        for _ in range(60):
            if act.size == 0:
                break
            if act.size == len(t):  # every point still moving: no gathers
                Qa, ta, ds_a, lo_a, hi_a = Qs, t.copy(), ds, lo, hi
            else:
                Qa, ta, ds_a, lo_a, hi_a = Qs[:, act], t[act], ds[act], lo[act], hi[act]
            f = self._partial_q(Qa, ta) - ds_a
            pos = f > 0.0
            hi_a = np.where(pos, ta, hi_a)
            lo_a = np.where(pos, lo_a, ta)
            hi[act] = hi_a
            lo[act] = lo_a
            v = _sqrt_pos(qpoly_rows(Qa, ta), 1e-300)
            tn = ta - f / v
            mid = 0.5 * (lo_a + hi_a)
            tn = np.where((tn < lo_a) | (tn > hi_a), mid, tn)
            t[act] = tn
            act = act[np.abs(tn - ta) >= NEWTON_TOLERANCE]
        return seg, t

    def _point_deriv(self, i: int, t: float) -> tuple[float, float, float, float, float, float]:
        """Local-frame position and dP/dλ at (segment, t), scalar Horner."""
        a0, a1, a2, b0, b1, b2, c0, c1, c2, d0, d1, d2 = self._rec(i)[:12]
        return (
            ((a0 * t + b0) * t + c0) * t + d0,
            ((a1 * t + b1) * t + c1) * t + d1,
            ((a2 * t + b2) * t + c2) * t + d2,
            (3.0 * a0 * t + 2.0 * b0) * t + c0,
            (3.0 * a1 * t + 2.0 * b1) * t + c1,
            (3.0 * a2 * t + 2.0 * b2) * t + c2,
        )

    def _block(self, b: int) -> tuple[list[tuple[float, ...]], list[float], list[float]]:
        """Segments b·_BLOCK … of the scalar paths as Python floats, converted on first use
        (a few blocks kept): per segment (a0 a1 a2 b0 … d2, λ_i, s_i, h_i, L_i, q0 … q4), and
        the block's knots and s at knots (one more than its segments) for bisection. Per-call
        cost and memory do not grow with the line's length."""
        got = self._blocks.get(b)
        if got is None:
            lo, hi = b * _BLOCK, min((b + 1) * _BLOCK, self.n_segments)
            table = np.column_stack(
                [
                    self._C12[lo:hi],
                    self.knots[lo:hi],
                    self.s_knots[lo:hi],
                    self._h[lo:hi],
                    self._seg_len[lo:hi],
                    self._quartic(slice(lo, hi)),
                ]
            )
            got = (
                [tuple(r) for r in table.tolist()],
                self.knots[lo : hi + 1].tolist(),
                self.s_knots[lo : hi + 1].tolist(),
            )
            if len(self._blocks) >= 4:
                self._blocks.clear()
            self._blocks[b] = got
        return got

    def _rec(self, i: int) -> tuple[float, ...]:
        """Scalar record of segment i (0 <= i < n_segments), see _block."""
        return self._block(i // _BLOCK)[0][i % _BLOCK]

    def _seg_of(self, v: float, coarse: list[float], which: int) -> int:
        """bisect_right(knots or s_knots, v) - 1 (``which`` 1 or 2), in two levels."""
        b = min(max(bisect_right(coarse, v) - 1, 0), len(coarse) - 1)
        return b * _BLOCK + bisect_right(self._block(b)[which], v) - 1

    def _locate_lam(self, lam: float) -> tuple[int, float]:
        """λ → (segment, t = λ − λ_i): bisect_right(knots, λ) − 1 clamped to a segment."""
        lo, hi, i, _ = self._lam_hint
        if lo <= lam < hi:
            return i, lam - lo
        i, r = self._find_lam(lam)
        return i, lam - r[12]

    def _locate_rec(self, lam: float) -> tuple[tuple[float, ...], float]:
        """The scalar record (see _block) of λ's segment and t = λ − λ_i."""
        lo, hi, _, r = self._lam_hint
        if lo <= lam < hi:
            return r, lam - lo
        _, r = self._find_lam(lam)
        return r, lam - r[12]

    def _find_lam(self, lam: float) -> tuple[int, tuple[float, ...]]:
        i = min(max(self._seg_of(lam, self._knots_coarse, 1), 0), self.n_segments - 1)
        r = self._rec(i)
        kn = self._block(i // _BLOCK)[1]
        lo, hi = kn[i % _BLOCK], kn[i % _BLOCK + 1]
        if lo <= lam < hi:  # (not when clamped)
            self._lam_hint = (lo, hi, i, r)
        return i, r

    # ------------------------------------------------------------------ public
    def contains(self, s: ArrayLike) -> bool | NDArray[np.bool_]:
        """Whether track distances (m) lie in [0, length] (within S_TOLERANCE = 1 µm)."""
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
        return self.positions(np.asarray(s, dtype=float).ravel())

    def positions(self, s: FloatArray, *, parallel: bool = False) -> FloatArray:
        """:meth:`position` of an (N,) array of arc lengths (m) → (N, 3) ECEF; ``parallel``:
        its blocks on two threads (`workers`; the same values bit for bit)."""
        seg, tb = self._seg_t_batch(s, parallel=parallel)
        return self._eval_long(seg, tb, 0, shift=True, parallel=parallel)

    def tangent(self, s: ArrayLike) -> FloatArray:
        """Unit tangent (towards increasing s) at arc length s (m): float → (3,), array → (N, 3)."""
        if np.ndim(s) == 0:
            return self.position_tangent(float(s))[1]  # type: ignore[arg-type]
        seg, t = self._seg_t_batch(np.asarray(s, dtype=float).ravel())
        d = self._eval_long(seg, t, 1, shift=False)
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def position_tangent(self, s: float) -> tuple[FloatArray, FloatArray]:
        """Fast scalar path: ECEF point (3,) and unit tangent (3,) at arc length s (m)."""
        x, y, z, tx, ty, tz = self.position_tangent_floats(s)
        return np.array([x, y, z]), np.array([tx, ty, tz])

    def position_tangent_floats(self, s: float) -> tuple[float, float, float, float, float, float]:
        """:meth:`position_tangent` as six Python floats (x, y, z ECEF m, unit tangent), for
        pure-Python callers (the pose solver): no arrays built."""
        _, t, r = self._seg_tr(float(s))
        a0, a1, a2, b0, b1, b2, c0, c1, c2, d0, d1, d2 = r[:12]
        dx = (3.0 * a0 * t + 2.0 * b0) * t + c0
        dy = (3.0 * a1 * t + 2.0 * b1) * t + c1
        dz = (3.0 * a2 * t + 2.0 * b2) * t + c2
        n = math.sqrt(dx * dx + dy * dy + dz * dz)
        o = self._o
        return (
            ((a0 * t + b0) * t + c0) * t + d0 + o[0],
            ((a1 * t + b1) * t + c1) * t + d1 + o[1],
            ((a2 * t + b2) * t + c2) * t + d2 + o[2],
            dx / n,
            dy / n,
            dz / n,
        )

    def lam_of_s(self, s: ArrayLike) -> Any:
        """Spline parameter λ (m) of arc length s (m); float → float, array → (N,)."""
        if np.ndim(s) == 0:
            i, t = self._seg_t(float(s))  # type: ignore[arg-type]
            return self._rec(i)[12] + t
        seg, tb = self._seg_t_batch(np.asarray(s, dtype=float).ravel())
        return self.knots[seg] + tb

    def eval_local(self, lam: float) -> tuple[float, ...]:
        """Scalar fast path at λ (no range check): P − origin, dP/dλ, d²P/dλ² as 9 floats
        (x, y, z of each), by Horner on the spline's own coefficients (~1 µs)."""
        r, t = self._locate_rec(lam)
        a0, a1, a2, b0, b1, b2, c0, c1, c2, d0, d1, d2 = r[:12]
        return (
            ((a0 * t + b0) * t + c0) * t + d0,
            ((a1 * t + b1) * t + c1) * t + d1,
            ((a2 * t + b2) * t + c2) * t + d2,
            (3.0 * a0 * t + 2.0 * b0) * t + c0,
            (3.0 * a1 * t + 2.0 * b1) * t + c1,
            (3.0 * a2 * t + 2.0 * b2) * t + c2,
            6.0 * a0 * t + 2.0 * b0,
            6.0 * a1 * t + 2.0 * b1,
            6.0 * a2 * t + 2.0 * b2,
        )

    def eval_local_batch(self, lam: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Vectorised :meth:`eval_local` (same arithmetic): P − origin, dP/dλ, d²P/dλ², (3, N)."""
        i = np.clip(np.searchsorted(self.knots, lam, side="right") - 1, 0, self.n_segments - 1)
        t = lam - self.knots[i]
        out = np.empty((3, 3, len(t)))
        C = self.coefficients
        for ax in range(3):
            a, b, c, d = (np.take(C[:, j, ax], i) for j in range(4))
            out[0, ax] = ((a * t + b) * t + c) * t + d
            out[1, ax] = (3.0 * a * t + 2.0 * b) * t + c
            out[2, ax] = 6.0 * a * t + 2.0 * b
        return out[0], out[1], out[2]

    def eval_lam(self, lam: ArrayLike, nu: int = 0) -> FloatArray:
        """ECEF point (``nu=0``, m) or ν-th λ-derivative of the spline at λ (m, clamped to
        [0, λ_end]): (N,) → (N, 3). Vectorised; no arc-length inversion."""
        if nu not in (0, 1, 2, 3):
            raise RailLocalizationError(f"derivative order must be 0..3, got {nu!r}")
        a = np.clip(np.asarray(lam, dtype=float), 0.0, self.lam_end)
        shape = a.shape
        a = a.ravel()
        seg = np.clip(np.searchsorted(self.knots, a, side="right") - 1, 0, self.n_segments - 1)
        t = a - self.knots[seg]
        if nu == 3:
            return (6.0 * self.coefficients[seg, 0]).reshape(*shape, 3)
        return self._eval_long(seg, t, nu, shift=nu == 0).reshape(*shape, 3)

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
            r = self._rec(i)
            return r[13] + self._partial(r[16:], t)
        a = np.clip(a.ravel(), 0.0, self.lam_end)
        seg = np.clip(np.searchsorted(self.knots, a, side="right") - 1, 0, self.n_segments - 1)
        t = a - self.knots[seg]
        if len(t) <= _S_CHUNK:
            return self.s_knots[seg] + self._partial_batch(seg, t)
        out = np.empty(len(t))  # in blocks: the quadrature grids stay in cache
        for i in range(0, len(t), _S_CHUNK):
            sg = seg[i : i + _S_CHUNK]
            out[i : i + _S_CHUNK] = self.s_knots[sg] + self._partial_batch(sg, t[i : i + _S_CHUNK])
        return out

    def at_chord(self, s: float, distance: float, direction: int = -1) -> float:
        """Arc length s' behind (direction -1) or ahead (+1) of s (m) whose point is ``distance``
        m (Euclidean) from position(s). TrackRangeError if it would fall off the model."""
        if direction not in (-1, 1):
            raise RailLocalizationError(f"direction must be -1 or +1, got {direction!r}")
        if not distance > 0.0:
            raise RailLocalizationError(f"distance must be > 0 m, got {distance!r}")
        i, t = self._seg_t(float(s))
        x0, y0, z0, dx, dy, dz = self._point_deriv(i, t)
        lam0 = self._rec(i)[12] + t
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
        rec = self._rec(j)
        return rec[13] + self._partial(rec[16:], u)
