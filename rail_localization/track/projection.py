"""Closest rail point (paper Algorithm 1): k-d tree start points, Newton on d(d²)/dλ.

Start points come from a k-d tree (``scipy.spatial.cKDTree``) over samples every
<= ``SAMPLE_SPACING`` of λ: coarse on purpose, a small tree stays in cache so long lines
project as fast as short ones. A scalar Newton (warm-started from the previous query) serves
single points; batches run a vectorised Newton in chunks ordered along the rail. Where Newton
leaves the basin of its start, the paper's exact quintic on the neighbouring segments decides.
`RailSpline` = `spline.ArcLengthSpline` + the tree, the samples and these queries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from rail_localization.errors import RailLocalizationError
from rail_localization.geodesy import geodetic_sincos, geodetic_up
from rail_localization.track.constants import (
    CHUNK,
    MAX_SAMPLES,
    NEWTON_TOLERANCE,
    SAMPLE_SPACING,
)
from rail_localization.track.spline import ArcLengthSpline
from rail_localization.track.workers import each

FloatArray = NDArray[np.float64]

_ANCHOR_STEP = 32  # points per k-d tree query in project_s_lam_along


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


class RailSpline(ArcLengthSpline):
    """One rail: the arc-length spline of `spline` plus closest-point queries (k-d tree starts)."""

    def __init__(
        self, points: ArrayLike, *, name: str = "rail", origin: ArrayLike | None = None
    ) -> None:
        """Build the spline through (N, 3) ECEF points (m), N >= 4, distinct consecutive points,
        and the k-d tree over samples every <= SAMPLE_SPACING in λ (projection start points)."""
        super().__init__(points, name=name, origin=origin)
        knots, h = self.knots, self.knot_spacing
        self._warm: tuple[float, float, float, float, int, float] | None = None
        # ^ last single-point answer (x, y, z, distance, segment, t)
        # (capped on very long lines: at least two per knot, else MAX_SAMPLES)
        n_samp = max(2, math.ceil(knots[-1] / SAMPLE_SPACING) + 1)
        n_samp = min(n_samp, max(MAX_SAMPLES, 2 * (self.n_segments + 1)))
        lam_s = np.linspace(0.0, knots[-1], n_samp)
        seg = np.clip(np.searchsorted(knots, lam_s, side="right") - 1, 0, self.n_segments - 1)
        t = lam_s - knots[seg]
        self._sample_seg = seg
        self._sample_t = t
        self._sample_lam = knots[seg] + t
        self._sample_d1 = self._eval_long(seg, t, 1, shift=False)
        self._sample_hmax = np.maximum(h[seg], 2.0 * SAMPLE_SPACING)
        self._tree = cKDTree(self._eval_long(seg, t, 0, shift=False))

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
        return self.project_s_lam(p)[0]

    def project_s_lam(self, points: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Arc length s (m) and spline parameter λ (m) of the closest rail points of (N, 3)
        ECEF points, in chunks (memory bounded by CHUNK, not by N)."""
        p = np.asarray(points, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3 or not np.all(np.isfinite(p)):
            raise RailLocalizationError(f"expected finite (N, 3) ECEF points, got {p.shape}")
        out = np.empty(len(p))
        out_lam = np.empty(len(p))
        order = self._spatial_order(p) if len(p) > CHUNK else np.arange(len(p))
        for i in range(0, len(p), CHUNK):
            idx = order[i : i + CHUNK]
            seg, lam, _, _, _ = self._closest_chunk(p[idx], need_d1=False)
            out[idx] = self.s_knots[seg] + self._partial_batch(seg, lam - self.knots[seg])
            out_lam[idx] = lam
        return out, out_lam

    def project_s_lam_along(
        self, points: ArrayLike, *, parallel: bool = False
    ) -> tuple[FloatArray, FloatArray]:
        """:meth:`project_s_lam` of (N, 3) ECEF points that follow this rail in order (e.g. the
        other rail's stations): every `_ANCHOR_STEP`-th point through the k-d tree, the others
        by Newton from λ interpolated between their anchors; an answer outside its anchors' λ
        (not where the walk along the rail says) is redone through the tree. The same answers
        to Newton's tolerance (~1e-11 m), without a tree query per point. ``parallel``: the
        chunks on two threads (`workers.each`; the same values bit for bit)."""
        p = np.asarray(points, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3 or not np.all(np.isfinite(p)):
            raise RailLocalizationError(f"expected finite (N, 3) ECEF points, got {p.shape}")
        n = len(p)
        anchors = np.unique(np.append(np.arange(0, n, _ANCHOR_STEP), n - 1))
        if n < 4 * _ANCHOR_STEP:
            return self.project_s_lam(p)
        s_a, lam_a = self.project_s_lam(p[anchors])
        if np.any(np.diff(lam_a) < 0.0):  # not a walk along this rail
            return self.project_s_lam(p)
        out_s = np.empty(n)
        out_lam = np.empty(n)
        knots = self.knots
        redo: dict[int, NDArray[np.intp]] = {}

        def chunk(a: int) -> None:
            b = min(a + CHUNK, n)
            i = np.arange(a, b)
            lam = np.interp(i, anchors, lam_a)
            seg = self._newton_batch(p[a:b] - self.origin, lam)
            out_lam[a:b] = lam
            out_s[a:b] = self.s_knots[seg] + self._partial_batch(seg, lam - knots[seg])
            # each answer between its anchors' answers (1 µm slack)
            j = np.clip(np.searchsorted(anchors, i, side="right") - 1, 0, len(anchors) - 2)
            redo[a] = i[(lam < lam_a[j] - 1e-6) | (lam > lam_a[j + 1] + 1e-6)]

        each(chunk, range(0, n, CHUNK), parallel=parallel)
        out_s[anchors], out_lam[anchors] = s_a, lam_a  # as the tree gave them
        off = np.setdiff1d(np.concatenate([redo[a] for a in sorted(redo)]), anchors)
        if len(off):
            out_s[off], out_lam[off] = self.project_s_lam(p[off])
        return out_s, out_lam

    def _newton_one(
        self, x: float, y: float, z: float, lam: float
    ) -> tuple[int, float, float, tuple[float, float, float, float, float, float]]:
        """Scalar Newton on g(λ) = (P - x)·P' from λ (local frame).

        Returns (segment, t, squared distance, (P, P') at the answer)."""
        end = self.lam_end
        for _ in range(60):
            i, t = self._locate_lam(lam)
            r = self._rec(i)
            a0, a1, a2, b0, b1, b2, c0, c1, c2, d0, d1, d2 = r[:12]
            X = ((a0 * t + b0) * t + c0) * t + d0
            Y = ((a1 * t + b1) * t + c1) * t + d1
            Z = ((a2 * t + b2) * t + c2) * t + d2
            px = (3.0 * a0 * t + 2.0 * b0) * t + c0
            py = (3.0 * a1 * t + 2.0 * b1) * t + c1
            pz = (3.0 * a2 * t + 2.0 * b2) * t + c2
            rx, ry, rz = X - x, Y - y, Z - z
            g = rx * px + ry * py + rz * pz
            n1 = px * px + py * py + pz * pz
            gp = (
                n1
                + rx * (6.0 * a0 * t + 2.0 * b0)
                + ry * (6.0 * a1 * t + 2.0 * b1)
                + rz * (6.0 * a2 * t + 2.0 * b2)
            )
            if gp < 0.1 * n1:
                gp = n1  # Gauss–Newton where d² is not convex: always a descent direction
            hmax = max(r[14], 2.0 * SAMPLE_SPACING)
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
                result = self._newton_one(x, y, z, self._rec(wi)[12] + wt)
                if math.sqrt(result[2]) > wd + delta + 1e-9:  # not the global minimum: search
                    result = None
        if result is None:
            d_sample, k = self._tree.query((x, y, z))
            k = int(k)
            lam0 = self._rec(int(self._sample_seg[k]))[12] + float(self._sample_t[k])
            result = self._newton_one(x, y, z, lam0)
            if result[2] > d_sample * d_sample + 1e-12:  # Newton left the basin: exact fallback
                i, t, _ = _closest_quintic(self, np.array([x, y, z]), int(self._sample_seg[k]))
                P = self._point_deriv(i, t)
                result = (i, t, (P[0] - x) ** 2 + (P[1] - y) ** 2 + (P[2] - z) ** 2, P)
        i, t, d2, (X, Y, Z, dx, dy, dz) = result
        rec = self._rec(i)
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
            s=np.float64(rec[13] + self._partial(rec[16:], t)),
            segment=i,
            lam=np.float64(rec[12] + t),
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
        self, p: FloatArray, *, need_d1: bool = True
    ) -> tuple[NDArray[np.intp], FloatArray, FloatArray, FloatArray, FloatArray]:
        """Vectorised Newton from the nearest sample; returns seg, λ, P, P' (local; empty
        unless ``need_d1``), x (local)."""
        x = p - self.origin
        d_sample, k = self._tree.query(x)
        knots, end = self.knots, self.lam_end
        # one Gauss–Newton step on the sample's tangent gives Newton a close start
        D = self._sample_d1[k]
        g0 = np.einsum("ij,ij->i", x - self._tree.data[k], D) / np.einsum("ij,ij->i", D, D)
        hmax = self._sample_hmax[k]
        lam = np.clip(self._sample_lam[k] + np.clip(g0, -hmax, hmax), 0.0, end)
        seg = self._newton_batch(x, lam, self._sample_seg[k])
        t = lam - knots[seg]
        P = self._eval(seg, t, 0)
        D1 = self._eval(seg, t, 1) if need_d1 else np.empty((0, 3))
        dist2 = np.einsum("ij,ij->i", P - x, P - x)
        bad = np.flatnonzero(dist2 > d_sample**2 + 1e-12)
        for j in bad:  # Newton left the basin of the nearest sample (rare): exact fallback
            i, tj, _ = _closest_quintic(self, x[j], int(self._sample_seg[k[j]]))
            seg[j], lam[j] = i, knots[i] + tj
            P[j] = self._eval(np.array([i]), np.array([tj]), 0)[0]
            if need_d1:
                D1[j] = self._eval(np.array([i]), np.array([tj]), 1)[0]
        return seg, lam, P, D1, x

    def _newton_batch(
        self, x: FloatArray, lam: FloatArray, near: NDArray[np.intp] | None = None
    ) -> NDArray[np.intp]:
        """Vectorised Newton on d(d²)/dλ = 0 across segments from λ starts ``lam`` (updated in
        place) for local-frame points ``x`` (N, 3); returns the segments of the answers.
        ``near``: segments to try first for the starts (the search only where they miss)."""
        knots, end = self.knots, self.lam_end
        if near is None:
            seg = np.clip(np.searchsorted(knots, lam, side="right") - 1, 0, self.n_segments - 1)
        else:
            seg = near.copy()
            miss = np.flatnonzero((lam < knots[seg]) | (lam >= knots[seg + 1]))
            seg[miss] = np.clip(
                np.searchsorted(knots, lam[miss], side="right") - 1, 0, self.n_segments - 1
            )
        xt = np.ascontiguousarray(x.T)  # (3, N): the points' x, y, z as rows
        act = np.arange(len(x))
        for it in range(60):
            if act.size == 0:
                break
            sa = seg[act] if it else seg
            la = lam[act] if it else lam.copy()
            t = la - knots[sa]
            C = np.ascontiguousarray(self._C12[sa].T)  # (12, n): rows a0 a1 a2 b0 … d2
            g = np.zeros_like(t)
            n1 = np.zeros_like(t)
            curv = np.zeros_like(t)
            r, d1, e, b2 = (np.empty_like(t) for _ in range(4))
            for ax in range(3):
                a, b, c, d = C[ax], C[3 + ax], C[6 + ax], C[9 + ax]
                # in place, the roundings of r = ((a t + b) t + c) t + d - q,
                # d1 = (3a t + 2b) t + c, e = r (6a t + 2b)
                np.multiply(a, t, out=r)
                r += b
                r *= t
                r += c
                r *= t
                r += d
                r -= xt[ax, act] if it else xt[ax]
                np.multiply(b, 2.0, out=b2)
                np.multiply(a, 3.0, out=d1)
                d1 *= t
                d1 += b2
                d1 *= t
                d1 += c
                np.multiply(a, 6.0, out=e)
                e *= t
                e += b2
                e *= r
                g += np.multiply(r, d1, out=r)
                n1 += np.multiply(d1, d1, out=d1)
                curv += e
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
        return seg

    def _projection_batch(
        self,
        seg: NDArray[np.intp],
        lam: FloatArray,
        P: FloatArray,
        D1: FloatArray,
        x: FloatArray,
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
        a, b, c, d = rail.coefficients[i]
        h = float(rail.knot_spacing[i])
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
