"""Along-track fixes from the track's own shape: encoder curvature (and gyro yaw) matching.

The two front wheels roll on rails ``b`` apart, so the difference of their distances grows
by ``(right_rate(s) − 1)·ds`` (≈ b·κ·ds): the cumulative right − left difference over a
window of travel is a signature of where the trolley is. A z gyro adds the body yaw
``∫ v·κ dt``. :class:`ShapeMatcher` collects both per ``node_spacing`` m of travel, and over
a window (``window`` m) finds the along-track offset ``δ`` of the window against the model
(``TrackModel.right_s`` and the model's body yaw from :func:`pose.poses_at`) by generalised
least squares on a grid of offsets within ``search_sigmas`` × the current σ of ``s``:

* encoder rows (at the nodes): ``y_j = off_seg + (G(s_j+δ) − …) + α·D_j + e_j`` with
  ``G(s) = right_s(s) − s``, one free offset per slip-free segment (a slip breaks the
  cumulative sum: slip episodes are excluded and cannot bias), ``α`` the right/left wheel
  scale ratio − 1 (prior from a recursive estimate, :attr:`ShapeMatcher.ratio`), ``e_j``
  bounded noise of σ ``differential_sigma`` (sensor and model);
* gyro rows (per node interval): ``Δψ_k = Ψ(s_k+δ) − Ψ(s_{k−1}+δ) + β·Δt_k + e_k`` with
  the gyro bias ``β`` (prior from standstill and a recursive estimate), white ``e_k`` of
  variance ``arw²·Δt + yaw_model_sigma²``.

The cost ``J(δ)`` is −2 log-likelihood with the nuisances profiled out; its differences are
divided by ``variance_inflation`` (the noise of neighbouring nodes is correlated, J assumes
it white). A fix is emitted only where the signature is unambiguous: a clear minimum (not
flat: ``max J − min J ≥ gap``), away from the search edges, no second local minimum within
``gap`` of the best, a σ below ``max_sigma_fraction`` × the current σ, and a best cost per
degree of freedom below ``max_cost_per_dof`` (above it the noise is larger than modelled
and the σ would lie). Its variance is the likelihood's second moment around the best
offset (× ``variance_inflation``) plus the scale uncertainty carried from the window's
information centroid to the current position. After a fix the window restarts, so
successive fixes use disjoint data (independent errors).

Units: m, rad, s. ROS-free.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from rail_localization.errors import RailLocalizationError
from rail_localization.track import TrackModel

FloatArray = NDArray[np.float64]
TABLE_STEP = 0.1  # m, model tables (linear interpolation error < 1e-6 m)


class ShapeMatchingError(RailLocalizationError):
    """A shape-matching parameter or input out of range."""


@dataclass(frozen=True, kw_only=True)
class ShapeConfig:
    """Matcher parameters (m, rad, s)."""

    window: float = 500.0  # m, longest window of travel matched at once
    min_window: float = 100.0  # m, shortest window
    ripe_ratio: float = 0.97  # emit when a longer window improves σ by less than this
    node_spacing: float = 10.0  # m of travel between signature nodes
    search_sigmas: float = 3.0  # search ± this × σ(s)
    min_search: float = 2.0  # m, smallest search half-width
    coarse_points: int = 400  # offsets on the coarse grid (at least `coarse_step` apart)
    coarse_step: float = 0.05  # m
    differential_sigma: float = 0.003  # m, bounded noise of the right − left difference
    ratio_sigma: float = 3e-3  # prior 1σ of the right/left scale ratio − 1
    ratio_walk: float = 2e-7  # its random walk, 1/√m
    gyro_arw: float = 4.4e-5  # rad/√s
    gyro_bias_sigma: float = 2e-4  # rad/s, prior 1σ of the bias
    gyro_bias_walk: float = 1e-7  # rad/s/√s
    yaw_model_sigma: float = 3e-4  # rad per node interval: model yaw error
    gap: float = 25.0  # flatness and second-minimum margin, in J / variance_inflation
    variance_inflation: float = 2.0  # neighbouring nodes' noise is correlated
    max_sigma_fraction: float = 0.7  # a fix must be this much sharper than the prior
    max_cost_per_dof: float = 1.5  # best J per degree of freedom: above, the noise is larger
    use_encoders: bool = True
    use_imu: bool = True  # use gyro increments when given

    def validate(self) -> None:
        """Raise ShapeMatchingError naming the first bad parameter."""
        for name in (
            "window",
            "node_spacing",
            "search_sigmas",
            "min_search",
            "coarse_step",
            "differential_sigma",
            "ratio_sigma",
            "gyro_arw",
            "gyro_bias_sigma",
            "yaw_model_sigma",
            "gap",
            "variance_inflation",
            "max_sigma_fraction",
            "max_cost_per_dof",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ShapeMatchingError(f"shape matching: {name} must be > 0, got {v}")
        if not 4 * self.node_spacing <= self.min_window <= self.window:
            raise ShapeMatchingError(
                "shape matching: need 4 × node_spacing <= min_window <= window"
            )
        if self.coarse_points < 20:
            raise ShapeMatchingError("shape matching: coarse_points must be >= 20")


@dataclass(frozen=True)
class ImuIncrement:
    """Gyro z (body up) integrated over one encoder interval: ``yaw`` rad over ``dt`` s."""

    yaw: float
    dt: float


@dataclass(frozen=True)
class ShapeFix:
    """An along-track fix of the current ``s`` (m) with ``variance`` (m²)."""

    s: float
    variance: float
    offset: float  # m, s − the estimate it was matched around
    gap: float  # (J of the second-best minimum − J of the best) / variance_inflation
    nodes: int  # encoder nodes used
    intervals_imu: int  # gyro intervals used
    distance: float  # m from the window's information centroid to now
    sigma_match: float = math.nan  # m, 1σ of the match alone (without the scale term)
    cost_per_dof: float = math.nan  # best J / (rows − parameters): ≈ 1 if the noise model fits

    @property
    def sigma(self) -> float:
        """1σ, m."""
        return math.sqrt(self.variance)


@dataclass
class _Interval:
    d0: float  # cumulative travel coordinate D at its start, m
    d1: float
    diff: float  # Σ (d_right − d_left), m
    enc_ok: bool
    yaw: float
    dt: float
    imu_ok: bool


@dataclass
class _Scalar:
    """A scalar random-walk Kalman state."""

    x: float
    p: float
    n: int = field(default=0)

    def update(self, z: float, var: float) -> None:
        k = self.p / (self.p + var)
        self.x += k * (z - self.x)
        self.p *= 1.0 - k
        self.n += 1


class _Ratio:
    """Right/left wheel scale ratio − 1 (``α``) from the cumulative right − left difference.

    ``Y(D) = o + α·(D − D_ref) + G(s(D)) + e`` with a bounded ``e``: a 2-state Kalman filter
    on ``[o, α]``; a slip restarts ``o`` (the cumulative sum jumps) and keeps ``α``.
    """

    def __init__(self, sigma: float) -> None:
        self.x = np.zeros(2)
        self.P = np.diag([1.0, sigma**2])
        self.y = 0.0
        self.d_ref: float | None = None

    @property
    def alpha(self) -> float:
        """Estimated ratio − 1."""
        return float(self.x[1])

    @property
    def variance(self) -> float:
        """Variance of α."""
        return float(self.P[1, 1])

    def restart(self) -> None:
        """A break of the cumulative difference (slip): the offset is unknown again."""
        self.d_ref = None

    def update(self, d: float, diff: float, g: float, var: float, walk: float) -> None:
        """Node at travel ``d`` (m) after an interval of difference ``diff`` (m); ``g`` = G(s)."""
        self.y += diff
        if self.d_ref is None:  # new segment: offset from this node, α kept
            self.d_ref = d
            self.x[0] = self.y - g
            self.P[0, 0] = var
            self.P[0, 1] = self.P[1, 0] = 0.0
            return
        self.P[1, 1] += walk
        h = np.array([1.0, d - self.d_ref])
        s = float(h @ self.P @ h) + var
        k = self.P @ h / s
        self.x += k * (self.y - g - float(h @ self.x))
        self.P -= np.outer(k, h @ self.P)


class ShapeMatcher:
    """Online shape matcher: feed every encoder update, get occasional :class:`ShapeFix`.

    ``track``: the model; ``wheelbase`` (m) for the model's body yaw (only with the gyro).
    """

    def __init__(
        self, track: TrackModel, config: ShapeConfig | None = None, *, wheelbase: float = 1.0
    ) -> None:
        self.config = config if config is not None else ShapeConfig()
        self.config.validate()
        self.track = track
        self.wheelbase = float(wheelbase)
        lo = min(self.wheelbase + 0.05, 0.5 * track.length)
        n = max(2, int((track.length - lo) / TABLE_STEP) + 1)
        self._grid = np.linspace(lo, track.length, n)
        self._g = np.asarray(track.right_s(self._grid), dtype=float) - self._grid
        self._psi: FloatArray | None = None
        c = self.config
        self.ratio = _Ratio(c.ratio_sigma)
        self.bias = _Scalar(0.0, c.gyro_bias_sigma**2)
        self._intervals: list[_Interval] = []
        self._D = 0.0
        self._acc = [0.0, 0.0, 0.0, 0.0, 0.0]  # travel, diff, yaw, dt, |travel|
        self._acc_slip = False
        self._acc_imu = True
        self._acc_d0 = 0.0
        self._invalidate_next = False
        self._zupt = [0.0, 0.0]
        self._pending: ShapeFix | None = None
        # right/left rail-length ratio − 1 (≈ gauge × κ) measured over the last node
        # interval, the wheel ratio removed; NaN after a slip
        self.measured_rate = math.nan
        self.intervals = 0  # node intervals closed so far
        self.last_reason = "collecting"
        self.attempts = 0
        self.fixes = 0

    # ------------------------------------------------------------ model tables

    def _psi_table(self) -> FloatArray:
        if self._psi is None:
            from rail_localization.pose import poses_at

            _, q = poses_at(self.track, self._grid, wheelbase=self.wheelbase, clamp=True)
            r = Rotation.from_quat(q)
            rel = (r[:-1].inv() * r[1:]).as_rotvec()[:, 2]
            self._psi = np.concatenate([[0.0], np.cumsum(rel)])
        return self._psi

    def model_difference(self, s: ArrayLike) -> FloatArray:
        """``right_s(s) − s`` (m) of the model at ``s`` (table, linear)."""
        return np.interp(np.asarray(s, dtype=float), self._grid, self._g)

    def model_yaw(self, s: ArrayLike) -> FloatArray:
        """Cumulative body yaw (rad) of the model's pose at ``s`` (0 at the table start)."""
        return np.interp(np.asarray(s, dtype=float), self._grid, self._psi_table())

    # ------------------------------------------------------------ online

    def reset(self) -> None:
        """Forget the window (e.g. after a re-initialisation); keeps the ratio and bias."""
        self._intervals.clear()
        self._pending = None
        self._acc = [0.0, 0.0, 0.0, 0.0, 0.0]
        self._acc_d0 = self._D
        self._acc_slip = False
        self._acc_imu = True

    def update(
        self,
        s_est: float,
        sigma_s: float,
        d_left: float,
        d_right: float,
        slip: bool = False,
        imu: ImuIncrement | None = None,
        *,
        d: float | None = None,
        scale: float = 1.0,
        sigma_scale: float = 0.0,
    ) -> ShapeFix | None:
        """One encoder update.

        ``s_est``, ``sigma_s``: the along-track estimate after this increment and its 1σ (m);
        ``d_left``, ``d_right``: the raw measured wheel increments (m, each on its own rail,
        not mapped by ``right_rate``); ``slip``: the update was flagged as slip; ``d``: the
        combined left-rail increment the filter integrated (default ``d_left``); ``scale``,
        ``sigma_scale``: the filter's encoder scale and its 1σ; ``imu``: the gyro yaw over
        the same interval. Returns a fix of ``s_est``'s time, or None.
        """
        c = self.config
        inc = d_left if d is None else d
        if not all(math.isfinite(v) for v in (s_est, sigma_s, d_left, d_right, inc)):
            raise ShapeMatchingError("shape matching: non-finite input")
        use_imu = imu is not None and c.use_imu
        if inc == 0.0:
            if use_imu and imu is not None and imu.dt > 0.0:  # standstill: the gyro is all bias
                self._zupt[0] += imu.yaw
                self._zupt[1] += imu.dt
                if self._zupt[1] >= 1.0:
                    zt = self._zupt[1]
                    self.bias.update(self._zupt[0] / zt, c.gyro_arw**2 / zt)
                    self._zupt = [0.0, 0.0]
            return None
        self._D += inc
        a = self._acc
        a[0] += inc
        a[1] += d_right - d_left
        a[4] += abs(inc)
        self._acc_slip |= bool(slip)
        if use_imu and imu is not None:
            a[2] += imu.yaw
            a[3] += imu.dt
        else:
            self._acc_imu = False
        if a[4] < c.node_spacing:
            return None
        return self._close_interval(s_est, sigma_s, scale, sigma_scale)

    def _close_interval(
        self, s_est: float, sigma_s: float, scale: float, sigma_scale: float
    ) -> ShapeFix | None:
        c = self.config
        a = self._acc
        iv = _Interval(
            self._acc_d0,
            self._D,
            a[1],
            not self._acc_slip and not self._invalidate_next,
            a[2],
            a[3],
            self._acc_imu and a[3] > 0.0,
        )
        self._invalidate_next = self._acc_slip
        self.measured_rate = iv.diff / (iv.d1 - iv.d0) - self.ratio.alpha if iv.enc_ok else math.nan
        self.intervals += 1
        if self._acc_slip and self._intervals:
            self._intervals[-1].enc_ok = False  # a slip's onset may predate its flag
        self._intervals.append(iv)
        self._acc = [0.0, 0.0, 0.0, 0.0, 0.0]
        self._acc_d0 = self._D
        self._acc_slip = False
        self._acc_imu = True
        self._recursive_estimates(iv, s_est, sigma_s, scale)
        keep = round(c.window / c.node_spacing)
        if len(self._intervals) > keep:
            del self._intervals[: len(self._intervals) - keep]
        if len(self._intervals) < round(c.min_window / c.node_spacing):
            self.last_reason = "collecting"
            return None
        fix = self.match(s_est, sigma_s, scale=scale, sigma_scale=sigma_scale)
        pending = self._pending
        if fix is None:
            self._pending = None
            return None
        # Emit once the window's information stops growing (the signature is all in):
        # a fix resets the window, so an early, half-informed fix would waste the rest.
        if pending is None or fix.sigma_match < c.ripe_ratio * pending.sigma_match:
            self._pending = fix
            self.last_reason = "improving"
            return None
        self._pending = None
        self._intervals.clear()
        self.fixes += 1
        return fix

    def _recursive_estimates(
        self, iv: _Interval, s_est: float, sigma_s: float, scale: float
    ) -> None:
        """RLS of the wheel ratio α and the gyro bias β on this interval, the model at s_est."""
        c = self.config
        s1 = s_est
        s0 = s_est - scale * (iv.d1 - iv.d0)
        if not (self._grid[0] <= min(s0, s1) and max(s0, s1) <= self._grid[-1]):
            return
        length = abs(iv.d1 - iv.d0)
        if iv.enc_ok:
            g1 = float(self.model_difference(s1))
            slope = float(np.interp(s1, self._grid, np.gradient(self._g, self._grid)))
            var = c.differential_sigma**2 + (slope * sigma_s) ** 2
            self.ratio.update(iv.d1, iv.diff, g1, var, c.ratio_walk**2 * length)
        else:
            self.ratio.restart()
        if iv.imu_ok:
            p0, p1 = self.model_yaw([s0, s1])
            rate = np.interp([s0, s1], self._grid, np.gradient(self._psi_table(), self._grid))
            z = (iv.yaw - (p1 - p0)) / iv.dt
            var = (
                c.gyro_arw**2 * iv.dt + c.yaw_model_sigma**2 + ((rate[1] - rate[0]) * sigma_s) ** 2
            ) / iv.dt**2
            self.bias.p += c.gyro_bias_walk**2 * iv.dt
            self.bias.update(float(z), float(var))

    # ------------------------------------------------------------ matching

    def match(
        self, s_est: float, sigma_s: float, *, scale: float = 1.0, sigma_scale: float = 0.0
    ) -> ShapeFix | None:
        """Match the current window around ``s_est`` (m, the current position); see module doc."""
        c = self.config
        self.attempts += 1
        ivs = self._intervals
        enc = c.use_encoders and any(iv.enc_ok for iv in ivs)
        imu = c.use_imu and any(iv.imu_ok for iv in ivs)
        if not (enc or imu):
            self.last_reason = "no data"
            return None
        d_now = self._D
        # nodes of slip-free segments
        node_d: list[float] = []
        node_y: list[float] = []
        node_seg: list[int] = []
        seg = -1
        prev_ok = False
        y = 0.0
        for iv in ivs:
            if enc and iv.enc_ok:
                if not prev_ok:
                    seg += 1
                    y = 0.0
                    node_d.append(iv.d0)
                    node_y.append(0.0)
                    node_seg.append(seg)
                y += iv.diff
                node_d.append(iv.d1)
                node_y.append(y)
                node_seg.append(seg)
                prev_ok = True
            else:
                prev_ok = False
        imu_ivs = [iv for iv in ivs if imu and iv.imu_ok]
        n_seg = seg + 1
        n_enc = len(node_d)
        n_imu = len(imu_ivs)
        # parameters: [α, offsets (n_seg), β?]
        n_par = (1 + n_seg if n_enc else 0) + (1 if n_imu else 0)
        design = np.zeros((n_enc + n_imu + n_par, n_par))
        nd = np.asarray(node_d)
        w_enc = 1.0 / c.differential_sigma
        if n_enc:
            design[:n_enc, 0] = (nd - nd[0]) * w_enc
            design[np.arange(n_enc), 1 + np.asarray(node_seg)] = w_enc
        imu_d0 = np.array([iv.d0 for iv in imu_ivs])
        imu_d1 = np.array([iv.d1 for iv in imu_ivs])
        imu_dt = np.array([iv.dt for iv in imu_ivs])
        imu_w = 1.0 / np.sqrt(c.gyro_arw**2 * imu_dt + c.yaw_model_sigma**2)
        if n_imu:
            design[n_enc : n_enc + n_imu, n_par - 1] = imu_dt * imu_w
        prior = np.zeros(n_par)
        r0 = n_enc + n_imu
        if n_enc:
            design[r0, 0] = 1.0 / math.sqrt(self.ratio.variance)
            prior[0] = self.ratio.alpha / math.sqrt(self.ratio.variance)
        if n_imu:
            design[r0 + n_par - 1, n_par - 1] = 1.0 / math.sqrt(self.bias.p)
            prior[n_par - 1] = self.bias.x / math.sqrt(self.bias.p)
        q, _ = np.linalg.qr(design)

        half = max(c.search_sigmas * sigma_s, c.min_search)
        lo_lim = self._grid[0] - (s_est - scale * (d_now - min(node_d + list(imu_d0))))
        hi_lim = self._grid[-1] - s_est
        lo, hi = max(-half, lo_lim), min(half, hi_lim)
        if hi - lo < 4 * c.coarse_step:
            self.last_reason = "at the end of the model"
            return None
        step = max(c.coarse_step, (hi - lo) / c.coarse_points)
        n_c = max(int((hi - lo) / step) + 1, 21)
        deltas = np.linspace(lo, hi, n_c)

        psi_enc = np.asarray(node_y) * w_enc
        imu_yaw = np.array([iv.yaw for iv in imu_ivs])

        def cost(dl: FloatArray) -> FloatArray:
            b = np.empty((len(dl), n_enc + n_imu + n_par))
            if n_enc:
                s_nodes = s_est + dl[:, None] - scale * (d_now - nd[None, :])
                g = self.model_difference(s_nodes)
                b[:, :n_enc] = psi_enc[None, :] - (g - g[:, :1]) * w_enc
            if n_imu:
                p0 = self.model_yaw(s_est + dl[:, None] - scale * (d_now - imu_d0[None, :]))
                p1 = self.model_yaw(s_est + dl[:, None] - scale * (d_now - imu_d1[None, :]))
                b[:, n_enc : n_enc + n_imu] = (imu_yaw[None, :] - (p1 - p0)) * imu_w[None, :]
            b[:, r0:] = prior[None, :]
            proj = b @ q
            return np.asarray(np.sum(b * b, axis=1) - np.sum(proj * proj, axis=1), dtype=float)

        J = cost(deltas)
        i_best = int(np.argmin(J))
        j_best = float(J[i_best])
        temper = c.variance_inflation  # J assumes white noise: temper the likelihood ratios
        if (float(np.max(J)) - j_best) / temper < c.gap:
            self.last_reason = "flat signature"
            return None
        edge = 2
        if i_best < edge or i_best > n_c - 1 - edge:
            self.last_reason = "best offset at the search edge"
            return None
        h = deltas[1] - deltas[0]
        wgt = np.exp(-0.5 * (J - j_best))
        var_c = float(np.sum(wgt * (deltas - deltas[i_best]) ** 2) / np.sum(wgt))
        fh = max(3.0 * h, 5.0 * math.sqrt(var_c))
        fine = np.linspace(deltas[i_best] - fh, deltas[i_best] + fh, 201)
        fine = fine[(fine >= lo) & (fine <= hi)]
        Jf = cost(fine)
        jf_best = float(np.min(Jf))
        wf = np.exp(-0.5 * (Jf - jf_best))
        mean = float(np.sum(wf * fine) / np.sum(wf))
        var = float(np.sum(wf * (fine - mean) ** 2) / np.sum(wf)) + (fine[1] - fine[0]) ** 2 / 12
        width = max(3.0 * math.sqrt(var), 2.0 * h)
        interior = (J[1:-1] <= J[:-2]) & (J[1:-1] <= J[2:])
        minima = np.concatenate([[J[0] <= J[1]], interior, [J[-1] <= J[-2]]])
        far = np.abs(deltas - mean) > width
        others = J[minima & far]
        second = float(np.min(others)) if others.size else math.inf
        gap = (second - min(j_best, jf_best)) / temper
        if gap < c.gap:
            self.last_reason = f"ambiguous: second minimum {gap:.1f} above the best"
            return None
        # information centroid: sensitivity to δ after the nuisances are profiled out
        eps = max(1e-3, 0.1 * math.sqrt(var))
        sens = self._sensitivity(
            mean, eps, s_est, scale, d_now, nd, w_enc, imu_d0, imu_d1, imu_w, n_enc, n_imu, n_par, q
        )
        pos = np.concatenate([nd, 0.5 * (imu_d0 + imu_d1)]) if n_imu else nd
        dist = float(np.sum(sens * (d_now - pos)) / np.sum(sens)) if np.sum(sens) > 0 else 0.0
        variance = c.variance_inflation * var + (sigma_scale * dist) ** 2
        cost_per_dof = min(j_best, jf_best) / max(n_enc + n_imu - n_par, 1)
        if cost_per_dof > c.max_cost_per_dof:
            self.last_reason = f"noise model does not fit: cost per dof {cost_per_dof:.2f}"
            return None
        if math.sqrt(variance) > c.max_sigma_fraction * sigma_s:
            self.last_reason = "no gain over the current estimate"
            return None
        self.last_reason = "fix"
        return ShapeFix(
            s_est + mean,
            variance,
            mean,
            gap,
            n_enc,
            n_imu,
            dist,
            math.sqrt(c.variance_inflation * var),
            cost_per_dof,
        )

    def _sensitivity(
        self,
        delta: float,
        eps: float,
        s_est: float,
        scale: float,
        d_now: float,
        nd: FloatArray,
        w_enc: float,
        d0: FloatArray,
        d1: FloatArray,
        w_imu: FloatArray,
        n_enc: int,
        n_imu: int,
        n_par: int,
        q: FloatArray,
    ) -> FloatArray:
        """Per-row squared sensitivity of the profiled residual to δ (encoder nodes, gyro rows)."""
        rows = np.zeros(n_enc + n_imu + n_par)
        if n_enc:
            sn = s_est + delta - scale * (d_now - nd)
            gp = (self.model_difference(sn + eps) - self.model_difference(sn - eps)) / (2 * eps)
            rows[:n_enc] = -(gp - gp[0]) * w_enc
        if n_imu:
            s0 = s_est + delta - scale * (d_now - d0)
            s1 = s_est + delta - scale * (d_now - d1)
            rate = np.gradient(self._psi_table(), self._grid)
            rows[n_enc : n_enc + n_imu] = (
                -(np.interp(s1, self._grid, rate) - np.interp(s0, self._grid, rate)) * w_imu
            )
        v = rows - q @ (q.T @ rows)
        return np.asarray((v * v)[: n_enc + n_imu], dtype=float)


