"""Which track a node uses: the ``track_file`` lookup, loading it with the design options,
and the checks of the start parameters against it.

`resolve_track_file` finds the file (params file's directory, working directory, installed
``share/rail_localization/config``); `load_track_for` loads a `TrackModel` or a track
network for validated `NodeSettings`; `check_start` checks ``initial_track`` and
``initial_track_distance`` against it. Errors are `params.ParameterError` (the parameter
table's module, which re-exports these names; imported where raised, as it imports this
one). ROS-free (the ament index is optional).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rail_localization.params import NodeSettings

__all__ = [
    "PACKAGE",
    "check_initial_track_distance",
    "check_start",
    "load_track_for",
    "resolve_track_file",
    "share_config_dirs",
    "track_file_candidates",
]

PACKAGE = "rail_localization"


def share_config_dirs() -> list[Path]:
    """Installed ``share/rail_localization/config`` directories (ament index, then sys.prefix)."""
    dirs: list[Path] = []
    try:
        from ament_index_python.packages import get_package_share_directory

        dirs.append(Path(get_package_share_directory(PACKAGE)) / "config")
    except (ImportError, LookupError, OSError, ValueError):
        pass
    prefix = Path(sys.prefix) / "share" / PACKAGE / "config"
    if prefix not in dirs:
        dirs.append(prefix)
    return dirs


def track_file_candidates(value: str, base_dirs: Sequence[Path] = ()) -> list[Path]:
    """Where a ``track_file`` value is looked for, in order.

    Absolute: that path only. Relative: each of ``base_dirs`` (the directory of the params
    file that set it), then the working directory, then the installed
    ``share/rail_localization/config`` directories.
    """
    path = Path(os.path.expanduser(value))
    if path.is_absolute():
        return [path]
    dirs = [Path(d) for d in base_dirs] + [Path.cwd()] + share_config_dirs()
    out: list[Path] = []
    for d in dirs:
        candidate = d / path
        if candidate not in out:
            out.append(candidate)
    return out


def resolve_track_file(value: str, base_dirs: Sequence[Path] = ()) -> Path:
    """The track file named by the ``track_file`` parameter, as an absolute path.

    Looked up as `track_file_candidates` lists (params file's directory, working directory,
    share/rail_localization/config); the first existing file wins.
    Raises ParameterError listing every place it looked.
    """
    from rail_localization.params import SPECS, ParameterError, validate_value

    spec = SPECS["track_file"]
    value = validate_value(spec, value)
    candidates = track_file_candidates(value, base_dirs)
    for candidate in candidates:
        if candidate.is_file():
            return candidate.resolve()
    looked = ", ".join(str(c) for c in candidates)
    raise ParameterError(f"parameter track_file = {value!r}: no such file (looked in {looked})")


def load_track_for(settings: NodeSettings) -> Any:
    """The track of ``settings``: a `TrackModel`, or a `network.TrackNetwork` when
    ``track_path`` is a network file (`network.is_network_file`). Design options
    (`TRACK_OPTIONS`) go to `load_track` when the user set them; ``rail_head_distance``
    also (its default) when the file is a ``.xml``/``.ifc`` design. A surveyed-rails YAML
    refuses options (one-line TrackFileError); so does a network here (ParameterError).
    Raises ParameterError when ``initial_track`` does not fit the track (`check_start`)."""
    from rail_localization.network import is_network_file, load_network
    from rail_localization.params import ParameterError

    path = settings.track_path
    options = dict(settings.track_options)
    if is_network_file(path):
        if options:
            raise ParameterError(
                f"parameter {sorted(options)[0]}: applies to a design alignment, but track_file "
                f"{path} is a track network"
            )
        track: Any = load_network(path)
    else:
        from rail_localization.design import is_design_file
        from rail_localization.track import load_track

        if is_design_file(path):
            options.setdefault("rail_head_distance", settings.rail_head_distance)
        track = load_track(path, **options)
    check_start(settings, track)
    return track


def check_start(settings: NodeSettings, track: Any) -> None:
    """Raise ParameterError when ``initial_track`` / ``initial_track_distance`` do not fit
    ``track`` (a TrackModel: no ``initial_track``; a network: a known id, and s within it)."""
    from rail_localization.params import ParameterError

    s, tid = settings.initial_track_distance, settings.initial_track
    if not hasattr(track, "tracks"):  # a single track
        if tid is not None:
            raise ParameterError(
                f"parameter initial_track = {tid!r}: only a track network has track ids "
                f"({settings.track_path} is a single track)"
            )
        check_initial_track_distance(s, track.length)
        return
    if tid is None:
        if s is not None:
            raise ParameterError(
                f"parameter initial_track_distance = {s!r}: on a track network it needs "
                "initial_track (the id of the track s is on)"
            )
        return
    ids = [t.id for t in track.tracks]
    if tid not in ids:
        few = ", ".join(ids[:8]) + (f", … ({len(ids)} tracks)" if len(ids) > 8 else "")
        raise ParameterError(
            f"parameter initial_track = {tid!r}: no such track in {settings.track_path} "
            f"(expected one of {few})"
        )
    check_initial_track_distance(s, track.tracks[ids.index(tid)].length)


def check_initial_track_distance(s: float | None, length: float) -> None:
    """Raise ParameterError if ``initial_track_distance`` lies outside the model [0, length] m."""
    from rail_localization.params import ParameterError

    if s is not None and not 0.0 <= s <= length:
        raise ParameterError(
            f"parameter initial_track_distance = {s!r}: expected a double in "
            f"[0, {length:g}] (m, the track model's length)"
        )
