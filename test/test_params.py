"""The parameter table: pure validation, track-file resolution, declaration on a real node."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from rail_localization import params as P  # noqa: N812
from rail_localization.params import ParameterError

CONTRACT = (
    "track_file",
    "wheel_radius",
    "ticks_per_revolution",
    "encoder_input",
    "left_wheel_joint",
    "right_wheel_joint",
    "wheelbase",
    "initial_track_distance",
    "frame_id",
    "child_frame_id",
)


def test_table_covers_contract_and_pipeline_config() -> None:
    from rail_localization.pipeline import PipelineConfig

    names = {p.name for p in P.PARAMETERS}
    assert len(names) == len(P.PARAMETERS)
    assert set(CONTRACT) <= names
    assert {f.name for f in dataclasses.fields(PipelineConfig)} <= names
    assert "diagnostics_period" in names
    for spec in P.PARAMETERS:
        assert spec.description, spec.name
        if spec.has_default:
            assert P.validate_value(spec, spec.default) == spec.default, spec.name
    assert not P.SPECS["initial_track_distance"].has_default
    assert P.SPECS["track_file"].required


def test_defaults_equal_pipeline_config_defaults() -> None:
    from rail_localization.pipeline import PipelineConfig

    default = PipelineConfig()
    for f in dataclasses.fields(PipelineConfig):
        spec = P.SPECS[f.name]
        value = getattr(default, f.name)
        if f.name == "right_wheel_radius":
            assert value is None and spec.default == 0.0
        else:
            assert tuple(value) == spec.default if spec.type is tuple else value == spec.default


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("wheel_radius", 0.0),
        ("wheel_radius", -0.1),
        ("wheel_radius", math.nan),
        ("wheel_radius", math.inf),
        ("wheel_radius", "0.1"),
        ("wheel_radius", True),
        ("right_wheel_radius", -1.0),
        ("ticks_per_revolution", 0),
        ("ticks_per_revolution", 1.5),
        ("encoder_input", "quadrature"),
        ("encoder_input", 3),
        ("left_wheel_joint", ""),
        ("wheelbase", 0.0),
        ("initial_track_distance", -1.0),
        ("frame_id", "  "),
        ("base_link_offset", [0.0, 0.0]),
        ("base_link_offset", [0.0, math.nan, 0.0]),
        ("base_link_offset", "0 0 0"),
        ("gate_probability", 1.0),
        ("gate_probability", 0.0),
        ("landmark_sigma", 0.0),
        ("fuse", 1),
        ("diagnostics_period", 0.0),
        ("max_speed", -3.0),
    ],
)
def test_bad_values_give_one_line_naming_parameter_and_value(name: str, value: object) -> None:
    with pytest.raises(ParameterError) as info:
        P.validate_value(P.SPECS[name], value)
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith(f"parameter {name} = {value!r}: expected ")


def test_good_values_are_normalised() -> None:
    assert P.validate_value(P.SPECS["wheelbase"], 2) == 2.0
    assert isinstance(P.validate_value(P.SPECS["wheelbase"], 2), float)
    assert P.validate_value(P.SPECS["base_link_offset"], [0, 0.5, 1]) == (0.0, 0.5, 1.0)
    assert P.validate_value(P.SPECS["encoder_input"], "ticks") == "ticks"
    assert P.validate_value(P.SPECS["initial_track_distance"], None) is None
    assert P.validate_value(P.SPECS["wheel_radius"], None) == 0.1
    with pytest.raises(ParameterError, match="parameter track_file is required"):
        P.validate_value(P.SPECS["track_file"], None)


def _track(tmp_path: Path, name: str = "line.yaml") -> Path:
    path = tmp_path / name
    path.write_text("crs: EPSG:4978\n")
    return path


def test_resolve_absolute_and_relative_to_cwd(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    path = _track(tmp_path)
    assert P.resolve_track_file(str(path)) == path.resolve()
    monkeypatch.chdir(tmp_path)
    assert P.resolve_track_file("line.yaml") == path.resolve()
    assert P.resolve_track_file("line.yaml").is_absolute()


def test_resolve_in_installed_share_via_ament_index(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    prefix = tmp_path / "install"
    marker = prefix / "share" / "ament_index" / "resource_index" / "packages"
    marker.mkdir(parents=True)
    (marker / "rail_localization").write_text("")
    config = prefix / "share" / "rail_localization" / "config"
    config.mkdir(parents=True)
    installed = _track(config, "installed_line.yaml")
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(prefix))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert P.resolve_track_file("installed_line.yaml") == installed.resolve()
    # the working directory wins over the share directory
    local = _track(elsewhere, "installed_line.yaml")
    assert P.resolve_track_file("installed_line.yaml") == local.resolve()


def test_missing_track_file_lists_where_it_looked(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ParameterError) as info:
        P.resolve_track_file("nowhere.yaml")
    text = str(info.value)
    assert "\n" not in text and "track_file" in text and "'nowhere.yaml'" in text
    assert str(tmp_path / "nowhere.yaml") in text
    assert "share/rail_localization/config/nowhere.yaml" in text
    with pytest.raises(ParameterError, match="no such file"):
        P.resolve_track_file(str(tmp_path / "absent.yaml"))


def test_settings_from_values(tmp_path: Path) -> None:
    path = _track(tmp_path)
    s = P.settings_from_values(
        {
            "track_file": str(path),
            "wheel_radius": 0.2,
            "base_link_offset": [0.1, 0.0, 0.3],
            "fuse": False,
        }
    )
    assert s.track_path == path.resolve()
    assert s.pipeline.wheel_radius == 0.2
    assert s.pipeline.right_wheel_radius is None
    assert tuple(s.pipeline.base_link_offset) == (0.1, 0.0, 0.3)
    assert s.pipeline.fuse is False
    assert s.initial_track_distance is None
    assert (s.encoder_input, s.frame_id, s.child_frame_id) == ("joint_state", "earth", "base_link")
    assert s.diagnostics_period == 1.0
    s2 = P.settings_from_values(
        {"track_file": str(path), "right_wheel_radius": 0.11, "initial_track_distance": 3}
    )
    assert s2.pipeline.right_wheel_radius == 0.11 and s2.initial_track_distance == 3.0
    with pytest.raises(ParameterError, match="unknown parameter wheel_radus"):
        P.settings_from_values({"track_file": str(path), "wheel_radus": 0.1})
    with pytest.raises(ParameterError, match="track_file is required"):
        P.settings_from_values({})


def test_initial_track_distance_within_model() -> None:
    P.check_initial_track_distance(None, 10.0)
    P.check_initial_track_distance(10.0, 10.0)
    with pytest.raises(ParameterError, match=r"initial_track_distance = 10\.5"):
        P.check_initial_track_distance(10.5, 10.0)


# ---------------------------------------------------------------- on a real rclpy node


def _node(context, overrides: dict[str, object]):
    import rclpy
    from rclpy.parameter import Parameter

    return rclpy.create_node(
        "param_test",
        context=context,
        parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()],
    )


def test_declare_on_node(context, tmp_path: Path) -> None:
    from rcl_interfaces.msg import ParameterType
    from rclpy.parameter import Parameter

    path = _track(tmp_path)
    node = _node(
        context,
        {
            "track_file": str(path),
            "wheelbase": 2,
            "base_link_offset": [0, 0, 1],
            "encoder_input": "ticks",
        },
    )
    try:
        s = P.declare_parameters(node)
        assert s.pipeline.wheelbase == 2.0 and tuple(s.pipeline.base_link_offset) == (0, 0, 1.0)
        assert s.encoder_input == "ticks" and s.initial_track_distance is None
        assert node.get_parameter("wheelbase").type_ == Parameter.Type.DOUBLE
        d = node.describe_parameter("wheel_radius")
        assert d.read_only and d.type == ParameterType.PARAMETER_DOUBLE
        assert d.floating_point_range[0].to_value == 10.0 and "m" in d.description
        assert node.describe_parameter("ticks_per_revolution").integer_range[0].from_value == 1
        d = node.describe_parameter("initial_track_distance")
        assert d.type == ParameterType.PARAMETER_DOUBLE
        assert not node.describe_parameter("diagnostics_period").read_only
        assert node.describe_parameter("base_link_offset").type == (
            ParameterType.PARAMETER_DOUBLE_ARRAY
        )
        res = node.set_parameters([Parameter("wheel_radius", value=0.3)])
        assert not res[0].successful
        res = node.set_parameters([Parameter("diagnostics_period", value=0.5)])
        assert res[0].successful
        res = node.set_parameters([Parameter("diagnostics_period", value=-1.0)])
        assert not res[0].successful
    finally:
        node.destroy_node()


@pytest.mark.parametrize(
    ("overrides", "expected"),
    [
        ({"wheel_radius": -0.1}, "parameter wheel_radius = -0.1: expected"),
        ({"wheel_radius": 0.0}, "parameter wheel_radius = 0.0: expected"),
        ({"wheel_radius": "big"}, "parameter wheel_radius = 'big': expected"),
        ({"ticks_per_revolution": 2.5}, "parameter ticks_per_revolution = 2.5: expected"),
        ({"encoder_input": "quadrature"}, "parameter encoder_input = 'quadrature': expected"),
        ({"initial_track_distance": -5.0}, "parameter initial_track_distance = -5.0: expected"),
        ({"base_link_offset": [0.0, 1.0]}, "parameter base_link_offset = [0.0, 1.0]: expected"),
        ({"track_file": "no_such_track.yaml"}, "parameter track_file = 'no_such_track.yaml'"),
        ({"track_file": None}, "parameter track_file is required"),
    ],
)
def test_declare_rejects_bad_values(context, tmp_path: Path, overrides, expected) -> None:
    values = {"track_file": str(_track(tmp_path))}
    values.update(overrides)
    values = {k: v for k, v in values.items() if v is not None}
    node = _node(context, values)
    try:
        with pytest.raises(ParameterError) as info:
            P.declare_parameters(node)
        assert str(info.value).startswith(expected)
        assert "\n" not in str(info.value)
    finally:
        node.destroy_node()


# ---------------------------------------------------------------- the command line


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_parse_command_line_rules_for_this_node(tmp_path: Path) -> None:
    params = _write(
        tmp_path / "line.yaml",
        "/**:\n  ros__parameters:\n    track_file: t.yaml\n"
        "    wheel_radius: 0.1\n    nested:\n      key: 1\n"
        "other:\n  ros__parameters:\n    wheelbase: 3.0\n",
    )
    argv = [
        "--verbose",
        "--ros-args",
        "--params-file",
        str(params),
        "-p",
        "wheel_radius:=0.2m",
        "-p",
        "localizer:wheelbase:=2.0",
        "--param",
        "trolley:fuse:=false",
        "-r",
        "__ns:=/x",
        "--",
        "-p",
        "not_a_rule:=1",
    ]
    cli = P.parse_command_line(argv, node_name="localizer", fqn="/localizer")
    assert cli.overrides == {"wheel_radius": "0.2m", "wheelbase": "2.0"}
    assert cli.foreign == (("trolley", "fuse", "false"),)
    assert set(cli.from_files) == {"track_file", "wheel_radius", "nested.key"}
    assert cli.files_without_section == ()
    # a relative track_file resolves against the params file's directory, unless -p set it
    assert cli.base_dirs("track_file") == [params.absolute().parent]
    assert cli.base_dirs("wheel_radius") == []
    other = P.parse_command_line(
        ["--ros-args", "--params-file", str(params)], node_name="other", fqn="/other"
    )
    assert set(other.from_files) == {"track_file", "wheel_radius", "nested.key", "wheelbase"}


@pytest.mark.parametrize(
    ("key", "fqn", "matches"),
    [
        ("/**", "/localizer", True),
        ("/**", "/ns/deep/localizer", True),
        ("localizer", "/localizer", True),
        ("/localizer", "/localizer", True),
        ("localizer", "/ns/localizer", False),
        ("/ns/*", "/ns/localizer", True),
        ("/*", "/ns/localizer", False),
        ("/**/localizer", "/a/b/localizer", True),
        ("trolley", "/localizer", False),
    ],
)
def test_params_file_node_keys(key: str, fqn: str, matches: bool) -> None:
    assert P._node_key_matches(key, fqn) is matches


def test_check_command_line_names_what_did_not_take(tmp_path: Path) -> None:
    def cli(*argv: str) -> P.CommandLine:
        return P.parse_command_line(["--ros-args", *argv], node_name="localizer", fqn="/localizer")

    P.check_command_line(cli("-p", "wheel_radius:=0.2"), {"wheel_radius": 0.2}, "localizer")
    P.check_command_line(
        cli("-p", "initial_track_distance:=1e6"), {"initial_track_distance": 1e6}, "localizer"
    )
    P.check_command_line(
        cli("-p", "base_link_offset:=[0, 0.5, 1]"), {"base_link_offset": [0, 0.5, 1.0]}, "localizer"
    )
    P.check_command_line(cli("-p", "fuse:=false"), {"fuse": False}, "localizer")
    P.check_command_line(cli("-p", "frame_id:=earth"), {"frame_id": "earth"}, "localizer")
    P.check_command_line(cli("-p", "unknown_name:=1"), {}, "localizer")  # only a warning
    with pytest.raises(ParameterError) as info:  # rcl dropped it: the file's value stayed
        P.check_command_line(cli("-p", "wheel_radius:=0.2m"), {"wheel_radius": 0.1}, "localizer")
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith("parameter wheel_radius = '0.2m' from -p did not take")
    assert "0.1 instead" in text
    with pytest.raises(ParameterError, match="wheelbase = '2' from -p did not take"):
        P.check_command_line(cli("-p", "wheelbase:=2"), {}, "localizer")
    with pytest.raises(ParameterError, match="for node 'trolley', this node is 'localizer'"):
        P.check_command_line(cli("-p", "trolley:wheel_radius:=0.2"), {}, "localizer")
    params = _write(tmp_path / "p.yaml", "trolley:\n  ros__parameters:\n    wheel_radius: 0.1\n")
    with pytest.raises(ParameterError, match="no section for node 'localizer'"):
        P.check_command_line(cli("--params-file", str(params)), {}, "localizer")


def test_resolve_relative_to_params_file_directory_first(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    line_dir, cwd = tmp_path / "line", tmp_path / "cwd"
    line_dir.mkdir()
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    beside = _track(line_dir)
    assert P.resolve_track_file("line.yaml", [line_dir]) == beside.resolve()
    local = _track(cwd)
    assert P.resolve_track_file("line.yaml", [line_dir]) == beside.resolve()
    assert P.resolve_track_file("line.yaml") == local.resolve()
    beside.unlink()
    assert P.resolve_track_file("line.yaml", [line_dir]) == local.resolve()  # then the cwd
    with pytest.raises(ParameterError) as info:
        P.resolve_track_file("absent.yaml", [line_dir])
    assert str(line_dir / "absent.yaml") in str(info.value)
    assert str(cwd / "absent.yaml") in str(info.value)


def test_declare_with_argv_detects_a_rule_that_did_not_reach_the_node(
    context, tmp_path: Path
) -> None:
    path = _track(tmp_path)
    node = _node(context, {"track_file": str(path)})
    try:
        # the command line says wheel_radius 0.3, the node got nothing: as when rcl drops it
        with pytest.raises(ParameterError, match=r"wheel_radius = '0\.3' from -p did not take"):
            P.declare_parameters(node, ["--ros-args", "-p", "wheel_radius:=0.3"])
    finally:
        node.destroy_node()
    node = _node(context, {"track_file": str(path), "wheel_radius": 0.3})
    try:
        s = P.declare_parameters(node, ["--ros-args", "-p", "wheel_radius:=0.3"])
        assert s.pipeline.wheel_radius == 0.3
    finally:
        node.destroy_node()


# ---------------------------------------------------------------- design, map, network


REPO_CONFIG = Path(__file__).resolve().parents[1] / "config"


def test_empty_means_unset_for_design_map_and_network_parameters() -> None:
    for name in ("alignment", "crs", "cant_pivot", "initial_track"):
        assert P.validate_value(P.SPECS[name], "") == ""
        assert P.validate_value(P.SPECS[name], None) == ""
    assert P.validate_value(P.SPECS["map_datum"], []) is None
    assert P.validate_value(P.SPECS["map_datum"], None) is None
    assert P.validate_value(P.SPECS["geoid_undulation"], None) is None
    assert P.validate_value(P.SPECS["geoid_undulation"], 55) == 55.0
    assert P.validate_value(P.SPECS["cant_pivot"], "centreline") == "centreline"
    with pytest.raises(ParameterError, match="parameter cant_pivot = 'middle': expected"):
        P.validate_value(P.SPECS["cant_pivot"], "middle")
    with pytest.raises(ParameterError, match=r"parameter geoid_undulation = 250\.0"):
        P.validate_value(P.SPECS["geoid_undulation"], 250.0)
    with pytest.raises(ParameterError, match="parameter map_datum"):
        P.validate_value(P.SPECS["map_datum"], [1.0, 2.0])
    assert P.SPECS["rail_head_distance"].default == 1.5
    assert P.SPECS["map_frame_id"].default == "map"


def test_track_options_only_when_set(tmp_path: Path) -> None:
    xml = REPO_CONFIG / "design_line.xml"
    s = P.settings_from_values({"track_file": str(xml), "alignment": "DL1", "crs": ""})
    assert dict(s.track_options) == {"alignment": "DL1"}
    assert s.rail_head_distance == 1.5 and s.map_datum is None and s.initial_track is None
    # values filled with defaults (as declare_parameters passes them): only the explicit ones
    s = P.settings_from_values(
        {"track_file": str(xml), "rail_head_distance": 1.5, "geoid_undulation": 55.0},
        explicit={"track_file", "geoid_undulation"},
    )
    assert dict(s.track_options) == {"geoid_undulation": 55.0}
    s = P.settings_from_values(
        {"track_file": str(xml), "map_datum": [41.0, -8.6, 50], "map_frame_id": "site"}
    )
    assert s.map_datum == (41.0, -8.6, 50.0) and s.map_frame_id == "site"
    with pytest.raises(ParameterError, match=r"map_datum\[0\] \(latitude\) = 91.0"):
        P.settings_from_values({"track_file": str(xml), "map_datum": [91.0, 0.0, 0.0]})


def test_load_track_for_designs_and_surveyed_rails() -> None:
    from rail_localization.track import load_track

    xml = REPO_CONFIG / "design_line.xml"
    s = P.settings_from_values(
        {"track_file": str(xml), "geoid_undulation": 55.0, "rail_head_distance": 1.435}
    )
    track = P.load_track_for(s)
    ref = load_track(xml, geoid_undulation=55.0, rail_head_distance=1.435)
    assert track.length == ref.length and track.has_stationing
    wrapper = P.settings_from_values({"track_file": str(REPO_CONFIG / "design_line_track.yaml")})
    assert P.load_track_for(wrapper).length == pytest.approx(ref.length, rel=1e-3)
    clash = P.settings_from_values(
        {"track_file": str(REPO_CONFIG / "design_line_track.yaml"), "geoid_undulation": 40.0}
    )
    with pytest.raises(ValueError, match=r"alignment\.geoid_undulation"):
        P.load_track_for(clash)
    survey = P.settings_from_values(
        {"track_file": str(REPO_CONFIG / "demo_line_track.yaml"), "cant_pivot": "centreline"}
    )
    with pytest.raises(ValueError, match="options cant_pivot apply to design alignments"):
        P.load_track_for(survey)
    single = P.settings_from_values(
        {"track_file": str(REPO_CONFIG / "demo_line_track.yaml"), "initial_track": "main"}
    )
    with pytest.raises(ParameterError, match="initial_track = 'main': only a track network"):
        P.load_track_for(single)


def test_load_track_for_networks_checks_initial_track(tmp_path: Path) -> None:
    import json

    from rail_localization.network.simulate import demo_network_geojson

    path = tmp_path / "net.geojson"
    path.write_text(json.dumps(demo_network_geojson()))
    net = P.load_track_for(P.settings_from_values({"track_file": str(path)}))
    first = net.tracks[0]
    ok = P.settings_from_values(
        {"track_file": str(path), "initial_track": first.id, "initial_track_distance": 1.0}
    )
    assert P.load_track_for(ok).ids == net.ids
    cases = [
        ({"initial_track": "nope"}, "initial_track = 'nope': no such track"),
        ({"initial_track_distance": 1.0}, "on a track network it needs initial_track"),
        (
            {"initial_track": first.id, "initial_track_distance": first.length + 10.0},
            "initial_track_distance",
        ),
        ({"alignment": "A"}, "parameter alignment: applies to a design alignment"),
    ]
    for extra, message in cases:
        s = P.settings_from_values({"track_file": str(path), **extra})
        with pytest.raises(ParameterError, match=message):
            P.load_track_for(s)


def test_declared_map_datum_and_geoid_without_value(context, tmp_path: Path) -> None:
    from rcl_interfaces.msg import ParameterType

    node = _node(context, {"track_file": str(_track(tmp_path))})
    try:
        s = P.declare_parameters(node)
        assert s.map_datum is None and dict(s.track_options) == {}
        d = node.describe_parameter("map_datum")
        assert d.type == ParameterType.PARAMETER_DOUBLE_ARRAY
        assert node.describe_parameter("geoid_undulation").type == ParameterType.PARAMETER_DOUBLE
        assert node.get_parameter("alignment").value == ""
        assert node.get_parameter("rail_head_distance").value == 1.5
    finally:
        node.destroy_node()
