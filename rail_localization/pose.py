"""6-DoF pose of the trolley from its track distance (paper §3.3), and its covariance.

Three wheel contact points define the body frame (REP 103): front-left ``F_l`` at ``s`` on
the left rail; front-right ``F_r`` = closest right-rail point to ``F_l``; rear-left ``R_l`` =
left-rail point ``wheelbase`` m (Euclidean) behind ``F_l``. Body x = unit(R_l→F_l),
z = unit(x × (F_r→F_l)), y = z × x. base_link = ``F_l + R · base_link_offset``. Positions
are ECEF (``earth``), quaternions xyzw rotate base_link into ``earth``.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline

from rail_localization.errors import RailLocalizationError, TrackRangeError
from rail_localization.pose_covariance import CovarianceBuilder
from rail_localization.pose_covariance import ModelSigmas as ModelSigmas  # re-exported
from rail_localization.pose_covariance import model_sigmas as model_sigmas  # re-exported
from rail_localization.pose_covariance import pose_covariance as pose_covariance  # re-exported
from rail_localization.stamps import NS_PER_S
from rail_localization.track.constants import S_TOLERANCE

if TYPE_CHECKING:
    from rail_localization.track import TrackModel

Vec = NDArray[np.float64]

_NEWTON_TOL = 1e-10  # m
_NEWTON_MAX = 12


def _doubles(a: NDArray[np.float64]) -> array[float]:
    """A float64 array as an ``array.array('d')`` (indexing gives Python floats)."""
    out = array("d")
    out.frombytes(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return out


def rear_s_min(track: TrackModel, wheelbase: float) -> float:
    """Smallest front-left ``s`` (m) whose rear-left wheel is still on the model."""
    if wheelbase <= 0.0:
        return 0.0
    return float(track.left.at_chord(0.0, wheelbase, 1))


def quaternion_from_matrix(R: ArrayLike) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w), w ≥ 0, of a 3×3 rotation matrix (Shepperd's method)."""
    m = np.asarray(R, dtype=float).reshape(9).tolist()
    return quaternion_from_rows(*m)


def body_axes(front_left: ArrayLike, front_right: ArrayLike, rear_left: ArrayLike) -> Vec:
    """Rotation matrix(es) body→earth with columns x, y, z from the three wheel points.

    Inputs (3,) or (N, 3), ECEF m; output (3, 3) or (N, 3, 3).
    """
    fl = np.asarray(front_left, dtype=float)
    x = fl - np.asarray(rear_left, dtype=float)
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    z = np.cross(x, fl - np.asarray(front_right, dtype=float))
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


def _check_range(s: NDArray[np.float64], lo: float, hi: float, clamp: bool) -> Vec:
    if clamp:
        return np.clip(s, lo, hi)
    bad = (s < lo - S_TOLERANCE) | (s > hi + S_TOLERANCE) | ~np.isfinite(s)
    if bad.any():
        raise TrackRangeError(
            f"track distance {float(s[bad][0])!r} m outside [{lo:.6g}, {hi:.6g}] where the pose is "
            "defined (rear wheel on the model)"
        )
    return np.clip(s, lo, hi)


def poses_at(
    track: TrackModel,
    s: ArrayLike,
    *,
    wheelbase: float,
    base_link_offset: Sequence[float] = (0.0, 0.0, 0.0),
    clamp: bool = False,
) -> tuple[Vec, Vec]:
    """Poses at track distances ``s`` (N,) m -> (positions (N, 3) ECEF, quaternions (N, 4) xyzw).

    ``s`` must lie in ``[rear_s_min, length]`` (TrackRangeError otherwise) unless ``clamp``.
    Vectorised (:meth:`PoseSolver.solve_batch`): the scalar path's geometry and iterations.
    """
    s_arr = np.atleast_1d(np.asarray(s, dtype=float)).ravel()
    if s_arr.size == 0:
        return np.zeros((0, 3)), np.zeros((0, 4))
    solver = PoseSolver(track, wheelbase=wheelbase, base_link_offset=base_link_offset)
    batch = solver.solve_batch(s_arr, clamp=clamp)
    return batch.positions, batch.quaternions


