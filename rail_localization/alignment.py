"""Analytic railway alignment: straights, clothoids, circular arcs, grades, cant → exact rails.

The horizontal alignment is a sequence of elements along the track centreline, parametrised
by its horizontal arc length ``u`` (m). Heading ``θ`` is the mathematical angle from east,
counter-clockwise (rad); curvature is signed, positive turning left. The vertical profile is
a sequence of constant grades joined by parabolic vertical curves. Cant (superelevation)
raises the outer rail; it is constant on arcs and ramps linearly over the transitions.

The geometry is built in a local east-north-up (ENU) tangent frame at a geodetic origin and
placed in ECEF (EPSG:4978) by the rigid ENU→ECEF transform, so distances and arc lengths are
preserved exactly. The true left-rail arc length ``s`` (m, 0 at ``u = 0``) is what the
trolley's front-left wheel measures.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree
from scipy.special import fresnel

from rail_localization.errors import RailLocalizationError
from rail_localization.geodesy import lla_to_ecef
from rail_localization.mapframe import LocalEnuFrame, MapFrame

FloatArray = NDArray[np.float64]

DEFAULT_ORIGIN: tuple[float, float, float] = (41.1496, -8.6110, 95.0)  # Porto: lat, lon, h
MIN_RADIUS = 150.0  # m
MAX_GRADE = 0.040  # 40 ‰
MAX_CANT = 0.150  # m

_GL_X, _GL_W = np.polynomial.legendre.leggauss(10)


class AlignmentError(RailLocalizationError):
    """An alignment element, profile or parameter outside what the geometry supports."""


@dataclass(frozen=True)
class Straight:
    """A straight of horizontal length ``length`` (m)."""

    length: float


@dataclass(frozen=True)
class Arc:
    """A circular arc: ``length`` (m); ``radius`` (m, > 0 turns left, < 0 right); ``cant`` (m)."""

    length: float
    radius: float
    cant: float = 0.0


@dataclass(frozen=True)
class Clothoid:
    """A clothoid (Euler spiral): curvature linear from ``k_start`` to ``k_end`` (1/m, signed).

    Its cant ramps linearly from the preceding element's cant to the following one's.
    """

    length: float
    k_start: float
    k_end: float


Element = Straight | Arc | Clothoid


@dataclass(frozen=True)
class VerticalProfile:
    """Constant grades (rise/run, 0.012 = 12 ‰) joined by parabolic vertical curves.

    ``pvi``: centreline distance ``u`` (m) of each change of grade (``len(grades) - 1``);
    ``curve_lengths``: horizontal length (m) of the vertical curve centred on each PVI.
    """

    grades: tuple[float, ...] = (0.0,)
    pvi: tuple[float, ...] = ()
    curve_lengths: tuple[float, ...] = ()

    def knots(self) -> tuple[FloatArray, FloatArray]:
        """Grade as a piecewise-linear function of ``u``: (knots u (K,), grade (K,))."""
        g = [float(v) for v in self.grades]
        if not g:
            raise AlignmentError("vertical profile needs at least one grade")
        if len(self.pvi) != len(g) - 1 or len(self.curve_lengths) != len(self.pvi):
            raise AlignmentError(
                f"vertical profile: {len(g)} grades need {len(g) - 1} PVIs and curve lengths, "
                f"got {len(self.pvi)} and {len(self.curve_lengths)}"
            )
        for i, gi in enumerate(g):
            if not math.isfinite(gi) or abs(gi) > MAX_GRADE + 1e-12:
                raise AlignmentError(f"grade {i} = {gi}: must be within ±{MAX_GRADE}")
        xs: list[float] = []
        ys: list[float] = []
        for i, (p, lv) in enumerate(zip(self.pvi, self.curve_lengths, strict=True)):
            if not (lv >= 0.0 and math.isfinite(p)):
                raise AlignmentError(f"vertical curve {i}: PVI {p}, length {lv} (must be >= 0)")
            a, b = float(p) - 0.5 * float(lv), float(p) + 0.5 * float(lv)
            if xs and a < xs[-1]:
                raise AlignmentError(f"vertical curve {i} overlaps the previous one")
            if b <= a:  # zero-length curve: an (unrealistic) kink, keep the knots distinct
                b = a + 1e-9
            xs += [a, b]
            ys += [g[i], g[i + 1]]
        if not xs:
            return np.array([0.0, 1.0]), np.array([g[0], g[0]])
        return np.asarray(xs), np.asarray(ys)


def _pl_eval(xk: FloatArray, yk: FloatArray, x: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Piecewise-linear interpolant (constant outside the knots): value and slope at ``x``."""
    y = np.interp(x, xk, yk)
    dx = np.diff(xk)
    slopes = np.divide(np.diff(yk), dx, out=np.zeros_like(dx), where=dx > 0)
    i = np.searchsorted(xk, x, side="right") - 1
    inside = (i >= 0) & (i < len(xk) - 1)
    slope = np.where(inside, slopes[np.clip(i, 0, len(slopes) - 1)], 0.0)
    return y, slope


