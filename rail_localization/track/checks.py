"""Geometry checks of a two-rail survey: sizes, spacing, progress, gauge, order and handedness.

Everything that would make a nonsense model load is refused here with a one-line
`TrackFileError` naming the check, the key and the index (issue 18 item 6). The cheap checks
on raw points (`check_points`, `check_progress`) run before anything is built, so a file costs
at most a bounded amount of time and memory however wrong it is (item 4); `check_pair` needs
the two rail splines.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from rail_localization.errors import TrackFileError
from rail_localization.geodesy import geodetic_up
from rail_localization.track.constants import (
    GAUGE_RANGE,
    GAUGE_TOLERANCE,
    MAX_COORDINATE,
    MAX_POINT_SPACING,
    MAX_POINTS,
    MIN_POINT_SPACING,
)
from rail_localization.track.spline import row_norms
from rail_localization.track.workers import BIG_TEMPORARIES

if TYPE_CHECKING:
    from rail_localization.track.projection import RailSpline

FloatArray = NDArray[np.float64]

_EARTH_MIN_RADIUS = 6.0e6  # m from the Earth's centre: below that a point is a local-frame toy
_PAIR_SAMPLES = 20_000  # left-rail stations at most at which the rail pair is checked


def check_points(p: FloatArray, source: str, key: str, *, spacing: bool) -> None:
    """Shape, count, finiteness, magnitude and (``spacing``) consecutive spacing of (N, 3) m."""
    if p.ndim != 2 or p.shape[1] != 3:
        raise TrackFileError(f"{source}: key '{key}': expected (N, 3) points, got shape {p.shape}")
    if len(p) > MAX_POINTS:
        raise TrackFileError(
            f"{source}: key '{key}': expected at most {MAX_POINTS} points, got {len(p)}"
        )
    if not np.isfinite(p).all():  # (per row only to name the point)
        i = int(np.argmin(np.isfinite(p).all(axis=1)))
        raise TrackFileError(
            f"{source}: key '{key}', point {i}: expected finite numbers, got {p[i].tolist()!r}"
        )
    if len(p) < 4:
        raise TrackFileError(f"{source}: key '{key}': expected at least 4 points, got {len(p)}")
    if not spacing:
        return
    big = np.abs(p) > MAX_COORDINATE
    if big.any():
        i = int(np.argmax(big.any(axis=1)))
        raise TrackFileError(
            f"{source}: key '{key}', point {i}: expected ECEF coordinates within"
            f" {MAX_COORDINATE:.0e} m, got {p[i].tolist()!r}"
        )
    gaps = row_norms(np.diff(p, axis=0))
    if np.any(gaps < MIN_POINT_SPACING):
        i = int(np.argmax(gaps < MIN_POINT_SPACING))
        raise TrackFileError(
            f"{source}: key '{key}', points {i} and {i + 1}: expected consecutive points at"
            f" least {MIN_POINT_SPACING * 1e3:g} mm apart, got {gaps[i] * 1e3:.6g} mm"
        )
    if np.any(gaps > MAX_POINT_SPACING):
        i = int(np.argmax(gaps > MAX_POINT_SPACING))
        raise TrackFileError(
            f"{source}: key '{key}', points {i} and {i + 1}: spacing check: expected consecutive"
            f" points at most {MAX_POINT_SPACING:g} m apart, got {gaps[i]:.6g} m (a misplaced"
            " decimal point or an outlier?)"
        )


def check_progress(p: FloatArray, source: str, key: str) -> None:
    """Monotonic progress: no chord turns back on the previous one (more than 90°)."""
    d = np.diff(p, axis=0)
    back = np.einsum("ij,ij->i", d[1:], d[:-1]) <= 0.0
    if back.any():
        i = int(np.argmax(back)) + 1
        raise TrackFileError(
            f"{source}: key '{key}', point {i}: progress check: the survey turns back at this"
            " point (consecutive chords more than 90° apart); expected points in order along"
            " the track"
        )


def check_pair(left: RailSpline, right: RailSpline, gauge: float | None, source: str) -> float:
    """Gauge, relative order and handedness of the rails, and no closed loop; returns the
    rail separation checked against (m): ``gauge``, or when it is None (the file gives no
    ``rail_head_distance``) the median separation, which must lie within `GAUGE_RANGE`.

    At up to `_PAIR_SAMPLES` left-rail knots whose closest right-rail point is not one of the
    right rail's ends: the distance to the right rail must be ``gauge`` ± `GAUGE_TOLERANCE`,
    both rails must run the same way, and (for points on the Earth) the right rail must lie on
    the right of increasing ``s`` (lateral offset < 0 about the geodetic up).
    """
    idx = np.unique(
        np.linspace(0, left.n_segments, min(left.n_segments + 1, _PAIR_SAMPLES)).astype(int)
    )
    pts = np.asarray(left.position(left.s_knots[idx]), dtype=float)
    proj = right.closest(pts)
    lam = np.asarray(proj.lam, dtype=float)
    inner = (lam > 1e-9) & (lam < right.lam_end - 1e-9)
    if not inner.any():
        raise TrackFileError(
            f"{source}: keys 'left_rail' and 'right_rail': order check: no left-rail point lies"
            " across from the right rail (are the rails from the same track?)"
        )
    dist = np.asarray(proj.distance, dtype=float)
    if gauge is None:
        median = float(np.median(dist[inner]))
        lo, hi = GAUGE_RANGE
        if not lo <= median <= hi:
            raise TrackFileError(
                f"{source}: keys 'left_rail' and 'right_rail': gauge check: the rails are"
                f" {median:.6g} m apart (median), expected {lo:g} to {hi:g} m for a railway"
                " (give rail_head_distance if the line really is so)"
            )
        gauge, what = median, "their median separation"
    else:
        what = "rail_head_distance"
    bad = inner & (np.abs(dist - gauge) > GAUGE_TOLERANCE)
    if bad.any():
        j = int(np.argmax(bad))
        raise TrackFileError(
            f"{source}: key 'right_rail', across left_rail point {int(idx[j])}: gauge check:"
            f" expected the rails {gauge:.6g} ± {GAUGE_TOLERANCE:g} m apart ({what}),"
            f" got {dist[j]:.6g} m"
        )
    t_left = np.asarray(left.tangent(left.s_knots[idx]), dtype=float)
    t_right = np.asarray(right.tangent(np.asarray(proj.s, dtype=float)), dtype=float)
    opposite = inner & (np.einsum("ij,ij->i", t_left, t_right) <= 0.0)
    if opposite.any():
        j = int(np.argmax(opposite))
        raise TrackFileError(
            f"{source}: key 'right_rail', across left_rail point {int(idx[j])}: order check:"
            " the rails run in opposite directions (one of them is in reverse order)"
        )
    s_r = np.asarray(proj.s, dtype=float)[inner]
    if np.any(np.diff(s_r) < -gauge):
        j = int(np.argmax(np.diff(s_r) < -gauge))
        raise TrackFileError(
            f"{source}: key 'right_rail', across left_rail point {int(idx[inner][j + 1])}: order"
            " check: the right rail goes backwards along the left rail"
        )
    on_earth = np.linalg.norm(pts, axis=1) > _EARTH_MIN_RADIUS
    if on_earth.any():
        up = geodetic_up(pts)
        side = np.einsum("ij,ij->i", np.cross(up, t_left), np.asarray(proj.point) - pts)
        wrong = inner & on_earth & (side >= 0.0)
        if wrong.any():
            j = int(np.argmax(wrong))
            raise TrackFileError(
                f"{source}: key 'right_rail', across left_rail point {int(idx[j])}: handedness"
                " check: expected the right rail on the right of increasing s, it is on the"
                " left (left_rail and right_rail swapped?)"
            )
    _check_no_loop(left, gauge, source)
    return gauge


def _check_no_loop(left: RailSpline, gauge: float, source: str) -> None:
    """The left rail does not come back within ~3 gauges of itself (closed loop, overlap)."""
    step = max(gauge, 1.0)
    n = int(min(max(2, left.length / step + 1), 400_000))
    # stations even in λ (chord length, within a hair of arc length): points and s without
    # inverting s → λ
    lam = np.linspace(0.0, left.lam_end, n)
    p = np.asarray(left.eval_lam(lam), dtype=float)
    s = np.asarray(left.s_of_lam(lam), dtype=float)
    r = 2.0 * step
    with BIG_TEMPORARIES:  # (the tree and the pairs: see workers)
        # an unbalanced tree builds in half the time and finds the same pairs (in another
        # order: the pair reported is the first by index, whatever the tree)
        tree = cKDTree(p, balanced_tree=False, compact_nodes=False)
        pairs = tree.query_pairs(r, output_type="ndarray")
        del tree
    if len(pairs):
        far = np.abs(s[pairs[:, 0]] - s[pairs[:, 1]]) > 4.0 * r
        if far.any():
            fp = np.sort(pairs[far], axis=1)
            a, b = (int(v) for v in fp[np.lexsort((fp[:, 1], fp[:, 0]))[0]])
            raise TrackFileError(
                f"{source}: key 'left_rail': loop check: the rail at s = {s[a]:.3f} m and"
                f" s = {s[b]:.3f} m comes within {r:g} m of itself (a closed loop or a survey"
                " that overlaps itself); expected an open line"
            )
