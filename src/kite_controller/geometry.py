"""Differential geometry of the projected path on the unit sphere (thesis §4.2.1, Appendix).

Conventions
-----------
* Ground frame: x downwind, z up (``kite_msgs_py.frames``).
* Projected path γ = r/|r| on the unit sphere [-]; its time derivatives γ̇ [1/s], γ̈ [1/s²].
* Patch (4.1): p(v, w) = (cos w cos v, cos w sin v, sin w), v the azimuth from +x towards +y,
  w the elevation [rad]. Tangent basis e1 = (−sin v, cos v, 0) (horizontal, "east" = +v),
  e2 = (−cos v sin w, −sin v sin w, cos w) (towards the zenith). e1 × e2 = γ, so the surface
  is oriented by the outward normal and the π/2 counter-clockwise rotation is J x = γ × x
  (J e1 = e2, J e2 = −e1; in (e1, e2) coordinates J(x, y) = (−y, x)).
* Turning angle θ w.r.t. e1 (Def. 6.2.1): γ̇/|γ̇| = cos θ e1 + sin θ e2; positive θ
  turns counter-clockwise seen from outside the sphere (from the kite looking at the ground
  station it is counter-clockwise about r/|r|).

Two corrections to the thesis (derived here, checked in ``tests/test_geometry.py``):

* γ̈ (below (4.4)): with ρ = |r|, ρ̇ = γ·ṙ and r̈_ρ = γ·r̈,
  γ̈ = r̈/ρ − 2 ρ̇ ṙ/ρ² + [(3ρ̇² − |ṙ|²)/ρ² − r̈_ρ/ρ] γ.
  (The thesis' middle terms should be −2ρ̇ṙ/ρ² − ρ̈ r/ρ²; ρ̈ = (|ṙ|² + ρ r̈_ρ − ρ̇²)/ρ.)
* The geodesic curvature of a circle of latitude, i.e. of the coordinate curves
  v ↦ p(v, w), is (κ_g)_1 = tan w, not sin w as stated before (4.2). (sin w is the rate
  ė1·e2 per unit *azimuth*; per unit arc length it is divided by cos w.) Liouville's
  theorem therefore reads dθ/ds = κ_g − tan w cos θ, and the drift term of (4.4) is
  tan w · ẋ rather than γ·e_z cos θ |γ̇| = sin w · ẋ.

The NumPy functions accept arrays of shape (..., 3) and broadcast; :func:`sample_kinematics`
is the scalar fast path the controller calls once per measurement (same formulas,
Python floats, a few microseconds).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "patch",
    "tangent_basis",
    "azimuth_elevation",
    "projected_path",
    "tangent_components",
    "geodesic_curvature",
    "coordinate_curvature",
    "turning_angle_rate",
    "turning_angle_direct",
    "turning_angle_liouville",
    "corrected_path_length_rate",
    "corrected_path_length_increment",
    "signed_tracking_error",
    "signed_tracking_error_rate",
    "wrap_angle",
    "SampleKinematics",
    "sample_kinematics",
]


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.sum(a * b, axis=-1)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.cross(a, b)


def wrap_angle(angle):
    """Angle wrapped to [−π, π) [rad]."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


# ----------------------------------------------------------------------------- patch (4.1)
def patch(v, w) -> np.ndarray:
    """Coordinate patch p(v, w) of (4.1): point on the unit sphere, shape (..., 3) [-].

    v: azimuth from +x towards +y [rad]; w: elevation [rad].
    """
    v = np.asarray(v, dtype=float)
    w = np.asarray(w, dtype=float)
    cw = np.cos(w)
    return np.stack((cw * np.cos(v), cw * np.sin(v), np.sin(w) * np.ones_like(v)), axis=-1)


def tangent_basis(v, w) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal tangent basis (e1, e2) of (4.1) at p(v, w), each (..., 3) [-]."""
    v = np.asarray(v, dtype=float)
    w = np.asarray(w, dtype=float) * np.ones_like(v)
    sv, cv, sw, cw = np.sin(v), np.cos(v), np.sin(w), np.cos(w)
    e1 = np.stack((-sv, cv, np.zeros_like(v)), axis=-1)
    e2 = np.stack((-cv * sw, -sv * sw, cw), axis=-1)
    return e1, e2


def azimuth_elevation(gamma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Patch coordinates (v, w) [rad] of points γ on the unit sphere (inverse of :func:`patch`)."""
    g = np.asarray(gamma, dtype=float)
    return np.arctan2(g[..., 1], g[..., 0]), np.arctan2(g[..., 2], np.hypot(g[..., 0], g[..., 1]))


