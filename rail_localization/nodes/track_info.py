"""`track-info`: describe a track file and give the track distance of positions on it.

No ROS runtime is needed. Prints the track's CRS, length, first point, landmarks and
stationing, and for every ``--lla LAT LON H`` / ``--ecef X Y Z`` the track distance `s` of the
closest left-rail point with the offsets from it: what `initial_track_distance` needs.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import NoReturn

import numpy as np

from rail_localization import geodesy
from rail_localization.errors import RailLocalizationError
from rail_localization.track import TrackModel, load_track

USAGE_EPILOG = """\
examples:
  track-info config/demo_line_track.yaml
  track-info my_line_track.yaml --lla 47.3769 8.5417 455.2
  track-info my_line_track.yaml --ecef 4755529.09 -720140.74 4175010.34
heights are ellipsoidal (WGS84), as on a GNSS receiver's 'ellipsoid height' output.
"""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(2, f"track-info: error: {message}\n")


def parser() -> argparse.ArgumentParser:
    """The command-line parser of `track-info`."""
    p = _Parser(
        prog="track-info",
        description="Describe a track file; print the track distance s of given positions.",
        epilog=USAGE_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("track_file", help="track file (YAML, or a design alignment / network file)")
    p.add_argument(
        "--lla",
        nargs=3,
        type=float,
        action="append",
        default=[],
        metavar=("LAT", "LON", "H"),
        help="a WGS84 position: latitude, longitude (deg), ellipsoidal height (m); repeatable",
    )
    p.add_argument(
        "--ecef",
        nargs=3,
        type=float,
        action="append",
        default=[],
        metavar=("X", "Y", "Z"),
        help="an ECEF (EPSG:4978) position in m; repeatable",
    )
    return p


def describe(track: TrackModel) -> list[str]:
    """Lines that describe a track model: source, CRS, length, first point, landmarks."""
    lat, lon, h = geodesy.ecef_to_lla(track.position(0.0))
    lines = [
        f"track file: {track.source}",
        f"crs: {getattr(track, 'crs', 'EPSG:4978')}",
        f"length: {track.length:.3f} m (left rail)",
        f"first point: lat {lat:.7f}, lon {lon:.7f}, h {h:.3f} m (WGS84 ellipsoidal)",
        f"landmarks: {len(track.landmarks)}",
    ]
    stationing = getattr(track, "stationing", None)
    if stationing is not None:
        st = np.asarray(stationing.station(np.array([0.0, track.length])), dtype=float)
        lines.append(f"stationing: {st[0]:.3f} m to {st[1]:.3f} m")
    lines.extend(f"warning: {w}" for w in getattr(track, "warnings", ()))
    return lines


def locate(track: TrackModel, ecef: np.ndarray, labels: Sequence[str]) -> list[str]:
    """One line per ECEF point (N, 3): s of the closest left-rail point and the offsets."""
    proj = track.project_full(ecef)
    out = []
    for i in range(len(ecef)):
        line = (
            f"{labels[i]}: s = {float(proj.s[i]):.3f} m  (distance {float(proj.distance[i]):.3f} m,"
            f" lateral {float(proj.lateral[i]):+.3f} m, vertical {float(proj.vertical[i]):+.3f} m)"
        )
        stationing = getattr(track, "stationing", None)
        if stationing is not None:
            line += f"  station {float(stationing.station(float(proj.s[i]))):.3f} m"
        out.append(line)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `track-info` console script; returns the exit status."""
    args = parser().parse_args(sys.argv[1:] if argv is None else list(argv))
    try:
        track = load_track(args.track_file)
        print("\n".join(describe(track)))
        points = [geodesy.lla_to_ecef(*p) for p in args.lla] + [np.asarray(p) for p in args.ecef]
        labels = [f"lla {a:.7f} {b:.7f} {c:.3f}" for a, b, c in args.lla]
        labels += [f"ecef {a:.3f} {b:.3f} {c:.3f}" for a, b, c in args.ecef]
        if points:
            ecef = np.asarray(points, dtype=float).reshape(-1, 3)
            print("\n".join(locate(track, ecef, labels)))
    except RailLocalizationError as exc:
        print(f"track-info: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
