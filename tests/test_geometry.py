"""Geometry of the projected path (thesis §4.2.1, Appendix): numbers the maths fixes."""

import math

import numpy as np
import pytest

from kite_controller import geometry as geo

W = math.radians(30.0)


def scripted_r(t):
    """r(t) [m] with hand-written ṙ, r̈: a path that also changes its radius."""
    r = np.array([200 + 10 * np.cos(t), 50 * np.sin(0.8 * t) + 5 * t, 150 + 20 * np.sin(0.5 * t)])
    rd = np.array([-10 * np.sin(t), 40 * np.cos(0.8 * t) + 5, 10 * np.cos(0.5 * t)])
    rdd = np.array([-10 * np.cos(t), -32 * np.sin(0.8 * t), -5 * np.sin(0.5 * t)])
    return r, rd, rdd


def gamma_of(t):
    r = scripted_r(t)[0]
    return r / np.linalg.norm(r)


@pytest.mark.parametrize("t", [0.0, 0.7, 2.3])
def test_projected_path_matches_finite_differences(t):
    g, gd, gdd = geo.projected_path(*scripted_r(t))
    h = 1e-4
    gd_fd = (gamma_of(t + h) - gamma_of(t - h)) / (2 * h)
    h = 1e-3
    gdd_fd = (gamma_of(t + h) - 2 * gamma_of(t) + gamma_of(t - h)) / h**2
    assert np.allclose(g, gamma_of(t), atol=1e-15)
    assert np.max(np.abs(gd - gd_fd)) < 1e-9
    assert np.max(np.abs(gdd - gdd_fd)) < 1e-7
    # normal component of γ̈ is −|γ̇|² (γ stays on the sphere)
    assert g @ gdd == pytest.approx(-(gd @ gd), rel=1e-12)


def test_thesis_printed_second_derivative_is_wrong():
    """The formula printed below (4.4) misses the r̈_ρ and |ṙ|² terms (documented deviation)."""
    r, rd, rdd = scripted_r(0.7)
    rho = np.linalg.norm(r)
    rho_dot = r @ rd / rho
    printed = rdd / rho - rho_dot * rd / rho**2 - 2 * rho_dot * rd / rho**2 + 2 * rho_dot**2 * r / rho**3
    _, _, gdd = geo.projected_path(r, rd, rdd)
    assert np.max(np.abs(printed - gdd)) > 1e-4


def test_fast_path_matches_vectorised():
    for t in (0.0, 1.1, 2.9):
        r, rd, rdd = scripted_r(t)
        k = geo.sample_kinematics(r.tolist(), rd.tolist(), rdd.tolist())
        g, gd, gdd = geo.projected_path(r, rd, rdd)
        xd, yd = geo.tangent_components(g, gd)
        xdd, ydd = geo.tangent_components(g, gdd)
        v, w = geo.azimuth_elevation(g)
        assert np.allclose(k.gamma, g, atol=1e-15) and np.allclose(k.gamma_dot, gd, atol=1e-15)
        assert (k.x_dot, k.y_dot, k.x_ddot, k.y_ddot) == pytest.approx((xd, yd, xdd, ydd), rel=1e-12, abs=1e-15)
        assert k.theta_rate == pytest.approx(geo.turning_angle_rate(xd, yd, xdd, ydd, w), rel=1e-12)
        e1, e2 = geo.tangent_basis(v, w)
        assert np.allclose(k.e1, e1) and np.allclose(k.e2, e2)
    assert geo.sample_kinematics([0.0, 0.0, 0.0], [1.0, 0, 0], [0, 0, 0]) == "zero_radius"
    assert geo.sample_kinematics([0.0, 0.0, 300.0], [1.0, 0, 0], [0, 0, 0]) == "at_pole"


