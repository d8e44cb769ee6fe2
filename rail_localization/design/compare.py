"""Survey against design: every surveyed rail point's deviation from the design rails.

Deviation = surveyed point − exact design rail point, in the design's cross-section frame:
``along`` (horizontal tangent), ``cross`` (horizontal, + to the left of increasing ``s``)
and ``vertical`` (geodetic up), in mm. The design point of a surveyed point lies in the
design's vertical cross-section (the plane normal to the horizontal tangent) through: for
a paired survey (as many left as right points, each pair across the track) the pair's
midpoint, so ``along`` shows how far each rail point lies ahead of (+) or behind that
cross-section; otherwise the point itself (``along`` = 0 by construction). A shift of a
whole pair along the track is not observable from coordinates alone.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from rail_localization.design.elements import DesignError
from rail_localization.design.rails import DesignAlignment
from rail_localization.geodesy import ECEF_CRS, UnknownCRSError, to_ecef
from rail_localization.track import TrackModel

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Deviations:
    """Deviations of one rail's surveyed points (N,): track distance, station, along/cross/up m."""

    rail: str
    s: FloatArray
    station: FloatArray
    along: FloatArray
    cross: FloatArray
    vertical: FloatArray

    def stats(self) -> dict[str, float]:
        """RMS and max |value| (mm) of each component."""
        out: dict[str, float] = {}
        for k in ("along", "cross", "vertical"):
            v = getattr(self, k) * 1e3
            out[f"{k}_rms_mm"] = float(np.sqrt(np.mean(v * v))) if len(v) else math.nan
            out[f"{k}_max_mm"] = float(np.max(np.abs(v))) if len(v) else math.nan
        return out


def read_survey(path: str | Path) -> tuple[FloatArray, FloatArray]:
    """Left and right surveyed rail points (ECEF, m) of a contract track YAML."""
    src = str(path)
    try:
        doc = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise DesignError(f"{src}: file not found (expected a survey track YAML)") from exc
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise DesignError(f"{src}: cannot read the survey ({' '.join(str(exc).split())})") from exc
    if not isinstance(doc, dict):
        raise DesignError(f"{src}: expected a mapping with keys crs, left_rail, right_rail")
    crs = doc.get("crs") or ECEF_CRS
    rails = []
    for key in ("left_rail", "right_rail"):
        if key not in doc:
            raise DesignError(f"{src}: key '{key}': missing (expected a list of [x, y, z])")
        try:
            p = np.asarray(doc[key], dtype=float)
        except (TypeError, ValueError) as exc:
            raise DesignError(f"{src}: key '{key}': expected a list of [x, y, z]") from exc
        if p.ndim != 2 or p.shape[1] != 3 or len(p) < 1 or not np.all(np.isfinite(p)):
            raise DesignError(f"{src}: key '{key}': expected a list of finite [x, y, z]")
        try:
            rails.append(to_ecef(p, str(crs)))
        except UnknownCRSError as exc:
            raise DesignError(f"{src}: key 'crs': {exc}") from exc
    return rails[0], rails[1]


def cross_section_u(design: DesignAlignment, points: FloatArray, u_guess: FloatArray) -> FloatArray:
    """Centreline ``u`` (m) of the design's vertical cross-section through each ECEF point:
    (p − c(u)) · t(u) = 0 with the horizontal tangent t (Newton, numeric derivative)."""
    u = np.clip(np.asarray(u_guess, dtype=float), 0.0, design.length)
    h = 1e-3
    for _ in range(8):
        f = _along(design, points, u)
        df = (_along(design, points, u + h) - _along(design, points, u - h)) / (2.0 * h)
        step = f / np.where(np.abs(df) > 1e-6, df, -1.0)
        u = np.clip(u - step, 0.0, design.length)
        if np.max(np.abs(step), initial=0.0) < 1e-9:
            break
    return u


def _along(design: DesignAlignment, points: FloatArray, u: FloatArray) -> FloatArray:
    c, t, _, _ = design.frame_ecef(u)
    return np.asarray(np.einsum("ij,ij->i", points - c, t), dtype=float)


def _station(track: TrackModel, s: FloatArray) -> FloatArray:
    st = getattr(track, "stationing", None)
    return np.asarray(st.station(s), dtype=float) if st is not None else np.asarray(s, float)


def compare(track: TrackModel, left: FloatArray, right: FloatArray) -> list[Deviations]:
    """Deviations of the surveyed ``left``/``right`` points (ECEF, m) from the exact design
    rails of a design model (``track.design``, as ``load_design`` returns)."""
    design = getattr(track, "design", None)
    stationing = getattr(track, "stationing", None)
    if design is None or stationing is None:
        raise DesignError(f"{track.source}: not a design alignment (compare needs one)")
    paired = len(left) == len(right)
    sets = [0.5 * (left + right)] * 2 if paired else [left, right]
    out: list[Deviations] = []
    for name, pts, ref, k in (("left", left, sets[0], 0), ("right", right, sets[1], 1)):
        guess = stationing.u_of_s(np.atleast_1d(np.asarray(track.project(ref), dtype=float)))
        u = cross_section_u(design, ref, guess)
        rail = design.rails_ecef(u)[k]
        _, t, n, z = design.frame_ecef(u)
        dv = pts - rail
        s = stationing.s_of_u(u)
        out.append(
            Deviations(
                name,
                s,
                _station(track, s),
                np.einsum("ij,ij->i", dv, t),
                np.einsum("ij,ij->i", dv, n),
                np.einsum("ij,ij->i", dv, z),
            )
        )
    return out


def write_csv(path: str | Path, devs: list[Deviations]) -> Path:
    """deviations.csv: rail, index, s_m, station_m, along_mm, cross_mm, vertical_mm."""
    p = Path(path)
    with p.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["rail", "index", "s_m", "station_m", "along_mm", "cross_mm", "vertical_mm"])
        for d in devs:
            for i in range(len(d.s)):
                w.writerow(
                    [
                        d.rail,
                        i,
                        f"{d.s[i]:.4f}",
                        f"{d.station[i]:.4f}",
                        f"{d.along[i] * 1e3:.3f}",
                        f"{d.cross[i] * 1e3:.3f}",
                        f"{d.vertical[i] * 1e3:.3f}",
                    ]
                )
    return p


def plot(path: str | Path, devs: list[Deviations], *, title: str = "") -> Path:
    """deviations.png: along, cross and vertical deviation (mm) against the station."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 8))
    FigureCanvasAgg(fig)
    axes = fig.subplots(3, 1, sharex=True)
    for ax, k in zip(axes, ("along", "cross", "vertical"), strict=True):
        for d in devs:
            ax.plot(d.station, getattr(d, k) * 1e3, ".-", ms=3, lw=0.6, label=f"{d.rail} rail")
        ax.set_ylabel(f"{k} (mm)")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[-1].set_xlabel("design station (m)")
    fig.suptitle(title or "survey − design")
    fig.tight_layout()
    p = Path(path)
    fig.savefig(p, dpi=110)
    return p


def summary(devs: list[Deviations]) -> dict[str, Any]:
    """{rail: {points, along/cross/vertical rms and max mm}}."""
    return {d.rail: {"points": len(d.s), **d.stats()} for d in devs}
