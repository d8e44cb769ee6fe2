"""Track networks: tracks joined by connections, GeoJSON/YAML files, nearest-track
projection, the GNSS-only track-path estimator (``match_gnss``) and the encoder
hypothesis bank (``NetworkTracker``)."""

from rail_localization.network.evaluation import PathScore, score_path, wrong_track_fraction
from rail_localization.network.geojson import load_geojson_network, network_from_geojson
from rail_localization.network.matching import (
    FilterEstimate,
    Lattice,
    MatchConfig,
    NetworkFilter,
    NetworkTrajectory,
    distance_to_track,
    match_gnss,
    track_path_json,
    trajectory_ecef,
)
from rail_localization.network.model import (
    Connection,
    NetworkError,
    NetworkTrack,
    PlaneFrame,
    TrackNetwork,
)
from rail_localization.network.projection import NetworkProjection, NetworkProjector
from rail_localization.network.tracker import (
    Entry,
    Hypothesis,
    HypothesisFix,
    NetworkTracker,
    TrackerConfig,
    TrackView,
    reversed_model,
)
from rail_localization.network.yaml_format import is_network_file, load_network, network_from_yaml

__all__ = [
    "Connection",
    "Entry",
    "FilterEstimate",
    "Hypothesis",
    "HypothesisFix",
    "Lattice",
    "MatchConfig",
    "NetworkError",
    "NetworkFilter",
    "NetworkProjection",
    "NetworkProjector",
    "NetworkTrack",
    "NetworkTracker",
    "NetworkTrajectory",
    "PathScore",
    "PlaneFrame",
    "TrackNetwork",
    "TrackView",
    "TrackerConfig",
    "distance_to_track",
    "is_network_file",
    "load_geojson_network",
    "load_network",
    "match_gnss",
    "network_from_geojson",
    "network_from_yaml",
    "reversed_model",
    "score_path",
    "track_path_json",
    "trajectory_ecef",
    "wrong_track_fraction",
]
