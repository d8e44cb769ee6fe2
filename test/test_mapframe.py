"""The map frame: ENU against pyproj's topocentric conversion, float32 precision, rotations."""

from __future__ import annotations

import numpy as np
import pyproj
import pytest
from scipy.spatial.transform import Rotation

from rail_localization.geodesy import enu_basis, lla_to_ecef
from rail_localization.mapframe import (
    MapDatumError,
    MapFrame,
    datum_hint,
    default_datum,
    parse_datum,
)
from rail_localization.simulation import SimulationConfig, simulate
from rail_localization.track import track_from_points

DATUMS = [(40.4168, -3.7038, 657.0), (-33.86, 151.21, 30.0), (69.6, 18.9, -12.5), (0.0, 0.0, 0.0)]


def _points_near(frame: MapFrame, radius: float, n: int, seed: int) -> np.ndarray:
    """ECEF points within ``radius`` m horizontally and ±200 m vertically of the datum."""
    rng = np.random.default_rng(seed)
    r = radius * np.sqrt(rng.uniform(0.0, 1.0, n))
    a = rng.uniform(0.0, 2 * np.pi, n)
    enu = np.column_stack([r * np.cos(a), r * np.sin(a), rng.uniform(-200.0, 200.0, n)])
    return frame.origin + enu @ frame.rotation  # exact inverse of the ENU rotation


@pytest.mark.parametrize("datum", DATUMS)
def test_enu_matches_pyproj_topocentric(datum: tuple[float, float, float]) -> None:
    lat, lon, h = datum
    frame = MapFrame(datum)
    topo = pyproj.Transformer.from_pipeline(
        f"+proj=topocentric +ellps=WGS84 +lat_0={lat} +lon_0={lon} +h_0={h}"
    )
    rng = np.random.default_rng(7)
    # points by geodetic coordinates, up to ~10 km away and ±500 m in height
    lla = np.column_stack(
        [
            lat + rng.uniform(-0.09, 0.09, 400),
            lon + rng.uniform(-0.09, 0.09, 400),
            h + rng.uniform(-500.0, 500.0, 400),
        ]
    )
    ecef = lla_to_ecef(lla[:, 0], lla[:, 1], lla[:, 2])
    e, n, u = topo.transform(ecef[:, 0], ecef[:, 1], ecef[:, 2])
    ref = np.column_stack([e, n, u])
    got = frame.to_map(ecef)
    assert np.max(np.abs(got - ref)) < 1e-4  # 0.1 mm
    assert np.max(np.abs(frame.to_earth(got) - ecef)) < 1e-6
    # the datum itself is the origin; the geodesy module's ENU basis agrees
    assert np.allclose(frame.to_map(frame.origin), 0.0, atol=1e-9)
    assert np.allclose(frame.rotation, enu_basis(frame.origin), atol=1e-12)


@pytest.mark.parametrize("datum", DATUMS[:3])
def test_float32_round_trip_within_8_km(datum: tuple[float, float, float]) -> None:
    frame = MapFrame(datum)
    ecef = _points_near(frame, 8000.0, 5000, seed=3)
    local32 = frame.to_map(ecef).astype(np.float32)  # what RViz / Foxglove draw
    back = frame.to_earth(local32.astype(np.float64))
    err = np.linalg.norm(back - ecef, axis=1)
    assert np.max(err) <= 1e-3
    # the point of the map frame: the same points as float32 ECEF are off by decimetres
    ecef32 = ecef.astype(np.float32).astype(np.float64)
    assert np.max(np.linalg.norm(ecef32 - ecef, axis=1)) > 0.1


