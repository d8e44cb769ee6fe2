"""LandXML reading: alignment choice, CRS and heights, errors, stationing, the bundled line."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rail_localization.design import (
    DesignError,
    load_design,
    load_design_alignment,
    load_design_mapping,
)
from rail_localization.design.generate import (
    BUNDLED_GEOID_UNDULATION,
    BUNDLED_NAME,
    DesignSpec,
    bundled_spec,
    landxml_text,
    write_landxml,
)
from rail_localization.errors import TrackFileError, TrackRangeError

CONFIG = Path(__file__).resolve().parents[1] / "config"
INF = math.inf


def small(**kw: object) -> DesignSpec:
    base: dict[str, object] = dict(
        name="A2",
        start=(-40000.0, 160000.0),
        heading_deg=10.0,
        elements=[
            ("line", 50.0),
            ("clothoid", 40.0, INF, 300.0),
            ("arc", 60.0, 300.0),
            ("clothoid", 40.0, 300.0, INF),
            ("line", 60.0),
        ],
        pvis=[(0.0, 10.0, "pvi", 0.0), (250.0, 12.0, "pvi", 0.0)],
        epsg="3763",
    )
    base.update(kw)
    return DesignSpec(**base)  # type: ignore[arg-type]


def one_line(exc: pytest.ExceptionInfo[BaseException]) -> str:
    msg = str(exc.value)
    assert "\n" not in msg
    return msg


def test_bundled_file_matches_its_generator() -> None:
    assert (CONFIG / BUNDLED_NAME).read_text(encoding="utf-8") == landxml_text(bundled_spec())


def test_bundled_wrapper_loads_with_stationing() -> None:
    import yaml

    doc = yaml.safe_load((CONFIG / "design_line_track.yaml").read_text())
    track = load_design_mapping(doc["alignment"], CONFIG)
    assert doc["alignment"]["geoid_undulation"] == BUNDLED_GEOID_UNDULATION
    st = track.stationing
    assert st.station(0.0) == pytest.approx(10000.0)
    # station equation at internal 12000: stated 12050 from there on
    s_eq = st.s_at_station(12050.0)
    assert st.station(s_eq - 1.0) == pytest.approx(11999.0, abs=2e-3)
    assert st.station(s_eq + 1.0) == pytest.approx(12051.0, abs=2e-3)
    with pytest.raises(TrackRangeError):
        st.s_at_station(12020.0)  # in the equation's gap
    with pytest.raises(TrackRangeError):
        st.s_at_station(9999.0)  # before the start
    with pytest.raises(TrackRangeError):
        st.station(track.length + 0.1)
    s = np.linspace(0.0, track.length, 50)
    np.testing.assert_allclose(st.s_at_station(st.station(s)), s, atol=1e-9)
    assert isinstance(st.station(1.0), float)


def test_alignment_by_name_or_id_and_errors(tmp_path: Path) -> None:
    p = write_landxml(small(extra_alignments=("other",)), tmp_path / "two.xml")
    a = load_design_alignment(p, alignment="A2", geoid_undulation=50.0)
    b = load_design_alignment(p, alignment="A2-oid", geoid_undulation=50.0)
    assert a.length == b.length == pytest.approx(250.0)
    with pytest.raises(DesignError) as e:
        load_design_alignment(p, geoid_undulation=50.0)
    assert "'other'" in one_line(e) and "'A2'" in one_line(e)
    with pytest.raises(DesignError) as e:
        load_design_alignment(p, alignment="A9", geoid_undulation=50.0)
    assert "A9" in one_line(e) and "'A2'" in one_line(e)


def test_other_spiral_types_are_named(tmp_path: Path) -> None:
    text = landxml_text(small()).replace('spiType="clothoid"', 'spiType="bloss"', 1)
    p = tmp_path / "bloss.xml"
    p.write_text(text)
    with pytest.raises(DesignError) as e:
        load_design(p, geoid_undulation=50.0)
    assert "bloss" in one_line(e) and "Spiral" in one_line(e)


def test_end_point_mismatch_is_reported(tmp_path: Path) -> None:
    text = landxml_text(small()).replace('radius="300.0"', 'radius="310.0"', 1)
    p = tmp_path / "bad.xml"
    p.write_text(text)
    with pytest.raises(DesignError) as e:
        load_design(p, geoid_undulation=50.0)
    assert "Curve" in one_line(e) and "End" in one_line(e)


def test_heights_are_never_guessed(tmp_path: Path) -> None:
    p = write_landxml(small(), tmp_path / "h.xml")  # EPSG:3763: horizontal only
    with pytest.raises(DesignError) as e:
        load_design(p)
    assert "geoid_undulation" in one_line(e) and "vertical" in one_line(e)
    # an orthometric vertical CRS without its geoid grid installed
    with pytest.raises(DesignError) as e:
        load_design(p, crs="EPSG:3763+5780")
    msg = one_line(e)
    assert ".tif" in msg and "geoid_undulation" in msg and "projsync" in msg
    # the explicit N replaces the grid: ellipsoidal = orthometric + N
    a = load_design_alignment(p, crs="EPSG:3763+5780", geoid_undulation=50.0)
    b = load_design_alignment(p, geoid_undulation=51.0)
    from rail_localization.geodesy import ecef_to_lla

    ha = ecef_to_lla(a.centreline_ecef([0.0]))[0, 2]
    hb = ecef_to_lla(b.centreline_ecef([0.0]))[0, 2]
    assert hb - ha == pytest.approx(1.0, abs=1e-6)
    assert ha == pytest.approx(60.0, abs=1e-3)  # 10 m orthometric + 50 m
    # no CRS anywhere
    q = tmp_path / "nocrs.xml"
    q.write_text(landxml_text(small(epsg=None)))
    with pytest.raises(DesignError) as e:
        load_design(q, geoid_undulation=50.0)
    assert "crs" in one_line(e)
    with pytest.raises(DesignError) as e:
        load_design(q, crs="EPSG:4326", geoid_undulation=50.0)
    assert "projected" in one_line(e)


def test_bad_files_and_options(tmp_path: Path) -> None:
    with pytest.raises(TrackFileError) as e:
        load_design(tmp_path / "missing.xml")
    assert "not found" in one_line(e)
    q = tmp_path / "broken.xml"
    q.write_text("<LandXML><Alignments>")
    with pytest.raises(DesignError) as e:
        load_design(q)
    assert "XML" in one_line(e)
    p = write_landxml(small(), tmp_path / "ok.xml")
    with pytest.raises(DesignError) as e:
        load_design(p, geoid_undulation=50.0, cant_pivot="middle")
    assert "cant_pivot" in one_line(e)
    with pytest.raises(DesignError) as e:
        load_design(p, geoid_undulation=50.0, rail_head_distance=0.1)
    assert "rail_head_distance" in one_line(e)
    with pytest.raises(DesignError) as e:
        load_design_mapping({"file": "ok.xml", "gauge": 1.0}, tmp_path)
    assert "gauge" in one_line(e)
    with pytest.raises(DesignError) as e:
        load_design_mapping({"file": "ok.xml", "geoid_undulation": "x"}, tmp_path)
    assert "geoid_undulation" in one_line(e)
    track = load_design_mapping(
        {"file": "ok.xml", "geoid_undulation": 50, "rail_head_distance": 1.6}, tmp_path
    )
    assert track.design.rail_head_distance == 1.6
    mil = tmp_path / "mm.xml"
    mil.write_text(
        landxml_text(small(cant=[(50.0, 0.0, ""), (90.0, 100.0, "ccw"), (150.0, 100.0, "ccw")]))
    )
    with pytest.raises(DesignError) as e:
        load_design(mil, geoid_undulation=50.0)
    assert "appliedCant" in one_line(e) and "mm" in one_line(e)
