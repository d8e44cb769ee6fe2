"""The node's ``--ros-args`` command line, parsed without ROS, and its check against what
the node received.

`parse_command_line` collects the ``-p`` rules and ``--params-file`` sections that name one
node (`CommandLine`); `check_command_line` raises `params.ParameterError` when a parameter
of the table that the command line set did not reach the node (rcl dropped it), a rule
addressed another node, or a params file has no section for it. The table (`params.SPECS`)
is imported where used, as `params` re-exports these names.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["CommandLine", "check_command_line", "parse_command_line"]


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
    from rail_localization.params import SPECS, ParameterError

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
