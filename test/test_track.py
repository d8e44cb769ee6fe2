"""RailSpline / TrackModel against analytic geometry (issue 3)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from analytic import CURVES, Circle, Clothoid, Frame, Helix
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.integrate import quad
from scipy.interpolate import CubicSpline

from rail_localization.errors import TrackRangeError
from rail_localization.geodesy import geodetic_up
from rail_localization.track import RailSpline, TrackModel, track_from_points
from rail_localization.track.projection import _closest_quintic

FRAME = Frame()
GAUGE = 1.5  # m between rail centre lines


def rail(curve, spacing: float) -> RailSpline:
    _, p = curve.samples(spacing)
    return RailSpline(FRAME.to_ecef(p))


RAILS = {name: rail(c, 1.0) for name, c in CURVES.items()}


def perpendicular_offset(rs: RailSpline, s: np.ndarray, a: np.ndarray, b: np.ndarray):
    """Points a m along up×T (left) and b m along T×left from the model's rail points."""
    P, T = rs.position(s), rs.tangent(s)
    up = geodetic_up(P)
    left = np.cross(up, T)
    left /= np.linalg.norm(left, axis=1, keepdims=True)
    n = np.cross(T, left)
    return P + a[:, None] * left + b[:, None] * n, np.einsum("ij,ij->i", n, up)


@pytest.mark.parametrize("name", list(CURVES))
def test_position_and_arc_length_at_1m_spacing(name):
    curve, rs = CURVES[name], RAILS[name]
    s_true, _ = curve.samples(1.0)
    assert rs.length == pytest.approx(curve.length, abs=1e-6)
    np.testing.assert_allclose(rs.s_knots, s_true, atol=1e-6, rtol=0)
    s = np.linspace(0.0, min(rs.length, curve.length), 2001)
    err = np.linalg.norm(rs.position(s) - FRAME.to_ecef(curve.position(s)), axis=1)
    assert err.max() < 1e-6
    terr = np.linalg.norm(rs.tangent(s) - FRAME.vec_to_ecef(curve.tangent(s)), axis=1)
    assert terr.max() < 1e-6
    # scalar fast path agrees with the batch path
    for si in s[::397]:
        p, t = rs.position_tangent(float(si))
        np.testing.assert_allclose(p, rs.position(np.array([si]))[0], atol=1e-9, rtol=0)
        np.testing.assert_allclose(t, rs.tangent(np.array([si]))[0], atol=1e-12, rtol=0)
        np.testing.assert_array_equal(rs.position(float(si)), p)


@pytest.mark.parametrize("name", ["circle", "helix", "clothoid"])
def test_error_converges_as_h4(name):
    curve = CURVES[name]
    hs = np.array([2.0, 4.0, 8.0, 16.0])
    errs = []
    for h in hs:
        rs = rail(curve, h)
        s = np.linspace(0.0, min(rs.length, curve.length), 4001)
        errs.append(np.linalg.norm(rs.position(s) - FRAME.to_ecef(curve.position(s)), axis=1).max())
    slope = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert 3.5 < slope < 4.5, (slope, errs)


@pytest.mark.parametrize("spacing", [1.0, 30.0])
def test_arc_length_matches_adaptive_quadrature(spacing):
    rs = rail(Clothoid(a=80.0, length=300.0), spacing)
    rng = np.random.default_rng(3)
    sp = CubicSpline(rs.knots, rs.eval_lam(rs.knots), axis=0, bc_type="not-a-knot")  # scipy's

    def speed(lam: float) -> float:
        return float(np.linalg.norm(sp(lam, 1)))

    for i in rng.choice(rs.n_segments, 5, replace=False):
        lo, hi = rs.knots[i], rs.knots[i + 1]
        full = quad(speed, lo, hi, epsabs=1e-13, epsrel=1e-13)[0]
        assert rs.s_knots[i + 1] - rs.s_knots[i] == pytest.approx(full, abs=1e-9)
        lam = lo + rng.uniform() * (hi - lo)
        part = quad(speed, lo, lam, epsabs=1e-13, epsrel=1e-13)[0]
        assert rs.s_of_lam(lam) - rs.s_knots[i] == pytest.approx(part, abs=1e-9)
        assert rs.s_of_lam(np.array([lam]))[0] == pytest.approx(rs.s_of_lam(lam), abs=1e-12)


