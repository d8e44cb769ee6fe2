"""Trolley simulator: the survey of an analytic line, the paper's trolley run, its sensors.

Everything here is plain arrays (no ROS): ``simulate(config)`` returns a ``SimulatedRun``
with the surveyed track (ECEF, m), the 100 Hz wheel encoder readings, the landmark
detections in ``base_link``, the GNSS fix and the ground-truth ``base_link`` pose in
``earth`` (ECEF). The ground truth comes from the analytic ``Alignment`` and the trolley
definition, independently of ``track.py`` and ``pose.py``:

* front-left wheel contact on the true left rail at true left-rail arc length ``s``;
* front-right wheel = the closest point of the true right rail;
* rear-left wheel = the left-rail point ``wheelbase`` m (Euclidean) behind;
* body x = rear-left → front-left, y = front-right → front-left, z = x × y, y re-orthogonalised;
  ``base_link`` origin = front-left contact point. The trolley faces increasing ``s``.

The same seed gives the same run, number for number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from rail_localization.alignment import DEFAULT_ORIGIN, Alignment, default_alignment
from rail_localization.design.truth import DesignTruth
from rail_localization.errors import RailLocalizationError
from rail_localization.geodesy import ecef_to_lla

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

DEMO_SEED = 2013  # the bundled config/demo_line*.yaml are this seed's survey
TWO_PI = 2.0 * math.pi
SURVEY_MODELS = ("independent", "trolley")

Line = Alignment | DesignTruth  # the true line: analytic, or a design alignment


class SimulationError(RailLocalizationError):
    """A simulation parameter outside what the simulated line and run support."""


@dataclass(frozen=True, kw_only=True)
class SimulationConfig:
    """All simulation parameters (SI units; distances in m, times in s, angles in rad)."""

    seed: int = DEMO_SEED
    # line
    line_length: float = 300.0  # centreline length of the default alignment
    gauge: float = 1.5  # rail-to-rail running-line distance (Iberian ≈ 1.74)
    origin: tuple[float, float, float] = DEFAULT_ORIGIN  # lat deg, lon deg, ellipsoidal h m
    azimuth_deg: float = 30.0  # initial heading, clockwise from north
    # survey
    survey_spacing: float = 30.0  # along the left rail
    survey_sigma: float = 0.02  # per ECEF axis, 1σ (survey_model "independent")
    # "independent": every surveyed rail point has its own error (survey_sigma per axis);
    # "trolley": a survey trolley's, a common error per station shared by both rails
    # (survey_common_sigma per axis) plus a rail-to-rail error (survey_rail_sigma per axis)
    survey_model: str = "independent"
    survey_common_sigma: float = 0.015
    survey_rail_sigma: float = 0.001
    landmarks: int = 5
    # track distances (m) between which the targets are spread; None: the forward run's span,
    # so each is seen once per pass. A calibration run on the same survey keeps the main run's.
    landmark_span: tuple[float, float] | None = None
    landmark_sigma: float = 0.005  # surveyed target coordinates, per ECEF axis, 1σ
    landmark_offset: float = 2.5  # horizontal distance of a target beyond the nearer rail
    landmark_height: float = 1.0  # above the rails
    # run
    run_seed: int | None = None  # None: from ``seed``; else the run's own noise, same survey
    start_distance: float = 20.0  # true left-rail arc length of the start
    forward_distance: float = 220.0
    speed: float = 1.0  # cruise, m/s
    acceleration: float = 0.2  # m/s²
    initial_wait: float = 5.0
    stop_duration: float = 10.0
    final_wait: float = 5.0
    rate: float = 100.0  # encoder and ground-truth rate, Hz
    start_time: float = 1_700_000_000.0  # stamp of the first sample, s (UNIX time)
    # trolley and encoders
    wheelbase: float = 1.0  # front-left to rear-left wheel contact
    wheel_radius: float = 0.1  # nominal
    ticks_per_revolution: int = 16000
    radius_error: float = 0.003  # true radius = nominal × (1 + error), left wheel
    right_radius_error: float | None = None  # None: same as the left
    slip_episodes: int = 4  # random episodes over the run (0: none)
    slip_max: float = 0.05  # largest relative slip (wheel turns 5 % more or less)
    slip_duration: tuple[float, float] = (0.5, 3.0)
    tick_offset: int = 0  # counter value at zero angle (counters wrap at 32 bits)
    # landmark detection (LIDAR)
    range_sigma: float = 0.01
    angle_sigma: float = 0.0005
    # GNSS, at the start only (then the "tunnel")
    fixes: int = 1
    fix_time: float = 1.0  # after start_time; then one per second
    fix_sigma_horizontal: float = 0.02
    fix_sigma_vertical: float = 0.04

    def validate(self) -> None:
        """Raise SimulationError naming the first bad parameter."""
        positive = (
            "line_length",
            "gauge",
            "survey_spacing",
            "speed",
            "acceleration",
            "rate",
            "wheelbase",
            "wheel_radius",
            "forward_distance",
        )
        for name in positive:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise SimulationError(f"{name} must be a positive number, got {v}")
        non_negative = (
            "survey_sigma",
            "landmark_sigma",
            "range_sigma",
            "angle_sigma",
            "initial_wait",
            "stop_duration",
            "final_wait",
            "slip_max",
            "fix_sigma_horizontal",
            "fix_sigma_vertical",
            "fix_time",
            "landmark_height",
            "landmark_offset",
            "survey_common_sigma",
            "survey_rail_sigma",
        )
        for name in non_negative:
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise SimulationError(f"{name} must be >= 0, got {v}")
        if self.survey_model not in SURVEY_MODELS:
            raise SimulationError(
                f"survey_model must be one of {SURVEY_MODELS}, got {self.survey_model!r}"
            )
        if self.ticks_per_revolution < 1:
            raise SimulationError(
                f"ticks_per_revolution must be >= 1, got {self.ticks_per_revolution}"
            )
        for name in ("landmarks", "slip_episodes", "fixes"):
            if getattr(self, name) < 0:
                raise SimulationError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("radius_error", "right_radius_error"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and abs(v) < 0.5):
                raise SimulationError(f"{name} must be within (-0.5, 0.5), got {v}")
        if self.landmark_span is not None and not (
            0.0 <= self.landmark_span[0] < self.landmark_span[1] <= self.line_length
        ):
            raise SimulationError(
                f"landmark_span must be 0 <= from < to <= line_length, got {self.landmark_span}"
            )
        lo, hi = self.slip_duration
        if not (0.0 < lo <= hi):
            raise SimulationError(f"slip_duration must be 0 < min <= max, got {self.slip_duration}")
        if self.start_distance < self.wheelbase + 1.0:
            raise SimulationError(
                f"start_distance {self.start_distance} m: must be >= wheelbase + 1 m "
                "so that the rear wheel stays on the surveyed line"
            )
        if self.fixes and self.fix_time + self.fixes - 1 > self.initial_wait:
            raise SimulationError(
                "GNSS fixes must fall within the initial wait (before the tunnel)"
            )


@dataclass(frozen=True)
class Survey:
    """The surveyed line (what the track file holds), ECEF m."""

    left: FloatArray  # (M, 3)
    right: FloatArray  # (M, 3)
    landmark_ids: tuple[str, ...]
    landmarks: FloatArray  # (L, 3) surveyed target coordinates
    landmarks_true: FloatArray  # (L, 3)
    left_s_true: FloatArray  # (M,) true left arc length of each surveyed left point
    sigma: float


@dataclass(frozen=True)
class GroundTruth:
    """True ``base_link`` trajectory in ``earth`` (ECEF) at the encoder stamps."""

    stamps: FloatArray  # (K,) s
    s: FloatArray  # (K,) true left-rail arc length, m
    positions: FloatArray  # (K, 3) ECEF, m (front-left contact point)
    quaternions: FloatArray  # (K, 4) xyzw, base_link -> earth
    linear_velocity: FloatArray  # (K, 3) m/s in base_link
    angular_velocity: FloatArray  # (K, 3) rad/s in base_link
    front_right: FloatArray  # (K, 3) ECEF contact points
    rear_left: FloatArray  # (K, 3)


@dataclass(frozen=True)
class Encoders:
    """Wheel encoder readings at the ground-truth stamps."""

    left_ticks: IntArray  # (K,) cumulative counters, unwrapped (wrap them for Int32)
    right_ticks: IntArray
    left_angle: FloatArray  # (K,) rad, quantised (ticks × 2π / ticks_per_revolution)
    right_angle: FloatArray
    left_true_distance: FloatArray  # (K,) m rolled on the left rail since the start (signed)
    right_true_distance: FloatArray  # (K,) m rolled on the right rail
    left_slip: FloatArray  # (K,) m of extra wheel travel from slip, cumulative
    right_slip: FloatArray
    slip_windows: tuple[tuple[float, float, str, float], ...]  # (t0, t1, wheel, ratio)


@dataclass(frozen=True)
class Detections:
    """Landmark detections: one per target per pass, a point in ``base_link``."""

    stamps: FloatArray  # (D,) s
    ids: tuple[str, ...]
    points: FloatArray  # (D, 3) m in base_link (with noise)
    points_true: FloatArray  # (D, 3)


@dataclass(frozen=True)
class Fixes:
    """GNSS fixes of the ``base_link`` origin (antenna there)."""

    stamps: FloatArray  # (F,)
    lla: FloatArray  # (F, 3) lat deg, lon deg, ellipsoidal h m
    covariance: FloatArray  # (3, 3) ENU, m²


@dataclass(frozen=True)
class SimulatedRun:
    """One simulated trolley run."""

    config: SimulationConfig
    alignment: Line
    survey: Survey
    truth: GroundTruth
    encoders: Encoders
    detections: Detections
    fixes: Fixes
    info: dict[str, float] = field(default_factory=dict)

    @property
    def stamps_ns(self) -> IntArray:
        """Encoder / ground-truth stamps in integer ns (exact, from the sample index)."""
        return sample_stamps_ns(self.config, len(self.truth.stamps))


# ---------------------------------------------------------------- motion


def _trapezoid(t: FloatArray, distance: float, v: float, a: float) -> tuple[FloatArray, FloatArray]:
    """Distance (m) and speed (m/s) at ``t`` (s, 0 = start) of a trapezoidal-speed move."""
    if distance * a < v * v:  # never reaches cruise speed: triangle
        v = math.sqrt(distance * a)
    ta = v / a
    tc = (distance - v * ta) / v
    total = 2.0 * ta + tc
    t = np.clip(t, 0.0, total)
    acc, cru, dec = t < ta, (t >= ta) & (t < ta + tc), t >= ta + tc
    x = np.where(acc, 0.5 * a * t * t, 0.0)
    x = np.where(cru, 0.5 * v * ta + v * (t - ta), x)
    x = np.where(dec, distance - 0.5 * a * (total - t) ** 2, x)
    vel = np.where(acc, a * t, np.where(cru, v, a * (total - t)))
    return x, vel


def move_duration(distance: float, v: float, a: float) -> float:
    """Duration (s) of a trapezoidal-speed move of ``distance`` m."""
    if distance * a < v * v:
        return 2.0 * math.sqrt(distance / a)
    return distance / v + v / a


def trolley_motion(config: SimulationConfig) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Stamps (K,) s, true ``s`` (K,) m and signed speed (K,) m/s of the forward-stop-back run."""
    c = config
    move = move_duration(c.forward_distance, c.speed, c.acceleration)
    total = c.initial_wait + move + c.stop_duration + move + c.final_wait
    k = np.arange(math.floor(total * c.rate + 1e-9) + 1)
    t_rel = k / c.rate
    t1 = c.initial_wait
    t3 = t1 + move + c.stop_duration
    x1, v1 = _trapezoid(t_rel - t1, c.forward_distance, c.speed, c.acceleration)
    x2, v2 = _trapezoid(t_rel - t3, c.forward_distance, c.speed, c.acceleration)
    return sample_stamps(c, len(k)), c.start_distance + x1 - x2, v1 - v2


