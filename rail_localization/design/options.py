"""The options of a design alignment file, one record for every reader.

`DesignOptions` is what `read_landxml`, `read_ifc`, `load_design_alignment` and
`load_design` take (README "Design alignments": ``alignment``, ``crs``,
``geoid_undulation``, ``rail_head_distance``, ``cant_pivot``); each also accepts the same
names as keywords (`DesignKeywords`), which replace the fields of the options given.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import TypedDict, Unpack

from rail_localization.design.elements import DesignError
from rail_localization.design.rails import (
    CANT_PIVOTS,
    DEFAULT_CANT_PIVOT,
    DEFAULT_RAIL_HEAD_DISTANCE,
)

__all__ = ["OPTION_KEYS", "DesignKeywords", "DesignOptions"]

RAIL_HEAD_RANGE = (0.5, 3.0)  # m, accepted rail_head_distance


class DesignKeywords(TypedDict, total=False):
    """The options as keywords (each replaces the field of the `DesignOptions` given)."""

    alignment: str | None
    crs: str | None
    geoid_undulation: float | None
    rail_head_distance: float | None
    cant_pivot: str | None


@dataclass(frozen=True, kw_only=True)
class DesignOptions:
    """How to read one alignment of a design file (None: the file's value or the default)."""

    alignment: str | None = None  # name or id of the alignment (None: the file's only one)
    crs: str | None = None  # the grid CRS, e.g. "EPSG:2056+5728" (None: the file's)
    geoid_undulation: float | None = None  # m, ellipsoidal = orthometric + N (no vertical CRS)
    rail_head_distance: float | None = None  # m, between the running lines (None: file or 1.5)
    cant_pivot: str | None = None  # which rail the cant turns about (None: the default)

    @classmethod
    def of(
        cls, options: DesignOptions | None = None, **keywords: Unpack[DesignKeywords]
    ) -> DesignOptions:
        """``options`` (default: all None) with the ``keywords`` given replacing its fields."""
        base = cls() if options is None else options
        return replace(base, **keywords) if keywords else base

    def keywords(self) -> DesignKeywords:
        """The options that are set, as keywords."""
        out: DesignKeywords = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if value is not None:
                out[f.name] = value  # type: ignore[literal-required]
        return out

    def rail_head(self, source: str, file_value: float | None = None) -> float:
        """The rail head distance (m): ``file_value`` (the file's own) first, then the option,
        then 1.5 m; DesignError naming ``source`` outside [0.5, 3.0] m."""
        if file_value is not None:
            d = float(file_value)
        elif self.rail_head_distance is not None:
            d = float(self.rail_head_distance)
        else:
            d = DEFAULT_RAIL_HEAD_DISTANCE
        low, high = RAIL_HEAD_RANGE
        if not (low <= d <= high):
            raise DesignError(
                f"{source}: rail_head_distance {d} m: expected within [{low}, {high}]"
            )
        return d

    def pivot(self, source: str) -> str:
        """The cant pivot (the default when not set); DesignError naming ``source`` if unknown."""
        pivot = self.cant_pivot or DEFAULT_CANT_PIVOT
        if pivot not in CANT_PIVOTS:
            raise DesignError(
                f"{source}: cant_pivot {pivot!r}: expected one of {list(CANT_PIVOTS)}"
            )
        return pivot


OPTION_KEYS = tuple(f.name for f in fields(DesignOptions))
"""The option names, in order (also the keys of the track YAML's ``alignment:`` wrapper)."""
