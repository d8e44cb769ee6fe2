"""Survey smoothing (track-file key ``survey_sigma``): smoothing splines for noisy surveys.

Natural cubic smoothing splines by the Reinsch algorithm (banded, O(n); Green & Silverman
§2.1), the smoothing parameter λ by the unbiased risk estimate (Mallows' C_p) for the known
survey noise, in the Demmler–Reinsch basis; long lines choose λ on evenly spread windows.
`smooth_survey` applies this to a two-rail survey (centreline, gauge, cant).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline
from scipy.linalg import solveh_banded

from rail_localization.geodesy import enu_basis, geodetic_up
from rail_localization.track.projection import RailSpline

FloatArray = NDArray[np.float64]

_DR_MAX = 512  # stations up to which λ is chosen on the whole line (dense eigenproblem)
_DR_WINDOW = 256  # stations per window for choosing λ on longer lines
_DR_WINDOWS = 8  # windows, spread evenly along the line


def _reinsch_bands(x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Q's three nonzero diagonals (column j: rows j, j+1, j+2) and R's two (Green & Silverman
    §2.1) for the natural cubic spline on knots x: Q' f = R γ, γ the interior second derivatives."""
    h = np.diff(x)
    q0, q2 = 1.0 / h[:-1], 1.0 / h[1:]
    return q0, -q0 - q2, q2, np.stack([(h[:-1] + h[1:]) / 3.0, h[1:] / 6.0])


def _reinsch(x: FloatArray, y: FloatArray, lam: float) -> FloatArray:
    """Smoothing-spline fit f (n, m) minimising Σ|y - f|² + λ ∫|f''|² (natural cubic, knots x),
    by the Reinsch algorithm: (R + λ Q'Q) γ = Q'y, f = y - λ Q γ (banded, O(n))."""
    q0, q1, q2, r = _reinsch_bands(x)
    m = len(q0)
    ab = np.zeros((3, m))
    ab[2] = r[0] + lam * (q0 * q0 + q1 * q1 + q2 * q2)
    ab[1, 1:] = r[1, :-1] + lam * (q1[:-1] * q0[1:] + q2[:-1] * q1[1:])
    ab[0, 2:] = lam * q2[:-2] * q0[2:]
    qty = q0[:, None] * y[:-2] + q1[:, None] * y[1:-1] + q2[:, None] * y[2:]
    g = solveh_banded(ab, qty)
    qg = np.zeros_like(y)
    qg[:-2] += q0[:, None] * g
    qg[1:-1] += q1[:, None] * g
    qg[2:] += q2[:, None] * g
    return np.asarray(y - lam * qg, dtype=float)


