"""The parameter table of the `localizer` and `postprocess` nodes, its validation and declaration.

One `ParamSpec` per parameter (name, type, default, unit, description, range, read-only).
The validation (`validate_value`, `settings_from_values`, `resolve_track_file`) takes plain
values and imports nothing from ROS; only `declare_parameters` touches an rclpy node.
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Mapping
from dataclasses import dataclass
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
            str: "a non-empty string",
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


def _f(name: str, default: Any, unit: str, description: str, low: float | None = None,
       high: float | None = None, **kw: Any) -> ParamSpec:
    return ParamSpec(name, float, default, unit, description, low, high, **kw)


PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec("track_file", str, NO_DEFAULT, "",
              "track model YAML: absolute; else relative to the working directory; else "
              "relative to share/rail_localization/config", required=True),
    _f("wheel_radius", 0.1, "m", "front-left wheel radius", 0.0, 10.0, open_low=True),
    _f("right_wheel_radius", 0.0, "m", "front-right wheel radius; 0 = same as wheel_radius",
       0.0, 10.0),
    ParamSpec("ticks_per_revolution", int, 16000, "ticks", "encoder ticks per wheel revolution",
              1, 2**31 - 1),
    ParamSpec("encoder_input", str, "joint_state", "",
              "encoder source: joint_state (sensor_msgs/JointState angles, rad) or ticks "
              "(std_msgs/Int32 counters on front_left/ticks, front_right/ticks)",
              choices=ENCODER_INPUTS),
    ParamSpec("left_wheel_joint", str, "front_left_wheel_joint", "",
              "JointState name of the front-left wheel"),
    ParamSpec("right_wheel_joint", str, "front_right_wheel_joint", "",
              "JointState name of the front-right wheel"),
    _f("wheelbase", 1.0, "m", "front-left to rear-left wheel distance", 0.0, 100.0,
       open_low=True),
    _f("initial_track_distance", NO_DEFAULT, "m",
       "track distance s at start; leave out to wait for fix or initialpose", 0.0, 1.0e8),
    ParamSpec("frame_id", str, "earth", "", "frame of the published pose (REP 105 ECEF)"),
    ParamSpec("child_frame_id", str, "base_link", "", "body frame of the published twist"),
    ParamSpec("base_link_offset", tuple, (0.0, 0.0, 0.0), "m",
              "base_link origin in the front-left wheel frame (x forward, y left, z up)",
              -100.0, 100.0, length=3),
    _f("max_speed", 15.0, "m/s", "faster encoder increments are rejected as glitches",
       0.0, 1000.0, open_low=True),
    _f("slip_threshold", 0.01, "m/s", "two-wheel disagreement reported as slip", 0.0, 100.0),
    _f("scale_sigma", 0.01, "1", "1-sigma prior of the relative encoder scale error", 0.0, 1.0),
    _f("scale_random_walk", 1.0e-5, "1/sqrt(m)", "random walk of the encoder scale", 0.0, 1.0),
    _f("random_walk", 1.0e-3, "m/sqrt(m)", "along-track random walk of s", 0.0, 1.0),
    _f("landmark_sigma", 0.02, "m", "1-sigma of a landmark fix along track", 0.0, 100.0,
       open_low=True),
    _f("gnss_sigma", 0.05, "m", "1-sigma of a NavSatFix without covariance", 0.0, 1000.0,
       open_low=True),
    _f("gate_probability", 0.999, "1", "chi-square(1) gate probability of fixes", 0.0, 1.0,
       open_low=True, open_high=True),
    _f("landmark_match_radius", 2.0, "m", "max distance of a detection to a surveyed target",
       0.0, 1000.0, open_low=True),
    _f("cross_track_sigma", 0.005, "m", "1-sigma cross-track error of the track model",
       0.0, 10.0),
    _f("orientation_sigma", 0.002, "rad", "1-sigma orientation error of the track model",
       0.0, math.pi),
    _f("glitch_margin", 0.01, "m", "added to max_speed × Δt before an encoder jump is a glitch",
       0.0, 10.0),
    _f("initial_sigma", 0.1, "m", "1-sigma of s after initial_track_distance or initialpose",
       0.0, 1000.0, open_low=True),
    ParamSpec("slip_history", int, 10, "updates",
              "encoder updates averaged for the recent speed of slip checks", 1, 100000),
    _f("stamp_jump", 10.0, "s", "an encoder stamp further ahead of its stream is an outlier",
       0.0, 1e6, open_low=True),
    ParamSpec("rebaseline_after", int, 5, "messages",
              "consecutive encoder stamps on one new time base before re-baselining", 1, 1000),
    _f("initialpose_max_distance", 50.0, "m",
       "an initialpose or initialisation further from the track is refused", 0.0, 1e7,
       open_low=True),
    ParamSpec("reacquire_after", int, 3, "fixes",
              "consecutive gated fixes that agree before s and scale are re-acquired (0: off)",
              0, 1000),
    ParamSpec("fuse", bool, True, "",
              "fuse landmark and GNSS fixes; false = pure dead reckoning after initialisation"),
    _f("diagnostics_period", 1.0, "s", "period of /diagnostics", 0.0, 3600.0, open_low=True,
       read_only=False),
)

SPECS: dict[str, ParamSpec] = {p.name: p for p in PARAMETERS}

# PipelineConfig fields with the same name and meaning as the parameter.
_PIPELINE_FIELDS = (
    "wheel_radius", "ticks_per_revolution", "wheelbase", "max_speed", "slip_threshold",
    "scale_sigma", "scale_random_walk", "random_walk", "landmark_sigma", "gnss_sigma",
    "gate_probability", "landmark_match_radius", "cross_track_sigma", "orientation_sigma",
    "fuse", "glitch_margin", "initial_sigma", "slip_history", "stamp_jump", "rebaseline_after",
    "initialpose_max_distance", "reacquire_after",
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
            raise ParameterError(
                f"parameter {spec.name} is required: expected {spec.expected()}")
        if not spec.has_default:
            return None
        return spec.default
    if spec.type is bool:
        if not isinstance(value, bool):
            raise _fail(spec, value)
        return value
    if spec.type is str:
        if not isinstance(value, str) or not value.strip():
            raise _fail(spec, value)
        if spec.choices and value not in spec.choices:
            raise _fail(spec, value)
        return value
    if spec.type is tuple:
        if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
            raise _fail(spec, value)
        items = list(value)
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


def resolve_track_file(value: str) -> Path:
    """The track file named by the ``track_file`` parameter, as an absolute path.

    Absolute paths are taken as they are; a relative one is looked up in the working
    directory, then in the package's installed ``share/rail_localization/config``.
    Raises ParameterError listing every place it looked.
    """
    spec = SPECS["track_file"]
    value = validate_value(spec, value)
    path = Path(os.path.expanduser(value))
    candidates = [path] if path.is_absolute() else [Path.cwd() / path] + [
        d / path for d in share_config_dirs()
    ]
    for candidate in candidates:
        if candidate.is_file():
            return candidate.resolve()
    looked = ", ".join(str(c) for c in candidates)
    raise ParameterError(f"parameter track_file = {value!r}: no such file (looked in {looked})")


def settings_from_values(values: Mapping[str, Any]) -> NodeSettings:
    """Validate plain parameter values (name -> value; missing or None = not set).

    Unknown names raise ParameterError; the track file is resolved (not loaded).
    """
    from rail_localization.pipeline import PipelineConfig

    unknown = sorted(set(values) - set(SPECS))
    if unknown:
        raise ParameterError(f"unknown parameter {unknown[0]} = {values[unknown[0]]!r}")
    v = {spec.name: validate_value(spec, values.get(spec.name)) for spec in PARAMETERS}
    track_path = resolve_track_file(v["track_file"])
    config = PipelineConfig(
        **{name: v[name] for name in _PIPELINE_FIELDS},
        right_wheel_radius=v["right_wheel_radius"] or None,
        base_link_offset=v["base_link_offset"],
    )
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
    )


def check_initial_track_distance(s: float | None, length: float) -> None:
    """Raise ParameterError if ``initial_track_distance`` lies outside the model [0, length] m."""
    if s is not None and not 0.0 <= s <= length:
        raise ParameterError(
            f"parameter initial_track_distance = {s!r}: expected a double in "
            f"[0, {length:g}] (m, the track model's length)"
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


def _override(node: Any, name: str) -> Any:
    """The raw value given for ``name`` at node start (params file, -p), or None."""
    param = getattr(node, "_parameter_overrides", {}).get(name)
    return None if param is None else param.value


def _declare_one(node: Any, spec: ParamSpec) -> Any:
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

    default = spec.default if spec.has_default else _ros_type(spec)
    if spec.type is tuple:
        default = list(default)
    raw = _override(node, spec.name)
    if spec.type in (float, tuple) and raw is not None:
        # `wheelbase: 1` or `[0, 0, 1]` in a params file: accept integers where doubles go.
        coerced: float | list[float] | None = None
        if spec.type is float and isinstance(raw, int) and not isinstance(raw, bool):
            coerced = float(raw)
        elif spec.type is tuple and not isinstance(raw, (str, bytes)) and hasattr(raw, "__len__"):
            items = list(raw)
            if items and all(isinstance(x, int) and not isinstance(x, bool) for x in items):
                coerced = [float(x) for x in items]
        if coerced is not None:
            validate_value(spec, coerced)
            param = node.declare_parameter(
                spec.name, coerced, descriptor(spec), ignore_override=True
            )
            return param.value
    try:
        param = node.declare_parameter(spec.name, default, descriptor(spec))
    except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
        validate_value(spec, raw)  # raises the one-line message for the given value
        raise ParameterError(f"parameter {spec.name} = {raw!r}: {exc}") from None
    return param.value


def declare_parameters(node: Any) -> NodeSettings:
    """Declare every parameter of the table on an rclpy node, read and validate them.

    Parameters given at start (params file, ``-p``) that the table does not know are
    logged as a warning. Raises ParameterError with a one-line message.
    """
    values: dict[str, Any] = {}
    for spec in PARAMETERS:
        value = _declare_one(node, spec)
        if spec.type is tuple and value is not None:
            value = list(value)
        values[spec.name] = value
    known = set(SPECS) | {"use_sim_time", "start_type_description_service"}
    for name in sorted(set(getattr(node, "_parameter_overrides", {})) - known):
        if not name.startswith("qos_overrides."):
            node.get_logger().warning(f"ignoring unknown parameter {name}")
    return settings_from_values(values)
