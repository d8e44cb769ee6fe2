"""MEMS gyro model about the body z axis (REP 103 ``base_link``: up, the track normal).

The rail trolley's yaw rate about its own z axis is ``v·κ(s)`` (plus small terms from cant
and grade changes); a gyro measures it with white angle noise (angle random walk), a
turn-on bias, a slowly wandering bias (rate random walk) and the Earth's rotation projected
on the local vertical (a constant on a level track, indistinguishable from bias). Everything
is plain numpy; every random number comes from the generator the caller passes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rail_localization.errors import RailLocalizationError

FloatArray = NDArray[np.float64]

EARTH_RATE = 7.2921150e-5  # rad/s
DEG_PER_HOUR = math.pi / 180.0 / 3600.0  # rad/s


class ImuError(RailLocalizationError):
    """A gyro model parameter out of range."""


@dataclass(frozen=True, kw_only=True)
class GyroModel:
    """MEMS-grade z gyro (defaults: a good industrial MEMS part).

    ``arw``: angle random walk, rad/√s (0.15 °/√h ≈ 4.4e-5); ``bias_sigma``: 1σ of the
    turn-on bias, rad/s (20 °/h); ``bias_walk``: rate random walk of the bias, rad/s/√s;
    ``earth_rate``: add Ω⊕·sin(latitude) (the vertical component of the Earth's rotation).
    """

    arw: float = 0.15 * math.pi / 180.0 / 60.0
    bias_sigma: float = 20.0 * DEG_PER_HOUR
    bias_walk: float = 1e-7
    earth_rate: bool = True

    def validate(self) -> None:
        """Raise ImuError naming the first bad parameter."""
        for name in ("arw", "bias_sigma", "bias_walk"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ImuError(f"gyro {name} must be a finite number >= 0, got {v}")


def simulate_gyro(
    stamps: ArrayLike,
    yaw: ArrayLike,
    model: GyroModel,
    rng: np.random.Generator,
    *,
    latitude_deg: float = 0.0,
) -> tuple[FloatArray, FloatArray]:
    """Gyro z readings at ``stamps`` (K,) s for the true body yaw ``yaw`` (K,) rad (cumulative).

    Reading k is the mean rate over (stamps[k-1], stamps[k]] plus bias and noise (reading 0
    is bias and noise only). Returns (rates (K,) rad/s, true bias incl. Earth rate (K,) rad/s).
    """
    model.validate()
    t = np.asarray(stamps, dtype=float)
    y = np.asarray(yaw, dtype=float)
    if t.shape != y.shape or t.ndim != 1:
        raise ImuError(f"stamps {t.shape} and yaw {y.shape} must be equal 1-D shapes")
    dt = np.diff(t, prepend=t[0] - (t[1] - t[0] if len(t) > 1 else 1.0))
    if np.any(dt <= 0.0):
        raise ImuError("stamps must increase strictly")
    true_rate = np.diff(y, prepend=y[0]) / dt
    bias = rng.normal(0.0, model.bias_sigma) + np.cumsum(
        rng.normal(0.0, 1.0, len(t)) * model.bias_walk * np.sqrt(dt)
    )
    if model.earth_rate:
        bias = bias + EARTH_RATE * math.sin(math.radians(latitude_deg))
    noise = rng.normal(0.0, 1.0, len(t)) * model.arw / np.sqrt(dt)
    return true_rate + bias + noise, bias


def yaw_increments(stamps: ArrayLike, rates: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Yaw increments (K,) rad and intervals (K,) s from rate readings (rectangle rule).

    Reading k covers (stamps[k-1], stamps[k]]; element 0 is a zero increment over 0 s.
    """
    t = np.asarray(stamps, dtype=float)
    w = np.asarray(rates, dtype=float)
    dt = np.diff(t, prepend=t[0])
    return w * dt, dt