# ------------------------------------------------------------------ projected path (§4.2.1)
def projected_path(r, r_dot, r_ddot) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """γ = r/|r| and its derivatives γ̇ [1/s], γ̈ [1/s²] from r [m], ṙ [m/s], r̈ [m/s²].

    γ̇ = (ṙ − ρ̇ γ)/ρ and γ̈ = r̈/ρ − 2ρ̇ṙ/ρ² + [(3ρ̇² − |ṙ|²)/ρ² − r̈_ρ/ρ] γ with ρ = |r|,
    ρ̇ = γ·ṙ, r̈_ρ = γ·r̈ (corrected form of the expression below (4.4)).
    """
    r = np.asarray(r, dtype=float)
    rd = np.asarray(r_dot, dtype=float)
    rdd = np.asarray(r_ddot, dtype=float)
    rho = np.linalg.norm(r, axis=-1)[..., None]
    g = r / rho
    rho_dot = _dot(g, rd)[..., None]
    rdd_r = _dot(g, rdd)[..., None]
    g_dot = (rd - rho_dot * g) / rho
    g_ddot = rdd / rho - 2.0 * rho_dot * rd / rho**2 + (
        (3.0 * rho_dot**2 - _dot(rd, rd)[..., None]) / rho**2 - rdd_r / rho
    ) * g
    return g, g_dot, g_ddot


