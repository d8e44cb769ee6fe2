"""The simulator on a design alignment, and the survey trolley's error model."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from rail_localization.design import load_design, load_design_alignment
from rail_localization.design.truth import DesignTruth
from rail_localization.simulation import SimulationConfig, SimulationError, simulate
from rail_localization.track import Landmark, load_track

CONFIG = Path(__file__).resolve().parents[1] / "config"
DESIGN = CONFIG / "design_line.xml"
N = 55.0


@pytest.fixture(scope="module")
def truth() -> DesignTruth:
    return DesignTruth(load_design_alignment(DESIGN, geoid_undulation=N))


def test_design_truth_matches_design(truth: DesignTruth) -> None:
    d = truth.design
    u = np.random.default_rng(3).uniform(0.0, d.length, 2000)
    for a, b in zip(d.rails_ecef(u), truth.rails_ecef(u), strict=True):
        assert np.max(np.linalg.norm(a - b, axis=1)) < 1e-5
    fine = np.linspace(0.0, d.length, 400001)
    left = d.rails_ecef(fine)[0]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(left, axis=0), axis=1))])
    np.testing.assert_allclose(truth.s_left(u), np.interp(u, fine, arc), atol=1e-5)
    s = np.linspace(0.0, truth.left_length, 300)
    np.testing.assert_allclose(truth.s_left(truth.u_of_s_left(s)), s, atol=1e-8)


@pytest.mark.slow
def test_trolley_survey_error_model() -> None:
    c = SimulationConfig(survey_model="trolley", survey_spacing=1.0, line_length=600.0)
    run = simulate(c)
    a = run.alignment
    lt, rt = a.rails_ecef(a.u_of_s_left(run.survey.left_s_true))
    el, er = run.survey.left - lt, run.survey.right - rt
    common, diff = 0.5 * (el + er), el - er
    # common: σc² + σr²/2 per axis; rail-to-rail: 2 σr² per axis
    assert np.std(common) == pytest.approx(np.hypot(0.015, 0.001 / np.sqrt(2)), rel=0.06)
    assert np.std(diff) == pytest.approx(0.001 * np.sqrt(2), rel=0.06)
    ind = simulate(SimulationConfig(survey_spacing=1.0, line_length=600.0))
    lt, rt = ind.alignment.rails_ecef(ind.alignment.u_of_s_left(ind.survey.left_s_true))
    d_ind = (ind.survey.left - lt) - (ind.survey.right - rt)
    assert np.std(d_ind) == pytest.approx(0.02 * np.sqrt(2), rel=0.06)  # independent model
    with pytest.raises(SimulationError, match="survey_model"):
        simulate(SimulationConfig(survey_model="gps"))


def test_simulated_run_lies_on_the_design(truth: DesignTruth) -> None:
    c = SimulationConfig(
        line_length=truth.left_length,
        start_distance=1500.0,
        forward_distance=40.0,
        stop_duration=1.0,
        initial_wait=2.0,
        final_wait=1.0,
        survey_model="trolley",
    )
    run = simulate(c, alignment=truth)
    model = load_design(DESIGN, geoid_undulation=N)
    pr = model.left.closest(run.truth.positions)
    assert np.max(np.asarray(pr.distance)) < 1e-4  # the front-left wheel on the left rail
    # the truth's s is the design's left-rail arc length (the model's s)
    np.testing.assert_allclose(np.asarray(pr.s), run.truth.s, atol=1e-3)
    fr = model.right.closest(run.truth.front_right)
    assert np.max(np.asarray(fr.distance)) < 1e-4


@pytest.mark.slow
def test_simulate_cli_on_design(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "rail_localization.nodes.simulate",
            "--output",
            str(bag),
            "--design",
            str(DESIGN),
            "--geoid-undulation",
            str(N),
            "--survey-model",
            "trolley",
            "--start-distance",
            "200",
            "--forward-distance",
            "30",
            "--stop",
            "1",
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    doc = yaml.safe_load((tmp_path / "bag_design_track.yaml").read_text())
    assert doc["alignment"]["geoid_undulation"] == N
    assert Path(doc["alignment"]["file"]) == DESIGN.resolve()
    assert len(doc["landmarks"]) == 5
    survey = load_track(tmp_path / "bag_track.yaml")
    assert survey.length == pytest.approx(3150.0, abs=1.0)  # survey points every 30 m
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "rail_localization.nodes.simulate",
            "--output",
            str(tmp_path / "b2"),
            "--design",
            str(DESIGN),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 2 and "geoid_undulation" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_postprocess_on_the_design_reaches_millimetres(tmp_path: Path, truth: DesignTruth) -> None:
    """Done-when check: a bag simulated on the design line, post-processed with the design as
    the track (through the Python API: replay.process_bag with the design model)."""
    from rail_localization import replay
    from rail_localization.nodes.simulate import write_bag, write_track_file
    from rail_localization.params import settings_from_values

    c = SimulationConfig(
        survey_model="trolley",
        line_length=truth.left_length,
        start_distance=100.0,
        forward_distance=300.0,
    )
    run = simulate(c, alignment=truth)
    write_bag(run, tmp_path / "bag")
    survey_path = write_track_file(run, tmp_path / "survey.yaml")
    sv = run.survey
    lms = [Landmark(id=i, position=p) for i, p in zip(sv.landmark_ids, sv.landmarks, strict=True)]
    design = load_design(DESIGN, geoid_undulation=N, landmarks=lms)
    settings = settings_from_values(
        dict(
            track_file=str(survey_path),
            wheel_radius=c.wheel_radius,
            ticks_per_revolution=c.ticks_per_revolution,
            wheelbase=c.wheelbase,
            initial_track_distance=float(design.project(run.truth.positions[0])),
        )
    )
    rep = replay.process_bag(tmp_path / "bag", tmp_path / "out", settings, track=design)
    assert rep.summary is not None
    floor = rep.summary["model_floor_rms_m"]
    best = min(m["position_rms_m"] for m in rep.summary["methods"].values())
    survey_model = load_track(survey_path)
    survey_floor = replay.model_floor_rms(
        (run.truth.stamps, run.truth.positions, run.truth.quaternions),
        survey_model,
        settings.pipeline,
    )
    print(
        f"design floor {floor * 1e3:.4f} mm, best {best * 1e3:.2f} mm; "
        f"survey-point floor {survey_floor * 1e3:.2f} mm"
    )
    assert floor <= 0.002
    assert survey_floor > 0.005  # the trolley survey's spline is a cm-level floor
    assert best < survey_floor  # the design beats what the survey-point line can reach at all
    assert (tmp_path / "out" / "bag" / "trajectory.csv").is_file()
