"""gnss-import: the contract's CSV → /fix mapping, bag round trip, one-line errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from rail_localization.gnss_import import GnssCsvError, parse_stamp_ns, read_gnss_csv, write_fix_bag

HEADER = "id,solution_status,position_type,latitude,longitude,timestamp\n"
ROWS = [
    "1,SOL_COMPUTED,NARROW_INT3,50.88,4.46,2022-01-14T09:12:49\n",
    "2,SOL_COMPUTED,NARROW_FLOAT,50.881,4.461,2022-01-14T09:12:49.400\n",
    "3,SOL_COMPUTED,SINGLE,50.882,4.462,2022-01-14T09:12:49.800\n",
    "4,SOL_COMPUTED,PROPAGATED,50.883,4.463,2022-01-14T09:12:50.200\n",
    "5,INSUFFICIENT_OBS,SINGLE,50.884,4.464,2022-01-14T09:12:50.600\n",
    "6,SOL_COMPUTED,SOMETHING_NEW,50.885,4.465,2022-01-14T09:12:51\n",
]


def _csv(tmp_path: Path, rows: list[str], header: str = HEADER) -> Path:
    p = tmp_path / "log.csv"
    p.write_text(header + "".join(rows))
    return p


def test_stamp_is_utc_integer_ns() -> None:
    assert parse_stamp_ns("1970-01-01T00:00:01.400") == 1_400_000_000
    assert parse_stamp_ns("2022-01-14T09:12:49") == 1642151569 * 1_000_000_000
    assert parse_stamp_ns("2022-01-14T10:12:49+01:00") == 1642151569 * 1_000_000_000


def test_mapping_table(tmp_path: Path) -> None:
    log = read_gnss_csv(_csv(tmp_path, ROWS))
    assert log.sigma_h.tolist() == [0.5, 2.0, 5.0, 10.0, 5.0, 10.0]
    assert log.status.tolist() == [2, 1, 0, 0, -1, 0]
    assert np.diff(log.stamp_ns).tolist() == [400_000_000] * 4 + [400_000_000]
    assert log.rtk_fixed.tolist() == [True, False, False, False, False, False]


def test_bag_round_trip(tmp_path: Path) -> None:
    log = read_gnss_csv(_csv(tmp_path, ROWS))
    bag = tmp_path / "out"
    assert write_fix_bag(log, bag) == len(ROWS)
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == "/fix"]
        assert len(conns) == 1 and conns[0].msgtype == "sensor_msgs/msg/NavSatFix"
        msgs = [(t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages(conns)]
    assert len(msgs) == len(ROWS)
    for i, (t, m) in enumerate(msgs):
        stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
        assert stamp == t == log.stamp_ns[i]
        assert m.header.frame_id == "gnss" and m.altitude == 0.0
        assert m.latitude == log.latitude[i] and m.longitude == log.longitude[i]
        assert m.position_covariance_type == 1
        s2 = log.sigma_h[i] ** 2
        np.testing.assert_array_equal(m.position_covariance, [s2, 0, 0, 0, s2, 0, 0, 0, 1e6])
        assert m.status.status == log.status[i]


@pytest.mark.parametrize(
    "rows, header, match",
    [
        (
            ROWS,
            "id,position_type,latitude,longitude,timestamp\n",
            r"row 1: missing column\(s\) solution_status",
        ),
        ([ROWS[0].replace("50.88", "abc")], HEADER, r"row 2, column latitude: expected degrees"),
        ([ROWS[0].replace("4.46", "200.0")], HEADER, r"row 2, column longitude"),
        ([ROWS[0].replace("2022-01-14T09:12:49", "yesterday")], HEADER, r"row 2, column timestamp"),
        ([ROWS[1], ROWS[0]], HEADER, r"row 3, column timestamp: .* not after"),
        ([ROWS[0].replace("NARROW_INT3", "")], HEADER, r"row 2, column position_type: empty"),
        ([], HEADER, "no data rows"),
    ],
)
def test_bad_csv_one_line_errors(tmp_path: Path, rows: list[str], header: str, match: str) -> None:
    p = _csv(tmp_path, rows, header)
    with pytest.raises(GnssCsvError, match=match) as info:
        read_gnss_csv(p)
    assert str(p) in str(info.value) and "\n" not in str(info.value)


@pytest.mark.slow
def test_cli_writes_and_never_overwrites(tmp_path: Path) -> None:
    p = _csv(tmp_path, ROWS)
    out = tmp_path / "bag"
    cmd = [
        sys.executable,
        "-m",
        "rail_localization.nodes.gnss_import",
        str(p),
        "--output",
        str(out),
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    before = sorted((f.name, f.stat().st_size) for f in out.iterdir())
    r2 = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert r2.returncode == 2 and "exists already" in r2.stderr
    assert len(r2.stderr.strip().splitlines()) == 1 and "Traceback" not in r2.stderr
    assert sorted((f.name, f.stat().st_size) for f in out.iterdir()) == before
    bad = subprocess.run(
        [
            sys.executable,
            "-m",
            "rail_localization.nodes.gnss_import",
            str(tmp_path / "no.csv"),
            "--output",
            str(tmp_path / "x"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2 and "file not found" in bad.stderr and "Traceback" not in bad.stderr
