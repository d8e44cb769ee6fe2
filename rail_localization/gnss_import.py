"""GNSS logs from CSV (../shared/INTERFACE.md "GNSS logs from CSV"): read, map, write /fix.

Columns used: ``timestamp`` (ISO 8601, UTC when no offset is given), ``latitude``,
``longitude`` (WGS84 degrees), ``position_type``, ``solution_status``. Each row becomes a
sensor_msgs/NavSatFix: stamp = the timestamp as integer ns since the Unix epoch, frame
``gnss``, altitude 0, ``position_covariance_type`` 1 (approximated), diagonal covariance
(σ_h², σ_h², 1e6) m² with σ_h from ``position_type`` (SIGMA_H), and status from it too;
rows whose ``solution_status`` is not ``SOL_COMPUTED`` get status −1 (NO_FIX).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from rail_localization.errors import RailLocalizationError

COLUMNS = ("timestamp", "latitude", "longitude", "position_type", "solution_status")
FRAME_ID = "gnss"
FIX_TOPIC = "/fix"
NAVSATFIX = "sensor_msgs/msg/NavSatFix"
VERTICAL_VARIANCE = 1e6  # m², altitude unknown
COVARIANCE_TYPE_APPROXIMATED = 1  # sensor_msgs/NavSatFix constant
SERVICE_GPS = 1  # sensor_msgs/NavSatStatus constant
# position_type → (NavSatStatus.status, σ_h in m); anything else: PROPAGATED's row
SIGMA_H: dict[str, tuple[int, float]] = {
    **{k: (2, 0.5) for k in ("NARROW_INT", "NARROW_INT3", "L1_INT", "WIDE_INT")},
    **{k: (1, 2.0) for k in ("NARROW_FLOAT", "L1_FLOAT", "IONOFREE_FLOAT", "PSRDIFF", "WAAS")},
    "SINGLE": (0, 5.0),
    "PROPAGATED": (0, 10.0),
}
DEFAULT_STATUS_SIGMA = (0, 10.0)


class GnssCsvError(RailLocalizationError):
    """A GNSS CSV log is missing or malformed; the message names file, row and column."""


@dataclass(frozen=True)
class GnssLog:
    """A GNSS log as arrays: stamps (ns, UTC), lat/lon (deg), σ_h (m), NavSatStatus status,
    and the CSV's position_type per row."""

    source: str
    stamp_ns: NDArray[np.int64]
    latitude: NDArray[np.float64]
    longitude: NDArray[np.float64]
    sigma_h: NDArray[np.float64]
    status: NDArray[np.int8]
    position_type: list[str]

    def __len__(self) -> int:
        return len(self.stamp_ns)

    @property
    def rtk_fixed(self) -> NDArray[np.bool_]:
        """Rows with an RTK fixed-ambiguity solution (position_type NARROW_INT*)."""
        return np.array([p.startswith("NARROW_INT") for p in self.position_type], dtype=bool)


_EPOCH = datetime(1970, 1, 1, tzinfo=timezone.utc)


def parse_stamp_ns(text: str) -> int:
    """ISO 8601 timestamp (UTC when no offset is given) → integer ns since the Unix epoch."""
    dt = datetime.fromisoformat(text.strip().replace("Z", "+00:00"))
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=timezone.utc)
    delta = dt - _EPOCH
    return (delta.days * 86400 + delta.seconds) * 1_000_000_000 + delta.microseconds * 1000


