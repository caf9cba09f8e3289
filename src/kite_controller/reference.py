"""Figure-eight reference trajectory of §5.2 on the unit sphere.

The reference turning angle (5.1) is θ_t(s) = A[cos(2π s/L) − 1] + θ0 with A the first zero
of J0 and L = 4/3 the length of the projected trajectory. The curve follows from the
definition of the turning angle w.r.t. e1 (Def. 6.2.1) with s the arc length on the sphere:

    cos w dv/ds = cos θ_t(s),   dw/ds = sin θ_t(s),

started at azimuth v(0) = ``azimuth`` and elevation w(0) = ``elevation``.

Closure. w(L) = w(0) holds for *every* θ0 because ∫_0^L sin θ_t ds = L sin(θ0 − A) J0(A) = 0
(dw/ds does not depend on w). v(L) = v(0) is a single equation for θ0, solved here by
root finding. Its root is θ0 = A − π/2 = 0.8340292309… for *every* start elevation (and
start azimuth): with θ0 − A = −π/2 the turning angle is symmetric about "straight down",
θ_t(s + L/2) = π − θ_t(s) (mod 2π), so the second half of the curve is the mirror image of
the first in a meridian and the curve closes. This is the thesis' 0.834029 to all six digits
it gives; the other root, A + π/2 − 2π ≡ θ0 + π, is the same figure eight flown the other way
round (``reverse=True``): θ_t(s) + π is the heading of the curve traced backwards from the same
start, γ_t(L − s), because θ_t(L − s) = θ_t(s). The thesis' root climbs through the crossing
and dives down the lobes' outer sides; the reversed one dives through the crossing and climbs
the outer sides (docs/results.md, "Flight direction").
With the default start (0, 30°) the figure eight spans w ∈ [24.706°, 35.294°], its lobes
reach v = +17.24° and −15.97°, and its mirror meridian is at v = 0.633°.

The curve is tabulated once on a uniform s grid (DOP853, rtol 1e-12) together with its exact
derivatives, and looked up with cubic Hermite interpolation (error ~1e-14 with the default
4096 intervals); a lookup costs a few microseconds. Everything is periodic in s with period L.
"""

from __future__ import annotations

import functools
import math

import numpy as np

__all__ = ["BESSEL_ZERO", "REFERENCE_LENGTH", "closing_theta0", "FigureEight"]

#: A of (5.1): the first zero of the Bessel function J0 [rad], as SciPy ≥ 1.12's
#: ``jn_zeros(0, 1)`` gives it (written out so that importing this module does not import SciPy).
#: The zero is 2.40482555769577276862…; this double is one ulp below the nearest one (SciPy 1.11
#: gives that), kept so that no figure of docs/ moves in its last digits.
BESSEL_ZERO: float = 2.4048255576957724
#: L of (5.1): length of the projected reference trajectory on the unit sphere [-].
REFERENCE_LENGTH: float = 4.0 / 3.0

_RTOL = 1e-12
_ATOL = 1e-13
#: 4-point Gauss–Legendre nodes on [−1, 1] and weights (numpy.polynomial.legendre.leggauss(4))
_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(4)


def _closure_error(v: np.ndarray, w: np.ndarray) -> float:
    """|γ(L) − γ(0)| on the unit sphere of a table of (v, w) from s = 0 to L [-]."""
    return float(np.linalg.norm(
        np.array([math.cos(w[-1]) * math.cos(v[-1]), math.cos(w[-1]) * math.sin(v[-1]), math.sin(w[-1])])
        - np.array([math.cos(w[0]) * math.cos(v[0]), math.cos(w[0]) * math.sin(v[0]), math.sin(w[0])])))


def _theta(s, amplitude, length, theta0):
    return amplitude * (np.cos(2.0 * np.pi * s / length) - 1.0) + theta0


