"""WGS84 geodesy helpers: geodetic ⇄ ECEF (EPSG:4978), CRS conversion and local ENU bases."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pyproj
from numpy.typing import ArrayLike, NDArray

from rail_localization.errors import RailLocalizationError

ECEF_CRS = "EPSG:4978"
LLA_CRS = "EPSG:4979"  # WGS84 geographic 3D: lon, lat (deg), ellipsoidal height (m)


class UnknownCRSError(RailLocalizationError):
    """A coordinate reference system that pyproj does not know, or that is not 3D."""


@lru_cache(maxsize=32)
def _transformer(src: str, dst: str) -> pyproj.Transformer:
    try:
        src_crs = pyproj.CRS.from_user_input(src)
        dst_crs = pyproj.CRS.from_user_input(dst)
    except pyproj.exceptions.CRSError as exc:
        raise UnknownCRSError(f"unknown CRS {src!r} or {dst!r}: {exc}") from exc
    return pyproj.Transformer.from_crs(src_crs, dst_crs, always_xy=True)


def lla_to_ecef(lat_deg: ArrayLike, lon_deg: ArrayLike, h_m: ArrayLike) -> NDArray[np.float64]:
    """WGS84 latitude, longitude (deg) and ellipsoidal height (m) to ECEF (m).

    Scalars give shape (3,), arrays of length N give (N, 3).
    """
    lat = np.asarray(lat_deg, dtype=float)
    lon = np.asarray(lon_deg, dtype=float)
    h = np.asarray(h_m, dtype=float)
    scalar = lat.ndim == 0 and lon.ndim == 0 and h.ndim == 0
    lat, lon, h = np.broadcast_arrays(np.atleast_1d(lat), np.atleast_1d(lon), np.atleast_1d(h))
    x, y, z = _transformer(LLA_CRS, ECEF_CRS).transform(lon.ravel(), lat.ravel(), h.ravel())
    out = np.column_stack([x, y, z]).astype(float)
    return out[0] if scalar else out


def ecef_to_lla(xyz: ArrayLike) -> NDArray[np.float64]:
    """ECEF (m), shape (3,) or (N, 3), to [lat_deg, lon_deg, h_m] of the same shape."""
    p = np.asarray(xyz, dtype=float)
    q = np.atleast_2d(p)
    lon, lat, h = _transformer(ECEF_CRS, LLA_CRS).transform(q[:, 0], q[:, 1], q[:, 2])
    out = np.column_stack([lat, lon, h]).astype(float)
    return out[0] if p.ndim == 1 else out


def to_ecef(points: ArrayLike, crs: str) -> NDArray[np.float64]:
    """Convert (N, 3) points in any 3D CRS known to pyproj (always_xy axis order) to ECEF (N, 3).

    Raises UnknownCRSError (a ValueError) if pyproj does not know ``crs`` or it is not 3D.
    """
    p = np.atleast_2d(np.asarray(points, dtype=float))
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {np.shape(points)}")
    try:
        src = pyproj.CRS.from_user_input(crs)
    except (pyproj.exceptions.CRSError, TypeError) as exc:
        raise UnknownCRSError(f"unknown CRS {crs!r}: {exc}") from exc
    if src == pyproj.CRS.from_user_input(ECEF_CRS):
        return p.copy()
    if len(src.axis_info) < 3:
        raise UnknownCRSError(f"CRS {crs!r} is not 3D (it has {len(src.axis_info)} axes)")
    x, y, z = _transformer(str(crs), ECEF_CRS).transform(p[:, 0], p[:, 1], p[:, 2])
    out = np.column_stack([x, y, z]).astype(float)
    if not np.all(np.isfinite(out)):
        raise UnknownCRSError(f"CRS {crs!r}: conversion to ECEF gave non-finite coordinates")
    return out


_A = 6378137.0
_F = 1.0 / 298.257223563
_E2 = _F * (2.0 - _F)


def geodetic_up(ecef: ArrayLike) -> NDArray[np.float64]:
    """Unit geodetic (WGS84 ellipsoid-normal) up at ECEF points (m); (3,) -> (3,), (N, 3) -> (N, 3).

    Pure numpy (no pyproj call) so that it is cheap per point; fixed-point iteration on the
    geodetic latitude, converged to ~1e-15 rad for heights within ±100 km of the ellipsoid.
    """
    p = np.asarray(ecef, dtype=float)
    q = np.atleast_2d(p)
    x, y, z = q[:, 0], q[:, 1], q[:, 2]
    rho = np.hypot(x, y)
    lat = np.arctan2(z, rho * (1.0 - _E2))
    for _ in range(4):
        sl = np.sin(lat)
        n = _A / np.sqrt(1.0 - _E2 * sl * sl)
        lat = np.arctan2(z + _E2 * n * sl, rho)
    lon = np.arctan2(y, x)
    cp = np.cos(lat)
    up = np.column_stack([cp * np.cos(lon), cp * np.sin(lon), np.sin(lat)])
    return up[0] if p.ndim == 1 else up


def geodetic_sincos(x: float, y: float, z: float) -> tuple[float, float, float, float]:
    """(sin lat, cos lat, sin lon, cos lon) of the geodetic position of one ECEF point (m).

    Plain ``math`` (a few µs), for scalar fast paths. Geodetic up is
    (cos lat cos lon, cos lat sin lon, sin lat).
    """
    rho = math.hypot(x, y)
    lat = math.atan2(z, rho * (1.0 - _E2))
    for _ in range(4):
        sl = math.sin(lat)
        lat = math.atan2(z + _E2 * _A / math.sqrt(1.0 - _E2 * sl * sl) * sl, rho)
    if rho > 1e-9:
        cl, sn = x / rho, y / rho
    else:  # at a pole: longitude is arbitrary, take 0
        cl, sn = 1.0, 0.0
    return math.sin(lat), math.cos(lat), sn, cl


def enu_basis(ecef_point: ArrayLike) -> NDArray[np.float64]:
    """Rows east, north, up (geodetic, WGS84) at an ECEF point (m): the (3, 3) rotation ECEF→ENU."""
    x, y, z = (float(v) for v in np.asarray(ecef_point, dtype=float).reshape(3))
    sp, cp, sl, cl = geodetic_sincos(x, y, z)
    return np.array(
        [
            [-sl, cl, 0.0],
            [-sp * cl, -sp * sl, cp],
            [cp * cl, cp * sl, sp],
        ]
    )
