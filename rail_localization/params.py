"""The parameter table of the `localizer` and `postprocess` nodes, its validation and declaration.

One `ParamSpec` per parameter (name, type, default, unit, description, range, read-only).
The validation (`validate_value`, `settings_from_values`, `resolve_track_file`) takes plain
values and imports nothing from ROS; only `declare_parameters` touches an rclpy node.
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rail_localization.errors import RailLocalizationError

PACKAGE = "rail_localization"
ENCODER_INPUTS = ("joint_state", "ticks")


class ParameterError(RailLocalizationError):
    """A node parameter is missing or invalid; the one-line message names it and its value."""


class _NoDefault:
    def __repr__(self) -> str:
        return "NO_DEFAULT"


NO_DEFAULT: Any = _NoDefault()
"""Marks a parameter without a default value (absent = not set)."""


@dataclass(frozen=True)
class ParamSpec:
    """One node parameter.

    ``type`` is one of ``bool``, ``int``, ``float``, ``str``, ``tuple`` (a double array of
    ``length`` elements). ``low``/``high`` bound numbers (and array elements); ``open_low`` /
    ``open_high`` make a bound exclusive. ``choices`` restricts strings.
    """

    name: str
    type: type
    default: Any
    unit: str
    description: str
    low: float | None = None
    high: float | None = None
    open_low: bool = False
    open_high: bool = False
    read_only: bool = True
    choices: tuple[str, ...] = ()
    length: int | None = None
    required: bool = False
    allow_empty: bool = False  # "" (str) or [] (array) means "not set"

    @property
    def has_default(self) -> bool:
        """True when the parameter has a default value."""
        return self.default is not NO_DEFAULT

    def expected(self) -> str:
        """What a valid value looks like, e.g. ``a double > 0 and <= 10 (m)``."""
        text = {
            bool: "a bool",
            int: "an integer",
            float: "a finite double",
            str: "a string ('' = not set)" if self.allow_empty else "a non-empty string",
            tuple: f"an array of {self.length} finite doubles",
        }[self.type]
        if self.choices:
            text += f", one of {', '.join(self.choices)}"
        bounds = []
        if self.low is not None:
            bounds.append(f"{'>' if self.open_low else '>='} {_num(self.low)}")
        if self.high is not None:
            bounds.append(f"{'<' if self.open_high else '<='} {_num(self.high)}")
        if bounds:
            text += (", each " if self.type is tuple else " ") + " and ".join(bounds)
        return f"{text} ({self.unit})" if self.unit not in ("", "1") else text


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e12 else f"{x:.6g}"


def _f(
    name: str,
    default: Any,
    unit: str,
    description: str,
    low: float | None = None,
    high: float | None = None,
    **kw: Any,
) -> ParamSpec:
    return ParamSpec(name, float, default, unit, description, low, high, **kw)


PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "track_file",
        str,
        NO_DEFAULT,
        "",
        "track model YAML: absolute; else relative to the params file's directory, "
        "then the working directory, then share/rail_localization/config",
        required=True,
    ),
    _f("wheel_radius", 0.1, "m", "front-left wheel radius", 0.0, 10.0, open_low=True),
    _f(
        "right_wheel_radius",
        0.0,
        "m",
        "front-right wheel radius; 0 = same as wheel_radius",
        0.0,
        10.0,
    ),
    ParamSpec(
        "ticks_per_revolution",
        int,
        16000,
        "ticks",
        "encoder ticks per wheel revolution",
        1,
        2**31 - 1,
    ),
    ParamSpec(
        "encoder_input",
        str,
        "joint_state",
        "",
        "encoder source: joint_state (sensor_msgs/JointState angles, rad) or ticks "
        "(std_msgs/Int32 counters on front_left/ticks, front_right/ticks)",
        choices=ENCODER_INPUTS,
    ),
    ParamSpec(
        "left_wheel_joint",
        str,
        "front_left_wheel_joint",
        "",
        "JointState name of the front-left wheel",
    ),
    ParamSpec(
        "right_wheel_joint",
        str,
        "front_right_wheel_joint",
        "",
        "JointState name of the front-right wheel",
    ),
    _f("wheelbase", 1.0, "m", "front-left to rear-left wheel distance", 0.0, 100.0, open_low=True),
    _f(
        "initial_track_distance",
        NO_DEFAULT,
        "m",
        "track distance s at start; leave out to wait for fix or initialpose",
        0.0,
        1.0e8,
    ),
    ParamSpec("frame_id", str, "earth", "", "frame of the published pose (REP 105 ECEF)"),
    ParamSpec("child_frame_id", str, "base_link", "", "body frame of the published twist"),
    ParamSpec(
        "base_link_offset",
        tuple,
        (0.0, 0.0, 0.0),
        "m",
        "base_link origin in the front-left wheel frame (x forward, y left, z up)",
        -100.0,
        100.0,
        length=3,
    ),
    _f(
        "max_speed",
        15.0,
        "m/s",
        "faster encoder increments are rejected as glitches",
        0.0,
        1000.0,
        open_low=True,
    ),
    _f("slip_threshold", 0.01, "m/s", "two-wheel disagreement reported as slip", 0.0, 100.0),
    _f("scale_sigma", 0.01, "1", "1-sigma prior of the relative encoder scale error", 0.0, 1.0),
    _f("scale_random_walk", 1.0e-5, "1/sqrt(m)", "random walk of the encoder scale", 0.0, 1.0),
    _f("random_walk", 1.0e-3, "m/sqrt(m)", "along-track random walk of s", 0.0, 1.0),
    _f(
        "landmark_sigma",
        0.02,
        "m",
        "1-sigma of a landmark fix along track",
        0.0,
        100.0,
        open_low=True,
    ),
    _f(
        "gnss_sigma",
        0.05,
        "m",
        "1-sigma of a NavSatFix without covariance",
        0.0,
        1000.0,
        open_low=True,
    ),
    _f(
        "gate_probability",
        0.999,
        "1",
        "chi-square(1) gate probability of fixes",
        0.0,
        1.0,
        open_low=True,
        open_high=True,
    ),
    _f(
        "landmark_match_radius",
        2.0,
        "m",
        "max distance of a detection to a surveyed target",
        0.0,
        1000.0,
        open_low=True,
    ),
    _f("cross_track_sigma", 0.005, "m", "1-sigma cross-track error of the track model", 0.0, 10.0),
    _f(
        "orientation_sigma",
        0.002,
        "rad",
        "1-sigma orientation error of the track model",
        0.0,
        math.pi,
    ),
    _f(
        "glitch_margin",
        0.01,
        "m",
        "added to max_speed × Δt before an encoder jump is a glitch",
        0.0,
        10.0,
    ),
    _f(
        "initial_sigma",
        0.1,
        "m",
        "1-sigma of s after initial_track_distance or initialpose",
        0.0,
        1000.0,
        open_low=True,
    ),
    ParamSpec(
        "slip_history",
        int,
        10,
        "updates",
        "encoder updates averaged for the recent speed of slip checks",
        1,
        100000,
    ),
    _f(
        "stamp_jump",
        10.0,
        "s",
        "an encoder stamp further ahead of its stream is an outlier",
        0.0,
        1e6,
        open_low=True,
    ),
    ParamSpec(
        "rebaseline_after",
        int,
        5,
        "messages",
        "consecutive encoder stamps on one new time base before re-baselining",
        1,
        1000,
    ),
    _f(
        "initialpose_max_distance",
        50.0,
        "m",
        "an initialpose or initialisation further from the track is refused",
        0.0,
        1e7,
        open_low=True,
    ),
    ParamSpec(
        "reacquire_after",
        int,
        3,
        "fixes",
        "consecutive gated fixes that agree before s and scale are re-acquired (0: off)",
        0,
        1000,
    ),
    # ---- design alignments, map frame, networks
    *(
        ParamSpec(
            "alignment",
            str,
            "",
            "",
            "design alignment (name or id) in a .xml/.ifc track file; '' = the file's only one",
            allow_empty=True,
        ),
        ParamSpec(
            "crs",
            str,
            "",
            "",
            "CRS of a design alignment that names none (e.g. EPSG:2056+5728); '' = the file's",
            allow_empty=True,
        ),
        _f(
            "geoid_undulation",
            NO_DEFAULT,
            "m",
            "constant geoid undulation N of a design (ellipsoidal = orthometric + N); "
            "leave out = the CRS's geoid grid",
            -200.0,
            200.0,
        ),
        _f(
            "rail_head_distance",
            1.5,
            "m",
            "rail-head centre-line distance of a design that gives none (passed to the design "
            "loader when set, or when the track file is a .xml/.ifc design)",
            0.5,
            3.0,
        ),
        ParamSpec(
            "cant_pivot",
            str,
            "",
            "",
            "cant pivot of a design: low_rail or centreline; '' = the file's (else low_rail)",
            choices=("low_rail", "centreline"),
            allow_empty=True,
        ),
        ParamSpec(
            "map_datum",
            tuple,
            NO_DEFAULT,
            "deg, deg, m",
            "[lat, lon, ellipsoidal h] (WGS84) of the local ENU map frame; leave out (or []) "
            "= no map-frame outputs",
            -1.0e5,
            1.0e5,
            length=3,
            allow_empty=True,
        ),
        ParamSpec("map_frame_id", str, "map", "", "frame id of the local ENU map frame"),
        ParamSpec(
            "initial_track",
            str,
            "",
            "",
            "track id to start on in a track network (with initial_track_distance); '' = unset",
            allow_empty=True,
        ),
        ParamSpec(
            "network_max_hypotheses",
            int,
            16,
            "",
            "most (track, s, facing) hypotheses kept on a 3-D track network with encoders",
            1,
            1000,
        ),
    ),
    # ---- shape matching and the optional gyro (issue 17; helper shape2)
    ParamSpec(
        "shape_matching",
        bool,
        False,
        "",
        "along-track fixes from the track's curvature signature (wheel-distance "
        "difference, and the gyro with use_imu); noise settings are simulator-calibrated",
    ),
    ParamSpec(
        "use_imu",
        bool,
        False,
        "",
        "subscribe imu (sensor_msgs/Imu) and match the z gyro's yaw too (with shape_matching)",
    ),
    _f(
        "shape_window",
        500.0,
        "m",
        "longest window of travel matched at once",
        100.0,
        1e5,
    ),
    _f(
        "shape_differential_sigma",
        0.003,
        "m",
        "1-sigma bounded noise of the cumulative right - left wheel distance",
        0.0,
        1.0,
        open_low=True,
    ),
    _f(
        "gyro_arw",
        4.4e-5,
        "rad/sqrt(s)",
        "angle random walk of the z gyro",
        0.0,
        1.0,
        open_low=True,
    ),
    _f(
        "gyro_bias_sigma",
        2e-4,
        "rad/s",
        "1-sigma prior of the z gyro bias",
        0.0,
        1.0,
        open_low=True,
    ),
    # ---- end of shape matching
    ParamSpec(
        "fuse",
        bool,
        True,
        "",
        "fuse landmark and GNSS fixes; false = pure dead reckoning after initialisation",
    ),
    _f(
        "diagnostics_period",
        1.0,
        "s",
        "period of /diagnostics",
        0.0,
        3600.0,
        open_low=True,
        read_only=False,
    ),
)

SPECS: dict[str, ParamSpec] = {p.name: p for p in PARAMETERS}

# PipelineConfig fields with the same name and meaning as the parameter.
_PIPELINE_FIELDS = (
    "wheel_radius",
    "ticks_per_revolution",
    "wheelbase",
    "max_speed",
    "slip_threshold",
    "scale_sigma",
    "scale_random_walk",
    "random_walk",
    "landmark_sigma",
    "gnss_sigma",
    "gate_probability",
    "landmark_match_radius",
    "cross_track_sigma",
    "orientation_sigma",
    "fuse",
    "glitch_margin",
    "initial_sigma",
    "slip_history",
    "stamp_jump",
    "rebaseline_after",
    "initialpose_max_distance",
    "reacquire_after",
    # shape matching (issue 17)
    "shape_matching",
    "use_imu",
    "shape_window",
    "shape_differential_sigma",
    "gyro_arw",
    "gyro_bias_sigma",
)


@dataclass(frozen=True)
class NodeSettings:
    """Validated parameters of a node: the pipeline's config plus the shell's own settings."""

    track_path: Path
    pipeline: Any  # rail_localization.pipeline.PipelineConfig
    encoder_input: str
    left_wheel_joint: str
    right_wheel_joint: str
    initial_track_distance: float | None
    frame_id: str
    child_frame_id: str
    diagnostics_period: float
    # ---- design alignments, map frame, networks (see `load_track_for`)
    track_options: Mapping[str, Any] = field(default_factory=dict)
    rail_head_distance: float = 1.5
    map_datum: tuple[float, float, float] | None = None
    map_frame_id: str = "map"
    initial_track: str | None = None
    network_max_hypotheses: int = 16


def _fail(spec: ParamSpec, value: Any, why: str | None = None) -> ParameterError:
    return ParameterError(
        f"parameter {spec.name} = {value!r}: expected {spec.expected()}"
        + (f" ({why})" if why else "")
    )


def _in_bounds(spec: ParamSpec, x: float) -> bool:
    if not math.isfinite(x):
        return False
    if spec.low is not None and (x < spec.low or (spec.open_low and x == spec.low)):
        return False
    return not (spec.high is not None and (x > spec.high or (spec.open_high and x == spec.high)))


def validate_value(spec: ParamSpec, value: Any) -> Any:
    """Check one plain value against its spec; return it normalised (ints to float for doubles,
    arrays to tuples). ``None`` stands for "not set". Raises ParameterError.
    """
    if value is None:
        if spec.required:
            raise ParameterError(f"parameter {spec.name} is required: expected {spec.expected()}")
        if not spec.has_default:
            return None
        return spec.default
    if spec.type is bool:
        if not isinstance(value, bool):
            raise _fail(spec, value)
        return value
    if spec.type is str:
        if spec.allow_empty and value == "":
            return value
        if not isinstance(value, str) or not value.strip():
            raise _fail(spec, value)
        if spec.choices and value not in spec.choices:
            raise _fail(spec, value)
        return value
    if spec.type is tuple:
        if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
            raise _fail(spec, value)
        items = list(value)
        if spec.allow_empty and not items:
            return None
        if len(items) != spec.length or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in items
        ):
            raise _fail(spec, items)
        out = tuple(float(v) for v in items)
        if not all(_in_bounds(spec, v) for v in out):
            raise _fail(spec, items)
        return out
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _fail(spec, value)
    if spec.type is int:
        if not isinstance(value, int):
            raise _fail(spec, value)
        if not _in_bounds(spec, float(value)):
            raise _fail(spec, value)
        return int(value)
    x = float(value)
    if not _in_bounds(spec, x):
        raise _fail(spec, value)
    return x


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
    spec = SPECS["track_file"]
    value = validate_value(spec, value)
    candidates = track_file_candidates(value, base_dirs)
    for candidate in candidates:
        if candidate.is_file():
            return candidate.resolve()
    looked = ", ".join(str(c) for c in candidates)
    raise ParameterError(f"parameter track_file = {value!r}: no such file (looked in {looked})")


# Parameters passed to `load_track` (design alignments) when set; see `load_track_for`.
TRACK_OPTIONS = ("alignment", "crs", "geoid_undulation", "rail_head_distance", "cant_pivot")


def settings_from_values(
    values: Mapping[str, Any],
    *,
    base_dirs: Sequence[Path] = (),
    explicit: Collection[str] | None = None,
) -> NodeSettings:
    """Validate plain parameter values (name -> value; missing or None = not set).

    Unknown names raise ParameterError; the track file is resolved (not loaded), a relative
    one against ``base_dirs`` first (see `track_file_candidates`). ``explicit``: the names
    the user set (default: those of ``values`` that are not None); only those of
    `TRACK_OPTIONS` go into ``track_options``.
    """
    from rail_localization.pipeline import PipelineConfig

    unknown = sorted(set(values) - set(SPECS))
    if unknown:
        raise ParameterError(f"unknown parameter {unknown[0]} = {values[unknown[0]]!r}")
    v = {spec.name: validate_value(spec, values.get(spec.name)) for spec in PARAMETERS}
    track_path = resolve_track_file(v["track_file"], base_dirs)
    config = PipelineConfig(
        **{name: v[name] for name in _PIPELINE_FIELDS},
        right_wheel_radius=v["right_wheel_radius"] or None,
        base_link_offset=v["base_link_offset"],
    )
    if explicit is None:
        explicit = {k for k, val in values.items() if val is not None}
    options = {
        name: v[name]
        for name in TRACK_OPTIONS
        if name in explicit and v[name] is not None and v[name] != ""
    }
    datum = None
    if v["map_datum"] is not None:
        from rail_localization.mapframe import MapDatumError, parse_datum

        try:
            datum = parse_datum(v["map_datum"], source="parameter map_datum")
        except MapDatumError as exc:
            raise ParameterError(str(exc)) from None
    return NodeSettings(
        track_path=track_path,
        pipeline=config,
        encoder_input=v["encoder_input"],
        left_wheel_joint=v["left_wheel_joint"],
        right_wheel_joint=v["right_wheel_joint"],
        initial_track_distance=v["initial_track_distance"],
        frame_id=v["frame_id"],
        child_frame_id=v["child_frame_id"],
        diagnostics_period=v["diagnostics_period"],
        track_options=options,
        rail_head_distance=v["rail_head_distance"],
        map_datum=datum,
        map_frame_id=v["map_frame_id"],
        initial_track=v["initial_track"] or None,
        network_max_hypotheses=v["network_max_hypotheses"],
    )


def load_track_for(settings: NodeSettings) -> Any:
    """The track of ``settings``: a `TrackModel`, or a `network.TrackNetwork` when
    ``track_path`` is a network file (`network.is_network_file`). Design options
    (`TRACK_OPTIONS`) go to `load_track` when the user set them; ``rail_head_distance``
    also (its default) when the file is a ``.xml``/``.ifc`` design. A surveyed-rails YAML
    refuses options (one-line TrackFileError); so does a network here (ParameterError).
    Raises ParameterError when ``initial_track`` does not fit the track (`check_start`)."""
    from rail_localization.network import is_network_file, load_network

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
    if s is not None and not 0.0 <= s <= length:
        raise ParameterError(
            f"parameter initial_track_distance = {s!r}: expected a double in "
            f"[0, {length:g}] (m, the track model's length)"
        )


# ---------------------------------------------------------------- the command line


@dataclass(frozen=True)
class CommandLine:
    """The parameters a ``--ros-args`` command line names for one node (ROS-free parse).

    ``overrides``: ``-p [node:]name:=value`` for this node, name -> the value text (the last
    one wins, as in rcl). ``foreign``: ``-p`` rules prefixed with another node's name, as
    (prefix, name, value text). ``from_files``: name -> the params file that set it last for
    this node. ``files_without_section``: params files with no section for this node.
    """

    overrides: dict[str, str]
    foreign: tuple[tuple[str, str, str], ...]
    from_files: dict[str, Path]
    files_without_section: tuple[Path, ...]

    def names(self) -> set[str]:
        """Every parameter name the command line sets for this node."""
        return set(self.overrides) | set(self.from_files)

    def base_dirs(self, name: str) -> list[Path]:
        """Directory to resolve a relative path parameter against: the params file's that
        set ``name``, unless a ``-p`` rule (which rcl applies after params files) set it."""
        if name in self.overrides or name not in self.from_files:
            return []
        return [self.from_files[name].parent]


def _node_key_matches(key: str, fqn: str) -> bool:
    """Does a params-file top-level key (``/**``, ``localizer``, ``/ns/*``…) name node ``fqn``."""
    pattern = [k for k in ("/" + key.lstrip("/")).split("/") if k]
    tokens = [k for k in fqn.split("/") if k]

    def match(i: int, j: int) -> bool:
        if i == len(pattern):
            return j == len(tokens)
        if pattern[i] == "**":
            return any(match(i + 1, jj) for jj in range(j, len(tokens) + 1))
        if j == len(tokens):
            return False
        return (pattern[i] == "*" or pattern[i] == tokens[j]) and match(i + 1, j + 1)

    return match(0, 0)


def _flatten(mapping: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in mapping.items():
        name = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, name + "."))
        else:
            out[name] = v
    return out


def _params_file_names(path: Path, fqn: str) -> tuple[set[str], bool]:
    """Parameter names a params file sets for node ``fqn``, and whether any section matched.
    An unreadable file gives (empty, True): rcl has already refused it with its own error."""
    import yaml

    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return set(), True
    if not isinstance(data, Mapping):
        return set(), True
    names: set[str] = set()
    matched = False
    for key, section in data.items():
        if not _node_key_matches(str(key), fqn):
            continue
        matched = True
        if isinstance(section, Mapping) and isinstance(section.get("ros__parameters"), Mapping):
            names |= set(_flatten(section["ros__parameters"]))
    return names, matched


def parse_command_line(argv: Sequence[str], *, node_name: str, fqn: str) -> CommandLine:
    """The parameter rules of every ``--ros-args`` block of ``argv`` for one node.

    ``node_name`` is the node's name, ``fqn`` its fully qualified name (``/ns/name``).
    """
    overrides: dict[str, str] = {}
    foreign: list[tuple[str, str, str]] = []
    files: list[Path] = []
    inside = False
    args = list(argv)
    i = 0
    while i < len(args):
        arg = args[i]
        if arg == "--ros-args":
            inside = True
        elif arg == "--" and inside:
            inside = False
        elif inside and arg in ("-p", "--param") and i + 1 < len(args):
            i += 1
            rule = args[i]
            head, sep, value = rule.partition(":=")
            if sep:
                prefix, _, name = head.rpartition(":")
                if prefix and prefix not in (node_name, fqn, fqn.lstrip("/")):
                    foreign.append((prefix, name, value))
                else:
                    overrides[name] = value
        elif inside and arg == "--params-file" and i + 1 < len(args):
            i += 1
            files.append(Path(args[i]))
        i += 1
    from_files: dict[str, Path] = {}
    unmatched: list[Path] = []
    for path in files:
        names, matched = _params_file_names(path, fqn)
        if not matched:
            unmatched.append(path)
        for name in names:
            from_files[name] = path.absolute()
    return CommandLine(overrides, tuple(foreign), from_files, tuple(unmatched))


def _took(text: str, value: Any) -> bool:
    """Is ``value`` (what the node received) what the ``-p`` value ``text`` says? Lenient
    where YAML dialects differ (``1e6`` is a double to rcl, a string to PyYAML)."""
    import yaml

    if value is None:
        return False

    def parsed() -> Any:
        try:
            return yaml.safe_load(text)
        except yaml.YAMLError:
            return text

    if isinstance(value, bool):
        return parsed() is value or text.strip().lower() == str(value).lower()
    if isinstance(value, (int, float)):
        try:
            return float(text) == float(value)
        except ValueError:
            return False
    if isinstance(value, str):
        return value == text or parsed() == value
    if isinstance(value, (list, tuple)):
        items = parsed()
        return (
            isinstance(items, list)
            and len(items) == len(value)
            and all(
                _took(str(p).lower() if isinstance(p, bool) else str(p), v)
                for p, v in zip(items, value, strict=True)
            )
        )
    return True


def check_command_line(cli: CommandLine, given: Mapping[str, Any], node_name: str) -> None:
    """Raise ParameterError when the command line named a parameter of the table whose value
    did not reach the node (``given[name]``: the raw value the node received, None = none;
    rcl drops e.g. a ``-p wheel_radius:=0.2m`` whose type differs from the params file's),
    a ``-p`` rule addressed another node, or a params file holds no section for this node."""
    for prefix, name, value in cli.foreign:
        if name in SPECS:
            raise ParameterError(
                f"parameter {name}: the rule -p {prefix}:{name}:={value} is for node "
                f"{prefix!r}, this node is {node_name!r} (drop the prefix)"
            )
    for name, value in cli.overrides.items():
        if name in SPECS and not _took(value, given.get(name)):
            got = given.get(name)
            now = "no value" if got is None else f"{got!r} instead"
            raise ParameterError(
                f"parameter {name} = {value!r} from -p did not take (rcl dropped it, "
                f"{now}); expected {SPECS[name].expected()}"
            )
    for name, path in cli.from_files.items():
        if name in SPECS and given.get(name) is None:
            raise ParameterError(
                f"parameter {name} in {path} did not take (rcl dropped it); "
                f"expected {SPECS[name].expected()}"
            )
    if cli.files_without_section and not cli.from_files:
        path = cli.files_without_section[0]
        raise ParameterError(
            f"params file {path}: no section for node {node_name!r} (use /**: or "
            f"{node_name}: above ros__parameters:)"
        )


# ---------------------------------------------------------------- ROS side


def _ros_type(spec: ParamSpec) -> Any:
    from rclpy.parameter import Parameter

    return {
        bool: Parameter.Type.BOOL,
        int: Parameter.Type.INTEGER,
        float: Parameter.Type.DOUBLE,
        str: Parameter.Type.STRING,
        tuple: Parameter.Type.DOUBLE_ARRAY,
    }[spec.type]


def descriptor(spec: ParamSpec) -> Any:
    """The rcl_interfaces ParameterDescriptor of a spec (description, range, read-only)."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    desc = ParameterDescriptor(
        name=spec.name,
        type=_ros_type(spec).value,
        description=spec.description + (f" [{spec.unit}]" if spec.unit else ""),
        additional_constraints=spec.expected(),
        read_only=spec.read_only,
    )
    if spec.low is not None and spec.high is not None:
        if spec.type is int:
            desc.integer_range = [
                IntegerRange(from_value=int(spec.low), to_value=int(spec.high), step=1)
            ]
        elif spec.type in (float, tuple):
            desc.floating_point_range = [
                FloatingPointRange(from_value=float(spec.low), to_value=float(spec.high), step=0.0)
            ]
    return desc


def _given(node: Any, spec: ParamSpec) -> Any:
    """The raw value the node was given for ``spec`` at start (params file, ``-p``,
    ``parameter_overrides``), or None: declared once with dynamic typing to read it, then
    undeclared so that it can be declared with its type and descriptor."""
    from rcl_interfaces.msg import ParameterDescriptor

    param = node.declare_parameter(
        spec.name, None, ParameterDescriptor(name=spec.name, dynamic_typing=True)
    )
    value = param.value
    node.undeclare_parameter(spec.name)
    return value


def _declare_one(node: Any, spec: ParamSpec, raw: Any) -> Any:
    """Declare one parameter with its type and descriptor from the ``raw`` value given (None
    = not given); return the validated value. Raises ParameterError naming ``raw``."""
    value = validate_value(spec, raw)
    if value is None:
        node.declare_parameter(spec.name, _ros_type(spec), descriptor(spec), ignore_override=True)
    else:
        declared = list(value) if spec.type is tuple else value
        node.declare_parameter(spec.name, declared, descriptor(spec), ignore_override=True)
    return value


def declare_parameters(node: Any, argv: Sequence[str] | None = None) -> NodeSettings:
    """Declare every parameter of the table on an rclpy node, read and validate them.

    With ``argv`` (the process's command line), the ``--ros-args`` rules are checked too:
    a parameter the command line names that did not reach the node is an error
    (`check_command_line`), unknown names are logged as a warning, and a relative
    ``track_file`` from a params file resolves against that file's directory first.
    Raises ParameterError with a one-line message.
    """
    given: dict[str, Any] = {}
    for spec in PARAMETERS:
        raw = _given(node, spec)
        given[spec.name] = (
            list(raw) if isinstance(raw, (list, tuple)) or (type(raw).__name__ == "array") else raw
        )
    base_dirs: list[Path] = []
    if argv is not None:
        # first: a value that did not take explains a later "expected ..." best
        cli = parse_command_line(
            argv, node_name=node.get_name(), fqn=node.get_fully_qualified_name()
        )
        check_command_line(cli, given, node.get_name())
        known = set(SPECS) | {"use_sim_time", "start_type_description_service"}
        for name in sorted(cli.names() - known):
            if not name.startswith("qos_overrides."):
                node.get_logger().warning(f"ignoring unknown parameter {name}")
        base_dirs = cli.base_dirs("track_file")
    values: dict[str, Any] = {}
    for spec in PARAMETERS:
        values[spec.name] = _declare_one(node, spec, given[spec.name])
        if spec.type is tuple and values[spec.name] is not None:
            values[spec.name] = list(values[spec.name])
    explicit = {name for name, raw in given.items() if raw is not None}
    return settings_from_values(values, base_dirs=base_dirs, explicit=explicit)
