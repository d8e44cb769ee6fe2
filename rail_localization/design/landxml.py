"""LandXML 1.2 design alignments (standard library ElementTree, namespace-agnostic).

Read: ``Units`` (Metric metre, Imperial foot / USSurveyFoot), ``CoordinateSystem``
(``epsgCode`` or ``ogcWktCode``), ``Alignment`` (``name``, ``oid``, ``staStart``) with
``CoordGeom`` ``Line`` / ``Curve`` (arc, ``rot`` cw/ccw) / ``Spiral`` (``spiType``
clothoid; any other spiral type is an error naming it), ``StaEquation``,
``Profile``/``ProfAlign`` with ``PVI``, ``ParaCurve``, ``CircCurve``, and ``Cant`` with
``CantStation`` (``appliedCant``, ``curvature`` cw/ccw, linear ramps). Point text is
"northing easting [height]", as LandXML states it. Each element's geometry starts from its
own ``Start`` point; its computed end must agree with its ``End`` within 10 mm.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Unpack

import numpy as np

from rail_localization.design.crs import grid_to_ecef
from rail_localization.design.elements import (
    Cant,
    DesignError,
    Horizontal,
    HorizontalElement,
    Profile,
    VerticalCurve,
)
from rail_localization.design.options import DesignKeywords, DesignOptions
from rail_localization.design.rails import DesignAlignment

UNITS = {
    "meter": 1.0,
    "metre": 1.0,
    "millimeter": 0.001,
    "foot": 0.3048,
    "internationalfoot": 0.3048,
    "ussurveyfoot": 1200.0 / 3937.0,
}
END_TOLERANCE = 0.01  # m between an element's computed end and its End point
MAX_CANT = 0.25  # m


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def _children(el: ET.Element, name: str) -> list[ET.Element]:
    return [c for c in el if _local(c.tag) == name]


def _child(el: ET.Element, name: str) -> ET.Element | None:
    found = _children(el, name)
    return found[0] if found else None


def _iter(el: ET.Element, name: str) -> list[ET.Element]:
    return [c for c in el.iter() if _local(c.tag) == name]


def _num(v: str | None, where: str) -> float:
    if v is None:
        raise DesignError(f"{where}: missing")
    t = v.strip()
    if t.upper() in ("INF", "INFINITY"):
        return math.inf
    try:
        return float(t)
    except ValueError as exc:
        raise DesignError(f"{where}: expected a number, got {v!r}") from exc


def _point(el: ET.Element | None, where: str, unit: float) -> tuple[float, float]:
    """(E, N) in m from LandXML "northing easting [height]" text."""
    if el is None or el.text is None:
        raise DesignError(f"{where}: missing")
    parts = el.text.split()
    if len(parts) < 2:
        raise DesignError(f"{where}: expected 'northing easting', got {el.text!r}")
    n, e = _num(parts[0], where), _num(parts[1], where)
    return e * unit, n * unit


def _heading(a: tuple[float, float], b: tuple[float, float]) -> float:
    return math.atan2(b[1] - a[1], b[0] - a[0])


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def read_units(root: ET.Element, source: str) -> float:
    """Metres per file linear unit (``Units/Metric`` or ``Units/Imperial`` ``linearUnit``)."""
    units = _child(root, "Units")
    if units is None:
        return 1.0
    for kind in ("Metric", "Imperial"):
        u = _child(units, kind)
        if u is not None:
            name = (u.get("linearUnit") or ("meter" if kind == "Metric" else "foot")).lower()
            if name not in UNITS:
                raise DesignError(
                    f"{source}: Units/{kind} linearUnit {name!r}: expected one of {sorted(UNITS)}"
                )
            return UNITS[name]
    return 1.0


def read_crs(root: ET.Element) -> str | None:
    """The file's CRS (``CoordinateSystem`` epsgCode or ogcWktCode), or None."""
    cs = _child(root, "CoordinateSystem")
    if cs is None:
        return None
    code = cs.get("epsgCode")
    if code:
        return code if ":" in code else f"EPSG:{code}"
    return cs.get("ogcWktCode") or None


def _select(root: ET.Element, alignment: str | None, source: str) -> ET.Element:
    aligns = _iter(root, "Alignment")
    names = [a.get("name") or a.get("oid") or f"#{i}" for i, a in enumerate(aligns)]
    if not aligns:
        raise DesignError(f"{source}: no Alignment element")
    if alignment is None:
        if len(aligns) == 1:
            return aligns[0]
        raise DesignError(
            f"{source}: {len(aligns)} alignments, choose one with the alignment option: {names}"
        )
    hits = [a for a in aligns if alignment in (a.get("name"), a.get("oid"))]
    if len(hits) != 1:
        what = "no" if not hits else f"{len(hits)}"
        raise DesignError(
            f"{source}: alignment {alignment!r}: {what} alignment with that name or id;"
            f" the file has {names}"
        )
    return hits[0]