def _pl_integral(xk: FloatArray, yk: FloatArray, x: FloatArray) -> FloatArray:
    """Exact integral from ``xk[0]`` to ``x`` of the piecewise-linear interpolant."""
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (yk[1:] + yk[:-1]) * np.diff(xk))])
    i = np.clip(np.searchsorted(xk, x, side="right") - 1, 0, len(xk) - 1)
    y0 = yk[i]
    y = np.interp(x, xk, yk)
    dx = x - xk[i]
    # Within a segment the trapezoid of (y0, y(x)) is exact; outside, y is constant.
    return cum[i] + 0.5 * (y0 + y) * dx


def _segment_offset(theta0: float, k0: float, a: float, d: FloatArray) -> NDArray[np.complex128]:
    """∫_0^d exp(i(θ0 + k0 t + a t²)) dt (horizontal displacement as E + iN, m)."""
    if a == 0.0:
        # Straight or arc: d e^{iθ0} e^{i k0 d / 2} sinc; exact and stable for k0 → 0.
        return d * np.exp(1j * (theta0 + 0.5 * k0 * d)) * np.sinc(k0 * d / (2.0 * np.pi))
    scale = math.sqrt(math.pi / (2.0 * abs(a)))
    if scale > 1e4:
        # Nearly constant curvature (compound curve): Fresnel differences would cancel;
        # the phase is smooth and slow, so 20-point Gauss-Legendre is exact to rounding.
        x, w = np.polynomial.legendre.leggauss(20)
        t = 0.5 * d[:, None] * (x[None, :] + 1.0)
        f = np.exp(1j * (theta0 + k0 * t + a * t * t))
        return np.asarray(0.5 * d * (f @ w), dtype=np.complex128)
    # Clothoid: complete the square, θ = a (t + t0)² + φ, and use Fresnel integrals.
    t0 = k0 / (2.0 * a)
    phi = theta0 - a * t0 * t0
    s1, c1 = fresnel(t0 / scale)
    s2, c2 = fresnel((d + t0) / scale)
    integral = scale * ((c2 - c1) + 1j * np.sign(a) * (s2 - s1))
    return np.asarray(np.exp(1j * phi) * integral, dtype=np.complex128)


