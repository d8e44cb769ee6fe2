"""The parameter table declared on an rclpy node: descriptors, the values given at start,
the command-line check, and the validated `NodeSettings`.

The only part of the parameter handling that touches rclpy (imported where used, so the
module imports without ROS); `params.declare_parameters` calls `declare_parameters` here.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rail_localization.command_line import check_command_line, parse_command_line
from rail_localization.params import (
    PARAMETERS,
    SPECS,
    NodeSettings,
    ParamSpec,
    settings_from_values,
    validate_value,
)

__all__ = ["declare_parameters", "descriptor"]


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
