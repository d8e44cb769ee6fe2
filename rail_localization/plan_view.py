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
from matplotlib.patches import Rectangle
from numpy.typing import ArrayLike, NDArray

from rail_localization.mapframe import MapFrame
from rail_localization.visualization import (
    RAIL_COLOURS,
    Tracks,
    landmark_points,
    rail_polylines,
)

# zlib level of the PNG files (here and `plots`): 1, not Pillow's 6, takes ~30 % less of the
# encoding time for ~15 % larger files (the same pixels)
PNG_COMPRESS_LEVEL = 1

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


OTHER_COLOURS = ("tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray")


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
    zoom: float | None = None,
    path: str | Path | None = None,
    title: str = "Plan view (map frame)",
    size: tuple[float, float] | None = None,
    dpi: int = 100,
) -> bytes:
    """PNG bytes (and the file ``path`` if given) of the run in ``frame`` (east, north, m).

    All positions are ECEF (N, 3) m. ``positions`` is the estimate, coloured by ``errors``
    (N,) m when given (colour bar), else one colour; ``truth`` a thin black line; ``others``
    more estimates as thin lines; fixes as markers (accepted ``+`` green, rejected ``x`` red).
    ``tracks`` / ``landmarks`` as for ``visualization.rail_polylines``; ``track_path`` the ids
    of the tracks travelled (network), drawn bold. ``zoom`` (m): a second panel, ±zoom around
    the estimate's largest error (or its middle sample), where centimetres are visible.
    ``size`` (in) defaults to 8×6, or 13×6 with the zoom panel.
    """
    on_path = set(track_path or ())
    polys = rail_polylines(tracks, frame) if tracks is not None else []
    lms = landmark_points(tracks, frame, landmarks=landmarks)
    est = e = None
    if positions is not None:
        est = frame.to_map(np.asarray(positions, dtype=float).reshape(-1, 3))
        if errors is not None:
            e = np.asarray(errors, dtype=float).reshape(-1)
            if len(e) != len(est):
                raise ValueError(f"plan_view: {len(est)} positions but {len(e)} errors")
    tru = None if truth is None else frame.to_map(np.asarray(truth, dtype=float).reshape(-1, 3))
    oth = {
        k: frame.to_map(np.asarray(v, dtype=float).reshape(-1, 3))
        for k, v in (others or {}).items()
    }
    fixes = [
        (frame.to_map(np.asarray(pts, dtype=float).reshape(-1, 3)), marker, colour, lab)
        for pts, marker, colour, lab in (
            (fixes_accepted, "+", "tab:green", "fixes accepted"),
            (fixes_rejected, "x", "tab:red", "fixes rejected"),
        )
        if pts is not None and np.asarray(pts).size
    ]
    if size is None:
        size = (13.0, 6.0) if zoom else (8.0, 6.0)
    fig = Figure(figsize=size)
    FigureCanvasAgg(fig)
    # fixed margins (inches), not constrained layout: that layout took a third of the
    # drawing time of this figure (the post-processor draws it beside the bag writing)
    w, h = size
    right = 0.25 if positions is None or errors is None else 0.1  # the colour bar's label
    fig.subplots_adjust(
        left=0.95 / w, right=1.0 - right / w, top=1.0 - 0.65 / h, bottom=0.6 / h, wspace=0.15
    )
    axes = fig.subplots(1, 2, width_ratios=[1.4, 1.0]) if zoom else [fig.subplots()]

    def draw(ax: Any, window: tuple[float, float, float] | None) -> Any:
        def clip(p: FloatArray, pad: float = 2.0) -> FloatArray:
            if window is None:
                return p
            cx, cy, r = window
            near = (np.abs(p[:, 0] - cx) <= pad * r) & (np.abs(p[:, 1] - cy) <= pad * r)
            return p[near] if np.count_nonzero(near) >= 2 else p[:0]

        mappable = None
        labelled: set[str] = set()
        for poly in polys:
            bold = poly.track_id in on_path
            lab = f"{poly.rail} rail" if poly.rail not in labelled else None
            labelled.add(poly.rail)
            ax.plot(
                poly.points[:, 0],
                poly.points[:, 1],
                lw=2.0 if bold else 0.8,
                color=RAIL_COLOURS.get(poly.rail, (0.5, 0.5, 0.5, 1.0)),
                alpha=1.0 if bold or not on_path else 0.4,
                label=lab,
                zorder=3.5,
            )
            if window is None and poly.rail == "left" and (on_path or not hasattr(tracks, "left")):
                mid = poly.points[len(poly.points) // 2]
                ax.annotate(poly.track_id, (float(mid[0]), float(mid[1])), fontsize=7)
        if lms:
            xy = np.array([m.position for m in lms])
            ax.scatter(
                xy[:, 0], xy[:, 1], marker="*", s=90, color="tab:red", label="targets", zorder=4
            )
            if window is None:
                for lm in lms:
                    xy0 = (float(lm.position[0]), float(lm.position[1]))
                    ax.annotate(lm.id, xy0, textcoords="offset points", xytext=(4, 4), fontsize=8)
        if tru is not None:
            t, _ = _thin(clip(tru), None)
            ax.plot(
                t[:, 0],
                t[:, 1],
                color="k",
                lw=0.8,
                ls="--",
                alpha=0.8,
                label="ground truth",
                zorder=3.6,
            )
        for k, (name, o) in enumerate(oth.items()):
            q, _ = _thin(clip(o), None)
            colour = OTHER_COLOURS[k % len(OTHER_COLOURS)]
            ax.plot(q[:, 0], q[:, 1], lw=0.8, color=colour, label=name, zorder=2)
        if est is not None:
            if window is not None:
                cx, cy, r = window
                keep = (np.abs(est[:, 0] - cx) <= 2 * r) & (np.abs(est[:, 1] - cy) <= 2 * r)
                # keep the line unbroken: draw the span between the first and last sample inside
                idx = np.flatnonzero(keep)
                sel = slice(idx[0], idx[-1] + 1) if len(idx) else slice(0, 0)
                p, ee = est[sel], None if e is None else e[sel]
            else:
                p, ee = est, e
            p, ee = _thin(p, ee)
            if ee is None:
                ax.plot(p[:, 0], p[:, 1], lw=2.5, color="tab:purple", label=label, zorder=2.5)
            elif len(p) >= 2:
                seg = np.stack([p[:-1, :2], p[1:, :2]], axis=1)
                hi = float(np.max(e)) if e is not None and np.max(e) > 0 else 1.0
                lc = LineCollection(
                    list(seg),
                    cmap="viridis",
                    norm=Normalize(0.0, hi),
                    lw=4.0,
                    label=label,
                    zorder=2.5,
                )
                lc.set_array(0.5 * (ee[:-1] + ee[1:]))
                ax.add_collection(lc)
                mappable = lc
        for m, marker, colour, lab in fixes:
            ax.scatter(
                m[:, 0],
                m[:, 1],
                marker=marker,
                s=60,
                color=colour,
                label=f"{lab} ({len(m)})",
                zorder=5,
            )
        ax.autoscale_view()
        if window is not None:
            cx, cy, r = window
            ax.set_xlim(cx - r, cx + r)
            ax.set_ylim(cy - r, cy + r)
            ax.set_aspect("equal", adjustable="box")
        else:
            ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("east [m]")
        ax.set_ylabel("north [m]")
        ax.grid(True, alpha=0.3)
        return mappable

    mappable = draw(axes[0], None)
    if axes[0].get_legend_handles_labels()[0]:
        axes[0].legend(loc="best", fontsize="small")
    lat, lon, h = frame.datum
    axes[0].set_title(f"{title}\nmap_datum [{lat:.6f}, {lon:.6f}, {h:.2f}]", fontsize=10)
    if zoom:
        if est is not None and len(est):
            i = int(np.argmax(e)) if e is not None else len(est) // 2
            centre = est[i]
        elif polys:
            centre = polys[0].points[len(polys[0].points) // 2]
        else:
            centre = np.zeros(3)
        draw(axes[1], (float(centre[0]), float(centre[1]), float(zoom)))
        what = "largest error" if e is not None else "middle of the run"
        axes[1].set_title(f"±{zoom:g} m around the {what}", fontsize=10)
        axes[0].add_patch(
            Rectangle(
                (centre[0] - zoom, centre[1] - zoom),
                2 * zoom,
                2 * zoom,
                fill=False,
                color="tab:red",
                lw=1.0,
                zorder=6,
            )
        )
    if mappable is not None:
        fig.colorbar(
            mappable, ax=list(axes), label=f"{label}: position error [m]", shrink=0.8, pad=0.02
        )
    buf = BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, pil_kwargs={"compress_level": PNG_COMPRESS_LEVEL})
    data = buf.getvalue()
    if path is not None:
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_bytes(data)
    return data