class ClosestRailPoints:
    """`closest_enu` for a line whose two rails are curves of a centreline parameter ``u``
    (mixin of `Alignment` and `design.truth.DesignTruth`): they give ``rails_enu``,
    ``_rail_derivative``, the ``_grid`` of u and its bounds, and their error class."""

    _grid: FloatArray
    _umin: float
    _umax: float
    _closest_iterations: ClassVar[int] = 50
    _closest_tolerance: ClassVar[float] = 1e-12  # u step at which Gauss-Newton stops
    _error: ClassVar[type[Exception]] = ValueError

    def rails_enu(self, u: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Left and right rail points (N, 3) in ENU (m) at centreline ``u``."""
        raise NotImplementedError

    def _rail_derivative(self, u: FloatArray, side: float) -> FloatArray:
        raise NotImplementedError

    def closest_enu(
        self, points: ArrayLike, *, side: str = "right", u_guess: ArrayLike | None = None
    ) -> tuple[FloatArray, FloatArray]:
        """Closest points of one rail (``"left"``/``"right"``) to ENU ``points`` (N, 3).

        Returns (centreline u (N,), rail points (N, 3) ENU); ``u_guess`` speeds it up.
        """
        if side not in ("left", "right"):
            raise self._error(f"side must be 'left' or 'right', got {side!r}")
        k, sign = (0, 1.0) if side == "left" else (1, -1.0)
        p = np.atleast_2d(np.asarray(points, dtype=float))
        if u_guess is None:
            _, j = cKDTree(self.rails_enu(self._grid)[k]).query(p)
            u = self._grid[j]
        else:
            u = np.broadcast_to(np.asarray(u_guess, dtype=float), (len(p),)).copy()
        # Gauss-Newton on (R(u) - p)·R'(u) = 0; contraction ~ distance × curvature ≪ 1.
        for _ in range(self._closest_iterations):
            r = self.rails_enu(u)[k]
            d = self._rail_derivative(u, sign)
            step = np.einsum("ij,ij->i", r - p, d) / np.einsum("ij,ij->i", d, d)
            u = np.clip(u - step, self._umin, self._umax)
            if np.max(np.abs(step), initial=0.0) < self._closest_tolerance:
                break
        return u, self.rails_enu(u)[k]


class Alignment(ClosestRailPoints, LocalEnuFrame):
    """An analytic railway line: centreline, left and right rails, their arc lengths, in ECEF.

    ``gauge`` (m) is the distance between the two rails' running lines (contact points),
    1.5 m by default (Iberian gauge ≈ 1.74 m). ``origin`` = (lat deg, lon deg, h m) of the
    centreline at ``u = 0``; ``azimuth_deg`` = initial heading, clockwise from north.
    Evaluation outside ``[0, length]`` extends the first and last elements.
    """

    _error = AlignmentError

    def __init__(
        self,
        elements: Sequence[Element],
        *,
        profile: VerticalProfile | None = None,
        gauge: float = 1.5,
        origin: tuple[float, float, float] = DEFAULT_ORIGIN,
        azimuth_deg: float = 30.0,
        margin: float = 30.0,
    ) -> None:
        if not elements:
            raise AlignmentError("an alignment needs at least one element")
        if not (0.5 <= gauge <= 3.0):
            raise AlignmentError(f"gauge {gauge} m: must be within [0.5, 3.0]")
        lat, lon, h = (float(v) for v in origin)
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 360.0 and math.isfinite(h)):
            raise AlignmentError(f"origin {origin}: latitude/longitude out of range")
        self.elements = tuple(elements)
        self.profile = profile if profile is not None else VerticalProfile()
        self.gauge = float(gauge)
        self.origin = (lat, lon, h)
        self.azimuth_deg = float(azimuth_deg)
        self._k0, self._a, self._len, e_ends = self._elements_curvature_cant()
        n = len(self.elements)
        self._u0 = np.concatenate([[0.0], np.cumsum(self._len)])
        self.length = float(self._u0[-1])
        self._theta0 = np.zeros(n + 1)
        self._p0 = np.zeros(n + 1, dtype=np.complex128)
        self._theta0[0] = math.radians(90.0 - self.azimuth_deg)
        for i in range(n):
            L = self._len[i]
            self._theta0[i + 1] = self._theta0[i] + self._k0[i] * L + self._a[i] * L * L
            off = _segment_offset(self._theta0[i], self._k0[i], self._a[i], np.array([L]))
            self._p0[i + 1] = self._p0[i] + off[0]
        # Cant: superelevation of the left rail over the right (m), piecewise linear in u.
        self._e_x = np.repeat(self._u0, 2)[1:-1]
        self._e_y = np.asarray(e_ends).reshape(-1)
        self._g_x, self._g_y = self.profile.knots()
        # ENU -> ECEF, rigid: ecef = origin + enu @ basis.
        self.frame = MapFrame.at_earth(lla_to_ecef(lat, lon, h))  # the local ENU frame
        self._build_arclength(margin)

    # ------------------------------------------------------------ construction

    def _elements_curvature_cant(
        self,
    ) -> tuple[FloatArray, FloatArray, FloatArray, list[tuple[float, float]]]:
        k0, a, lengths = [], [], []
        cants: list[tuple[float, float] | None] = []
        for i, el in enumerate(self.elements):
            L = float(el.length)
            if not (L > 0.0 and math.isfinite(L)):
                raise AlignmentError(f"element {i} ({type(el).__name__}): length {L} must be > 0")
            if isinstance(el, Straight):
                k0.append(0.0)
                a.append(0.0)
                cants.append((0.0, 0.0))
            elif isinstance(el, Arc):
                r = float(el.radius)
                if not (abs(r) >= MIN_RADIUS and math.isfinite(r)):
                    raise AlignmentError(f"element {i} (Arc): |radius| {r} must be >= {MIN_RADIUS}")
                if not (0.0 <= el.cant <= MAX_CANT):
                    raise AlignmentError(
                        f"element {i} (Arc): cant {el.cant} must be in [0, {MAX_CANT}]"
                    )
                k0.append(1.0 / r)
                a.append(0.0)
                e = -math.copysign(float(el.cant), r)  # the outer rail is raised
                cants.append((e, e))
            elif isinstance(el, Clothoid):
                for k in (el.k_start, el.k_end):
                    if not (abs(k) <= 1.0 / MIN_RADIUS + 1e-15):
                        raise AlignmentError(
                            f"element {i} (Clothoid): |curvature| {k} must be <= 1/{MIN_RADIUS}"
                        )
                k0.append(float(el.k_start))
                a.append((float(el.k_end) - float(el.k_start)) / (2.0 * L))
                cants.append(None)
            else:
                raise AlignmentError(f"element {i}: unknown element type {type(el).__name__}")
            lengths.append(L)
        ends: list[tuple[float, float]] = []
        for i, c in enumerate(cants):
            if c is None:
                prev = next((q for q in cants[i - 1 :: -1] if q is not None), None) if i else None
                nxt = next((q for q in cants[i + 1 :] if q is not None), None)
                c = (prev[1] if prev else 0.0, nxt[0] if nxt else 0.0)
            ends.append(c)
        return np.asarray(k0), np.asarray(a), np.asarray(lengths), ends

    def _build_arclength(self, margin: float) -> None:
        lo, hi = -float(margin), self.length + float(margin)
        brk = np.unique(np.concatenate([self._u0, self._g_x, [lo, hi]]))
        brk = brk[(brk >= lo) & (brk <= hi)]
        grid: list[float] = []
        for a, b in itertools.pairwise(brk):
            m = max(1, math.ceil((b - a) / 1.0))
            grid += list(np.linspace(a, b, m + 1)[:-1])
        grid.append(float(brk[-1]))
        self._grid = np.asarray(grid)
        self._umin, self._umax = lo, hi
        for side in (1.0, -1.0):
            seg = self._gl_integral(self._grid[:-1], self._grid[1:], side)
            cum = np.concatenate([[0.0], np.cumsum(seg)])
            i0 = int(np.searchsorted(self._grid, 0.0))
            cum -= cum[i0]  # s = 0 at u = 0 (0 is a breakpoint, hence a grid node)
            if side > 0:
                self._s_left_grid = cum
            else:
                self._s_right_grid = cum
        self.left_length = float(self.s_left(np.array([self.length]))[0])
        self.right_length = float(self.s_right(np.array([self.length]))[0])

    def _gl_integral(self, a: FloatArray, b: FloatArray, side: float) -> FloatArray:
        half = 0.5 * (b - a)
        u = 0.5 * (a + b)[:, None] + half[:, None] * _GL_X[None, :]
        speed = np.linalg.norm(self._rail_derivative(u.reshape(-1), side), axis=1)
        return half * (speed.reshape(u.shape) @ _GL_W)

    # ------------------------------------------------------------ centreline

    def _locate(self, u: FloatArray) -> tuple[NDArray[np.intp], FloatArray]:
        i = np.clip(np.searchsorted(self._u0, u, side="right") - 1, 0, len(self.elements) - 1)
        return i, u - self._u0[i]

    def curvature(self, u: ArrayLike) -> FloatArray:
        """Signed horizontal curvature (1/m, + left) of the centreline at ``u``."""
        i, d = self._locate(np.asarray(u, dtype=float))
        return self._k0[i] + 2.0 * self._a[i] * d

    def heading(self, u: ArrayLike) -> FloatArray:
        """Heading (rad, from east, counter-clockwise) of the centreline at ``u``."""
        i, d = self._locate(np.asarray(u, dtype=float))
        return self._theta0[i] + self._k0[i] * d + self._a[i] * d * d

    def grade(self, u: ArrayLike) -> FloatArray:
        """Grade dz/du (rise/run) of the centreline at ``u``."""
        return np.interp(np.asarray(u, dtype=float), self._g_x, self._g_y)

    def height(self, u: ArrayLike) -> FloatArray:
        """Height (m) of the centreline above the origin's ENU plane at ``u``."""
        uu = np.asarray(u, dtype=float)
        return _pl_integral(self._g_x, self._g_y, uu) - _pl_integral(
            self._g_x, self._g_y, np.zeros_like(uu)
        )

    def superelevation(self, u: ArrayLike) -> FloatArray:
        """Height of the left rail over the right rail (m; negative on left curves) at ``u``."""
        return np.interp(np.asarray(u, dtype=float), self._e_x, self._e_y)

    def cant(self, u: ArrayLike) -> FloatArray:
        """Cant (m, ≥ 0): height of the raised rail over the other at ``u``."""
        return np.abs(self.superelevation(u))

    def centerline_enu(self, u: ArrayLike) -> FloatArray:
        """Centreline points (N, 3) in the local ENU frame (m)."""
        uu = np.atleast_1d(np.asarray(u, dtype=float))
        i, d = self._locate(uu)
        xy = np.empty(len(uu), dtype=np.complex128)
        for j in np.unique(i):
            m = i == j
            xy[m] = self._p0[j] + _segment_offset(self._theta0[j], self._k0[j], self._a[j], d[m])
        return np.column_stack([xy.real, xy.imag, self.height(uu)])

    # ------------------------------------------------------------ rails

    def _cross(self, u: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        theta = self.heading(u)
        kappa = self.curvature(u)
        e, de = _pl_eval(self._e_x, self._e_y, u)
        sin_psi = e / self.gauge
        cos_psi = np.sqrt(1.0 - sin_psi**2)
        return theta, kappa, np.column_stack([sin_psi, cos_psi]), de

    def _half_vector(self, u: FloatArray) -> FloatArray:
        theta, _, sc, _ = self._cross(u)
        sp, cp = sc[:, 0], sc[:, 1]
        h = 0.5 * self.gauge
        return h * np.column_stack([-cp * np.sin(theta), cp * np.cos(theta), sp])

    def rails_enu(self, u: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Left and right rail running-line points (N, 3) in ENU (m) at centreline ``u``."""
        uu = np.atleast_1d(np.asarray(u, dtype=float))
        c = self.centerline_enu(uu)
        w = self._half_vector(uu)
        return c + w, c - w

    def _rail_derivative(self, u: FloatArray, side: float) -> FloatArray:
        """d(rail point)/du (N, 3) in ENU; ``side`` +1 left, -1 right."""
        theta, kappa, sc, de = self._cross(u)
        sp, cp = sc[:, 0], sc[:, 1]
        ct, st = np.cos(theta), np.sin(theta)
        dpsi = de / (self.gauge * cp)
        h = 0.5 * self.gauge * side
        # w = h (cosψ n + sinψ z),  n = (-sinθ, cosθ, 0),  dn/du = -κ (cosθ, sinθ, 0)
        dw = h * np.column_stack(
            [
                sp * dpsi * st - cp * kappa * ct,
                -sp * dpsi * ct - cp * kappa * st,
                cp * dpsi,
            ]
        )
        dc = np.column_stack([ct, st, self.grade(u)])
        return dc + dw

    def s_left(self, u: ArrayLike) -> FloatArray:
        """True left-rail arc length (m) at centreline ``u``."""
        return self._s_of_u(np.atleast_1d(np.asarray(u, dtype=float)), 1.0)

    def s_right(self, u: ArrayLike) -> FloatArray:
        """True right-rail arc length (m, 0 at ``u = 0``) at centreline ``u``."""
        return self._s_of_u(np.atleast_1d(np.asarray(u, dtype=float)), -1.0)

    def _s_of_u(self, u: FloatArray, side: float) -> FloatArray:
        if np.any((u < self._umin) | (u > self._umax)):
            raise AlignmentError(f"u outside the alignment's range [{self._umin}, {self._umax}] m")
        cum = self._s_left_grid if side > 0 else self._s_right_grid
        j = np.clip(np.searchsorted(self._grid, u, side="right") - 1, 0, len(self._grid) - 2)
        return cum[j] + self._gl_integral(self._grid[j], u, side)

    def u_of_s_left(self, s: ArrayLike) -> FloatArray:
        """Centreline ``u`` (m) of the left-rail point at arc length ``s`` (Newton, ~1e-12 m)."""
        return self._u_of_s(np.atleast_1d(np.asarray(s, dtype=float)), 1.0)

    def u_of_s_right(self, s: ArrayLike) -> FloatArray:
        """Centreline ``u`` (m) of the right-rail point at right arc length ``s``."""
        return self._u_of_s(np.atleast_1d(np.asarray(s, dtype=float)), -1.0)

    def _u_of_s(self, s: FloatArray, side: float) -> FloatArray:
        cum = self._s_left_grid if side > 0 else self._s_right_grid
        if np.any((s < cum[0]) | (s > cum[-1])):
            raise AlignmentError(
                f"arc length outside the alignment's range [{cum[0]}, {cum[-1]}] m"
            )
        u = np.interp(s, cum, self._grid)
        for _ in range(6):
            err = self._s_of_u(u, side) - s
            u = np.clip(
                u - err / np.linalg.norm(self._rail_derivative(u, side), axis=1),
                self._umin,
                self._umax,
            )
            if np.max(np.abs(err), initial=0.0) < 1e-12:
                break
        return u

    def left_enu(self, s: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Left-rail points (N, 3) and unit tangents (N, 3) in ENU at left arc length ``s``."""
        u = self.u_of_s_left(s)
        d = self._rail_derivative(u, 1.0)
        return self.rails_enu(u)[0], d / np.linalg.norm(d, axis=1)[:, None]

    def rail_derivative_enu(self, u: ArrayLike, *, side: str = "left") -> FloatArray:
        """d(rail point)/du (N, 3) in ENU at centreline ``u`` (norm = ds/du of that rail)."""
        if side not in ("left", "right"):
            raise AlignmentError(f"side must be 'left' or 'right', got {side!r}")
        uu = np.atleast_1d(np.asarray(u, dtype=float))
        return self._rail_derivative(uu, 1.0 if side == "left" else -1.0)

    # ------------------------------------------------------------ ECEF

    def left_rail(self, s: ArrayLike) -> FloatArray:
        """Left-rail points (N, 3) in ECEF at true left arc length ``s`` (m)."""
        return self.enu_to_ecef(self.left_enu(s)[0])

    def rails_ecef(self, u: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Left and right rail points (N, 3) in ECEF at centreline ``u``."""
        left, right = self.rails_enu(u)
        return self.enu_to_ecef(left), self.enu_to_ecef(right)


def default_alignment(
    *,
    length: float = 300.0,
    gauge: float = 1.5,
    origin: tuple[float, float, float] = DEFAULT_ORIGIN,
    azimuth_deg: float = 30.0,
    radius: float = 350.0,
    cant: float = 0.08,
) -> Alignment:
    """The paper-like line: per 300 m, straight 40, clothoid 40, arc 80, clothoid 40, straight 100.

    Curves alternate left/right for longer lines; grades alternate +12 ‰ / -18 ‰ / +8 ‰ with
    60 m vertical curves every 150 m. The last block is cut at ``length`` (m).
    """
    if not (length >= 20.0 and math.isfinite(length)):
        raise AlignmentError(f"line length {length} m: must be >= 20")
    pattern = [40.0, 40.0, 80.0, 40.0, 100.0]
    elements: list[Element] = []
    done, block = 0.0, 0
    while done < length - 1e-9:
        k = (1.0 if block % 2 == 0 else -1.0) / radius
        r = radius if block % 2 == 0 else -radius
        kinds: list[Element] = [
            Straight(pattern[0]),
            Clothoid(pattern[1], 0.0, k),
            Arc(pattern[2], r, cant),
            Clothoid(pattern[3], k, 0.0),
            Straight(pattern[4]),
        ]
        for el in kinds:
            rest = length - done
            if rest <= 1e-9:
                break
            if el.length > rest:
                el = _cut(el, rest)
            elements.append(el)
            done += el.length
        block += 1
    grades_cycle = (0.012, -0.018, 0.008)
    n_pvi = max(0, math.ceil(length / 150.0) - 1)
    profile = VerticalProfile(
        grades=tuple(grades_cycle[i % 3] for i in range(n_pvi + 1)),
        pvi=tuple(150.0 * (i + 1) for i in range(n_pvi)),
        curve_lengths=tuple(60.0 for _ in range(n_pvi)),
    )
    return Alignment(elements, profile=profile, gauge=gauge, origin=origin, azimuth_deg=azimuth_deg)


def _cut(el: Element, length: float) -> Element:
    if isinstance(el, Straight):
        return Straight(length)
    if isinstance(el, Arc):
        return Arc(length, el.radius, el.cant)
    k_end = el.k_start + (el.k_end - el.k_start) * length / el.length
    return Clothoid(length, el.k_start, k_end)