def pose_at(
    track: TrackModel,
    s: float,
    *,
    wheelbase: float,
    base_link_offset: Sequence[float] = (0.0, 0.0, 0.0),
) -> tuple[Vec, Vec]:
    """Pose at one track distance ``s`` (m) -> (position (3,) ECEF, quaternion (4,) xyzw)."""
    p, q = poses_at(track, [s], wheelbase=wheelbase, base_link_offset=base_link_offset)
    return p[0], q[0]


class PoseSolver:
    """Fast scalar pose for the live pipeline: the same geometry as :func:`poses_at`.

    The front-left point comes from the model's scalar ``position_tangent(s)``; the
    front-right (closest right-rail point) and rear-left (chord = wheelbase) points from Newton
    iterations in the rails' λ domain, started from tables on a ``table_step`` m grid, to
    ~1e-12 m. Pure-Python arithmetic: no per-call numpy/scipy overhead.
    """

    def __init__(
        self,
        track: TrackModel,
        *,
        wheelbase: float,
        base_link_offset: Sequence[float] = (0.0, 0.0, 0.0),
        table_step: float = 1.0,
    ) -> None:
        if not wheelbase > 0.0:
            raise RailLocalizationError(f"wheelbase must be > 0 m, got {wheelbase!r}")
        self.track = track
        self.wheelbase = float(wheelbase)
        off = np.asarray(base_link_offset, dtype=float).reshape(3)
        self.offset = off
        self._off = tuple(off.tolist())
        self.has_offset = bool(np.any(off != 0.0))
        self.length = float(track.length)
        self.s_min = rear_s_min(track, self.wheelbase)
        # Both rails of a TrackModel evaluate relative to the left rail's origin.
        if not np.array_equal(track.left.origin, track.right.origin):
            raise RailLocalizationError("the rails of the track model have different origins")
        self._origin = tuple(track.left.origin.tolist())
        self._left = track.left
        self._right = track.right
        n = max(2, math.ceil(self.length / table_step) + 1)
        grid = np.linspace(0.0, self.length, n)
        self._h = float(grid[1] - grid[0])
        lam_left = np.asarray(track.left.lam_of_s(grid), dtype=float)
        # start tables only (every answer is Newton-converged): the right rail's λ across the
        # left rail's point at λ_left, walked along the rail (no tree query per entry)
        _, lam_right = track.right.project_s_lam_along(track.left.eval_lam(lam_left))
        # the scalar path's tables as C doubles (8 B an entry, not a Python float's 32 B)
        self._grid = _doubles(grid)
        self._lam_left = _doubles(lam_left)
        self._lam_right = _doubles(lam_right)
        self._rate = _doubles(np.asarray(track.right_rate(grid), dtype=float))
        self._pt = track.left.position_tangent_floats
        self._last_s: float | None = None
        self._last: tuple[float, ...] = ()
        self._batch: tuple[CubicSpline, Vec, Vec] | None = None
        self._grid_arr = grid

    def _interp(self, table: Sequence[float], s: float) -> float:
        i = int(s / self._h)
        if i < 0:
            i = 0
        elif i >= len(table) - 1:
            i = len(table) - 2
        w = (s - self._grid[i]) / self._h
        return table[i] + w * (table[i + 1] - table[i])

    def right_rate(self, s: float) -> float:
        """d right_s / d s_left at ``s`` (table): right-rail increment = rate × left one."""
        return self._interp(self._rate, min(max(s, 0.0), self.length))

    def clamp(self, s: float) -> float:
        """``s`` clamped to ``[s_min, length]`` (m), where the pose is defined."""
        return min(max(s, self.s_min), self.length)

    def solve(self, s: float) -> tuple[float, ...]:
        """Pose at ``s`` in ``[s_min, length]`` as floats: base_link position (3, ECEF m),
        rotation body→earth row-major (9), left-rail unit tangent (3)."""
        if s == self._last_s:
            return self._last
        fx, fy, fz, tx, ty, tz = self._pt(s)
        ox, oy, oz = self._origin
        fx, fy, fz = fx - ox, fy - oy, fz - oz
        # front-right: Newton on g(λ) = (P − F)·P' = 0 on the right rail
        rr = self._right
        lam = self._interp(self._lam_right, s)
        for _ in range(_NEWTON_MAX):
            px, py, pz, dx, dy, dz, ex, ey, ez = rr.eval_local(lam)
            rx, ry, rz = px - fx, py - fy, pz - fz
            g = rx * dx + ry * dy + rz * dz
            n1 = dx * dx + dy * dy + dz * dz
            gp = n1 + rx * ex + ry * ey + rz * ez
            step = -g / (gp if gp > 0.1 * n1 else n1)
            new = min(max(lam + step, 0.0), rr.lam_end)
            step = new - lam
            if abs(step) < 1e-5:  # quadratic convergence: a linear step finishes it
                px, py, pz = px + step * dx, py + step * dy, pz + step * dz
                break
            lam = new
        rx_, ry_, rz_ = px, py, pz
        # rear-left: Newton on |P(λ) − F| = wheelbase behind F on the left rail
        ll = self._left
        L = self.wheelbase
        lam = self._interp(self._lam_left, s - L)
        for _ in range(_NEWTON_MAX):
            px, py, pz, dx, dy, dz, _, _, _ = ll.eval_local(lam)
            vx, vy, vz = px - fx, py - fy, pz - fz
            dist = math.sqrt(vx * vx + vy * vy + vz * vz)
            gp = (vx * dx + vy * dy + vz * dz) / dist if dist > 0.0 else 0.0
            if gp >= -1e-3:  # not a point behind F: let the model's own search decide
                lam = float(self.track.left.lam_of_s(self.track.left.at_chord(s, L, -1)))
                px, py, pz = ll.eval_local(lam)[:3]
                break
            step = -(dist - L) / gp
            new = min(max(lam + step, 0.0), ll.lam_end)
            step = new - lam
            if abs(step) < 1e-5:
                px, py, pz = px + step * dx, py + step * dy, pz + step * dz
                break
            lam = new
        # body axes: x = unit(R_l→F_l), z = unit(x × (F_r→F_l)), y = z × x
        xx, xy, xz = fx - px, fy - py, fz - pz
        n = math.sqrt(xx * xx + xy * xy + xz * xz)
        xx, xy, xz = xx / n, xy / n, xz / n
        ux, uy, uz = fx - rx_, fy - ry_, fz - rz_
        zx, zy, zz = xy * uz - xz * uy, xz * ux - xx * uz, xx * uy - xy * ux
        n = math.sqrt(zx * zx + zy * zy + zz * zz)
        zx, zy, zz = zx / n, zy / n, zz / n
        yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx
        bx, by, bz = fx + ox, fy + oy, fz + oz
        if self.has_offset:
            a, b, c = self._off
            bx += xx * a + yx * b + zx * c
            by += xy * a + yy * b + zy * c
            bz += xz * a + yz * b + zz * c
        self._last_s = s
        self._last = (bx, by, bz, xx, yx, zx, xy, yy, zy, xz, yz, zz, tx, ty, tz)
        return self._last

    def _interp_batch(self, table: Vec, s: Vec) -> Vec:
        """Vectorised :meth:`_interp` (same arithmetic, same linear extrapolation)."""
        i = np.clip((s / self._h).astype(np.int64), 0, len(table) - 2)
        w = (s - self._grid_arr[i]) / self._h
        return np.asarray(table[i] + w * (table[i + 1] - table[i]), dtype=float)

    def _tables(self) -> tuple[CubicSpline, Vec, Vec]:
        """Batch start tables (built on first use): λ_left(s) spline, λ tables of right/rear."""
        if self._batch is None:
            grid = np.asarray(self._grid, dtype=float)
            self._grid_arr = grid
            self._batch = (
                CubicSpline(grid, np.asarray(self._lam_left, dtype=float)),
                np.asarray(self._lam_right, dtype=float),
                np.asarray(self._lam_left, dtype=float),
            )
        return self._batch

    def _front_lam(self, s: Vec) -> Vec:
        """λ of the left rail at arc lengths ``s`` (m): table start, Newton on s(λ) = s."""
        left = self.track.left
        lam_of_s, _, _ = self._tables()
        lam = np.clip(np.asarray(lam_of_s(s), dtype=float), 0.0, left.lam_end)
        act = np.arange(len(s))
        for _ in range(_NEWTON_MAX):
            la = lam[act]
            speed = np.linalg.norm(left.eval_lam(la, 1), axis=1)
            new = np.clip(la - (np.asarray(left.s_of_lam(la)) - s[act]) / speed, 0.0, left.lam_end)
            lam[act] = new
            # quadratic convergence: after a step < 1e-6 the error is ~κ·1e-12
            act = act[np.abs(new - la) >= 1e-6]
            if act.size == 0:
                break
        return lam

    def solve_batch(self, s: ArrayLike, *, clamp: bool = False) -> BatchPoses:
        """Vectorised :meth:`solve` at track distances ``s`` (N,) m (same geometry, the same
        Newton iterations; a sample that would leave the fast path is solved by :meth:`solve`).

        ``s`` outside ``[s_min, length]``: TrackRangeError, or clamped with ``clamp``."""
        s_arr = _check_range(
            np.atleast_1d(np.asarray(s, dtype=float)).ravel(), self.s_min, self.length, clamp
        )
        n = len(s_arr)
        if n == 0:
            z = np.zeros((0, 3))
            return BatchPoses(z, np.zeros((0, 4)), np.zeros((0, 3, 3)), z)
        left = self.track.left
        _, lam_right, lam_left = self._tables()
        origin = np.asarray(self._origin, dtype=float)[:, None]
        lam_f = self._front_lam(s_arr)
        F = left.eval_lam(lam_f).T - origin  # as the scalar path: ECEF point minus the origin
        D = left.eval_lam(lam_f, 1).T
        T = D / np.sqrt(_dot(D, D))
        slow = np.zeros(n, dtype=bool)
        # front-right: Newton on g(λ) = (P − F)·P' = 0 on the right rail
        rr = self._right
        Fr = np.empty((3, n))
        lam = self._interp_batch(lam_right, s_arr)
        act = np.arange(n)
        for _ in range(_NEWTON_MAX):
            la = lam[act]
            P, dP, ddP = rr.eval_local_batch(la)
            r = P - F[:, act]
            n1 = _dot(dP, dP)
            gp = n1 + _dot(r, ddP)
            new = np.clip(la + -_dot(r, dP) / np.where(gp > 0.1 * n1, gp, n1), 0.0, rr.lam_end)
            step = new - la
            done = np.abs(step) < 1e-5  # quadratic convergence: a linear step finishes it
            Fr[:, act[done]] = P[:, done] + step[done] * dP[:, done]
            lam[act] = new
            act = act[~done]
            if act.size == 0:
                break
        slow[act] = True
        # rear-left: Newton on |P(λ) − F| = wheelbase behind F on the left rail
        ll = self._left
        L = self.wheelbase
        Rl = np.empty((3, n))
        lam = self._interp_batch(lam_left, s_arr - L)
        act = np.flatnonzero(~slow)
        for _ in range(_NEWTON_MAX):
            la = lam[act]
            P, dP, _ = ll.eval_local_batch(la)
            v = P - F[:, act]
            dist = np.sqrt(_dot(v, v))
            gp = _dot(v, dP) / np.where(dist > 0.0, dist, 1.0)
            bad = (gp >= -1e-3) | (dist <= 0.0)  # not a point behind F: the scalar path decides
            slow[act[bad]] = True
            new = np.clip(la + -(dist - L) / np.where(bad, -1.0, gp), 0.0, ll.lam_end)
            step = new - la
            done = (np.abs(step) < 1e-5) & ~bad
            Rl[:, act[done]] = P[:, done] + step[done] * dP[:, done]
            lam[act] = new
            act = act[~done & ~bad]
            if act.size == 0:
                break
        slow[act] = True
        # body axes: x = unit(R_l→F_l), z = unit(x × (F_r→F_l)), y = z × x
        x = F - Rl
        x = x / np.sqrt(_dot(x, x))
        u = F - Fr
        z = _cross(x, u)
        z = z / np.sqrt(_dot(z, z))
        y = _cross(z, x)
        pos = F + origin
        if self.has_offset:
            a, b, c = self._off
            pos = pos + (x * a + y * b + z * c)
        R = np.empty((n, 3, 3))
        for j, axis in enumerate((x, y, z)):
            R[:, :, j] = axis.T
        q = _quaternions(x[0], y[0], z[0], x[1], y[1], z[1], x[2], y[2], z[2])
        pos = pos.T.copy()
        T = T.T.copy()
        for i in np.flatnonzero(slow):  # rare: the scalar path (with its at_chord fallback)
            v = self.solve(float(s_arr[i]))
            pos[i] = v[:3]
            R[i] = np.reshape(v[3:12], (3, 3))
            T[i] = v[12:15]
            q[i] = quaternion_from_rows(*v[3:12])
        return BatchPoses(pos, q, R, T)

    def pose(self, s: float) -> tuple[Vec, Vec, Vec]:
        """(base_link position (3,), rotation body→earth (3, 3), tangent (3,)) at s as arrays."""
        v = self.solve(s)
        return np.array(v[:3]), np.array(v[3:12]).reshape(3, 3), np.array(v[12:])


