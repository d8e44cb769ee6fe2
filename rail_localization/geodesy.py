"""WGS84 geodesy helpers: geodetic ⇄ ECEF (EPSG:4978), CRS conversion and local ENU bases."""

from __future__ import annotations

import math
import warnings
from functools import lru_cache

import numpy as np
import pyproj
from numpy.typing import ArrayLike, NDArray
from pyproj.transformer import TransformerGroup

from rail_localization.errors import RailLocalizationError

ECEF_CRS = "EPSG:4978"
LLA_CRS = "EPSG:4979"  # WGS84 geographic 3D: lon, lat (deg), ellipsoidal height (m)


class UnknownCRSError(RailLocalizationError):
    """A coordinate reference system that pyproj does not know, or that is not 3D."""


class MissingGridError(UnknownCRSError):
    """The best transformation of a CRS needs a grid (e.g. a geoid model) that is not installed."""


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


def _parse_crs(crs: str) -> pyproj.CRS:
    try:
        return pyproj.CRS.from_user_input(crs)
    except (pyproj.exceptions.CRSError, TypeError) as exc:
        raise UnknownCRSError(f"unknown CRS {crs!r}: {exc}") from exc


def has_orthometric_height(crs: str) -> bool:
    """Whether ``crs`` is compound with a vertical (gravity-related, not ellipsoidal) height."""
    src = _parse_crs(crs)
    return bool(src.is_compound) and any(c.is_vertical for c in src.sub_crs_list)


@lru_cache(maxsize=32)
def _best_transformer(src: str, dst: str) -> pyproj.Transformer:
    """The best transformation src → dst (always_xy); MissingGridError if it is unavailable."""
    with warnings.catch_warnings():  # TransformerGroup warns on stderr; we raise instead
        warnings.simplefilter("ignore")
        group = TransformerGroup(_parse_crs(src), _parse_crs(dst), always_xy=True)
    if not group.best_available or not group.transformers:
        grids = sorted(
            {
                g.short_name
                for op in group.unavailable_operations[:1]
                for g in op.grids
                if not g.available
            }
        )
        raise MissingGridError(
            f"CRS {src!r}: the best transformation to {dst} needs the grid"
            f" {', '.join(grids) or '(unknown)'}, which is not installed; install it (e.g."
            " `projsync --file NAME`, or PROJ_NETWORK=ON) or, for heights, set the track-file"
            " key geoid_undulation (m, ellipsoidal = orthometric + N)"
        )
    return group.transformers[0]


def crs_to_ecef(
    points: ArrayLike, crs: str, *, geoid_undulation: float | None = None
) -> NDArray[np.float64]:
    """(N, 3) points in a 3-D CRS (always_xy axis order) to ECEF (N, 3), heights never guessed.

    Only the best transformation pyproj knows is used (MissingGridError names the missing
    grid otherwise). With ``geoid_undulation`` N (m) and a compound CRS with orthometric
    heights H, the horizontal part goes through the 2-D CRS and the ellipsoidal height is H + N.
    """
    p = np.atleast_2d(np.asarray(points, dtype=float))
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {np.shape(points)}")
    src = _parse_crs(crs)
    if geoid_undulation is not None:
        if not has_orthometric_height(crs):
            raise UnknownCRSError(
                f"CRS {crs!r} has no orthometric height: geoid_undulation applies only to a"
                " compound CRS with a vertical (gravity-related) height, e.g. EPSG:2056+5728"
            )
        horiz = src.sub_crs_list[0].to_2d()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            group = TransformerGroup(horiz, pyproj.CRS.from_epsg(4326), always_xy=True)
        if not group.best_available or not group.transformers:
            raise MissingGridError(
                f"CRS {crs!r}: the best horizontal transformation to WGS 84 needs a grid that"
                " is not installed"
            )
        lon, lat = group.transformers[0].transform(p[:, 0], p[:, 1])
        out = np.asarray(lla_to_ecef(lat, lon, p[:, 2] + float(geoid_undulation)), dtype=float)
        out = out.reshape(-1, 3)
    else:
        if src == pyproj.CRS.from_user_input(ECEF_CRS):
            return p.copy()
        if len(src.axis_info) < 3:
            raise UnknownCRSError(f"CRS {crs!r} is not 3D (it has {len(src.axis_info)} axes)")
        x, y, z = _best_transformer(str(crs), ECEF_CRS).transform(p[:, 0], p[:, 1], p[:, 2])
        out = np.column_stack([x, y, z]).astype(float)
    if not np.all(np.isfinite(out)):
        raise UnknownCRSError(f"CRS {crs!r}: conversion to ECEF gave non-finite coordinates")
    return out


def plausibility_warnings(point: ArrayLike, crs: str) -> list[str]:
    """One-line warnings about where a (3,) point given in ``crs`` lands on the Earth.

    Far (> 1°) outside the CRS's area of use, or, for a geographic CRS, |lat| < |lon| <= 90
    (what a lat, lon pair written in lon, lat order gives in Europe; a heuristic that can also
    fire on a correct file in e.g. Africa or eastern America). The point is quoted as lat/lon.
    """
    src = _parse_crs(crs)
    q = np.asarray(point, dtype=float).ravel()
    base = src.sub_crs_list[0] if src.is_compound else src
    if base.is_geocentric:
        lat, lon, _ = (float(v) for v in ecef_to_lla(q))
    else:  # horizontal position only (any available transformation will do for this check)
        t = pyproj.Transformer.from_crs(base.to_2d(), pyproj.CRS.from_epsg(4326), always_xy=True)
        lon, lat = (float(v) for v in t.transform(q[0], q[1]))
        if not (math.isfinite(lat) and math.isfinite(lon)):
            return [f"the first point {q.tolist()!r} does not convert to lat/lon in {crs}"]
    out: list[str] = []
    area = base.area_of_use
    if area is not None:
        w, s, e, n = area.bounds
        inside_lon = (w - 1.0 <= lon <= e + 1.0) if w <= e else (lon >= w - 1.0 or lon <= e + 1.0)
        if not (s - 1.0 <= lat <= n + 1.0 and inside_lon):
            out.append(
                f"the first point lies at lat {lat:.6f}, lon {lon:.6f}, outside the area of use"
                f" of {crs} ({area.name}: lon {w:g}..{e:g}, lat {s:g}..{n:g}); wrong CRS or"
                " swapped coordinates?"
            )
    if base.is_geographic and abs(lat) < abs(lon) <= 90.0:
        out.append(
            f"the first point lies at lat {lat:.6f}, lon {lon:.6f}; if the line is at lat"
            f" {lon:.6f}, lon {lat:.6f}, the file has lat and lon swapped (track files are"
            " x = lon, y = lat)"
        )
    return out
