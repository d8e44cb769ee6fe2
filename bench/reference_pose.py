"""Reference pose update that follows the paper literally (baseline for bench_pipeline).

* s → λ: Algorithm 2, proportional iteration ``λ += gain × error`` with the displacement
  re-integrated by ``scipy.integrate.quad`` over |dS/dλ| (eq. 10) until |error| < 1e-10 m.
* rear-left wheel: the same proportional iteration on the Euclidean distance to the front-left
  wheel (§3.3).
* front-right wheel: Algorithm 1: closest control point, then the roots (``np.roots``) of the
  quintic d(d²)/dλ on the two adjacent segments, domain check, closest candidate.
* orientation: the three points → rotation matrix (eq. 12) → ``Rotation.from_matrix``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import quad
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

from rail_localization.pose import pose_covariance

THRESHOLD = 1e-10  # m, as in the paper


class _Rail:
    def __init__(self, points: NDArray[np.float64], origin: NDArray[np.float64]) -> None:
        local = points - origin
        lam = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(local, axis=0), axis=1))])
        self.lam = lam
        self.points = local
        self.S = CubicSpline(lam, local, axis=0, bc_type="not-a-knot")
        self.dS = self.S.derivative()

    def speed(self, lam: float) -> float:
        return float(np.linalg.norm(self.dS(lam)))

    def closest(self, w: NDArray[np.float64]) -> NDArray[np.float64]:
        """Algorithm 1 with the quintic of eq. 8 solved by np.roots."""
        r = int(np.argmin(np.linalg.norm(self.points - w, axis=1)))
        best, best_d = self.points[r], float(np.linalg.norm(self.points[r] - w))
        for seg in (r - 1, r):
            if not 0 <= seg < len(self.lam) - 1:
                continue
            a, b, c, d = (self.S.c[k, seg] for k in range(4))
            quint = np.zeros(6)
            for ax in range(3):
                p = np.array([a[ax], b[ax], c[ax], d[ax] - w[ax]])
                quint += 2.0 * np.polymul(p, np.polyder(p))
            h = self.lam[seg + 1] - self.lam[seg]
            for root in np.roots(quint):
                if abs(root.imag) > 1e-9 or not -1e-12 <= root.real <= h + 1e-12:
                    continue
                pt = self.S(self.lam[seg] + root.real)
                dist = float(np.linalg.norm(pt - w))
                if dist < best_d:
                    best, best_d = pt, dist
        return np.asarray(best, dtype=float)


class ReferencePose:
    """Dead reckoning and pose exactly as the paper describes (slow by design)."""

    def __init__(
        self,
        left: ArrayLike,
        right: ArrayLike,
        *,
        wheelbase: float,
        s0: float,
        gain: float = 1.0,
        cross_track_sigma: float = 0.005,
        orientation_sigma: float = 0.002,
    ) -> None:
        lp = np.asarray(left, dtype=float)
        self.origin = lp[0].copy()
        self.left = _Rail(lp, self.origin)
        self.right = _Rail(np.asarray(right, dtype=float), self.origin)
        self.wheelbase = wheelbase
        self.gain = gain
        self.ct = cross_track_sigma
        self.os = orientation_sigma
        self.ds = 0.0
        self.lam = 0.0
        self._advance(s0)  # λ of the starting point by the same iteration from the origin
        self.lam_rear = self.lam - wheelbase

    def _advance(self, increment: float) -> None:
        """Algorithm 2: λ(k) from λ(k-1) and the displacement increment."""
        target = self.ds + increment
        error = target - self.ds
        ds, lam_prev = self.ds, self.lam
        lam = lam_prev
        while abs(error) > THRESHOLD:
            lam += self.gain * error
            ds += quad(self.left.speed, lam_prev, lam)[0]
            error = target - ds
            lam_prev = lam
        self.ds, self.lam = ds, lam

    def update(
        self, increment: float, s_variance: float
    ) -> tuple[float, NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """One update: increment (m) → s, base_link position, quaternion xyzw, 6×6 covariance."""
        self._advance(increment)
        fl = self.left.S(self.lam)
        # rear wheel: same proportional iteration, on the Euclidean distance
        lam_r = self.lam_rear
        error = self.wheelbase - float(np.linalg.norm(self.left.S(lam_r) - fl))
        while abs(error) > THRESHOLD:
            lam_r -= self.gain * error
            error = self.wheelbase - float(np.linalg.norm(self.left.S(lam_r) - fl))
        self.lam_rear = lam_r
        rl = self.left.S(lam_r)
        fr = self.right.closest(fl)
        x = (fl - rl) / np.linalg.norm(fl - rl)
        n = np.cross(x, fl - fr)
        n /= np.linalg.norm(n)
        R = np.column_stack([x, np.cross(n, x), n])
        tangent = self.left.dS(self.lam)
        cov = pose_covariance(
            tangent / np.linalg.norm(tangent),
            s_variance,
            cross_track_sigma=self.ct,
            orientation_sigma=self.os,
        )
        return self.ds, fl + self.origin, Rotation.from_matrix(R).as_quat(), cov


def angle_deg(q1: ArrayLike, q2: ArrayLike) -> float:
    """Angle between two xyzw quaternions, degrees."""
    d = abs(float(np.dot(np.asarray(q1, dtype=float), np.asarray(q2, dtype=float))))
    return math.degrees(2.0 * math.acos(min(d, 1.0)))
