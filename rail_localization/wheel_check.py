"""The offline wheel-radius check: the encoder scale the fixes and landmarks see (no rclpy).

`estimate_encoder_scale` is a Theil–Sen median of Δs_obs / Δd over pairs of observations
(the recorded fixes, accepted or not, and body-frame landmark detections associated without
the gate by `associate_detections`); `replay.replay_checked` warns, and replays with the
measured scale, when it differs from the configured wheel radius.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rail_localization import bag_io, inputs, stamps
from rail_localization.bag_reader import RawBag
from rail_localization.cdr import deserialize
from rail_localization.pipeline import Recording
from rail_localization.track import TrackModel

FloatArray = NDArray[np.float64]

SCALE_WARN = 0.01  # |encoder scale - 1| above which the wheel radius is reported off
RERUN_REJECTED = 0.1  # rejected fraction of fixes above which a wrong radius is replayed
SCALE_MIN_BASE_M = 20.0  # fix pairs closer than this in travel give no scale slope


@dataclass(frozen=True)
class ScaleEstimate:
    """Encoder scale seen by the fixes: true travel / measured travel (1 = radius right)."""

    scale: float
    pairs: int  # fix pairs the median is over
    fixes: int  # fixes used (accepted or not)

    def radius_message(self, wheel_radius: float) -> str:
        """'wheel radius looks 10 % off: 0.110 m measured vs 0.100 m configured'."""
        pct = abs(self.scale - 1.0) * 100.0
        return (
            f"wheel radius looks {pct:.0f} % off: {wheel_radius * self.scale:.3f} m measured "
            f"vs {wheel_radius:.3f} m configured (encoder scale {self.scale:.4f} from "
            f"{self.fixes} fixes)"
        )


def estimate_encoder_scale(
    rec: Recording,
    detections: tuple[FloatArray, FloatArray, FloatArray] | None = None,
    *,
    min_base: float = SCALE_MIN_BASE_M,
) -> ScaleEstimate | None:
    """Robust encoder scale: the median over pairs of observations of Δs_obs / Δd (Theil–Sen),
    where d is the measured travel (cumulative increments, m) at each observation. Pairs
    closer than ``min_base`` m of travel or than 10 σ of the two are skipped. None with
    fewer than two observations.

    Observations: the recorded fixes, accepted or rejected (the gate has not judged them
    here), and ``detections`` = (d (M,) m, s_obs (M,) m, σ (M,) m) of body-frame landmark
    detections associated without the gate (`associate_detections`).
    """
    fixes = [f for f in rec.fixes if f.source != "initialpose" and np.isfinite(f.s_obs)]
    inc = np.asarray(rec.increments, dtype=float)
    travel = np.concatenate([[0.0], np.cumsum(inc)])
    idx = np.clip(np.array([f.index for f in fixes], dtype=np.int64), 0, len(inc))
    d = travel[idx]
    s_obs = np.array([f.s_obs for f in fixes], dtype=float)
    sigma = np.sqrt(np.maximum(np.array([f.variance for f in fixes], dtype=float), 0.0))
    if detections is not None:
        d = np.concatenate([d, detections[0]])
        s_obs = np.concatenate([s_obs, detections[1]])
        sigma = np.concatenate([sigma, detections[2]])
    n = len(d)
    if n < 2:
        return None
    if n > 2000:  # bounded pair count: an even subsample
        keep = np.linspace(0, n - 1, 2000).astype(np.intp)
        d, s_obs, sigma = d[keep], s_obs[keep], sigma[keep]
    i, j = np.triu_indices(len(d), 1)
    dd = d[j] - d[i]
    base = np.maximum(min_base, 10.0 * np.hypot(sigma[i], sigma[j]))
    ok = np.abs(dd) >= base
    if np.count_nonzero(ok) < 1:
        return None
    slopes = (s_obs[j] - s_obs[i])[ok] / dd[ok]
    return ScaleEstimate(float(np.median(slopes)), int(np.count_nonzero(ok)), n)


SCALE_SEARCH = (0.7, 1.3, 0.0005)  # scales tried when associating detections without the gate


def associate_detections(
    rec: Recording,
    stamps: FloatArray,
    points_body: FloatArray,
    track: TrackModel,
    *,
    match_radius: float,
    sigma: float,
) -> tuple[FloatArray, FloatArray, FloatArray] | None:
    """Body-frame landmark detections (stamps (M,) s, points (M, 3) m in base_link) turned
    into observations (d, s_obs, σ) without the gate: for every scale in `SCALE_SEARCH`, the
    predicted s = s0 + scale · d places each target at s + x_body; the scale that puts the
    most targets within ``match_radius`` of a surveyed landmark (``track.landmark_s``) gives
    the association, and s_obs = s_landmark − x_body. None without landmarks or detections.
    """
    lm = np.sort(np.asarray(track.landmark_s, dtype=float))
    t_rec = np.asarray(rec.stamps, dtype=float)
    if len(lm) == 0 or len(stamps) == 0 or len(t_rec) < 2:
        return None
    travel = np.cumsum(np.asarray(rec.increments, dtype=float))
    inside = (stamps >= t_rec[0]) & (stamps <= t_rec[-1])
    d = np.interp(stamps[inside], t_rec, travel)
    x = points_body[inside, 0]
    if len(d) == 0:
        return None
    k = np.arange(*SCALE_SEARCH)
    target = rec.s0 + k[:, None] * d[None, :] + x[None, :]  # (K, M) predicted target s
    j = np.clip(np.searchsorted(lm, target), 1, len(lm) - 1)
    nearest = np.where(np.abs(lm[j] - target) < np.abs(lm[j - 1] - target), lm[j], lm[j - 1])
    hits = np.abs(nearest - target) <= match_radius
    score = hits.sum(axis=1) - np.abs(k - 1.0) * 1e-3  # ties: the scale closest to 1
    best = int(np.argmax(score))
    use = hits[best]
    if np.count_nonzero(use) == 0:
        return None
    s_obs = nearest[best][use] - x[use]
    return d[use], s_obs, np.full(int(np.count_nonzero(use)), float(sigma))


def body_detections(raw: RawBag, settings: Any) -> tuple[FloatArray, FloatArray]:
    """Stamps (s) and base_link points (m) of the bag's body-frame landmark detections."""
    k = raw.topic("/landmarks")
    if k is None:
        return np.zeros(0), np.zeros((0, 3))
    st, pts = [], []
    for data, t_ns in zip(raw.raws[k], raw.times[k], strict=True):
        m = deserialize(data, bag_io.POINT_STAMPED)
        if inputs.landmark_in_earth(m.header.frame_id, settings.frame_id):
            continue
        p = (m.point.x, m.point.y, m.point.z)
        if not all(np.isfinite(p)):
            continue
        stamp = m.header.stamp
        st.append(stamps.to_seconds(int(t_ns) if stamps.is_zero(stamp) else stamps.of_time(stamp)))
        pts.append(p)
    return np.asarray(st, dtype=float), np.asarray(pts, dtype=float).reshape(-1, 3)