def test_patch_basis_orientation():
    v, w = 0.4, 0.6
    g = geo.patch(v, w)
    e1, e2 = geo.tangent_basis(v, w)
    assert np.allclose(np.cross(e1, e2), g)  # orientation e1 × e2 = outward normal
    assert np.allclose(np.cross(g, e1), e2)  # J e1 = e2
    assert np.allclose(np.cross(g, e2), -e1)  # J e2 = −e1
    assert e1[2] == 0.0
    # e1, e2 are the normalised ∂p/∂v, ∂p/∂w
    h = 1e-6
    assert np.allclose((geo.patch(v + h, w) - geo.patch(v - h, w)) / (2 * h) / math.cos(w), e1, atol=1e-8)
    assert np.allclose((geo.patch(v, w + h) - geo.patch(v, w - h)) / (2 * h), e2, atol=1e-8)
    assert np.allclose(geo.azimuth_elevation(g), (v, w))


def latitude_circle(w, rate, n=2001, duration=10.0):
    """Constant-speed motion along the latitude w (east for rate > 0): t, γ, γ̇, γ̈."""
    t = np.linspace(0.0, duration, n)
    v = rate * t
    g = geo.patch(v, w * np.ones_like(v))
    c = math.cos(w)
    gd = rate * np.stack((-c * np.sin(v), c * np.cos(v), 0 * v), axis=-1)
    gdd = rate**2 * np.stack((-c * np.cos(v), -c * np.sin(v), 0 * v), axis=-1)
    return t, g, gd, gdd


def test_latitude_circle_curvature_and_turning_angle():
    t, g, gd, gdd = latitude_circle(W, 0.1)
    kappa = geo.geodesic_curvature(g, gd, gdd)
    assert np.allclose(kappa, math.tan(W), rtol=1e-12)  # (κ_g)_1 = tan w, not sin w
    assert geo.coordinate_curvature(W) == pytest.approx(math.tan(W))
    theta = geo.turning_angle_direct(g, gd)
    assert np.max(np.abs(theta)) < 1e-12  # going east: θ = 0 throughout
    liouville = geo.turning_angle_liouville(t, g, gd, gdd, 0.0)
    assert np.max(np.abs(liouville)) < 1e-12
    # going west: θ = π, curvature −tan w
    t, g, gd, gdd = latitude_circle(W, -0.1)
    assert np.allclose(geo.geodesic_curvature(g, gd, gdd), -math.tan(W))
    assert np.allclose(geo.turning_angle_direct(g, gd, theta_start=math.pi), math.pi)
    assert np.allclose(geo.turning_angle_liouville(t, g, gd, gdd, math.pi), math.pi, atol=1e-9)


def test_thesis_sin_w_coefficient_drifts_on_a_latitude_circle():
    """With (κ_g)_1 = sin w as printed before (4.2), θ of the east-going circle would drift."""
    t, g, gd, gdd = latitude_circle(W, 0.1)
    kappa = geo.geodesic_curvature(g, gd, gdd)
    speed = np.linalg.norm(gd, axis=-1)
    drift_rate = (kappa - math.sin(W)) * speed[0]  # dθ/dt with the printed coefficient at θ = 0
    assert drift_rate[0] == pytest.approx(0.1 * (math.tan(W) - math.sin(W)) * math.cos(W))
    assert drift_rate[0] > 1e-3


def test_great_circle_has_zero_geodesic_curvature():
    t = np.linspace(0, 5, 101)
    a = np.array([1.0, 0.2, 0.3]) / np.linalg.norm([1.0, 0.2, 0.3])
    b = np.cross(a, [0.1, 0.9, 0.4])
    b /= np.linalg.norm(b)
    om = 0.3
    g = np.cos(om * t)[:, None] * a + np.sin(om * t)[:, None] * b
    gd = om * (-np.sin(om * t)[:, None] * a + np.cos(om * t)[:, None] * b)
    gdd = -om**2 * g
    assert np.max(np.abs(geo.geodesic_curvature(g, gd, gdd))) < 1e-12