def read_gnss_csv(path: str | Path) -> GnssLog:
    """Read a GNSS CSV log; GnssCsvError names file, row (1 = the header line) and column."""
    src = str(path)
    try:
        f = Path(path).open(newline="", encoding="utf-8")  # noqa: SIM115 (closed below)
    except FileNotFoundError as exc:
        raise GnssCsvError(f"{src}: file not found (expected a GNSS CSV log)") from exc
    except OSError as exc:
        raise GnssCsvError(f"{src}: cannot read ({exc})") from exc
    stamps: list[int] = []
    lat: list[float] = []
    lon: list[float] = []
    sig: list[float] = []
    sts: list[int] = []
    ptype: list[str] = []
    with f:
        try:
            reader = csv.DictReader(f)
            header = reader.fieldnames or []
            missing = [c for c in COLUMNS if c not in header]
            if missing:
                raise GnssCsvError(
                    f"{src}: row 1: missing column(s) {', '.join(missing)}"
                    f" (expected {', '.join(COLUMNS)})"
                )
            for row_no, row in enumerate(reader, start=2):
                values = {}
                for col in COLUMNS:
                    v = row.get(col)
                    if v is None or v.strip() == "":
                        raise GnssCsvError(f"{src}: row {row_no}, column {col}: empty value")
                    values[col] = v.strip()
                try:
                    t = parse_stamp_ns(values["timestamp"])
                except ValueError:
                    raise GnssCsvError(
                        f"{src}: row {row_no}, column timestamp: expected an ISO 8601 time,"
                        f" got {values['timestamp']!r}"
                    ) from None
                coords = []
                for col, limit in (("latitude", 90.0), ("longitude", 180.0)):
                    try:
                        x = float(values[col])
                    except ValueError:
                        x = math.nan
                    if not (math.isfinite(x) and abs(x) <= limit):
                        raise GnssCsvError(
                            f"{src}: row {row_no}, column {col}: expected degrees within"
                            f" ±{limit:g}, got {values[col]!r}"
                        )
                    coords.append(x)
                if stamps and t <= stamps[-1]:
                    raise GnssCsvError(
                        f"{src}: row {row_no}, column timestamp: {values['timestamp']} is not"
                        " after the previous row's (expected increasing times)"
                    )
                status, sigma = SIGMA_H.get(values["position_type"], DEFAULT_STATUS_SIGMA)
                if values["solution_status"] != "SOL_COMPUTED":
                    status = -1
                stamps.append(t)
                lat.append(coords[0])
                lon.append(coords[1])
                sig.append(sigma)
                sts.append(status)
                ptype.append(values["position_type"])
        except csv.Error as exc:
            raise GnssCsvError(f"{src}: row {reader.line_num}: malformed CSV ({exc})") from exc
        except UnicodeDecodeError as exc:
            raise GnssCsvError(f"{src}: not UTF-8 text ({exc})") from exc
    if not stamps:
        raise GnssCsvError(f"{src}: no data rows (expected a header line and >= 1 row)")
    return GnssLog(
        src,
        np.array(stamps, dtype=np.int64),
        np.array(lat),
        np.array(lon),
        np.array(sig),
        np.array(sts, dtype=np.int8),
        ptype,
    )


def write_fix_bag(log: GnssLog, output: str | Path, *, overwrite: bool = False) -> int:
    """Write ``log`` as /fix (sensor_msgs/NavSatFix) into a new rosbag2 (MCAP) at ``output``;
    the receive time of every message is its stamp. Returns the message count."""
    from rail_localization.bag_io import TYPESTORE, BagWriter, time_from_ns

    types = TYPESTORE.types
    NavSatFix = types["sensor_msgs/msg/NavSatFix"]
    NavSatStatus = types["sensor_msgs/msg/NavSatStatus"]
    Header = types["std_msgs/msg/Header"]
    with BagWriter(output, storage="mcap", version=9, overwrite=overwrite) as bag:
        bag.add_topic(FIX_TOPIC, NAVSATFIX)
        for i in range(len(log)):
            t = int(log.stamp_ns[i])
            var = float(log.sigma_h[i]) ** 2
            msg = NavSatFix(
                header=Header(stamp=time_from_ns(t), frame_id=FRAME_ID),
                status=NavSatStatus(status=int(log.status[i]), service=SERVICE_GPS),
                latitude=float(log.latitude[i]),
                longitude=float(log.longitude[i]),
                altitude=0.0,
                position_covariance=np.array(
                    [var, 0, 0, 0, var, 0, 0, 0, VERTICAL_VARIANCE], dtype=np.float64
                ),
                position_covariance_type=COVARIANCE_TYPE_APPROXIMATED,
            )
            bag.write(FIX_TOPIC, t, msg)
    return len(log)
