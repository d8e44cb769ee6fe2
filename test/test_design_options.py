"""`DesignOptions`: one options record for every design reader; the keywords still work."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rail_localization.design import (
    OPTION_KEYS,
    DesignError,
    DesignOptions,
    load_design,
    load_design_alignment,
)
from rail_localization.design.generate import BUNDLED_GEOID_UNDULATION
from rail_localization.design.landxml import read_landxml
from rail_localization.design.rails import DEFAULT_CANT_PIVOT

DESIGN = Path(__file__).resolve().parents[1] / "config" / "design_line.xml"


def test_the_option_names_are_the_track_wrappers_keys_in_order() -> None:
    assert OPTION_KEYS == (
        "alignment",
        "crs",
        "geoid_undulation",
        "rail_head_distance",
        "cant_pivot",
    )


def test_keywords_replace_the_fields_of_the_options_given() -> None:
    base = DesignOptions(crs="EPSG:3763", rail_head_distance=1.6)
    got = DesignOptions.of(base, rail_head_distance=1.7, cant_pivot="centreline")
    assert got == DesignOptions(crs="EPSG:3763", rail_head_distance=1.7, cant_pivot="centreline")
    assert DesignOptions.of(base) is base and DesignOptions.of() == DesignOptions()
    assert got.keywords() == {
        "crs": "EPSG:3763",
        "rail_head_distance": 1.7,
        "cant_pivot": "centreline",
    }
    with pytest.raises(TypeError):
        DesignOptions.of(base, gauge=1.4)  # type: ignore[call-arg]


def test_rail_head_distance_file_first_then_option_then_default_and_checked() -> None:
    assert DesignOptions().rail_head("f") == 1.5
    assert DesignOptions(rail_head_distance=1.668).rail_head("f") == 1.668
    assert DesignOptions(rail_head_distance=1.668).rail_head("f", 1.435) == 1.435
    with pytest.raises(DesignError, match=r"^f: rail_head_distance 4.0 m: expected within"):
        DesignOptions(rail_head_distance=4.0).rail_head("f")
    assert DesignOptions().pivot("f") == DEFAULT_CANT_PIVOT
    with pytest.raises(DesignError, match=r"^f: cant_pivot 'middle': expected one of"):
        DesignOptions(cant_pivot="middle").pivot("f")


def test_options_and_keywords_read_the_same_design() -> None:
    """The bundled line read with an options record, with keywords, through each entry point."""
    n = BUNDLED_GEOID_UNDULATION
    opts = DesignOptions(geoid_undulation=n, rail_head_distance=1.6)
    a = read_landxml(DESIGN, opts)
    b = read_landxml(DESIGN, geoid_undulation=n, rail_head_distance=1.6)
    c = load_design_alignment(DESIGN, DesignOptions(geoid_undulation=n), rail_head_distance=1.6)
    assert a.rail_head_distance == b.rail_head_distance == c.rail_head_distance == 1.6
    u = np.linspace(0.0, a.length, 7)
    for other in (b, c):
        np.testing.assert_array_equal(a.rails_ecef(u)[0], other.rails_ecef(u)[0])
        np.testing.assert_array_equal(a.rails_ecef(u)[1], other.rails_ecef(u)[1])
    track = load_design(DESIGN, opts)
    np.testing.assert_allclose(track.position(0.0), a.rails_ecef(np.array([0.0]))[0][0], atol=1e-3)
    with pytest.raises(DesignError, match=r"rail_head_distance 9\.0 m"):
        load_design(DESIGN, opts, rail_head_distance=9.0)
