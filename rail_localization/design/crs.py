"""Design grid coordinates (E, N, height) → ECEF (EPSG:4978), heights never guessed.

* A projected CRS with a vertical part (compound, e.g. ``EPSG:2056+5728``): the best
  transformation pyproj knows, which needs the geoid grid; without it, an explicit
  ``geoid_undulation`` N (m; ellipsoidal = orthometric + N) replaces the vertical part.
  Neither: a one-line error naming the missing grid and the two ways out.
* A projected CRS without a vertical part (e.g. ``EPSG:2056``): the design's heights are
  orthometric of an unnamed datum, so ``geoid_undulation`` is required.
* A 3D projected CRS with ellipsoidal heights: transformed as is.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import numpy as np
import pyproj
from numpy.typing import NDArray
from pyproj.transformer import TransformerGroup

from rail_localization.design.elements import DesignError
from rail_localization.geodesy import ECEF_CRS

FloatArray = NDArray[np.float64]
GridToEcef = Callable[[FloatArray, FloatArray, FloatArray], FloatArray]


def grid_to_ecef(crs: str, geoid_undulation: float | None, *, source: str) -> GridToEcef:
    """A function (E m, N m, height m) arrays → ECEF (N, 3) for the design's ``crs``.

    Coordinates are passed in metres and converted to the CRS's axis units here.
    """
    try:
        c = pyproj.CRS.from_user_input(crs)
    except (pyproj.exceptions.CRSError, TypeError) as exc:
        raise DesignError(f"{source}: crs {crs!r}: unknown to pyproj ({exc})") from exc
    horiz = c.sub_crs_list[0] if c.is_compound else c
    vert = c.sub_crs_list[1] if c.is_compound and len(c.sub_crs_list) > 1 else None
    if not horiz.is_projected:
        raise DesignError(
            f"{source}: crs {crs!r}: a design alignment needs a projected (grid) CRS,"
            f" got a {horiz.type_name}"
        )
    ecef = pyproj.CRS.from_user_input(ECEF_CRS)
    hf = float(horiz.axis_info[0].unit_conversion_factor)  # m per CRS unit
    three_d = len(horiz.axis_info) >= 3
    if vert is not None and geoid_undulation is None:
        vf = float(vert.axis_info[0].unit_conversion_factor)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            group = TransformerGroup(c, ecef, always_xy=True)
        if not group.best_available:
            grids = sorted(
                {g.short_name for op in group.unavailable_operations[:1] for g in op.grids}
            )
            raise DesignError(
                f"{source}: heights in {crs!r} need the geoid grid {', '.join(grids) or '?'},"
                " which is not installed: install it (projsync --file NAME) or give"
                " geoid_undulation (m, ellipsoidal = orthometric + N)"
            )
        tr = group.transformers[0]
        return _wrap(tr, hf, vf, 0.0)
    if vert is None and not three_d and geoid_undulation is None:
        raise DesignError(
            f"{source}: crs {crs!r} has no vertical datum, so the design heights cannot be"
            " placed: give crs with its vertical CRS (e.g. EPSG:2056+5728) or"
            " geoid_undulation (m, ellipsoidal = orthometric + N)"
        )
    n = 0.0 if geoid_undulation is None else float(geoid_undulation)
    if not np.isfinite(n):
        raise DesignError(f"{source}: geoid_undulation must be a finite number of metres")
    h3 = horiz if three_d else horiz.to_3d()
    vf = float(h3.axis_info[2].unit_conversion_factor)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tr = pyproj.Transformer.from_crs(h3, ecef, always_xy=True)
    return _wrap(tr, hf, vf, n)


def _wrap(tr: pyproj.Transformer, hf: float, vf: float, n: float) -> GridToEcef:
    def f(e: FloatArray, nn: FloatArray, h: FloatArray) -> FloatArray:
        x, y, z = tr.transform(
            np.asarray(e) / hf, np.asarray(nn) / hf, (np.asarray(h) + n) / vf, errcheck=True
        )
        return np.column_stack([x, y, z]).astype(float)

    return f