def test_quaternions_and_transform_are_consistent() -> None:
    frame = MapFrame((47.3769, 8.5417, 408.0))
    rng = np.random.default_rng(11)
    q_earth = Rotation.random(50, random_state=rng).as_quat()
    q_map = frame.quaternion_to_map(q_earth)
    assert np.all(q_map[:, 3] >= 0.0)
    # a body vector expressed in map = R_earth→map applied to the body vector in earth
    v = rng.normal(size=(50, 3))
    in_earth = Rotation.from_quat(q_earth).apply(v)
    in_map = Rotation.from_quat(q_map).apply(v)
    assert np.allclose(in_map, in_earth @ frame.rotation.T, atol=1e-12)
    for qe, qm in zip(q_earth[:5], q_map[:5], strict=True):  # the scalar fast path agrees
        assert np.allclose(frame.quat_to_map(*qe), qm, atol=1e-15)
    pts = rng.normal(scale=1e4, size=(5, 3)) + frame.origin
    for pe, pm in zip(pts, frame.to_map(pts), strict=True):
        assert np.allclose(frame.point_to_map(*pe), pm, atol=1e-9)
    back = frame.quaternion_to_earth(q_map)
    assert np.allclose(
        Rotation.from_quat(back).as_matrix(), Rotation.from_quat(q_earth).as_matrix()
    )
    assert frame.quaternion_to_map(q_earth[0]).shape == (4,)
    # earth → map tf: p_earth = t + R(q) p_map
    t, q = frame.earth_to_map_transform()
    p_map = rng.normal(scale=1000.0, size=(20, 3))
    assert np.allclose(t + Rotation.from_quat(q).apply(p_map), frame.to_earth(p_map), atol=1e-6)
    # a body frame aligned with map axes (identity in map) has the tf's rotation in earth
    assert np.allclose(Rotation.from_quat(frame.quaternion_to_earth([0, 0, 0, 1])).as_quat(), q)
    # map's z axis is geodetic up at the datum, x points east (no north component)
    up = Rotation.from_quat(q).apply([0.0, 0.0, 1.0])
    assert np.allclose(up, frame.origin / np.linalg.norm(frame.origin), atol=4e-3)  # geocentric
    assert np.allclose(up, enu_basis(frame.origin)[2], atol=1e-12)  # geodetic


def test_covariance_rotation() -> None:
    frame = MapFrame((52.0, 5.0, 0.0))
    rng = np.random.default_rng(5)
    A = rng.normal(size=(4, 6, 6))
    cov = A @ np.swapaxes(A, 1, 2)  # SPD
    out = frame.covariance_to_map(cov)
    # the position variance along any map direction d equals that along R^T d in earth
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    de = frame.rotation.T @ d
    assert np.allclose(d @ out[:, :3, :3] @ d, de @ cov[:, :3, :3] @ de)
    assert np.allclose(np.linalg.eigvalsh(out), np.linalg.eigvalsh(cov))  # a rotation
    assert np.allclose(frame.covariance_to_map(cov.reshape(4, 36)), out.reshape(4, 36))
    # the batched path is B C Bᵀ also for a non-symmetric C (no transposition slips)
    B = np.kron(np.eye(2), frame.rotation)
    assert np.allclose(frame.covariance_to_map(A), B @ A @ B.T, atol=1e-12)
    assert np.allclose(frame.covariance_to_map(A[0]), B @ A[0] @ B.T, atol=1e-12)
    # the pose covariance built for a track tangent along east has its along-track variance on x
    east_earth = frame.rotation[0]
    c = np.zeros((6, 6))
    c[:3, :3] = 0.04 * np.outer(east_earth, east_earth) + 1e-6 * np.eye(3)
    m = frame.covariance_to_map(c)
    assert m[0, 0] == pytest.approx(0.04 + 1e-6)
    assert m[1, 1] == pytest.approx(1e-6)
    with pytest.raises(ValueError):
        frame.covariance_to_map(np.eye(5))


def test_default_datum_is_the_first_left_rail_point_and_is_only_suggested() -> None:
    run = simulate(SimulationConfig(forward_distance=20.0, landmarks=2, fixes=0))
    track = track_from_points(run.survey.left, run.survey.right)
    lat, lon, h = default_datum(track)
    frame = MapFrame((lat, lon, h))
    assert np.linalg.norm(frame.to_map(track.position(0.0))) < 1e-6
    hint = datum_hint(track)
    assert hint.startswith("map_datum not set; e.g. map_datum: [")
    assert f"{lat:.7f}" in hint and f"{h:.3f}" in hint


@pytest.mark.parametrize(
    ("value", "needle"),
    [
        ([91.0, 0.0, 0.0], "map_datum[0] (latitude) = 91.0"),
        ([0.0, 400.0, 0.0], "map_datum[1] (longitude)"),
        ([0.0, 0.0, float("nan")], "3 finite numbers"),
        ([0.0, 0.0], "3 finite numbers"),
        ("north", "expected [lat deg, lon deg, ellipsoidal h m]"),
        (None, "expected [lat deg"),
    ],
)
def test_bad_datum_is_one_clear_line(value: object, needle: str) -> None:
    with pytest.raises(MapDatumError) as exc:
        parse_datum(value)
    msg = str(exc.value)
    assert needle in msg and "\n" not in msg
    assert isinstance(exc.value, ValueError)
