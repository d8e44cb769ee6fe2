"""Design alignments: geometry against independent closed forms, rails and roll of the model."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.special import fresnel

from rail_localization.design import load_design, load_design_alignment
from rail_localization.design.generate import DesignSpec, write_landxml
from rail_localization.geodesy import geodetic_up

INF = math.inf
CRS = "EPSG:3763"
N = 55.0

# Every element kind, both turning directions, an S-curve, a compound curve without
# transition, clothoids between two radii, cant ramps along the clothoids.
ELEMENTS = [
    ("line", 100.0),
    ("clothoid", 60.0, INF, 400.0),
    ("arc", 150.0, 400.0),
    ("clothoid", 60.0, 400.0, INF),
    ("clothoid", 50.0, INF, -350.0),  # S-curve
    ("arc", 120.0, -350.0),
    ("arc", 100.0, -900.0),  # compound, no transition
    ("clothoid", 40.0, -900.0, -300.0),  # clothoid between two radii
    ("arc", 80.0, -300.0),
    ("clothoid", 70.0, -300.0, INF),
    ("line", 120.0),
]
U0 = np.concatenate([[0.0], np.cumsum([e[1] for e in ELEMENTS])])
STA0 = 500.0
CANT = [
    (STA0 + U0[1], 0.0, ""),
    (STA0 + U0[2], 0.1, "ccw"),
    (STA0 + U0[3], 0.1, "ccw"),
    (STA0 + U0[4], 0.0, ""),
    (STA0 + U0[5], 0.11, "cw"),
    (STA0 + U0[6], 0.11, "cw"),
    (STA0 + U0[7], 0.05, "cw"),
    (STA0 + U0[8], 0.14, "cw"),
    (STA0 + U0[9], 0.14, "cw"),
    (STA0 + U0[10], 0.0, ""),
]
PVIS = [
    (STA0, 80.0, "pvi", 0.0),
    (STA0 + 300.0, 80.0 + 0.015 * 300.0, "para", 120.0),
    (STA0 + 650.0, 84.5 - 0.010 * 350.0, "circ", 5000.0),
    (STA0 + U0[-1], 81.0 + 0.006 * (U0[-1] - 650.0), "pvi", 0.0),
]


def spec(**kw: object) -> DesignSpec:
    base: dict[str, object] = dict(
        name="T1",
        start=(-40000.0, 160000.0),
        heading_deg=75.0,
        elements=ELEMENTS,
        pvis=PVIS,
        cant=CANT,
        sta_start=STA0,
        epsg=CRS.split(":")[1],
    )
    base.update(kw)
    return DesignSpec(**base)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def xml(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_landxml(spec(), tmp_path_factory.mktemp("design") / "t1.xml")


def _rot(v: complex, theta: float) -> complex:
    return v * complex(math.cos(theta), math.sin(theta))


def test_horizontal_matches_closed_forms(xml: Path) -> None:
    d = load_design_alignment(xml, geoid_undulation=N)
    h = d.horizontal
    for el, u0 in zip(h.elements, U0[:-1], strict=True):
        t = np.linspace(0.0, el.length, 41)
        e, n, theta, _ = h.evaluate(u0 + t)
        got = (e - el.start[0]) + 1j * (n - el.start[1])
        if el.k0 == el.k1 == 0.0:
            want = t * complex(math.cos(el.theta0), math.sin(el.theta0))
        elif el.k0 == el.k1:  # arc: centre + radius
            r = 1.0 / el.k0
            centre = _rot(1j * r, el.theta0)
            want = centre + _rot(-centre, 0.0) * np.exp(1j * t / r)
        elif el.k0 == 0.0 or el.k1 == 0.0:  # clothoid with a straight end: Fresnel integrals
            from_zero = el.k0 == 0.0
            k = el.k1 if from_zero else el.k0
            a = math.sqrt(el.length / abs(k))  # clothoid parameter A, A² = R L
            sc = a * math.sqrt(math.pi)
            if from_zero:
                fs, fc = fresnel(t / sc)
                local = sc * (fc + 1j * math.copysign(1.0, k) * fs)
                want = _rot(local, el.theta0)
            else:  # run it backwards from its straight end
                e1, n1, th1 = el.end()
                tb = el.length - t
                fs, fc = fresnel(tb / sc)
                local = sc * (fc - 1j * math.copysign(1.0, k) * fs)
                want = complex(e1, n1) - complex(*el.start) - _rot(local, th1)
        else:  # clothoid between two radii: numerical quadrature of the heading
            c = (el.k1 - el.k0) / (2.0 * el.length)

            def f(
                x: float, part: int, th0: float = el.theta0, k0: float = el.k0, c: float = c
            ) -> float:
                ang = th0 + k0 * x + c * x * x
                return math.cos(ang) if part == 0 else math.sin(ang)

            want = np.array(
                [
                    quad(f, 0.0, ti, args=(0,), epsabs=1e-12)[0]
                    + 1j * quad(f, 0.0, ti, args=(1,), epsabs=1e-12)[0]
                    for ti in t
                ]
            )
        np.testing.assert_allclose(np.abs(got - want), 0.0, atol=1e-6)
        np.testing.assert_allclose(
            theta, el.theta0 + el.k0 * t + 0.5 * (el.k1 - el.k0) / el.length * t * t
        )


def test_profile_matches_closed_forms(xml: Path) -> None:
    p = load_design_alignment(xml, geoid_undulation=N).profile
    g1, g2, g3 = 0.015, -0.010, 0.006
    # parabola at PVI 1: grade line 1 plus (g2 - g1) x² / 2L from the BVC
    L = 120.0
    x = np.linspace(STA0 + 300.0 - L / 2, STA0 + 300.0 + L / 2, 101)
    xb = x - (STA0 + 240.0)
    want = 80.0 + g1 * (x - STA0) + (g2 - g1) * xb**2 / (2.0 * L)
    np.testing.assert_allclose(p.height(x), want, atol=1e-9)
    # circle at PVI 2 (sag, R 5000): every point at R from the centre, tangent to both grades
    r = 5000.0
    b, e, kind, _ = p.curves[1]
    assert kind == "circ"
    a1, a2 = math.atan(g2), math.atan(g3)
    pvi = np.array([STA0 + 650.0, 81.0])
    t = r * math.tan((a2 - a1) / 2)
    bvc = pvi - t * np.array([math.cos(a1), math.sin(a1)])
    centre = bvc + r * np.array([-math.sin(a1), math.cos(a1)])
    xs = np.linspace(b, e, 51)
    dist = np.hypot(xs - centre[0], p.height(xs) - centre[1])
    np.testing.assert_allclose(dist, r, atol=1e-7)
    assert b == pytest.approx(bvc[0], abs=1e-9)
    eps = 1e-4
    assert (p.height(e + eps) - p.height(e - eps))[0] / (2 * eps) == pytest.approx(g3, abs=1e-6)
    # straight grades elsewhere
    np.testing.assert_allclose(p.height([STA0 + 100.0]), 80.0 + g1 * 100.0, atol=1e-12)


@pytest.mark.parametrize("pivot", ["low_rail", "centreline"])
def test_model_rails_and_roll_match_design(xml: Path, pivot: str) -> None:
    track = load_design(xml, geoid_undulation=N, cant_pivot=pivot)
    d = track.design
    u = np.linspace(0.0, d.length, 12001)
    left, right = d.rails_ecef(u)
    c, _, nrm, up = d.frame_ecef(u)
    e = d.superelevation(u)
    # the design's own cross-section: rail-head distance, cant, pivot
    w = left - right
    np.testing.assert_allclose(np.linalg.norm(w, axis=1), 1.5, atol=1e-9)
    np.testing.assert_allclose(np.einsum("ij,ij->i", w, up), e, atol=1e-9)
    if pivot == "centreline":
        np.testing.assert_allclose(0.5 * (left + right), c, atol=1e-9)
    else:
        low = np.where((e < 0)[:, None], left, right)
        side = np.where(e < 0, 0.75, -0.75)[:, None]
        np.testing.assert_allclose(low, c + side * nrm, atol=1e-9)
    # the model against the design: within 1 mm everywhere, s = left-rail arc length
    pl, pr = track.left.closest(left), track.right.closest(right)
    assert np.max(np.linalg.norm(np.asarray(pl.point) - left, axis=1)) < 1e-3
    assert np.max(np.linalg.norm(np.asarray(pr.point) - right, axis=1)) < 1e-3
    fine = np.linspace(0.0, d.length, 200001)
    lf = d.rails_ecef(fine)[0]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(lf, axis=0), axis=1))])
    np.testing.assert_allclose(np.asarray(pl.s), np.interp(u, fine, arc), atol=1e-3)
    # roll of the model's cross-section against the design cant
    s = np.asarray(pl.s)[::20]
    lm = track.position(s)
    rm = np.array([track.right_closest(float(si), p).point for si, p in zip(s, lm, strict=True)])
    v = lm - rm
    roll = np.degrees(
        np.arcsin(np.einsum("ij,ij->i", v, geodetic_up(lm)) / np.linalg.norm(v, axis=1))
    )
    want = np.degrees(np.arcsin(e[::20] / 1.5))
    assert np.max(np.abs(roll - want)) < 0.01
    assert np.max(np.abs(want)) > 5.0  # the cant is really there (0.14 m on 1.5 m)


def test_cant_signs_raise_the_outer_rail(xml: Path) -> None:
    d = load_design_alignment(xml, geoid_undulation=N)
    mid_left = 0.5 * (U0[2] + U0[3])  # left-hand arc
    mid_right = 0.5 * (U0[5] + U0[6])  # right-hand arc
    assert d.superelevation([mid_left])[0] == pytest.approx(-0.1)
    assert d.superelevation([mid_right])[0] == pytest.approx(0.11)
    # linear ramp along the entry clothoid
    q = U0[1] + 0.25 * (U0[2] - U0[1])
    assert d.superelevation([q])[0] == pytest.approx(-0.025)


def test_feet_file_equals_metre_file(tmp_path: Path) -> None:
    ft = 1200.0 / 3937.0

    def scaled(k: float) -> DesignSpec:
        els = [(e[0], *(v * k for v in e[1:])) for e in ELEMENTS]
        return spec(
            elements=els,
            start=(6.5e6 * k, 1.9e6 * k),
            sta_start=STA0 * k,
            pvis=[(a * k, b * k, c, p * k) for a, b, c, p in PVIS],
            cant=[(a * k, b * k, c) for a, b, c in CANT],
            epsg="2229",
            linear_unit="meter" if k == 1.0 else "USSurveyFoot",
        )

    dm = load_design_alignment(
        write_landxml(scaled(1.0), tmp_path / "m.xml"), geoid_undulation=-30.0
    )
    df = load_design_alignment(
        write_landxml(scaled(1.0 / ft), tmp_path / "f.xml"), geoid_undulation=-30.0
    )
    assert df.length == pytest.approx(dm.length, abs=1e-9)
    u = np.linspace(0.0, dm.length, 301)
    for a, b in zip(dm.rails_ecef(u), df.rails_ecef(u), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-6)
