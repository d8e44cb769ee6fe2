"""Error classes of rail_localization (all are ValueError subclasses)."""


class RailLocalizationError(ValueError):
    """Base class of the package's input errors."""


class TrackFileError(RailLocalizationError):
    """A track file is missing or malformed; the message names file, key and index."""


class TrackRangeError(RailLocalizationError):
    """A track distance lies outside ``[0, length]`` of the model."""
