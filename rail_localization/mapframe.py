"""A local ENU ``map`` frame at a geodetic datum: ``earth`` (ECEF, EPSG:4978) ⇄ ``map``.

``map`` has its origin at ``map_datum`` = [lat deg, lon deg, ellipsoidal h m] (WGS84), x east,
y north, z up along the ellipsoid normal at the datum (REP 103 / REP 105). Tools that draw in
32-bit floats (RViz, Foxglove) keep millimetres in ``map`` within ~8 km of the datum, where
ECEF coordinates (~6.4e6 m) snap to 0.5 m.

Pure numpy/scipy; no ROS.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from rail_localization.errors import RailLocalizationError
from rail_localization.geodesy import ecef_to_lla, enu_basis, lla_to_ecef

if TYPE_CHECKING:
    from rail_localization.track import TrackModel

FloatArray = NDArray[np.float64]


class MapDatumError(RailLocalizationError):
    """A ``map_datum`` that is not [lat deg in [-90, 90], lon deg in [-180, 360], finite h m]."""


def _enu_rows(lat_deg: float, lon_deg: float) -> FloatArray:
    """(3, 3) rotation ECEF → ENU, rows east, north, up (geodetic normal) at lat, lon."""
    la, lo = math.radians(lat_deg), math.radians(lon_deg)
    sp, cp, sl, cl = math.sin(la), math.cos(la), math.sin(lo), math.cos(lo)
    return np.array(
        [
            [-sl, cl, 0.0],
            [-sp * cl, -sp * sl, cp],
            [cp * cl, cp * sl, sp],
        ]
    )


def parse_datum(value: Any, *, source: str = "map_datum") -> tuple[float, float, float]:
    """Validate ``[lat deg, lon deg, ellipsoidal h m]``; raises MapDatumError naming ``source``."""
    try:
        vals = [float(v) for v in value]
    except (TypeError, ValueError):
        raise MapDatumError(
            f"{source}: expected [lat deg, lon deg, ellipsoidal h m], got {value!r}"
        ) from None
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise MapDatumError(f"{source}: expected 3 finite numbers [lat, lon, h], got {value!r}")
    lat, lon, h = vals
    if not -90.0 <= lat <= 90.0:
        raise MapDatumError(f"{source}[0] (latitude) = {lat}: expected a value in [-90, 90] deg")
    if not -180.0 <= lon <= 360.0:
        raise MapDatumError(f"{source}[1] (longitude) = {lon}: expected a value in [-180, 360] deg")
    if not -1.0e5 <= h <= 1.0e5:
        raise MapDatumError(f"{source}[2] (height) = {h}: expected a value in [-1e5, 1e5] m")
    return lat, lon, h


class MapFrame:
    """The ``map`` frame: origin and axes, and conversions of points, orientations, covariances.

    ``rotation`` R (3, 3) takes ECEF axes to ENU axes (rows east, north, up in ECEF):
    ``p_map = R (p_earth − origin)``.
    """

    def __init__(self, datum: Sequence[float] | ArrayLike) -> None:
        """``datum`` = [lat deg, lon deg, ellipsoidal h m] (WGS84); MapDatumError if invalid."""
        lat, lon, h = parse_datum(datum)
        origin = np.asarray(lla_to_ecef(lat, lon, h), dtype=float)
        self._setup((lat, lon, h), origin, _enu_rows(lat, lon))

    @classmethod
    def at_earth(cls, origin_ecef: ArrayLike) -> MapFrame:
        """The ENU frame whose origin is the ECEF point ``origin_ecef`` (m) itself, with axes
        east, north, up (geodetic normal) there (`geodesy.enu_basis`): the local frame the
        simulator's alignment and the design truth build their geometry in."""
        origin = np.array(origin_ecef, dtype=float).reshape(3)
        lat, lon, h = (float(v) for v in ecef_to_lla(origin))
        frame = cls.__new__(cls)
        frame._setup((lat, lon, h), origin, enu_basis(origin))
        return frame

    def _setup(
        self, datum: tuple[float, float, float], origin: FloatArray, rotation: FloatArray
    ) -> None:
        self.datum: tuple[float, float, float] = datum
        self.origin: FloatArray = origin
        self.rotation: FloatArray = rotation
        self._rot = Rotation.from_matrix(self.rotation)  # earth → map axes
        self._r = tuple(float(v) for v in self.rotation.ravel())
        self._o = tuple(float(v) for v in self.origin)
        self._q = tuple(float(v) for v in self._rot.as_quat())  # xyzw, earth → map
        # diag(R, R): rotates 6×6 pose covariances (x, y, z, roll, pitch, yaw) to map axes
        self.pose_rotation: FloatArray = np.asarray(np.kron(np.eye(2), self.rotation), dtype=float)

    def __repr__(self) -> str:
        lat, lon, h = self.datum
        return f"MapFrame([{lat!r}, {lon!r}, {h!r}])"

    # ---------------------------------------------------------------- points
    def to_map(self, points: ArrayLike) -> FloatArray:
        """ECEF points (m) to ``map`` (m, x east, y north, z up); (3,) → (3,), (N, 3) → (N, 3)."""
        p = np.asarray(points, dtype=float)
        return (p - self.origin) @ self.rotation.T

    def to_earth(self, points: ArrayLike) -> FloatArray:
        """``map`` points (m) to ECEF (m); (3,) → (3,), (N, 3) → (N, 3)."""
        p = np.asarray(points, dtype=float)
        return p @ self.rotation + self.origin

    def to_lla(self, points_earth: ArrayLike) -> FloatArray:
        """ECEF points (m) to [lat deg, lon deg, ellipsoidal h m], same shape (for NavSatFix)."""
        return ecef_to_lla(points_earth)

    def point_to_map(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        """Fast scalar path of :meth:`to_map` (plain floats, ~1 µs): one ECEF point (m)."""
        r, o = self._r, self._o
        dx, dy, dz = x - o[0], y - o[1], z - o[2]
        return (
            r[0] * dx + r[1] * dy + r[2] * dz,
            r[3] * dx + r[4] * dy + r[5] * dz,
            r[6] * dx + r[7] * dy + r[8] * dz,
        )

    # ---------------------------------------------------------------- orientation
    def quat_to_map(
        self, x: float, y: float, z: float, w: float
    ) -> tuple[float, float, float, float]:
        """Fast scalar path of :meth:`quaternion_to_map`: q_map = q_earth→map ⊗ q (xyzw)."""
        ax, ay, az, aw = self._q
        qx = aw * x + ax * w + ay * z - az * y
        qy = aw * y - ax * z + ay * w + az * x
        qz = aw * z + ax * y - ay * x + az * w
        qw = aw * w - ax * x - ay * y - az * z
        if qw < 0.0:
            return -qx, -qy, -qz, -qw
        return qx, qy, qz, qw

    def quaternion_to_map(self, q_earth: ArrayLike) -> FloatArray:
        """Quaternions xyzw ``base_link → earth`` to ``base_link → map``; (4,) or (N, 4)."""
        q = np.asarray(q_earth, dtype=float)
        out = _canonical(_qmul(np.asarray(self._q), np.atleast_2d(q)))
        return out[0] if q.ndim == 1 else out

    def quaternion_to_earth(self, q_map: ArrayLike) -> FloatArray:
        """Quaternions xyzw ``base_link → map`` to ``base_link → earth``; (4,) or (N, 4)."""
        q = np.asarray(q_map, dtype=float)
        ax, ay, az, aw = self._q
        out = _canonical(_qmul(np.array([-ax, -ay, -az, aw]), np.atleast_2d(q)))
        return out[0] if q.ndim == 1 else out

    def earth_to_map_transform(self) -> tuple[FloatArray, FloatArray]:
        """The tf ``earth → map`` (parent ``earth``, child ``map``): (translation (3,) m,
        quaternion xyzw (4,)) = the pose of ``map`` in ``earth``, so that
        ``p_earth = translation + R(q) p_map``."""
        q = _canonical(self._rot.inv().as_quat()[None, :])[0]
        return self.origin.copy(), q

    # ---------------------------------------------------------------- covariance
    def covariance_to_map(self, cov: ArrayLike) -> FloatArray:
        """6×6 pose covariances (x, y, z, roll, pitch, yaw; both blocks about the ``earth`` axes,
        as in our Odometry) to ``map`` axes: ``B C Bᵀ``, B = diag(R, R). (6, 6) or (N, 6, 6);
        also accepts 36-element rows (N, 36) and returns the same shape."""
        c = np.asarray(cov, dtype=float)
        flat = c.shape[-1] == 36
        m = c.reshape(*c.shape[:-1], 6, 6) if flat else c
        if m.shape[-2:] != (6, 6):
            raise ValueError(f"covariance must be (..., 6, 6) or (..., 36), got {c.shape}")
        B = self.pose_rotation
        out = B @ m @ B.T  # batched: faster than flat GEMMs here (no BLAS threads)
        return out.reshape(c.shape) if flat else out

    def position_covariance_to_map(self, cov: ArrayLike) -> FloatArray:
        """3×3 position covariances (m², ``earth`` axes) to ENU axes: ``R C Rᵀ``; (3, 3) or
        (N, 3, 3). The ENU block is what sensor_msgs/NavSatFix carries."""
        c = np.asarray(cov, dtype=float)
        return self.rotation @ c @ self.rotation.T

    # ---------------------------------------------------------------- poses
    def pose_to_map(
        self, positions: ArrayLike, quaternions: ArrayLike, covariances: ArrayLike | None = None
    ) -> tuple[FloatArray, FloatArray, FloatArray | None]:
        """Poses in ``earth`` (positions (N, 3) m, quaternions (N, 4) xyzw, optional 6×6
        covariances) to ``map``; twist in ``base_link`` is unchanged by the frame change."""
        cov = None if covariances is None else self.covariance_to_map(covariances)
        return self.to_map(positions), self.quaternion_to_map(quaternions), cov


class LocalEnuFrame:
    """ECEF ⇄ local ENU conversions for a class whose ``frame`` is a `MapFrame`
    (the simulator's analytic lines keep their geometry in that ENU frame)."""

    frame: MapFrame

    @property
    def origin_ecef(self) -> FloatArray:
        """ECEF (m) of the local ENU origin."""
        return self.frame.origin.copy()

    @property
    def enu_to_ecef_rotation(self) -> FloatArray:
        """(3, 3) rotation taking ENU vectors to ECEF vectors (columns east, north, up)."""
        return self.frame.rotation.T.copy()

    def enu_to_ecef(self, p: ArrayLike) -> FloatArray:
        """Local ENU points (N, 3) or (3,) to ECEF (m)."""
        return self.frame.to_earth(p)

    def ecef_to_enu(self, p: ArrayLike) -> FloatArray:
        """ECEF points (N, 3) or (3,) to local ENU (m)."""
        return self.frame.to_map(p)


def _qmul(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton product a ⊗ b of xyzw quaternions, a (4,), b (N, 4) (plain numpy: scipy's
    Rotation product costs ~3 µs per quaternion)."""
    ax, ay, az, aw = (float(v) for v in a)
    x, y, z, w = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    return np.column_stack(
        [
            aw * x + ax * w + ay * z - az * y,
            aw * y - ax * z + ay * w + az * x,
            aw * z + ax * y - ay * x + az * w,
            aw * w - ax * x - ay * y - az * z,
        ]
    )


def _canonical(q: FloatArray) -> FloatArray:
    """Quaternions with w >= 0 (same rotation; deterministic sign)."""
    return np.where(q[:, 3:4] < 0.0, -q, q)


def default_datum(track: TrackModel) -> tuple[float, float, float]:
    """[lat deg, lon deg, ellipsoidal h m] of the track's first left-rail point: the datum to
    *suggest* when ``map_datum`` is not set (never applied silently)."""
    lat, lon, h = (float(v) for v in ecef_to_lla(np.asarray(track.position(0.0), dtype=float)))
    return lat, lon, h


def datum_hint(track: TrackModel) -> str:
    """One log line suggesting a ``map_datum`` for ``track`` (rounded to 1e-7 deg, 1 mm)."""
    lat, lon, h = default_datum(track)
    return f"map_datum not set; e.g. map_datum: [{lat:.7f}, {lon:.7f}, {h:.3f}]"
