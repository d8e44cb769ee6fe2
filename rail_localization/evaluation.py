"""Score trajectories against ground truth: Fig. 6/7 errors, the model floor, summary.json.

A trajectory is stamps (N,) s, ECEF positions (N, 3) m and quaternions (N, 4) xyzw
(``base_link`` → ``earth``). The truth is interpolated at the estimate's stamps (linear in
position, slerp in rotation); position errors are estimate − truth per ECEF axis and
Euclidean; orientation errors are the roll, pitch, yaw (REP 103, degrees) of
``R_truthᵀ R_est`` and its total rotation angle.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from rail_localization.errors import RailLocalizationError
from rail_localization.spill import SpilledArray

if TYPE_CHECKING:
    from rail_localization.track import TrackModel

FloatArray = NDArray[np.float64]


class EvaluationError(RailLocalizationError):
    """Trajectories that cannot be compared (bad shapes, no common time span)."""


@dataclass(frozen=True)
class Trajectory:
    """Stamped poses: stamps (N,) s, positions (N, 3) ECEF m, quaternions (N, 4) xyzw."""

    stamps: FloatArray
    positions: FloatArray
    quaternions: FloatArray

    @classmethod
    def from_arrays(
        cls, stamps: ArrayLike, positions: ArrayLike, quaternions: ArrayLike, *, name: str = ""
    ) -> Trajectory:
        """Validated trajectory; raises EvaluationError naming ``name`` on bad shapes."""
        t = np.asarray(stamps, dtype=float).reshape(-1)
        what = f"trajectory {name!r}" if name else "trajectory"
        if isinstance(positions, SpilledArray) and isinstance(quaternions, SpilledArray):
            return cls._on_disk(t, positions, quaternions, what)
        p = np.asarray(positions, dtype=float)
        q = np.asarray(quaternions, dtype=float)
        if p.shape != (len(t), 3) or q.shape != (len(t), 4):
            raise EvaluationError(
                f"{what}: expected positions ({len(t)}, 3) and quaternions ({len(t)}, 4), "
                f"got {p.shape} and {q.shape}"
            )
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            raise EvaluationError(f"{what}: non-finite values")
        norm = np.linalg.norm(q, axis=1)
        if len(t) and np.min(norm) < 1e-9:
            raise EvaluationError(f"{what}: zero quaternion")
        return cls(t, p, q / norm[:, None] if len(t) else q)

    def __len__(self) -> int:
        return len(self.stamps)

    @classmethod
    def _on_disk(
        cls, t: FloatArray, positions: SpilledArray, quaternions: SpilledArray, what: str
    ) -> Trajectory:
        """`from_arrays` of poses on disk, checked chunk by chunk: the positions stay a
        `SpilledArray`, the quaternions a `UnitRows` of theirs (normalised when read)."""
        _check_poses(t, positions, quaternions, what, EVAL_LEAF)
        return cls(t, positions, UnitRows(quaternions))  # type: ignore[arg-type]


class UnitRows:
    """Quaternions (N, 4) on disk (a `spill.SpilledArray`) normalised to unit length when
    read: indexing (an int, a slice, an index or boolean array, or such a key then columns)
    gives ``q[key] / |q[key]|`` row by row, the very floats ``q / |q|`` of the whole array
    gives (each row's norm depends on that row only); ``numpy.asarray`` the whole array."""

    def __init__(self, q: SpilledArray) -> None:
        self.q = q

    def __len__(self) -> int:
        return len(self.q)

    @property
    def shape(self) -> tuple[int, ...]:
        """(N, 4)."""
        return self.q.shape

    @property
    def ndim(self) -> int:
        """2."""
        return 2

    def _unit(self, rows: FloatArray) -> FloatArray:
        rows = np.atleast_2d(rows)
        return rows / np.linalg.norm(rows, axis=1)[:, None] if len(rows) else rows

    def __getitem__(self, key: Any) -> FloatArray:
        rest: tuple[Any, ...] = ()
        if isinstance(key, tuple):
            key, rest = key[0], key[1:]
        if isinstance(key, (int, np.integer)):
            out = self._unit(self.q[int(key)])[0]
            return out[rest] if rest else out
        out = self._unit(self.q[key])
        return out[(slice(None), *rest)] if rest else out

    def __array__(self, dtype: Any = None, copy: Any = None) -> FloatArray:
        out = self[slice(None)]
        return out if dtype is None else out.astype(dtype)

    @property
    def T(self) -> FloatArray:  # noqa: N802 (numpy's name)
        """``numpy.asarray(self).T``."""
        return np.asarray(self).T


@dataclass(frozen=True)
class TrajectoryErrors:
    """Errors of an estimate against the truth at the estimate's stamps (in the truth's span)."""

    stamps: FloatArray  # (N,) s
    position: FloatArray  # (N, 3) estimate − truth, ECEF m
    euclidean: FloatArray  # (N,) m
    rpy_deg: FloatArray  # (N, 3) roll, pitch, yaw of R_truthᵀ R_est, deg
    angle_deg: FloatArray  # (N,) total rotation angle of R_truthᵀ R_est, deg
    dropped: int = 0  # estimate samples outside the truth's time span

    def stats(self) -> dict[str, float]:
        """RMS / max / mean figures (m, deg); ``position_rms_m`` etc. as in summary.json."""
        if len(self.stamps) == 0:
            raise EvaluationError("no samples to score")

        def rms(a: FloatArray) -> float:
            return float(np.sqrt(np.mean(np.square(a))))

        out: dict[str, float] = {
            "position_rms_m": rms(self.euclidean),
            "position_max_m": float(np.max(self.euclidean)),
            "orientation_max_deg": float(np.max(self.angle_deg)),
            "orientation_rms_deg": rms(self.angle_deg),
            "position_mean_m": float(np.mean(self.euclidean)),
            "position_final_m": float(self.euclidean[-1]),
        }
        for i, axis in enumerate("xyz"):
            out[f"{axis}_rms_m"] = rms(self.position[:, i])
            out[f"{axis}_max_m"] = float(np.max(np.abs(self.position[:, i])))
        for i, angle in enumerate(("roll", "pitch", "yaw")):
            out[f"{angle}_rms_deg"] = rms(self.rpy_deg[:, i])
            out[f"{angle}_max_deg"] = float(np.max(np.abs(self.rpy_deg[:, i])))
        out["samples"] = float(len(self.stamps))
        out["dropped_samples"] = float(self.dropped)
        return out


def _check_truth(truth: Trajectory) -> None:
    if len(truth) < 2:
        raise EvaluationError(f"ground truth needs >= 2 samples, got {len(truth)}")
    if np.any(np.diff(truth.stamps) <= 0.0):
        raise EvaluationError("ground truth stamps must be strictly increasing")


def interpolate(truth: Trajectory, stamps: ArrayLike) -> Trajectory:
    """``truth`` at ``stamps`` (within its time span): linear positions, slerp rotations."""
    _check_truth(truth)
    t = np.asarray(stamps, dtype=float).reshape(-1)
    t0 = truth.stamps[0]
    if np.any((t < t0) | (t > truth.stamps[-1])):
        raise EvaluationError("stamps outside the ground truth's time span")
    rel = truth.stamps - t0  # relative times keep slerp fractions exact at UNIX epochs
    p = np.column_stack([np.interp(t - t0, rel, truth.positions[:, i]) for i in range(3)])
    q = slerp(rel, truth.quaternions, t - t0)
    return Trajectory(t, p, q.reshape(-1, 4))


def align(estimate: Trajectory, truth: Trajectory) -> tuple[Trajectory, Trajectory, int]:
    """(estimate within the truth's span, truth at its stamps, number of samples dropped)."""
    _check_truth(truth)
    inside = (estimate.stamps >= truth.stamps[0]) & (estimate.stamps <= truth.stamps[-1])
    if not np.any(inside):
        raise EvaluationError(
            "the estimate and the ground truth share no time span "
            f"(estimate {_span(estimate.stamps)}, truth {_span(truth.stamps)})"
        )
    est = Trajectory(
        estimate.stamps[inside], estimate.positions[inside], estimate.quaternions[inside]
    )
    return est, interpolate(truth, est.stamps), int(np.count_nonzero(~inside))


def _span(t: FloatArray) -> str:
    return "empty" if len(t) == 0 else f"[{t[0]:.3f}, {t[-1]:.3f}] s"


def compose_quaternions(p: ArrayLike, q: ArrayLike) -> FloatArray:
    """Hamilton products ``p ⊗ q`` (N, 4) xyzw, unnormalised, of (N, 4) or (1, 4) rows.

    The same arithmetic, in the same order, as scipy's ``Rotation.__mul__`` (so
    ``Rotation.from_quat(compose_quaternions(p, q))`` equals ``Rp * Rq`` bit for bit), as
    plain numpy: scipy 1.17's compiled product costs ~1.5 µs per row, this ~0.1 µs.
    """
    pa, qa = np.broadcast_arrays(np.atleast_2d(p), np.atleast_2d(q))
    px, py, pz, pw = pa.T
    qx, qy, qz, qw = qa.T
    out = np.empty(pa.shape)
    out[:, 0] = pw * qx + qw * px + (py * qz - pz * qy)
    out[:, 1] = pw * qy + qw * py + (pz * qx - px * qz)
    out[:, 2] = pw * qz + qw * pz + (px * qy - py * qx)
    out[:, 3] = pw * qw - px * qx - py * qy - pz * qz
    return out


def slerp(times: ArrayLike, quaternions: ArrayLike, at: ArrayLike) -> FloatArray:
    """Quaternions (N, 4) xyzw at stamps ``at`` (N,) s, slerped between ``quaternions``
    (K, 4) at strictly increasing knots ``times`` (K,) s.

    The steps of ``scipy.spatial.transform.Slerp`` (same knot search, fractions and
    rotation vectors) with the products done by `compose_quaternions`, so the result is
    ``Slerp(times, Rotation.from_quat(quaternions))(at).as_quat()`` bit for bit, faster.
    """
    knots = np.asarray(times, dtype=float).reshape(-1)
    rot = Rotation.from_quat(np.atleast_2d(quaternions))
    if len(rot) < 2 or len(knots) != len(rot):
        raise EvaluationError(
            f"slerp needs >= 2 knots with one quaternion each, got {len(knots)} knots "
            f"and {len(rot)} quaternions"
        )
    q = rot.as_quat()
    rotvecs = Rotation.from_quat(compose_quaternions(rot[:-1].inv().as_quat(), q[1:])).as_rotvec()
    t = np.asarray(at, dtype=float).reshape(-1)
    ind = np.searchsorted(knots, t) - 1
    ind[t == knots[0]] = 0  # the first knot belongs to the first interval
    if np.any((ind < 0) | (ind > len(knots) - 2)):
        raise EvaluationError(f"slerp stamps outside the knots' span {_span(knots)}")
    alpha = (t - knots[ind]) / np.diff(knots)[ind]
    step = Rotation.from_rotvec(rotvecs[ind] * alpha[:, None]).as_quat()
    return Rotation.from_quat(compose_quaternions(q[ind], step)).as_quat()


def rotation_errors(q_truth: ArrayLike, q_est: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Roll, pitch, yaw (N, 3) and total angle (N,) in degrees of ``R_truthᵀ R_est``."""
    return _errors_from_inverse(_inverse(q_truth), q_est)


def _inverse(q_truth: ArrayLike) -> FloatArray:
    """The quaternions (N, 4) xyzw of ``R_truthᵀ``, as `rotation_errors` takes them."""
    return Rotation.from_quat(np.atleast_2d(q_truth)).inv().as_quat()


def _errors_from_inverse(inv_truth: FloatArray, q_est: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """`rotation_errors` from ``R_truthᵀ`` (`_inverse`, shared by the methods of a chunk)."""
    est = Rotation.from_quat(np.atleast_2d(q_est)).as_quat()
    d = Rotation.from_quat(compose_quaternions(inv_truth, est))
    ypr = d.as_euler("ZYX")  # intrinsic z-y'-x'' = REP 103 yaw, pitch, roll
    return np.degrees(ypr[:, ::-1]), np.degrees(d.magnitude())


def trajectory_errors(estimate: Trajectory, truth: Trajectory) -> TrajectoryErrors:
    """Errors of ``estimate`` against ``truth`` interpolated at the estimate's stamps."""
    est, ref, dropped = align(estimate, truth)
    dp = est.positions - ref.positions
    rpy, ang = rotation_errors(ref.quaternions, est.quaternions)
    return TrajectoryErrors(est.stamps, dp, np.linalg.norm(dp, axis=1), rpy, ang, dropped)


def model_floor(
    track: TrackModel,
    truth: Trajectory,
    *,
    wheelbase: float = 1.0,
    base_link_offset: Sequence[float] = (0.0, 0.0, 0.0),
) -> TrajectoryErrors:
    """Errors a perfect along-track estimate would still have on ``track`` (the surveyed model).

    The true front-left contacts (``base_link`` minus its offset) are projected onto the
    model for the best possible ``s``; the model's poses there are scored against the truth.
    """
    from rail_localization.pose import poses_at

    _check_truth(truth)
    off = np.asarray(base_link_offset, dtype=float).reshape(3)
    front = truth.positions - Rotation.from_quat(truth.quaternions).apply(off)
    s = np.atleast_1d(np.asarray(track.project(front), dtype=float))
    p, q = poses_at(track, s, wheelbase=wheelbase, base_link_offset=tuple(off), clamp=True)
    return trajectory_errors(Trajectory(truth.stamps, p, q), truth)


def summary_dict(
    methods: Mapping[str, TrajectoryErrors | Mapping[str, float]],
    model_floor: TrajectoryErrors | float | None,
) -> dict[str, Any]:
    """The contract's summary.json: ``{"methods": {name: stats}, "model_floor_rms_m": m}``.

    ``model_floor`` None gives ``null`` (no model to compare with).
    """
    out: dict[str, Any] = {"methods": {}}
    for name, e in methods.items():
        st = dict(e.stats()) if isinstance(e, TrajectoryErrors) else dict(e)
        for key in ("position_rms_m", "position_max_m", "orientation_max_deg"):
            if key not in st:
                raise EvaluationError(f"method {name!r}: statistics lack {key}")
        out["methods"][str(name)] = {k: _finite(v, f"{name}.{k}") for k, v in st.items()}
    if isinstance(model_floor, TrajectoryErrors):
        floor: float | None = model_floor.stats()["position_rms_m"]
    else:
        floor = None if model_floor is None else float(model_floor)
    out["model_floor_rms_m"] = None if floor is None else _finite(floor, "model_floor_rms_m")
    return out


def _finite(v: Any, what: str) -> float:
    x = float(v)
    if not math.isfinite(x):
        raise EvaluationError(f"{what} is not finite ({x})")
    return x


def write_summary(
    path: str | Path,
    methods: Mapping[str, TrajectoryErrors | Mapping[str, float]],
    model_floor: TrajectoryErrors | float | None,
) -> Path:
    """Write ``summary_dict(...)`` as JSON to ``path`` (parents created)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(summary_dict(methods, model_floor), indent=2) + "\n")
    return p


def format_table(summary: Mapping[str, Any]) -> str:
    """A plain-text accuracy table of a summary dict (one row per method)."""
    head = f"{'method':<16} {'pos RMS m':>10} {'pos max m':>10} {'orient max deg':>15}"
    rows = [head, "-" * len(head)]
    for name, st in summary["methods"].items():
        rows.append(
            f"{name:<16} {st['position_rms_m']:>10.3f} {st['position_max_m']:>10.3f} "
            f"{st['orientation_max_deg']:>15.2f}"
        )
    floor = summary.get("model_floor_rms_m")
    if floor is not None:
        rows.append(f"{'model floor':<16} {floor:>10.3f}")
    return "\n".join(rows)


def method_errors(methods: Mapping[str, Any], ref: Trajectory) -> dict[str, TrajectoryErrors]:
    """`trajectory_errors` of every method (`methods.MethodTrajectory`) against the truth
    ``ref``; the truth is interpolated once, as all methods share the encoder stamps."""
    out: dict[str, TrajectoryErrors] = {}
    shared: tuple[FloatArray, NDArray[np.bool_], Any, int] | None = None
    for name, m in methods.items():
        est = Trajectory.from_arrays(m.stamps, m.positions, m.quaternions, name=name)
        if shared is None or not np.array_equal(est.stamps, shared[0]):
            inside = (est.stamps >= ref.stamps[0]) & (est.stamps <= ref.stamps[-1])
            _, ref_at, dropped = align(est, ref)
            shared = (est.stamps, inside, ref_at, dropped)
        _, inside, ref_at, dropped = shared
        dp = est.positions[inside] - ref_at.positions
        rpy, ang = rotation_errors(ref_at.quaternions, est.quaternions[inside])
        out[name] = TrajectoryErrors(
            est.stamps[inside], dp, np.linalg.norm(dp, axis=1), rpy, ang, dropped
        )
    return out


def model_floor_rms(
    truth: tuple[Any, Any, Any],
    track: TrackModel,
    config: Any,
    *,
    leaf: int | None = None,
) -> float:
    """`model_floor` position RMS (m) of the ground truth (stamps s, positions, quaternions:
    arrays or `spill.SpilledArray`s) on ``track`` for a `pipeline.PipelineConfig`
    (wheelbase, base_link_offset).

    Scored ``leaf`` truth samples at a time (default `EVAL_LEAF`): the leaves of numpy's
    pairwise summation (`pairwise_leaves`), so the float is `model_floor`'s, while only a
    chunk of projections, poses and errors is ever held (the whole-run `model_floor` holds
    ~1 KB per truth sample)."""
    from rail_localization.pose import poses_at

    ref = Trajectory.from_arrays(*truth, name="ground truth")
    _check_truth(ref)
    step = EVAL_LEAF if leaf is None else int(leaf)
    off = np.asarray(config.base_link_offset, dtype=float).reshape(3)
    n = len(ref)
    rel = ref.stamps - ref.stamps[0]
    sums: dict[int, FloatArray] = {}
    for a, b in pairwise_leaves(n, step):
        front = ref.positions[a:b] - Rotation.from_quat(ref.quaternions[a:b]).apply(off)
        s = np.atleast_1d(np.asarray(track.project(front), dtype=float))
        p, _ = poses_at(
            track, s, wheelbase=config.wheelbase, base_link_offset=tuple(off), clamp=True
        )
        # the truth at its own stamps, as `interpolate` gives it (each knot exactly)
        tt = ref.stamps[a:b] - ref.stamps[0]
        at = np.column_stack([np.interp(tt, rel, ref.positions[:, i]) for i in range(3)])
        sums[a] = np.asarray(np.sum(np.square(np.linalg.norm(p - at, axis=1))))
    return float(np.sqrt(pairwise_combine(n, sums, step) / n))


def project_in_chunks(
    track: Any, points: Any, *, stride: int = 1, chunk: int | None = None
) -> FloatArray:
    """``track.project(points[::stride])`` (s, m, of ECEF points (K, 3); an array or a
    `spill.SpilledArray`, read a chunk at a time) ``chunk`` points at a time (default
    `EVAL_LEAF`): the same floats (each point's projection depends on that point only),
    ~190 B per point held only for a chunk, not for the whole run."""
    step = EVAL_LEAF if chunk is None else int(chunk)
    k = max(int(stride), 1)
    n = len(range(0, len(points), k))
    out = np.empty(n)
    for a in range(0, n, step):
        rows = points[a * k : (a + step) * k : k]
        out[a : a + step] = np.atleast_1d(np.asarray(track.project(rows), dtype=float))
    return out


# ------------------------------------------------------- statistics in bounded chunks

EVAL_LEAF = 1 << 15  # largest chunk of samples scored at a time (`method_statistics`)
_PW_MIN = 128  # numpy's pairwise-summation block: leaves must be at least this long


def _pw_split(n: int) -> int:
    """Where numpy's pairwise summation splits ``n`` values (its ``n/2`` rounded to 8)."""
    half = n // 2
    return half - half % 8


def pairwise_leaves(n: int, leaf: int = EVAL_LEAF) -> list[tuple[int, int]]:
    """The [start, stop) ranges at which numpy's pairwise summation of ``n`` values stops
    splitting below ``leaf`` (>= 128): summing each with numpy and adding them back as
    `pairwise_combine` does gives the very float ``numpy.sum`` gives on the whole."""
    out: list[tuple[int, int]] = []
    todo = [(0, n)]
    while todo:
        start, m = todo.pop()
        if m <= max(leaf, _PW_MIN):
            out.append((start, start + m))
        else:
            h = _pw_split(m)
            todo += [(start + h, m - h), (start, h)]
    return out


def pairwise_combine(
    n: int, sums: Mapping[int, FloatArray], leaf: int = EVAL_LEAF, start: int = 0
) -> FloatArray:
    """The sums of the `pairwise_leaves` ranges (keyed by start) added in numpy's order."""
    if n <= max(leaf, _PW_MIN):
        return sums[start]
    h = _pw_split(n)
    return pairwise_combine(h, sums, leaf, start) + pairwise_combine(n - h, sums, leaf, start + h)


_SQ = 9  # squared series summed: euclidean, angle, x, y, z, roll, pitch, yaw; and euclidean


def _leaf_sums(e: TrajectoryErrors) -> tuple[FloatArray, FloatArray]:
    """(sums of the squares and of the Euclidean error, maxima) of one chunk of errors."""
    cols = [e.euclidean, e.angle_deg, *e.position.T, *e.rpy_deg.T]
    sums = np.array([np.sum(np.square(c)) for c in cols] + [np.sum(e.euclidean)])
    maxima = np.array(
        [np.max(e.euclidean), np.max(e.angle_deg)] + [np.max(np.abs(c)) for c in cols[2:]]
    )
    return sums, maxima


def _stats_from(
    n: int, sums: FloatArray, maxima: FloatArray, final: float, dropped: int
) -> dict[str, float]:
    """`TrajectoryErrors.stats` from the whole run's sums (see `_leaf_sums`)."""
    mean = sums / n
    rms = np.sqrt(mean[:8])
    out: dict[str, float] = {
        "position_rms_m": float(rms[0]),
        "position_max_m": float(maxima[0]),
        "orientation_max_deg": float(maxima[1]),
        "orientation_rms_deg": float(rms[1]),
        "position_mean_m": float(mean[8]),
        "position_final_m": float(final),
    }
    for i, axis in enumerate("xyz"):
        out[f"{axis}_rms_m"] = float(rms[2 + i])
        out[f"{axis}_max_m"] = float(maxima[2 + i])
    for i, angle in enumerate(("roll", "pitch", "yaw")):
        out[f"{angle}_rms_deg"] = float(rms[5 + i])
        out[f"{angle}_max_deg"] = float(maxima[5 + i])
    out["samples"] = float(n)
    out["dropped_samples"] = float(dropped)
    return out


def _checked_pose_rows(m: Any, name: str, rows: NDArray[np.intp]) -> tuple[FloatArray, FloatArray]:
    """Positions and unit quaternions of ``m`` at ``rows`` (as `Trajectory.from_arrays`)."""
    p = np.asarray(m.positions[_rows_key(rows)], dtype=float)
    q = np.asarray(m.quaternions[_rows_key(rows)], dtype=float)
    return p, q / np.linalg.norm(q, axis=1)[:, None]


def _rows_key(rows: NDArray[np.intp]) -> NDArray[np.intp] | slice:
    """``rows`` as a slice when contiguous (one read, one pose solve), else as they are."""
    if len(rows) and rows[-1] - rows[0] == len(rows) - 1:
        return slice(int(rows[0]), int(rows[-1]) + 1)
    return rows


class Stamps:
    """The stamps (N,) s of a method read a slice at a time. A `methods.MethodTrajectory`'s
    come from its int ``stamps_ns`` (its ``stamps`` converts them element by element, so a
    slice here is the very floats of that slice of ``stamps``): no whole float copy is
    made; any other method's ``stamps`` are taken as an array."""

    def __init__(self, m: Any) -> None:
        from rail_localization.methods import MethodTrajectory

        self.ns: NDArray[np.int64] | None = None
        self.t: FloatArray | None = None
        if isinstance(m, MethodTrajectory):
            self.ns = np.asarray(m.stamps_ns).reshape(-1)
        else:
            self.t = np.asarray(m.stamps, dtype=float).reshape(-1)

    def __len__(self) -> int:
        return len(self.ns) if self.ns is not None else len(self.t)  # type: ignore[arg-type]

    def __getitem__(self, key: Any) -> FloatArray:
        if self.t is not None:
            return self.t[key]
        assert self.ns is not None
        return np.asarray(self.ns[key], dtype=np.float64) * 1e-9

    def finite(self) -> bool:
        """Whether every stamp is finite (int nanoseconds always are)."""
        return self.t is None or bool(np.all(np.isfinite(self.t)))

    def same(self, other: Stamps) -> bool:
        """Whether both hold the same stamps (compared as ints where both have them)."""
        if len(self) != len(other):
            return False
        if self.ns is not None and other.ns is not None:
            return self.ns is other.ns or bool(np.array_equal(self.ns, other.ns))
        return bool(np.array_equal(self[:], other[:]))


@dataclass(frozen=True)
class InsideRows:
    """The rows of a method's samples inside the truth's time span, in order: ``count``
    rows from ``first`` (contiguous, nothing per sample held) or the rows ``idx``."""

    count: int
    first: int = 0
    idx: NDArray[np.intp] | None = None

    def rows(self, a: int, b: int) -> NDArray[np.intp]:
        """The method's rows of inside samples ``a:b``."""
        if self.idx is not None:
            return self.idx[a:b]
        return np.arange(self.first + a, self.first + min(b, self.count), dtype=np.intp)

    def take(self, k: NDArray[np.intp]) -> NDArray[np.intp]:
        """The method's rows of inside samples ``k`` (indices into the inside samples)."""
        k = np.asarray(k, dtype=np.intp)
        return self.idx[k] if self.idx is not None else self.first + k

    def span(self, stamps: Stamps) -> tuple[float, float] | None:
        """The first and last inside stamps (s), None when there is none."""
        if self.count == 0:
            return None
        last = self.rows(self.count - 1, self.count)
        return float(stamps[self.rows(0, 1)][0]), float(stamps[last][0])


def inside_rows(stamps: Stamps, ref: Trajectory, leaf: int = EVAL_LEAF) -> InsideRows:
    """The samples of ``stamps`` within the span of the truth ``ref`` (inclusive), found
    ``leaf`` stamps at a time (the rows listed, in a second pass, only when not one run)."""
    t0, t1 = ref.stamps[0], ref.stamps[-1]

    def hits() -> Iterator[NDArray[np.intp]]:
        for a in range(0, len(stamps), leaf):
            t = stamps[a : a + leaf]
            yield a + np.flatnonzero((t >= t0) & (t <= t1))

    count, first, last = 0, -1, -1
    for hit in hits():
        if len(hit):
            first = int(hit[0]) if first < 0 else first
            last = int(hit[-1])
            count += len(hit)
    if count == 0 or last - first + 1 == count:
        return InsideRows(count, max(first, 0))
    return InsideRows(count, idx=np.concatenate(list(hits())).astype(np.intp))


def _check_poses(
    t: FloatArray | Stamps, positions: Any, quaternions: Any, what: str, leaf: int
) -> None:
    """The checks of `Trajectory.from_arrays` on poses read ``leaf`` rows at a time (arrays,
    `SpilledArray`s or `methods.LazyPoses`): shapes (N, 3) and (N, 4) for N stamps ``t``,
    finite values, no zero quaternion; EvaluationError naming ``what``."""
    n = len(t)
    p_shape, q_shape = np.shape(positions), np.shape(quaternions)
    if p_shape != (n, 3) or q_shape != (n, 4):
        raise EvaluationError(
            f"{what}: expected positions ({n}, 3) and quaternions ({n}, 4), "
            f"got {p_shape} and {q_shape}"
        )
    finite = t.finite() if isinstance(t, Stamps) else bool(np.all(np.isfinite(t)))
    least = np.inf
    for a in range(0, n, leaf):
        p = np.asarray(positions[a : a + leaf], dtype=float)
        q = np.asarray(quaternions[a : a + leaf], dtype=float)
        finite = finite and bool(np.all(np.isfinite(p)) and np.all(np.isfinite(q)))
        least = min(least, float(np.min(np.linalg.norm(q, axis=1))))
    if not finite:
        raise EvaluationError(f"{what}: non-finite values")
    if n and least < 1e-9:
        raise EvaluationError(f"{what}: zero quaternion")


def _checked_inside(
    m: Any, name: str, ref: Trajectory, leaf: int, stamps: Stamps | None = None
) -> tuple[Stamps, InsideRows]:
    """The stamps of method ``m`` and its samples inside the truth's span, its poses checked
    as `Trajectory.from_arrays` checks them (EvaluationError naming ``name``; also when no
    sample is inside). ``stamps``: the method's, when already read."""
    st = Stamps(m) if stamps is None else stamps
    _check_poses(st, m.positions, m.quaternions, f"trajectory {name!r}", leaf)
    return st, _inside_or_raise(st, ref, leaf)


def _inside_or_raise(st: Stamps, ref: Trajectory, leaf: int) -> InsideRows:
    inside = inside_rows(st, ref, leaf)
    if inside.count == 0:
        t = st[:]
        raise EvaluationError(
            "the estimate and the ground truth share no time span "
            f"(estimate {_span(t)}, truth {_span(ref.stamps)})"
        )
    return inside


def _check_truth_chunked(truth: Trajectory, leaf: int) -> None:
    """`_check_truth` with the stamps' differences taken ``leaf`` at a time."""
    n = len(truth)
    if n < 2:
        raise EvaluationError(f"ground truth needs >= 2 samples, got {n}")
    for a in range(0, n - 1, leaf):
        if np.any(np.diff(truth.stamps[a : a + leaf + 1]) <= 0.0):
            raise EvaluationError("ground truth stamps must be strictly increasing")


def method_statistics(
    methods: Mapping[str, Any],
    ref: Trajectory,
    *,
    visit: Any = None,
    leaf: int = EVAL_LEAF,
) -> dict[str, dict[str, float]]:
    """``{name: method_errors(methods, ref)[name].stats()}`` — the same floats — scored
    ``leaf`` samples at a time, so only a chunk of errors is ever held: the chunks are the
    leaves of numpy's pairwise summation (`pairwise_leaves`), their sums added back in its
    order. Methods with the same stamps are scored together, chunk by chunk, on one
    interpolation of the truth per chunk. ``visit(name, errors, n)``: called with every
    chunk's `TrajectoryErrors` (``n``: the method's samples inside the truth's span), each
    method's chunks in order (those of methods sharing their stamps interleaved), e.g. to
    keep what a plot needs."""
    _check_truth_chunked(ref, leaf)
    # (stamps, inside rows, names): methods of equal stamps share the truth at them
    groups: list[tuple[Stamps, InsideRows, list[str]]] = []
    for name, m in methods.items():
        st = Stamps(m)
        _check_poses(st, m.positions, m.quaternions, f"trajectory {name!r}", leaf)
        for g in groups:
            if g[0].same(st):
                g[2].append(name)
                break
        else:
            groups.append((st, _inside_or_raise(st, ref, leaf), [name]))
    found: dict[str, dict[str, float]] = {}
    for st, inside, names in groups:
        n = inside.count
        sums: dict[str, dict[int, FloatArray]] = {k: {} for k in names}
        maxima = {k: np.full(8, -np.inf) for k in names}
        final = dict.fromkeys(names, 0.0)
        for a, b in pairwise_leaves(n, leaf):
            rows = inside.rows(a, b)
            t = st[_rows_key(rows)]
            tt = t - ref.stamps[0]
            knots = _knots(ref.stamps, t, tt)
            r = ref.stamps[knots] - ref.stamps[0]
            ref_p = _truth_positions(ref, r, tt, knots)
            inv_q = _inverse(slerp(r, ref.quaternions[knots], tt))
            for name in names:
                e = _errors_at(methods[name], name, t, rows, ref_p, inv_q)
                sums[name][a], mx = _leaf_sums(e)
                maxima[name] = np.maximum(maxima[name], mx)
                final[name] = float(e.euclidean[-1])
                if visit is not None:
                    visit(name, e, n)
        for name in names:
            total = pairwise_combine(n, sums[name], leaf)
            dropped = len(st) - n
            found[name] = _stats_from(n, total, maxima[name], final[name], dropped)
    return {name: found[name] for name in methods}


def _knots(stamps: FloatArray, t: FloatArray, tt: FloatArray) -> slice:
    """The truth samples around stamps ``t`` (s; ``tt``: the same from the truth's first,
    ``t - stamps[0]``) of the truth's ``stamps``: from the last one before the earliest
    stamp (a stamp on a knot takes the interval ending there, as the whole slerp does) to
    the first one at or after the latest, found on ``rel = stamps - stamps[0]`` as
    `interpolate` compares them (`_count_below`). np.interp and the slerp use the two knots
    around a stamp only, so they give the same floats on these as on the whole truth (read
    a chunk at a time when the truth is on disk)."""
    n = len(stamps)
    lo = max(_count_below(stamps, float(np.min(t)), float(np.min(tt))) - 1, 0)
    hi = min(_count_below(stamps, float(np.max(t)), float(np.max(tt))) + 1, n)
    return slice(min(lo, hi - 2), hi)


def _count_below(stamps: FloatArray, x: float, x_rel: float) -> int:
    """``searchsorted(stamps - stamps[0], x_rel)`` (the knots ``rel`` below ``x_rel``, with
    ``x_rel = x - stamps[0]`` in floats) without the whole ``rel``: ``x - stamps[0]`` keeps
    the order of ``x`` but may round unequal stamps to one value, so the count from the
    stamps below ``x`` is corrected on the few just below it."""
    t0 = stamps[0]
    c = int(np.searchsorted(stamps, x, side="left"))
    w = 4
    while True:
        a = max(c - w, 0)
        r = stamps[a:c] - t0
        if a == 0 or (len(r) and r[0] < x_rel):  # every knot before a is below too
            return a + int(np.count_nonzero(r < x_rel))
        w *= 4


def _truth_positions(ref: Trajectory, r: FloatArray, tt: FloatArray, knots: slice) -> FloatArray:
    """The truth's positions (K, 3) ECEF m at ``tt`` (s from its first), as `interpolate`
    (``r``: the ``knots``' stamps from the truth's first)."""
    p = np.asarray(ref.positions[knots], dtype=float)
    return np.column_stack([np.interp(tt, r, p[:, i]) for i in range(3)])


def _errors_at(
    m: Any,
    name: str,
    t: FloatArray,
    rows: NDArray[np.intp],
    ref_p: FloatArray,
    inv_q: FloatArray,
) -> TrajectoryErrors:
    """`trajectory_errors` of method ``m`` at ``rows`` (stamps ``t`` s, inside the truth's
    span) against the truth there (positions ``ref_p``, inverse rotations ``inv_q``:
    `_inverse` of its quaternions)."""
    p, q = _checked_pose_rows(m, name, rows)
    dp = p - ref_p
    rpy, ang = _errors_from_inverse(inv_q, q)
    return TrajectoryErrors(t, dp, np.linalg.norm(dp, axis=1), rpy, ang, 0)


def position_errors(
    m: Any, ref: Trajectory, *, name: str = "", leaf: int = EVAL_LEAF
) -> tuple[InsideRows, Iterator[FloatArray]]:
    """The Euclidean position errors (m) of method ``m`` against the truth ``ref``, chunk
    by chunk: (its samples inside the truth's span, an iterator of the errors of those
    samples in order). The very floats `method_statistics` scores as ``euclidean`` (the
    same chunks, the same interpolation), with no rotation or slerp computed. The method
    is checked as there (EvaluationError naming ``name``) before this returns."""
    _check_truth_chunked(ref, leaf)
    st, inside = _checked_inside(m, name, ref, leaf)

    def chunks() -> Iterator[FloatArray]:
        for a, b in pairwise_leaves(inside.count, leaf):
            rows = inside.rows(a, b)
            t = st[_rows_key(rows)]
            tt = t - ref.stamps[0]
            knots = _knots(ref.stamps, t, tt)
            ref_p = _truth_positions(ref, ref.stamps[knots] - ref.stamps[0], tt, knots)
            p = np.asarray(m.positions[_rows_key(rows)], dtype=float)
            yield np.linalg.norm(p - ref_p, axis=1)

    return inside, chunks()
