"""PNG figures of trajectory errors (the paper's Fig. 6 and 7) and of the run on the track.

Uses matplotlib's object API with the Agg canvas: no display, no global backend change.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import NDArray

from rail_localization.evaluation import Trajectory, TrajectoryErrors
from rail_localization.geodesy import enu_basis
from rail_localization.plan_view import PNG_COMPRESS_LEVEL

if TYPE_CHECKING:
    from rail_localization.track import TrackModel


def _time_origin(errors: Mapping[str, TrajectoryErrors], t0: float | None) -> float:
    if t0 is not None:
        return t0
    starts = [e.stamps[0] for e in errors.values() if len(e.stamps)]
    return float(min(starts)) if starts else 0.0


def _save(fig: Figure, path: str | Path) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fig.savefig(p, dpi=110, pil_kwargs={"compress_level": PNG_COMPRESS_LEVEL})
    # its artists released now (they hold each other in cycles, left to the collector):
    # not beside the next figure's in the plotting worker
    fig.clear()
    return p


def _fixed_margins(
    fig: Figure, *, left: float, right: float, top: float, bottom: float, hspace: float = 0.0
) -> None:
    """Margins in inches from the figure's edges (fixed, not constrained layout: that
    layout cost ~0.5 s per run on the plotting worker, the post-process's critical path)."""
    w, h = fig.get_size_inches()
    fig.subplots_adjust(
        left=left / w, right=1.0 - right / w, top=1.0 - top / h, bottom=bottom / h, hspace=hspace
    )


def _error_panels(
    errors: Mapping[str, TrajectoryErrors],
    path: str | Path,
    *,
    series: Callable[[TrajectoryErrors], list[np.ndarray]],
    labels: tuple[str, ...],
    t0: float | None,
    title: str,
) -> Path:
    """One panel per label, one line per method: ``series(e)[i]`` over time in panel i."""
    fig = Figure(figsize=(9, 1.75 * len(labels) + 2))
    _fixed_margins(fig, left=0.95, right=0.2, top=0.55, bottom=0.55, hspace=0.12)
    axes = fig.subplots(len(labels), 1, sharex=True)
    origin = _time_origin(errors, t0)
    for name, e in errors.items():
        t = e.stamps - origin
        for ax, y in zip(axes, series(e), strict=True):
            ax.plot(t, y, lw=1, label=name)
    for ax, lab in zip(axes, labels, strict=True):
        ax.set_ylabel(lab)
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize="small")
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title)
    return _save(fig, path)


def plot_position_errors(
    errors: Mapping[str, TrajectoryErrors],
    path: str | Path,
    *,
    t0: float | None = None,
    title: str = "Position errors",
) -> Path:
    """Fig. 6: x, y, z (ECEF) and Euclidean position errors (m) over time, one line per method."""
    return _error_panels(
        errors,
        path,
        t0=t0,
        title=title,
        series=lambda e: [e.position[:, 0], e.position[:, 1], e.position[:, 2], e.euclidean],
        labels=("x error [m]", "y error [m]", "z error [m]", "Euclidean [m]"),
    )


def plot_orientation_errors(
    errors: Mapping[str, TrajectoryErrors],
    path: str | Path,
    *,
    t0: float | None = None,
    title: str = "Orientation errors",
) -> Path:
    """Fig. 7: roll, pitch, yaw errors (deg) of R_truthᵀ R_est over time, one line per method."""
    return _error_panels(
        errors,
        path,
        t0=t0,
        title=title,
        series=lambda e: [e.rpy_deg[:, 0], e.rpy_deg[:, 1], e.rpy_deg[:, 2]],
        labels=("roll [deg]", "pitch [deg]", "yaw [deg]"),
    )


