"""Test-suite isolation: loopback-only DDS and a ROS domain of this run's own."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from rail_localization.isolation import claim_ros_domain

# Before any test imports rclpy: every node and every subprocess of this run
# (they inherit the environment) uses this domain, on loopback only.
ROS_DOMAIN_ID = claim_ros_domain()

# `offline.process_bag` draws its plots in forked children (`background.Background`), which
# import matplotlib unless their parent has it already: imported once here, the many
# in-process postprocess jobs of the suite (the replay fuzz test alone runs a dozen) skip
# that import in every child. The same code runs and draws the same plots.
import rail_localization.plan_view  # noqa: E402
import rail_localization.plots  # noqa: E402, F401


def pytest_report_header() -> str:
    import os

    return (
        f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']} "
        f"ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']}"
    )


# ---------------------------------------------------------------- ROS fixtures


@pytest.fixture(scope="module")
def context() -> Iterator[Any]:
    """An initialised rclpy Context of the test module, shut down after it."""
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


@pytest.fixture(scope="module")
def track_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The localizer tests' helix track file (`localizer_harness.write_helix_track`)."""
    from localizer_harness import write_helix_track

    return write_helix_track(tmp_path_factory.mktemp("track") / "helix_track.yaml")


@pytest.fixture
def make(context: Any, track_file: Path) -> Iterator[Callable[..., Any]]:
    """A factory of `localizer_harness.Harness` on the helix track with ``BASE`` and the
    parameters given; every harness made is closed after the test."""
    from localizer_harness import BASE, Harness

    made: list[Harness] = []

    def factory(**params: Any) -> Harness:
        h = Harness(context, {"track_file": str(track_file), **BASE, **params})
        made.append(h)
        return h

    yield factory
    for h in made:
        h.close()
