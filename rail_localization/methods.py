"""The offline methods of a replayed bag: s per method and their batch poses (no rclpy).

`compute_methods` turns a `replay.ReplayResult` into one `MethodTrajectory` per method:
dead reckoning, the paper's smoothing and the RTS smoother (`smoothing`), the live filter,
and with a calibration scale the calibrated dead reckoning; poses come from
`pose.PoseSolver.solve_batch` (the methods without covariances on the second core).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from rail_localization import smoothing
from rail_localization.background import Background
from rail_localization.bag_reader import chunk_size
from rail_localization.pipeline import PipelineConfig
from rail_localization.pose import PoseSolver, model_sigmas, pose_covariance
from rail_localization.spill import SpilledArray, SpillWriter, spill_array
from rail_localization.track import TrackModel

if TYPE_CHECKING:
    from rail_localization.replay import ReplayResult

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

METHODS = ("dead_reckoning", "smoothed", "rts", "filtered", "calibrated")


Samples = FloatArray | SpilledArray  # (N,) per-sample floats, in memory or on disk


@dataclass(frozen=True)
class MethodTrajectory:
    """One method's trajectory at the encoder stamps (N,): s (m), poses in earth."""

    method: str
    stamps_ns: NDArray[np.int64]
    s: Samples  # m (on disk with `compute_methods`' ``spill``: read a chunk at a time)
    s_sigma: Samples | None  # m, 1σ (None: the method has no variance)
    positions: FloatArray | LazyPoses | SpilledArray  # (N, 3) ECEF m
    quaternions: FloatArray | LazyPoses | SpilledArray  # (N, 4) xyzw, base_link -> earth
    covariances: FloatArray | PoseCovariances | None  # (N, 6, 6) or None
    speed: Samples | GradientSpeed  # (N,) m/s along body x

    @property
    def stamps(self) -> FloatArray:
        """Stamps in float seconds."""
        return np.asarray(self.stamps_ns, dtype=np.float64) * 1e-9


def _speed(s: FloatArray, t_ns: NDArray[np.int64]) -> FloatArray:
    """ds/dt (N,) m/s: ``numpy.gradient(s, t)``, t in s from the first stamp."""
    if len(s) < 2:
        return np.zeros(len(s))
    t = (t_ns - t_ns[0]).astype(np.float64) * 1e-9
    return np.asarray(np.gradient(s, t), dtype=np.float64)