@dataclass(frozen=True)
class BatchPoses:
    """Poses at N track distances: base_link in ``earth``."""

    positions: Vec  # (N, 3) ECEF m
    quaternions: Vec  # (N, 4) xyzw, w >= 0
    rotations: Vec  # (N, 3, 3) body -> earth, columns x, y, z
    tangents: Vec  # (N, 3) unit left-rail tangent at the front-left wheel


def _dot(a: Vec, b: Vec) -> Vec:
    """Column-wise dot product of (3, N) arrays, x + y + z in order (as the scalar path)."""
    return np.asarray(a[0] * b[0] + a[1] * b[1] + a[2] * b[2], dtype=float)


def _cross(a: Vec, b: Vec) -> Vec:
    """Column-wise cross product of (3, N) arrays (the scalar path's arithmetic)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def quaternions_from_matrices(R: ArrayLike) -> Vec:
    """Vectorised :func:`quaternion_from_rows`: (N, 3, 3) rotations -> (N, 4) xyzw, w >= 0."""
    return _quaternions(*np.asarray(R, dtype=float).reshape(-1, 9).T)


def _quaternions(
    m00: Vec, m01: Vec, m02: Vec, m10: Vec, m11: Vec, m12: Vec, m20: Vec, m21: Vec, m22: Vec
) -> Vec:
    """(N, 4) xyzw quaternions, w >= 0, of rotation matrices given element-wise (N,) each."""
    tr = m00 + m11 + m22
    b0 = (tr >= m00) & (tr >= m11) & (tr >= m22)
    b1 = ~b0 & (m00 >= m11) & (m00 >= m22)
    b2 = ~b0 & ~b1 & (m11 >= m22)
    q = np.empty((4, len(tr)))
    branches = (  # Shepperd: divide by the largest of 4w, 4x, 4y, 4z
        (
            b0,
            lambda: 1.0 + tr,
            lambda k: ((m21 - m12) / k, (m02 - m20) / k, (m10 - m01) / k, 0.25 * k),
        ),
        (
            b1,
            lambda: 1.0 + m00 - m11 - m22,
            lambda k: (0.25 * k, (m01 + m10) / k, (m02 + m20) / k, (m21 - m12) / k),
        ),
        (
            b2,
            lambda: 1.0 - m00 + m11 - m22,
            lambda k: ((m01 + m10) / k, 0.25 * k, (m12 + m21) / k, (m02 - m20) / k),
        ),
        (
            ~(b0 | b1 | b2),
            lambda: 1.0 - m00 - m11 + m22,
            lambda k: ((m02 + m20) / k, (m12 + m21) / k, 0.25 * k, (m10 - m01) / k),
        ),
    )
    for sel, arg, comps in branches:
        if sel.all():
            q[:] = comps(2.0 * np.sqrt(np.maximum(arg(), 0.0)))
        elif sel.any():
            with np.errstate(divide="ignore", invalid="ignore"):
                vals = comps(2.0 * np.sqrt(np.maximum(arg(), 0.0)))
            for j in range(4):
                q[j, sel] = vals[j][sel]
    qx, qy, qz, qw = q
    nrm = np.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    return np.ascontiguousarray((q / np.where(qw < 0.0, -nrm, nrm)).T)


def quaternion_from_rows(
    m00: float,
    m01: float,
    m02: float,
    m10: float,
    m11: float,
    m12: float,
    m20: float,
    m21: float,
    m22: float,
) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w), w ≥ 0, of a rotation matrix given row by row."""
    tr = m00 + m11 + m22
    if tr >= m00 and tr >= m11 and tr >= m22:
        w4 = 2.0 * math.sqrt(max(1.0 + tr, 0.0))
        x, y, z, w = (m21 - m12) / w4, (m02 - m20) / w4, (m10 - m01) / w4, 0.25 * w4
    elif m00 >= m11 and m00 >= m22:
        x4 = 2.0 * math.sqrt(max(1.0 + m00 - m11 - m22, 0.0))
        x, y, z, w = 0.25 * x4, (m01 + m10) / x4, (m02 + m20) / x4, (m21 - m12) / x4
    elif m11 >= m22:
        y4 = 2.0 * math.sqrt(max(1.0 - m00 + m11 - m22, 0.0))
        x, y, z, w = (m01 + m10) / y4, 0.25 * y4, (m12 + m21) / y4, (m02 - m20) / y4
    else:
        z4 = 2.0 * math.sqrt(max(1.0 - m00 - m11 + m22, 0.0))
        x, y, z, w = (m02 + m20) / z4, (m12 + m21) / z4, 0.25 * z4, (m10 - m01) / z4
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if w < 0.0:
        n = -n
    return x / n, y / n, z / n, w / n


