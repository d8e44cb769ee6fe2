"""compare-survey: known deviations put on the design's rails come back, in mm."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rail_localization.design import load_design
from rail_localization.design.compare import compare
from rail_localization.geodesy import geodetic_up
from rail_localization.track import write_track

CONFIG = Path(__file__).resolve().parents[1] / "config"


@pytest.fixture(scope="module")
def track():  # type: ignore[no-untyped-def]
    return load_design(CONFIG / "design_line.xml", geoid_undulation=55.0)


def _frame(track, u):  # type: ignore[no-untyped-def]
    d = track.design
    left, right = d.rails_ecef(u)
    _, t, n, z = d.frame_ecef(u)
    return left, right, t, n, z


def test_known_offsets_are_recovered(track) -> None:  # type: ignore[no-untyped-def]
    u = np.linspace(5.0, track.design.length - 5.0, 120)
    left, right, t, n, z = _frame(track, u)
    rng = np.random.default_rng(7)
    dev = rng.uniform(-0.02, 0.02, (2, len(u), 3))  # along, cross, vertical (m)
    dev[:, :, 0] -= dev[:, :, 0].mean(axis=0)  # a pair's common along shift is unobservable
    sl = left + dev[0, :, :1] * t + dev[0, :, 1:2] * n + dev[0, :, 2:] * z
    sr = right + dev[1, :, :1] * t + dev[1, :, 1:2] * n + dev[1, :, 2:] * z
    out = compare(track, sl, sr)
    for k, d in enumerate(out):
        got = np.column_stack([d.along, d.cross, d.vertical])
        np.testing.assert_allclose(got, dev[k], atol=2e-5)
    # stations increase with the design's and include the equation jump
    st = out[0].station
    assert st[0] == pytest.approx(10000.0 + 5.0, abs=0.05)
    assert st[-1] > 13000.0


def test_unpaired_survey_uses_closest_points(track) -> None:  # type: ignore[no-untyped-def]
    u = np.linspace(5.0, 500.0, 40)
    left, right, _t, n, z = _frame(track, u)
    sl = left + 0.004 * n - 0.003 * z
    out = compare(track, sl, right[::2] + 0.002 * z[::2])
    np.testing.assert_allclose(out[0].cross, 0.004, atol=2e-5)
    np.testing.assert_allclose(out[0].vertical, -0.003, atol=2e-5)
    np.testing.assert_allclose(out[0].along, 0.0, atol=2e-5)
    np.testing.assert_allclose(out[1].vertical, 0.002, atol=2e-5)


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "rail_localization.nodes.compare_survey", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.mark.slow
def test_cli_writes_csv_plot_summary(track, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    u = np.linspace(5.0, 800.0, 30)
    left, right, _, n, z = _frame(track, u)
    survey = tmp_path / "survey.yaml"
    write_track(survey, left=left + 0.005 * n, right=right - 0.002 * z)
    r = _cli(str(CONFIG / "design_line_track.yaml"), str(survey), "--output", str(tmp_path / "o"))
    assert r.returncode == 0, r.stderr
    rows = list(csv.DictReader((tmp_path / "o" / "deviations.csv").open()))
    assert len(rows) == 60
    left_rows = [row for row in rows if row["rail"] == "left"]
    assert all(abs(float(row["cross_mm"]) - 5.0) < 0.1 for row in left_rows)
    summ = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summ["right"]["vertical_rms_mm"] == pytest.approx(2.0, abs=0.1)
    assert (tmp_path / "o" / "deviations.png").stat().st_size > 10_000
    again = _cli(
        str(CONFIG / "design_line_track.yaml"), str(survey), "--output", str(tmp_path / "o")
    )
    assert again.returncode == 2 and "exists" in again.stderr
    assert len(again.stderr.strip().splitlines()) == 1


def _cli_all(*commands: list[str]) -> list[subprocess.CompletedProcess[str]]:
    """Independent runs started at once (the second core works while one imports)."""
    procs = [
        subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for cmd in commands
    ]
    try:
        outs = [p.communicate(timeout=120) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    return [
        subprocess.CompletedProcess(p.args, p.returncode, out, err)
        for p, (out, err) in zip(procs, outs, strict=True)
    ]


@pytest.mark.slow
def test_cli_help_and_errors(tmp_path: Path) -> None:
    exe = [sys.executable, "-m", "rail_localization.nodes.compare_survey"]
    probe = (
        "import sys\nfrom rail_localization.nodes import compare_survey\n"
        "try:\n    compare_survey.main(['--help'])\nexcept SystemExit:\n    pass\n"
        "print('ROS', 'rclpy' in sys.modules)"
    )
    xml, none = str(CONFIG / "design_line.xml"), str(tmp_path / "none.yaml")
    helped, probed, no_geoid, missing = _cli_all(
        [*exe, "--help"],
        [sys.executable, "-c", probe],
        [*exe, xml, none],
        [*exe, xml, none, "--geoid-undulation", "55"],
    )
    assert helped.returncode == 0 and "TRACK_DESIGN" in helped.stdout
    assert "ROS False" in probed.stdout
    r = no_geoid
    assert r.returncode == 2 and "geoid_undulation" in r.stderr  # heights never guessed
    assert len(r.stderr.strip().splitlines()) == 1
    r = missing
    assert r.returncode == 2 and "not found" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_geodetic_up_frame_is_orthonormal(track) -> None:  # type: ignore[no-untyped-def]
    _, _, t, n, z = _frame(track, np.linspace(0.0, 100.0, 5))
    np.testing.assert_allclose(z, geodetic_up(track.design.centreline_ecef(np.linspace(0, 100, 5))))
    np.testing.assert_allclose(np.einsum("ij,ij->i", t, n), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.einsum("ij,ij->i", t, z), 0.0, atol=1e-12)
