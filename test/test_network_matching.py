"""GNSS-only track path on a network: path choice at a switch, a short link kept, outliers,
causality of `filtered`, track_path.json, and one real log end to end."""

from __future__ import annotations

import itertools
import json
import os
from pathlib import Path

import numpy as np
import pytest
from test_network_model import _line, _rel, switch_doc

from rail_localization.network import (
    match_gnss,
    network_from_geojson,
    score_path,
    track_path_json,
    wrong_track_fraction,
)

DATA = (
    Path(
        os.environ.get(
            "RAIL_SHARED_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"
        )
    )
    / "belgium_airport_gnss"
)


def _drive(net, route: list[tuple[str, int]], speed: float = 20.0, dt: float = 0.4):  # type: ignore[no-untyped-def]
    """Truth positions along (track id, direction) legs at constant speed: t_ns, xy, track."""
    pts, trk = [], []
    carry = 0.0
    for tid, d in route:
        t = net.track(tid)
        s = np.arange(carry, t.length, speed * dt)
        carry = s[-1] + speed * dt - t.length if len(s) else carry - t.length
        ss = s if d > 0 else t.length - s
        pts.append(t.point(ss))
        trk += [tid] * len(ss)
    xy = np.vstack(pts)
    t_ns = (np.arange(len(xy)) * dt * 1e9).astype(np.int64)
    return t_ns, xy, trk


def _fixes(net, xy, sigma: float, seed: int):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    noisy = xy + rng.normal(scale=sigma, size=xy.shape)
    ll = net.frame.to_lonlat(noisy)
    return ll[:, 1], ll[:, 0], np.full(len(xy), sigma), np.zeros(len(xy), dtype=int)


def _same_but_at_the_joint(found: list[str], truth: list[str]) -> None:
    """Equal per fix, except at most one fix on either side of a change of track (a joint
    is not resolved finer than the fixes' spacing and noise)."""
    bad = [i for i, (a, b) in enumerate(zip(found, truth, strict=True)) if a != b]
    joints = [i for i in range(1, len(truth)) if truth[i] != truth[i - 1]]
    assert all(any(abs(i - j) <= 1 for j in joints) for i in bad), bad


@pytest.mark.parametrize("branch", ["B", "C"])
def test_switch_way_found(branch: str) -> None:
    net = network_from_geojson(switch_doc())
    t_ns, xy, truth = _drive(net, [("A", 1), (branch, 1)])
    lat, lon, sig, st = _fixes(net, xy, 1.0, seed=1)
    res = match_gnss(net, t_ns, lat, lon, sig, st)
    assert res["smoothed"].sequence() == ["A", branch]
    # causal: may hesitate just after the switch (the branches still overlap), then settles
    f = res["filtered"].track
    assert f[0] == "A" and all(x == branch for x in f[-20:])
    _same_but_at_the_joint(res["smoothed"].track, truth)
    inside = np.array([np.linalg.norm(p - q) for p, q in zip(res["smoothed"].xy, xy, strict=True)])
    assert np.percentile(inside, 90) < 3.0