def shape_fixes(
    track: TrackModel,
    s_est: ArrayLike,
    sigma_s: ArrayLike,
    d_left: ArrayLike,
    d_right: ArrayLike,
    slip: ArrayLike,
    *,
    d: ArrayLike | None = None,
    scale: ArrayLike = 1.0,
    sigma_scale: ArrayLike = 0.0,
    yaw: ArrayLike | None = None,
    dt: ArrayLike | None = None,
    config: ShapeConfig | None = None,
    wheelbase: float = 1.0,
) -> list[tuple[int, ShapeFix]]:
    """Offline form: the online matcher over whole arrays (N,) -> [(update index, fix)].

    ``s_est``/``sigma_s`` are the trajectory the windows are matched around (e.g. a forward
    filter's); the fixes can be fed to a smoother as along-track observations of ``s`` at
    their index (they use disjoint data, so their errors are independent).
    """
    arrays = [np.asarray(v, dtype=float).ravel() for v in (s_est, sigma_s, d_left, d_right)]
    n = len(arrays[0])
    sl = np.broadcast_to(np.asarray(slip, dtype=bool), (n,))
    dd = np.asarray(d if d is not None else arrays[2], dtype=float).ravel()
    sc = np.broadcast_to(np.asarray(scale, dtype=float), (n,))
    ss = np.broadcast_to(np.asarray(sigma_scale, dtype=float), (n,))
    for name, v in (
        ("sigma_s", arrays[1]),
        ("d_left", arrays[2]),
        ("d_right", arrays[3]),
        ("d", dd),
    ):
        if len(v) != n:
            raise ShapeMatchingError(f"shape_fixes: {name} has {len(v)} elements, expected {n}")
    yw = None if yaw is None else np.asarray(yaw, dtype=float).ravel()
    tt = None if dt is None else np.asarray(dt, dtype=float).ravel()
    if (yw is None) != (tt is None) or (
        yw is not None and tt is not None and (len(yw) != n or len(tt) != n)
    ):
        raise ShapeMatchingError(f"shape_fixes: yaw and dt must both be given with {n} elements")
    m = ShapeMatcher(track, config, wheelbase=wheelbase)
    out: list[tuple[int, ShapeFix]] = []
    for k in range(n):
        imu = None if yw is None or tt is None else ImuIncrement(float(yw[k]), float(tt[k]))
        fix = m.update(
            float(arrays[0][k]),
            float(arrays[1][k]),
            float(arrays[2][k]),
            float(arrays[3][k]),
            bool(sl[k]),
            imu,
            d=float(dd[k]),
            scale=float(sc[k]),
            sigma_scale=float(ss[k]),
        )
        if fix is not None:
            out.append((k, fix))
    return out


__all__: Sequence[str] = (
    "ImuIncrement",
    "ShapeConfig",
    "ShapeFix",
    "ShapeMatcher",
    "ShapeMatchingError",
    "shape_fixes",
)
