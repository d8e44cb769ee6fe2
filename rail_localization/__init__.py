"""rail_localization: rail trolley localization on a georeferenced railroad model."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from rail_localization.errors import RailLocalizationError, TrackFileError, TrackRangeError

if TYPE_CHECKING:
    from rail_localization.track import TrackModel, load_track

__all__ = [
    "RailLocalizationError",
    "TrackFileError",
    "TrackModel",
    "TrackRangeError",
    "load_track",
]
__version__ = "0.1.0"

# Imported on first use (PEP 562): `import rail_localization.nodes.localizer` then costs no
# numpy/scipy/pyproj before the executable has installed its start-up signal handlers.
_LAZY = {"TrackModel": "rail_localization.track", "load_track": "rail_localization.track"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'rail_localization' has no attribute {name!r}")
