"""Aerodynamics of the point-mass kite (thesis §3.1.2).

Lift curve: a cubic B-spline interpolating the NACA 0018 section data at Re = 2e6 of
Sheldahl & Klimas (SAND80-2114, 1981), shipped in ``data/naca0018_re2e6.csv`` (0..180°).
The table is mirrored to −180..180° using C_L(−α) = −C_L(α) and interpolated with a
periodic cubic spline, so the fit passes through every table point, is odd, and is C²
across ±180°. Drag is the thesis' parabolic polar C_D = C_D0 + k C_L², k = 1/(π A e),
A = b²/S, not the table's drag column.

For evaluation inside compiled right-hand sides the spline is converted to piecewise
cubic polynomial coefficients (:class:`LiftCurve` exposes ``breaks`` and ``coefficients``
for :func:`eval_piecewise_cubic`). The fit (:func:`fit_lift_curve`, SciPy) is shipped as
those coefficients, ``data/naca0018_lift_spline.csv``, exact to the bit (floats written
with ``repr``): :func:`lift_curve` reads them with NumPy alone, so a plant process does not
import ``scipy.interpolate`` (0.6 s of every node's start-up). A test fits the table again
and compares; :func:`write_lift_spline` rewrites the file after a change of the table.
"""

from __future__ import annotations

import dataclasses
import math
from functools import lru_cache
from importlib import resources

import numba
import numpy as np

__all__ = ["LiftCurve", "naca0018_table", "lift_curve", "fit_lift_curve", "write_lift_spline",
           "eval_piecewise_cubic", "induced_drag_factor"]

#: the shipped coefficients of :func:`fit_lift_curve` (package data of ``kite_sim``)
LIFT_SPLINE_FILE = "data/naca0018_lift_spline.csv"


def naca0018_table() -> tuple[np.ndarray, np.ndarray]:
    """The shipped table: angle of attack [deg] (0..180) and section lift coefficient [-]."""
    text = resources.files("kite_sim").joinpath("data/naca0018_re2e6.csv").read_text()
    rows = [line.split(",") for line in text.splitlines() if line and not line.startswith(("#", "alpha"))]
    data = np.array([[float(v) for v in row[:2]] for row in rows])
    return data[:, 0], data[:, 1]


@dataclasses.dataclass(frozen=True)
class LiftCurve:
    """C_L(α) as a periodic cubic spline over α ∈ [−π, π] [rad]."""

    breaks: np.ndarray  # (m+1,) rad, increasing, from −π to π
    coefficients: np.ndarray  # (m, 4): c0 + c1 dx + c2 dx² + c3 dx³ on each piece

    def __call__(self, alpha: float | np.ndarray) -> float | np.ndarray:
        a = np.asarray(alpha, dtype=float)
        out = np.vectorize(lambda x: eval_piecewise_cubic(self.breaks, self.coefficients, x))(a)
        return float(out) if out.ndim == 0 else out

    def slope(self, alpha: float) -> float:
        """dC_L/dα [1/rad] (central difference of the spline, exact to ~1e-9)."""
        h = 1e-6
        return (self(alpha + h) - self(alpha - h)) / (2 * h)


@lru_cache(maxsize=1)
def lift_curve() -> LiftCurve:
    """The NACA 0018 lift curve of thesis Fig. 3.4 (cached): :func:`fit_lift_curve` as shipped
    in :data:`LIFT_SPLINE_FILE`, one row per piece (its lower break and c0..c3), the upper
    break of the last piece in a last row of its own."""
    text = resources.files("kite_sim").joinpath(LIFT_SPLINE_FILE).read_text()
    rows = [[float(v) for v in line.split(",")] for line in text.splitlines() if line and not line.startswith("#")]
    breaks = np.array([r[0] for r in rows])
    coefs = np.array([r[1:] for r in rows[:-1]])
    return LiftCurve(breaks=np.ascontiguousarray(breaks), coefficients=np.ascontiguousarray(coefs))


def write_lift_spline(path=None) -> None:
    """Write :func:`fit_lift_curve` as :data:`LIFT_SPLINE_FILE` (default: into this package)."""
    import pathlib

    curve = fit_lift_curve()
    path = pathlib.Path(path) if path is not None else pathlib.Path(__file__).parent / LIFT_SPLINE_FILE
    lines = ["# NACA 0018 lift curve, Re = 2e6 (Sheldahl & Klimas, SAND80-2114, 1981; data/naca0018_re2e6.csv):",
             "# the periodic cubic spline of kite_sim.aero.fit_lift_curve as pieces: lower break [rad], then",
             "# c0, c1, c2, c3 of c0 + c1 dx + c2 dx^2 + c3 dx^3; the last row is the upper break alone.",
             "# Written by kite_sim.aero.write_lift_spline(); floats in repr (exact)."]
    lines += [",".join(repr(float(v)) for v in (b, *c)) for b, c in zip(curve.breaks[:-1], curve.coefficients)]
    lines.append(repr(float(curve.breaks[-1])))
    path.write_text("\n".join(lines) + "\n")


def fit_lift_curve() -> LiftCurve:
    """The periodic cubic spline through the mirrored NACA 0018 table (SciPy)."""
    from scipy.interpolate import PPoly, make_interp_spline

    deg, cl = naca0018_table()
    alpha = np.radians(np.concatenate((-deg[:0:-1], deg)))
    values = np.concatenate((-cl[:0:-1], cl))
    # the table ends are ±180° with C_L = 0, so the mirrored data are periodic
    spline = make_interp_spline(alpha, values, k=3, bc_type="periodic")
    pp = PPoly.from_spline(spline)
    # PPoly stores highest power first and pads the breaks with the knot multiplicity;
    # keep only the pieces inside [−π, π]
    x = pp.x
    keep = [i for i in range(len(x) - 1) if x[i + 1] > x[i] and x[i] >= alpha[0] - 1e-12 and x[i + 1] <= alpha[-1] + 1e-12]
    breaks = np.append(x[keep], x[keep[-1] + 1])
    coefs = np.ascontiguousarray(pp.c[::-1, keep].T)
    return LiftCurve(breaks=np.ascontiguousarray(breaks), coefficients=coefs)


@numba.njit(cache=True)
def eval_piecewise_cubic(breaks: np.ndarray, coefs: np.ndarray, x: float) -> float:
    """Evaluate a piecewise cubic at x, wrapping x into [breaks[0], breaks[-1]) periodically."""
    lo = breaks[0]
    span = breaks[-1] - lo
    if x < lo or x >= breaks[-1]:
        x = lo + (x - lo) % span
    # binary search for the piece
    i, j = 0, breaks.shape[0] - 2
    while i < j:
        mid = (i + j + 1) // 2
        if breaks[mid] <= x:
            i = mid
        else:
            j = mid - 1
    dx = x - breaks[i]
    c = coefs[i]
    return c[0] + dx * (c[1] + dx * (c[2] + dx * c[3]))


def induced_drag_factor(span: float, area: float, oswald: float) -> float:
    """k = 1/(π A e) with aspect ratio A = b²/S (thesis §3.1.2)."""
    return 1.0 / (math.pi * span * span / area * oswald)
