"""The paper's way (reference for bench_track): proportional λ iteration with
scipy.integrate.quad for s → λ (Algorithm 2), np.roots on the quintic for projection
(Algorithm 1, nearest control point and its two adjacent segments)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import quad
from scipy.interpolate import CubicSpline
from scipy.spatial import cKDTree


class PaperRail:
    """One rail as in the paper: CubicSpline per axis over cumulative chord λ."""

    def __init__(self, points: ArrayLike, *, threshold: float = 1e-10, gain: float = 1.0):
        p = np.asarray(points, dtype=float)
        self.origin = p[0].copy()
        local = p - self.origin
        lam = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(local, axis=0), axis=1))])
        self.knots = lam
        self.spline = CubicSpline(lam, local, axis=0, bc_type="not-a-knot")
        self.deriv = self.spline.derivative()
        self.threshold, self.gain = threshold, gain
        self.seg_len = np.array([self._arc(lam[i], lam[i + 1]) for i in range(len(lam) - 1)])
        self.s_knots = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self.tree = cKDTree(local)
        self.lam_v, self.s_v = 0.0, 0.0  # the state Algorithm 2 carries between calls

    def _arc(self, a: float, b: float) -> float:
        return float(quad(lambda u: np.linalg.norm(self.deriv(u)), a, b, epsabs=1e-13)[0])

    def position_tangent(self, s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Algorithm 2 from the previous state, then the spline and its derivative."""
        lam, ds = self.lam_v, self.s_v
        error = s - ds
        for _ in range(1000):
            if abs(error) <= self.threshold:
                break
            new = float(np.clip(lam + self.gain * error, 0.0, self.knots[-1]))
            ds += self._arc(lam, new)
            lam = new
            error = s - ds
        self.lam_v, self.s_v = lam, ds
        d = self.deriv(lam)
        return self.spline(lam) + self.origin, d / np.linalg.norm(d)

    def project(self, point: ArrayLike) -> float:
        """Algorithm 1: nearest control point, quintic roots on its two segments, domain check."""
        x = np.asarray(point, dtype=float) - self.origin
        _, r = self.tree.query(x)
        best = (np.inf, 0.0)
        for i in (r - 1, r):
            if not 0 <= i < len(self.knots) - 1:
                continue
            a, b, c, d = (self.spline.c[k, i] for k in range(4))
            e = d - x
            coeffs = [
                3 * a @ a,
                5 * a @ b,
                4 * a @ c + 2 * b @ b,
                3 * a @ e + 3 * b @ c,
                2 * b @ e + c @ c,
                c @ e,
            ]
            h = self.knots[i + 1] - self.knots[i]
            cands = [0.0, h] + [
                z.real for z in np.roots(coeffs) if abs(z.imag) < 1e-9 and 0.0 <= z.real <= h
            ]
            for t in cands:
                q = ((a * t + b) * t + c) * t + e
                if q @ q < best[0]:
                    best = (float(q @ q), self.knots[i] + t)
        lam = best[1]
        i = min(int(np.searchsorted(self.knots, lam, side="right")) - 1, len(self.knots) - 2)
        return float(self.s_knots[i] + self._arc(self.knots[i], lam))