def _horizontal(al: ET.Element, unit: float, where: str) -> Horizontal:
    geom = _child(al, "CoordGeom")
    if geom is None:
        raise DesignError(f"{where}: no CoordGeom")
    elements: list[HorizontalElement] = []
    prev_theta: float | None = None
    for i, el in enumerate(geom):
        kind = _local(el.tag)
        w = f"{where}: CoordGeom element {i} ({kind})"
        if kind == "Line":
            a, b = (
                _point(_child(el, "Start"), f"{w} Start", unit),
                _point(_child(el, "End"), f"{w} End", unit),
            )
            length = math.hypot(b[0] - a[0], b[1] - a[1])
            he = HorizontalElement("line", a, _heading(a, b), length, 0.0, 0.0)
        elif kind == "Curve":
            a = _point(_child(el, "Start"), f"{w} Start", unit)
            c = _point(_child(el, "Center"), f"{w} Center", unit)
            b = _point(_child(el, "End"), f"{w} End", unit)
            rot = (el.get("rot") or "").lower()
            if rot not in ("cw", "ccw"):
                raise DesignError(f"{w}: rot must be 'cw' or 'ccw', got {el.get('rot')!r}")
            sgn = 1.0 if rot == "ccw" else -1.0
            r = math.hypot(a[0] - c[0], a[1] - c[1])
            if el.get("radius") is not None:
                r = _num(el.get("radius"), f"{w} radius") * unit
            theta0 = _heading(c, a) + sgn * 0.5 * math.pi
            sweep = sgn * _wrap(_heading(c, b) - _heading(c, a))
            if sweep <= 0.0:
                sweep += 2.0 * math.pi
            length = r * sweep
            if el.get("length") is not None:
                length = _num(el.get("length"), f"{w} length") * unit
            he = HorizontalElement("arc", a, theta0, length, sgn / r, sgn / r)
        elif kind == "Spiral":
            spi = el.get("spiType") or "clothoid"
            if spi.lower() != "clothoid":
                raise DesignError(
                    f"{w}: spiType {spi!r} is not supported (only clothoid spirals are)"
                )
            a = _point(_child(el, "Start"), f"{w} Start", unit)
            pi_el = _child(el, "PI")
            if pi_el is not None:
                theta0 = _heading(a, _point(pi_el, f"{w} PI", unit))
            elif prev_theta is not None:
                theta0 = prev_theta
            else:
                raise DesignError(f"{w}: needs a PI (or a preceding element) for its direction")
            rot = (el.get("rot") or "").lower()
            if rot not in ("cw", "ccw"):
                raise DesignError(f"{w}: rot must be 'cw' or 'ccw', got {el.get('rot')!r}")
            sgn = 1.0 if rot == "ccw" else -1.0
            r0 = _num(el.get("radiusStart"), f"{w} radiusStart")
            r1 = _num(el.get("radiusEnd"), f"{w} radiusEnd")
            k0 = 0.0 if math.isinf(r0) else sgn / (r0 * unit)
            k1 = 0.0 if math.isinf(r1) else sgn / (r1 * unit)
            length = _num(el.get("length"), f"{w} length") * unit
            he = HorizontalElement("clothoid", a, theta0, length, k0, k1)
        elif kind in ("IrregularLine", "Chain", "CurveSpiral"):
            raise DesignError(f"{w}: element type {kind} is not supported")
        else:
            continue
        if not (he.length > 0.0 and math.isfinite(he.length)):
            raise DesignError(f"{w}: length {he.length} m must be > 0")
        end_el = _child(el, "End")
        if end_el is not None:
            e_file = _point(end_el, f"{w} End", unit)
            e, n, _ = he.end()
            miss = math.hypot(e - e_file[0], n - e_file[1])
            if miss > END_TOLERANCE:
                raise DesignError(
                    f"{w}: its geometry ends {miss:.3f} m from its End point"
                    f" (expected within {END_TOLERANCE} m)"
                )
        elements.append(he)
        prev_theta = he.end()[2]
    return Horizontal(elements)