def _ubre_lams(
    x: FloatArray, y: FloatArray, var: float, shared: bool
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """λ minimising the unbiased risk estimate RSS(λ) + 2 var·edf(λ) (Mallows' C_p, noise
    variance ``var`` known), per column of y (n, m) or one shared by all; Demmler–Reinsch basis
    K = Q R⁻¹ Q' = U diag(k) U' (dense: n <= _DR_MAX). Returns (λ (m,), fit (n, m), edf (m,))."""
    q0, q1, q2, r = _reinsch_bands(x)
    n, m = len(x), len(q0)
    Q = np.zeros((n, m))
    j = np.arange(m)
    Q[j, j], Q[j + 1, j], Q[j + 2, j] = q0, q1, q2
    R = np.diag(r[0]) + np.diag(r[1, :-1], 1) + np.diag(r[1, :-1], -1)
    k, U = np.linalg.eigh(Q @ np.linalg.solve(R, Q.T))
    k = np.maximum(k, 0.0)
    z2 = (U.T @ y) ** 2  # (n, cols)
    k_lo = k[2] if n > 2 else k[-1]  # smallest non-null eigenvalue (null space: lines)
    grid = np.logspace(math.log10(1e-3 / k[-1]), math.log10(1e4 / max(k_lo, 1e-300)), 241)
    shrink = grid[:, None] * k[None, :] / (1.0 + grid[:, None] * k[None, :])  # (G, n): I - A
    edf = (1.0 - shrink).sum(axis=1)  # (G,)
    rss = (shrink**2) @ z2  # (G, cols)
    if shared:
        best = np.full(y.shape[1], int(np.argmin(rss.sum(axis=1) + 2.0 * var * y.shape[1] * edf)))
    else:
        best = np.argmin(rss + 2.0 * var * edf[:, None], axis=0)
    lams = grid[best]
    fit = U @ ((1.0 - shrink[best]).T * (U.T @ y))
    return lams, fit, edf[best]


def _smooth_columns(x: FloatArray, y: FloatArray, var: float, *, shared: bool) -> FloatArray:
    """Smoothing-spline fit (n, m) of each column of y over x, λ by the unbiased risk for noise
    variance ``var``. Longer lines: λ is the geometric median of the λ chosen on evenly spread
    windows of _DR_WINDOW stations, then one O(n) banded fit of the whole line."""
    if len(x) <= _DR_MAX:
        return _ubre_lams(x, y, var, shared)[1]
    starts = np.linspace(0, len(x) - _DR_WINDOW, _DR_WINDOWS).astype(int)
    lams = np.array(
        [_ubre_lams(x[i : i + _DR_WINDOW], y[i : i + _DR_WINDOW], var, shared)[0] for i in starts]
    )  # (windows, m)
    lam = np.exp(np.median(np.log(lams), axis=0))
    if shared:
        return _reinsch(x, y, float(lam[0]))
    return np.column_stack([_reinsch(x, y[:, [c]], float(lam[c]))[:, 0] for c in range(len(lam))])


def _pair_right(left: FloatArray, right: FloatArray) -> FloatArray:
    """Right-rail points across from each left station: the surveyed ones when the survey is
    paired (same count, each pair across the track), else the closest points on the
    interpolating right-rail spline."""
    if len(left) == len(right):
        c = 0.5 * (left + right)
        t = np.gradient(c, axis=0)
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        gap = np.linalg.norm(np.diff(c, axis=0), axis=1)
        near = np.minimum(np.concatenate([gap[:1], gap]), np.concatenate([gap, gap[-1:]]))
        if np.all(np.abs(np.einsum("ij,ij->i", right - left, t)) < 0.25 * near):
            return right
    return np.asarray(RailSpline(right, name="right_rail").closest(left).point, dtype=float)


def smooth_survey(
    left: FloatArray, right: FloatArray, sigma: float
) -> tuple[FloatArray, FloatArray]:
    """Smoothed rail stations (ECEF, m) from a survey with independent noise σ per coordinate.

    The centreline (mean of the rails, noise σ/√2) is smoothed per axis with one λ, and the
    rail-to-rail vector is split, in the frame of the smoothed centreline (horizontal tangent,
    left normal, geodetic up), into its along-track part, its length (gauge) and its up part
    (cross-level = cant), each smoothed on its own (noise √2σ); λ by the unbiased risk
    (Mallows' C_p) with that known noise. Rails are rebuilt as centreline ∓ half the vector.
    """
    o = left[0]
    lft = left - o
    rgt = _pair_right(left, right) - o
    c_raw = 0.5 * (lft + rgt)
    x = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c_raw, axis=0), axis=1))])
    # In ENU about the middle station: the horizontal axes share one λ (the fit does not depend
    # on the line's heading), the height (grades, long vertical curves) gets its own.
    B = enu_basis(c_raw[len(c_raw) // 2] + o)
    c_enu = c_raw @ B.T
    c_enu[:, :2] = _smooth_columns(x, c_enu[:, :2], 0.5 * sigma**2, shared=True)
    c_enu[:, 2:] = _smooth_columns(x, c_enu[:, 2:], 0.5 * sigma**2, shared=True)
    c = c_enu @ B
    cs = CubicSpline(x, c, axis=0, bc_type="natural")  # = the smoothing spline
    t = cs(x, 1)
    up = geodetic_up(c + o)
    nrm = np.cross(up, t)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    th = np.cross(nrm, up)
    d = rgt - lft
    lat_sign = -1.0 if np.median(np.einsum("ij,ij->i", d, nrm)) < 0.0 else 1.0
    comps = np.column_stack(
        [np.einsum("ij,ij->i", d, th), np.linalg.norm(d, axis=1), np.einsum("ij,ij->i", d, up)]
    )
    # Design cant follows horizontal curvature (equilibrium cant; ramps on the transitions):
    # regress the cross-level on it, then smooth what the curvature does not explain.
    # (not-a-knot: the natural spline's zero end curvature would bias the ends)
    nak = CubicSpline(x, c, axis=0)
    t1 = nak(x, 1)
    kappa = np.einsum("ij,ij->i", np.cross(t1, nak(x, 2)), up) / np.linalg.norm(t1, axis=1) ** 3
    kk = float(kappa @ kappa)
    gain = float(kappa @ comps[:, 2]) / kk if kk > 0.0 else 0.0
    comps[:, 2] -= gain * kappa
    a, g, cl = _smooth_columns(x, comps, 2.0 * sigma**2, shared=False).T
    cl = cl + gain * kappa
    lat = lat_sign * np.sqrt(np.maximum(g * g - a * a - cl * cl, 0.0))
    ds = a[:, None] * th + lat[:, None] * nrm + cl[:, None] * up
    return c - 0.5 * ds + o, c + 0.5 * ds + o