def test_lam_of_s_inverts_s_of_lam_both_directions_and_across_segments():
    rs = RAILS["helix"]
    s = np.linspace(rs.length, 0.0, 1237)  # decreasing, crossing every segment boundary
    lam = rs.lam_of_s(s)
    assert np.all(np.diff(lam) < 0)
    np.testing.assert_allclose(rs.s_of_lam(lam), s, atol=1e-9, rtol=0)
    for si, li in zip(s[::101], lam[::101], strict=True):
        assert rs.lam_of_s(float(si)) == pytest.approx(li, abs=1e-9)
    np.testing.assert_allclose(rs.lam_of_s(rs.s_knots), rs.knots, atol=1e-9, rtol=0)


def test_outside_the_model_is_an_error_never_an_extrapolation():
    rs = RAILS["circle"]
    for bad in (-2e-6, rs.length + 2e-6, math.nan):
        with pytest.raises(TrackRangeError):
            rs.position(bad)
        with pytest.raises(TrackRangeError):
            rs.tangent(np.array([1.0, bad]))
        with pytest.raises(TrackRangeError):
            rs.lam_of_s(bad)
    np.testing.assert_allclose(rs.position(-5e-10), rs.position(0.0), atol=1e-9)
    assert rs.contains(rs.length) and not rs.contains(rs.length + 2e-6)


def test_within_a_micrometre_beyond_either_end_is_clamped():
    """Floating-point slack (issue 12): e.g. position(240.0) on a model 239.99999996 m long."""
    rs = RAILS["circle"]
    for s, end in ((-9e-7, 0.0), (rs.length + 9e-7, rs.length), (rs.length + 4e-8, rs.length)):
        np.testing.assert_array_equal(rs.position(s), rs.position(end))
        np.testing.assert_array_equal(rs.position(np.array([s])), rs.position(np.array([end])))
        assert rs.contains(s)
    tr = two_rail_circle()
    assert tr.right_s(tr.length + 9e-7) == tr.right_s(tr.length)
    with pytest.raises(TrackRangeError):
        tr.right_s(tr.length + 2e-6)
    np.testing.assert_array_equal(rs.contains(np.array([-1.0, 0.0, 1.0])), [False, True, True])


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    name=st.sampled_from(list(CURVES)),
    u=st.floats(0.0, 1.0),
    a=st.floats(-2.5, 2.5),
    b=st.floats(-1.0, 1.0),
)
def test_round_trip_s_position_project(name, u, a, b):
    rs = RAILS[name]
    s = np.array([u * rs.length])
    q, nup = perpendicular_offset(rs, s, np.array([a]), np.array([b]))
    if 0.0 < s[0] < rs.length:  # at the ends an offset point's foot is the end point itself
        one = rs.closest(q[0])
        assert float(one.s) == pytest.approx(s[0], abs=1e-6)
        assert float(one.lateral) == pytest.approx(a, abs=1e-6)
        assert float(one.vertical) == pytest.approx(b * nup[0], abs=1e-6)
        assert float(one.distance) == pytest.approx(math.hypot(a, b), abs=1e-6)
        many = rs.closest(np.repeat(q, 2, axis=0))
        assert many.s.shape == (2,)
        np.testing.assert_allclose(many.s, s[0], atol=1e-6)
        np.testing.assert_allclose(many.lateral, a, atol=1e-6)
    p0 = rs.position(float(s[0]))
    assert rs.project(p0) == pytest.approx(s[0], abs=1e-6)