def sample_stamps_ns(config: SimulationConfig, n: int) -> IntArray:
    """Integer-ns stamps of the first ``n`` samples (exact: start + k × period)."""
    k = np.arange(n, dtype=np.int64)
    return np.int64(round(config.start_time * 1e9)) + k * np.int64(round(1e9 / config.rate))


def sample_stamps(config: SimulationConfig, n: int) -> FloatArray:
    """Float-second stamps, bit-identical to ``sec + nanosec × 1e-9`` of the message stamps."""
    ns = sample_stamps_ns(config, n)
    sec, nsec = np.divmod(ns, np.int64(1_000_000_000))
    return sec.astype(float) + nsec.astype(float) * 1e-9


# ---------------------------------------------------------------- ground truth


def _rear_left(a: Line, u_front: FloatArray, front: FloatArray, wheelbase: float) -> FloatArray:
    """Left-rail points (ENU) ``wheelbase`` m (Euclidean) behind ``front`` (Newton on u)."""
    u = u_front - wheelbase
    for _ in range(20):
        p = a.rails_enu(u)[0]
        d = p - front
        dp = a.rail_derivative_enu(u, side="left")
        step = (np.einsum("ij,ij->i", d, d) - wheelbase**2) / (2.0 * np.einsum("ij,ij->i", d, dp))
        u = u - step
        if np.max(np.abs(step), initial=0.0) < 1e-12:
            break
    return a.rails_enu(u)[0]