def plot_trajectory(
    path: str | Path,
    *,
    truth: Trajectory | None = None,
    estimates: Mapping[str, Trajectory] | None = None,
    track: TrackModel | None = None,
    title: str = "Trajectory on the track (local ENU)",
) -> Path:
    """Plan view (east, north, m) in a local ENU plane at the first point: rails, targets, runs."""
    estimates = dict(estimates or {})
    ref: np.ndarray | None = None
    if truth is not None and len(truth):
        ref = truth.positions[0]
    elif track is not None:
        ref = np.asarray(track.position(0.0), dtype=float)
    else:
        ref = next((t.positions[0] for t in estimates.values() if len(t)), None)
    if ref is None:
        raise ValueError("plot_trajectory: nothing to plot")
    basis = enu_basis(ref)

    def enu(p: np.ndarray) -> np.ndarray:
        return (np.atleast_2d(p) - ref) @ basis.T

    fig = Figure(figsize=(8, 8))
    _fixed_margins(fig, left=0.85, right=0.2, top=0.45, bottom=0.6)
    ax = fig.subplots()
    if track is not None:
        s = np.linspace(0.0, track.length, 600)
        left = enu(np.asarray(track.position(s)))
        right = enu(np.asarray(track.right.position(np.linspace(0.0, track.right.length, 600))))
        ax.plot(left[:, 0], left[:, 1], color="0.5", lw=1, label="left rail (model)")
        ax.plot(right[:, 0], right[:, 1], color="0.7", lw=1, label="right rail (model)")
        if track.landmarks:
            lm = enu(np.array([m.position for m in track.landmarks]))
            ax.scatter(lm[:, 0], lm[:, 1], marker="*", s=80, color="tab:red", label="targets")
            for m, xy in zip(track.landmarks, lm, strict=True):
                ax.annotate(m.id, xy[:2], textcoords="offset points", xytext=(4, 4), fontsize=8)
    if truth is not None and len(truth):
        t = enu(truth.positions)
        ax.plot(t[:, 0], t[:, 1], color="k", lw=2, alpha=0.4, label="ground truth")
    for name, tr in estimates.items():
        if len(tr):
            e = enu(tr.positions)
            ax.plot(e[:, 0], e[:, 1], lw=1, label=name)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    ax.set_title(title)
    return _save(fig, path)


def write_plots(
    directory: str | Path,
    errors: Mapping[str, TrajectoryErrors],
    *,
    truth: Trajectory | None = None,
    estimates: Mapping[str, Trajectory] | None = None,
    track: TrackModel | None = None,
) -> list[Path]:
    """Write position_errors.png, orientation_errors.png and (with truth/track) trajectory.png."""
    d = Path(directory)
    t0 = None if truth is None or not len(truth) else float(truth.stamps[0])
    out = [
        plot_position_errors(errors, d / "position_errors.png", t0=t0),
        plot_orientation_errors(errors, d / "orientation_errors.png", t0=t0),
    ]
    if truth is not None or track is not None or estimates:
        out.append(
            plot_trajectory(d / "trajectory.png", truth=truth, estimates=estimates, track=track)
        )
    return out


def _same(a: object, b: object) -> bool:
    return a is b


PLOT_BINS = 3000  # time bins of the error plots (min and max of every series kept per bin)


def _plot_keep(
    stamps: NDArray[np.float64], series: NDArray[np.float64], bins: int, first: float, last: float
) -> NDArray[np.intp]:
    """Indices of the samples a plot at ~``bins`` pixels over [``first``, ``last``] s shows:
    per time bin, the first, last, smallest and largest of every column of ``series``."""
    n = len(stamps)
    b = np.minimum(
        ((stamps - first) / max(last - first, 1e-300) * bins).astype(np.int64),
        bins - 1,
    )
    starts = np.flatnonzero(np.concatenate([[True], b[1:] != b[:-1]]))
    counts = np.diff(np.append(starts, n))
    keep = [starts, np.append(starts[1:] - 1, n - 1)]
    shown = np.zeros(n, dtype=bool)  # (the sorted union, as np.unique, without a sort)
    for k in keep:
        shown[k] = True
    for col in series.T:
        for extreme in (np.minimum, np.maximum):
            shown |= col == np.repeat(extreme.reduceat(col, starts), counts)
    return np.flatnonzero(shown)


def _series(e: TrajectoryErrors) -> NDArray[np.float64]:
    return np.column_stack([e.position, e.euclidean, e.rpy_deg])


def _take(e: TrajectoryErrors, idx: NDArray[np.intp] | slice) -> TrajectoryErrors:
    return TrajectoryErrors(
        e.stamps[idx],
        e.position[idx],
        e.euclidean[idx],
        e.rpy_deg[idx],
        e.angle_deg[idx],
        e.dropped,
    )