def _integrate(theta0: float, elevation: float, amplitude: float, length: float, s_eval=None):
    """(v − v0, w) along the curve from v = 0, w = elevation (solve_ivp result)."""
    from scipy.integrate import solve_ivp  # lazy: keeps `import kite_controller` light

    def rhs(s, y):
        th = amplitude * (math.cos(2.0 * math.pi * s / length) - 1.0) + theta0
        return (math.cos(th) / math.cos(y[1]), math.sin(th))

    return solve_ivp(rhs, (0.0, length), (0.0, elevation), method="DOP853", rtol=_RTOL, atol=_ATOL,
                     t_eval=s_eval)


@functools.lru_cache(maxsize=32)
def closing_theta0(elevation: float, amplitude: float = BESSEL_ZERO, length: float = REFERENCE_LENGTH) -> float:
    """θ0 of (5.1) that closes the curve started at ``elevation`` [rad] (root of v(L) − v(0)).

    Bracketed within ±0.5 rad of the symmetric value A − π/2, which is where the root lies
    (see the module docstring); the azimuth of the start does not matter.
    """
    from scipy.optimize import brentq

    guess = amplitude - 0.5 * math.pi

    def gap(theta0: float) -> float:
        return float(_integrate(theta0, elevation, amplitude, length).y[0, -1])

    return float(brentq(gap, guess - 0.5, guess + 0.5, xtol=1e-14, rtol=1e-15))


