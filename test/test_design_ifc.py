"""IFC 4.3 IfcAlignment through ifcopenshell: files authored here, equal to the LandXML design."""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_design_geometry import CANT, PVIS, STA0, spec

from rail_localization.design import DesignError, load_design, load_design_alignment
from rail_localization.design.generate import chain, write_landxml

ifcopenshell = pytest.importorskip("ifcopenshell")
ifc_api = pytest.importorskip("ifcopenshell.api")
ifc_alignment = pytest.importorskip("ifcopenshell.api.alignment")

N = 55.0
E0, N0, ROT = -40500.0, 159500.0, math.radians(20.0)  # map conversion of the local frame


def _vertical_segments() -> list[tuple[float, float, float, float, float, str, float]]:
    """PVIs → IFC vertical segments (dist along, length, start height, g0, g1, type, R)."""
    x = [p[0] - STA0 for p in PVIS]
    z = [p[1] for p in PVIS]
    g = [(z[i + 1] - z[i]) / (x[i + 1] - x[i]) for i in range(len(x) - 1)]
    curves = []  # (begin, end, z_begin, g_in, g_out, type, R)
    for i in range(1, len(x) - 1):
        kind, par = PVIS[i][2], PVIS[i][3]
        if kind == "para":
            b, e = x[i] - par / 2, x[i] + par / 2
            curves.append((b, e, z[i] - g[i - 1] * par / 2, g[i - 1], g[i], "PARABOLICARC", 0.0))
        else:
            a1, a2 = math.atan(g[i - 1]), math.atan(g[i])
            t = par * math.tan(abs(a2 - a1) / 2)
            b, e = x[i] - t * math.cos(a1), x[i] + t * math.cos(a2)
            curves.append((b, e, z[i] - t * math.sin(a1), g[i - 1], g[i], "CIRCULARARC", par))
    segs = []
    pos, zpos = 0.0, z[0]
    for i, (b, e, zb, g0, g1, kind, r) in enumerate(curves):
        segs.append((pos, b - pos, zpos, g[i], g[i], "CONSTANTGRADIENT", 0.0))
        segs.append((b, e - b, zb, g0, g1, kind, r))
        pos = e
        zpos = z[i + 1] + g[i + 1] * (e - x[i + 1])
    segs.append((pos, x[-1] - pos, zpos, g[-1], g[-1], "CONSTANTGRADIENT", 0.0))
    return segs


def write_ifc(
    path: Path,
    *,
    rail_head: float | None = 1.5,
    with_crs: bool = True,
    angle_deg: bool = False,
    clothoid_type: str = "CLOTHOID",
) -> Path:
    f = ifcopenshell.file(schema="IFC4X3_ADD2")
    ifc_api.run("root.create_entity", f, ifc_class="IfcProject", name="rail")
    ifc_api.run("unit.assign_unit", f, length={"is_metric": True, "raw": "METERS"})
    ctx = ifc_api.run("context.add_context", f, context_type="Model")
    if angle_deg:
        deg = f.createIfcConversionBasedUnit(
            f.createIfcDimensionalExponents(0, 0, 0, 0, 0, 0, 0),
            "PLANEANGLEUNIT",
            "DEGREE",
            f.createIfcMeasureWithUnit(
                f.createIfcPlaneAngleMeasure(math.pi / 180.0),
                f.createIfcSIUnit(None, "PLANEANGLEUNIT", None, "RADIAN"),
            ),
        )
        ua = f.by_type("IfcUnitAssignment")[0]
        ua.Units = [u for u in ua.Units if getattr(u, "UnitType", None) != "PLANEANGLEUNIT"] + [deg]
    if with_crs:
        crs = f.createIfcProjectedCRS(Name="EPSG:3763")
        f.createIfcMapConversion(ctx, crs, E0, N0, 0.0, math.cos(ROT), math.sin(ROT), 1.0)
    al = ifc_alignment.create(
        f, "T1", include_vertical=True, include_cant=True, include_geometry=False
    )
    h = ifc_alignment.get_horizontal_layout(al)
    ang = 180.0 / math.pi if angle_deg else 1.0
    c, s = math.cos(-ROT), math.sin(-ROT)
    for el in chain(spec()).elements:
        dx, dy = el.start[0] - E0, el.start[1] - N0
        local = (c * dx - s * dy, s * dx + c * dy)
        kind = {"line": "LINE", "arc": "CIRCULARARC", "clothoid": clothoid_type}[el.kind]
        seg = f.createIfcAlignmentHorizontalSegment(
            StartPoint=f.createIfcCartesianPoint(local),
            StartDirection=(el.theta0 - ROT) * ang,
            StartRadiusOfCurvature=0.0 if el.k0 == 0 else 1.0 / el.k0,
            EndRadiusOfCurvature=0.0 if el.k1 == 0 else 1.0 / el.k1,
            SegmentLength=el.length,
            PredefinedType=kind,
        )
        ifc_alignment.create_layout_segment(f, h, seg)
    v = ifc_alignment.get_vertical_layout(al)
    for x0, length, z0, g0, g1, kind, r in _vertical_segments():
        seg = f.createIfcAlignmentVerticalSegment(
            StartDistAlong=x0,
            HorizontalLength=length,
            StartHeight=z0,
            StartGradient=g0,
            EndGradient=g1,
            RadiusOfCurvature=r if r else None,
            PredefinedType=kind,
        )
        ifc_alignment.create_layout_segment(f, v, seg)
    cant = ifc_alignment.get_cant_layout(al)
    cant.RailHeadDistance = rail_head
    for (x0, e0, r0), (x1, e1, r1) in itertools.pairwise(CANT):
        se0 = -e0 if r0 == "ccw" else e0  # superelevation left over right
        se1 = -e1 if r1 == "ccw" else e1
        seg = f.createIfcAlignmentCantSegment(
            StartDistAlong=x0 - STA0,
            HorizontalLength=x1 - x0,
            StartCantLeft=max(se0, 0.0),
            EndCantLeft=max(se1, 0.0),
            StartCantRight=max(-se0, 0.0),
            EndCantRight=max(-se1, 0.0),
            PredefinedType="CONSTANTCANT" if se0 == se1 else "LINEARTRANSITION",
        )
        ifc_alignment.create_layout_segment(f, cant, seg)
    ref = f.createIfcReferent(
        ifcopenshell.guid.new(), None, "start", None, None, None, None, "STATION"
    )
    pset = ifc_api.run("pset.add_pset", f, product=ref, name="Pset_Stationing")
    ifc_api.run("pset.edit_pset", f, pset=pset, properties={"Station": STA0})
    ifc_api.run("nest.assign_object", f, related_objects=[ref], relating_object=al)
    f.write(str(path))
    return path


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, Any]:
    d = tmp_path_factory.mktemp("ifc")
    ifc = load_design_alignment(write_ifc(d / "t1.ifc"), geoid_undulation=N)
    xml = load_design_alignment(write_landxml(spec(), d / "t1.xml"), geoid_undulation=N)
    return ifc, xml