def _concat(parts: list[TrajectoryErrors]) -> TrajectoryErrors:
    return TrajectoryErrors(
        np.concatenate([p.stamps for p in parts]),
        np.concatenate([p.position for p in parts]),
        np.concatenate([p.euclidean for p in parts]),
        np.concatenate([p.rpy_deg for p in parts]),
        np.concatenate([p.angle_deg for p in parts]),
    )


def _plot_subset(e: TrajectoryErrors, bins: int) -> TrajectoryErrors:
    """The samples of an errors series that a plot at ~``bins`` pixels shows: per time bin,
    the first, last, smallest and largest of every plotted component."""
    if len(e.stamps) <= 4 * bins:
        return e
    return _take(e, _plot_keep(e.stamps, _series(e), bins, e.stamps[0], e.stamps[-1]))


class _PlotSeries:
    """`_plot_subset` of every method's errors built chunk by chunk (`method_statistics`'s
    ``visit``): each chunk's candidates (first, last, extremes of every bin it touches) are
    kept and reduced again at the end, which keeps exactly the samples `_plot_subset` keeps
    on the whole series; with ``euclidean``, every Euclidean error is kept too."""

    def __init__(
        self,
        spans: Mapping[str, tuple[float, float]],
        counts: Mapping[str, int],
        bins: int,
        euclidean: bool,
    ) -> None:
        self.spans, self.counts, self.bins, self.euclidean = spans, counts, bins, euclidean
        self.parts: dict[str, list[TrajectoryErrors]] = {}
        self.errors: dict[str, list[tuple[NDArray[np.float64], NDArray[np.float64]]]] = {}

    def __call__(self, name: str, e: TrajectoryErrors, n: int) -> None:
        """Keep one chunk's candidates (``n``: the method's samples in all)."""
        if n > 4 * self.bins:
            first, last = self.spans[name]
            e_kept = _take(e, _plot_keep(e.stamps, _series(e), self.bins, first, last))
        else:
            e_kept = e
        self.parts.setdefault(name, []).append(e_kept)
        if self.euclidean:
            self.errors.setdefault(name, []).append((e.stamps, e.euclidean))

    def euclidean_errors(self) -> dict[str, tuple[NDArray[np.int64], NDArray[np.float64]]]:
        """Every method's Euclidean position errors kept (``euclidean``): name -> (stamps
        ns, error m); the chunks released as they are joined, and one stamps array for the
        methods that share their stamps (the same chunks of stamps)."""
        out: dict[str, tuple[NDArray[np.int64], NDArray[np.float64]]] = {}
        stamps_ns: list[tuple[list[NDArray[np.float64]], NDArray[np.int64]]] = []
        for name in list(self.errors):
            parts = self.errors.pop(name)
            ts = [t for t, _ in parts]
            ns = next(
                (v for k, v in stamps_ns if len(k) == len(ts) and all(map(_same, k, ts))),
                None,
            )
            if ns is None:
                ns = np.round(np.concatenate(ts) * 1e9).astype(np.int64)
                stamps_ns.append((ts, ns))
            out[name] = (ns, np.asarray(np.concatenate([v for _, v in parts]), dtype=float))
        return out

    def shown(self) -> dict[str, TrajectoryErrors]:
        """Every method's plotted samples (as `_plot_subset` of its whole errors)."""
        out = {}
        for name, parts in self.parts.items():
            e = _concat(parts)
            if self.counts[name] > 4 * self.bins:
                first, last = self.spans[name]
                e = _take(e, _plot_keep(e.stamps, _series(e), self.bins, first, last))
            out[name] = e
        return out


def _spans(
    methods: Mapping[str, Any], ref: Trajectory
) -> tuple[dict[str, tuple[float, float]], dict[str, int]]:
    """Per method: the first and last stamps (s) inside the truth's span, and their number
    (the stamps read a chunk at a time, once for methods sharing them)."""
    from rail_localization.evaluation import Stamps, inside_rows

    spans: dict[str, tuple[float, float]] = {}
    counts: dict[str, int] = {}
    seen: list[tuple[Stamps, tuple[float, float] | None, int]] = []
    for name, m in methods.items():
        st = Stamps(m)
        found = next((g for g in seen if g[0].same(st)), None)
        if found is None:
            inside = inside_rows(st, ref)
            found = (st, inside.span(st), inside.count)
            seen.append(found)
        if found[1] is not None:
            spans[name] = found[1]
        counts[name] = found[2]
    return spans, counts