def wiggly(t):
    """An arbitrary smooth path on the sphere given by r(t) = p(v, w)·ρ(t), with exact derivatives."""
    v = 0.3 * np.sin(0.5 * t) + 0.2 * np.sin(1.7 * t)
    vd = 0.15 * np.cos(0.5 * t) + 0.34 * np.cos(1.7 * t)
    vdd = -0.075 * np.sin(0.5 * t) - 0.578 * np.sin(1.7 * t)
    w = 0.5 + 0.15 * np.sin(0.9 * t + 0.3)
    wd = 0.135 * np.cos(0.9 * t + 0.3)
    wdd = -0.1215 * np.sin(0.9 * t + 0.3)
    cv, sv, cw, sw = np.cos(v), np.sin(v), np.cos(w), np.sin(w)
    g = np.stack((cw * cv, cw * sv, sw), axis=-1)
    gv = np.stack((-cw * sv, cw * cv, 0 * v), axis=-1)
    gw = np.stack((-sw * cv, -sw * sv, cw), axis=-1)
    gvv = np.stack((-cw * cv, -cw * sv, 0 * v), axis=-1)
    gvw = np.stack((sw * sv, -sw * cv, 0 * v), axis=-1)
    gww = -g
    gd = vd[:, None] * gv + wd[:, None] * gw
    gdd = (vdd[:, None] * gv + wdd[:, None] * gw + vd[:, None] ** 2 * gvv + 2 * (vd * wd)[:, None] * gvw
           + wd[:, None] ** 2 * gww)
    return g, gd, gdd


def test_turning_angle_methods_agree_on_wiggly_curve():
    t = np.linspace(0.0, 20.0, 40001)
    g, gd, gdd = wiggly(t)
    direct = geo.turning_angle_direct(g, gd)
    assert np.ptp(direct) > 3.0  # it really turns
    liouville = geo.turning_angle_liouville(t, g, gd, gdd, direct[0])
    assert np.max(np.abs(liouville - direct)) < 1e-5
    # f = dθ/dt from the (e1, e2) components matches the derivative of the direct angle
    xd, yd = geo.tangent_components(g, gd)
    xdd, ydd = geo.tangent_components(g, gdd)
    _, w = geo.azimuth_elevation(g)
    rate = geo.turning_angle_rate(xd, yd, xdd, ydd, w)
    integral = np.concatenate(([0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t))))
    assert np.max(np.abs(direct[0] + integral - direct)) < 1e-5


def test_signed_tracking_error_sign_and_rate():
    v, w = 0.1, W
    gt = geo.patch(v, w)
    e1, e2 = geo.tangent_basis(v, w)
    tangent = e1  # reference heading east; left is north (e2)
    left = gt + 0.01 * e2
    left /= np.linalg.norm(left)
    right = gt - 0.01 * e2
    right /= np.linalg.norm(right)
    assert geo.signed_tracking_error(left, gt, tangent) == pytest.approx(np.linalg.norm(left - gt))
    assert geo.signed_tracking_error(left, gt, tangent) > 0
    assert geo.signed_tracking_error(right, gt, tangent) < 0
    assert geo.signed_tracking_error(gt, gt, tangent) == 0.0
    # heading west flips the sides
    assert geo.signed_tracking_error(left, gt, -tangent) < 0
    # dμ/dt against a finite difference with the reference advancing by ds_c/dt = γ̇·T_t
    gd = 0.1 * (0.8 * e1 + 0.6 * e2)
    q = float(gd @ tangent)
    h = 1e-6

    def mu_at(tau):
        gk = left + tau * gd
        gk /= np.linalg.norm(gk)
        gr = gt + tau * q * tangent
        return geo.signed_tracking_error(gk, gr, tangent)

    fd = (mu_at(h) - mu_at(-h)) / (2 * h)
    assert geo.signed_tracking_error_rate(left, gd, gt, tangent) == pytest.approx(fd, rel=1e-4)
    # at zero distance: the lateral velocity
    assert geo.signed_tracking_error_rate(gt, gd, gt, tangent) == pytest.approx(0.06)


def test_corrected_path_length_ignores_perpendicular_motion():
    e1, e2 = geo.tangent_basis(0.0, W)
    assert geo.corrected_path_length_rate(0.1 * e2, e1) == pytest.approx(0.0, abs=1e-17)
    inc = geo.corrected_path_length_increment(0.1 * e1 + 0.05 * e2, e1, 0.2 * e1, e1, 0.5)
    assert inc == pytest.approx(0.5 * 0.5 * (0.1 + 0.2))
