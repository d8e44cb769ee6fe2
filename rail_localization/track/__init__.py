"""The railroad model (paper §2, §3.1) and its track file.

* `spline`: `ArcLengthSpline`, one rail as a not-a-knot cubic over chord length, arc length, s ⇄ λ.
* `projection`: `RailSpline` = that spline + closest points (`RailProjection`), k-d tree
  starts, batch projection.
* `model`: `TrackModel` (both rails, landmarks, right-rail tables), `Landmark`.
* `trackfile`: YAML track files, validation, `load_track`, `track_from_points`, `write_track`.
* `survey_smoothing`: the ``survey_sigma`` smoother (Reinsch, unbiased risk).
"""

from rail_localization.track.model import Landmark, TrackModel
from rail_localization.track.projection import RailProjection, RailSpline
from rail_localization.track.spline import ArcLengthSpline
from rail_localization.track.trackfile import load_track, track_from_points, write_track

__all__ = [
    "ArcLengthSpline",
    "Landmark",
    "RailProjection",
    "RailSpline",
    "TrackModel",
    "load_track",
    "track_from_points",
    "write_track",
]