def decimate_in_chunks(
    s: NDArray[np.float64], spacing: float, *, max_points: int | None = None, chunk: int = 1 << 15
) -> NDArray[np.intp]:
    """`methods.decimate` (indices of samples at least ``spacing`` m of travel apart, first
    and last kept; ``max_points``: the spacing widened to keep about that many at most) of
    s (m) read ``chunk`` samples at a time: the same indices (the travel is the same
    running sum, continued from chunk to chunk), with no whole-run temporaries."""
    n = len(s)
    if n == 0:
        return np.zeros(0, dtype=np.intp)

    def travel() -> Iterator[tuple[int, NDArray[np.float64]]]:
        carry = 0.0
        for a in range(0, n, chunk):
            part = np.asarray(s[max(a - 1, 0) : a + chunk], dtype=float)
            d = np.abs(np.diff(part))
            out = np.cumsum(np.concatenate([[carry], d]))
            yield a, out if a == 0 else out[1:]
            carry = float(out[-1])

    if max_points is not None:
        total = 0.0
        for _, tr in travel():
            total = float(tr[-1])
        spacing = max(spacing, total / max(max_points - 2, 1))
    keep: list[NDArray[np.intp]] = []
    prev: np.int64 | None = None
    for a, tr in travel():
        bins = np.floor(tr / spacing).astype(np.int64)
        head = [True] if prev is None else [bool(bins[0] != prev)]
        keep.append(a + np.flatnonzero(np.concatenate([head, bins[1:] != bins[:-1]])))
        prev = bins[-1]
    out = np.concatenate(keep).astype(np.intp)
    return out if out[-1] == n - 1 else np.append(out, n - 1).astype(np.intp)


PLOT_POINTS = 20_000  # most points of a curve in the trajectory plan view (trajectory.png)
PLOT_CHUNK = 8192  # truth points projected at a time for trajectory.png (~370 B each)


def evaluate_and_plot(
    directory: Path,
    methods: Mapping[str, Any],
    truth: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]],
    track: TrackModel,
) -> dict[str, dict[str, float]]:
    """Errors of every method (`methods.MethodTrajectory`) against the truth (stamps s,
    positions, quaternions): the statistics per method; the plots written to ``directory``."""
    return _evaluate_plot(directory, methods, truth, track, euclidean=False)[0]


def evaluate_plot_errors(
    directory: Path,
    methods: Mapping[str, Any],
    truth: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]],
    track: TrackModel,
) -> tuple[dict[str, dict[str, float]], dict[str, tuple[NDArray[np.int64], NDArray[np.float64]]]]:
    """`evaluate_and_plot`, also returning every method's Euclidean position error:
    name -> (stamps ns, error m), for the output bag's ``/<method>/position_error``."""
    return _evaluate_plot(directory, methods, truth, track, euclidean=True)