class FigureEight:
    """The reference γ_t(s), T_t(s), θ_t(s), dθ_t/ds of §5.2, periodic in s with period L.

    Parameters
    ----------
    azimuth, elevation : float
        Start point γ_t(0) = p(azimuth, elevation) [rad].
    theta0 : float or None
        θ0 of (5.1) [rad]; None (default) finds the closing value by root finding.
    reverse : bool
        Fly the curve the other way round: θ0 + π (the same points, traced backwards).
    amplitude, length : float
        A [rad] and L [-] of (5.1).
    intervals : int
        Number of table intervals over one period.
    """

    def __init__(self, azimuth: float = 0.0, elevation: float = math.radians(30.0), theta0: float | None = None,
                 amplitude: float = BESSEL_ZERO, length: float = REFERENCE_LENGTH, intervals: int = 4096,
                 reverse: bool = False):
        if not -0.5 * math.pi < elevation < 0.5 * math.pi:
            raise ValueError(f"reference elevation {elevation!r} must lie strictly between −π/2 and π/2")
        self.azimuth = float(azimuth)
        self.elevation = float(elevation)
        self.amplitude = float(amplitude)
        self.length = float(length)
        self.theta0 = closing_theta0(self.elevation, self.amplitude, self.length) if theta0 is None else float(theta0)
        self.reverse = bool(reverse)
        if self.reverse:
            self.theta0 += math.pi
        self.intervals = int(intervals)
        self.step = self.length / self.intervals
        self._k = 2.0 * math.pi / self.length
        s = np.linspace(0.0, self.length, self.intervals + 1)
        sol = _integrate(self.theta0, self.elevation, self.amplitude, self.length, s_eval=s)
        if not sol.success or sol.y.shape[1] != s.size:
            raise RuntimeError(f"reference integration failed: {sol.message}")
        v = sol.y[0] + self.azimuth
        w = sol.y[1]
        #: closure error of the integrated curve on the sphere, |γ(L) − γ(0)| [-]
        self.closure_error = _closure_error(v, w)
        # Force exact periodicity of the table (the closure error is ~1e-14).
        v[-1], w[-1] = v[0], w[0]
        self._s = s
        # Exact slope of w from the ODE, scaled by the step for the Hermite form (the same for
        # every start: dw/ds = sin θ_t)
        self._dw = (np.sin(_theta(s, self.amplitude, self.length, self.theta0)) * self.step).tolist()
        self._set_tables(v, w)

    def moved(self, azimuth: float, elevation: float) -> "FigureEight":
        """The same figure eight started at (``azimuth``, ``elevation``) [rad]: a new object
        (this one is unchanged, so a copy of the law flying on it in another thread is not
        disturbed), built in 1–2 ms instead of the constructor's ODE solve (~65 ms).

        (5.1) fixes θ_t(s), so w(s) − w(0) = ∫ sin θ_t ds does not depend on the start and
        only v needs recomputing: v(s) − v(0) = ∫ cos θ_t / cos w ds, by 4-point Gauss–Legendre
        quadrature on every table interval with w Hermite-interpolated (its slope sin θ_t is
        exact). The result agrees with ``FigureEight(azimuth, elevation)`` to ~1e-12 rad
        (tested); θ0 is kept, since the closing θ0 is the same for every start (module
        docstring). A move of the azimuth alone is exact: v shifts by a constant.
        """
        if not -0.5 * math.pi < elevation < 0.5 * math.pi:
            raise ValueError(f"reference elevation {elevation!r} must lie strictly between −π/2 and π/2")
        new = object.__new__(FigureEight)
        new.__dict__.update({k: getattr(self, k) for k in
                             ("amplitude", "length", "theta0", "reverse", "intervals", "step", "_k", "_s",
                              "closure_error", "_dw")})  # the closure of w does not depend on the start
        new.azimuth, new.elevation = float(azimuth), float(elevation)
        s = self._s
        if new.elevation == self.elevation:  # a rotation about the vertical: shift v, rotate the tables
            shift = new.azimuth - self.azimuth
            c, sn = math.cos(shift), math.sin(shift)
            rotation_t = np.array([[c, sn, 0.0], [-sn, c, 0.0], [0.0, 0.0, 1.0]])  # R^T, for rows
            new._v = (np.asarray(self._v) + shift).tolist()
            new._w, new._dv = self._w, self._dv  # never written after construction: shared
            new._gamma_table = self._gamma_table @ rotation_t
            new._tangent_table = self._tangent_table @ rotation_t
            new._gamma_rows = None
            return new
        w = np.asarray(self._w) + (new.elevation - self.elevation)
        h = self.step
        dw = np.asarray(self._dw)  # sin θ_t · h at the nodes, independent of the start
        nodes = (1.0 + _GL_NODES) / 2.0  # on [0, 1]
        t, t2 = nodes[:, None], nodes[:, None] ** 2
        t3 = t2 * nodes[:, None]
        w_nodes = ((2 * t3 - 3 * t2 + 1) * w[:-1] + (t3 - 2 * t2 + t) * dw[:-1]
                   + (-2 * t3 + 3 * t2) * w[1:] + (t3 - t2) * dw[1:])
        th_nodes = _theta(s[:-1] + h * t, self.amplitude, self.length, self.theta0)
        increments = 0.5 * h * (_GL_WEIGHTS[:, None] * np.cos(th_nodes) / np.cos(w_nodes)).sum(axis=0)
        v = np.concatenate(([0.0], np.cumsum(increments))) + new.azimuth
        new.closure_error = _closure_error(v, w)  # for the new start (~1e-14 at the closing θ0)
        v[-1] = v[0]  # periodic, as the constructor's table
        new._set_tables(v, w)
        return new

    def _set_tables(self, v: np.ndarray, w: np.ndarray) -> None:
        """The lookup tables from (v, w) at the nodes ``self._s``, one period with the end equal
        to the start: the lists the scalar lookups read (v's exact slope cos θ_t / cos w scaled by
        the step), and the point and tangent tables of the closest-point search."""
        th = _theta(self._s, self.amplitude, self.length, self.theta0)
        ct, st = np.cos(th), np.sin(th)
        self._v = v.tolist()
        self._w = w.tolist()
        self._dv = (ct / np.cos(w) * self.step).tolist()
        sv, cv, sw, cw = np.sin(v), np.cos(v), np.sin(w), np.cos(w)
        self._gamma_table = np.stack((cw * cv, cw * sv, sw), axis=-1)[:-1]  # one period
        self._gamma_rows = None  # the same as tuples, for scalar use (built when first needed)
        # T_t = cos θ_t e1 + sin θ_t e2 at the nodes, as :meth:`evaluate` gives it
        self._tangent_table = np.stack((-ct * sv - st * cv * sw, ct * cv - st * sv * sw, st * cw), axis=-1)[:-1]

    @property
    def _gamma_list(self) -> list[tuple[float, float, float]]:
        """The table's points as tuples of floats (scalar arithmetic on them is ~10× faster than
        on NumPy rows); built at the first use, which a moved reference may never reach."""
        if self._gamma_rows is None:
            self._gamma_rows = [tuple(row) for row in self._gamma_table.tolist()]
        return self._gamma_rows

    # ------------------------------------------------------------------ scalar lookups
    def theta(self, s: float) -> float:
        """θ_t(s) of (5.1) [rad]."""
        return self.amplitude * (math.cos(self._k * s) - 1.0) + self.theta0

    def dtheta_ds(self, s: float) -> float:
        """dθ_t/ds [rad per unit arc length]."""
        return -self.amplitude * self._k * math.sin(self._k * s)

    def coordinates(self, s: float) -> tuple[float, float]:
        """Patch coordinates (v, w) of γ_t(s) [rad] (cubic Hermite interpolation)."""
        x = (s % self.length) / self.step
        j = int(x)
        if j >= self.intervals:
            j = self.intervals - 1
        t = x - j
        t2 = t * t
        t3 = t2 * t
        h00 = 2.0 * t3 - 3.0 * t2 + 1.0
        h10 = t3 - 2.0 * t2 + t
        h01 = -2.0 * t3 + 3.0 * t2
        h11 = t3 - t2
        v = h00 * self._v[j] + h10 * self._dv[j] + h01 * self._v[j + 1] + h11 * self._dv[j + 1]
        w = h00 * self._w[j] + h10 * self._dw[j] + h01 * self._w[j + 1] + h11 * self._dw[j + 1]
        return v, w

    def evaluate(self, s: float) -> tuple[tuple[float, float, float], tuple[float, float, float], float, float]:
        """(γ_t, T_t, θ_t, dθ_t/ds) at s as Python floats (the controller's fast path): γ_t and
        T_t unit vectors in the ground frame [-], θ_t of (5.1) [rad], dθ_t/ds [rad per unit
        path length on the unit sphere]; s is the corrected path length s_c [-].

        T_t = cos θ_t e1 + sin θ_t e2 at γ_t, the unit tangent of Definition 4.2.1.
        """
        v, w = self.coordinates(s)
        sv, cv, sw, cw = math.sin(v), math.cos(v), math.sin(w), math.cos(w)
        th = self.theta(s)
        ct, st = math.cos(th), math.sin(th)
        gamma = (cw * cv, cw * sv, sw)
        tangent = (-ct * sv - st * cv * sw, ct * cv - st * sv * sw, st * cw)
        return gamma, tangent, th, self.dtheta_ds(s)

    def gamma(self, s: float) -> np.ndarray:
        """γ_t(s), unit 3-vector [-]."""
        return np.array(self.evaluate(s)[0])

    def tangent(self, s: float) -> np.ndarray:
        """T_t(s), unit 3-vector tangent to the reference [-]."""
        return np.array(self.evaluate(s)[1])

    def geodesic_curvature(self, s: float) -> float:
        """κ_g of the reference at s: dθ_t/ds + tan w cos θ_t (Liouville, (κ_g)_1 = tan w)."""
        _, w = self.coordinates(s)
        return self.dtheta_ds(s) + math.tan(w) * math.cos(self.theta(s))

    # ------------------------------------------------------------------ search
    def closest(self, gamma, heading=None, heading_weight: float = 0.0) -> float:
        """s in [0, L) whose γ_t(s) is closest to the point ``gamma`` (unit 3-vector).

        1-D search over the table followed by Gauss–Newton refinement. Where the figure eight
        crosses itself two values are equally close; with a unit tangent ``heading`` and
        ``heading_weight`` > 0 [rad] the cost |γ − γ_t|² + heading_weight² |heading − T_t|²
        picks the branch flown in the same direction.
        """
        g = np.asarray(gamma, dtype=float)
        cost = np.sum((self._gamma_table - g) ** 2, axis=1)
        if heading is not None and heading_weight > 0.0:
            cost = cost + heading_weight**2 * np.sum((self._tangent_table - np.asarray(heading, float)) ** 2, axis=1)
        s = float(np.argmin(cost)) * self.step
        gx, gy, gz = (float(c) for c in g)
        for _ in range(3):
            # d/ds |γ − γ_t(s)|² = −2 (γ − γ_t)·T_t and |dγ_t/ds| = 1: Gauss–Newton step.
            (tx, ty, tz), (ux, uy, uz), _, _ = self.evaluate(s)
            ds = (gx - tx) * ux + (gy - ty) * uy + (gz - tz) * uz
            ds = max(-self.step, min(self.step, ds))
            s += ds
        return s % self.length

    def index_of(self, s: float) -> int:
        """Index of the table point nearest to the path length ``s`` [-] (any lap)."""
        return int(round((s % self.length) / self.step)) % len(self._gamma_table)

    def table_index(self, gamma) -> int:
        """Index of the table point (spacing :attr:`step` in s) nearest to the unit vector ``gamma``."""
        return int(np.argmin(np.sum((self._gamma_table - np.asarray(gamma, dtype=float)) ** 2, axis=1)))

    def cross_track(self, index: int, gamma, back: int = 8, ahead: int = 200) -> tuple[int, float]:
        """(index, distance): the table point nearest to ``gamma`` among ``back`` points behind
        and ``ahead`` points past ``index``, and its distance ‖γ − γ_t‖ on the unit sphere.

        Following a flight sample by sample, the window keeps the projection on the lobe being
        flown: at the crossing it cannot jump to the other branch, nor run a lobe backwards
        (at 4096 points per period one 0.1-s sample moves ~25 points).
        """
        table = self._gamma_table
        m, lo, n = len(table), int(index) - back, back + ahead
        # a view where the window does not wrap (no index array; the same numbers either way)
        rows = table[lo:lo + n] if 0 <= lo and lo + n <= m else np.take(table, range(lo, lo + n), axis=0, mode="wrap")
        diff = rows - np.asarray(gamma, dtype=float)
        d2 = np.einsum("ij,ij->i", diff, diff)
        k = int(np.argmin(d2))
        return (lo + k) % m, float(math.sqrt(d2[k]))

    def segment_distance(self, index: int, gamma) -> float:
        """Distance from the unit vector ``gamma`` to the curve near table point ``index``: to
        the nearer of the two chords from it to its neighbours, so not limited by the table's
        spacing (a point between two table points is ~0 away, not up to half a spacing; the
        chord's sag is ~1e-7 on the unit sphere at 4096 points a lap)."""
        table = self._gamma_list
        m = len(table)
        gx, gy, gz = (float(c) for c in gamma)
        px, py, pz = table[index % m]
        dx, dy, dz = gx - px, gy - py, gz - pz
        best = dx * dx + dy * dy + dz * dz
        for qx, qy, qz in (table[(index - 1) % m], table[(index + 1) % m]):
            cx, cy, cz = qx - px, qy - py, qz - pz  # the chord to a neighbour (plain floats: ~1 µs)
            t = min(1.0, max(0.0, (dx * cx + dy * cy + dz * cz) / (cx * cx + cy * cy + cz * cz)))
            ex, ey, ez = dx - t * cx, dy - t * cy, dz - t * cz
            best = min(best, ex * ex + ey * ey + ez * ez)
        return math.sqrt(best)

    def sample(self, count: int = 1000) -> np.ndarray:
        """γ_t at ``count`` points evenly spaced over one period, (count, 3) (for plots)."""
        return self.sample_with_tangents(count)[0]

    def sample_with_tangents(self, count: int = 1000) -> tuple[np.ndarray, np.ndarray]:
        """γ_t and T_t at ``count`` points evenly spaced in s over one period, starting at s = 0,
        each (count, 3) [-]."""
        rows = [self.evaluate(s) for s in np.linspace(0.0, self.length, count, endpoint=False)]
        return np.array([r[0] for r in rows]), np.array([r[1] for r in rows])