class GradientSpeed:
    """The speed ds/dt (N,) m/s of ``s`` (m) at the stamps ``t_ns`` (int ns), computed when
    read: rows ``a:b`` read ``s`` and the stamps of rows ``a - 1 : b + 1`` only, so nothing
    per sample is kept. The same floats as `_speed` (``numpy.gradient``) on the whole run:
    central differences inside, one-sided at both ends, numpy's uniform-spacing formula
    when every step of the whole run is the same (decided once, here)."""

    def __init__(self, s: Samples, t_ns: NDArray[np.int64], *, chunk: int | None = None) -> None:
        self.s, self.t_ns = s, t_ns
        self._n = len(s)
        self._h: float | None = None  # the whole run's one step (s), or None
        if self._n >= 2:
            step = chunk_size(chunk)
            first = self._t(0, 2)[1]
            uniform = True
            for a in range(0, self._n - 1, step):  # numpy: (diff(t) == diff(t)[0]).all()
                if not np.all(np.diff(self._t(a, min(a + step + 1, self._n))) == first):
                    uniform = False
                    break
            self._h = float(first) if uniform else None

    def __len__(self) -> int:
        return self._n

    @property
    def shape(self) -> tuple[int]:
        """(N,)."""
        return (self._n,)

    def _t(self, a: int, b: int) -> FloatArray:
        return (self.t_ns[a:b] - self.t_ns[0]).astype(np.float64) * 1e-9

    def _rows(self, a: int, b: int) -> FloatArray:
        """Rows a:b (0 <= a <= b <= N) of ``numpy.gradient(s, t)``."""
        if b <= a:
            return np.zeros(0)
        if self._n < 2:
            return np.zeros(b - a)
        lo, hi = max(a - 1, 0), min(b + 1, self._n)
        f = np.asarray(self.s[lo:hi], dtype=np.float64)
        out = np.empty(hi - lo)
        h = self._h
        if h is not None:  # numpy's steps, in its order of operations
            out[1:-1] = (f[2:] - f[:-2]) / (2.0 * h)
            dx_0 = dx_n = h
        else:
            dx = np.diff(self._t(lo, hi))
            dx1, dx2 = dx[0:-1], dx[1:]
            ca = -(dx2) / (dx1 * (dx1 + dx2))
            cb = (dx2 - dx1) / (dx1 * dx2)
            cc = dx1 / (dx2 * (dx1 + dx2))
            out[1:-1] = ca * f[:-2] + cb * f[1:-1] + cc * f[2:]
            dx_0, dx_n = dx[0], dx[-1]
        if lo == 0:
            out[0] = (f[1] - f[0]) / dx_0
        if hi == self._n:
            out[-1] = (f[-1] - f[-2]) / dx_n
        return out[a - lo : b - lo]

    def __getitem__(self, key: Any) -> Any:
        if isinstance(key, slice):
            a, b, k = key.indices(self._n)
            if k == 1:
                return self._rows(a, max(a, b))
            return np.asarray(self)[key]
        if np.ndim(key) == 0 and not isinstance(key, (bool, np.bool_)):
            i = range(self._n)[int(key)]
            return float(self._rows(i, i + 1)[0])
        return np.asarray(self)[key]

    def __array__(self, dtype: Any = None, copy: Any = None) -> FloatArray:
        out = self._rows(0, self._n)
        return out if dtype is None else out.astype(dtype)


def compute_methods(
    result: ReplayResult,
    track: TrackModel,
    config: PipelineConfig,
    *,
    calibration_scale: float | None = None,
    chunk: int | None = None,
    lazy: bool | None = None,
    spill: Path | None = None,
) -> dict[str, MethodTrajectory]:
    """Every method's trajectory: dead_reckoning, smoothed, rts, filtered (+ calibrated).

    Poses are solved ``chunk`` samples at a time (`bag_reader.chunk_size`); the pose
    covariances (rts, filtered) are a `PoseCovariances`, computed chunk by chunk when the
    output is written. No result depends on ``chunk``. ``lazy`` (default: `lazy_poses`):
    positions and quaternions as `LazyPoses` (solved again by every reader: ~280 B less
    per encoder sample, ~1.2-1.6x the whole job's user CPU), else solved now into arrays;
    with a ``spill`` directory (not lazy) written there chunk by chunk as `spill.SpilledArray`
    files (56 B less in RAM per sample and method, the same numbers)."""
    rec = result.recording
    s_arrays: dict[str, tuple[FloatArray, FloatArray | None, FloatArray | None]] = {
        "dead_reckoning": (smoothing.dead_reckoning(rec, track), None, None),
        "smoothed": (smoothing.paper_smoothing(rec, track), None, None),
    }
    s_rts, var_rts = smoothing.rts_smoother(rec, track, config)
    s_arrays["rts"] = (s_rts, np.sqrt(np.maximum(var_rts, 0.0)), None)
    s_arrays["filtered"] = (result.filtered_s, result.filtered_sigma, result.filtered_speed)
    if calibration_scale is not None:
        s_arrays["calibrated"] = (smoothing.calibrated(rec, track, calibration_scale), None, None)
    off = tuple(float(v) for v in config.base_link_offset)
    solver = PoseSolver(track, wheelbase=config.wheelbase, base_link_offset=off)
    items = {k: v[:2] for k, v in s_arrays.items()}
    if lazy_poses(lazy):  # solved when read (`LazyPoses`), chunk by chunk, by every reader
        poses: dict[str, Any] = _method_poses(solver, config, items, chunk, lazy=True)
    else:  # the second core takes the methods without covariances (nothing big to send back)
        mine = {k: v for k, v in items.items() if v[1] is not None}
        theirs = {k: v for k, v in items.items() if k not in mine}
        child = Background(partial(_method_poses, spill=spill), solver, config, theirs, chunk)
        try:
            poses = _method_poses(solver, config, mine, chunk, spill=spill)
            poses.update(child.result())
        finally:
            child.cancel()
    del items
    kept: dict[str, tuple[Samples, Samples | None, Samples | None]] = dict(s_arrays)
    if spill is not None and not lazy_poses(lazy):
        # s, σ and the live filter's speed on disk too: ~8 B per sample and array less in
        # RAM while the outputs are written (each reader takes a chunk at a time)
        for name in list(kept):
            kept[name] = _spill_samples(Path(spill) / name, *s_arrays.pop(name))
            pos, quat, cov = poses[name]
            s_sp, sigma_sp, _ = kept[name]
            if sigma_sp is not None:
                cov = PoseCovariances(solver, config, s_sp, sigma_sp, chunk=chunk)
            poses[name] = (pos, quat, cov)
    out: dict[str, MethodTrajectory] = {}
    for name, (s_k, sigma_k, speed_k) in kept.items():
        pos, quat, cov = poses[name]
        out[name] = MethodTrajectory(
            name,
            result.stamps_ns,
            s_k,
            sigma_k,
            pos,
            quat,
            cov,
            GradientSpeed(s_k, result.stamps_ns, chunk=chunk) if speed_k is None else speed_k,
        )
    return {m: out[m] for m in METHODS if m in out}


