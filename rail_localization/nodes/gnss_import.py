"""`gnss-import CSV --output BAG`: convert a GNSS CSV log to a rosbag2 (MCAP) with /fix.

No ROS runtime is needed (the bag is written with rosbags). The mapping is the contract's
(../shared/INTERFACE.md "GNSS logs from CSV"); see rail_localization.gnss_import.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import NoReturn

from rail_localization.errors import RailLocalizationError
from rail_localization.gnss_import import read_gnss_csv, write_fix_bag


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="gnss-import",
        description=(
            "Convert a GNSS CSV log (columns timestamp (UTC), latitude, longitude,"
            " position_type, solution_status) to a rosbag2 (MCAP) with /fix"
            " (sensor_msgs/NavSatFix, frame gnss, altitude 0, approximated covariance with"
            " sigma_h by position_type). An existing output is never overwritten."
        ),
    )
    p.add_argument("csv", metavar="CSV", help="the GNSS log (CSV with a header line)")
    p.add_argument("--output", metavar="BAG", required=True, help="rosbag2 directory to create")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Console script entry point."""
    raw = list(sys.argv[1:] if argv is None else argv)
    if "--ros-args" in raw:  # tolerate `ros2 run ... --ros-args ...`: nothing to read there
        raw = raw[: raw.index("--ros-args")]
    args = _parser().parse_args(raw)
    try:
        log = read_gnss_csv(args.csv)
        n = write_fix_bag(log, args.output)
    except (RailLocalizationError, OSError) as exc:
        print(f"gnss-import: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    print(f"gnss-import: wrote {n} /fix messages to {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
