"""Both rails from a design: centreline + profile + cant → left and right rail-head lines.

At each centreline point (ECEF, from the grid coordinates through the design's CRS) the
horizontal left normal ``n`` = up × tangent and the geodetic up ``z`` span the cross-section.
With superelevation ``e`` (left over right, m) and rail-head distance ``d`` (m), the
rail-to-rail vector is ``d (cos ψ n + sin ψ z)``, ``sin ψ = e / d`` (true metres, whatever
the grid scale). ``cant_pivot``:

* ``low_rail`` (default): the low rail stays where it is at zero cant, ``d/2`` beside the
  centreline at the profile height; the high rail rotates up about it;
* ``centreline``: the centreline stays at the profile height; the rails rotate about it.

The model is dense sampling of both rails into the existing splines (``track_from_points``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rail_localization.design.crs import GridToEcef
from rail_localization.design.elements import Cant, DesignError, HeightProfile, Horizontal
from rail_localization.design.stationing import Stationing
from rail_localization.geodesy import geodetic_up

if TYPE_CHECKING:
    from rail_localization.track import Landmark, TrackModel

FloatArray = NDArray[np.float64]

CANT_PIVOTS = ("low_rail", "centreline")
DEFAULT_RAIL_HEAD_DISTANCE = 1.5  # m
DEFAULT_CANT_PIVOT = "low_rail"
SAMPLE_SPACING = 2.0  # m between rail samples of the model, away from element joints
JOINT_SPACING = 0.25  # m near joints (curvature, grade-curvature and cant-slope jumps)
JOINT_HALF_WIDTH = 2.0  # m either side of a joint sampled at JOINT_SPACING
_DIFF_STEP = 0.05  # m, central difference of the ECEF centreline for its tangent


@dataclass(frozen=True)
class DesignAlignment:
    """One design alignment, evaluated exactly (no spline) at centreline distance ``u`` (m)."""

    name: str
    horizontal: Horizontal
    profile: HeightProfile
    cant: Cant
    to_ecef: GridToEcef
    sta_start: float = 0.0
    equations: tuple[tuple[float, float], ...] = ()
    rail_head_distance: float = DEFAULT_RAIL_HEAD_DISTANCE
    cant_pivot: str = DEFAULT_CANT_PIVOT
    source: str = "<design>"
    crs: str = "EPSG:4978"  # the design's grid + vertical CRS, for logs

    @property
    def length(self) -> float:
        """Horizontal centreline length (m)."""
        return self.horizontal.length

    def superelevation(self, u: ArrayLike) -> FloatArray:
        """Left-over-right rail height difference (m) at ``u``."""
        return self.cant.superelevation(self.sta_start + np.atleast_1d(np.asarray(u, float)))

    def centreline_grid(self, u: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Grid (E, N, height) of the design line (m) at ``u`` (the profile's reference line)."""
        uu = np.atleast_1d(np.asarray(u, dtype=float))
        e, n, _, _ = self.horizontal.evaluate(uu)
        return e, n, self.profile.height(self.sta_start + uu)

    def centreline_ecef(self, u: ArrayLike) -> FloatArray:
        """ECEF (N, 3) of the design line at ``u``."""
        return self.to_ecef(*self.centreline_grid(u))

    def frame_ecef(self, u: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Centreline (N, 3), horizontal unit tangent t, horizontal left normal n, geodetic up z
        at ``u`` (ECEF). The tangent is the image of the grid tangent (exact heading θ)."""
        uu = np.atleast_1d(np.asarray(u, dtype=float))
        e, nn, theta, _ = self.horizontal.evaluate(uu)
        z_h = self.profile.height(self.sta_start + uu)
        h = _DIFF_STEP
        de, dn = h * np.cos(theta), h * np.sin(theta)
        p = self.to_ecef(
            np.concatenate([e, e - de, e + de]),
            np.concatenate([nn, nn - dn, nn + dn]),
            np.concatenate([z_h, z_h, z_h]),
        )
        k = len(uu)
        c, a, b = p[:k], p[k : 2 * k], p[2 * k :]
        z = geodetic_up(c)
        t = b - a
        t -= np.einsum("ij,ij->i", t, z)[:, None] * z
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        n = np.cross(z, t)
        return c, t, n, z

    def rails_ecef(self, u: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Left and right rail-head points (N, 3) ECEF at centreline ``u``."""
        uu = np.atleast_1d(np.asarray(u, dtype=float))
        c, _, n, z = self.frame_ecef(uu)
        d = self.rail_head_distance
        sin_psi = self.superelevation(uu) / d
        cos_psi = np.sqrt(1.0 - sin_psi**2)
        w = d * (cos_psi[:, None] * n + sin_psi[:, None] * z)  # right → left
        if self.cant_pivot == "centreline":
            return c + 0.5 * w, c - 0.5 * w
        left_low = (sin_psi < 0.0)[:, None]
        right = np.where(left_low, c + 0.5 * d * n - w, c - 0.5 * d * n)
        left = np.where(left_low, c + 0.5 * d * n, c - 0.5 * d * n + w)
        return left, right

    def joints(self) -> FloatArray:
        """Centreline ``u`` (m) where curvature, grade curvature or cant slope jump."""
        pts = list(self.horizontal.u0)
        for b, e, _, _ in self.profile.curves:
            pts += [b - self.sta_start, e - self.sta_start]
        pts += list(self.profile.x[1:-1] - self.sta_start)
        pts += list(self.cant.x - self.sta_start)
        j = np.unique(np.asarray(pts, dtype=float))
        return j[(j >= 0.0) & (j <= self.length)]

    def sample_u(self, spacing: float = SAMPLE_SPACING) -> FloatArray:
        """Centreline ``u`` (m) of the model's samples: every ``spacing`` m, denser at joints."""
        joints = self.joints()
        base = np.linspace(0.0, self.length, max(4, math.ceil(self.length / spacing) + 1))
        k = max(1, round(JOINT_HALF_WIDTH / JOINT_SPACING))
        near = (joints[:, None] + JOINT_SPACING * np.arange(-k, k + 1)[None, :]).ravel()
        u = np.unique(np.concatenate([base, joints, near]))
        u = u[(u >= 0.0) & (u <= self.length)]
        # drop samples closer than a tenth of the joint spacing (keep joints and the ends)
        keep = np.concatenate([[True], np.diff(u) > 0.1 * JOINT_SPACING])
        return u[keep]

    def build(
        self,
        *,
        landmarks: Iterable[Landmark | Mapping[str, Any]] = (),
        spacing: float = SAMPLE_SPACING,
    ) -> TrackModel:
        """The TrackModel (left/right rail splines through dense design samples) with
        ``stationing`` and ``design`` attributes attached."""
        from rail_localization.track import track_from_points

        u = self.sample_u(spacing)
        left, right = self.rails_ecef(u)
        track = track_from_points(
            left,
            right,
            landmarks=landmarks,
            rail_head_distance=self.rail_head_distance,
            source=self.source,
            crs=self.crs,
        )
        s_knots = np.asarray(track.left.s_knots, dtype=float)
        if len(s_knots) != len(u):
            raise DesignError(f"{self.source}: internal: {len(s_knots)} knots for {len(u)} samples")
        track.stationing = Stationing(
            s_knots, u, sta_start=self.sta_start, equations=self.equations
        )
        track.design = self  # type: ignore[attr-defined]
        return track
