"""A calibration run on the same line: same survey, own noise, the main run's targets."""

from __future__ import annotations

import numpy as np
import pytest

from rail_localization.simulation import SimulationConfig, SimulationError, simulate


def test_run_seed_keeps_the_survey_and_changes_the_run() -> None:
    main = simulate(SimulationConfig(seed=11, forward_distance=60.0, landmark_span=(20.0, 240.0)))
    cal = simulate(
        SimulationConfig(seed=11, run_seed=12, forward_distance=40.0, landmark_span=(20.0, 240.0))
    )
    np.testing.assert_array_equal(main.survey.left, cal.survey.left)
    np.testing.assert_array_equal(main.survey.right, cal.survey.right)
    np.testing.assert_array_equal(main.survey.landmarks, cal.survey.landmarks)
    assert cal.truth.s.max() < main.truth.s.max()  # a different, shorter run
    n = 1000  # the first 10 s: same motion, other encoder noise and slip draws
    assert not np.array_equal(
        main.encoders.left_slip[:n] + main.encoders.left_angle[:n],
        cal.encoders.left_slip[:n] + cal.encoders.left_angle[:n],
    )


def test_landmark_span_places_targets_evenly_along_it() -> None:
    run = simulate(
        SimulationConfig(
            seed=3,
            forward_distance=40.0,
            landmarks=4,
            landmark_span=(20.0, 220.0),
            landmark_sigma=0.0,
        )
    )
    a = run.alignment
    s_true = a.s_left(a.closest_enu(a.ecef_to_enu(run.survey.landmarks_true), side="left")[0])
    np.testing.assert_allclose(s_true, [45.0, 95.0, 145.0, 195.0], atol=0.05)


def test_default_span_is_the_forward_run() -> None:
    run = simulate(
        SimulationConfig(seed=3, forward_distance=100.0, landmarks=2, landmark_sigma=0.0)
    )
    a = run.alignment
    s_true = a.s_left(a.closest_enu(a.ecef_to_enu(run.survey.landmarks_true), side="left")[0])
    np.testing.assert_allclose(s_true, [45.0, 95.0], atol=0.05)


def test_bad_span_is_refused() -> None:
    with pytest.raises(SimulationError, match="landmark_span"):
        simulate(SimulationConfig(landmark_span=(100.0, 50.0)))