class TrackSample(NamedTuple):
    """One along-track state of the pipeline, per encoder update: the pose stage's input."""

    stamp_ns: int  # the encoder message's stamp, exactly
    s: float  # m, track distance of the front-left wheel
    variance: float  # m², of s
    speed: float  # m/s along body x (negative reversing)
    at_end: bool  # s clamped at an end of the model
    slip: bool  # the two wheels disagreed on this update


@dataclass(frozen=True)
class PoseEstimate:
    """One output pose: base_link in ``earth`` at the encoder stamp."""

    stamp_ns: int  # the encoder message's stamp, exactly
    s: float  # m, track distance of the front-left wheel
    position: NDArray[np.float64]  # (3,) ECEF m of base_link
    quaternion: NDArray[np.float64]  # (4,) xyzw, base_link -> earth
    covariance: NDArray[np.float64]  # (6, 6) x, y, z, roll, pitch, yaw; position in earth
    speed: float  # m/s along body x (negative reversing)
    s_sigma: float  # m, 1σ of s
    at_end: bool  # s clamped at an end of the model
    slip: bool  # the two wheels disagreed on this update

    @property
    def stamp(self) -> float:
        """The stamp in float seconds (for display; use ``stamp_ns`` to match stamps)."""
        return self.stamp_ns / NS_PER_S


class PoseBuilder:
    """The pose stage: a :class:`TrackSample` → a :class:`PoseEstimate` (6-DoF pose of
    base_link in earth and its covariance), one sample at a time (the live node); the
    replay uses :meth:`PoseSolver.solve_batch` on all samples at once."""

    def __init__(self, solver: PoseSolver, covariance: CovarianceBuilder) -> None:
        self.solver = solver
        self.covariance = covariance

    def pose_tuple(self, sample: TrackSample) -> tuple[float, ...]:
        """The pose at ``sample.s`` as :meth:`PoseSolver.solve` floats (position, rotation
        rows, left tangent): what :meth:`build` wraps, for the live node's messages."""
        return self.solver.solve(sample.s)

    def build(self, sample: TrackSample) -> PoseEstimate:
        """The pose at ``sample.s`` with the sample's stamp, speed and flags."""
        p = self.pose_tuple(sample)
        var = sample.variance
        return PoseEstimate(
            sample.stamp_ns,
            sample.s,
            np.array(p[:3]),
            np.array(quaternion_from_rows(*p[3:12])),
            self.covariance.build(p, var),
            sample.speed,
            math.sqrt(var),
            sample.at_end,
            sample.slip,
        )
