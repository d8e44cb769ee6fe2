"""GeoJSON networks (the format of ../shared/data/belgium_airport_gnss/network_airport.geojson).

A ``FeatureCollection`` of centreline ``LineString`` features with ``properties.id`` (WGS84
lon/lat; heights, if any, are ignored: the network is 2-D) and ``Point`` features with
``properties.type = "netrelation"``: ``netelementA``/``netelementB`` (track ids),
``positionOnA``/``positionOnB`` (0 = the element's first vertex, 1 = its last) and
``navigability`` (``both`` | ``AB`` | ``BA`` | ``none``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from rail_localization.network.model import (
    Connection,
    NetworkError,
    TrackNetwork,
    check_connections,
    check_ids,
    frame_for,
    polyline_track,
)


def _lonlat(coords: Any, where: str) -> np.ndarray:
    try:
        a = np.array([c[:2] for c in coords], dtype=float)
    except (TypeError, ValueError, IndexError) as exc:
        raise NetworkError(f"{where}: expected a list of [lon, lat] positions ({exc})") from exc
    if a.ndim != 2 or a.shape[0] < 2 or not np.all(np.isfinite(a)):
        raise NetworkError(f"{where}: expected >= 2 finite [lon, lat] positions")
    if np.any(np.abs(a[:, 1]) > 90) or np.any(np.abs(a[:, 0]) > 180):
        raise NetworkError(f"{where}: expected WGS84 lon/lat in degrees")
    return a


def network_from_geojson(doc: Any, source: str = "<memory>") -> TrackNetwork:
    """Build a validated TrackNetwork from a parsed GeoJSON document."""
    if not isinstance(doc, dict) or not isinstance(doc.get("features"), list):
        raise NetworkError(f"{source}: key 'features': expected a GeoJSON FeatureCollection")
    lines: list[tuple[int, Any, np.ndarray]] = []
    relations: list[tuple[int, dict[str, Any]]] = []
    for i, feat in enumerate(doc["features"]):
        where = f"{source}: features[{i}]"
        geom = feat.get("geometry") if isinstance(feat, dict) else None
        props = (feat.get("properties") or {}) if isinstance(feat, dict) else {}
        if not isinstance(geom, dict) or not isinstance(props, dict):
            raise NetworkError(f"{where}: expected a Feature with geometry and properties")
        gtype = geom.get("type")
        if gtype == "LineString":
            tid = props.get("id")
            lines.append((i, tid, _lonlat(geom.get("coordinates"), f"{where}.geometry")))
        elif gtype == "Point" and props.get("type") == "netrelation":
            relations.append((i, props))
    if not lines:
        raise NetworkError(f"{source}: key 'features': no LineString track features")
    check_ids([tid for _, tid, _ in lines], source, "features(LineString)")
    frame = frame_for(ll for _, _, ll in lines)
    tracks = [
        polyline_track(
            tid, frame.from_lonlat(ll[:, 0], ll[:, 1]), source=source, key=f"features[{i}]"
        )
        for i, tid, ll in lines
    ]
    connections = []
    for i, p in relations:
        where = f"{source}: features[{i}].properties"
        ends = []
        for side in ("A", "B"):
            tid = p.get(f"netelement{side}")
            if tid is None:
                raise NetworkError(
                    f"{where}.netelement{side}: dangling connection (no track on side {side})"
                )
            pos = p.get(f"positionOn{side}")
            if pos not in (0, 1) or isinstance(pos, bool):
                raise NetworkError(f"{where}.positionOn{side}: expected 0 or 1, got {pos!r}")
            ends.append((str(tid), "first" if pos == 0 else "last"))
        nav = p.get("navigability", "both")
        connections.append(
            Connection(ends[0][0], ends[0][1], ends[1][0], ends[1][1], nav, id=str(p.get("id", "")))
        )
    check_connections(tracks, connections, source, key="netrelations")
    return TrackNetwork(tracks, connections, frame, source=source, is_3d=False)


def load_geojson_network(path: str | Path) -> TrackNetwork:
    """Load a GeoJSON network file; NetworkError (one line) on bad input."""
    src = str(path)
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise NetworkError(f"{src}: file not found (expected a GeoJSON network)") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise NetworkError(f"{src}: cannot read the network file ({exc})") from exc
    except json.JSONDecodeError as exc:
        raise NetworkError(f"{src}: line {exc.lineno}: invalid JSON ({exc.msg})") from exc
    return network_from_geojson(doc, src)