class PoseCovariances:
    """The (N, 6, 6) pose covariances of a trajectory (REP 103 order, earth), computed when
    asked, `chunk_size` samples at a time, from s (m) and its 1σ (m): nothing per sample is
    kept but those two floats. Indexing (an int, a slice or an index array) gives an
    ndarray; ``numpy.asarray`` the whole (N, 6, 6) array (the same numbers, whatever the
    chunk size: each sample's covariance depends on that sample only)."""

    def __init__(
        self,
        solver: PoseSolver,
        config: PipelineConfig,
        s: Samples,
        sigma: Samples,
        *,
        chunk: int | None = None,
    ) -> None:
        self.solver = solver
        # (spilled `s` and σ stay on disk: each chunk is read when computed)
        self.s = s if isinstance(s, SpilledArray) else np.asarray(s, dtype=float)
        self.sigma = sigma if isinstance(sigma, SpilledArray) else np.asarray(sigma, dtype=float)
        self.chunk = chunk_size(chunk)
        self._ms = model_sigmas(
            solver.track,
            cross_track_sigma=config.cross_track_sigma,
            orientation_sigma=config.orientation_sigma,
        )

    def __len__(self) -> int:
        return len(self.s)

    @property
    def shape(self) -> tuple[int, int, int]:
        """(N, 6, 6)."""
        return (len(self.s), 6, 6)

    def _compute(self, s: FloatArray, sigma: FloatArray) -> FloatArray:
        out = np.empty((len(s), 6, 6))
        off = np.asarray(self.solver.offset, dtype=float)
        for a in range(0, len(s), self.chunk):
            b = a + self.chunk
            poses = self.solver.solve_batch(s[a:b], clamp=True)
            out[a:b] = pose_covariance(
                poses.tangents,
                sigma[a:b] ** 2,
                cross_track_sigma=self._ms.cross_track,
                orientation_sigma=self._ms.orientation,
                rotation=poses.rotations,
                offset_world=poses.rotations @ off if self.solver.has_offset else None,
            )
        return out

    def __getitem__(self, key: int | slice | NDArray[np.integer[Any]]) -> FloatArray:
        if isinstance(key, (int, np.integer)):
            k = range(len(self.s))[int(key)]
            return self._compute(self.s[k : k + 1], self.sigma[k : k + 1])[0]
        return self._compute(self.s[key], self.sigma[key])

    def __array__(self, dtype: Any = None, copy: Any = None) -> FloatArray:
        out = self._compute(np.asarray(self.s), np.asarray(self.sigma))
        return out if dtype is None else out.astype(dtype)

    def reshape(self, *shape: int) -> FloatArray:
        """``numpy.asarray(self).reshape(*shape)``."""
        return np.asarray(self).reshape(*shape)


