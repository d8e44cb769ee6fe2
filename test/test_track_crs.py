"""Track files in other CRSs (issue 12): heights never guessed, plausibility warnings on load,
the CRS and the warnings recorded on the model, no warnings module noise."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pyproj
import pytest
from pyproj.transformer import TransformerGroup

from rail_localization.errors import TrackFileError
from rail_localization.geodesy import enu_basis, lla_to_ecef
from rail_localization.track import load_track, write_track

LAT0, LON0, H0 = 46.95, 7.44, 540.0  # Bern
SWISS = "EPSG:2056+5728"  # CH1903+ / LV95 + LN02 height
GRID = "ch_swisstopo_chgeo2004_ETRS89_LN02.tif"


def enu_line(n: int = 40, spacing: float = 5.0, gauge: float = 1.5):
    """A straight line heading east-north-east; left and right rails as lat, lon, h."""
    s = np.arange(n) * spacing
    heading = np.radians(70.0)  # from north
    t = np.array([np.sin(heading), np.cos(heading), 0.0])
    right_dir = np.array([np.cos(heading), -np.sin(heading), 0.0])
    o = lla_to_ecef(LAT0, LON0, H0)
    B = enu_basis(o)
    left = o + (s[:, None] * t) @ B
    right = left + gauge * (right_dir @ B)
    return left, right


def to_crs(ecef: np.ndarray, crs: str) -> np.ndarray:
    t = pyproj.Transformer.from_crs("EPSG:4978", crs, always_xy=True)
    return np.column_stack(t.transform(ecef[:, 0], ecef[:, 1], ecef[:, 2]))


def swiss_grid_installed() -> bool:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return TransformerGroup(SWISS, "EPSG:4978", always_xy=True).best_available


def lv95(ecef: np.ndarray, orthometric_minus_ellipsoidal: float) -> np.ndarray:
    """LV95 easting/northing of ECEF points (horizontal only) and heights H = h - N."""
    lla = to_crs(ecef, "EPSG:4979")  # lon, lat, h
    t = pyproj.Transformer.from_crs("EPSG:4326", "EPSG:2056", always_xy=True)
    e, n = t.transform(lla[:, 0], lla[:, 1])
    return np.column_stack([e, n, lla[:, 2] + orthometric_minus_ellipsoidal])


@pytest.mark.skipif(swiss_grid_installed(), reason="the geoid grid is installed here")
def test_orthometric_heights_without_the_grid_fail_naming_the_grid_and_the_ways_out(
    tmp_path: Path,
):
    left, right = enu_line()
    f = tmp_path / "swiss.yaml"
    write_track(f, left=lv95(left, -49.5), right=lv95(right, -49.5), crs=SWISS)
    with pytest.raises(TrackFileError) as info:
        load_track(f)
    msg = str(info.value)
    assert "\n" not in msg and str(f) in msg and "'crs'" in msg
    for needle in (GRID, "install", "geoid_undulation"):
        assert needle in msg, (needle, msg)


def test_geoid_undulation_is_applied_explicitly(tmp_path: Path):
    N = 49.5  # m, ellipsoidal = orthometric + N
    left, right = enu_line()
    f = tmp_path / "swiss.yaml"
    write_track(f, left=lv95(left, -N), right=lv95(right, -N), crs=SWISS)
    with f.open("a") as fh:
        fh.write(f"geoid_undulation: {N}\n")
    tr = load_track(f)
    # the horizontal round trip LV95 ⇄ WGS 84 is the same transformation both ways: mm
    np.testing.assert_allclose(tr.left.position(tr.left.s_knots), left, atol=2e-3, rtol=0)
    assert tr.crs == SWISS


def test_geoid_undulation_with_an_ellipsoidal_crs_is_refused(tmp_path: Path):
    left, right = enu_line()
    f = tmp_path / "geo.yaml"
    write_track(
        f, left=to_crs(left, "EPSG:4979"), right=to_crs(right, "EPSG:4979"), crs="EPSG:4979"
    )
    with f.open("a") as fh:
        fh.write("geoid_undulation: 48.0\n")
    with pytest.raises(TrackFileError, match=r"'geoid_undulation'.*no orthometric height"):
        load_track(f)


def test_lon_lat_swapped_warns_with_the_point_as_lat_lon(tmp_path: Path):
    left, right = enu_line()
    # lat, lon written where lon, lat belong (rails listed swapped so that the mirrored
    # geometry is right-handed and loads: only the plausibility check can tell)
    ll, rr = to_crs(left, "EPSG:4979"), to_crs(right, "EPSG:4979")
    f = tmp_path / "swapped.yaml"
    write_track(f, left=rr[:, [1, 0, 2]], right=ll[:, [1, 0, 2]], crs="EPSG:4979")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the core warns through TrackModel.warnings only
        tr = load_track(f)
    assert len(tr.warnings) == 1, tr.warnings
    w = tr.warnings[0]
    assert str(f) in w and "swapped" in w and f"lat {LON0:.2f}" in w and "\n" not in w, w
    # the right way round: no warning
    g = tmp_path / "right.yaml"
    write_track(g, left=ll, right=rr, crs="EPSG:4979")
    assert load_track(g).warnings == ()


def test_a_point_far_from_the_crs_area_of_use_warns(tmp_path: Path):
    left, right = enu_line()
    f = tmp_path / "far.yaml"
    pts_l, pts_r = lv95(left, -49.5), lv95(right, -49.5)
    pts_l[:, 0] -= 2.0e6  # easting off by 2000 km (a leading digit lost): off Switzerland
    pts_r[:, 0] -= 2.0e6
    write_track(f, left=pts_l, right=pts_r, crs=SWISS)
    with f.open("a") as fh:
        fh.write("geoid_undulation: 49.5\n")
    tr = load_track(f)
    assert len(tr.warnings) == 1 and "outside the area of use" in tr.warnings[0], tr.warnings
    assert "lat " in tr.warnings[0] and "lon " in tr.warnings[0]


def test_unknown_keys_are_model_warnings_not_warnings_module_noise(tmp_path: Path):
    left, right = enu_line()
    f = tmp_path / "x.yaml"
    write_track(f, left=left, right=right)
    with f.open("a") as fh:
        fh.write("colour: red\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tr = load_track(f)
    assert tr.crs == "EPSG:4978"
    assert tr.warnings == (f"{f}: ignoring unknown keys colour",)
