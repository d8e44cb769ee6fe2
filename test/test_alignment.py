"""Alignment geometry against closed forms: clothoids, arcs, grades, cant, rails, ECEF."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.special import fresnel

from rail_localization.alignment import (
    Alignment,
    AlignmentError,
    Arc,
    Clothoid,
    Straight,
    VerticalProfile,
    default_alignment,
)
from rail_localization.geodesy import ecef_to_lla, lla_to_ecef


def _quad_xy(theta: Callable[[float], float], dist: float) -> tuple[float, float]:
    x = quad(lambda t: math.cos(theta(t)), 0.0, dist, epsabs=1e-13, epsrel=1e-13, limit=200)[0]
    y = quad(lambda t: math.sin(theta(t)), 0.0, dist, epsabs=1e-13, epsrel=1e-13, limit=200)[0]
    return x, y


def test_entry_clothoid_matches_the_fresnel_closed_form_and_quadrature():
    R, L = 300.0, 60.0
    a = Alignment([Clothoid(L, 0.0, 1.0 / R)], azimuth_deg=90.0)  # heading east
    u = np.linspace(0.0, L, 13)
    A = math.sqrt(R * L)
    S, C = fresnel(u / (A * math.sqrt(math.pi)))
    p = a.centerline_enu(u)
    np.testing.assert_allclose(p[:, 0], A * math.sqrt(math.pi) * C, atol=1e-9)
    np.testing.assert_allclose(p[:, 1], A * math.sqrt(math.pi) * S, atol=1e-9)
    np.testing.assert_allclose(a.curvature(u), u / (R * L), atol=1e-15)
    np.testing.assert_allclose(a.heading(u), u**2 / (2.0 * R * L), atol=1e-15)


@pytest.mark.parametrize(
    ("k0", "k1", "length"),
    [
        (1 / 400, 1 / 250, 70.0),
        (1 / 300, 0.0, 50.0),
        (-1 / 500, 1 / 500, 90.0),
        (1 / 300, 1 / 300 + 3e-9, 100.0),
    ],
)
def test_general_clothoid_position_heading_curvature(k0, k1, length):
    theta0 = 0.3
    a = Alignment([Clothoid(length, k0, k1)], azimuth_deg=90.0 - math.degrees(theta0))

    def theta(t: float) -> float:
        return theta0 + k0 * t + (k1 - k0) * t * t / (2.0 * length)

    for d in (0.0, length / 3, length):
        x, y = _quad_xy(theta, d)
        p = a.centerline_enu([d])[0]
        assert p[0] == pytest.approx(x, abs=1e-9)
        assert p[1] == pytest.approx(y, abs=1e-9)
        assert a.heading([d])[0] == pytest.approx(theta(d), abs=1e-13)
        assert a.curvature([d])[0] == pytest.approx(k0 + (k1 - k0) * d / length, abs=1e-15)
    # curvature = dθ/du agrees with the positions: numerical heading of the chord
    u = np.linspace(1.0, length - 1.0, 9)
    h = 1e-4
    d = a.centerline_enu(u + h) - a.centerline_enu(u - h)
    np.testing.assert_allclose(np.arctan2(d[:, 1], d[:, 0]), a.heading(u), atol=1e-8)


def test_arc_is_a_circle_and_rails_are_concentric_with_exact_arc_lengths():
    R, L, g = 250.0, 120.0, 1.668
    a = Alignment([Arc(L, R)], gauge=g, azimuth_deg=90.0)  # east, turning left: centre (0, R)
    u = np.linspace(0.0, L, 25)
    c = a.centerline_enu(u)
    np.testing.assert_allclose(np.hypot(c[:, 0], c[:, 1] - R), R, atol=1e-9)
    left, right = a.rails_enu(u)
    np.testing.assert_allclose(np.hypot(left[:, 0], left[:, 1] - R), R - g / 2, atol=1e-9)
    np.testing.assert_allclose(np.hypot(right[:, 0], right[:, 1] - R), R + g / 2, atol=1e-9)
    np.testing.assert_allclose(a.s_left(u), u * (R - g / 2) / R, atol=1e-9)
    np.testing.assert_allclose(a.s_right(u), u * (R + g / 2) / R, atol=1e-9)
    assert a.left_length == pytest.approx(L * (R - g / 2) / R, abs=1e-9)


def test_right_turning_arc_and_element_chaining_are_continuous():
    a = Alignment(
        [Straight(30.0), Clothoid(40.0, 0.0, -1 / 200), Arc(50.0, -200.0), Straight(10.0)]
    )
    for ub in (30.0, 70.0, 120.0):
        lo, hi = a.centerline_enu([ub - 1e-9, ub + 1e-9])
        assert np.linalg.norm(hi - lo) < 1e-8
        h = a.heading([ub - 1e-9, ub + 1e-9])
        assert abs(h[1] - h[0]) < 1e-10
    assert a.curvature([100.0])[0] == pytest.approx(-1 / 200)
    assert a.heading([120.0])[0] - a.heading([0.0])[0] == pytest.approx(-40 / 400 - 50 / 200)


def test_grades_and_parabolic_vertical_curve():
    prof = VerticalProfile(grades=(0.02, -0.03), pvi=(100.0,), curve_lengths=(80.0,))
    a = Alignment([Straight(200.0)], profile=prof)
    assert a.height([50.0])[0] == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(
        a.grade([10.0, 59.0, 100.0, 141.0, 190.0]), [0.02, 0.02, -0.005, -0.03, -0.03]
    )
    u = np.linspace(65.0, 135.0, 15)
    h = 0.5
    second = (a.height(u + h) - 2 * a.height(u) + a.height(u - h)) / h**2
    np.testing.assert_allclose(second, -0.05 / 80.0, atol=1e-9)  # constant: a parabola
    # the curve's chord: height at the PVI is the tangents' intersection minus Δg·Lv/8
    assert a.height([100.0])[0] == pytest.approx(2.0 - 0.05 * 80.0 / 8.0, abs=1e-12)


def test_cant_raises_the_outer_rail_with_linear_ramps():
    cant, g = 0.12, 1.5
    a = Alignment(
        [Straight(20), Clothoid(40, 0, 1 / 300), Arc(60, 300.0, cant), Clothoid(40, 1 / 300, 0)],
        gauge=g,
    )
    u = np.array([10.0, 30.0, 40.0, 90.0, 140.0])
    left, right = a.rails_enu(u)
    np.testing.assert_allclose(
        right[:, 2] - left[:, 2], [0.0, cant / 4, cant / 2, cant, cant / 2], atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.norm(left - right, axis=1), g, atol=1e-12)
    np.testing.assert_allclose(a.cant(u), [0, cant / 4, cant / 2, cant, cant / 2], atol=1e-12)


def test_arc_length_inversion_and_ecef_placement():
    a = default_alignment()
    s = np.linspace(0.0, a.left_length, 101)
    np.testing.assert_allclose(a.s_left(a.u_of_s_left(s)), s, atol=1e-10)
    # arc length against a fine polyline of the exact rail
    ud = np.linspace(0.0, a.length, 200001)
    assert np.linalg.norm(np.diff(a.rails_enu(ud)[0], axis=0), axis=1).sum() == pytest.approx(
        a.left_length, abs=1e-6
    )
    lat, lon, h = a.origin
    np.testing.assert_allclose(a.enu_to_ecef([0.0, 0.0, 0.0]), lla_to_ecef(lat, lon, h), atol=1e-9)
    np.testing.assert_allclose(
        ecef_to_lla(a.enu_to_ecef([0.0, 0.0, 0.0])), [lat, lon, h], atol=1e-9
    )
    # up in ENU is the geodetic up at the origin: 10 m up is 10 m of ellipsoidal height
    assert ecef_to_lla(a.enu_to_ecef([0.0, 0.0, 10.0]))[2] == pytest.approx(h + 10.0, abs=1e-6)
    # the ENU -> ECEF transform is rigid: rail lengths are the same in ECEF
    pts = a.left_rail(s)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    np.testing.assert_allclose(
        seg, np.linalg.norm(np.diff(a.left_enu(s)[0], axis=0), axis=1), atol=1e-9
    )


def test_closest_rail_points_are_perpendicular_feet():
    a = default_alignment()
    s = np.linspace(5.0, 290.0, 40)
    fl, _ = a.left_enu(s)
    u, fr = a.closest_enu(fl, side="right")
    d = a.rail_derivative_enu(u, side="right")
    np.testing.assert_allclose(np.einsum("ij,ij->i", fr - fl, d), 0.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(fr - fl, axis=1), 1.5, atol=1e-3)


@pytest.mark.parametrize(
    "bad",
    [
        lambda: Alignment([Arc(50.0, 100.0)]),
        lambda: Alignment([Arc(50.0, 500.0, cant=0.2)]),
        lambda: Alignment([Straight(-1.0)]),
        lambda: Alignment([Straight(100.0)], profile=VerticalProfile(grades=(0.05,))),
        lambda: Alignment([Straight(100.0)], gauge=0.1),
        lambda: Alignment([]),
        lambda: default_alignment().u_of_s_left([1e5]),
    ],
)
def test_invalid_geometry_raises_alignment_error(bad):
    with pytest.raises(AlignmentError):
        bad()
