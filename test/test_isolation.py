"""Test-run isolation: loopback-only discovery and a ROS domain per concurrent run."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap


def test_suite_runs_on_loopback_with_own_domain() -> None:
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert 1 <= int(os.environ["ROS_DOMAIN_ID"]) <= 100


def test_concurrent_run_gets_another_domain() -> None:
    """A second run started while this one holds its domain claims a different one."""
    code = textwrap.dedent(
        """
        import os
        from rail_localization.isolation import claim_ros_domain
        print(claim_ros_domain(), os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"])
        """
    )
    env = {k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"}
    out = subprocess.run(
        [sys.executable, "-c", code],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    ).stdout.split()
    assert out[1] == "LOCALHOST"
    assert int(out[0]) != int(os.environ["ROS_DOMAIN_ID"])


def test_domain_is_released_when_a_run_ends() -> None:
    import fcntl

    from rail_localization.isolation import _LOCK_DIR

    code = "from rail_localization.isolation import claim_ros_domain; print(claim_ros_domain())"
    env = {k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"}
    domain = int(
        subprocess.run(
            [sys.executable, "-c", code],
            env=env,
            capture_output=True,
            text=True,
            check=True,
            timeout=60,
        ).stdout
    )
    with open(_LOCK_DIR / f"{domain}.lock", "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)  # raises if still held
        fcntl.flock(handle, fcntl.LOCK_UN)