def _profile(al: ET.Element, unit: float, where: str) -> Profile:
    prof = _child(al, "Profile")
    pa = _child(prof, "ProfAlign") if prof is not None else None
    if pa is None:
        raise DesignError(f"{where}: no Profile/ProfAlign: the design gives no heights")
    stas: list[float] = []
    zs: list[float] = []
    curves: list[VerticalCurve | None] = []
    for i, el in enumerate(pa):
        kind = _local(el.tag)
        w = f"{where}: ProfAlign element {i} ({kind})"
        if kind not in ("PVI", "ParaCurve", "CircCurve"):
            if kind in ("UnsymParaCurve",):
                raise DesignError(f"{w}: vertical curve type {kind} is not supported")
            continue
        parts = (el.text or "").split()
        if len(parts) != 2:
            raise DesignError(f"{w}: expected 'station height', got {el.text!r}")
        stas.append(_num(parts[0], w) * unit)
        zs.append(_num(parts[1], w) * unit)
        if kind == "PVI":
            curves.append(None)
        elif kind == "ParaCurve":
            curves.append(
                VerticalCurve("para", length=_num(el.get("length"), f"{w} length") * unit)
            )
        else:
            curves.append(
                VerticalCurve("circ", radius=_num(el.get("radius"), f"{w} radius") * unit)
            )
    return Profile(stas, zs, curves, source=f"{where}: ProfAlign")


def _cant(al: ET.Element, unit: float, horiz: Horizontal, sta0: float, where: str) -> Cant:
    cant = _child(al, "Cant")
    if cant is None:
        return Cant([], [])
    x: list[float] = []
    e: list[float] = []
    for i, cs in enumerate(_children(cant, "CantStation")):
        w = f"{where}: CantStation {i}"
        sta = _num(cs.get("station"), f"{w} station") * unit
        val = _num(cs.get("appliedCant"), f"{w} appliedCant") * unit
        tt = (cs.get("transitionType") or "linear").lower()
        if tt != "linear":
            raise DesignError(f"{w}: transitionType {tt!r} is not supported (only linear ramps)")
        if abs(val) > MAX_CANT:
            raise DesignError(
                f"{w}: appliedCant {val:.3f} m exceeds {MAX_CANT} m (LandXML gives it in the"
                " file's linear unit, not mm)"
            )
        rot = (cs.get("curvature") or "").lower()
        if rot in ("cw", "clockwise"):
            sgn = 1.0  # right-hand curve: the left rail is the outer, raised one
        elif rot in ("ccw", "counterclockwise"):
            sgn = -1.0
        elif val == 0.0:
            sgn = 0.0
        else:
            k = float(horiz.evaluate([sta - sta0])[3][0])
            if k == 0.0:
                raise DesignError(f"{w}: appliedCant on a straight needs curvature cw or ccw")
            sgn = -math.copysign(1.0, k)
        x.append(sta)
        e.append(sgn * abs(val))
    if np.any(np.diff(x) < 0.0):
        raise DesignError(f"{where}: CantStation stations must not decrease")
    return Cant(x, e)


def read_landxml(
    path: str | Path,
    options: DesignOptions | None = None,
    **keywords: Unpack[DesignKeywords],
) -> DesignAlignment:
    """Read one alignment of a LandXML 1.2 file as a DesignAlignment (see module docstring);
    ``options`` / ``keywords`` as `DesignOptions`."""
    opts = DesignOptions.of(options, **keywords)
    src = str(path)
    try:
        root = ET.parse(src).getroot()
    except FileNotFoundError as exc:
        raise DesignError(f"{src}: file not found (expected a LandXML 1.2 file)") from exc
    except (ET.ParseError, OSError) as exc:
        raise DesignError(f"{src}: not a readable XML file ({exc})") from exc
    if _local(root.tag) != "LandXML":
        raise DesignError(f"{src}: root element is {_local(root.tag)!r}, expected 'LandXML'")
    unit = read_units(root, src)
    al = _select(root, opts.alignment, src)
    name = al.get("name") or al.get("oid") or "alignment"
    where = f"{src}: Alignment {name!r}"
    sta0 = _num(al.get("staStart") or "0", f"{where} staStart") * unit
    horiz = _horizontal(al, unit, where)
    equations = []
    for i, eq in enumerate(_children(al, "StaEquation")):
        w = f"{where}: StaEquation {i}"
        equations.append(
            (
                _num(eq.get("staInternal"), f"{w} staInternal") * unit,
                _num(eq.get("staAhead"), f"{w} staAhead") * unit,
            )
        )
    profile = _profile(al, unit, where)
    cant = _cant(al, unit, horiz, sta0, where)
    file_crs = read_crs(root)
    use_crs = opts.crs or file_crs
    if not use_crs:
        raise DesignError(
            f"{src}: no CoordinateSystem in the file: give the crs option (e.g. EPSG:2056+5728)"
        )
    to_ecef = grid_to_ecef(use_crs, opts.geoid_undulation, source=src)
    d = opts.rail_head(src)
    pivot = opts.pivot(src)
    return DesignAlignment(
        name=name,
        horizontal=horiz,
        profile=profile,
        cant=cant,
        to_ecef=to_ecef,
        sta_start=sta0,
        equations=tuple(equations),
        rail_head_distance=d,
        cant_pivot=pivot,
        crs=str(use_crs),
        source=src,
    )
