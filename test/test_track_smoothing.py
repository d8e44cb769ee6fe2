"""Noisy surveys (`survey_sigma`, issue 3): the smoothed model beats interpolation against truth."""

from __future__ import annotations

import numpy as np
import pytest
from analytic import Clothoid, Frame, Helix
from scipy.interpolate import make_smoothing_spline

from rail_localization import simulation as sim
from rail_localization.evaluation import Trajectory, model_floor
from rail_localization.geodesy import geodetic_up
from rail_localization.track import TrackModel, track_from_points
from rail_localization.track.survey_smoothing import _reinsch, _ubre_lams

FRAME = Frame()
GAUGE = 1.5


def rms(d: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.asarray(d) ** 2)))


def errors(tr: TrackModel, truth_l: np.ndarray, truth_r: np.ndarray) -> tuple[float, float]:
    """RMS distance of the true left rail from the model's, and RMS cross-level error (m)."""
    foot = tr.left.closest(truth_l).point
    right_pt = tr.right.closest(truth_r).point
    cl_model = np.einsum("ij,ij->i", right_pt - foot, geodetic_up(foot))
    cl_true = np.einsum("ij,ij->i", truth_r - truth_l, geodetic_up(truth_l))
    return rms(tr.left.closest(truth_l).distance), rms(cl_model - cl_true)


def helix_case(spacing: float, length: float = 600.0):
    c = Helix(radius=300.0, rise=2.0, length=length)
    cant = lambda s: 0.08 + 0.04 * np.sin(s / 100.0)  # noqa: E731  (not tied to curvature)
    return c, cant


def clothoid_case(spacing: float, length: float = 300.0):
    c = Clothoid(a=300.0, length=length)
    cant = lambda s: 0.12 * np.asarray(s) / length  # noqa: E731  (ramp with the curvature)
    return c, cant


def rails_of(c, cant, s):
    left = FRAME.to_ecef(c.position(s))
    right = FRAME.to_ecef(c.offset(s, -GAUGE, cant(s)))
    return left, right


@pytest.mark.parametrize(
    ("case", "spacing", "right_spacing", "sigma"),
    [
        (helix_case, 5.0, None, 0.01),
        (helix_case, 10.0, 7.0, 0.02),  # rails surveyed at different stations (unpaired)
        (clothoid_case, 10.0, None, 0.02),
        (clothoid_case, 30.0, None, 0.02),  # as sparse as the simulator's survey
    ],
)
def test_smoothed_model_is_closer_to_the_truth(case, spacing, right_spacing, sigma):
    c, cant = case(spacing)
    s_l = np.linspace(0.0, c.length, round(c.length / spacing) + 1)
    s_r = (
        s_l
        if right_spacing is None
        else np.linspace(0.0, c.length, round(c.length / right_spacing) + 1)
    )
    left, _ = rails_of(c, cant, s_l)
    _, right = rails_of(c, cant, s_r)
    sd = np.linspace(0.05 * c.length, 0.95 * c.length, 600)
    truth_l, truth_r = rails_of(c, cant, sd)
    pos_ratio, cl_ratio = [], []
    for seed in range(4):
        rng = np.random.default_rng(seed)
        nl = left + rng.normal(scale=sigma, size=left.shape)
        nr = right + rng.normal(scale=sigma, size=right.shape)
        p_int, c_int = errors(track_from_points(nl, nr), truth_l, truth_r)
        smooth = track_from_points(nl, nr, survey_sigma=sigma)
        assert smooth.survey_sigma == sigma
        p_sm, c_sm = errors(smooth, truth_l, truth_r)
        pos_ratio.append(p_sm / p_int)
        cl_ratio.append(c_sm / c_int)
    assert max(pos_ratio) < 1.0 and np.mean(pos_ratio) < 0.9, pos_ratio
    assert max(cl_ratio) < 0.8 and np.mean(cl_ratio) < 0.6, cl_ratio


@pytest.mark.slow
def test_long_line_takes_the_windowed_path_and_still_smooths():
    c, cant = helix_case(1.0, length=1200.0)  # 1201 stations > the dense limit
    s = np.linspace(0.0, c.length, 1201)
    left, right = rails_of(c, cant, s)
    sd = np.linspace(50.0, 1150.0, 800)
    truth_l, truth_r = rails_of(c, cant, sd)
    rng = np.random.default_rng(7)
    nl = left + rng.normal(scale=0.01, size=left.shape)
    nr = right + rng.normal(scale=0.01, size=right.shape)
    p_int, c_int = errors(track_from_points(nl, nr), truth_l, truth_r)
    p_sm, c_sm = errors(track_from_points(nl, nr, survey_sigma=0.01), truth_l, truth_r)
    assert p_sm < 0.6 * p_int and c_sm < 0.5 * c_int, (p_sm, p_int, c_sm, c_int)


def test_banded_fit_matches_scipy_smoothing_spline_and_the_dense_basis():
    rng = np.random.default_rng(3)
    x = np.cumsum(rng.uniform(0.5, 3.0, 40))
    y = np.column_stack([np.sin(x / 7.0), np.cos(x / 5.0)]) + rng.normal(0, 0.05, (40, 2))
    lam = 4.0
    ours = _reinsch(x, y, lam)
    ref = make_smoothing_spline(x, y, lam=lam)(x)
    np.testing.assert_allclose(ours, ref, atol=1e-9)
    lams, fit, edf = _ubre_lams(x, y, 0.05**2, shared=True)
    np.testing.assert_allclose(fit, _reinsch(x, y, float(lams[0])), atol=1e-9)
    assert 2.0 < edf[0] < 40.0


def test_known_noise_on_a_straight_line_is_smoothed_to_the_line():
    # pure noise around a line: the unbiased risk picks (nearly) the least-squares line
    rng = np.random.default_rng(11)
    x = np.linspace(0.0, 100.0, 60)
    truth = np.column_stack([0.3 * x, 2.0 - 0.01 * x])
    y = truth + rng.normal(0.0, 0.02, truth.shape)
    _, fit, edf = _ubre_lams(x, y, 0.02**2, shared=False)
    assert np.all(edf < 4.0)
    assert rms(fit - truth) < 0.5 * rms(y - truth)


@pytest.mark.slow
def test_model_floor_on_the_simulated_survey_improves():
    """The error a perfect localizer would still have (model_floor) on the default simulated
    survey (30 m stations, 2 cm noise): smaller with survey_sigma, in position and orientation."""
    rows = []
    for seed in (2013, 1, 2, 3):
        run = sim.simulate(sim.SimulationConfig(seed=seed))
        t = run.truth
        truth = Trajectory.from_arrays(t.stamps, t.positions, t.quaternions)
        st = {}
        for sig in (None, run.survey.sigma):
            tr = track_from_points(run.survey.left, run.survey.right, survey_sigma=sig)
            st[sig] = model_floor(tr, truth, wheelbase=1.0, base_link_offset=(0, 0, 0)).stats()
        rows.append(
            [
                st[k][m]
                for k in (None, run.survey.sigma)
                for m in ("position_rms_m", "orientation_max_deg")
            ]
        )
    p_int, o_int, p_sm, o_sm = np.array(rows).T
    assert np.mean(p_sm) < 0.9 * np.mean(p_int), rows
    assert np.mean(o_sm) < 0.6 * np.mean(o_int), rows
    assert np.all(p_sm < 1.1 * p_int) and np.all(o_sm < o_int), rows
