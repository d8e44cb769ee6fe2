"""Generated networks: analytic geometry of the joints and the track spacing, the YAML round
trip through ``network.load_network``, shared survey at the joints, landmarks, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rail_localization.geodesy import ecef_to_lla
from rail_localization.network import load_network
from rail_localization.network.generate import (
    KINDS,
    GeneratedNetwork,
    SurveyOptions,
    TrackPiece,
    double_track,
    generate,
    junction,
    network_document,
    survey_network,
    write_network_file,
)
from rail_localization.simulation import SimulationError


def _end(t: TrackPiece, end: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Left rail, right rail and the unit centreline direction leaving the track at an end."""
    v = 0.0 if end == "first" else t.ulen
    h = 1e-3 if end == "first" else -1e-3
    left, right = t.rails_ecef([v])
    c0, c1 = t.centreline_ecef([v, v + h])
    inward = (c1 - c0) / np.linalg.norm(c1 - c0)
    return left[0], right[0], -inward


@pytest.mark.parametrize("kind", KINDS)
def test_rails_continuous_at_every_joint(kind: str) -> None:
    net = generate(kind)
    assert net.connections
    for c in net.connections:
        la, ra, ta = _end(net.track(c.a), c.a_end)
        lb, rb, tb = _end(net.track(c.b), c.b_end)
        # a.last -> b.first: same orientation, left rail meets left rail
        assert (c.a_end, c.b_end) == ("last", "first")
        assert np.linalg.norm(la - lb) < 1e-3 and np.linalg.norm(ra - rb) < 1e-3
        assert np.linalg.norm(la - lb) < 1e-6  # in fact exact to rounding
        # the tangent carries on: leaving a = entering b (the opposite of "leaving b")
        assert float(np.dot(ta, -tb)) > 1.0 - 1e-9


@pytest.mark.parametrize("spacing", [4.0, 5.0])
def test_double_track_spacing_and_crossover(spacing: float) -> None:
    net = double_track(spacing=spacing)
    up, down = net.track("up_2"), net.track("down_2")
    # at every point of down_2 the up line is `spacing` m to its right, horizontally
    v = np.linspace(0.0, down.ulen, 7)
    p = down.centreline_ecef(v)
    q = up.line.enu_to_ecef(up.line.centerline_enu(np.linspace(0, up.line.length, 20001)))
    for x in p:
        d = q - x
        up_axis = np.asarray(up.line.enu_to_ecef_rotation)[:, 2]
        horiz = d - np.outer(d @ up_axis, up_axis)
        assert np.min(np.linalg.norm(horiz, axis=1)) == pytest.approx(spacing, abs=2e-3)
    # the crossover ends on down, `spacing` m to the left of where it left up
    a = net.track("crossover").centreline_ecef([0.0])[0]
    b = net.track("crossover").centreline_ecef([net.track("crossover").ulen])[0]
    n = net.track("up_1").normal_ecef([net.track("up_1").ulen])[0]
    assert float(np.dot(b - a, n)) == pytest.approx(spacing, abs=1e-6)


def test_junction_legs_diverge_and_differ_in_length() -> None:
    net = junction(main_length=250.0, branch_length=150.0)
    main, branch = net.track("main"), net.track("branch")
    assert main.length == pytest.approx(250.0, abs=1e-9)
    # the right-diverging branch: its left rail is the outer one, longer than 150 m
    assert branch.length > 150.0
    gap = np.linalg.norm(main.centreline_ecef([150.0])[0] - branch.centreline_ecef([150.0])[0])
    # chord offset of an arc: at least (L - transition)^2 / (2 R) for R = 300 m
    assert gap > (150.0 - 10.0) ** 2 / (2 * 300.0)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("crs", ["EPSG:4978", "EPSG:4979"])
def test_round_trip_through_load_network(kind: str, crs: str, tmp_path: Path) -> None:
    net = generate(kind)
    sv = survey_network(net, SurveyOptions(), np.random.default_rng(5))
    path = write_network_file(tmp_path / "net.yaml", net, sv, crs=crs)
    loaded = load_network(path)
    assert loaded.is_3d and loaded.ids == [t.id for t in net.tracks]
    got = {(c.a, c.a_end, c.b, c.b_end, c.navigability) for c in loaded.connections}
    assert got == {(c.a, c.a_end, c.b, c.b_end, c.navigability) for c in net.connections}
    assert [lm.id for lm in loaded.landmarks] == list(sv.landmark_ids)
    lm = np.array([lm.position for lm in loaded.landmarks])
    assert np.max(np.abs(lm - sv.landmarks)) < 1e-6
    for t in net.tracks:
        model = loaded.track(t.id).model
        assert model is not None
        left = sv.rails[t.id][0]
        assert np.linalg.norm(model.left.position([0.0])[0] - left[0]) < 1e-6
        assert model.length == pytest.approx(t.length, abs=0.2)  # survey noise, spline fit
    # switch legs are not joined to each other: leaving a leg backwards leads to one track
    leg = {"double_track": "up_2", "station": "main_2", "junction": "main"}[kind]
    k = loaded.index(leg)
    assert len(loaded.successors(k, "first")) == 1


