"""The parameter table of the `localizer` and `postprocess` nodes and its validation.

One `ParamSpec` per parameter (name, type, default, unit, description, range, read-only).
The validation (`validate_value`, `settings_from_values`) takes plain values and imports
nothing from ROS. Re-exported from their own modules: the command line
(`command_line`: `parse_command_line`, `check_command_line`), the track file and its
loading (`track_loading`: `resolve_track_file`, `load_track_for`, `check_start`, …); the
declaration on an rclpy node is `ros_parameters` (`declare_parameters` here calls it).
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

# re-exported: the node's command line, and the track file and its loading (own modules)
from rail_localization.command_line import CommandLine as CommandLine
from rail_localization.command_line import _node_key_matches as _node_key_matches
from rail_localization.command_line import _params_file_names as _params_file_names
from rail_localization.command_line import check_command_line as check_command_line
from rail_localization.command_line import parse_command_line as parse_command_line
from rail_localization.errors import RailLocalizationError
from rail_localization.track_loading import PACKAGE as PACKAGE
from rail_localization.track_loading import (
    check_initial_track_distance as check_initial_track_distance,
)
from rail_localization.track_loading import check_start as check_start
from rail_localization.track_loading import load_track_for as load_track_for
from rail_localization.track_loading import resolve_track_file as resolve_track_file
from rail_localization.track_loading import share_config_dirs as share_config_dirs
from rail_localization.track_loading import track_file_candidates as track_file_candidates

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
    from rail_localization.pipeline_config import PipelineConfig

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


# ---------------------------------------------------------------- ROS side


def declare_parameters(node: Any, argv: Sequence[str] | None = None) -> NodeSettings:
    """Declare every parameter of the table on an rclpy node, read and validate them (see
    `ros_parameters.declare_parameters`, the only part that touches rclpy). Raises
    ParameterError with a one-line message."""
    from rail_localization import ros_parameters

    return ros_parameters.declare_parameters(node, argv)
