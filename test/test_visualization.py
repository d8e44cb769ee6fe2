"""Rail polylines within 1 mm of the model, with few vertices; landmarks; networks."""

from __future__ import annotations

import numpy as np
import pytest

from rail_localization.geodesy import lla_to_ecef
from rail_localization.mapframe import MapFrame, default_datum
from rail_localization.simulation import SimulationConfig, simulate
from rail_localization.track import TrackModel, track_from_points
from rail_localization.visualization import (
    CHORD_TOLERANCE,
    landmark_points,
    rail_polylines,
    simplify_polyline,
)


@pytest.fixture(scope="module")
def track() -> TrackModel:
    run = simulate(SimulationConfig(forward_distance=60.0, landmarks=3, fixes=0))
    s = run.survey
    lms = [{"id": i, "position": p} for i, p in zip(s.landmark_ids, s.landmarks, strict=True)]
    return track_from_points(s.left, s.right, landmarks=lms)


def _max_distance_to_polyline(poly: np.ndarray, pts: np.ndarray) -> float:
    """Largest distance of ``pts`` (in order along the curve) to the polyline ``poly``:
    each point against the nearest of all segments (exact, brute force)."""
    a, b = poly[:-1], poly[1:]
    ab = b - a
    ll = np.einsum("ij,ij->i", ab, ab)
    worst = 0.0
    for chunk in np.array_split(pts, max(1, len(pts) // 2000)):
        q = chunk[:, None, :] - a[None, :, :]
        t = np.clip(np.einsum("kij,ij->ki", q, ab) / ll, 0.0, 1.0)
        d = np.linalg.norm(q - t[..., None] * ab, axis=2)
        worst = max(worst, float(np.max(np.min(d, axis=1))))
    return worst


def _circle_rail(radius: float, length: float, frame: MapFrame) -> np.ndarray:
    """Dense ECEF points of a horizontal circular arc of ``radius`` m in ``frame``."""
    phi = np.linspace(0.0, length / radius, 20001)
    enu = np.column_stack([radius * np.sin(phi), radius * (1 - np.cos(phi)), np.zeros_like(phi)])
    return frame.to_earth(enu)


def test_rails_within_1_mm_of_the_model_with_few_vertices(track: TrackModel) -> None:
    frame = MapFrame(default_datum(track))
    polys = rail_polylines(track, frame)
    assert [(p.track_id, p.rail) for p in polys] == [("track", "left"), ("track", "right")]
    for poly, rail in zip(polys, (track.left, track.right), strict=True):
        dense = frame.to_map(rail.position(np.linspace(0.0, rail.length, 40001)))
        assert _max_distance_to_polyline(poly.points, dense) <= CHORD_TOLERANCE
        assert np.allclose(poly.points[0], dense[0]) and np.allclose(poly.points[-1], dense[-1])
        # far fewer vertices than a fixed 0.1 m sampling, and more than a single chord
        assert 3 <= len(poly.points) < rail.length / 1.0
    # the left rail starts at the datum (default_datum)
    assert np.linalg.norm(polys[0].points[0]) < 1e-6


@pytest.mark.parametrize("radius", [50.0, 300.0, 3000.0])
def test_vertex_spacing_follows_the_sagitta_rule(radius: float) -> None:
    frame = MapFrame((45.0, 7.0, 300.0))
    arc = _circle_rail(radius, 200.0, frame)
    polys = rail_polylines([("t", arc, None)], frame)
    assert len(polys) == 1
    pts = polys[0].points
    assert _max_distance_to_polyline(pts, frame.to_map(arc)) <= CHORD_TOLERANCE
    spacing = np.median(np.linalg.norm(np.diff(pts, axis=0), axis=1))
    ideal = np.sqrt(8.0 * radius * 0.9 * CHORD_TOLERANCE)  # chord with 0.9 mm sagitta
    assert 0.5 * ideal <= spacing <= 1.01 * ideal


def test_network_of_tracks_and_landmarks(track: TrackModel) -> None:
    frame = MapFrame(default_datum(track))
    second = TrackModel(track.right, track.left, landmarks=track.landmarks)
    polys = rail_polylines({"main": track, "branch": second}, frame)
    assert [(p.track_id, p.rail) for p in polys] == [
        ("main", "left"),
        ("main", "right"),
        ("branch", "left"),
        ("branch", "right"),
    ]
    lms = landmark_points({"main": track, "branch": second}, frame)
    assert [m.id for m in lms] == [m.id for m in track.landmarks]  # shared ids listed once
    for got, lm in zip(lms, track.landmarks, strict=True):
        assert np.allclose(frame.to_earth(got.position), lm.position, atol=1e-6)
    # without a frame: ECEF
    ecef = landmark_points(landmarks=[("X", lla_to_ecef(45.0, 7.0, 0.0))])
    assert ecef[0].id == "X" and np.linalg.norm(ecef[0].position) > 6e6


def test_simplify_keeps_corners_and_ends() -> None:
    p = np.array([[0, 0, 0], [1, 0.0004, 0], [2, 0, 0], [2, 1, 0], [2, 2, 0.0]])
    assert simplify_polyline(p, 1e-3).tolist() == [0, 2, 4]
    assert simplify_polyline(p[:2], 1e-3).tolist() == [0, 1]
    with pytest.raises(ValueError, match=r"tracks\[0\]"):
        rail_polylines([("a", p)])  # type: ignore[list-item]