def _evaluate_plot(
    directory: Path,
    methods: Mapping[str, Any],
    truth: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]],
    track: TrackModel,
    *,
    euclidean: bool,
) -> tuple[dict[str, dict[str, float]], dict[str, tuple[NDArray[np.int64], NDArray[np.float64]]]]:
    """The statistics (`evaluation.method_statistics`, chunk by chunk), the plots from the
    series decimated while the chunks pass, and (``euclidean``) the Euclidean errors."""
    from rail_localization import evaluation

    ref = evaluation.Trajectory.from_arrays(*truth, name="ground truth")
    # the truth drawn first, while little else is held: its s (one float per truth sample
    # or per `step`) projected PLOT_CHUNK points at a time, then only the rows drawn read
    step = max(1, len(truth[0]) // 200_000)
    s_truth = evaluation.project_in_chunks(track, truth[1], stride=step, chunk=PLOT_CHUNK)
    rows = step * decimate_in_chunks(s_truth, 0.02, max_points=PLOT_POINTS)
    del s_truth
    ref_shown = evaluation.Trajectory(ref.stamps[rows], ref.positions[rows], ref.quaternions[rows])
    spans, counts = _spans(methods, ref)
    series = _PlotSeries(spans, counts, PLOT_BINS, euclidean)
    stats = evaluation.method_statistics(methods, ref, visit=series)
    del ref
    shown = series.shown()
    est = {}
    for name, m in methods.items():
        # the plan view: a point every 2 cm of travel, at most ~PLOT_POINTS per curve
        keep = decimate_in_chunks(m.s, 0.02, max_points=PLOT_POINTS)
        est[name] = evaluation.Trajectory.from_arrays(
            evaluation.Stamps(m)[keep], m.positions[keep], m.quaternions[keep], name=name
        )
    write_plots(directory, shown, truth=ref_shown, estimates=est, track=track)
    return stats, series.euclidean_errors()


def write_plan_view(
    path: Path,
    tracks: Any,
    datum: Any,
    smoothed: Any,
    *,
    truth: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None = None,
    others: Mapping[str, NDArray[np.float64]] | None = None,
    fixes_accepted: NDArray[np.float64] | None = None,
    fixes_rejected: NDArray[np.float64] | None = None,
    track_path: list[str] | None = None,
) -> Path:
    """``plan_view.png`` (`plan_view.plan_view`) in the local ENU frame at ``datum`` ([lat
    deg, lon deg, h m]): the rails (``tracks`` as `visualization.rail_polylines` takes
    them), ``smoothed`` (a `methods.MethodTrajectory`) coloured by its position error where
    ``truth`` (stamps s, ECEF positions, quaternions) covers it, the truth, ``others``
    (label -> ECEF (N, 3)) and the fixes accepted / rejected (ECEF points)."""
    from rail_localization import evaluation
    from rail_localization.mapframe import MapFrame
    from rail_localization.plan_view import MAX_PLOT_POINTS, plan_view

    most = MAX_PLOT_POINTS - 2 * PLAN_ZOOM_ROWS - 1
    err = None
    ref_pos = None
    if truth is not None and len(truth[0]) >= 2:
        ref = evaluation.Trajectory.from_arrays(*truth, name="ground truth")
        # the Euclidean errors chunk by chunk (positions only), reduced as they pass to what
        # the plan view draws: nothing per sample of the run is held
        inside, chunks = evaluation.position_errors(smoothed, ref, name="smoothed")
        plan = PlanRows(inside.count, most)
        for e in chunks:
            plan.add(e)
        keep, err = plan.result()
        rows = inside.take(keep)
        ref_pos = ref.positions[_stride(len(ref.positions), MAX_PLOT_POINTS)]
        del ref, chunks
    else:
        rows, _ = _plan_rows(None, len(smoothed.s), most)
    # only the samples drawn are read (the poses may be on disk): the run thinned as the
    # plan view thins it, and the samples around the largest error at full rate (the zoom)
    pos = np.asarray(smoothed.positions[rows], dtype=float).reshape(-1, 3)
    others = {
        k: np.asarray(v[_stride(len(v), MAX_PLOT_POINTS)], dtype=float).reshape(-1, 3)
        for k, v in (others or {}).items()
    }
    frame = MapFrame(datum)
    plan_view(
        frame,
        tracks=tracks,
        positions=pos,
        errors=err,
        label="smoothed",
        truth=ref_pos,
        others=others,
        fixes_accepted=fixes_accepted,
        fixes_rejected=fixes_rejected,
        track_path=track_path,
        zoom=2.0 if err is not None else None,
        path=path,
        title="Plan view (map frame), smoothed",
    )
    return path


PLAN_ZOOM_ROWS = 500  # samples either side of the largest error kept at full rate (the zoom)


def _stride(n: int, most: int) -> NDArray[np.intp]:
    """Every k-th of ``n`` samples and the last, at most ~``most`` (`plan_view`'s thinning)."""
    if n <= most:
        return np.arange(n)
    idx = np.arange(0, n, int(np.ceil(n / most)))
    return idx if idx[-1] == n - 1 else np.append(idx, n - 1)


def _plan_rows(
    err: NDArray[np.float64] | None, n: int, most: int
) -> tuple[NDArray[np.intp], NDArray[np.float64] | None]:
    """The rows of the plan view's estimate (of ``n``) and their errors: ``most`` rows at
    an even stride (each with its window's largest error) and, with errors, the
    `PLAN_ZOOM_ROWS` either side of the largest error (their own errors)."""
    if n <= most + 2 * PLAN_ZOOM_ROWS + 1:
        return np.arange(n), err
    idx = _stride(n, most)
    if err is None:
        mid = n // 2
        near = np.arange(max(mid - PLAN_ZOOM_ROWS, 0), min(mid + PLAN_ZOOM_ROWS + 1, n))
        return np.union1d(idx, near), None
    pooled = np.append(np.maximum.reduceat(err, idx[:-1]), err[-1])
    i = int(np.argmax(err))
    near = np.arange(max(i - PLAN_ZOOM_ROWS, 0), min(i + PLAN_ZOOM_ROWS + 1, n))
    keep = np.union1d(idx, near)
    e = err[keep].copy()
    far = ~np.isin(keep, near)
    e[far] = pooled[np.searchsorted(idx, keep[far])]
    return keep, e


class PlanRows:
    """`_plan_rows` of errors given chunk by chunk (`add`, in order; ``n`` in all): the
    same rows and errors (`result`), holding only the maxima of the stride's windows and
    the errors around the largest one so far, not the ``n`` errors."""

    def __init__(self, n: int, most: int) -> None:
        self.n, self.most = int(n), int(most)
        self.whole = self.n <= self.most + 2 * PLAN_ZOOM_ROWS + 1
        self.parts: list[NDArray[np.float64]] = []  # (whole: every error, at most ~4000)
        self.idx = np.arange(0) if self.whole else _stride(self.n, self.most)
        self.pooled = np.full(max(len(self.idx) - 1, 0), -np.inf)
        self.done = 0  # errors seen so far
        self.best = -np.inf
        self.at = -1  # row of the (first) largest error so far
        self.near: NDArray[np.float64] = np.zeros(0)  # errors from at - PLAN_ZOOM_ROWS on
        self.tail: NDArray[np.float64] = np.zeros(0)  # the last PLAN_ZOOM_ROWS errors
        self.last = 0.0

    def add(self, err: NDArray[np.float64]) -> None:
        """The errors (m) of the next ``len(err)`` rows."""
        err = np.asarray(err, dtype=float).reshape(-1)
        a, b = self.done, self.done + len(err)
        if b > self.n:
            raise ValueError(f"PlanRows: {b} errors for {self.n} rows")
        self.done = b
        if not len(err):
            return
        self.last = float(err[-1])
        if self.whole:
            self.parts.append(err)
            return
        starts = self.idx[:-1]  # window j: rows starts[j] .. starts[j + 1] (the last: to n)
        j0 = int(np.searchsorted(starts, a, side="right")) - 1
        j1 = int(np.searchsorted(starts, b - 1, side="right"))
        cut = np.maximum(starts[j0:j1], a) - a
        self.pooled[j0:j1] = np.maximum(self.pooled[j0:j1], np.maximum.reduceat(err, cut))
        i = int(np.argmax(err))
        seen = np.concatenate([self.tail, err])  # rows a - len(tail) .. b
        if err[i] > self.best:  # a new largest error (the first of equal ones kept)
            self.best, self.at = float(err[i]), a + i
            lo = max(self.at - PLAN_ZOOM_ROWS, 0)
            self.near = seen[
                lo - (a - len(self.tail)) : self.at + PLAN_ZOOM_ROWS + 1 - a + len(self.tail)
            ]
        else:  # the rows after the largest error, up to PLAN_ZOOM_ROWS of them
            want = min(self.at + PLAN_ZOOM_ROWS + 1, self.n) - max(self.at - PLAN_ZOOM_ROWS, 0)
            more = want - len(self.near)
            if more > 0:
                self.near = np.concatenate([self.near, err[:more]])
        self.tail = seen[-PLAN_ZOOM_ROWS:].copy()

    def result(self) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
        """(rows, their errors) as `_plan_rows` gives them on the whole errors."""
        if self.done != self.n:
            raise ValueError(f"PlanRows: {self.done} errors for {self.n} rows")
        if self.whole:
            err = np.concatenate(self.parts) if self.parts else np.zeros(0)
            return np.arange(self.n), err
        pooled = np.append(self.pooled, self.last)
        near = np.arange(
            max(self.at - PLAN_ZOOM_ROWS, 0), min(self.at + PLAN_ZOOM_ROWS + 1, self.n)
        )
        keep = np.union1d(self.idx, near)
        e = np.empty(len(keep))
        close = np.isin(keep, near)
        e[close] = self.near[keep[close] - near[0]]
        e[~close] = pooled[np.searchsorted(self.idx, keep[~close])]
        return keep, e
