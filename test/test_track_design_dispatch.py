"""load_track on design alignments: suffix dispatch, the YAML wrapper, options, stationing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rail_localization import TrackFileError, load_track
from rail_localization.design import load_design
from rail_localization.geodesy import ecef_to_lla

CONFIG = Path(__file__).resolve().parents[1] / "config"
XML = CONFIG / "design_line.xml"


def test_xml_by_suffix_equals_load_design() -> None:
    a = load_track(XML, alignment="DL1", geoid_undulation=55.0)
    b = load_design(XML, alignment="DL1", geoid_undulation=55.0)
    s = np.linspace(0.0, a.length, 101)
    assert a.length == pytest.approx(b.length, abs=1e-9)
    assert np.abs(a.position(s) - b.position(s)).max() < 1e-9
    assert a.crs == "EPSG:3763"


def test_wrapper_yaml_stationing_round_trip() -> None:
    track = load_track(CONFIG / "design_line_track.yaml")
    s = np.linspace(0.0, track.length, 57)
    st = track.station(s)
    assert np.all(np.diff(st) > 0)
    assert np.abs(track.s_at_station(st) - s).max() < 1e-6
    assert float(track.station(0.0)) == pytest.approx(10000.0)


def test_wrapper_landmarks_in_its_crs(tmp_path: Path) -> None:
    ref = load_track(CONFIG / "design_line_track.yaml")
    p = ref.position(500.0)
    lat, lon, h = (float(v) for v in ecef_to_lla(p))
    (tmp_path / "design_line.xml").write_bytes(XML.read_bytes())
    f = tmp_path / "line.yaml"
    f.write_text(
        "crs: EPSG:4979\n"
        "alignment: {file: design_line.xml, alignment: DL1, geoid_undulation: 55.0}\n"
        f"landmarks:\n  - {{id: T1, position: [{lon!r}, {lat!r}, {h!r}]}}\n",
        encoding="utf-8",
    )
    track = load_track(f)
    assert track.landmarks[0].id == "T1"
    assert float(track.landmark_s[0]) == pytest.approx(500.0, abs=1e-3)


def test_wrapper_option_conflict_and_fill(tmp_path: Path) -> None:
    (tmp_path / "design_line.xml").write_bytes(XML.read_bytes())
    f = tmp_path / "line.yaml"
    f.write_text("alignment: {file: design_line.xml, alignment: DL1}\n", encoding="utf-8")
    with pytest.raises(TrackFileError, match="geoid_undulation"):
        load_track(f)  # heights never guessed
    assert load_track(f, geoid_undulation=55.0).length > 3000.0
    g = tmp_path / "line2.yaml"
    g.write_text(
        "alignment: {file: design_line.xml, alignment: DL1, geoid_undulation: 55.0}\n",
        encoding="utf-8",
    )
    with pytest.raises(TrackFileError, match="give it once") as e:
        load_track(g, geoid_undulation=40.0)
    assert "\n" not in str(e.value)


def test_options_on_surveyed_rails_and_networks_are_refused(tmp_path: Path) -> None:
    with pytest.raises(TrackFileError, match="apply to design alignments"):
        load_track(CONFIG / "demo_line_track.yaml", alignment="A1")
    net = tmp_path / "net.yaml"
    net.write_text("tracks: []\n", encoding="utf-8")
    with pytest.raises(TrackFileError, match="track network"):
        load_track(net)


def test_station_needs_a_design() -> None:
    track = load_track(CONFIG / "demo_line_track.yaml")
    assert not track.has_stationing
    with pytest.raises(TrackFileError, match="no stationing"):
        track.station(1.0)
