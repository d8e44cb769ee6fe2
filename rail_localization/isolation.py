"""Keep DDS traffic on loopback and give each run a ROS domain of its own.

No ROS import: this runs before rclpy is loaded (test conftest, demo, bench).
"""

from __future__ import annotations

import atexit
import fcntl
import os
import tempfile
from pathlib import Path
from typing import IO

_held: list[IO[str]] = []
_LOCK_DIR = Path(tempfile.gettempdir()) / "rail_localization_ros_domains"


def claim_ros_domain(*, first: int = 1, last: int = 100) -> int:
    """Set ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a free ``ROS_DOMAIN_ID``.

    A domain is claimed by holding an exclusive lock file for the life of the
    process, so two concurrent runs on one machine never share a domain.
    Children inherit the environment and therefore the domain.
    Returns the domain id.
    """
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.pop("ROS_STATIC_PEERS", None)
    _LOCK_DIR.mkdir(parents=True, exist_ok=True)
    span = last - first + 1
    start = os.getpid() % span
    for k in range(span):
        domain = first + (start + k) % span
        handle = open(_LOCK_DIR / f"{domain}.lock", "w")  # noqa: SIM115 - held for the process life
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _held.append(handle)
        atexit.register(handle.close)
        os.environ["ROS_DOMAIN_ID"] = str(domain)
        return domain
    raise RuntimeError(f"no free ROS domain id in {first}..{last}")
