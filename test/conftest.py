"""Test-suite isolation: loopback-only DDS and a ROS domain of this run's own."""

from __future__ import annotations

from rail_localization.isolation import claim_ros_domain

# Before any test imports rclpy: every node and every subprocess of this run
# (they inherit the environment) uses this domain, on loopback only.
ROS_DOMAIN_ID = claim_ros_domain()


def pytest_report_header() -> str:
    import os

    return (
        f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']} "
        f"ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']}"
    )