def test_outlier_jumps_do_not_change_the_path() -> None:
    net = network_from_geojson(switch_doc())
    t_ns, xy, truth = _drive(net, [("A", 1), ("C", 1)])
    _, _, sig, st = _fixes(net, xy, 0.5, seed=2)
    rng = np.random.default_rng(5)
    jump = rng.choice(len(xy), size=len(xy) // 10, replace=False)
    bad = xy.copy()
    bad[jump] += [0.0, -200.0]  # 200 m jumps, still labelled RTK
    ll = net.frame.to_lonlat(bad + rng.normal(scale=0.5, size=xy.shape))
    res = match_gnss(net, t_ns, ll[:, 1], ll[:, 0], sig, st)
    assert res["smoothed"].sequence() == ["A", "C"]
    _same_but_at_the_joint(res["smoothed"].track, truth)


def test_short_link_without_fixes_stays_on_the_path() -> None:
    doc = {
        "type": "FeatureCollection",
        "features": [
            _line("A", [(0, 0), (200, 0)]),
            _line("L", [(200, 0), (206, 0)]),
            _line("B", [(206, 0), (400, 0)]),
            _line("X", [(200, 0), (300, 30), (400, 60)]),
            _rel("A", 1, "L", 0),
            _rel("L", 1, "B", 0),
            _rel("A", 1, "X", 0),
        ],
    }
    net = network_from_geojson(doc)
    t_ns, xy, truth = _drive(net, [("A", 1), ("L", 1), ("B", 1)], speed=25.0)
    assert truth.count("L") <= 1  # at most one fix on the 6 m link
    lat, lon, sig, st = _fixes(net, xy, 0.5, seed=3)
    res = match_gnss(net, t_ns, lat, lon, sig, st)
    assert res["smoothed"].sequence() == ["A", "L", "B"]
    doc_json = track_path_json(res)
    assert [e["track"] for e in doc_json["methods"]["smoothed"]] == ["A", "L", "B"]
    json.dumps(doc_json)  # serialisable
    entries = doc_json["methods"]["smoothed"]
    assert all(e["first_stamp"] <= e["last_stamp"] for e in entries)
    assert all(a["last_stamp"] <= b["first_stamp"] for a, b in itertools.pairwise(entries))


def test_filtered_is_causal() -> None:
    net = network_from_geojson(switch_doc())
    t_ns, xy, _ = _drive(net, [("A", 1), ("C", 1)])
    lat, lon, sig, st = _fixes(net, xy, 2.0, seed=4)
    full = match_gnss(net, t_ns, lat, lon, sig, st)["filtered"]
    m = len(t_ns) // 2 + 3
    part = match_gnss(net, t_ns[:m], lat[:m], lon[:m], sig[:m], st[:m])["filtered"]
    assert part.track == full.track[:m]
    np.testing.assert_allclose(part.s, full.s[:m])


def test_no_fix_rows_are_ignored() -> None:
    net = network_from_geojson(switch_doc())
    t_ns, xy, truth = _drive(net, [("A", 1), ("B", 1)])
    lat, lon, sig, st = _fixes(net, xy, 0.5, seed=6)
    st = st.copy()
    lat = lat.copy()
    st[5:15] = -1
    lat[5:15] = lat[5:15] + 0.01  # 1 km off, but NO_FIX
    res = match_gnss(net, t_ns, lat, lon, sig, st)
    _same_but_at_the_joint(res["smoothed"].track, truth)


def test_score_path() -> None:
    truth = [
        {"track": "A", "first_stamp": 0.0, "last_stamp": 10.0},
        {"track": "B", "first_stamp": 10.0, "last_stamp": 20.0},
    ]
    found = [
        {"track": "A", "first_stamp": 0.0, "last_stamp": 12.0},
        {"track": "B", "first_stamp": 12.0, "last_stamp": 20.0},
    ]
    sc = score_path(found, truth)
    assert sc.sequence_equal and sc.wrong_fraction == pytest.approx(0.1, abs=0.01)
    assert wrong_track_fraction(truth, truth) == 0.0
    assert not score_path(found[:1], ["A", "B"]).sequence_equal


@pytest.mark.skipif(not DATA.is_dir(), reason="shared data not present")
def test_real_log_end_to_end() -> None:
    from rail_localization.gnss_import import read_gnss_csv
    from rail_localization.network import load_network

    net = load_network(DATA / "network_airport.geojson")
    name = "log_28554_L36-A_to_L36C-A.csv"
    expected = json.loads((DATA / "expected_paths.json").read_text())[name]
    log = read_gnss_csv(DATA / "logs" / name)
    res = match_gnss(net, log.stamp_ns, log.latitude, log.longitude, log.sigma_h, log.status)
    assert res["smoothed"].sequence() == expected


def test_live_filter_equals_filtered_method() -> None:
    from rail_localization.network.matching import NetworkFilter

    net = network_from_geojson(switch_doc())
    t_ns, xy, _ = _drive(net, [("A", 1), ("C", 1)])
    lat, lon, sig, st = _fixes(net, xy, 1.0, seed=7)
    batch = match_gnss(net, t_ns, lat, lon, sig, st)["filtered"]
    live = NetworkFilter(net)
    est = [
        live.update(int(a), b, c, d, int(e))
        for a, b, c, d, e in zip(t_ns, lat, lon, sig, st, strict=True)
    ]
    assert [e.track for e in est] == batch.track
    np.testing.assert_allclose([e.s for e in est], batch.s, atol=1e-9)
    np.testing.assert_allclose([e.probability for e in est], batch.probability, rtol=1e-9)
    assert est[-1].track == "C" and est[-1].hypotheses >= 1
    with pytest.raises(ValueError, match="not after"):
        live.update(int(t_ns[-1]), lat[0], lon[0], 1.0, 0)


def test_direction_and_ecef_heading() -> None:
    from rail_localization.geodesy import ecef_to_lla, enu_basis
    from rail_localization.network import trajectory_ecef

    net = network_from_geojson(switch_doc())
    t_ns, xy, _ = _drive(net, [("B", -1), ("A", -1)])  # westbound, s decreasing
    lat, lon, sig, st = _fixes(net, xy, 0.5, seed=8)
    sm = match_gnss(net, t_ns, lat, lon, sig, st)["smoothed"]
    assert sm.sequence() == ["B", "A"] and np.all(sm.direction == -1)
    pos, head = trajectory_ecef(net, sm)
    lla = ecef_to_lla(pos)
    np.testing.assert_allclose(lla[:, 2], 0.0, atol=1e-6)  # 2-D network: height 0
    np.testing.assert_allclose(lla[:, [1, 0]], sm.lonlat, atol=1e-9)
    for p, h in zip(pos[::10], head[::10], strict=True):
        east, _, up = enu_basis(p) @ h
        assert east < -0.99 and abs(up) < 1e-3  # heading west, horizontal