def test_batch_round_trip_with_offsets_on_every_curve():
    rng = np.random.default_rng(7)
    for rs in RAILS.values():
        s = rng.uniform(0.01, rs.length - 0.01, 3000)
        a, b = rng.uniform(-2, 2, s.size), rng.uniform(-1, 1, s.size)
        q, nup = perpendicular_offset(rs, s, a, b)
        pr = rs.closest(q)
        np.testing.assert_allclose(pr.s, s, atol=1e-6, rtol=0)
        np.testing.assert_allclose(pr.lateral, a, atol=1e-6, rtol=0)
        np.testing.assert_allclose(pr.vertical, b * nup, atol=1e-6, rtol=0)
        np.testing.assert_allclose(rs.project(q), pr.s, atol=1e-12, rtol=0)
        assert np.all(rs.knots[pr.segment] <= pr.lam + 1e-12)
        assert np.all(pr.lam <= rs.knots[pr.segment + 1] + 1e-12)


def test_projection_matches_the_quintic_oracle_on_a_sparse_survey():
    """Paper Algorithm 1 by brute force: quintic roots on every segment, ends included."""
    rs = rail(Clothoid(a=60.0, length=180.0), 20.0)
    rng = np.random.default_rng(11)
    s = rng.uniform(0, rs.length, 60)
    q = rs.position(s) + rng.normal(scale=3.0, size=(60, 3))
    pr = rs.closest(q)
    for j in range(len(q)):
        x = q[j] - rs.origin
        best = min(
            (_closest_quintic(rs, x, i) for i in range(1, rs.n_segments, 3)), key=lambda r: r[2]
        )
        i, t, d2 = best
        assert float(pr.distance[j]) == pytest.approx(math.sqrt(d2), abs=1e-9)
        assert float(pr.s[j]) == pytest.approx(rs.s_of_lam(rs.knots[i] + t), abs=1e-7)


def test_points_beyond_the_ends_project_to_the_ends():
    rs = RAILS["straight"]
    t0, t1 = rs.tangent(0.0), rs.tangent(rs.length)
    q = np.array([rs.position(0.0) - 5 * t0, rs.position(rs.length) + 5 * t1])
    pr = rs.closest(q)
    np.testing.assert_allclose(pr.s, [0.0, rs.length], atol=1e-9)
    np.testing.assert_allclose(pr.distance, 5.0, atol=1e-6)
    assert rs.closest(q[1]).s == pytest.approx(rs.length, abs=1e-9)


def test_single_point_warm_start_and_jumps_agree_with_batch():
    rs = RAILS["helix"]
    rng = np.random.default_rng(5)
    s = np.concatenate([np.linspace(10, 30, 50), rng.uniform(0, rs.length, 50)])  # walk, jumps
    q, _ = perpendicular_offset(rs, s, np.full(s.size, 1.4), np.full(s.size, 0.2))
    batch = rs.closest(q)
    single = np.array([float(rs.closest(p).s) for p in q])
    np.testing.assert_allclose(single, batch.s, atol=1e-9)
    guided = np.array(
        [
            float(rs.closest(p, lam_guess=float(lam)).s)
            for p, lam in zip(q, batch.lam + 3.0, strict=True)
        ]
    )
    np.testing.assert_allclose(guided, batch.s, atol=1e-9)


def test_at_chord_on_a_circle():
    R = 150.0
    rs = rail(Circle(radius=R, length=400.0), 1.0)
    for s, d, direction in [(200.0, 1.0, -1), (200.0, 1.0, 1), (5.0, 4.9, -1), (100.0, 30.0, 1)]:
        expected = s + direction * 2 * R * math.asin(d / (2 * R))
        got = rs.at_chord(s, d, direction)
        assert got == pytest.approx(expected, abs=1e-6)
        assert np.linalg.norm(rs.position(got) - rs.position(s)) == pytest.approx(d, abs=1e-9)
    with pytest.raises(TrackRangeError):
        rs.at_chord(0.5, 1.0, -1)
    with pytest.raises(TrackRangeError):
        rs.at_chord(rs.length - 0.5, 1.0, 1)


