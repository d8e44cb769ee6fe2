"""The covariance of the trolley's 6-DoF pose (paper §3.3 and README "Frames and
covariance"): the railroad model's σ (cross-track, orientation about the body axes, raised to
what the track's survey allows) and the along-track σ of ``s``, rotated into ``earth`` axes.
``pose_covariance`` is the batch form, :class:`CovarianceBuilder` the per-update one."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rail_localization.errors import RailLocalizationError

if TYPE_CHECKING:
    from rail_localization.track import TrackModel

Vec = NDArray[np.float64]


def _skew(r: Vec) -> Vec:
    """Cross-product matrix(es) of r (..., 3) -> (..., 3, 3)."""
    out = np.zeros((*r.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -r[..., 2], r[..., 1]
    out[..., 1, 0], out[..., 1, 2] = r[..., 2], -r[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -r[..., 1], r[..., 0]
    return out


@dataclass(frozen=True)
class ModelSigmas:
    """1σ of the railroad model's pose: cross-track (lateral and vertical, m) and orientation
    about the body axes (roll, pitch, yaw, rad)."""

    cross_track: float
    orientation: tuple[float, float, float]


def model_sigmas(
    track: TrackModel, *, cross_track_sigma: float, orientation_sigma: float
) -> ModelSigmas:
    """The model's pose uncertainty: the configured σ, raised per axis to what the survey allows.

    Without ``track.survey_sigma`` (σ, m) the configured values. With it, ``max(configured,
    derived)`` per axis: cross-track σ (a smoothed model is about as good as one surveyed
    point); roll √2·σ / gauge (median left-knot → right-rail distance); pitch and yaw
    √2·σ / spacing (mean knot spacing of the left rail).
    """
    o = float(orientation_sigma)
    sigma = track.survey_sigma
    if sigma is None:
        return ModelSigmas(float(cross_track_sigma), (o, o, o))
    s_knots = np.asarray(track.left.s_knots, dtype=float)
    idx = np.unique(np.linspace(0, len(s_knots) - 1, min(len(s_knots), 256)).astype(np.int64))
    points = np.asarray(track.left.position(s_knots[idx]), dtype=float)
    gauge = float(np.median(np.asarray(track.right.closest(points).distance, dtype=float)))
    spacing = float(np.mean(np.diff(s_knots)))
    a = math.sqrt(2.0) * float(sigma)
    return ModelSigmas(
        max(float(cross_track_sigma), float(sigma)),
        (max(o, a / gauge), max(o, a / spacing), max(o, a / spacing)),
    )


def _orientation_variances(orientation_sigma: float | Sequence[float]) -> tuple[float, ...]:
    """(σ_roll², σ_pitch², σ_yaw²) of a scalar or per-body-axis σ (rad)."""
    if isinstance(orientation_sigma, int | float):
        return (float(orientation_sigma) ** 2,) * 3
    o = tuple(float(v) ** 2 for v in orientation_sigma)
    if len(o) != 3:
        raise RailLocalizationError(f"orientation_sigma: expected 1 or 3 values, got {len(o)}")
    return o


def _rotate_diagonal(R: Vec, d: tuple[float, ...], out: Vec) -> None:
    """``out[..., i, j] = Σ_k R[..., i, k]·d_k·R[..., j, k]`` (R diag(d) Rᵀ), summed k = 0, 1, 2
    in order: the arithmetic of :meth:`CovarianceBuilder.build`."""
    for i in range(3):
        for j in range(i, 3):
            v = (
                R[..., i, 0] * d[0] * R[..., j, 0]
                + R[..., i, 1] * d[1] * R[..., j, 1]
                + R[..., i, 2] * d[2] * R[..., j, 2]
            )
            out[..., i, j] = v
            out[..., j, i] = v


def pose_covariance(
    tangent: ArrayLike,
    s_variance: ArrayLike,
    *,
    cross_track_sigma: float,
    orientation_sigma: float | Sequence[float],
    rotation: ArrayLike | None = None,
    offset_world: ArrayLike | None = None,
) -> Vec:
    """6×6 pose covariance(s), REP 103 order (x, y, z, roll, pitch, yaw), position in earth.

    Position: ``σ_s²·t tᵀ + cross_track_sigma²·(I − t tᵀ)`` for the unit tangent ``t``.
    Rotation block (about the fixed ``earth`` axes): ``orientation_sigma²·I`` for one σ;
    for three (roll, pitch, yaw about the body axes, rad) ``R diag(σ²) Rᵀ`` with ``rotation``
    R body→earth (3, 3) or (N, 3, 3), required then unless the three are equal. With
    ``offset_world`` (R · base_link_offset, m) the orientation error's lever arm is added to
    the position (and the cross terms). Built as ``J D Jᵀ`` with ``D ≥ 0`` (negative variances
    clipped to 0), so it is symmetric PSD by construction. ``tangent`` (3,) or (N, 3),
    ``s_variance`` m² scalar or (N,).
    """
    t = np.asarray(tangent, dtype=float)
    var = np.maximum(np.asarray(s_variance, dtype=float), 0.0)
    ct2 = cross_track_sigma**2
    o = _orientation_variances(orientation_sigma)
    iso = o[0] == o[1] == o[2]
    o2 = o[0]
    if not iso and rotation is None:
        raise RailLocalizationError("pose_covariance: per-axis orientation_sigma needs rotation")
    Rm = None if iso else np.asarray(rotation, dtype=float)
    if offset_world is None and t.ndim == 2:  # batch fast path, the same numbers
        cov = np.zeros((len(t), 6, 6))
        k = np.broadcast_to(var - ct2, (len(t),))
        for i in range(3):
            for j in range(i, 3):
                v = k * (t[:, i] * t[:, j])
                if i == j:
                    v = ct2 + v
                cov[:, i, j] = v
                cov[:, j, i] = v
        if Rm is None:
            for i in range(3, 6):
                cov[:, i, i] = o2
        else:
            _rotate_diagonal(np.broadcast_to(Rm, (len(t), 3, 3)), o, cov[:, 3:, 3:])
        return cov
    tt = t[..., :, None] * t[..., None, :]
    pos = ct2 * np.eye(3) + (var[..., None, None] - ct2) * tt
    cov = np.zeros((*t.shape[:-1], 6, 6))
    if Rm is None:
        rot = o2 * np.eye(3)
    else:
        rot = np.zeros((*t.shape[:-1], 3, 3))
        _rotate_diagonal(np.broadcast_to(Rm, rot.shape), o, rot)
    cov[..., 3:, 3:] = rot
    if offset_world is not None:
        A = -_skew(np.asarray(offset_world, dtype=float))  # δp = δθ × r = −[r]× δθ
        if Rm is None:
            cross = o2 * A
            pos = pos + o2 * (A @ np.swapaxes(A, -1, -2))
        else:
            cross = A @ rot
            pos = pos + cross @ np.swapaxes(A, -1, -2)
        cov[..., :3, 3:] = cross
        cov[..., 3:, :3] = np.swapaxes(cross, -1, -2)
    cov[..., :3, :3] = 0.5 * (pos + np.swapaxes(pos, -1, -2))
    return cov


class CovarianceBuilder:
    """Fast :func:`pose_covariance` for one configuration (hot path of the pipeline).

    ``orientation_sigma``: one σ (rad) or (roll, pitch, yaw) about the body axes, e.g.
    :attr:`ModelSigmas.orientation`; the latter is rotated into ``earth`` axes per pose.
    """

    def __init__(
        self,
        *,
        cross_track_sigma: float,
        orientation_sigma: float | Sequence[float],
        base_link_offset: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> None:
        self.ct2 = cross_track_sigma**2
        self.o2s = _orientation_variances(orientation_sigma)
        self.isotropic = self.o2s[0] == self.o2s[1] == self.o2s[2]
        self.o2 = self.o2s[0]
        self.orientation_sigma: float | tuple[float, ...] = (
            math.sqrt(self.o2) if self.isotropic else tuple(math.sqrt(v) for v in self.o2s)
        )
        self.offset = np.asarray(base_link_offset, dtype=float).reshape(3)
        self.has_offset = bool(np.any(self.offset != 0.0))
        self._template = np.zeros((6, 6))
        self._template[3:, 3:] = self.o2 * np.eye(3)

    def fill(self, pose: tuple[float, ...], s_variance: float, out: Vec) -> None:
        """:meth:`build`'s covariance written row-major into ``out`` (36 float64, e.g. a
        reused message's ``pose.covariance``): the same numbers, no 6×6 array built."""
        if self.has_offset:
            out[:] = self.build(pose, s_variance).reshape(36)
            return
        tx, ty, tz = pose[12], pose[13], pose[14]
        ct2 = self.ct2
        k = (s_variance if s_variance > 0.0 else 0.0) - ct2
        xy, xz, yz = k * tx * ty, k * tx * tz, k * ty * tz
        out.fill(0.0)
        out[0], out[1], out[2] = ct2 + k * tx * tx, xy, xz
        out[6], out[7], out[8] = xy, ct2 + k * ty * ty, yz
        out[12], out[13], out[14] = xz, yz, ct2 + k * tz * tz
        if self.isotropic:
            o2 = self.o2
            out[21], out[28], out[35] = o2, o2, o2
            return
        d0, d1, d2 = self.o2s  # R diag(σ²) Rᵀ as in build
        a0, a1, a2, b0, b1, b2, c0, c1, c2 = pose[3:12]
        ab = a0 * d0 * b0 + a1 * d1 * b1 + a2 * d2 * b2
        ac = a0 * d0 * c0 + a1 * d1 * c1 + a2 * d2 * c2
        bc = b0 * d0 * c0 + b1 * d1 * c1 + b2 * d2 * c2
        out[21], out[22], out[23] = a0 * d0 * a0 + a1 * d1 * a1 + a2 * d2 * a2, ab, ac
        out[27], out[28], out[29] = ab, b0 * d0 * b0 + b1 * d1 * b1 + b2 * d2 * b2, bc
        out[33], out[34], out[35] = ac, bc, c0 * d0 * c0 + c1 * d1 * c1 + c2 * d2 * c2

    def build(self, pose: tuple[float, ...], s_variance: float) -> Vec:
        """6×6 covariance of a :meth:`PoseSolver.solve` result with var(s) in m²."""
        if self.has_offset:
            R = np.array(pose[3:12]).reshape(3, 3)
            return pose_covariance(
                np.array(pose[12:15]),
                s_variance,
                cross_track_sigma=math.sqrt(self.ct2),
                orientation_sigma=self.orientation_sigma,
                rotation=R,
                offset_world=R @ self.offset,
            )
        tx, ty, tz = pose[12], pose[13], pose[14]
        ct2 = self.ct2
        k = (s_variance if s_variance > 0.0 else 0.0) - ct2
        cov = self._template.copy()
        cov[:3, :3] = (
            (ct2 + k * tx * tx, k * tx * ty, k * tx * tz),
            (k * tx * ty, ct2 + k * ty * ty, k * ty * tz),
            (k * tx * tz, k * ty * tz, ct2 + k * tz * tz),
        )
        if not self.isotropic:  # R diag(σ²) Rᵀ, R row-major in pose[3:12]
            d0, d1, d2 = self.o2s
            a0, a1, a2, b0, b1, b2, c0, c1, c2 = pose[3:12]
            ab = a0 * d0 * b0 + a1 * d1 * b1 + a2 * d2 * b2
            ac = a0 * d0 * c0 + a1 * d1 * c1 + a2 * d2 * c2
            bc = b0 * d0 * c0 + b1 * d1 * c1 + b2 * d2 * c2
            cov[3:, 3:] = (
                (a0 * d0 * a0 + a1 * d1 * a1 + a2 * d2 * a2, ab, ac),
                (ab, b0 * d0 * b0 + b1 * d1 * b1 + b2 * d2 * b2, bc),
                (ac, bc, c0 * d0 * c0 + c1 * d1 * c1 + c2 * d2 * c2),
            )
        return cov
