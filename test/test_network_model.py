"""Network model: GeoJSON/YAML loading, validation errors, joins, nearest-track projection."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pyproj
import pytest

from rail_localization.errors import TrackFileError
from rail_localization.geodesy import lla_to_ecef
from rail_localization.network import NetworkError, load_network, network_from_geojson

DATA = (
    Path(
        os.environ.get(
            "RAIL_SHARED_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"
        )
    )
    / "belgium_airport_gnss"
)
LAT0, LON0 = 50.9, 4.48
M_PER_DEG_LAT = 111_250.0


def _lonlat(x: float, y: float) -> list[float]:
    """Approximate lon/lat (deg) of a point x east, y north (m) of (LAT0, LON0)."""
    return [
        float(LON0 + x / (M_PER_DEG_LAT * np.cos(np.radians(LAT0)))),
        float(LAT0 + y / M_PER_DEG_LAT),
    ]


def _line(tid: str, pts: list[tuple[float, float]]) -> dict[str, Any]:
    return {
        "type": "Feature",
        "properties": {"id": tid},
        "geometry": {"type": "LineString", "coordinates": [_lonlat(*p) for p in pts]},
    }


def _rel(a: str, pa: int, b: str, pb: int, nav: str = "both") -> dict[str, Any]:
    return {
        "type": "Feature",
        "geometry": {"type": "Point", "coordinates": [LON0, LAT0]},
        "properties": {
            "type": "netrelation",
            "netelementA": a,
            "positionOnA": pa,
            "netelementB": b,
            "positionOnB": pb,
            "navigability": nav,
        },
    }


def switch_doc(nav: str = "both") -> dict[str, Any]:
    """A: (0,0)→(200,0); B continues straight to (400,0); C diverges to (400,30)."""
    return {
        "type": "FeatureCollection",
        "features": [
            _line("A", [(0, 0), (100, 0), (200, 0)]),
            _line("B", [(200, 0), (300, 0), (400, 0)]),
            _line("C", [(200, 0), (300, 10), (400, 30)]),
            _rel("A", 1, "B", 0, nav),
            _rel("A", 1, "C", 0, nav),
        ],
    }


def test_geojson_switch_lengths_and_successors() -> None:
    net = network_from_geojson(switch_doc())
    a, b, c = (net.index(i) for i in "ABC")
    geod = pyproj.Geod(ellps="WGS84")
    for feat in switch_doc()["features"][:3]:
        lon, lat = np.array(feat["geometry"]["coordinates"]).T
        geodesic = geod.line_length(lon, lat)  # the plane frame keeps lengths to < 1e-5
        assert net.track(feat["properties"]["id"]).length == pytest.approx(geodesic, rel=1e-5)
    assert sorted(net.successors(a, "last")) == [(b, "first"), (c, "first")]
    assert net.successors(b, "first") == [(a, "last")]
    assert net.successors(a, "first") == []
    assert net.route(a, c) == []
    assert net.route(b, c) is None  # B → C would reverse at the switch


@pytest.mark.parametrize(
    "nav, a_to_b, b_to_a",
    [("AB", True, False), ("BA", False, True), ("none", False, False), ("both", True, True)],
)
def test_navigability(nav: str, a_to_b: bool, b_to_a: bool) -> None:
    net = network_from_geojson(switch_doc(nav))
    a, b = net.index("A"), net.index("B")
    assert ((b, "first") in net.successors(a, "last")) is a_to_b
    assert ((a, "last") in net.successors(b, "first")) is b_to_a


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda d: d["features"].append(_line("A", [(0, 5), (10, 5)])), "duplicate id 'A'"),
        (lambda d: d["features"][3]["properties"].update(netelementB="X"), "unknown track id 'X'"),
        (
            lambda d: d["features"][3]["properties"].update(positionOnB=1),
            "has no end 'last' at track 'B'",
        ),
        (lambda d: d["features"][3]["properties"].update(positionOnA=2), "expected 0 or 1"),
        (lambda d: d["features"][3]["properties"].pop("netelementB"), "dangling connection"),
        (lambda d: d["features"][3]["properties"].update(navigability="sometimes"), "navigability"),
        (lambda d: d.update(features=[]), "expected a GeoJSON FeatureCollection|no LineString"),
    ],
)
def test_geojson_validation_errors(mutate: Any, match: str, tmp_path: Path) -> None:
    doc = switch_doc()
    mutate(doc)
    path = tmp_path / "net.geojson"
    path.write_text(json.dumps(doc))
    with pytest.raises(NetworkError, match=match) as info:
        load_network(path)
    msg = str(info.value)
    assert "\n" not in msg and str(path) in msg
    assert isinstance(info.value, TrackFileError) and isinstance(info.value, ValueError)


def test_missing_file_and_bad_json(tmp_path: Path) -> None:
    with pytest.raises(NetworkError, match="file not found"):
        load_network(tmp_path / "none.geojson")
    (tmp_path / "bad.geojson").write_text("{")
    with pytest.raises(NetworkError, match="invalid JSON"):
        load_network(tmp_path / "bad.geojson")


def _enu_line(x0: float, x1: float, y: float, n: int = 20) -> list[list[float]]:
    """lon/lat/h (EPSG:4979) points of an east-west line at y m north."""
    return [[*_lonlat(float(x), y), 100.0] for x in np.linspace(x0, x1, n)]


def _write_yaml(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "net.yaml"
    p.write_text(text)
    return p


def _yaml_net(connections: str = "") -> str:
    return (
        "crs: EPSG:4979\ntracks:\n"
        f"  - {{id: main, centreline: {_enu_line(0, 100, 0)}}}\n"
        f"  - {{id: next, centreline: {_enu_line(100, 200, 0)}}}\n"
        f"  - {{id: far, centreline: {_enu_line(300, 400, 0)}}}\n" + connections
    )


def test_yaml_centreline_tracks_join_ends_and_rails(tmp_path: Path) -> None:
    net = load_network(_write_yaml(tmp_path, _yaml_net()))
    assert net.is_3d and net.ids == ["main", "next", "far"]
    m, n, f = (net.index(i) for i in ("main", "next", "far"))
    assert net.successors(m, "last") == [(n, "first")]
    assert net.successors(f, "first") == [] and net.successors(f, "last") == []
    model = net.track("main").model
    assert model is not None
    # rails at ±0.75 m from the centreline, horizontal (same height): gauge 1.5 m, no cant
    s = np.linspace(5, 95, 10)
    left = model.position(s)
    right = model.right.position(np.asarray(model.right_s(s)))
    np.testing.assert_allclose(np.linalg.norm(left - right, axis=1), 1.5, atol=2e-3)
    centre = lla_to_ecef(LAT0, _lonlat(50, 0)[0], 100.0)
    assert np.min(np.linalg.norm(0.5 * (left + right) - centre, axis=1)) < 6.0
    assert net.track("main").length == pytest.approx(100.0, rel=3e-2)


@pytest.mark.parametrize(
    "conn, match",
    [
        (
            "connections:\n  - {a: main, a_end: last, b: nope, b_end: first}\n",
            "unknown track id 'nope'",
        ),
        ("connections:\n  - {a: main, a_end: last, b: far, b_end: first}\n", "m apart"),
        (
            "connections:\n  - {a: main, a_end: middle, b: next, b_end: first}\n",
            "'first' or 'last'",
        ),
        ("connections:\n  - {a: main, a_end: last}\n", "dangling connection"),
        ("connections:\n  - {a: main, a_end: last, b: main, b_end: last}\n", "dangling connection"),
    ],
)
def test_yaml_connection_errors(conn: str, match: str, tmp_path: Path) -> None:
    with pytest.raises(NetworkError, match=match) as info:
        load_network(_write_yaml(tmp_path, _yaml_net(conn)))
    assert "\n" not in str(info.value) and "connections[0]" in str(info.value)


def test_yaml_duplicate_and_missing_rails(tmp_path: Path) -> None:
    dup = _yaml_net().replace("id: far", "id: main")
    with pytest.raises(NetworkError, match=r"tracks\[2\]\.id: duplicate id 'main'"):
        load_network(_write_yaml(tmp_path, dup))
    bad = _yaml_net().replace("centreline: ", "rails: ", 1)
    with pytest.raises(NetworkError, match=r"tracks\[0\] \(main\): unknown key"):
        load_network(_write_yaml(tmp_path, bad))


def test_explicit_connection_navigability_yaml(tmp_path: Path) -> None:
    conn = "connections:\n  - {a: main, a_end: last, b: next, b_end: first, navigability: AB}\n"
    net = load_network(_write_yaml(tmp_path, _yaml_net(conn)))
    m, n = net.index("main"), net.index("next")
    assert net.successors(m, "last") == [(n, "first")] and net.successors(n, "first") == []


def test_projection_is_exact_against_brute_force() -> None:
    net = network_from_geojson(switch_doc())
    rng = np.random.default_rng(3)
    pts = rng.uniform([-50, -60], [450, 80], size=(400, 2))
    r = net.projector.nearest(pts, k=2)
    for i, p in enumerate(pts):
        best = np.inf
        for t in net.tracks:
            a, d = t.xy[:-1], np.diff(t.xy, axis=0)
            u = np.clip(np.einsum("ij,ij->i", p - a, d) / np.einsum("ij,ij->i", d, d), 0, 1)
            best = min(best, float(np.min(np.linalg.norm(p - (a + u[:, None] * d), axis=1))))
        assert r.distance[i] == pytest.approx(best, abs=1e-9)
        t = net.tracks[r.track[i]]
        np.testing.assert_allclose(t.point(r.s[i]), r.point[i], atol=1e-6)


def test_within_radius_lists_each_track_once() -> None:
    net = network_from_geojson(switch_doc())
    p = net.tracks[net.index("A")].point(190.0) + np.array([0.0, 3.0])
    c = net.projector.within(p[None, :], 20.0)
    assert sorted(net.ids[k] for k in c.track) == ["A", "B", "C"]
    a = list(c.track).index(net.index("A"))
    assert c.distance[a] == pytest.approx(3.0, abs=1e-6) and c.s[a] == pytest.approx(190.0, abs=0.5)


@pytest.mark.skipif(not DATA.is_dir(), reason="shared data not present")
def test_shared_airport_network_loads() -> None:
    net = load_network(DATA / "network_airport.geojson")
    assert len(net.tracks) == 74 and len(net.connections) == 142
    assert sum(c.navigability == "none" for c in net.connections) == 53
    assert not net.is_3d


@pytest.mark.parametrize(
    "text, match",
    [
        ("crs: EPSG:4979\n", r"key 'tracks': expected a non-empty list"),
        ("tracks: []\n", r"key 'tracks': expected a non-empty list"),
        (
            "crs: EPSG:99999\ntracks:\n"
            "  - {id: a, centreline: [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]]}\n",
            r"key 'crs': expected a 3D CRS",
        ),
        (
            "tracks:\n  - {id: a, centreline: [[0, 0, 0], [1, 0, 0]]}\n",
            r"tracks\[0\] \(a\)\.centreline: expected >= 4",
        ),
        (
            "tracks:\n  - {id: a, alignment: {file: line.xml}}\n",
            "design alignments in networks are not supported",
        ),
        (
            "tracks:\n  - {id: a, left_rail: [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]]}\n",
            "expected left_rail and right_rail, or centreline",
        ),
        (
            "tracks:\n  - {centreline: [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]]}\n",
            r"tracks\[0\]\.id: expected a non-empty string",
        ),
        ("tracks: [\n", "invalid YAML"),
    ],
)
def test_yaml_file_errors(text: str, match: str, tmp_path: Path) -> None:
    p = _write_yaml(tmp_path, text)
    with pytest.raises(NetworkError, match=match) as info:
        load_network(p)
    assert "\n" not in str(info.value) and str(p) in str(info.value)


def test_geojson_bad_coordinates(tmp_path: Path) -> None:
    doc = switch_doc()
    doc["features"][0]["geometry"]["coordinates"] = [[500.0, 50.0], [4.0, 50.0]]
    p = tmp_path / "n.geojson"
    p.write_text(json.dumps(doc))
    with pytest.raises(NetworkError, match=r"features\[0\]\.geometry: expected WGS84 lon/lat"):
        load_network(p)