def trolley_frames(
    a: Line, s: FloatArray, *, wheelbase: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """True wheel contacts and body frame at left arc lengths ``s`` (N,), all ENU.

    Returns (front-left (N, 3), front-right (N, 3), rear-left (N, 3),
    body→ENU rotation matrices (N, 3, 3), right-rail u of the front-right contact (N,)).
    """
    u = a.u_of_s_left(s)
    fl = a.rails_enu(u)[0]
    u_r, fr = a.closest_enu(fl, side="right", u_guess=u)
    rl = _rear_left(a, u, fl, wheelbase)
    x = fl - rl
    x /= np.linalg.norm(x, axis=1)[:, None]
    y = fl - fr
    y /= np.linalg.norm(y, axis=1)[:, None]
    z = np.cross(x, y)
    z /= np.linalg.norm(z, axis=1)[:, None]
    y = np.cross(z, x)
    return fl, fr, rl, np.stack([x, y, z], axis=2), u_r


def ground_truth(
    a: Line, stamps: FloatArray, s: FloatArray, speed: FloatArray, *, wheelbase: float
) -> tuple[GroundTruth, FloatArray]:
    """The true trajectory at ``stamps`` and the right-rail arc length of the front-right wheel."""
    # Repeated s (while stopped) computed once.
    s_u, inv = np.unique(s, return_inverse=True)
    fl, fr, rl, rot_enu, u_r = trolley_frames(a, s_u, wheelbase=wheelbase)
    s_right = a.s_right(u_r)[inv]
    m = a.enu_to_ecef_rotation
    rot = np.einsum("ij,njk->nik", m, rot_enu)[inv]
    d = a.rail_derivative_enu(a.u_of_s_left(s_u), side="left")
    tangent = (d / np.linalg.norm(d, axis=1)[:, None])[inv]
    v_enu = tangent * speed[:, None]
    v_body = np.einsum("nji,nj->ni", rot_enu[inv], v_enu)
    r = Rotation.from_matrix(rot)
    dt = np.diff(stamps)
    if len(stamps) > 1:
        w = (r[:-1].inv() * r[1:]).as_rotvec() / dt[:, None]
        omega = np.vstack([w, w[-1:]])
    else:
        omega = np.zeros((len(stamps), 3))
    truth = GroundTruth(
        stamps=stamps,
        s=s,
        positions=a.enu_to_ecef(fl)[inv],
        quaternions=r.as_quat(),
        linear_velocity=v_body,
        angular_velocity=omega,
        front_right=a.enu_to_ecef(fr)[inv],
        rear_left=a.enu_to_ecef(rl)[inv],
    )
    return truth, s_right


# ---------------------------------------------------------------- sensors


def _survey(a: Line, c: SimulationConfig, rng: np.random.Generator) -> Survey:
    s_pts = np.arange(0.0, a.left_length + 1e-9, c.survey_spacing)
    if len(s_pts) < 4:
        raise SimulationError(
            f"survey spacing {c.survey_spacing} m gives {len(s_pts)} points on a "
            f"{a.left_length:.1f} m line; the track file needs >= 4"
        )
    u = a.u_of_s_left(s_pts)
    left_true, right_true = a.rails_ecef(u)  # cross-sections of the centreline
    if c.survey_model == "trolley":
        common = rng.normal(0.0, c.survey_common_sigma, left_true.shape)
        left = left_true + common + rng.normal(0.0, c.survey_rail_sigma, left_true.shape)
        right = right_true + common + rng.normal(0.0, c.survey_rail_sigma, right_true.shape)
        sigma = math.hypot(c.survey_common_sigma, c.survey_rail_sigma)
    else:
        left = left_true + rng.normal(0.0, c.survey_sigma, left_true.shape)
        right = right_true + rng.normal(0.0, c.survey_sigma, right_true.shape)
        sigma = c.survey_sigma
    n = c.landmarks
    lo, hi = c.landmark_span or (c.start_distance, c.start_distance + c.forward_distance)
    lm_s = lo + (hi - lo) * (np.arange(n) + 0.5) / max(n, 1)
    u_lm = a.u_of_s_left(lm_s)
    centre = a.centerline_enu(u_lm)
    theta = a.heading(u_lm)
    normal = np.column_stack([-np.sin(theta), np.cos(theta), np.zeros(n)])
    side = np.where(np.arange(n) % 2 == 0, -1.0, 1.0)  # first target right of the track
    lateral = 0.5 * c.gauge + c.landmark_offset
    lm_enu = centre + normal * (side * lateral)[:, None]
    lm_enu[:, 2] += c.landmark_height
    lm_true = a.enu_to_ecef(lm_enu).reshape(-1, 3)
    lm = lm_true + rng.normal(0.0, c.landmark_sigma, lm_true.shape)
    return Survey(
        left=left,
        right=right,
        landmark_ids=tuple(f"T{i + 1}" for i in range(n)),
        landmarks=lm,
        landmarks_true=lm_true,
        left_s_true=s_pts,
        sigma=sigma,
    )


def _slip(
    stamps: FloatArray,
    ds_left: FloatArray,
    ds_right: FloatArray,
    speed: FloatArray,
    c: SimulationConfig,
    rng: np.random.Generator,
) -> tuple[FloatArray, FloatArray, tuple[tuple[float, float, str, float], ...]]:
    """Cumulative extra wheel travel (m) from random slip episodes while moving."""
    extra = [np.zeros(len(stamps)), np.zeros(len(stamps))]
    windows: list[tuple[float, float, str, float]] = []
    moving = np.flatnonzero(np.abs(speed) > 0.2 * c.speed)
    if c.slip_episodes == 0 or len(moving) == 0 or c.slip_max == 0.0:
        return np.zeros(len(stamps)), np.zeros(len(stamps)), ()
    t_mid = 0.5 * (stamps[1:] + stamps[:-1])  # of each increment
    inc = [ds_left, ds_right]
    for _ in range(c.slip_episodes):
        t0 = float(stamps[rng.choice(moving)])
        dur = float(rng.uniform(*c.slip_duration))
        wheel = int(rng.integers(0, 2))
        ratio = float(rng.uniform(0.25, 1.0) * c.slip_max * rng.choice([-1.0, 1.0]))
        phase = (t_mid - t0) / dur
        win = np.where((phase > 0.0) & (phase < 1.0), np.sin(np.pi * phase) ** 2, 0.0)
        extra[wheel][1:] += ratio * win * inc[wheel]
        windows.append((t0, t0 + dur, ("left", "right")[wheel], ratio))
    return np.cumsum(extra[0]), np.cumsum(extra[1]), tuple(windows)


def encoder_readings(
    stamps: FloatArray,
    s: FloatArray,
    s_right: FloatArray,
    speed: FloatArray,
    c: SimulationConfig,
    rng: np.random.Generator,
) -> Encoders:
    """Wheel encoders rolling the true left/right rail distances ``s``/``s_right`` (m) with
    the config's radius errors, slip episodes and tick quantisation."""
    left_true = s - s[0]
    right_true = s_right - s_right[0]
    slip_l, slip_r, windows = _slip(stamps, np.diff(left_true), np.diff(right_true), speed, c, rng)
    r_err_right = c.radius_error if c.right_radius_error is None else c.right_radius_error
    r_l = c.wheel_radius * (1.0 + c.radius_error)
    r_r = c.wheel_radius * (1.0 + r_err_right)
    angle0 = rng.uniform(0.0, TWO_PI, 2)  # wheels start at an arbitrary angle
    tpr = c.ticks_per_revolution
    ang_l = angle0[0] + (left_true + slip_l) / r_l
    ang_r = angle0[1] + (right_true + slip_r) / r_r
    ticks_l = np.floor(ang_l * tpr / TWO_PI).astype(np.int64)
    ticks_r = np.floor(ang_r * tpr / TWO_PI).astype(np.int64)
    return Encoders(
        left_ticks=ticks_l + c.tick_offset,
        right_ticks=ticks_r + c.tick_offset,
        left_angle=ticks_l * (TWO_PI / tpr),
        right_angle=ticks_r * (TWO_PI / tpr),
        left_true_distance=left_true,
        right_true_distance=right_true,
        left_slip=slip_l,
        right_slip=slip_r,
        slip_windows=windows,
    )


def landmark_detections(
    truth: GroundTruth, survey: Survey, c: SimulationConfig, rng: np.random.Generator
) -> Detections:
    """One detection per target per pass: at the first sample after it comes abeam."""
    rot = Rotation.from_quat(truth.quaternions)
    events: list[tuple[int, int]] = []
    for j, target in enumerate(survey.landmarks_true):
        body = rot.inv().apply(target - truth.positions)
        x = body[:, 0]
        k = np.flatnonzero(np.sign(x[1:]) != np.sign(x[:-1])) + 1
        events += [(int(i), j) for i in k]
    events.sort()
    idx = np.array([e[0] for e in events], dtype=np.int64)
    tgt = np.array([e[1] for e in events], dtype=np.int64)
    if len(events) == 0:
        z = np.zeros((0, 3))
        return Detections(stamps=np.zeros(0), ids=(), points=z, points_true=z.copy())
    p_true = (
        Rotation.from_quat(truth.quaternions[idx])
        .inv()
        .apply(survey.landmarks_true[tgt] - truth.positions[idx])
    )
    rng_range = np.linalg.norm(p_true, axis=1)
    unit = p_true / rng_range[:, None]
    noisy = unit * (rng_range + rng.normal(0.0, c.range_sigma, len(idx)))[:, None]
    noisy = Rotation.from_rotvec(rng.normal(0.0, c.angle_sigma, (len(idx), 3))).apply(noisy)
    return Detections(
        stamps=truth.stamps[idx],
        ids=tuple(survey.landmark_ids[j] for j in tgt),
        points=np.atleast_2d(noisy),
        points_true=np.atleast_2d(p_true),
    )


def _fixes(a: Line, truth: GroundTruth, c: SimulationConfig, rng: np.random.Generator) -> Fixes:
    cov = np.diag([c.fix_sigma_horizontal**2, c.fix_sigma_horizontal**2, c.fix_sigma_vertical**2])
    if c.fixes == 0:
        return Fixes(stamps=np.zeros(0), lla=np.zeros((0, 3)), covariance=cov)
    t = truth.stamps[0] + c.fix_time + np.arange(c.fixes, dtype=float)
    idx = np.clip(np.searchsorted(truth.stamps, t - 1e-9), 0, len(truth.stamps) - 1)
    noise_enu = rng.normal(0.0, 1.0, (c.fixes, 3)) * np.sqrt(np.diag(cov))
    # A local ENU offset at the fix point; the line's ENU frame differs by < 1e-4 rad.
    noisy = truth.positions[idx] + noise_enu @ a.enu_to_ecef_rotation.T
    return Fixes(stamps=truth.stamps[idx], lla=np.atleast_2d(ecef_to_lla(noisy)), covariance=cov)


# ---------------------------------------------------------------- the run


def simulate(
    config: SimulationConfig | None = None, *, alignment: Line | None = None
) -> SimulatedRun:
    """Simulate the survey and one trolley run (default: the paper's, 220 m out and back).

    ``alignment``: the true line, an analytic ``Alignment`` or a design
    (``DesignTruth(load_design_alignment(...))``); default: ``default_alignment``.
    """
    c = config if config is not None else SimulationConfig()
    c.validate()
    a = (
        alignment
        if alignment is not None
        else default_alignment(
            length=c.line_length, gauge=c.gauge, origin=c.origin, azimuth_deg=c.azimuth_deg
        )
    )
    # Independent streams: changing the run's options does not change the survey.
    seeds = np.random.SeedSequence(c.seed).spawn(4)
    if c.run_seed is not None:  # the same survey, another run
        seeds[1:] = np.random.SeedSequence(c.run_seed).spawn(3)
    rng_survey, rng_enc, rng_det, rng_fix = (np.random.default_rng(s) for s in seeds)
    last = math.floor(a.left_length / c.survey_spacing + 1e-9) * c.survey_spacing
    s_end = c.start_distance + c.forward_distance
    if s_end > last - 1.0:
        raise SimulationError(
            f"start_distance + forward_distance = {s_end:.1f} m runs beyond the surveyed line "
            f"(last surveyed point at {last:.1f} m; increase the line length)"
        )
    survey = _survey(a, c, rng_survey)
    stamps, s, speed = trolley_motion(c)
    truth, s_right = ground_truth(a, stamps, s, speed, wheelbase=c.wheelbase)
    enc = encoder_readings(stamps, s, s_right, speed, c, rng_enc)
    det = landmark_detections(truth, survey, c, rng_det)
    fixes = _fixes(a, truth, c, rng_fix)
    info = {
        "duration_s": float(stamps[-1] - stamps[0]),
        "samples": float(len(stamps)),
        "left_rail_length_m": a.left_length,
        "max_curvature_1pm": float(np.max(np.abs(a.curvature(np.linspace(0, a.length, 2001))))),
    }
    return SimulatedRun(
        config=c,
        alignment=a,
        survey=survey,
        truth=truth,
        encoders=enc,
        detections=det,
        fixes=fixes,
        info=info,
    )


def start_track_distance(run: SimulatedRun) -> float:
    """Track distance (m) of the true start position on the *surveyed* model (track.py)."""
    from rail_localization.track import Landmark, track_from_points

    landmarks = [
        Landmark(id=i, position=p)
        for i, p in zip(run.survey.landmark_ids, run.survey.landmarks, strict=True)
    ]
    track = track_from_points(
        run.survey.left, run.survey.right, landmarks=landmarks, rail_head_distance=run.config.gauge
    )
    return float(track.project(run.truth.positions[0]))