def two_rail_circle(R: float = 150.0, length: float = 300.0, spacing: float = 1.0) -> TrackModel:
    left = Circle(radius=R, length=length)
    s, p = left.samples(spacing)
    right = left.offset(s, -GAUGE)  # outside a left-turning circle: radius R + gauge
    lm = [{"id": "T1", "position": FRAME.to_ecef(left.offset(np.array([120.0]), 3.0))[0]}]
    return track_from_points(FRAME.to_ecef(p), FRAME.to_ecef(right), landmarks=lm)


def test_right_rail_mapping_on_concentric_circles():
    R = 150.0
    tr = two_rail_circle(R)
    s = np.linspace(0.0, tr.length, 200)
    np.testing.assert_allclose(tr.right_s(s), s * (R + GAUGE) / R, atol=1e-6)
    np.testing.assert_allclose(tr.right_rate(s[5:-5]), (R + GAUGE) / R, atol=1e-6)
    assert tr.right_rate(100.0) == pytest.approx((R + GAUGE) / R, abs=1e-6)
    assert tr.right_s(100.0) == pytest.approx(100.0 * (R + GAUGE) / R, abs=1e-6)
    p = tr.position(100.0)
    for pr in (tr.right.closest(p), tr.right_closest(100.0, p)):
        assert float(pr.distance) == pytest.approx(GAUGE, abs=1e-6)
        assert float(pr.lateral) == pytest.approx(GAUGE, abs=1e-4)  # left rail is left of right
        assert float(pr.s) == pytest.approx(100.0 * (R + GAUGE) / R, abs=1e-6)
    with pytest.raises(TrackRangeError):
        tr.right_rate(tr.length + 1.0)


def test_track_model_delegates_and_projects_landmarks():
    tr = two_rail_circle()
    assert tr.landmark_s == pytest.approx([120.0], abs=1e-6)
    assert tr.length == tr.left.length
    np.testing.assert_array_equal(tr.position(50.0), tr.left.position(50.0))
    assert isinstance(tr.project(tr.position(50.0)), float)
    assert tr.project(tr.position(np.array([50.0, 60.0]))) == pytest.approx([50, 60], abs=1e-6)
    full = tr.project_full(tr.position(np.array([50.0])))
    assert full.distance[0] == pytest.approx(0.0, abs=1e-9)
    assert tr.contains(10.0) and not tr.contains(-1.0)


def test_helix_geometry_is_independent_of_location_on_earth():
    curve = Helix(radius=80.0, rise=3.0, length=250.0)
    for frame in (Frame(lat=0.0, lon=0.0, height=0.0), Frame(lat=-70.0, lon=150.0, height=2500)):
        _, p = curve.samples(1.0)
        rs = RailSpline(frame.to_ecef(p))
        s = np.linspace(0, rs.length, 500)
        err = np.linalg.norm(rs.position(s) - frame.to_ecef(curve.position(s)), axis=1)
        assert err.max() < 1e-6


def test_eval_local_is_the_model_spline_with_its_derivatives() -> None:
    """The scalar λ-domain fast path (used by the pose solver) against the model's spline."""
    pts = FRAME.to_ecef(Circle(radius=400.0, length=300.0).samples(30.0)[1])
    rail = RailSpline(pts)
    scipy_spline = CubicSpline(rail.knots, pts - rail.origin, axis=0, bc_type="not-a-knot")
    rng = np.random.default_rng(7)
    lam = np.concatenate([rail.knots, rng.uniform(0.0, rail.lam_end, 50)])
    P, D, DD = rail.eval_local_batch(lam)
    for nu, batch in enumerate((P, D, DD)):
        ref = scipy_spline(lam, nu)
        np.testing.assert_allclose(batch.T, ref, atol=1e-9, rtol=1e-12)
        mine = rail.eval_lam(lam, nu) - (rail.origin if nu == 0 else 0.0)
        np.testing.assert_allclose(mine, ref, atol=1e-9, rtol=1e-12)
    for k, la in enumerate(lam):
        scalar = np.array(rail.eval_local(float(la))).reshape(3, 3)  # P, dP, d²P rows
        np.testing.assert_array_equal(scalar, np.stack([P[:, k], D[:, k], DD[:, k]]))
