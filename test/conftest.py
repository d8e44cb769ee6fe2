"""Test-suite isolation: loopback-only DDS and a ROS domain of this run's own."""

from __future__ import annotations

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
