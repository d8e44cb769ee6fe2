"""Design alignments (LandXML 1.2) as the track: exact geometry, both rails, stationing.

``load_design(path, ...)`` returns a ``TrackModel`` built from dense samples of the design's
rails, with ``track.stationing`` (a ``Stationing``) and ``track.design`` (the exact
``DesignAlignment``) attached.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Unpack

from rail_localization.design.elements import DesignError
from rail_localization.design.options import OPTION_KEYS, DesignKeywords, DesignOptions
from rail_localization.design.rails import DesignAlignment
from rail_localization.design.stationing import Stationing

if TYPE_CHECKING:
    from rail_localization.track import Landmark, TrackModel

__all__ = [
    "DESIGN_SUFFIXES",
    "OPTION_KEYS",
    "DesignAlignment",
    "DesignError",
    "DesignKeywords",
    "DesignOptions",
    "Stationing",
    "is_design_file",
    "load_design",
    "load_design_alignment",
    "load_design_mapping",
]

DESIGN_SUFFIXES = (".xml", ".landxml", ".ifc")


def is_design_file(path: str | Path) -> bool:
    """Whether ``path`` names a design alignment (by suffix: .xml, .landxml, .ifc)."""
    return Path(path).suffix.lower() in DESIGN_SUFFIXES


def load_design_alignment(
    path: str | Path,
    options: DesignOptions | None = None,
    **keywords: Unpack[DesignKeywords],
) -> DesignAlignment:
    """The exact design (no model built) of one alignment in a LandXML or IFC file;
    ``options`` / ``keywords`` as `DesignOptions`."""
    if Path(path).suffix.lower() == ".ifc":
        from rail_localization.design.ifc import read_ifc

        return read_ifc(path, options, **keywords)
    from rail_localization.design.landxml import read_landxml

    return read_landxml(path, options, **keywords)


def load_design(
    path: str | Path,
    options: DesignOptions | None = None,
    *,
    landmarks: Iterable[Landmark | Mapping[str, Any]] = (),
    **keywords: Unpack[DesignKeywords],
) -> TrackModel:
    """A TrackModel of one design alignment (``track.stationing``, ``track.design`` attached).

    Options as in README "Design alignments" (`DesignOptions`, or the same names as
    keywords); ``landmarks`` (ECEF) as for ``track_from_points``. DesignError (a
    TrackFileError) on bad input.
    """
    design = load_design_alignment(path, options, **keywords)
    return design.build(landmarks=landmarks)


def load_design_mapping(
    value: Mapping[str, Any],
    base_dir: str | Path,
    *,
    source: str = "track file",
    landmarks: Iterable[Landmark | Mapping[str, Any]] = (),
) -> TrackModel:
    """The track YAML wrapper form: top-level ``alignment:`` mapping
    ``{file, alignment, crs, geoid_undulation, rail_head_distance, cant_pivot}``,
    ``file`` relative to ``base_dir`` (the YAML's directory) unless absolute; ``landmarks``
    (ECEF, already converted from the YAML's ``crs``) go into the model."""
    if not isinstance(value, Mapping):
        raise DesignError(
            f"{source}: key 'alignment': expected a mapping with key 'file', got {value!r}"
        )
    unknown = sorted(str(k) for k in value if k not in ("file", *OPTION_KEYS))
    if unknown:
        raise DesignError(
            f"{source}: key 'alignment': unknown keys {unknown}; expected file, "
            + ", ".join(OPTION_KEYS)
        )
    f = value.get("file")
    if not isinstance(f, str) or not f:
        raise DesignError(f"{source}: key 'alignment.file': expected a file name, got {f!r}")
    p = Path(f)
    if not p.is_absolute():
        p = Path(base_dir) / p
    opts: dict[str, Any] = {}  # the wrapper's options, checked here for one-line errors
    for k in OPTION_KEYS:
        v = value.get(k)
        if v is None:
            continue
        if k in ("geoid_undulation", "rail_head_distance"):
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise DesignError(
                    f"{source}: key 'alignment.{k}': expected a number of metres, got {v!r}"
                )
            v = float(v)
        else:
            v = str(v)
        opts[k] = v
    return load_design(p, DesignOptions(**opts), landmarks=landmarks)