def tangent_components(gamma: np.ndarray, vector: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Components (x, y) of ``vector`` in the (e1, e2) basis of (4.1) at γ (the thesis' ẋ, ẏ
    or ẍ, ÿ), in the vector's units (γ̇ [1/s], γ̈ [1/s²] on the unit sphere)."""
    v, w = azimuth_elevation(gamma)
    e1, e2 = tangent_basis(v, w)
    vec = np.asarray(vector, dtype=float)
    return _dot(vec, e1), _dot(vec, e2)


def geodesic_curvature(gamma, gamma_dot, gamma_ddot) -> np.ndarray:
    """κ_g = γ̈·Jγ̇/|γ̇|³ = (ẋÿ − ẍẏ)/|γ̇|³ (Def. 6.2.2, (4.3) with its typo ẍy → ẍẏ) [1/rad].

    Positive when the path turns counter-clockwise (to the left of its direction of travel,
    seen from outside the sphere).
    """
    g = np.asarray(gamma, dtype=float)
    gd = np.asarray(gamma_dot, dtype=float)
    gdd = np.asarray(gamma_ddot, dtype=float)
    speed = np.linalg.norm(gd, axis=-1)
    return _dot(gdd, _cross(g, gd)) / speed**3


def coordinate_curvature(w):
    """Geodesic curvature (κ_g)_1 = tan w of the latitude circles v ↦ p(v, w) [1/rad].

    (The thesis states sin w; see the module docstring.) The meridians have (κ_g)_2 = 0.
    """
    return np.tan(w)


def turning_angle_rate(x_dot, y_dot, x_ddot, y_ddot, w):
    """dθ/dt along the path [rad/s]: (ẋÿ − ẍẏ)/|γ̇|² − tan w · ẋ.

    This is f of (4.6)/(4.4) (the measured rate at the current input u*), with Liouville's
    term written with (κ_g)_1 = tan w: tan w cos θ |γ̇| = tan w · ẋ.
    """
    speed2 = np.asarray(x_dot) ** 2 + np.asarray(y_dot) ** 2
    return (x_dot * y_ddot - x_ddot * y_dot) / speed2 - np.tan(w) * x_dot


def turning_angle_direct(gamma, gamma_dot, theta_start: float | None = None) -> np.ndarray:
    """Turning angle along a sampled path as the unwrapped angle of γ̇ in (e1, e2) [rad].

    gamma, gamma_dot: (N, 3). The first value is atan2(ẏ, ẋ) shifted by the multiple of
    2π closest to ``theta_start`` (if given); later values are continued without jumps, so
    the result is cumulative (Def. 6.2.1) provided the path turns less than π per sample.
    """
    xd, yd = tangent_components(gamma, gamma_dot)
    theta = np.unwrap(np.arctan2(yd, xd))
    if theta_start is not None:
        theta = theta + 2.0 * np.pi * np.round((theta_start - theta[0]) / (2.0 * np.pi))
    return theta


def turning_angle_liouville(t, gamma, gamma_dot, gamma_ddot, theta0: float) -> np.ndarray:
    """Turning angle by Liouville's integral (4.2) along a sampled path [rad].

    Integrates dθ/dt = |γ̇| (κ_g − tan w cos θ) from θ(t[0]) = θ0 with the trapezoidal rule
    in the curvature term and a midpoint (Heun) step in the nonlinear cos θ term; second
    order in the sample spacing. t: (N,) [s]; gamma, gamma_dot, gamma_ddot: (N, 3).
    """
    t = np.asarray(t, dtype=float)
    g = np.asarray(gamma, dtype=float)
    speed = np.linalg.norm(np.asarray(gamma_dot, dtype=float), axis=-1)
    a = geodesic_curvature(g, gamma_dot, gamma_ddot) * speed  # κ_g |γ̇|
    _, w = azimuth_elevation(g)
    b = np.tan(w) * speed  # (κ_g)_1 |γ̇|
    theta = np.empty_like(t)
    theta[0] = theta0
    for k in range(len(t) - 1):
        h = t[k + 1] - t[k]
        k1 = a[k] - b[k] * math.cos(theta[k])
        k2 = a[k + 1] - b[k + 1] * math.cos(theta[k] + h * k1)
        theta[k + 1] = theta[k] + 0.5 * h * (k1 + k2)
    return theta


# --------------------------------------------------------------- path length (Def. 4.2.1)
def corrected_path_length_rate(gamma_dot, tangent_ref) -> np.ndarray:
    """ds_c/dt = γ̇·T_t [1/s], the integrand of Definition 4.2.1."""
    return _dot(np.asarray(gamma_dot, dtype=float), np.asarray(tangent_ref, dtype=float))


def corrected_path_length_increment(gamma_dot0, tangent_ref0, gamma_dot1, tangent_ref1, dt: float):
    """Trapezoidal increment of s_c over one interval of length dt [s] (Def. 4.2.1) [-]."""
    q0 = corrected_path_length_rate(gamma_dot0, tangent_ref0)
    q1 = corrected_path_length_rate(gamma_dot1, tangent_ref1)
    return 0.5 * dt * (q0 + q1)


# ------------------------------------------------------------ signed tracking error (§4.2.2)
def signed_tracking_error(gamma, gamma_ref, tangent_ref) -> np.ndarray:
    """μ = |γ − γ_t| sgn(J T_t · (γ − γ_t)) with J x = γ_t × x [-], the signed linear tracking
    error of §4.2.2 (in e of (4.9)) on the unit sphere.

    Positive when γ lies to the left of the reference direction T_t (counter-clockwise
    side, seen from outside the sphere). The thesis writes Jγ̇_t; γ̇_t = T_t ds_c/dt has
    the direction of T_t whenever the kite progresses along the reference (ds_c/dt > 0),
    and T_t keeps the sign meaningful when it does not.
    """
    g = np.asarray(gamma, dtype=float)
    gt = np.asarray(gamma_ref, dtype=float)
    d = g - gt
    side = _dot(_cross(gt, np.asarray(tangent_ref, dtype=float)), d)
    return np.linalg.norm(d, axis=-1) * np.sign(side)


def signed_tracking_error_rate(gamma, gamma_dot, gamma_ref, tangent_ref) -> np.ndarray:
    """dμ/dt [1/s] of §4.2.2's μ (in ė of (4.10)), with the reference advancing at
    ds_c/dt = γ̇·T_t (γ̇_t = T_t ds_c/dt; γ, γ_t on the unit sphere [-], γ̇ [1/s]).

    dμ/dt = sgn(J T_t·d) d·ḋ/|d| with d = γ − γ_t, ḋ = γ̇ − γ̇_t; where d = 0 it is the
    one-sided limit for a lateral approach, (J T_t)·γ̇.
    """
    g = np.asarray(gamma, dtype=float)
    gd = np.asarray(gamma_dot, dtype=float)
    gt = np.asarray(gamma_ref, dtype=float)
    tt = np.asarray(tangent_ref, dtype=float)
    d = g - gt
    d_dot = gd - tt * _dot(gd, tt)[..., None]
    n = _cross(gt, tt)
    dist = np.linalg.norm(d, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        rate = np.sign(_dot(n, d)) * _dot(d, d_dot) / dist
    return np.where(dist > 0.0, rate, _dot(n, gd))


# ----------------------------------------------------------------- scalar fast path (hot loop)
class SampleKinematics:
    """Kinematics of one measurement on the unit sphere, as Python floats (see
    :func:`sample_kinematics`). Vectors are 3-tuples in ground coordinates."""

    __slots__ = ("rho", "gamma", "gamma_dot", "e1", "e2", "cos_w", "tan_w", "x_dot", "y_dot",
                 "x_ddot", "y_ddot", "speed", "heading", "theta_rate")

    def __init__(self, rho, gamma, gamma_dot, e1, e2, cos_w, tan_w, x_dot, y_dot, x_ddot, y_ddot):
        self.rho = rho
        self.gamma = gamma
        self.gamma_dot = gamma_dot
        self.e1 = e1
        self.e2 = e2
        self.cos_w = cos_w
        self.tan_w = tan_w
        self.x_dot = x_dot
        self.y_dot = y_dot
        self.x_ddot = x_ddot
        self.y_ddot = y_ddot
        speed2 = x_dot * x_dot + y_dot * y_dot
        self.speed = math.sqrt(speed2)
        #: atan2(ẏ, ẋ) in (−π, π] [rad]
        self.heading = math.atan2(y_dot, x_dot)
        #: f of (4.6): dθ/dt at the current input [rad/s] (nan if |γ̇| = 0)
        self.theta_rate = ((x_dot * y_ddot - x_ddot * y_dot) / speed2 - tan_w * x_dot
                           if speed2 > 0.0 else math.nan)


def sample_kinematics(r, r_dot, r_ddot) -> SampleKinematics | str:
    """γ, γ̇, e1, e2 and the (e1, e2) components of γ̇, γ̈ for one sample (Python floats).

    r, r_dot, r_ddot: 3-sequences of floats [m, m/s, m/s²]. Returns a reason string instead
    when the quantities are undefined: ``"zero_radius"`` (|r| = 0) or ``"at_pole"``
    (γ within 1e-6 rad of the zenith, where e1, e2 are undefined).
    Same formulas as :func:`projected_path` / :func:`tangent_components`.
    """
    rx, ry, rz = r
    vx, vy, vz = r_dot
    ax, ay, az = r_ddot
    rho = math.sqrt(rx * rx + ry * ry + rz * rz)
    if rho == math.inf:
        # |r| ≥ 1e154 m overflows the squares, and γ = r/inf = 0 would read as the zenith
        # (at_pole) for any direction; hypot only here, so ordinary samples keep their bits
        rho = math.hypot(rx, ry, rz)
    if not rho > 0.0:
        return "zero_radius"
    gx, gy, gz = rx / rho, ry / rho, rz / rho
    cw = math.hypot(gx, gy)
    if cw < 1e-6:
        return "at_pole"
    rho_dot = gx * vx + gy * vy + gz * vz
    acc_r = gx * ax + gy * ay + gz * az
    inv = 1.0 / rho
    gdx, gdy, gdz = (vx - rho_dot * gx) * inv, (vy - rho_dot * gy) * inv, (vz - rho_dot * gz) * inv
    c2 = -2.0 * rho_dot * inv * inv
    cg = (3.0 * rho_dot * rho_dot - (vx * vx + vy * vy + vz * vz)) * inv * inv - acc_r * inv
    gddx = ax * inv + c2 * vx + cg * gx
    gddy = ay * inv + c2 * vy + cg * gy
    gddz = az * inv + c2 * vz + cg * gz
    # e1 = (−sin v, cos v, 0), e2 = (−cos v sin w, −sin v sin w, cos w), sin v = γ_y/cos w, ...
    e1 = (-gy / cw, gx / cw, 0.0)
    e2 = (-gx * gz / cw, -gy * gz / cw, cw)
    x_dot = gdx * e1[0] + gdy * e1[1]
    y_dot = gdx * e2[0] + gdy * e2[1] + gdz * e2[2]
    x_ddot = gddx * e1[0] + gddy * e1[1]
    y_ddot = gddx * e2[0] + gddy * e2[1] + gddz * e2[2]
    return SampleKinematics(rho, (gx, gy, gz), (gdx, gdy, gdz), e1, e2, cw, gz / cw,
                            x_dot, y_dot, x_ddot, y_ddot)
