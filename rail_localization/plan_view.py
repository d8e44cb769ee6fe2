"""Plan view (east, north in the ``map`` frame) of a run: rails, trajectory coloured by its
error, fixes accepted and rejected, and on a network the tracks of the track path.

matplotlib's object API on the Agg canvas (no display, no global backend change).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from io import BytesIO
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from numpy.typing import ArrayLike, NDArray

from rail_localization.mapframe import MapFrame
from rail_localization.visualization import (
    RAIL_COLOURS,
    Tracks,
    landmark_points,
    rail_polylines,
)

if TYPE_CHECKING:
    from rail_localization.track import TrackModel

FloatArray = NDArray[np.float64]

MAX_PLOT_POINTS = 4000  # per line: longer runs are thinned (errors max-pooled per window)


def _thin(p: FloatArray, e: FloatArray | None) -> tuple[FloatArray, FloatArray | None]:
    """At most MAX_PLOT_POINTS points; the error of a kept point is its window's maximum."""
    n = len(p)
    if n <= MAX_PLOT_POINTS:
        return p, e
    k = int(np.ceil(n / MAX_PLOT_POINTS))
    idx = np.arange(0, n, k)
    if idx[-1] != n - 1:
        idx = np.append(idx, n - 1)
    if e is None:
        return p[idx], None
    pooled = np.maximum.reduceat(e, idx[:-1])
    return p[idx], np.append(pooled, e[-1])


def fix_positions(track: TrackModel, fixes: Iterable[Any]) -> tuple[FloatArray, FloatArray]:
    """ECEF points (K, 3), (J, 3) on the left rail at the observed ``s_obs`` of accepted and
    rejected fixes (``pipeline.FixRecord``s: ``s_obs`` m, ``accepted`` bool)."""
    acc: list[float] = []
    rej: list[float] = []
    for f in fixes:
        (acc if f.accepted else rej).append(float(f.s_obs))

    def pts(s: list[float]) -> FloatArray:
        if not s:
            return np.zeros((0, 3))
        return np.asarray(track.position(np.clip(np.asarray(s), 0.0, track.length)), dtype=float)

    return pts(acc), pts(rej)


def plan_view(
    frame: MapFrame,
    *,
    tracks: Tracks | None = None,
    landmarks: Iterable[Any] | None = None,
    positions: ArrayLike | None = None,
    errors: ArrayLike | None = None,
    label: str = "estimate",
    truth: ArrayLike | None = None,
    others: Mapping[str, ArrayLike] | None = None,
    fixes_accepted: ArrayLike | None = None,
    fixes_rejected: ArrayLike | None = None,
    track_path: Sequence[str] | None = None,
    path: str | Path | None = None,
    title: str = "Plan view (map frame)",
    size: tuple[float, float] = (8.0, 6.0),
    dpi: int = 100,
) -> bytes:
    """PNG bytes (and the file ``path`` if given) of the run in ``frame`` (east, north, m).

    All positions are ECEF (N, 3) m. ``positions`` is the estimate, coloured by ``errors``
    (N,) m when given (colour bar), else one colour; ``truth`` a thin black line; ``others``
    more estimates as thin lines; fixes as markers (accepted ``+`` green, rejected ``x`` red).
    ``tracks`` / ``landmarks`` as for ``visualization.rail_polylines``; ``track_path`` the ids
    of the tracks travelled (network), drawn bold.
    """
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    on_path = set(track_path or ())
    if tracks is not None:
        labelled: set[str] = set()
        for poly in rail_polylines(tracks, frame):
            bold = poly.track_id in on_path
            lab = f"{poly.rail} rail" if poly.rail not in labelled else None
            labelled.add(poly.rail)
            ax.plot(
                poly.points[:, 0],
                poly.points[:, 1],
                lw=2.5 if bold else 1.0,
                color=RAIL_COLOURS.get(poly.rail, (0.5, 0.5, 0.5, 1.0)),
                alpha=1.0 if bold or not on_path else 0.4,
                label=lab,
                zorder=1,
            )
            if len(on_path) or not hasattr(tracks, "left"):
                mid = poly.points[len(poly.points) // 2]
                if poly.rail == "left":
                    ax.annotate(poly.track_id, (float(mid[0]), float(mid[1])), fontsize=7)
    lms = landmark_points(tracks, frame, landmarks=landmarks)
    if lms:
        xy = np.array([m.position for m in lms])
        ax.scatter(xy[:, 0], xy[:, 1], marker="*", s=90, color="tab:red", label="targets", zorder=4)
        for lm in lms:
            xy0 = (float(lm.position[0]), float(lm.position[1]))
            ax.annotate(lm.id, xy0, textcoords="offset points", xytext=(4, 4), fontsize=8)
    if truth is not None:
        t = frame.to_map(np.asarray(truth, dtype=float).reshape(-1, 3))
        t, _ = _thin(t, None)
        ax.plot(t[:, 0], t[:, 1], color="k", lw=0.8, alpha=0.6, label="ground truth", zorder=2)
    for name, o in (others or {}).items():
        q, _ = _thin(frame.to_map(np.asarray(o, dtype=float).reshape(-1, 3)), None)
        ax.plot(q[:, 0], q[:, 1], lw=0.8, label=name, zorder=2)
    if positions is not None:
        p = frame.to_map(np.asarray(positions, dtype=float).reshape(-1, 3))
        e = None if errors is None else np.asarray(errors, dtype=float).reshape(-1)
        if e is not None and len(e) != len(p):
            raise ValueError(f"plan_view: {len(p)} positions but {len(e)} errors")
        p, e = _thin(p, e)
        if e is None:
            ax.plot(p[:, 0], p[:, 1], lw=1.5, color="tab:purple", label=label, zorder=3)
        elif len(p) >= 2:
            seg = np.stack([p[:-1, :2], p[1:, :2]], axis=1)
            hi = float(np.max(e)) if np.max(e) > 0 else 1.0
            lc = LineCollection(
                list(seg), cmap="viridis", norm=Normalize(0.0, hi), lw=2.5, label=label, zorder=3
            )
            lc.set_array(0.5 * (e[:-1] + e[1:]))
            ax.add_collection(lc)
            fig.colorbar(lc, ax=ax, label=f"{label}: position error [m]", shrink=0.8)
    for pts, marker, colour, lab in (
        (fixes_accepted, "+", "tab:green", "fixes accepted"),
        (fixes_rejected, "x", "tab:red", "fixes rejected"),
    ):
        if pts is None:
            continue
        f = np.asarray(pts, dtype=float).reshape(-1, 3)
        if len(f):
            fm = frame.to_map(f)
            ax.scatter(
                fm[:, 0],
                fm[:, 1],
                marker=marker,
                s=60,
                color=colour,
                label=f"{lab} ({len(f)})",
                zorder=5,
            )
    ax.autoscale_view()
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.grid(True, alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize="small")
    lat, lon, h = frame.datum
    ax.set_title(f"{title}\nmap_datum [{lat:.6f}, {lon:.6f}, {h:.2f}]", fontsize=10)
    buf = BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    data = buf.getvalue()
    if path is not None:
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_bytes(data)
    return data
