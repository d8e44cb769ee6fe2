"""IFC 4.3 ``IfcAlignment`` design alignments through ``ifcopenshell`` (optional extra ``ifc``).

Read: the horizontal layout's ``IfcAlignmentHorizontalSegment`` (LINE, CIRCULARARC,
CLOTHOID; radius 0 = straight, + turning left), the vertical layout's
``IfcAlignmentVerticalSegment`` (CONSTANTGRADIENT, PARABOLICARC, CIRCULARARC), the cant
layout's ``IfcAlignmentCantSegment`` (CONSTANTCANT, LINEARTRANSITION; superelevation =
CantLeft − CantRight) and its ``RailHeadDistance``; the start station from the alignment's
first referent; the project's length and plane-angle units; ``IfcMapConversion`` (offset,
rotation, scale) with ``IfcProjectedCRS`` (its ``Name``, e.g. EPSG:2056, is the CRS). Any
other segment type is an error naming it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Unpack

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rail_localization.design.crs import grid_to_ecef
from rail_localization.design.elements import Cant, DesignError, Horizontal, HorizontalElement
from rail_localization.design.options import DesignKeywords, DesignOptions
from rail_localization.design.rails import DesignAlignment

FloatArray = NDArray[np.float64]
INSTALL_HINT = "pip install -e .[ifc] (or pip install ifcopenshell)"


def _ifcopenshell(source: str) -> Any:
    try:
        import ifcopenshell
        import ifcopenshell.api.alignment
        import ifcopenshell.util.unit
    except ImportError:
        raise DesignError(
            f"{source}: reading IFC alignments needs the optional ifcopenshell: {INSTALL_HINT}"
        ) from None
    return ifcopenshell


class SegmentProfile:
    """Heights from IFC vertical segments: (internal station start, length, start height,
    start grade, end grade, kind, radius); same interface as ``Profile``."""

    def __init__(self, segments: Sequence[tuple[float, float, float, float, float, str, float]]):
        if not segments:
            raise DesignError("vertical layout: no segments")
        self.segs = list(segments)
        self.x = np.array([s[0] for s in segments] + [segments[-1][0] + segments[-1][1]])
        self.curves: list[tuple[float, float, str, tuple[float, ...]]] = [
            (s[0], s[0] + s[1], s[5], ()) for s in segments if s[5] != "CONSTANTGRADIENT"
        ]

    def height(self, sta: ArrayLike) -> FloatArray:
        """Height (m) at internal stations (m); the end grades extend beyond the ends."""
        s = np.atleast_1d(np.asarray(sta, dtype=float))
        i = np.clip(np.searchsorted(self.x, s, side="right") - 1, 0, len(self.segs) - 1)
        h = np.empty(len(s))
        for j in np.unique(i):
            x0, length, z0, g0, g1, kind, r = self.segs[j]
            m = i == j
            t = s[m] - x0
            beyond = t > length if j == len(self.segs) - 1 else np.zeros(len(t), bool)
            tt = np.minimum(t, length)
            if kind == "CONSTANTGRADIENT":
                z = z0 + g0 * tt
            elif kind == "PARABOLICARC":
                z = z0 + g0 * tt + (g1 - g0) * tt * tt / (2.0 * length)
            else:  # CIRCULARARC, tangent to the start grade
                a0 = math.atan(g0)
                sgn = 1.0 if g1 > g0 else -1.0
                xc, zc = -sgn * r * math.sin(a0), z0 + sgn * r * math.cos(a0)
                z = zc - sgn * np.sqrt(np.maximum(r * r - (tt - xc) ** 2, 0.0))
            h[m] = np.where(beyond, z + g1 * (t - length), z)
        return h


def read_ifc(
    path: str | Path,
    options: DesignOptions | None = None,
    **keywords: Unpack[DesignKeywords],
) -> DesignAlignment:
    """Read one ``IfcAlignment`` of an IFC 4.3 file as a DesignAlignment; ``options`` /
    ``keywords`` as `DesignOptions`."""
    opts = DesignOptions.of(options, **keywords)
    alignment = opts.alignment
    src = str(path)
    ios = _ifcopenshell(src)
    A = ios.api.alignment
    if not Path(path).is_file():
        raise DesignError(f"{src}: file not found (expected an IFC 4.3 file)")
    try:
        f = ios.open(src)
    except Exception as exc:  # ifcopenshell raises its own error types
        raise DesignError(
            f"{src}: not a readable IFC file ({' '.join(str(exc).split())})"
        ) from None
    aligns = [a for a in f.by_type("IfcAlignment") if A.get_parent_alignment(a) is None]
    names = [a.Name or a.GlobalId for a in aligns]
    if not aligns:
        raise DesignError(f"{src}: no IfcAlignment")
    if alignment is None:
        if len(aligns) != 1:
            raise DesignError(
                f"{src}: {len(aligns)} alignments, choose one with the alignment option: {names}"
            )
        al = aligns[0]
    else:
        hits = [a for a in aligns if alignment in (a.Name, a.GlobalId)]
        if len(hits) != 1:
            what = "no" if not hits else f"{len(hits)}"
            raise DesignError(
                f"{src}: alignment {alignment!r}: {what} alignment with that name or id;"
                f" the file has {names}"
            )
        al = hits[0]
    name = al.Name or al.GlobalId
    where = f"{src}: IfcAlignment {name!r}"
    unit = float(ios.util.unit.calculate_unit_scale(f))
    angle_unit = ios.util.unit.get_project_unit(f, "PLANEANGLEUNIT")
    ang = 1.0  # rad per project plane-angle unit
    if angle_unit is not None and angle_unit.is_a("IfcConversionBasedUnit"):
        ang = float(angle_unit.ConversionFactor.ValueComponent.wrappedValue)
    # map conversion: local engineering → projected grid
    e0 = n0 = h0 = 0.0
    rot, scale = 0.0, 1.0
    file_crs = None
    convs = f.by_type("IfcMapConversion")
    if convs:
        mc = convs[0]
        e0, n0, h0 = (
            float(v or 0.0) * unit for v in (mc.Eastings, mc.Northings, mc.OrthogonalHeight)
        )
        rot = math.atan2(float(mc.XAxisOrdinate or 0.0), float(mc.XAxisAbscissa or 1.0))
        scale = float(mc.Scale or 1.0)
        target = mc.TargetCRS
        if target is not None and target.Name:
            file_crs = str(target.Name)
            vd = getattr(target, "VerticalDatum", None)
            if vd and ":" in str(vd) and "+" not in file_crs:
                file_crs = f"{file_crs}+{str(vd).split(':')[-1]}"
    cr, sr = math.cos(rot), math.sin(rot)

    def to_grid(x: float, y: float) -> tuple[float, float]:
        return e0 + scale * (cr * x - sr * y), n0 + scale * (sr * x + cr * y)

    horiz_layout = A.get_horizontal_layout(al)
    if horiz_layout is None:
        raise DesignError(f"{where}: no horizontal layout")
    elements: list[HorizontalElement] = []
    for i, seg in enumerate(A.get_layout_segments(horiz_layout)):
        p = seg.DesignParameters
        w = f"{where}: horizontal segment {i} ({p.PredefinedType})"
        length = float(p.SegmentLength) * unit
        if length == 0.0:
            continue  # the closing zero-length segment
        kind = str(p.PredefinedType)
        if kind not in ("LINE", "CIRCULARARC", "CLOTHOID"):
            raise DesignError(
                f"{w}: segment type {kind} is not supported (LINE, CIRCULARARC, CLOTHOID)"
            )
        r0, r1 = float(p.StartRadiusOfCurvature) * unit, float(p.EndRadiusOfCurvature) * unit
        k0 = 0.0 if r0 == 0.0 else 1.0 / r0
        k1 = 0.0 if r1 == 0.0 else 1.0 / r1
        if kind == "LINE":
            k0 = k1 = 0.0
        elif kind == "CIRCULARARC" and k0 != k1:
            raise DesignError(f"{w}: an arc needs equal start and end radius, got {r0} and {r1}")
        x, y = (float(c) * unit for c in p.StartPoint.Coordinates[:2])
        elements.append(
            HorizontalElement(
                kind.lower(),
                to_grid(x, y),
                float(p.StartDirection) * ang + rot,
                length * scale,
                k0 / scale,
                k1 / scale,
            )
        )
    if not elements:
        raise DesignError(f"{where}: the horizontal layout has no segments")
    horiz = Horizontal(elements)
    sta0 = float(A.get_alignment_start_station(f, al) or 0.0) * unit
    vert = A.get_vertical_layout(al)
    if vert is None:
        raise DesignError(f"{where}: no vertical layout: the design gives no heights")
    vsegs = []
    for i, seg in enumerate(A.get_layout_segments(vert)):
        p = seg.DesignParameters
        kind = str(p.PredefinedType)
        length = float(p.HorizontalLength) * unit
        if length == 0.0:
            continue
        if kind not in ("CONSTANTGRADIENT", "PARABOLICARC", "CIRCULARARC"):
            raise DesignError(f"{where}: vertical segment {i}: type {kind} is not supported")
        r = float(p.RadiusOfCurvature or 0.0) * unit
        vsegs.append(
            (
                sta0 + float(p.StartDistAlong) * unit,
                length,
                float(p.StartHeight) * unit + h0,
                float(p.StartGradient),
                float(p.EndGradient),
                kind,
                abs(r),
            )
        )
    profile = SegmentProfile(vsegs)
    cant_layout = A.get_cant_layout(al)
    cx: list[float] = []
    ce: list[float] = []
    d_file = None
    if cant_layout is not None:
        if cant_layout.RailHeadDistance:
            d_file = float(cant_layout.RailHeadDistance) * unit
        for i, seg in enumerate(A.get_layout_segments(cant_layout)):
            p = seg.DesignParameters
            kind = str(p.PredefinedType)
            length = float(p.HorizontalLength) * unit
            if length == 0.0:
                continue
            if kind not in ("CONSTANTCANT", "LINEARTRANSITION"):
                raise DesignError(
                    f"{where}: cant segment {i}: type {kind} is not supported"
                    " (CONSTANTCANT, LINEARTRANSITION)"
                )
            x0 = sta0 + float(p.StartDistAlong) * unit
            el = float(p.StartCantLeft or 0.0) - float(p.StartCantRight or 0.0)
            er = float(
                (p.EndCantLeft if p.EndCantLeft is not None else p.StartCantLeft) or 0.0
            ) - float((p.EndCantRight if p.EndCantRight is not None else p.StartCantRight) or 0.0)
            cx += [x0, x0 + length]
            ce += [el * unit, er * unit]
    use_crs = opts.crs or file_crs
    if not use_crs:
        raise DesignError(
            f"{src}: no IfcMapConversion/IfcProjectedCRS in the file: give the crs option"
            " (e.g. EPSG:2056+5728)"
        )
    to_ecef = grid_to_ecef(use_crs, opts.geoid_undulation, source=src)
    d = opts.rail_head(src, d_file)
    pivot = opts.pivot(src)
    return DesignAlignment(
        name=name,
        horizontal=horiz,
        profile=profile,
        cant=Cant(cx, ce),
        to_ecef=to_ecef,
        sta_start=sta0,
        equations=(),
        rail_head_distance=d,
        cant_pivot=pivot,
        crs=str(use_crs),
        source=src,
    )