@pytest.mark.parametrize("model", ["independent", "trolley"])
def test_survey_shared_at_joints_and_noise(model: str) -> None:
    net = generate("station")
    opts = SurveyOptions(model=model, sigma=0.02, common_sigma=0.015, rail_sigma=0.001)
    sv = survey_network(net, opts, np.random.default_rng(1))
    for c in net.connections:
        ia, ib = (0 if c.a_end == "first" else -1), (0 if c.b_end == "first" else -1)
        for side in (0, 1):
            assert np.array_equal(sv.rails[c.a][side][ia], sv.rails[c.b][side][ib])
    errs, rail_rail = [], []
    for t in net.tracks:
        left, right = sv.rails[t.id]
        assert len(left) >= 4
        # surveyed points every <= spacing m along the track, ends included
        v = np.linspace(0.0, t.length, len(left))
        assert v[1] - v[0] <= opts.spacing + 1e-9
        tl, tr = t.rails_ecef(t.u_of_s_left(v))
        errs.append(left - tl)
        rail_rail.append((left - tl) - (right - tr))
    e = np.vstack(errs)
    expected = opts.sigma if model == "independent" else np.hypot(0.015, 0.001)
    assert np.std(e) == pytest.approx(expected, rel=0.25)
    if model == "trolley":  # both rails share the station error
        assert np.std(np.vstack(rail_rail)) == pytest.approx(0.001 * np.sqrt(2), rel=0.3)
    assert sv.sigma == pytest.approx(expected)


def test_landmarks_beside_their_track_and_away_from_others() -> None:
    net = double_track()
    opts = SurveyOptions(landmark_spacing=50.0)
    sv = survey_network(net, opts, np.random.default_rng(2))
    # every 50 m (mid-stretch) on up_1/2, down_1/2; none on the crossover, between the tracks
    expected = sum(int(net.track(t).length // 50.0) for t in ("up_1", "up_2", "down_1", "down_2"))
    assert len(sv.landmark_ids) == expected == 4 + 6 + 4 + 4
    dense = {t.id: np.vstack(t.rails_ecef(np.linspace(0, t.ulen, 2001))) for t in net.tracks}
    lateral = 0.5 * net.gauge + opts.landmark_offset
    for lid, p in zip(sv.landmark_ids, sv.landmarks_true, strict=True):
        own = lid.rsplit("_T", 1)[0]
        d_own = np.min(np.linalg.norm(dense[own] - p, axis=1))
        # beyond the nearer rail by landmark_offset, landmark_height up
        assert d_own == pytest.approx(np.hypot(opts.landmark_offset, 1.0), abs=0.01)
        assert d_own < lateral
        for tid, pts in dense.items():
            assert np.min(np.linalg.norm(pts - p, axis=1)) > 2.0, (lid, tid)


def test_document_crs_4979_is_lon_lat_h(tmp_path: Path) -> None:
    net = generate("junction")
    sv = survey_network(net, SurveyOptions(sigma=0.0, landmark_sigma=0.0), np.random.default_rng(0))
    doc = network_document(net, sv, crs="EPSG:4979")
    lon, lat, h = doc["tracks"][0]["left_rail"][0]
    lla = ecef_to_lla(sv.rails["approach"][0][:1])[0]
    assert (lat, lon, h) == pytest.approx(tuple(lla), abs=1e-12)


def test_unknown_kind_and_bad_options() -> None:
    with pytest.raises(SimulationError, match="unknown network kind 'loop'"):
        generate("loop")
    with pytest.raises(SimulationError, match="crossover_at"):
        double_track(length=200.0, crossover_at=120.0)
    net: GeneratedNetwork = generate("junction")
    with pytest.raises(SimulationError, match=r"unknown track id 'nope'.*approach, main, branch"):
        net.track("nope")
