"""What to draw of a track (network): rail polylines and landmarks, in ``map`` or ``earth``.

Rails are sampled from their splines and then thinned (Douglas–Peucker) so that the polyline
stays within ``CHORD_TOLERANCE`` = 1 mm of the model everywhere: on a straight line a vertex
per ~hundreds of metres, on a 300 m radius one per ~1.5 m (chord error ≈ L²/(8R)). The
sample step is refined from the rail's largest curvature so that sampling itself costs at
most a tenth of the tolerance. Pure numpy; no ROS.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rail_localization.mapframe import MapFrame

FloatArray = NDArray[np.float64]

CHORD_TOLERANCE = 1e-3  # m, largest distance of the model from the drawn polyline
SAMPLE_STEP = 0.25  # m, initial spline sampling step (refined on tight curves)

# RGBA in [0, 1], one colour per rail (same on every track of a network)
RAIL_COLOURS: dict[str, tuple[float, float, float, float]] = {
    "left": (0.90, 0.40, 0.05, 1.0),  # orange
    "right": (0.10, 0.45, 0.85, 1.0),  # blue
}
LANDMARK_COLOUR = (0.85, 0.10, 0.10, 1.0)


class RailCurve(Protocol):
    """A rail model: arc length ``length`` (m) and ``position(s)`` ECEF (N, 3) for s (N,)."""

    length: float

    def position(self, s: ArrayLike) -> FloatArray: ...


class TrackLike(Protocol):
    """Anything with ``left``, ``right`` rails and ``landmarks`` (a ``TrackModel``)."""

    left: Any
    right: Any
    landmarks: Any


Rail = RailCurve | ArrayLike | None
Tracks = TrackLike | Mapping[str, TrackLike] | Sequence[tuple[str, Rail, Rail]]


@dataclass(frozen=True)
class RailPolyline:
    """One rail of one track as a polyline: points (N, 3) m in ``map`` (or ECEF without a frame)."""

    track_id: str
    rail: str  # "left" | "right"
    points: FloatArray


@dataclass(frozen=True)
class LandmarkPoint:
    """A surveyed target: its id and position (3,) m in ``map`` (or ECEF without a frame)."""

    id: str
    position: FloatArray


def simplify_polyline(points: ArrayLike, tolerance: float) -> NDArray[np.intp]:
    """Indices of the vertices Douglas–Peucker keeps: every input point lies within
    ``tolerance`` (m) of the kept polyline's segment between its neighbouring kept vertices.
    First and last are always kept."""
    p = np.asarray(points, dtype=float)
    n = len(p)
    if n <= 2:
        return np.arange(n, dtype=np.intp)
    keep = np.zeros(n, dtype=bool)
    keep[0] = keep[-1] = True
    stack = [(0, n - 1)]
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        seg = p[b] - p[a]
        q = p[a + 1 : b] - p[a]
        ll = float(seg @ seg)
        if ll > 0.0:
            t = np.clip(q @ seg / ll, 0.0, 1.0)
            d = np.linalg.norm(q - t[:, None] * seg, axis=1)
        else:
            d = np.linalg.norm(q, axis=1)
        i = int(np.argmax(d))
        if d[i] > tolerance:
            k = a + 1 + i
            keep[k] = True
            stack.append((a, k))
            stack.append((k, b))
    return np.flatnonzero(keep)


def sample_rail(rail: RailCurve, *, tolerance: float = CHORD_TOLERANCE) -> FloatArray:
    """ECEF samples (N, 3) of a rail model, fine enough that the sample polygon is within
    ``tolerance``/10 of the curve (step ≤ sqrt(0.8 tolerance / κ_max), κ from the samples)."""
    length = float(rail.length)
    n = max(4, math.ceil(length / SAMPLE_STEP) + 1)
    s = np.linspace(0.0, length, n)
    p = np.asarray(rail.position(s), dtype=float)
    h = length / (n - 1)
    kappa = float(np.max(np.linalg.norm(p[2:] - 2 * p[1:-1] + p[:-2], axis=1))) / (h * h)
    if kappa > 0.0:
        step = math.sqrt(8.0 * 0.1 * tolerance / kappa)
        if step < h:
            n = math.ceil(length / step) + 1
            p = np.asarray(rail.position(np.linspace(0.0, length, n)), dtype=float)
    return p


def _rail_points(rail: Rail, tolerance: float) -> FloatArray | None:
    if rail is None:
        return None
    if hasattr(rail, "position") and hasattr(rail, "length"):
        return sample_rail(rail, tolerance=tolerance)  # type: ignore[arg-type]
    p = np.asarray(rail, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 2:
        raise ValueError(f"rail points must have shape (N >= 2, 3), got {p.shape}")
    return p


def _track_items(tracks: Tracks) -> list[tuple[str, Rail, Rail, Iterable[Any]]]:
    """(track id, left, right, landmarks) for a track model, a mapping id → model, or tuples."""
    if hasattr(tracks, "left") and hasattr(tracks, "right"):
        t: Any = tracks
        return [("track", t.left, t.right, getattr(t, "landmarks", ()))]
    if isinstance(tracks, Mapping):
        return [(str(k), v.left, v.right, getattr(v, "landmarks", ())) for k, v in tracks.items()]
    out: list[tuple[str, Rail, Rail, Iterable[Any]]] = []
    for i, item in enumerate(tracks):
        if len(item) != 3:
            raise ValueError(
                f"tracks[{i}]: expected (track_id, left, right), got {len(item)} items"
            )
        tid, left, right = item
        out.append((str(tid), left, right, ()))
    return out


def rail_polylines(
    tracks: Tracks, frame: MapFrame | None = None, *, tolerance: float = CHORD_TOLERANCE
) -> list[RailPolyline]:
    """One polyline per rail per track (left, then right; a missing rail is skipped), thinned to
    ``tolerance`` (m) of the model, in ``frame`` (``map``) or in ECEF without one.

    ``tracks``: a ``TrackModel`` (track id ``"track"``), a mapping track id → ``TrackModel``
    (a network), or a sequence of ``(track_id, left, right)`` where a rail is a rail model
    (``length``, ``position(s)``), an (N, 3) ECEF polyline, or None.
    """
    out: list[RailPolyline] = []
    for tid, left, right, _ in _track_items(tracks):
        for name, rail in (("left", left), ("right", right)):
            p = _rail_points(rail, tolerance)
            if p is None:
                continue
            local = frame.to_map(p) if frame is not None else p
            keep = simplify_polyline(local, 0.9 * tolerance)
            out.append(RailPolyline(tid, name, np.ascontiguousarray(local[keep])))
    return out


def landmark_points(
    tracks: Tracks | None = None,
    frame: MapFrame | None = None,
    *,
    landmarks: Iterable[Any] | None = None,
) -> list[LandmarkPoint]:
    """Surveyed targets (id, position in ``map`` or ECEF): ``landmarks`` if given (items with
    ``id`` and ``position`` ECEF, or (id, position) pairs), else those of ``tracks``;
    an id shared by several tracks of a network is listed once."""
    items: list[Any] = []
    if landmarks is not None:
        items = list(landmarks)
    elif tracks is not None:
        for _, _, _, lms in _track_items(tracks):
            items.extend(lms)
    out: list[LandmarkPoint] = []
    seen: set[str] = set()
    for lm in items:
        lid, pos = (lm.id, lm.position) if hasattr(lm, "id") else (lm[0], lm[1])
        if str(lid) in seen:
            continue
        seen.add(str(lid))
        p = np.asarray(pos, dtype=float).reshape(3)
        out.append(LandmarkPoint(str(lid), frame.to_map(p) if frame is not None else p))
    return out