class LazyPoses:
    """The (N, 3) ECEF positions (m) or (N, 4) xyzw quaternions of a trajectory, solved from
    s (m) when asked, `chunk_size` samples at a time: nothing per sample is kept but s.
    Indexing (an int, a slice, an index or boolean array, or such a key then columns) gives
    an ndarray; ``numpy.asarray`` the whole array (the same numbers whatever the chunk:
    each sample's pose depends on that sample only). The last slice asked is kept, so a
    writer taking a chunk's positions then its quaternions solves it once."""

    def __init__(
        self, solver: PoseSolver, s: FloatArray, what: str, cache: list[Any], chunk: int
    ) -> None:
        self.solver, self.s, self.what, self.chunk = solver, s, what, chunk
        self._cache = cache  # shared by the positions and quaternions of one trajectory
        self.width = 3 if what == "positions" else 4

    def __len__(self) -> int:
        return len(self.s)

    @property
    def shape(self) -> tuple[int, int]:
        """(N, 3) or (N, 4)."""
        return (len(self.s), self.width)

    @property
    def T(self) -> FloatArray:  # noqa: N802 (numpy's name)
        """``numpy.asarray(self).T``."""
        return np.asarray(self).T

    def solve(self, s: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(positions, quaternions) at ``s`` (m), solved ``chunk`` samples at a time."""
        n = len(s)
        pos, quat = np.empty((n, 3)), np.empty((n, 4))
        for a in range(0, n, self.chunk):
            poses = self.solver.solve_batch(s[a : a + self.chunk], clamp=True)
            pos[a : a + self.chunk] = poses.positions
            quat[a : a + self.chunk] = poses.quaternions
        return pos, quat

    def _rows(self, key: Any) -> FloatArray:
        if isinstance(key, slice):
            k = ("slice", *key.indices(len(self.s)))
            if self._cache and self._cache[0] == k:
                got = self._cache[1]
            else:
                got = self.solve(self.s[key])
                if len(got[0]) <= self.chunk:  # (a whole array is not kept)
                    self._cache[:] = [k, got]
        else:
            got = self.solve(np.atleast_1d(self.s[key]))
        return got[0] if self.what == "positions" else got[1]

    def __getitem__(self, key: Any) -> FloatArray:
        rest: tuple[Any, ...] = ()
        if isinstance(key, tuple):
            key, rest = key[0], key[1:]
        if isinstance(key, (int, np.integer)):
            k = range(len(self.s))[int(key)]
            out = self._rows(slice(k, k + 1))[0]
        else:
            out = self._rows(key)
        if not rest:
            return out
        return out[(slice(None), *rest)] if out.ndim == 2 else out[rest]

    def __array__(self, dtype: Any = None, copy: Any = None) -> FloatArray:
        out = self._rows(slice(None))
        return out if dtype is None else out.astype(dtype)

    def reshape(self, *shape: int) -> FloatArray:
        """``numpy.asarray(self).reshape(*shape)``."""
        return np.asarray(self).reshape(*shape)


LAZY_ENV = "RAIL_LOCALIZATION_LAZY_POSES"


def lazy_poses(lazy: bool | None = None) -> bool:
    """Whether the methods' poses are `LazyPoses`: ``lazy`` if given, else the environment
    variable ``RAIL_LOCALIZATION_LAZY_POSES`` ("1": lazy; "0", unset or empty: arrays)."""
    if lazy is not None:
        return bool(lazy)
    text = os.environ.get(LAZY_ENV, "").strip()
    if text not in ("", "0", "1"):
        raise ValueError(f"environment variable {LAZY_ENV}: expected 0 or 1, got {text!r}")
    return text == "1"


def _method_poses(
    solver: PoseSolver,
    config: PipelineConfig,
    items: Mapping[str, tuple[FloatArray, FloatArray | None]],
    chunk: int | None = None,
    *,
    lazy: bool = False,
    spill: Path | None = None,
) -> dict[str, tuple[Any, Any, PoseCovariances | None]]:
    """Per method (s, 1σ or None): positions, quaternions (arrays solved now, ``chunk``
    samples at a time, or with ``lazy`` `LazyPoses`, or with ``spill`` `spill.SpilledArray`
    files ``<spill>/<method>_positions.npy`` / ``_quaternions.npy`` written chunk by chunk)
    and (with σ) the pose covariances (`PoseCovariances`, computed when written)."""
    step = chunk_size(chunk)
    out: dict[str, tuple[Any, Any, PoseCovariances | None]] = {}
    for name, (s, sigma) in items.items():
        s = np.asarray(s, dtype=float)
        cov = None if sigma is None else PoseCovariances(solver, config, s, sigma, chunk=step)
        cache: list[Any] = []
        pos = LazyPoses(solver, s, "positions", cache, step)
        quat = LazyPoses(solver, s, "quaternions", cache, step)
        if lazy:
            out[name] = (pos, quat, cov)
        elif spill is not None:
            out[name] = (*_spilled(solver, s, step, Path(spill) / name), cov)
        else:
            whole = pos.solve(s)
            out[name] = (whole[0], whole[1], cov)
    return out


def _spill_samples(
    stem: Path, s: FloatArray, sigma: FloatArray | None, speed: FloatArray | None
) -> tuple[SpilledArray, SpilledArray | None, SpilledArray | None]:
    """``s``, σ and the speed (each None-able but ``s``) written to ``<stem>_s.npy``,
    ``_sigma.npy`` and ``_speed.npy`` (`spill.spill_array`)."""
    return (
        spill_array(f"{stem}_s.npy", s),
        None if sigma is None else spill_array(f"{stem}_sigma.npy", sigma),
        None if speed is None else spill_array(f"{stem}_speed.npy", speed),
    )


def _spilled(
    solver: PoseSolver, s: FloatArray, step: int, stem: Path
) -> tuple[SpilledArray, SpilledArray]:
    """Positions and quaternions at ``s`` solved ``step`` samples at a time into the files
    ``<stem>_positions.npy`` and ``<stem>_quaternions.npy``."""
    n = len(s)
    pos = SpillWriter(f"{stem}_positions.npy", n, 3)
    quat = SpillWriter(f"{stem}_quaternions.npy", n, 4)
    try:
        for a in range(0, n, step):
            poses = solver.solve_batch(s[a : a + step], clamp=True)
            pos.write(a, poses.positions)
            quat.write(a, poses.quaternions)
    finally:
        out = pos.close(), quat.close()
    return out


def decimate(s: FloatArray, spacing: float, *, max_points: int | None = None) -> NDArray[np.intp]:
    """Indices of samples at least ``spacing`` m of travel apart (first and last kept);
    ``max_points``: the spacing widened so that about that many are kept at most."""
    if len(s) == 0:
        return np.zeros(0, dtype=np.intp)
    travel = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(s)))])
    if max_points is not None:
        spacing = max(spacing, float(travel[-1]) / max(max_points - 2, 1))
    bins = np.floor(travel / spacing).astype(np.int64)
    keep = np.flatnonzero(np.concatenate([[True], bins[1:] != bins[:-1]]))
    if keep[-1] != len(s) - 1:
        keep = np.append(keep, len(s) - 1)
    return keep
