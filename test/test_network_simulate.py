"""Simulated network (double track, crossover, siding, junction): the matcher recovers every
switch way from GNSS, through jumps and a tunnel of drifting inertial-only fixes."""

from __future__ import annotations

import pytest

from rail_localization.network import network_from_geojson, score_path
from rail_localization.network.matching import Lattice, MatchConfig, match_gnss
from rail_localization.network.simulate import demo_network_geojson, simulate_gnss

ROUTES = {
    "straight": [("up_1", 1), ("up_2", 1), ("up_3", 1), ("up_4", 1), ("up_5", 1)],
    "crossover": [("up_1", 1), ("crossover", 1), ("down_2", 1)],
    "siding_branch": [("up_1", 1), ("up_2", 1), ("siding", 1), ("up_4", 1), ("branch", 1)],
    "westbound": [("branch", -1), ("up_4", -1), ("siding", -1), ("up_2", -1), ("up_1", -1)],
}


@pytest.fixture(scope="module")
def setup():  # type: ignore[no-untyped-def]
    net = network_from_geojson(demo_network_geojson(), "demo")
    return net, Lattice(net, MatchConfig())


def test_layout_switches_do_not_join_their_legs(setup) -> None:  # type: ignore[no-untyped-def]
    net, _ = setup
    up2, xo = net.index("up_2"), net.index("crossover")
    # leaving up_2 backwards leads only to up_1, never into the crossover (other leg)
    assert [net.ids[k] for k, _ in net.successors(up2, "first")] == ["up_1"]
    assert net.route(up2, xo) is None


@pytest.mark.parametrize("name", sorted(ROUTES))
@pytest.mark.parametrize("jumps, tunnel", [(0.0, None), (0.05, (300.0, 700.0))])
def test_every_switch_way_found(setup, name: str, jumps: float, tunnel) -> None:  # type: ignore[no-untyped-def]
    net, lattice = setup
    run = simulate_gnss(
        net, ROUTES[name], sigma_m=0.7, jump_fraction=jumps, tunnel=tunnel, seed=len(name)
    )
    res = match_gnss(
        net, run.stamp_ns, run.latitude, run.longitude, run.sigma_h, run.status, lattice=lattice
    )
    score = score_path(res["smoothed"].track_path(), run.truth_path())
    assert score.found == [t for t, _ in ROUTES[name]]
    assert score.sequence_equal and score.wrong_fraction < 0.03
