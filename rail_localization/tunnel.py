"""Long tunnels without landmarks: a curved and a straight tunnel line and a one-way run.

Built on the public :mod:`rail_localization.alignment` geometry and
:func:`rail_localization.simulation.trolley_frames`; the run generator is its own (the
paper's out-and-back simulator is not made for a 4 km one-way drive at 50 Hz):

* the true per-wheel distances are the left and right rail arc lengths (the right wheel on
  the right-rail point closest to the left contact, as ``TrackModel.right_s`` models it);
* each wheel has its own radius error; readings are quantised to whole ticks;
* a bounded, smooth *differential* error (wheelset hunting, gauge and wear variation:
  Gaussian-correlated noise in the right wheel's distance, ``differential_sigma`` m,
  correlation scale ``differential_length`` m of travel);
* slip episodes on one wheel (sin² profile, as in the simulator);
* GNSS: along-track fixes (a noisy position projected on the model) while standing before
  the tunnel and after it; no landmark anywhere;
* optionally a MEMS z gyro (:mod:`rail_localization.imu`) at the encoder rate.

Track distances are given both as the true left-rail arc length and on the surveyed model
(the truth projected on it), which is what an estimate is scored against.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation

from rail_localization.alignment import (
    Alignment,
    Arc,
    Clothoid,
    Element,
    Straight,
    VerticalProfile,
)
from rail_localization.errors import RailLocalizationError
from rail_localization.imu import GyroModel, simulate_gyro
from rail_localization.shape_matching import ImuIncrement, ShapeConfig, ShapeMatcher
from rail_localization.simulation import move_duration, trolley_frames
from rail_localization.track import TrackModel, track_from_points

FloatArray = NDArray[np.float64]
TWO_PI = 2.0 * math.pi

OPEN_AIR = 150.0  # m of open line before and after each tunnel


class TunnelError(RailLocalizationError):
    """A tunnel-run parameter outside what the generator supports."""


def curved_tunnel_elements() -> list[Element]:
    """The curved tunnel (3570 m): straights, clothoids, arcs of 300–2000 m, an S-curve."""
    return [
        Straight(150.0),
        Clothoid(60.0, 0.0, 1 / 800),
        Arc(300.0, 800.0, 0.09),
        Clothoid(60.0, 1 / 800, 0.0),
        Straight(180.0),
        Clothoid(80.0, 0.0, -1 / 1200),
        Arc(350.0, -1200.0, 0.06),
        Clothoid(80.0, -1 / 1200, 0.0),
        Straight(120.0),
        Clothoid(50.0, 0.0, 1 / 400),
        Arc(180.0, 400.0, 0.13),
        Clothoid(90.0, 1 / 400, -1 / 600),  # reverse curve (S)
        Arc(220.0, -600.0, 0.10),
        Clothoid(60.0, -1 / 600, 0.0),
        Straight(260.0),
        Clothoid(70.0, 0.0, 1 / 2000),
        Arc(600.0, 2000.0, 0.03),  # a long flat signature
        Clothoid(70.0, 1 / 2000, 0.0),
        Straight(150.0),
        Clothoid(40.0, 0.0, -1 / 300),
        Arc(160.0, -300.0, 0.15),
        Clothoid(40.0, -1 / 300, 0.0),
        Straight(200.0),
    ]


def _profile(length: float) -> VerticalProfile:
    n = max(0, math.ceil(length / 700.0) - 1)
    cycle = (0.004, -0.006, 0.003, -0.002)
    return VerticalProfile(
        grades=tuple(cycle[i % 4] for i in range(n + 1)),
        pvi=tuple(700.0 * (i + 1) for i in range(n)),
        curve_lengths=tuple(100.0 for _ in range(n)),
    )


def tunnel_alignment(kind: str = "curved", *, gauge: float = 1.5) -> Alignment:
    """``"curved"`` or ``"straight"`` tunnel with ``OPEN_AIR`` m of open line at each end.

    The straight tunnel has the curved one's length (3570 m) and vertical profile.
    """
    tunnel = curved_tunnel_elements()
    length = sum(e.length for e in tunnel)
    if kind == "curved":
        inner: list[Element] = tunnel
    elif kind == "straight":
        inner = [Straight(length)]
    else:
        raise TunnelError(f"tunnel kind must be 'curved' or 'straight', got {kind!r}")
    elements: list[Element] = [Straight(OPEN_AIR), *inner, Straight(OPEN_AIR)]
    total = 2 * OPEN_AIR + length
    return Alignment(elements, profile=_profile(total), gauge=gauge)


@dataclass(frozen=True, kw_only=True)
class TunnelConfig:
    """A one-way run through a tunnel (SI units: m, s, rad)."""

    seed: int = 0
    kind: str = "curved"  # "curved" | "straight" (ignored when an alignment is given)
    tunnel: tuple[float, float] | None = None  # true s of entry and exit; None: OPEN_AIR ends
    # survey of the model (a tunnel survey: dense, mm-grade)
    survey_spacing: float = 5.0
    survey_sigma: float = 0.003
    # run: stand, drive at `speed`, stand
    start_distance: float = 60.0
    end_distance: float | None = None  # None: line end − 60 m
    speed: float = 1.5
    acceleration: float = 0.3
    wait: float = 10.0  # standing time at each end
    rate: float = 50.0  # encoder (and gyro) rate, Hz
    wheelbase: float = 1.0
    # encoders
    wheel_radius: float = 0.1
    ticks_per_revolution: int = 16000
    radius_error: float = 0.003  # left
    right_radius_error: float = 0.002
    differential_sigma: float = 0.002  # m, σ of the smooth differential error
    differential_length: float = 5.0  # m of travel, its correlation length
    slip_episodes: int = 6
    slip_max: float = 0.05
    slip_duration: tuple[float, float] = (0.5, 3.0)
    # GNSS: along-track fixes while standing before and after the tunnel
    gnss_fixes: int = 1  # at each end, one per second from the start of the wait
    gnss_sigma: float = 0.03  # m, horizontal 1σ (projected on the track)
    # IMU (None: no gyro)
    gyro: GyroModel | None = field(default_factory=GyroModel)

    def validate(self) -> None:
        """Raise TunnelError naming the first bad parameter."""
        for name in ("survey_spacing", "speed", "acceleration", "rate", "wheel_radius"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise TunnelError(f"{name} must be a positive number, got {v}")
        for name in ("survey_sigma", "differential_sigma", "slip_max", "gnss_sigma", "wait"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise TunnelError(f"{name} must be >= 0, got {v}")
        if self.differential_length <= 0.0:
            raise TunnelError(f"differential_length must be > 0, got {self.differential_length}")
        if self.gnss_fixes > 0 and self.gnss_fixes > self.wait:
            raise TunnelError("GNSS fixes (one per second) must fall within the wait")
        if self.start_distance < self.wheelbase + 2.0:
            raise TunnelError(
                f"start_distance must be >= wheelbase + 2 m, got {self.start_distance}"
            )


@dataclass(frozen=True)
class TunnelRun:
    """One simulated tunnel run: the surveyed model, the sensors and the truth."""

    config: TunnelConfig
    alignment: Alignment
    track: TrackModel
    stamps: FloatArray  # (K,) s
    s_true: FloatArray  # (K,) true left-rail arc length, m
    s_model: FloatArray  # (K,) the truth on the surveyed model (project), m
    speed: FloatArray  # (K,) m/s
    left_distance: FloatArray  # (K,) measured (ticks × nominal), cumulative, m
    right_distance: FloatArray  # (K,) measured, right wheel, m (its own rail)
    slipping: NDArray[np.bool_]  # (K,) a slip episode covers the sample
    gyro: FloatArray | None  # (K,) rad/s about body z, or None
    gyro_bias: FloatArray | None  # (K,) the true bias, rad/s
    gnss_index: NDArray[np.int64]  # (F,) sample of each along-track GNSS fix
    gnss_s: FloatArray  # (F,) observed model s, m
    gnss_sigma: float
    tunnel_model: tuple[float, float]  # model s of tunnel entry and exit

    @property
    def increments(self) -> tuple[FloatArray, FloatArray]:
        """Per-sample measured increments (left, right), m; element 0 is 0."""
        return (
            np.diff(self.left_distance, prepend=self.left_distance[0]),
            np.diff(self.right_distance, prepend=self.right_distance[0]),
        )


def _motion(c: TunnelConfig, s0: float, s1: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    dist = s1 - s0
    v, a = c.speed, c.acceleration
    if dist * a < v * v:
        v = math.sqrt(dist * a)
    move = move_duration(dist, c.speed, a)
    total = 2 * c.wait + move
    t = np.arange(math.floor(total * c.rate + 1e-9) + 1) / c.rate
    tm = np.clip(t - c.wait, 0.0, move)
    ta = v / a
    x = np.where(
        tm < ta,
        0.5 * a * tm**2,
        np.where(tm < move - ta, 0.5 * v * ta + v * (tm - ta), dist - 0.5 * a * (move - tm) ** 2),
    )
    vel = np.where(tm < ta, a * tm, np.where(tm < move - ta, v, a * (move - tm)))
    vel = np.where((t - c.wait > 0) & (t - c.wait < move), vel, 0.0)
    return t, s0 + x, vel


def _smooth_noise(
    n: int, step: float, sigma: float, length: float, rng: np.random.Generator
) -> FloatArray:
    """Smooth stationary noise (n,) every ``step`` m: σ ``sigma``, Gaussian correlation of
    scale ``length`` m (white noise through a Gaussian filter, rescaled to σ)."""
    w = length / step
    pad = int(4 * w) + 1
    x = gaussian_filter1d(rng.normal(0.0, 1.0, n + 2 * pad), w / math.sqrt(2.0))[pad:-pad]
    # the filter's output σ for unit white input: (2 √π σ_f)^(-1/2)
    return np.asarray(
        x * sigma * math.sqrt(2.0 * math.sqrt(math.pi) * w / math.sqrt(2.0)), dtype=float
    )


def simulate_tunnel(
    config: TunnelConfig | None = None, *, alignment: Alignment | None = None
) -> TunnelRun:
    """Simulate the survey and one forward run through the tunnel (see the module doc)."""
    c = config if config is not None else TunnelConfig()
    c.validate()
    a = alignment if alignment is not None else tunnel_alignment(c.kind)
    rng_survey, rng_enc, rng_gyro, rng_gnss = (
        np.random.default_rng(s) for s in np.random.SeedSequence(c.seed).spawn(4)
    )
    # survey: cross sections of the centreline every `survey_spacing` m of left rail
    s_pts = np.arange(0.0, a.left_length + 1e-9, c.survey_spacing)
    lt, rt = a.rails_ecef(a.u_of_s_left(s_pts))
    left = lt + rng_survey.normal(0.0, c.survey_sigma, lt.shape)
    right = rt + rng_survey.normal(0.0, c.survey_sigma, rt.shape)
    track = track_from_points(
        left,
        right,
        survey_sigma=c.survey_sigma if c.survey_sigma > 0 else None,
        source="<tunnel survey>",
    )
    s0 = c.start_distance
    s1 = c.end_distance if c.end_distance is not None else s_pts[-1] - 60.0
    if not (s0 + 10.0 < s1 <= s_pts[-1] - 2.0):
        raise TunnelError(f"end_distance {s1} m: must be > start + 10 m and within the survey")
    t, s, vel = _motion(c, s0, s1)

    # true geometry on a 0.25 m grid of left arc length: right-rail s, body yaw, model s
    step = 0.25
    grid = np.arange(s0 - 2.0, s1 + 2.0 + step, step)
    _, _, _, rot_enu, u_r = trolley_frames(a, grid, wheelbase=c.wheelbase)
    right_true = CubicSpline(grid, a.s_right(u_r))
    rel = Rotation.from_matrix(rot_enu[:-1]).inv() * Rotation.from_matrix(rot_enu[1:])
    yaw_grid = np.concatenate([[0.0], np.cumsum(rel.as_rotvec()[:, 2])])
    model_grid = np.asarray(track.project(a.left_rail(grid)), dtype=float)

    # encoders
    left_true = s - s[0]
    right_rail = right_true(s) - right_true(s[0])
    travel = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(s)))])
    ou_step = 0.1
    n_ou = int(travel[-1] / ou_step) + 2
    diff_err = np.interp(
        travel,
        np.arange(n_ou) * ou_step,
        _smooth_noise(n_ou, ou_step, c.differential_sigma, c.differential_length, rng_enc)
        if c.differential_sigma > 0
        else np.zeros(n_ou),
    )
    right_rail = right_rail + diff_err - diff_err[0]
    extra = [np.zeros(len(t)), np.zeros(len(t))]
    slipping = np.zeros(len(t), dtype=bool)
    moving = np.flatnonzero(np.abs(vel) > 0.5 * c.speed)
    inc = [np.diff(left_true), np.diff(right_rail)]
    t_mid = 0.5 * (t[1:] + t[:-1])
    for _ in range(c.slip_episodes if len(moving) else 0):
        ts = float(t[rng_enc.choice(moving)])
        dur = float(rng_enc.uniform(*c.slip_duration))
        wheel = int(rng_enc.integers(0, 2))
        ratio = float(rng_enc.uniform(0.25, 1.0) * c.slip_max * rng_enc.choice([-1.0, 1.0]))
        phase = (t_mid - ts) / dur
        win = np.where((phase > 0.0) & (phase < 1.0), np.sin(np.pi * phase) ** 2, 0.0)
        extra[wheel][1:] += np.cumsum(ratio * win * inc[wheel])
        slipping |= (t >= ts) & (t <= ts + dur)
    r_l = c.wheel_radius * (1.0 + c.radius_error)
    r_r = c.wheel_radius * (1.0 + c.right_radius_error)
    tpr = c.ticks_per_revolution
    angle0 = rng_enc.uniform(0.0, TWO_PI, 2)
    ticks_l = np.floor((angle0[0] + (left_true + extra[0]) / r_l) * tpr / TWO_PI)
    ticks_r = np.floor((angle0[1] + (right_rail + extra[1]) / r_r) * tpr / TWO_PI)
    per_tick = TWO_PI * c.wheel_radius / tpr
    left_m = (ticks_l - ticks_l[0]) * per_tick
    right_m = (ticks_r - ticks_r[0]) * per_tick

    gyro = bias = None
    if c.gyro is not None:
        yaw = np.interp(s, grid, yaw_grid)
        gyro, bias = simulate_gyro(t, yaw, c.gyro, rng_gyro, latitude_deg=a.origin[0])

    # GNSS at each end (standing): the true position with horizontal noise, projected
    idx: list[int] = []
    for start in (0.0, c.wait + move_duration(s1 - s0, c.speed, c.acceleration)):
        for j in range(c.gnss_fixes):
            idx.append(min(int(np.searchsorted(t, start + 0.5 + j)), len(t) - 1))
    gnss_index = np.asarray(idx, dtype=np.int64)
    s_model = np.interp(s, grid, model_grid)
    gnss_s = s_model[gnss_index] + rng_gnss.normal(0.0, c.gnss_sigma, len(gnss_index))
    if c.tunnel is not None:
        entry, exit_ = c.tunnel
    else:
        entry, exit_ = OPEN_AIR, a.left_length - OPEN_AIR
    tunnel_model = tuple(float(v) for v in track.project(a.left_rail(np.array([entry, exit_]))))
    return TunnelRun(
        config=c,
        alignment=a,
        track=track,
        stamps=t + 1_700_000_000.0,
        s_true=s,
        s_model=s_model,
        speed=vel,
        left_distance=left_m,
        right_distance=right_m,
        slipping=slipping,
        gyro=gyro,
        gyro_bias=bias,
        gnss_index=gnss_index,
        gnss_s=gnss_s,
        gnss_sigma=c.gnss_sigma,
        tunnel_model=(tunnel_model[0], tunnel_model[1]),
    )


# ---------------------------------------------------------------- a harness for the bench


@dataclass(frozen=True)
class FilterParams:
    """``fusion.AlongTrackFilter`` parameters (the localizer's defaults)."""

    random_walk: float = 1e-3
    scale_random_walk: float = 1e-5
    scale_sigma: float = 0.01
    gate_probability: float = 0.999


@dataclass(frozen=True)
class Localized:
    """Along-track estimate per sample of a tunnel run and the shape fixes offered."""

    s: FloatArray  # (K,) m (NaN before initialisation)
    sigma: FloatArray  # (K,) m
    fixes: tuple[tuple[int, float, float, bool], ...]  # (sample, s, sigma, accepted)
    matcher: ShapeMatcher | None = None  # its ratio / bias estimates and last reason


def localize_tunnel(
    run: TunnelRun,
    mode: str = "encoders",
    *,
    shape: ShapeConfig | None = None,
    params: FilterParams | None = None,
    slip_threshold: float = 0.01,
    exclude_slip: bool = True,
) -> Localized:
    """Drive ``fusion.AlongTrackFilter`` through the run: GNSS fixes, and shape fixes.

    ``mode``: ``"dead_reckoning"`` (GNSS only), ``"encoders"`` (shape fixes from the
    encoders) or ``"imu"`` (encoders and gyro). The combination of the two wheels and the
    slip test are the pipeline's (``odometry.TwoWheelCombiner``).
    """
    from rail_localization.fusion import AlongTrackFilter
    from rail_localization.odometry import TwoWheelCombiner

    if mode not in ("dead_reckoning", "encoders", "imu"):
        raise TunnelError(f"mode must be dead_reckoning, encoders or imu, got {mode!r}")
    if mode == "imu" and run.gyro is None:
        raise TunnelError("mode 'imu' needs a run simulated with a gyro")
    c = run.config
    track = run.track
    flt = AlongTrackFilter(params or FilterParams(), length=track.length, s_min=c.wheelbase)
    res = TWO_PI * c.wheel_radius / c.ticks_per_revolution
    comb = TwoWheelCombiner(slip_threshold=slip_threshold, quantisation=2 * res)
    matcher = None
    if mode != "dead_reckoning":
        cfg = shape or ShapeConfig()
        cfg = replace(cfg, use_imu=(mode == "imu"))
        matcher = ShapeMatcher(track, cfg, wheelbase=c.wheelbase)
    dl, dr = run.increments
    dts = np.diff(run.stamps, prepend=run.stamps[0])
    gnss = dict(zip(run.gnss_index.tolist(), run.gnss_s.tolist(), strict=True))
    n = len(run.stamps)
    s_out = np.full(n, np.nan)
    sig_out = np.full(n, np.nan)
    fixes: list[tuple[int, float, float, bool]] = []
    var_g = run.gnss_sigma**2
    for k in range(n):
        if k and flt.initialised:
            d, slip = comb.combine(
                float(dl[k]), float(dr[k]) / track.right_rate(flt.s), float(dts[k])
            )
            flt.predict(d)
            if matcher is not None:
                imu = None
                if run.gyro is not None and mode == "imu":
                    imu = ImuIncrement(float(run.gyro[k] * dts[k]), float(dts[k]))
                fix = matcher.update(
                    flt.s,
                    math.sqrt(flt.s_variance),
                    float(dl[k]),
                    float(dr[k]),
                    slip and exclude_slip,
                    imu,
                    d=d,
                    scale=flt.c,
                    sigma_scale=math.sqrt(flt.P[1, 1]),
                )
                if fix is not None:
                    out = flt.update(fix.s, fix.variance)
                    fixes.append((k, fix.s, fix.sigma, out.accepted))
        if k in gnss:
            if not flt.initialised:
                flt.initialise(gnss[k], run.gnss_sigma)
            else:
                flt.update(gnss[k], var_g)
        if flt.initialised:
            s_out[k] = flt.s
            sig_out[k] = math.sqrt(flt.s_variance)
    return Localized(s_out, sig_out, tuple(fixes), matcher)


# ------------------------------------------------ the same run through the one Pipeline


@dataclass
class PipelineRun:
    """A tunnel run driven through :class:`~rail_localization.pipeline.Pipeline`: the
    along-track estimate per sample, the shape fixes it fused and the pipeline itself (its
    ``recording`` for the offline smoothers, its ``diagnostics``)."""

    s: FloatArray  # (K,) m (NaN before initialisation)
    sigma: FloatArray  # (K,) m
    fixes: tuple[tuple[int, float, float, bool], ...]  # shape fixes: (sample, s, sigma, accepted)
    pipeline: Any  # rail_localization.pipeline.Pipeline
    stamps_ns: NDArray[np.int64]  # (K,) the encoder stamps fed, int ns


def stamps_ns(run: TunnelRun) -> NDArray[np.int64]:
    """The run's stamps as int ns (exact offsets from the first stamp's whole second)."""
    t0 = math.floor(float(run.stamps[0]))
    return np.round((run.stamps - t0) * 1e9).astype(np.int64) + np.int64(t0) * 1_000_000_000


def pipeline_config(run: TunnelRun, mode: str = "encoders", **overrides: Any) -> Any:
    """The `PipelineConfig` of a run (localizer defaults; nominal wheel radius and ticks);
    ``mode`` as in :func:`localize_tunnel` sets ``shape_matching`` / ``use_imu``."""
    from rail_localization.pipeline import PipelineConfig

    if mode not in ("dead_reckoning", "encoders", "imu"):
        raise TunnelError(f"mode must be dead_reckoning, encoders or imu, got {mode!r}")
    c = run.config
    kw: dict[str, Any] = dict(
        wheel_radius=c.wheel_radius,
        ticks_per_revolution=c.ticks_per_revolution,
        wheelbase=c.wheelbase,
        shape_matching=mode != "dead_reckoning",
        use_imu=mode == "imu",
    )
    kw.update(overrides)
    return PipelineConfig(**kw)


def run_pipeline(
    run: TunnelRun, mode: str = "encoders", *, config: Any = None, record: bool = True
) -> PipelineRun:
    """Drive the run through ``Pipeline.on_joint_state`` (wheel angles, int-ns stamps),
    ``Pipeline.on_imu`` before each encoder message in ``"imu"`` mode, the first GNSS fix as
    the initialisation and the later ones through ``on_landmark_earth`` (the model point at
    the observed s, 1σ ``gnss_sigma``). ``config``: a `PipelineConfig` (default
    :func:`pipeline_config`)."""
    from rail_localization.pipeline import Pipeline

    cfg = config if config is not None else pipeline_config(run, mode)
    if cfg.use_imu and run.gyro is None:
        raise TunnelError("use_imu needs a run simulated with a gyro")
    pipe = Pipeline(run.track, cfg, record=record)
    ns = stamps_ns(run)
    r = run.config.wheel_radius
    left = (run.left_distance / r).tolist()
    right = (run.right_distance / r).tolist()
    gyro = run.gyro.tolist() if (cfg.use_imu and run.gyro is not None) else None
    gnss = dict(zip(run.gnss_index.tolist(), run.gnss_s.tolist(), strict=True))
    cov = np.eye(3) * run.gnss_sigma**2
    n = len(ns)
    s_out = np.full(n, np.nan)
    sig_out = np.full(n, np.nan)
    fixes: list[tuple[int, float, float, bool]] = []
    seen = 0
    for k in range(n):
        t = int(ns[k])
        if gyro is not None:
            pipe.on_imu(t, gyro[k])
        pipe.on_joint_state(t, left[k], right[k])
        if k in gnss:
            if not pipe.initialised:
                pipe.initialise(s=gnss[k], sigma=run.gnss_sigma, stamp_ns=t)
            else:
                pipe.on_landmark_earth(t, run.track.position(gnss[k]), cov)
        if pipe.initialised:
            s_out[k] = pipe.filter.s
            sig_out[k] = math.sqrt(pipe.filter.s_variance)
        rec = pipe.recording
        if rec is not None and len(rec.fixes) > seen:
            for fx in rec.fixes[seen:]:
                if fx.source == "shape":
                    fixes.append((k, fx.s_obs, math.sqrt(fx.variance), fx.accepted))
            seen = len(rec.fixes)
    return PipelineRun(s_out, sig_out, tuple(fixes), pipe, ns)
