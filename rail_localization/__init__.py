"""rail_localization: rail trolley localization on a georeferenced railroad model."""

from rail_localization.errors import RailLocalizationError, TrackFileError, TrackRangeError
from rail_localization.track import TrackModel, load_track

__all__ = [
    "RailLocalizationError",
    "TrackFileError",
    "TrackModel",
    "TrackRangeError",
    "load_track",
]
__version__ = "0.1.0"
