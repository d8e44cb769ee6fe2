"""Write LandXML 1.2 design alignments from element lists (the bundled line, test files).

``Spec`` elements chain from a start point and heading: ``("line", L)``, ``("arc", L, R)``
(R > 0 turns left, < 0 right), ``("clothoid", L, R_start, R_end)`` (``math.inf`` for a
straight end, signed like arcs). Coordinates are written with full float precision.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rail_localization.design.elements import Horizontal, HorizontalElement

BUNDLED_NAME = "design_line.xml"
BUNDLED_CRS = "EPSG:3763"  # ETRS89 / Portugal TM06
BUNDLED_GEOID_UNDULATION = 55.0  # m, the wrapper's explicit N (near Porto, rounded)


@dataclass
class DesignSpec:
    """A whole alignment: horizontal elements, PVIs, cant stations, units and CRS."""

    name: str
    start: tuple[float, float]  # E, N (file units)
    heading_deg: float  # grid azimuth, clockwise from grid north
    elements: Sequence[tuple[Any, ...]]
    # (station, height, kind, parameter): kind 'pvi' | 'para' (length) | 'circ' (radius)
    pvis: Sequence[tuple[float, float, str, float]]
    # (station, applied cant in file units, 'cw' | 'ccw' | '')
    cant: Sequence[tuple[float, float, str]] = ()
    sta_start: float = 0.0
    equations: Sequence[tuple[float, float]] = ()  # (internal station, station ahead)
    linear_unit: str = "meter"
    epsg: str | None = None
    extra_alignments: Sequence[str] = field(default_factory=tuple)


def _k(r: float) -> float:
    return 0.0 if math.isinf(r) else 1.0 / r


def chain(spec: DesignSpec) -> Horizontal:
    """The horizontal elements of ``spec`` chained from its start (file units)."""
    e, n = spec.start
    theta = math.radians(90.0 - spec.heading_deg)
    out: list[HorizontalElement] = []
    for item in spec.elements:
        kind = str(item[0])
        length = float(item[1])
        if kind == "line":
            k0 = k1 = 0.0
        elif kind == "arc":
            k0 = k1 = _k(float(item[2]))
        elif kind == "clothoid":
            k0, k1 = _k(float(item[2])), _k(float(item[3]))
        else:
            raise ValueError(f"unknown element kind {kind!r}")
        he = HorizontalElement(kind, (e, n), theta, length, k0, k1)
        out.append(he)
        e, n, theta = he.end()
    return Horizontal(out)


def _f(v: float) -> str:
    return repr(float(v))


def _pt(e: float, n: float) -> str:
    return f"{_f(n)} {_f(e)}"


def landxml_text(spec: DesignSpec) -> str:
    """The LandXML 1.2 document of ``spec``."""
    h = chain(spec)
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<LandXML xmlns="http://www.landxml.org/schema/LandXML-1.2" version="1.2"'
        ' date="2026-12-14" time="00:00:00">',
        "  <Units>",
    ]
    if spec.linear_unit == "meter":
        lines.append(
            '    <Metric linearUnit="meter" areaUnit="squareMeter" volumeUnit="cubicMeter"'
            ' angularUnit="radians" directionUnit="radians"/>'
        )
    else:
        lines.append(
            f'    <Imperial linearUnit="{spec.linear_unit}" areaUnit="squareFoot"'
            ' volumeUnit="cubicFeet" angularUnit="radians" directionUnit="radians"/>'
        )
    lines.append("  </Units>")
    if spec.epsg:
        lines.append(f'  <CoordinateSystem name="{spec.epsg}" epsgCode="{spec.epsg}"/>')
    lines.append('  <Project name="rail_localization"/>')
    lines.append('  <Alignments name="rail_localization">')
    for extra in spec.extra_alignments:
        lines.append(
            f'    <Alignment name="{extra}" length="10.0" staStart="0.0"><CoordGeom>'
            "<Line><Start>0.0 0.0</Start><End>10.0 0.0</End></Line></CoordGeom>"
            '<Profile><ProfAlign name="p"><PVI>0.0 0.0</PVI><PVI>10.0 0.0</PVI></ProfAlign>'
            "</Profile></Alignment>"
        )
    lines.append(
        f'    <Alignment name="{spec.name}" oid="{spec.name}-oid" length="{_f(h.length)}"'
        f' staStart="{_f(spec.sta_start)}">'
    )
    lines.append("      <CoordGeom>")
    for el in h.elements:
        e1, n1, t1 = el.end()
        a = _pt(*el.start)
        b = _pt(e1, n1)
        if el.kind == "line":
            lines.append(
                f'        <Line length="{_f(el.length)}"><Start>{a}</Start><End>{b}</End></Line>'
            )
        elif el.kind == "arc":
            r = 1.0 / el.k0
            rot = "ccw" if r > 0 else "cw"
            ce = el.start[0] - r * math.sin(el.theta0)
            cn = el.start[1] + r * math.cos(el.theta0)
            lines.append(
                f'        <Curve rot="{rot}" radius="{_f(abs(r))}" length="{_f(el.length)}">'
                f"<Start>{a}</Start><Center>{_pt(ce, cn)}</Center><End>{b}</End></Curve>"
            )
        else:
            k = el.k1 if el.k1 != 0.0 else el.k0
            rot = "ccw" if k > 0 else "cw"
            r0 = "INF" if el.k0 == 0.0 else _f(abs(1.0 / el.k0))
            r1 = "INF" if el.k1 == 0.0 else _f(abs(1.0 / el.k1))
            # PI: intersection of the start and end tangents
            d0 = complex(math.cos(el.theta0), math.sin(el.theta0))
            d1 = complex(math.cos(t1), math.sin(t1))
            p0, p1 = complex(*el.start), complex(e1, n1)
            cross = (d0.conjugate() * d1).imag
            t = ((p1 - p0).conjugate() * d1).imag / cross if abs(cross) > 1e-15 else el.length / 2
            pi = p0 + t * d0
            lines.append(
                f'        <Spiral length="{_f(el.length)}" radiusStart="{r0}" radiusEnd="{r1}"'
                f' rot="{rot}" spiType="clothoid"><Start>{a}</Start>'
                f"<PI>{_pt(pi.real, pi.imag)}</PI><End>{b}</End></Spiral>"
            )
    lines.append("      </CoordGeom>")
    for internal, ahead in spec.equations:
        lines.append(f'      <StaEquation staInternal="{_f(internal)}" staAhead="{_f(ahead)}"/>')
    lines.append('      <Profile name="profile">')
    lines.append('        <ProfAlign name="design">')
    for sta, z, kind, par in spec.pvis:
        if kind == "pvi":
            lines.append(f"          <PVI>{_f(sta)} {_f(z)}</PVI>")
        elif kind == "para":
            lines.append(f'          <ParaCurve length="{_f(par)}">{_f(sta)} {_f(z)}</ParaCurve>')
        else:
            lines.append(f'          <CircCurve radius="{_f(par)}">{_f(sta)} {_f(z)}</CircCurve>')
    lines.append("        </ProfAlign>")
    lines.append("      </Profile>")
    if spec.cant:
        lines.append('      <Cant name="cant" rotationPoint="insideRail">')
        for sta, val, rot in spec.cant:
            attr = (
                f' curvature="{"clockwise" if rot == "cw" else "counterClockwise"}"' if rot else ""
            )
            lines.append(
                f'        <CantStation station="{_f(sta)}" appliedCant="{_f(val)}"{attr}/>'
            )
        lines.append("      </Cant>")
    lines.append("    </Alignment>")
    lines.append("  </Alignments>")
    lines.append("</LandXML>")
    return "\n".join(lines) + "\n"


def write_landxml(spec: DesignSpec, path: str | Path) -> Path:
    """Write ``spec`` as LandXML 1.2 to ``path``."""
    p = Path(path)
    p.write_text(landxml_text(spec), encoding="utf-8")
    return p


def bundled_spec() -> DesignSpec:
    """The bundled ~3.2 km line: clothoid-arc-clothoid curves both ways, an S-curve, a compound
    curve without transition, parabolic and circular vertical curves, cant ramps on the
    clothoids, and one station equation. Near Porto in ETRS89 / PT-TM06."""
    inf = math.inf
    els: list[tuple[Any, ...]] = [
        ("line", 150.0),
        ("clothoid", 80.0, inf, 600.0),
        ("arc", 350.0, 600.0),
        ("clothoid", 80.0, 600.0, inf),
        ("line", 300.0),
        ("clothoid", 60.0, inf, -450.0),
        ("arc", 250.0, -450.0),
        ("clothoid", 60.0, -450.0, inf),
        ("clothoid", 60.0, inf, 500.0),  # S-curve: reverse without a straight
        ("arc", 200.0, 500.0),
        ("arc", 200.0, 800.0),  # compound curve, no transition
        ("clothoid", 70.0, 800.0, inf),
        ("line", 500.0),
        ("clothoid", 60.0, inf, -700.0),
        ("arc", 300.0, -700.0),
        ("clothoid", 60.0, -700.0, inf),
        ("line", 400.0),
    ]
    sta0 = 10000.0
    u = [0.0]
    for el in els:
        u.append(u[-1] + float(el[1]))

    def at(i: int) -> float:
        return sta0 + u[i]

    cant = [
        (at(1), 0.0, ""),
        (at(2), 0.10, "ccw"),
        (at(3), 0.10, "ccw"),
        (at(4), 0.0, ""),
        (at(5), 0.0, ""),
        (at(6), 0.12, "cw"),
        (at(7), 0.12, "cw"),
        (at(8), 0.0, ""),
        (at(9), 0.09, "ccw"),
        (at(10), 0.09, "ccw"),
        (at(11), 0.06, "ccw"),
        (at(12), 0.0, ""),
        (at(13), 0.0, ""),
        (at(14), 0.08, "cw"),
        (at(15), 0.08, "cw"),
        (at(16), 0.0, ""),
    ]
    end = at(len(els))
    pvis = [
        (sta0, 95.0, "pvi", 0.0),
        (sta0 + 700.0, 95.0 + 0.012 * 700.0, "para", 200.0),
        (sta0 + 1500.0, 95.0 + 8.4 - 0.008 * 800.0, "circ", 8000.0),
        (sta0 + 2400.0, 95.0 + 2.0 + 0.010 * 900.0, "para", 150.0),
        (end, 95.0 + 11.0 - 0.004 * (end - sta0 - 2400.0), "pvi", 0.0),
    ]
    return DesignSpec(
        name="DL1",
        start=(-41000.0, 165000.0),
        heading_deg=30.0,
        elements=els,
        pvis=pvis,
        cant=cant,
        sta_start=sta0,
        equations=((sta0 + 2000.0, sta0 + 2050.0),),
        epsg=BUNDLED_CRS.split(":")[1],
    )
