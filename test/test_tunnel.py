"""The tunnel lines, the tunnel run generator and the gyro model, against analytic truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rail_localization.alignment import Alignment, Arc, Clothoid, Straight
from rail_localization.imu import EARTH_RATE, GyroModel, ImuError, simulate_gyro, yaw_increments
from rail_localization.tunnel import (
    OPEN_AIR,
    TunnelConfig,
    TunnelError,
    curved_tunnel_elements,
    simulate_tunnel,
    tunnel_alignment,
)

R = 600.0
ARC_LINE = [
    Straight(80.0),
    Clothoid(40.0, 0.0, 1 / R),
    Arc(300.0, R, 0.06),
    Clothoid(40.0, 1 / R, 0.0),
    Straight(80.0),
]


def test_curved_tunnel_line_is_long_and_mixed():
    els = curved_tunnel_elements()
    assert sum(e.length for e in els) >= 3000.0
    radii = [abs(e.radius) for e in els if isinstance(e, Arc)]
    assert min(radii) == 300.0 and max(radii) == 2000.0
    assert any(isinstance(e, Clothoid) and e.k_start * e.k_end < 0 for e in els)  # an S-curve
    a = tunnel_alignment("straight")
    assert a.length == pytest.approx(2 * OPEN_AIR + sum(e.length for e in els))
    with pytest.raises(TunnelError, match="kind"):
        tunnel_alignment("wiggly")


@pytest.fixture(scope="module")
def arc_run():
    cfg = TunnelConfig(
        seed=3,
        rate=20.0,
        speed=2.0,
        slip_episodes=0,
        differential_sigma=0.0,
        start_distance=20.0,
        end_distance=500.0,
        survey_sigma=0.0,
        tunnel=(100.0, 400.0),
        gyro=GyroModel(arw=0.0, bias_sigma=0.0, bias_walk=0.0, earth_rate=False),
    )
    return simulate_tunnel(cfg, alignment=Alignment(ARC_LINE))


def test_wheel_distances_are_the_rail_arc_lengths(arc_run):
    r = arc_run
    a = r.alignment
    c = r.config
    # left: true travel / (1 + radius error), quantised
    tick = 2 * math.pi * c.wheel_radius / c.ticks_per_revolution
    expect_left = (r.s_true - r.s_true[0]) / (1 + c.radius_error)
    assert np.max(np.abs(r.left_distance - expect_left)) <= 2 * tick
    # right: the right rail's arc length over the arc, b·κ·ds longer (left turn: right outer)
    i0, i1 = np.searchsorted(r.s_true, [200.0, 400.0])
    right_true = (r.right_distance[i1] - r.right_distance[i0]) * (1 + c.right_radius_error)
    left_true = r.s_true[i1] - r.s_true[i0]
    cos_cant = math.sqrt(1 - (0.06 / a.gauge) ** 2)
    assert right_true - left_true == pytest.approx(a.gauge * cos_cant * left_true / R, rel=2e-3)
    # the model's rail-length ratio agrees with the truth
    rate = r.track.right_rate(300.0)
    assert rate - 1 == pytest.approx(a.gauge * cos_cant / R, rel=5e-3)


def test_gyro_integrates_to_the_heading_change(arc_run):
    r = arc_run
    yaw, _dt = yaw_increments(r.stamps, r.gyro)
    i0, i1 = np.searchsorted(r.s_true, [200.0, 400.0])
    turned = float(np.sum(yaw[i0 + 1 : i1 + 1]))
    # body yaw about the canted normal: Δheading × cos(cant angle)
    cos_cant = math.sqrt(1 - (0.06 / r.alignment.gauge) ** 2)
    assert turned == pytest.approx((r.s_true[i1] - r.s_true[i0]) / R * cos_cant, rel=2e-3)


def test_gnss_and_truth_on_the_model(arc_run):
    r = arc_run
    assert len(r.gnss_index) == 2 and r.speed[r.gnss_index].tolist() == [0.0, 0.0]
    assert np.all(np.abs(r.gnss_s - r.s_model[r.gnss_index]) < 5 * r.gnss_sigma)
    assert np.max(np.abs(r.s_model - r.s_true)) < 0.01  # error-free survey
    assert r.tunnel_model[0] == pytest.approx(100.0, abs=0.01)


def test_gyro_model_noise_and_bias():
    rng = np.random.default_rng(5)
    t = np.arange(0, 3600.0, 0.01)
    m = GyroModel(bias_walk=0.0)
    w, bias = simulate_gyro(t, np.zeros_like(t), m, rng, latitude_deg=45.0)
    # constant bias (turn-on + Earth rate), white noise of arw/√dt
    assert np.ptp(bias) == 0.0
    assert abs(bias[0] - EARTH_RATE * math.sin(math.radians(45.0))) < 5 * m.bias_sigma
    assert np.std(w - bias) == pytest.approx(m.arw / math.sqrt(0.01), rel=0.02)
    with pytest.raises(ImuError, match="arw"):
        simulate_gyro(t, t, GyroModel(arw=-1.0), rng)


def test_bad_config_is_one_clear_error():
    with pytest.raises(TunnelError, match="speed"):
        simulate_tunnel(TunnelConfig(speed=0.0), alignment=Alignment(ARC_LINE))
    with pytest.raises(TunnelError, match="end_distance"):
        simulate_tunnel(TunnelConfig(end_distance=5000.0), alignment=Alignment(ARC_LINE))
