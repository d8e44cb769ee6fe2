"""YAML network files (../shared/INTERFACE.md "Track networks") and ``load_network``.

```yaml
crs: EPSG:4979             # of every coordinate below (default EPSG:4978)
rail_head_distance: 1.5    # m, for centreline-only tracks (default 1.5)
tracks:
  - {id: main, left_rail: [[x, y, z], ...], right_rail: [[x, y, z], ...]}
  - {id: link, centreline: [[x, y, z], ...]}   # rails at ±rail_head_distance/2, no cant
connections:               # optional; without it, track ends within 0.01 m are joined
  - {a: main, a_end: last, b: link, b_end: first, navigability: both}
landmarks:
  - {id: T1, position: [x, y, z]}
```
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rail_localization.errors import TrackFileError
from rail_localization.geodesy import ECEF_CRS, UnknownCRSError, geodetic_up, to_ecef
from rail_localization.network.model import (
    Connection,
    NetworkError,
    NetworkTrack,
    TrackNetwork,
    check_connections,
    check_ids,
    frame_for,
    join_ends,
)

DEFAULT_RAIL_HEAD_DISTANCE = 1.5  # m
SAMPLE_SPACING = 1.0  # m between the plane samples of a 3-D track's centreline
_TRACK_KEYS = ("id", "left_rail", "right_rail", "centreline", "alignment")


def _points(value: Any, where: str) -> np.ndarray:
    try:
        p = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise NetworkError(f"{where}: expected a list of [x, y, z] ({exc})") from exc
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 4 or not np.all(np.isfinite(p)):
        raise NetworkError(f"{where}: expected >= 4 finite [x, y, z] points, got {p.shape}")
    return p


def rails_from_centreline(centre: np.ndarray, gauge: float) -> tuple[np.ndarray, np.ndarray]:
    """Left and right rails (N, 3) ECEF m at ±gauge/2 from an ECEF centreline, horizontal
    (perpendicular to the tangent and to the geodetic up: no cant)."""
    t = np.gradient(centre, axis=0)
    up = geodetic_up(centre)
    left = np.cross(up, t)
    left /= np.linalg.norm(left, axis=1, keepdims=True)
    return centre + 0.5 * gauge * left, centre - 0.5 * gauge * left


def network_from_yaml(doc: Any, source: str = "<memory>") -> TrackNetwork:
    """Build a validated TrackNetwork from a parsed YAML network document."""
    from rail_localization.track import Landmark, track_from_points

    if not isinstance(doc, dict) or not isinstance(doc.get("tracks"), list) or not doc["tracks"]:
        raise NetworkError(f"{source}: key 'tracks': expected a non-empty list of tracks")
    crs = doc.get("crs") or ECEF_CRS
    if not isinstance(crs, str):
        raise NetworkError(f"{source}: key 'crs': expected a CRS string, got {crs!r}")
    gauge = doc.get("rail_head_distance", DEFAULT_RAIL_HEAD_DISTANCE)
    if not isinstance(gauge, (int, float)) or not (math.isfinite(gauge) and gauge > 0):
        raise NetworkError(f"{source}: key 'rail_head_distance': expected metres > 0")
    raw = doc["tracks"]
    for i, t in enumerate(raw):
        if not isinstance(t, dict):
            raise NetworkError(f"{source}: tracks[{i}]: expected a mapping with id and rails")
    check_ids([t.get("id") for t in raw], source)

    def ecef(p: np.ndarray, where: str) -> np.ndarray:
        try:
            return to_ecef(p, crs)
        except UnknownCRSError as exc:
            raise NetworkError(
                f"{source}: key 'crs': expected a 3D CRS pyproj knows ({exc})"
            ) from exc

    models = []
    for i, t in enumerate(raw):
        where = f"{source}: tracks[{i}] ({t['id']})"
        unknown = sorted(str(k) for k in t if k not in _TRACK_KEYS)
        if unknown:
            raise NetworkError(f"{where}: unknown key(s) {unknown} (expected {list(_TRACK_KEYS)})")
        if "alignment" in t:
            raise NetworkError(
                f"{where}.alignment: design alignments in networks are not supported yet"
            )
        if "centreline" in t:
            c = ecef(_points(t["centreline"], f"{where}.centreline"), where)
            left, right = rails_from_centreline(c, float(gauge))
        elif "left_rail" in t and "right_rail" in t:
            left = ecef(_points(t["left_rail"], f"{where}.left_rail"), where)
            right = ecef(_points(t["right_rail"], f"{where}.right_rail"), where)
        else:
            raise NetworkError(f"{where}: expected left_rail and right_rail, or centreline")
        try:
            models.append(
                track_from_points(left, right, rail_head_distance=float(gauge), source=where)
            )
        except TrackFileError as exc:
            raise NetworkError(str(exc)) from exc
    # plane samples of each centreline (mid-rail), s = left-rail distance
    samples = []
    for m in models:
        s = np.linspace(0.0, m.length, max(2, math.ceil(m.length / SAMPLE_SPACING) + 1))
        mid = 0.5 * (m.left.position(s) + m.right.position(np.asarray(m.right_s(s))))
        samples.append((s, mid))
    from rail_localization.geodesy import ecef_to_lla

    frame = frame_for(ecef_to_lla(mid)[:, [1, 0]] for _, mid in samples)
    tracks = [
        NetworkTrack(str(t["id"]), frame.from_ecef(mid), s, model=m)
        for t, (s, mid), m in zip(raw, samples, models, strict=True)
    ]
    raw_c = doc.get("connections")
    if raw_c is None:
        connections = join_ends(tracks)
    else:
        if not isinstance(raw_c, list):
            raise NetworkError(f"{source}: key 'connections': expected a list")
        connections = []
        for i, c in enumerate(raw_c):
            if not isinstance(c, dict):
                raise NetworkError(f"{source}: connections[{i}]: expected a mapping")
            for key in ("a", "b"):
                if c.get(key) is None:
                    raise NetworkError(
                        f"{source}: connections[{i}].{key}: dangling connection (no track)"
                    )
            connections.append(
                Connection(
                    str(c["a"]),
                    str(c.get("a_end")),
                    str(c["b"]),
                    str(c.get("b_end")),
                    str(c.get("navigability", "both")),
                )
            )
        check_connections(tracks, connections, source)
    lms = []
    for i, lm in enumerate(doc.get("landmarks") or []):
        if not isinstance(lm, dict) or "id" not in lm or "position" not in lm:
            raise NetworkError(f"{source}: landmarks[{i}]: expected {{id, position: [x, y, z]}}")
        p = np.asarray(lm["position"], dtype=float).reshape(1, 3)
        lms.append(Landmark(str(lm["id"]), ecef(p, f"landmarks[{i}]")[0]))
    return TrackNetwork(tracks, connections, frame, tuple(lms), source=source, is_3d=True)


def load_network(path: str | Path) -> TrackNetwork:
    """Load a network: GeoJSON (``.geojson``/``.json``) or YAML with a ``tracks`` key.
    NetworkError (a TrackFileError, ValueError) names file, key and index on bad input."""
    src = str(path)
    if Path(path).suffix.lower() in (".geojson", ".json"):
        from rail_localization.network.geojson import load_geojson_network

        return load_geojson_network(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise NetworkError(f"{src}: file not found (expected a network file)") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise NetworkError(f"{src}: cannot read the network file ({exc})") from exc
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise NetworkError(f"{src}: invalid YAML ({str(exc).splitlines()[0]})") from exc
    return network_from_yaml(doc, src)


def is_network_file(path: str | Path) -> bool:
    """Whether a track file is a network (GeoJSON, or YAML with a top-level ``tracks`` key)."""
    if Path(path).suffix.lower() in (".geojson", ".json"):
        return True
    try:
        with Path(path).open(encoding="utf-8") as f:
            return any(line.startswith("tracks:") for line in f)
    except OSError:
        return False
