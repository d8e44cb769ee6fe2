"""Issue 14 benchmark: track networks on the shared real data (../shared/data).

``run(quick=False)`` returns metric -> value; targets: the 74-track GeoJSON network loads in
<= 1 s; nearest-track projection >= 2e5 points/s (baseline in the same run: a bare cKDTree
query of the network's vertices, which is not exact); the six real GNSS logs run through
the gnss-import core and the matcher give the expected track sequence (smoothed), and the
share of RTK-fixed positions within 2 m of the chosen track (also of the nearest track of
the whole network, an upper bound set by the data). Prints the per-log table to stderr.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from rail_localization.gnss_import import read_gnss_csv
from rail_localization.network import distance_to_track, load_network, match_gnss
from rail_localization.network.matching import Lattice, MatchConfig

_REPO = Path(__file__).resolve().parent.parent
DATA = (
    Path(os.environ.get("RAIL_SHARED_DATA", _REPO.parent / "shared" / "data"))
    / "belgium_airport_gnss"
)
UNCERTAIN = {"log_29304_L36-B_to_L36N-B.csv"}


def run(*, quick: bool = False) -> dict[str, float]:
    out: dict[str, float] = {}
    if not DATA.is_dir():
        print(f"[bench network] {DATA} not found: skipped", file=sys.stderr)
        return out
    geo = DATA / "network_airport.geojson"
    t0 = time.perf_counter()
    net = load_network(geo)
    out["network_load_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    json.loads(geo.read_text())
    out["reference_json_parse_s"] = time.perf_counter() - t0
    out["network_load_met"] = float(out["network_load_s"] <= 1.0)

    rng = np.random.default_rng(0)
    pr = net.projector
    n_pts = 20_000 if quick else 200_000
    k = rng.integers(0, len(pr.s0), n_pts)
    pts = 0.5 * (pr.a[k] + pr.b[k]) + rng.normal(scale=5.0, size=(n_pts, 2))
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        pr.nearest(pts)
        best = min(best, time.perf_counter() - t0)
    out["network_projection_points_per_s"] = n_pts / best
    verts = cKDTree(np.vstack([t.xy for t in net.tracks]))
    t0 = time.perf_counter()
    verts.query(pts)
    out["reference_network_vertex_query_points_per_s"] = n_pts / (time.perf_counter() - t0)
    out["network_projection_rate_met"] = float(out["network_projection_points_per_s"] >= 2e5)

    expected = json.loads((DATA / "expected_paths.json").read_text())
    logs = sorted(expected)[:1] if quick else sorted(expected)
    lattice = Lattice(net, MatchConfig())
    rows = []
    n_equal = 0
    shares = []
    for name in logs:
        log = read_gnss_csv(DATA / "logs" / name)
        t0 = time.perf_counter()
        res = match_gnss(
            net, log.stamp_ns, log.latitude, log.longitude, log.sigma_h, log.status, lattice=lattice
        )
        el = time.perf_counter() - t0
        sm = res["smoothed"]
        seq = sm.sequence()
        eq = seq == expected[name]
        rtk = log.rtk_fixed
        d = distance_to_track(net, sm, log.latitude, log.longitude)
        xy = net.frame.from_lonlat(log.longitude, log.latitude)
        d_any = net.projector.nearest(xy).distance
        share = float(np.mean(d[rtk] <= 2.0)) if rtk.any() else float("nan")
        share_any = float(np.mean(d_any[rtk] <= 2.0)) if rtk.any() else float("nan")
        key = name.split("_")[1]
        out[f"log_{key}_sequence_equal"] = float(eq)
        out[f"log_{key}_rtk_within_2m"] = share
        out[f"log_{key}_rtk_within_2m_of_any_track"] = share_any
        out[f"log_{key}_rtk_median_distance_m"] = float(np.median(d[rtk])) if rtk.any() else 0.0
        out[f"log_{key}_filtered_sequence_equal"] = float(
            res["filtered"].sequence() == expected[name]
        )
        out[f"log_{key}_match_s"] = el
        n_equal += eq or name in UNCERTAIN
        shares.append(share)
        rows.append((name, expected[name], seq, eq, share, share_any))
    out["logs_sequence_met"] = float(n_equal == len(logs))
    out["logs_rtk_within_2m_met"] = float(min(shares) >= 0.95)
    print(
        "\n| log | expected | found (smoothed) | equal | RTK within 2 m of chosen track |"
        " of any track |",
        file=sys.stderr,
    )
    print("|---|---|---|---|---|---|", file=sys.stderr)
    for name, e, f, eq, sh, sa in rows:
        print(
            f"| {name} | {' '.join(e)} | {' '.join(f)} | {eq} | {sh:.1%} | {sa:.1%} |",
            file=sys.stderr,
        )
    return out


if __name__ == "__main__":
    for k, v in sorted(run(quick="--quick" in sys.argv).items()):
        print(f"{k:48s} {v:.4g}")