def test_ifc_equals_the_landxml_design(pair: tuple[Any, Any]) -> None:
    ifc, xml = pair
    assert ifc.length == pytest.approx(xml.length, abs=1e-9)
    assert ifc.sta_start == pytest.approx(STA0)
    u = np.linspace(0.0, xml.length, 3001)
    for a, b in zip(ifc.rails_ecef(u), xml.rails_ecef(u), strict=True):
        assert np.max(np.linalg.norm(a - b, axis=1)) < 1e-6
    np.testing.assert_allclose(ifc.superelevation(u), xml.superelevation(u), atol=1e-12)


def test_ifc_model_rails_within_1mm(tmp_path: Path) -> None:
    track = load_design(write_ifc(tmp_path / "m.ifc"), geoid_undulation=N)
    d = track.design
    u = np.linspace(0.0, d.length, 5001)
    left, right = d.rails_ecef(u)
    assert np.max(np.asarray(track.left.closest(left).distance)) < 1e-3
    assert np.max(np.asarray(track.right.closest(right).distance)) < 1e-3
    assert track.stationing.station(0.0) == pytest.approx(STA0)


def test_ifc_rail_head_distance_and_degrees(tmp_path: Path, pair: tuple[Any, Any]) -> None:
    d = load_design_alignment(write_ifc(tmp_path / "g.ifc", rail_head=1.6), geoid_undulation=N)
    assert d.rail_head_distance == 1.6  # from the file, over the option's default
    deg = load_design_alignment(write_ifc(tmp_path / "deg.ifc", angle_deg=True), geoid_undulation=N)
    u = np.linspace(0.0, deg.length, 101)
    np.testing.assert_allclose(deg.rails_ecef(u)[0], pair[0].rails_ecef(u)[0], atol=1e-6)


def test_ifc_errors(tmp_path: Path) -> None:
    with pytest.raises(DesignError, match="HELMERTCURVE"):
        load_design(write_ifc(tmp_path / "h.ifc", clothoid_type="HELMERTCURVE"), geoid_undulation=N)
    with pytest.raises(DesignError, match="crs"):
        load_design(write_ifc(tmp_path / "n.ifc", with_crs=False), geoid_undulation=N)
    with pytest.raises(DesignError) as e:
        load_design(tmp_path / "h.ifc", geoid_undulation=N, alignment="nope")
    assert "'T1'" in str(e.value) and "\n" not in str(e.value)
